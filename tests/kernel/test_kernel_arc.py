"""Tests of the arc-length H-integral kernel (``method='arc'``) and the public ``L`` / ``L_arc`` API.

* accuracy against the mpmath reference ``tests/data/kernel_reference.npz``
  (``scripts/make_kernel_reference.py``), max relative error <= tol, Float32 and Float64;
* the (0, pi/2) case against the incomplete beta function (scipy), n up to 1e6;
* ``L_arc`` against ``L``; a 10^6-lane fuzz of the bounds 0 <= L <= beta2 - beta1;
* closed-domain values, input validation, and no recompilation when n or tol change.

Relative error is |L / L_ref - 1| (absolute where |L_ref| < 1e-30). The reference rows hold
float32-representable inputs (stored as float64), so Float32 runs are compared with the exact
value at their own inputs: the error measured is the kernel's, not the input rounding.
"""
import math
import pathlib
import random

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitsuba_hintegral as mh
from mitsuba_hintegral.kernel import arc

from helpers import paths

HALF_PI = math.pi / 2
F32_HALF_PI = float(np.float32(HALF_PI))  # 1.5707963705..., > pi/2: the float32 horizon
DATA = pathlib.Path(paths.DATA) / "kernel_reference.npz"

TYPES = {"Float32": (lambda: mi.Float, np.float32), "Float64": (lambda: mi.Float64, np.float64)}


def _T(name):
    return TYPES[name][0]()


def _arr(name, x):
    """numpy -> Dr.Jit array of type ``name`` (values must be representable)."""
    T, dt = _T(name), TYPES[name][1]
    return T(np.ascontiguousarray(np.asarray(x, dtype=np.float64).astype(dt)))


def _np(x):
    return np.asarray(x, dtype=np.float64)


def rel_err(L, ref):
    L, ref = _np(L), _np(ref)
    tiny = np.abs(ref) < 1e-30
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.abs(L / np.where(tiny, 1, ref) - 1)
    return np.where(tiny, np.abs(L - ref), r)


def _ulp_eps(name):
    return float(np.finfo(TYPES[name][1]).eps)


# ---------------------------------------------------------------------------------------------
# Accuracy against the mpmath reference
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ref():
    if not DATA.exists():
        pytest.fail(f"{DATA} missing: run scripts/make_kernel_reference.py")
    with np.load(DATA) as z:
        d = {k: z[k] for k in ("n", "alpha", "beta1", "beta2", "horizon", "L")}
    return d


def test_reference_file_covers_the_grid(ref):
    n = ref["n"]
    assert set(range(1, 201)) <= set(n.tolist())
    assert {500, 1000, 5000, 10000} <= set(n.tolist())
    for k in ("alpha", "beta1", "beta2"):
        v = ref[k][~ref["horizon"]] if k == "beta2" else ref[k]
        assert np.all(v.astype(np.float32).astype(np.float64) == v), f"{k} not float32-representable"
    hz = ref["horizon"]
    assert hz.any() and np.all(ref["beta2"][hz] == HALF_PI)
    assert np.any((ref["beta1"] == 0) & hz)                           # (0, pi/2)
    assert np.any((ref["beta2"] - ref["beta1"] < 2e-6) & ~hz)         # tiny intervals
    assert np.any(ref["beta1"] > HALF_PI - 2e-5)                       # beta1 near pi/2
    assert ref["alpha"].min() <= 1.01e-4 and ref["alpha"].max() > HALF_PI - 1e-6
    assert np.all(np.isfinite(ref["L"])) and np.all(ref["L"] > 0)


def _eval_reference(ref, name, tol, method="arc"):
    beta2 = np.where(ref["horizon"], F32_HALF_PI if name == "Float32" else HALF_PI, ref["beta2"])
    out = mh.L(mi.UInt32(ref["n"].astype(np.uint32)), _arr(name, ref["alpha"]), _arr(name, ref["beta1"]),
               _arr(name, beta2), method=method, tol=tol)
    assert type(out) is _T(name)
    return _np(out)


def _worst(ref, err):
    i = int(np.nanargmax(err))
    return (f"max rel. err {err[i]:.3e} at n={ref['n'][i]}, alpha={ref['alpha'][i]!r}, "
            f"beta1={ref['beta1'][i]!r}, beta2={ref['beta2'][i]!r}, horizon={ref['horizon'][i]}, "
            f"L_ref={ref['L'][i]!r}")


ACCURACY_CASES = [("Float32", 1e-3), ("Float32", 1e-5), ("Float32", 1e-6),
                  ("Float64", 1e-3), ("Float64", 1e-5), ("Float64", 1e-6), ("Float64", 1e-8)]


@pytest.mark.parametrize("name,tol", ACCURACY_CASES)
def test_arc_accuracy_vs_mpmath(ref, name, tol):
    L = _eval_reference(ref, name, tol)
    err = rel_err(L, ref["L"])
    assert np.all(np.isfinite(L))
    print(f"\n{name} tol={tol:g}: {_worst(ref, err)}; mean {err.mean():.2e}")
    assert err.max() <= tol, _worst(ref, err)


def test_auto_is_arc(ref):
    a = _eval_reference(ref, "Float32", 1e-5, method="auto")
    b = _eval_reference(ref, "Float32", 1e-5, method="arc")
    assert np.array_equal(a, b)


# ---------------------------------------------------------------------------------------------
# (0, pi/2): the incomplete beta function
# ---------------------------------------------------------------------------------------------

BETAINC_ERR = 1e-12  # allowance for scipy's betainc (~4e-13, docs/design.md §2)


@pytest.mark.parametrize("name,tol", [("Float32", 1e-3), ("Float32", 1e-5), ("Float32", 1e-6),
                                      ("Float64", 1e-6), ("Float64", 1e-8)])
def test_full_range_vs_incomplete_beta(name, tol):
    from scipy.special import betainc
    alphas = np.concatenate([[1e-7, 1e-6], np.geomspace(1e-5, 1, 40),
                             HALF_PI - np.geomspace(1e-6, 0.5, 15)])
    ns = np.array([1, 2, 3, 4, 5, 7, 10, 20, 31, 64, 100, 316, 1000, 3162, 10 ** 4, 31623,
                   10 ** 5, 316228, 10 ** 6], dtype=np.float64)
    a, n = (v.ravel() for v in np.meshgrid(alphas, ns, indexing="ij"))
    a = a.astype(TYPES[name][1]).astype(np.float64)   # the oracle at the rounded input
    oracle = HALF_PI * betainc(0.5, (n + 1) / 2, np.sin(a) ** 2)
    top = F32_HALF_PI if name == "Float32" else HALF_PI
    L = mh.L(mi.UInt32(n.astype(np.uint32)), _arr(name, a), _T(name)(0.0), _T(name)(top),
             method="arc", tol=tol)
    err = rel_err(L, oracle)
    i = int(err.argmax())
    msg = f"max rel. err {err[i]:.3e} at n={n[i]:g}, alpha={a[i]!r}"
    print(f"\n{name} tol={tol:g}: {msg}")
    assert err.max() <= tol + BETAINC_ERR, msg


# ---------------------------------------------------------------------------------------------
# L_arc agrees with L
# ---------------------------------------------------------------------------------------------

def _arc_cases(seed, size=20000):
    """sigma, lambda1, lambda2, n with lambda1 = 0 and lambda2 = pi/2 (horizon) among them."""
    rng = np.random.default_rng(seed)
    sigma = np.where(rng.random(size) < 0.5, 10 ** rng.uniform(-4, 0, size), rng.uniform(0, 1, size))
    sigma = np.clip(sigma, 1e-4, 1.0)
    l = np.sort(rng.uniform(0, HALF_PI, (size, 2)), axis=1)
    lam1, lam2 = l[:, 0], l[:, 1]
    pick = rng.random(size)
    lam1 = np.where(pick < 0.25, 0.0, lam1)                             # lambda1 = 0
    lam2 = np.where((pick > 0.15) & (pick < 0.45), HALF_PI, lam2)       # horizon
    tiny = pick > 0.9
    lam2 = np.where(tiny, np.minimum(lam1 + 1e-6 * rng.random(size), HALF_PI), lam2)
    n = np.where(rng.random(size) < 0.8, np.floor(10 ** rng.uniform(0, 4, size)),
                 1 + 10 ** rng.uniform(-2, 4, size))                    # some non-integer n
    return sigma, lam1, lam2, n


BETA_ROUNDING = 4.5e-16  # 2 ulp(pi/2) in float64


def _beta_of_lambda(sigma, lam):
    """tan(beta) = tan(lambda) / sigma, in float64; lambda = pi/2 maps to beta = pi/2."""
    return np.where(lam >= HALF_PI, HALF_PI, np.arctan2(np.sin(lam), sigma * np.cos(lam)))


def test_L_arc_matches_L_float64():
    sigma, lam1, lam2, n = _arc_cases(1)
    F = mi.Float64
    La = _np(mh.L_arc(F(n), F(sigma), F(lam1), F(lam2), tol=1e-8))
    L = _np(mh.L(F(n), F(np.arcsin(sigma)), F(_beta_of_lambda(sigma, lam1)),
                 F(_beta_of_lambda(sigma, lam2)), method="arc", tol=1e-8))
    # both within 1e-8 of the truth; rounding the converted beta's to float64 moves L by at
    # most |dbeta1| + |dbeta2| <= 2 ulp(pi/2) (|dL/dbeta| <= 1): allow that absolutely
    err = rel_err(La, L) - BETA_ROUNDING / np.maximum(L, 1e-300)
    assert err.max() <= 2e-8, (err.max(), int(err.argmax()))


def test_L_arc_float32_vs_float64_L():
    sigma, lam1, lam2, n = _arc_cases(2)
    f32 = lambda x: np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)
    sigma, lam1, n = f32(sigma), f32(lam1), f32(n)
    hz = lam2 >= HALF_PI
    lam2 = np.where(hz, F32_HALF_PI, f32(lam2))                          # float32 horizon
    ok = lam2 >= lam1
    sigma, lam1, lam2, n, hz = sigma[ok], lam1[ok], lam2[ok], n[ok], hz[ok]
    for tol in (1e-3, 1e-5):
        La = _np(mh.L_arc(mi.Float(n), _arr("Float32", sigma), _arr("Float32", lam1),
                          _arr("Float32", lam2), tol=tol))
        F = mi.Float64
        # exact float64 equivalents of the float32 inputs; the horizon is exact pi/2
        L = _np(mh.L(F(n), F(np.arcsin(sigma)), F(_beta_of_lambda(sigma, lam1)),
                     F(np.where(hz, HALF_PI, _beta_of_lambda(sigma, lam2))), method="arc", tol=1e-8))
        err = rel_err(La, L) - BETA_ROUNDING / np.maximum(L, 1e-300)
        assert err.max() <= tol, (tol, err.max(), int(err.argmax()))


def test_L_arc_horizon_and_zero_start():
    for n in (2, 7, 100, 5000):
        for s in (1e-3, 0.3, 0.99):
            a = math.asin(s)
            full = mh.L(n, mi.Float64(a), mi.Float64(0.0), mi.Float64(HALF_PI), tol=1e-8)
            arc = mh.L_arc(n, mi.Float64(s), mi.Float64(0.0), mi.Float64(HALF_PI), tol=1e-8)
            assert rel_err(arc, full).max() <= 2e-8
            # float32: lambda2 = float32(pi/2) is the horizon, as beta2 is in L
            arc32 = mh.L_arc(n, mi.Float(s), mi.Float(0.0), mi.Float(F32_HALF_PI), tol=1e-5)
            assert rel_err(arc32, full).max() <= 1e-5
            # scalars
            assert rel_err(mh.L_arc(n, s, 0.0, HALF_PI, tol=1e-5), full).max() <= 1e-5


# ---------------------------------------------------------------------------------------------
# Fuzz: 10^6 random and boundary inputs
# ---------------------------------------------------------------------------------------------

def _fuzz_inputs(name, size, seed):
    rng = np.random.default_rng(seed)
    dt = TYPES[name][1]
    top = F32_HALF_PI if name == "Float32" else HALF_PI   # the largest beta the type accepts
    r = lambda k: rng.random(size)
    u = r(0)
    alpha = np.select([u < 0.08, u < 0.16, u < 0.24, u < 0.4, u < 0.5],
                      [0.0, top, 10 ** rng.uniform(-38 if name == "Float32" else -300, -3, size),
                       HALF_PI - 10 ** rng.uniform(-7, -1, size), 1e-4],
                      rng.uniform(0, HALF_PI, size))
    b = np.sort(rng.uniform(0, HALF_PI, (size, 2)), axis=1)
    beta1, beta2 = b[:, 0], b[:, 1]
    u = r(0)
    beta1 = np.where(u < 0.1, 0.0, beta1)
    beta2 = np.where((u > 0.05) & (u < 0.3), top, beta2)                 # horizon
    beta2 = np.where((u >= 0.3) & (u < 0.4), beta1, beta2)               # empty interval
    beta1 = np.where((u >= 0.4) & (u < 0.45), HALF_PI - 10 ** rng.uniform(-7, -2, size), beta1)
    beta2 = np.where((u >= 0.4) & (u < 0.45), top, beta2)                # beta1 near the horizon
    both = (u >= 0.45) & (u < 0.47)
    beta1 = np.where(both, top, beta1)                                   # beta1 = beta2 = horizon
    beta2 = np.where(both, top, beta2)
    tiny = (u >= 0.47) & (u < 0.55)
    beta2 = np.where(tiny, beta1 + 10 ** rng.uniform(-7, -4, size), beta2)
    alpha, beta1, beta2 = (np.minimum(v, top).astype(dt).astype(np.float64) for v in (alpha, beta1, beta2))
    beta2 = np.maximum(beta2, beta1)
    u = r(0)
    n = np.select([u < 0.1, u < 0.2, u < 0.6],
                  [1.0, 10 ** 6, np.floor(10 ** rng.uniform(0, 6, size))],
                  1 + 10 ** rng.uniform(-3, 6, size))                    # non-integer n
    n = n.astype(dt).astype(np.float64)
    return n, alpha, beta1, beta2


@pytest.mark.parametrize("name,tol", [("Float32", 1e-3), ("Float32", 1e-5), ("Float64", 1e-8)])
def test_fuzz_bounds(name, tol):
    """0 <= L <= beta2 - beta1, finite. Slack: 2 ulp of the working type on beta2 - beta1.

    beta2 - beta1 is evaluated in float64 with a horizon beta2 (>= the type's pi/2) read as exactly
    pi/2; the kernel clips to its own rounded beta2 - beta1, at most 2 ulp above.
    """
    size = 10 ** 6
    n, alpha, beta1, beta2 = _fuzz_inputs(name, size, seed=hash((name, tol)) % 2 ** 32)
    T = _T(name)
    # check=True: valid inputs must pass validation
    L = _np(mh.L(T(n), _arr(name, alpha), _arr(name, beta1), _arr(name, beta2), method="arc", tol=tol,
                 check=True))
    top = F32_HALF_PI if name == "Float32" else HALF_PI
    b2 = np.where(beta2 >= top, HALF_PI, beta2)
    db = np.maximum(b2 - beta1, 0)
    bound = db * (1 + 2 * _ulp_eps(name))
    assert np.all(np.isfinite(L)), int(np.flatnonzero(~np.isfinite(L))[0])
    assert np.all(L >= 0)
    bad = np.flatnonzero(L > bound)
    assert bad.size == 0, (bad.size, n[bad[0]], alpha[bad[0]], beta1[bad[0]], beta2[bad[0]], L[bad[0]])
    assert np.all(L[db == 0] == 0)


def test_fuzz_L_arc_bounds():
    size = 10 ** 6
    rng = np.random.default_rng(5)
    u = rng.random(size)
    sigma = np.select([u < 0.1, u < 0.2, u < 0.3], [0.0, 1.0, 10 ** rng.uniform(-38, -3, size)],
                      rng.random(size)).astype(np.float32)
    l = np.sort(rng.uniform(0, HALF_PI, (size, 2)), axis=1).astype(np.float32)
    lam1, lam2 = l[:, 0], l[:, 1]
    lam2 = np.where(u > 0.6, np.float32(HALF_PI), lam2)
    lam1 = np.where(u > 0.9, lam2, lam1)
    n = np.where(rng.random(size) < 0.5, 1.0, 1 + 10 ** rng.uniform(-3, 6, size)).astype(np.float32)
    L = _np(mh.L_arc(mi.Float(n), mi.Float(sigma), mi.Float(lam1), mi.Float(lam2), check=True))
    assert np.all(np.isfinite(L)) and np.all(L >= 0)
    # L <= phi-span <= pi/2; lam1 = lam2 gives 0
    assert np.all(L <= np.float32(HALF_PI)) and np.all(L[lam1 == lam2] == 0)


# ---------------------------------------------------------------------------------------------
# Closed-domain values
# ---------------------------------------------------------------------------------------------

CLOSED_BETAS = [(0.0, 0.3), (0.0, HALF_PI), (0.2, 1.3), (1.0, HALF_PI), (1.5, 1.5 + 1e-6), (0.7, 0.7)]
CLOSED_NS = [1, 2, 3, 10, 1000, 10 ** 6, 2.5]


def _b2(name, b2):
    return F32_HALF_PI if (name == "Float32" and b2 == HALF_PI) else b2


@pytest.mark.parametrize("name", ["Float32", "Float64"])
@pytest.mark.parametrize("tol", [1e-3, 1e-8])
def test_alpha_zero_gives_zero(name, tol):
    T = _T(name)
    for n in CLOSED_NS:
        for b1, b2 in CLOSED_BETAS:
            assert _np(mh.L(n, T(0.0), T(b1), T(_b2(name, b2)), method="arc", tol=tol))[0] == 0, (n, b1, b2)
    assert _np(mh.L(5, 0.0, 0.1, 1.0))[0] == 0


@pytest.mark.parametrize("name", ["Float32", "Float64"])
def test_alpha_half_pi_gives_span(name):
    T = _T(name)
    eps = _ulp_eps(name)
    for top in (HALF_PI, _b2(name, HALF_PI)):       # pi/2 and, in float32, float32(pi/2)
        for n in CLOSED_NS:
            for b1, b2 in CLOSED_BETAS:
                L = _np(mh.L(n, T(top), T(b1), T(_b2(name, b2)), method="arc", tol=1e-5))[0]
                rd = lambda x: float(TYPES[name][1](x))
                span = (HALF_PI if b2 == HALF_PI else rd(b2)) - rd(b1)
                assert abs(L - span) <= 4 * eps * span, (n, b1, b2, L, span)


@pytest.mark.parametrize("name", ["Float32", "Float64"])
def test_empty_interval_gives_zero(name):
    T = _T(name)
    for n in CLOSED_NS:
        for a in (0.0, 1e-4, 0.5, HALF_PI - 1e-3, HALF_PI):
            for b in (0.0, 0.3, 1.2, HALF_PI):
                bb = T(_b2(name, b))
                assert _np(mh.L(n, T(a), bb, bb, method="arc"))[0] == 0, (n, a, b)
    assert _np(mh.L_arc(3, 0.5, 0.4, 0.4))[0] == 0


@pytest.mark.parametrize("name", ["Float32", "Float64"])
def test_n1_is_exact(name):
    """n = 1: L = sin(alpha) * (lambda2 - lambda1), independent of tol (mpmath reference)."""
    from mpmath import mp
    mp.dps = 30
    dt = TYPES[name][1]
    rng = np.random.default_rng(11)
    cases = [(a, b1, b2) for a in (1e-4, 1e-2, 0.4, 1.2, HALF_PI - 1e-4)
             for b1, b2 in [(0.0, HALF_PI), (0.0, 0.5), (0.3, 1.1), (1.5, 1.5 + 1e-6), (0.9, HALF_PI)]]
    cases += [tuple(sorted(rng.uniform(0, HALF_PI, 2))) for _ in range(20)]
    cases = [c if len(c) == 3 else (c[0] * 0.9, c[0], c[1]) for c in cases]
    a, b1, b2 = (np.array([float(dt(c[i])) for c in cases]) for i in range(3))
    hz = np.array([c[2] == HALF_PI for c in cases])
    ref = []
    for ai, b1i, b2i, h in zip(a, b1, b2, hz):
        s = mp.sin(mp.mpf(ai))
        l1 = mp.atan2(s * mp.sin(b1i), mp.cos(b1i))
        l2 = mp.pi / 2 if h else mp.atan2(s * mp.sin(b2i), mp.cos(b2i))
        ref.append(float(s * (l2 - l1)))
    top = F32_HALF_PI if name == "Float32" else HALF_PI
    b2in = np.where(hz, top, b2)
    outs = [_np(mh.L(1, _arr(name, a), _arr(name, b1), _arr(name, b2in), method="arc", tol=t))
            for t in (1e-3, 1e-5, 1e-8)]
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])
    err = rel_err(outs[0], ref)
    assert err.max() <= (1e-6 if name == "Float32" else 1e-13), (err.max(), cases[int(err.argmax())])


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------

RANGE = r"in \[0, pi/2\]"


@pytest.mark.parametrize("kwargs,match", [
    (dict(n=0), r"^n must be a number >= 1"),
    (dict(n=0.5), r"^n must be a number >= 1"),
    (dict(n=-3), r"^n must be a number >= 1"),
    (dict(n=math.inf), r"^n must be a number >= 1"),
    (dict(n=math.nan), r"^n must be a number >= 1"),
    (dict(alpha=-0.1), r"^alpha must be " + RANGE),
    (dict(alpha=1.6), r"^alpha must be " + RANGE),
    (dict(alpha=math.nan), r"^alpha must be " + RANGE),
    (dict(beta1=-1e-3), r"^beta1 must be " + RANGE),
    (dict(beta1=2.0), r"^beta1 must be " + RANGE),
    (dict(beta2=-0.5, beta1=-1.0), r"^beta1 must be " + RANGE),
    (dict(beta2=1.6), r"^beta2 must be " + RANGE),
    (dict(beta2=HALF_PI + 1e-3), r"^beta2 must be " + RANGE),
    (dict(beta2=math.inf), r"^beta2 must be " + RANGE),
    (dict(beta1=1.0, beta2=0.5), r"^beta1 must be <= beta2"),
    (dict(tol=1e-9), r"^tol must be in \[1e-08, 0.01\]"),
    (dict(tol=0.1), r"^tol must be in \[1e-08, 0.01\]"),
    (dict(tol=0.0), r"^tol must be in \[1e-08, 0.01\]"),
    (dict(method="simpson"), r"^method must be one of auto, arc"),
])
def test_bad_scalar_input(kwargs, match):
    args = dict(n=5, alpha=0.5, beta1=0.1, beta2=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        mh.L(args.pop("n"), args.pop("alpha"), args.pop("beta1"), args.pop("beta2"), **args)


@pytest.mark.parametrize("name", ["Float32", "Float64"])
@pytest.mark.parametrize("which,bad,match", [
    ("n", 0.5, r"^n must be a number >= 1, got 0\.5 at index 1"),
    ("alpha", -0.1, r"^alpha must be " + RANGE + ".* at index 1"),
    ("alpha", 1.7, r"^alpha must be " + RANGE + ".* at index 1"),
    ("alpha", math.nan, r"^alpha must be " + RANGE + ".* at index 1"),
    ("beta1", -0.2, r"^beta1 must be " + RANGE + ".* at index 1"),
    ("beta2", 1.6, r"^beta2 must be " + RANGE + ".* at index 1"),
    ("beta1", 1.5, r"^beta1 must be <= beta2.* at index 1"),
])
def test_bad_array_input(name, which, bad, match):
    T = _T(name)
    args = dict(n=T([5, 5, 5]), alpha=T([0.5, 0.5, 0.5]), beta1=T([0.1, 0.1, 0.1]), beta2=T([1.0, 1.0, 1.0]))
    v = [5.0, bad, 5.0] if which == "n" else [args[which][0], bad, args[which][0]]
    args[which] = T(v)
    with pytest.raises(ValueError, match=match):
        mh.L(args["n"], args["alpha"], args["beta1"], args["beta2"], check=True)
    # without check the kernel still returns finite numbers (garbage in, no NaN out) unless the
    # input itself is NaN
    if not math.isnan(bad):
        out = _np(mh.L(args["n"], args["alpha"], args["beta1"], args["beta2"]))
        assert np.all(np.isfinite(out))


@pytest.mark.parametrize("kwargs,match,array_match", [
    (dict(n=0.9), r"^n must be a number >= 1", None),
    (dict(sin_alpha=-0.1), r"^sin_alpha must be in \[0, 1\]", None),
    (dict(sin_alpha=1.01), r"^sin_alpha must be in \[0, 1\]", None),
    (dict(lambda1=-0.1), r"^lambda1 must be " + RANGE, None),
    (dict(lambda2=1.6), r"^lambda2 must be " + RANGE, r"^lambda2 must be in \[lambda1, pi/2\]"),
    (dict(lambda1=1.0, lambda2=0.5), r"^lambda1 must be <= lambda2", r"^lambda2 must be in \[lambda1, pi/2\]"),
    (dict(tol=1e-1), r"^tol must be in \[1e-08, 0.01\]", None),
])
def test_bad_L_arc_input(kwargs, match, array_match):
    args = dict(n=5, sin_alpha=0.5, lambda1=0.1, lambda2=1.0)
    args.update(kwargs)
    tol = args.pop("tol", 1e-5)
    pos = [args[k] for k in ("n", "sin_alpha", "lambda1", "lambda2")]
    with pytest.raises(ValueError, match=match):
        mh.L_arc(*pos, tol=tol)
    if "tol" in kwargs:
        return
    # the same through arrays with check=True (bad value in lane 1)
    good = [5, 0.5, 0.1, 1.0]
    arrs = [mi.Float([g, p, g]) for g, p in zip(good, pos)]
    with pytest.raises(ValueError, match=(array_match or match) + ".* at index 1"):
        mh.L_arc(*arrs, check=True)


def test_valid_edges_pass_validation():
    """The closed ends of every range are accepted (scalars and check=True arrays), and give the
    exact values they are about: 0 for alpha = 0 or beta1 = beta2, beta2 - beta1 for alpha = pi/2
    (sin alpha = 1: the integrand vanishes)."""
    def exact(x, expected):
        got = np.asarray(x)
        return got.dtype.type(expected), got

    for n in (1, 1.0, 10 ** 6):
        for value, expected in ((mh.L(n, 0.0, 0.0, 0.0), 0.0),
                                (mh.L(n, HALF_PI, 0.0, HALF_PI), HALF_PI),
                                (mh.L(n, HALF_PI, HALF_PI, HALF_PI), 0.0),
                                (mh.L(n, HALF_PI, 0.25, 1.0), 0.75),
                                (mh.L_arc(n, 0.0, 0.0, 0.0), 0.0),
                                (mh.L_arc(n, 1.0, 0.0, HALF_PI), HALF_PI)):
            want, got = exact(value, expected)
            assert got.shape == (1,) and got[0] == want, (n, got, expected)
    for tol in (1e-8, 1e-2):
        for L in (mh.L(3, 0.5, 0.1, 1.0, tol=tol), mh.L_arc(3, 0.5, 0.1, 1.0, tol=tol)):
            assert 0 < float(np.asarray(L)[0]) < 0.9  # inside (0, beta2 - beta1)
    F = mi.Float
    got = np.asarray(mh.L(F([1, 2]), F([0, F32_HALF_PI]), F([0, 0]),
                          F([F32_HALF_PI, F32_HALF_PI]), check=True))
    assert got.tolist() == [0.0, np.float32(F32_HALF_PI)]
    got = np.asarray(mh.L_arc(F([1, 2]), F([0, 1]), F([0, 0]), F([F32_HALF_PI, 0.5]),
                              check=True))
    assert got.tolist() == [0.0, np.float32(0.5)]


# ---------------------------------------------------------------------------------------------
# No recompilation when n or tol change
# ---------------------------------------------------------------------------------------------

def _jit_launches(fn):
    """Run ``fn``, evaluate its result, return the JIT kernels launched (KernelHistory entries)."""
    dr.kernel_history()                       # clear
    out = fn()
    dr.eval(out)
    dr.sync_thread()
    return [e for e in dr.kernel_history() if e["type"] == dr.KernelType.JIT]


@pytest.mark.parametrize("name", ["Float32", "Float64"])
def test_no_recompilation_when_n_or_tol_change(name):
    T = _T(name)
    rng = np.random.default_rng(3)
    # Inputs in Dr.Jit-allocated memory: Dr.Jit specializes kernels on whether an input pointer
    # is aligned, and arrays built from numpy buffers may or may not be (a different kernel, not
    # a recompilation caused by n or tol).
    def own(x):
        y = dr.empty(type(x), dr.width(x))
        dr.scatter(y, x, dr.arange(dr.uint32_array_t(type(x)), dr.width(x)))
        return y
    a = own(_arr(name, rng.uniform(0, HALF_PI, 1000)))
    b1 = own(_arr(name, rng.uniform(0, 0.7, 1000)))
    b2 = own(_arr(name, rng.uniform(0.7, HALF_PI, 1000)))
    n_arr = [own(T(np.full(1000, v))) for v in (3.0, 17.0, 12345.0)]
    dr.eval(a, b1, b2, *n_arr)
    old = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        # warm-up: one kernel per call signature (n a Python number / an array)
        warm = _jit_launches(lambda: mh.L(5, a, b1, b2, tol=1e-5))
        assert warm and all("cache_hit" in e for e in warm)
        _jit_launches(lambda: mh.L(n_arr[0], a, b1, b2, tol=1e-5))
        calls = [lambda: mh.L(6, a, b1, b2, tol=1e-5),
                 lambda: mh.L(1000, a, b1, b2, tol=1e-5),
                 lambda: mh.L(2.5, a, b1, b2, tol=1e-5),
                 lambda: mh.L(1, a, b1, b2, tol=1e-5),
                 lambda: mh.L(7, a, b1, b2, tol=1e-3),
                 lambda: mh.L(7, a, b1, b2, tol=1e-6),
                 lambda: mh.L(10 ** 6, a, b1, b2, tol=1e-8),
                 lambda: mh.L(9, a, b1, b2, method="auto", tol=3e-4),
                 lambda: mh.L(n_arr[1], a, b1, b2, tol=1e-2),
                 lambda: mh.L(n_arr[2], a, b1, b2, tol=1e-8)]
        for i, c in enumerate(calls):
            ks = _jit_launches(c)
            assert ks, i
            assert all(e["cache_hit"] for e in ks), (i, [e["hash"] for e in ks])
        # the check can fail: a new Python-float literal in the inputs changes the kernel
        lit = 1 + random.random() * 1e-3
        ks = _jit_launches(lambda: mh.L(5, a * lit, b1, b2, tol=1e-5))
        assert any(not e["cache_hit"] for e in ks)
        # L_arc too
        s = dr.sin(a)
        dr.eval(s)
        _jit_launches(lambda: mh.L_arc(4, s, b1, b2, tol=1e-5))
        for n, tol in ((40, 1e-3), (4000, 1e-8), (1.5, 1e-6)):
            ks = _jit_launches(lambda: mh.L_arc(n, s, b1, b2, tol=tol))
            assert ks and all(e["cache_hit"] for e in ks), (n, tol)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, old)
        dr.kernel_history()


# ---------------------------------------------------------------------------------------------
# Straight-line first nodes (arc.STRAIGHT): the same sums as the loop over every node
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["Float32", "Float64"])
@pytest.mark.parametrize("dual", [True, False])
def test_straight_line_nodes_give_the_loop_sum(name, dual, monkeypatch):
    """The kernel with its first ``STRAIGHT_NODES`` nodes evaluated before the node loop (masked
    by i < M) returns L bit for bit equal to the kernel with every node in the loop
    (``STRAIGHT = False``), in both node loops (the dual form on and off), on lanes whose orders
    run from 0 (trivial) through 1 (all in straight-line code) to 2 and more (both parts),
    at tol 1e-3, 1e-5 and 1e-8. A wrong index, a missing mask or a node counted twice fails."""
    T = _T(name)
    rng = np.random.default_rng(11)
    N = 20000
    n = np.where(rng.random(N) < 0.8, rng.integers(2, 3000, N), rng.uniform(1.5, 400, N))
    sigma = np.where(rng.random(N) < 0.6, np.exp(rng.uniform(np.log(1e-4), 0, N)) / np.sqrt(n),
                     rng.uniform(0, 1, N))
    lam1 = np.where(rng.random(N) < 0.5, 0.0, rng.uniform(0, HALF_PI, N) * rng.random(N))
    lam2 = np.where(rng.random(N) < 0.6, HALF_PI, rng.uniform(lam1, HALF_PI))
    short = rng.random(N) < 0.15                    # short intervals: orders 1 and 2
    lam2 = np.where(short, np.minimum(lam1 + rng.uniform(0, 0.5, N) / np.sqrt(n + 1), HALF_PI), lam2)
    args = [_arr(name, v) for v in (n, np.minimum(sigma, 1), lam1, lam2)]
    monkeypatch.setattr(arc, "DUAL_FORM", dual)
    orders = {}
    real = {f: getattr(arc, f) for f in ("_gauss_sum", "_gauss_sum_dual")}

    def capture(fn):
        def wrapped(T_, M, *a):
            orders["M"] = M                     # each lane's order (with the dual form's nodes)
            return fn(T_, M, *a)
        return wrapped
    for f, fn in real.items():
        monkeypatch.setattr(arc, f, capture(fn))
    S = arc.STRAIGHT_NODES
    counts = np.zeros(S + 2, np.int64)              # lanes of order 0, 1, ..., S, > S over the tols
    for tol in (1e-3, 1e-5, 1e-8):
        orders.clear()
        straight = mh.L_arc(*args, tol=tol)
        dr.eval(straight, orders["M"])
        M = np.array(orders["M"])
        monkeypatch.setattr(arc, "STRAIGHT", False)
        loop = mh.L_arc(*args, tol=tol)
        monkeypatch.setattr(arc, "STRAIGHT", True)
        np.testing.assert_array_equal(np.array(straight), np.array(loop))
        counts += np.bincount(np.minimum(M, S + 1), minlength=S + 2)
    assert S >= 1 and all(counts > 300), counts
