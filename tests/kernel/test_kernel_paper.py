"""Tests of the paper's methods: Tsumagari's adaptive program (``method='paper'``), its closed
forms (9)-(14) and series (15)-(16), Table 1 re-derived, and the G / C baselines.

References are independent of the kernels (``tests/helpers/oracles.py``): scipy's incomplete beta function
for (beta1, beta2) = (0, pi/2) and positive-term finite sums in numpy float64 for any interval.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitsuba_hintegral as mh
from mitsuba_hintegral.kernel import baselines, paper
from helpers.oracles import L_horizon, L_sum, rel_err

HP = math.pi / 2
EPS = 1e-3
TYPES = {"Float64": "Float64", "Float32": "Float"}


def float_type(name):
    return getattr(dr.llvm.ad, TYPES[name])


def kernel_args(T, n, alpha, beta1, beta2):
    """(n, alpha, beta1, beta2, dbeta, horizon) for the kernels from float64 numpy arrays.

    beta2 == pi/2 is the horizon flag; dbeta is the exact beta2 - beta1 (computed in float64)."""
    n, alpha, beta1, beta2 = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64)
                                                   for x in (n, alpha, beta1, beta2)))
    hor = beta2 >= HP
    return (T(n), T(alpha), T(beta1), T(beta2), T(beta2 - beta1), dr.mask_t(T)(hor))


def as_float32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def reference(n, alpha, beta1, beta2):
    """L_sum per distinct n (its loops need a scalar n); beta2 == pi/2 is the horizon."""
    out = np.empty_like(alpha)
    for nv in np.unique(n):
        sel = n == nv
        out[sel] = L_sum(int(nv), alpha[sel], beta1[sel], beta2[sel], horizon=beta2[sel] >= HP)
    return out


# --- The documented region of 'paper' -----------------------------------------------------------

def in_region(n, alpha, beta1, beta2):
    """(R1)-(R4) of paper.py's docstring."""
    even = n % 2 == 0
    r1 = np.where(even, n <= paper.CLOSED_NMAX_EVEN, n <= paper.CLOSED_NMAX_ODD)
    r2 = alpha >= paper.A_M[12] / np.sqrt(n)
    r3 = (beta2 >= HP) & even & (n <= paper.SERIES_NMAX)
    r4 = beta2 <= 1.55
    return r1 | r2 | r3 | r4


def region_grid(seed=7):
    rng = np.random.default_rng(seed)
    ns = np.array([1, 2, 3, 6, 13, 20, 21, 22, 35, 50, 64, 72, 73, 76, 77, 78, 79, 100, 101,
                   250, 1000, 1001, 4000, 16384, 16385])
    alphas = np.unique(np.concatenate([np.geomspace(1e-6, 1.5, 48), np.linspace(0.1, 1.5, 8),
                                       [HP - 1e-3, HP]]))
    ivs = [(0.0, HP), (0.4, HP), (1.3, HP), (HP - 1e-3, HP), (0.0, 0.7), (0.0, 1.55), (0.8, 1.55),
           (1.2, 1.2 + 1e-5), (0.0, 1.5608), (0.0, HP - 1e-4)]
    rows = [(n, a, b1, b2) for n in ns for a in alphas for b1, b2 in ivs]
    # random intervals (a third at the horizon), log-uniform alpha
    m = 3000
    b1 = rng.uniform(0, HP, m)
    b2 = np.where(rng.random(m) < 1 / 3, HP, b1 + (HP - b1) * rng.random(m))
    a = 10 ** rng.uniform(-6, math.log10(HP), m)
    nr = rng.choice(ns, m)
    n, a_, b1_, b2_ = (np.array(c, dtype=np.float64) for c in zip(*rows))
    return (np.concatenate([n, nr]), np.concatenate([a_, a]), np.concatenate([b1_, b1]),
            np.concatenate([b2_, b2]))


@pytest.mark.parametrize("tname", ["Float64", "Float32"])
def test_paper_meets_1e3_in_documented_region(tname):
    T = float_type(tname)
    n, alpha, beta1, beta2 = region_grid()
    if tname == "Float32":   # compare with the reference at the inputs the kernel actually sees
        alpha, beta1 = as_float32(alpha), as_float32(beta1)
        beta2 = np.where(beta2 >= HP, HP, as_float32(beta2))
    keep = in_region(n, alpha, beta1, beta2)
    assert keep.mean() > 0.8
    n, alpha, beta1, beta2 = (x[keep] for x in (n, alpha, beta1, beta2))
    args = kernel_args(T, n, alpha, beta1, beta2)
    L = np.array(paper.L_paper(*args), dtype=np.float64)
    br = np.array(paper.branch(*args))
    err = rel_err(L, reference(n, alpha, beta1, beta2))
    assert np.all(np.isfinite(L))
    cut = br == paper.BRANCHES.index("cutoff")
    assert err[cut].max(initial=0) <= EPS / (1 - EPS)       # the cutoff's own bound
    worst = np.argmax(np.where(cut, 0, err))
    assert err[~cut].max() <= EPS, (
        f"n={n[worst]}, alpha={alpha[worst]}, beta=({beta1[worst]}, {beta2[worst]}), "
        f"branch {paper.BRANCHES[br[worst]]}: {err[worst]:.3g}")
    # every branch was exercised
    assert set(np.unique(br)) >= set(range(1, len(paper.BRANCHES)))


def test_paper_outside_region_is_documented_failure():
    """Odd n > 77, small alpha, beta2 = pi/2: only Gauss in phi is left and it cannot do it."""
    T = dr.llvm.ad.Float64
    alpha = np.array([1e-4, 1e-3, 3e-3])
    n = np.full(3, 101.0)
    args = kernel_args(T, n, alpha, 0 * alpha, 0 * alpha + HP)
    err = rel_err(np.array(paper.L_paper(*args)), L_horizon(101, alpha))
    assert not np.any(in_region(n, alpha, 0 * alpha, 0 * alpha + HP))
    assert np.all(err > EPS) and err.max() > 0.5


def _kernel_hashes(fn):
    """Hashes of the JIT kernels launched by fn() (same hash = no recompilation)."""
    dr.kernel_history()   # clears
    fn()
    return sorted(h["hash"] for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT)


def test_paper_via_api_and_opaque_parameters():
    """mh.L(method='paper') with a Python n: n and eps are kernel inputs, not literals."""
    a = np.linspace(0.001, 1.5, 64)
    T = mi.Float
    ref = {n: L_horizon(n, as_float32(a)) for n in (30, 31, 400, 402, 1000)}
    out = {}
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        def run(n):
            out[n] = np.array(mh.L(n, T(a), T(0.0), T(HP), method="paper"), dtype=np.float64)
        ns = (30, 31, 400, 402, 1000)
        hashes = {tuple(_kernel_hashes(lambda n=n: run(n))) for n in ns}
        # A baked-in n would give one kernel per n. (Dr.Jit 1.5 sometimes alternates between two
        # equivalent traces of this kernel from call to call, independent of n.)
        assert 1 <= len(hashes) <= 2 < len(ns)
        args = kernel_args(T, 31.0 + 0 * a, a, 0 * a, 0 * a + HP)
        eps_hashes = {tuple(_kernel_hashes(lambda e=e: dr.eval(paper.L_paper(*args, eps=e))))
                      for e in (1e-3, 2e-3, 5e-4, 1e-4)}
        assert 1 <= len(eps_hashes) <= 2
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    for n in ref:
        assert rel_err(out[n], ref[n]).max() <= EPS


@pytest.mark.parametrize("method", ["paper", "gauss", "chebyshev"])
@pytest.mark.parametrize("tname", ["Float64", "Float32"])
def test_closed_domain_edges(method, tname):
    """alpha = 0 -> 0; alpha = pi/2 -> beta2 - beta1; beta1 = beta2 -> 0; never NaN/Inf."""
    T = float_type(tname)
    ns = [1, 2, 3, 21, 22, 101, 1000, 20000, 20001]
    b = [(0.0, 0.0), (0.0, 1.0), (0.5, 0.5), (0.3, HP), (HP, HP), (0.0, HP), (1.0, 1.5)]
    alphas = [0.0, 1e-30, 1e-8, 0.3, HP]
    rows = np.array([(n, a, b1, b2) for n in ns for a in alphas for b1, b2 in b])
    n, a, b1, b2 = rows.T
    L = np.array(mh.L(T(n), T(a), T(b1), T(b2), method=method, order=12), dtype=np.float64)
    assert np.all(np.isfinite(L))
    db = (T(b2) - T(b1)).numpy().astype(np.float64)
    assert np.all(L[a == 0] == 0)
    assert np.all(L[b1 == b2] == 0)
    assert np.all((L >= 0) & (L <= np.maximum(db, 0) + 1e-6))
    top = (a == HP) & (b1 != b2)
    assert np.allclose(L[top], (b2 - b1)[top], rtol=1e-6, atol=0)


# --- Table 1 re-derived -------------------------------------------------------------------------

TABLE1_MEASURED = {4: 1.53, 8: 0.68, 12: 0.325}   # docs/design.md §3 (Table 1)


@pytest.mark.parametrize("tname", ["Float64", "Float32"])
def test_table1_rederived(tname):
    """A_M = max over n >= 50 of alpha_M sqrt(n), alpha_M the smallest alpha above which M-point
    Gauss in phi on (0, pi/2) meets 1e-3. The 1/sqrt(n) law holds, the paper's constants are
    conservative (5-10 %), and above the paper's thresholds the error is < 1e-3."""
    T = float_type(tname)
    ns = np.array([50, 100, 200, 500, 1000, 2000, 5000])
    xs = np.linspace(0.05, 2.5, 1226)      # x = alpha sqrt(n), step 0.002
    nn = np.repeat(ns, len(xs)).astype(np.float64)
    aa = np.tile(xs, len(ns)) / np.sqrt(nn)
    if tname == "Float32":
        aa = as_float32(aa)
    ref = L_horizon(nn, aa)
    args = kernel_args(T, nn, aa, 0 * aa, 0 * aa + HP)
    for M, A_ref in TABLE1_MEASURED.items():
        err = rel_err(np.array(baselines.L_gauss_phi(*args, M)), ref).reshape(len(ns), len(xs))
        xstar = np.array([xs[np.nonzero(e > EPS)[0].max()] for e in err])
        A = xstar.max()
        assert abs(A / A_ref - 1) < 0.02, (M, A)
        assert A < paper.A_M[M]                               # the paper's A_M is sufficient
        assert np.ptp(xstar) / A < 0.03                       # alpha_M ~ 1/sqrt(n)
        assert err[:, xs > paper.A_M[M]].max() < EPS


# --- Closed forms and series --------------------------------------------------------------------

def random_cases(m, seed, horizon_fraction=0.3):
    rng = np.random.default_rng(seed)
    b1 = rng.uniform(0, HP, m)
    b2 = np.where(rng.random(m) < horizon_fraction, HP, b1 + (HP - b1) * rng.random(m))
    a = np.concatenate([10 ** rng.uniform(-7, -1, m // 2), rng.uniform(0.1, HP, m - m // 2)])
    return a, b1, b2


@pytest.mark.parametrize("n", list(range(1, 21)))
def test_closed_forms_small_n(n):
    """(9)-(14) in Float64 agree with the positive-term sums to ~1e-10 for n <= 20."""
    a, b1, b2 = random_cases(400, seed=n)
    keep = b2 - b1 > 1e-6       # (the difference s_{2,j} - s_{1,j} loses 1e-16/dbeta)
    a, b1, b2 = a[keep], b1[keep], b2[keep]
    L = np.array(paper.L_closed(*kernel_args(dr.llvm.ad.Float64, n, a, b1, b2)))
    assert rel_err(L, L_sum(n, a, b1, b2)).max() < 1e-9


@pytest.mark.parametrize("n", [40, 41, 72, 77])
def test_closed_forms_up_to_documented_limit(n):
    a, b1, b2 = random_cases(2000, seed=100 + n)
    L = np.array(paper.L_closed(*kernel_args(dr.llvm.ad.Float64, n, a, b1, b2)))
    assert rel_err(L, L_sum(n, a, b1, b2)).max() < EPS


def test_closed_forms_float32_inputs_computed_in_double():
    n, T = 9, dr.llvm.ad.Float
    a, b1, b2 = random_cases(500, seed=3)
    a, b1 = as_float32(a), as_float32(b1)
    b2 = np.where(b2 >= HP, HP, as_float32(b2))
    keep = b2 - b1 > 1e-5
    a, b1, b2 = a[keep], b1[keep], b2[keep]
    L = np.array(paper.L_closed(*kernel_args(T, n, a, b1, b2)), dtype=np.float64)
    assert rel_err(L, L_sum(n, a, b1, b2)).max() < 1e-6


def test_series_coefficients_eq16():
    """The tabulated C_{n,k} equal eq. (16) evaluated exactly (mpmath)."""
    mpmath = pytest.importorskip("mpmath")
    C = paper.series_table()
    for n in (22, 100, 1000):
        for k in range(paper.SERIES_TERMS):
            exact = mpmath.fsum(mpmath.mpf(4) ** x * mpmath.factorial(x) ** 3
                                / (mpmath.factorial(2 * x + 1) * mpmath.factorial(x - k))
                                for x in range(k, n // 2)) / mpmath.factorial(k)
            assert abs(C[n // 2, k] / float(exact) - 1) < 1e-13


@pytest.mark.parametrize("n", [22, 50, 100, 180, 400, 2000, 16384])
def test_series_even_n(n):
    """(15) with six terms: ~1e-11 where L_paper uses it (alpha < A_12/sqrt(n)). Within the note's
    bound (17) it reaches 1e-3 only up to 0.99 * 1.939/n^0.523: right at the bound the error is
    up to 1.08e-3 (n = 180; 96 <= n <= 408 exceed 1e-3), so (17) is slightly optimistic."""
    T = dr.llvm.ad.Float64
    a = np.geomspace(1e-7, paper.A_M[12] / math.sqrt(n), 40)
    err = rel_err(np.array(paper.L_series(T(float(n)), T(a))), L_horizon(n, a))
    assert err.max() < 1e-10
    a = np.linspace(0.01, 1, 200) * paper.SERIES_A / n ** paper.SERIES_P * (1 - 1e-12)
    err = rel_err(np.array(paper.L_series(T(float(n)), T(a))), L_horizon(n, a))
    assert err[a <= 0.99 * a.max()].max() < EPS
    assert err.max() < 1.09e-3
    if n in (100, 180, 400):
        assert err.max() > EPS     # the documented excess


# --- Baselines: G and C -------------------------------------------------------------------------

def smooth_cases(T, n=30):
    """alpha large enough that the phi-integrand is smooth (no spike) on any interval."""
    a, b1, b2 = random_cases(600, seed=11)
    a = 0.25 + (HP - 0.25) * (a / HP)
    return kernel_args(T, np.full_like(a, float(n)), a, b1, b2), L_sum(n, a, b1, b2)


@pytest.mark.parametrize("tname", ["Float64", "Float32"])
def test_gauss_and_chebyshev_converge_and_agree(tname):
    T = float_type(tname)
    args, ref = smooth_cases(T)
    if tname == "Float32":
        args, ref = smooth_cases(dr.llvm.ad.Float64)
        n, a, b1, b2 = (np.array(x, dtype=np.float64) for x in args[:4])
        a, b1 = as_float32(a), as_float32(b1)
        b2 = np.where(b2 >= HP, HP, as_float32(b2))
        args = kernel_args(T, n, a, b1, b2)
        ref = L_sum(30, a, b1, b2)
    floor = 1e-12 if tname == "Float64" else 2e-6
    prev_g = prev_c = math.inf
    for M in (4, 8, 12, 16, 24):
        g = np.array(baselines.L_gauss_phi(*args, M), dtype=np.float64)
        c = np.array(baselines.L_chebyshev(*args, M), dtype=np.float64)
        eg, ec = rel_err(g, ref).max(), rel_err(c, ref).max()
        assert eg < max(prev_g, floor) and ec < max(prev_c, floor)
        prev_g, prev_c = eg, ec
    assert prev_g < max(1e-7, floor) and prev_c < max(1e-7, floor)
    assert rel_err(g, c).max() < max(2e-7, floor)


@pytest.mark.parametrize("tname", ["Float64", "Float32"])
@pytest.mark.parametrize("M", [5, 12, 24])
def test_chebyshev_precomputed_equals_per_call(tname, M):
    """Fejer weights and per-call coefficients c_j (cosine table) give the same value to rounding."""
    T = float_type(tname)
    a, b1, b2 = random_cases(300, seed=M)
    args = kernel_args(T, np.full_like(a, 40.0), a, b1, b2)
    p = np.array(baselines.L_chebyshev(*args, M, precomputed=True), dtype=np.float64)
    q = np.array(baselines.L_chebyshev(*args, M, precomputed=False), dtype=np.float64)
    ulp = 1.1e-16 if tname == "Float64" else 6e-8
    assert np.all(np.abs(p - q) <= 4 * M * ulp * np.abs(p) + 1e-300)
    # the public entry point exposes both
    n, a0 = 40, T(a)
    r1 = mh.L(n, a0, T(b1), T(np.minimum(b2, HP)), method="chebyshev", order=M)
    r2 = mh.L(n, a0, T(b1), T(np.minimum(b2, HP)), method="chebyshev", order=M,
              chebyshev_precomputed=False)
    assert np.allclose(np.array(r1), np.array(r2), rtol=4 * M * ulp, atol=0)


def test_gauss_phi_float32_has_no_cancellation():
    """Sum w (1 - f) in float32 matches float64 even when L << beta2 - beta1."""
    a = np.geomspace(1e-5, 1e-2, 20)
    b1, b2 = np.zeros_like(a), np.full_like(a, 1.0)
    res = []
    for T in (dr.llvm.ad.Float, dr.llvm.ad.Float64):
        res.append(np.array(baselines.L_gauss_phi(*kernel_args(T, 50.0 + 0 * a, as_float32(a), b1,
                                                               b2), 12), dtype=np.float64))
    assert rel_err(res[0], res[1]).max() < 1e-5
