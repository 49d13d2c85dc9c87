"""Kernel benchmark: throughput and accuracy of every ``mitsuba_hintegral.L`` method (llvm_ad_rgb).

What is measured (``python benchmarks/kernel_bench.py [--quick]``, or through ``run.py``):

* Throughput in L per second = lanes / kernel time, the kernel time being the sum of the
  ``execution_time`` of the kernels ``dr.kernel_history()`` records for one evaluated call, after a
  warm-up call (min and median over repetitions), on 2^22 Float32 lanes.
* Three input mixes (:func:`make_mix`): (a) ``uniform`` over the domain, (b) ``render`` -- what
  the renderer feeds the kernel: mostly small alpha sqrt(n), intervals starting at the foot point
  (beta1 = 0) and ending at the horizon (beta2 = pi/2), and (c) ``benign``: alpha sqrt(n) >= 0.7,
  n >= 20, where fixed-order rules in phi converge (for the G-vs-C comparison of the note).
* Accuracy of each row: max and mean |L / L_ref - 1| over all lanes. L_ref is ``method='arc'`` in
  Float64 at tol 1e-8 on the float32-rounded inputs (the "fine reference"), itself checked on a
  subset against the independent positive-term sums of ``tests/helpers/oracles.py`` (reported).
* Mean integrand evaluations per L. For 'arc' the kernel does not report its per-lane Gauss order,
  so :func:`arc_numpy` re-implements the rule of ``kernel/arc.py`` in numpy float64 (reading the
  calibrated thresholds of ``kernel/arc_rule.py``) and counts the nodes per lane; its values are
  compared with the kernel's (reported as ``numpy_vs_kernel``), which shows that it makes the same
  decisions. For 'paper' the branch per lane comes from ``kernel.paper.branch`` and the Gauss order
  from Table 1's thresholds; closed-form and series lanes evaluate no integrand (their loop terms
  are not counted), their shares are listed. Fixed rules: M.
* What a user would otherwise write: the same arc rule and fixed 8-point Gauss in phi in numpy
  float64 (single-threaded), and ``scipy.integrate.quad`` per point on a small subset, extrapolated.
* Roofline: a kernel that evaluates S_m(D) = -expm1(m log1p(-D)) / D once per lane (and one that
  also forms D = sigma^2 + k^2 sin^2 lambda, the full arc integrand), the same with the Float32
  polynomial functions the node loop uses (``arc.S_fast``, ``_jit.sin_arc``), and the ratio of
  'arc''s time per integrand evaluation to them.
* ``L_arc`` against two bare 8-node rules timed in the same run: with the integrand as the
  yardstick was first timed, and with the node loop's fast integrand (the stricter one).
* The note's G-vs-C claim (T_C ~ 2.2 T_G) at equal M and at equal accuracy, on mix (c).
* ``kernel_error.png``: log10 relative error over (alpha, n) for (0, pi/2), reference
  (pi/2) I_{sin^2 alpha}(1/2, (n+1)/2) (scipy ``betainc``), for 'paper' and 'arc'.
"""
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

HP = math.pi / 2
F32_HP = np.float32(HP)                       # > pi/2: the kernel's horizon value
F32_BELOW_HP = np.nextafter(F32_HP, np.float32(0))
#: Phong exponents of the mixes: 48 log-spaced integers in [1, 2000].
NS = np.unique(np.round(np.geomspace(1, 2000, 48))).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------

def make_mix(kind, N, seed=1):
    """Inputs (float64 arrays n, alpha, beta1, beta2 and bool horizon) of one mix.

    uniform: n from NS, alpha ~ U(0, pi/2), (beta1, beta2) the sorted pair of two U(0, pi/2).
    render:  n from NS with n >= 2; alpha = u / sqrt(n), u log-uniform in [1e-3, 1] for 70 % of
             lanes, else alpha ~ U(0, pi/2); beta1 = 0 for half the lanes, else U(0, pi/2);
             beta2 = pi/2 (horizon) for 70 %, else U(beta1, pi/2).
    benign:  n from NS with n >= 20; alpha sqrt(n) log-uniform in [0.7, 10], alpha <= 1.5;
             beta1 = 0 or U(0, pi/2), beta2 = pi/2 or U(beta1, pi/2) (each half the lanes).
    """
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        n = rng.choice(NS, N)
        alpha = rng.uniform(0, HP, N)
        b = np.sort(rng.uniform(0, HP, (N, 2)), axis=1)
        b1, b2, hor = b[:, 0], b[:, 1], np.zeros(N, bool)
    elif kind == "render":
        n = rng.choice(NS[NS >= 2], N)
        u = np.exp(rng.uniform(np.log(1e-3), 0, N))
        alpha = np.where(rng.random(N) < 0.7, u / np.sqrt(n), rng.uniform(0, HP, N))
        b1 = np.where(rng.random(N) < 0.5, 0.0, rng.uniform(0, HP, N))
        hor = rng.random(N) < 0.7
        b2 = np.where(hor, HP, rng.uniform(b1, HP))
    elif kind == "benign":
        n = rng.choice(NS[NS >= 20], N)
        x = np.exp(rng.uniform(np.log(0.7), np.log(10), N))
        alpha = np.minimum(x / np.sqrt(n), 1.5)
        b1 = np.where(rng.random(N) < 0.5, 0.0, rng.uniform(0, HP, N))
        hor = rng.random(N) < 0.5
        b2 = np.where(hor, HP, rng.uniform(b1, HP))
    else:
        raise ValueError(kind)
    return round_to_f32(dict(n=n, alpha=alpha, beta1=b1, beta2=b2, horizon=hor))


def round_to_f32(mix):
    """Round the angles to float32 (what the kernel sees) and return them as float64.

    Non-horizon beta2 and alpha stay below float32(pi/2) (which the kernel reads as the horizon);
    horizon lanes get beta2 = pi/2 exactly.
    """
    hor = mix["horizon"] | (mix["beta2"] >= HP)
    r = lambda x: np.minimum(x, F32_BELOW_HP).astype(np.float32).astype(np.float64)
    b1 = r(mix["beta1"])
    b2 = np.where(hor, HP, np.maximum(r(mix["beta2"]), b1))
    return dict(n=mix["n"], alpha=r(mix["alpha"]), beta1=b1, beta2=b2, horizon=hor)


def subset(mix, idx):
    """The lanes ``idx`` of a mix."""
    return {k: v[idx] for k, v in mix.items()}


def to_jit(mi, mix, double=False):
    """Evaluated Dr.Jit arrays (n, alpha, beta1, beta2) of a mix; float32 horizon = float32(pi/2)."""
    import drjit as dr
    T = mi.Float64 if double else mi.Float
    b2 = np.where(mix["horizon"], HP if double else float(F32_HP), mix["beta2"])
    args = tuple(T(np.ascontiguousarray(x, dtype=np.float64 if double else np.float32))
                 for x in (mix["n"], mix["alpha"], mix["beta1"], b2))
    dr.eval(*args)
    return args


# ---------------------------------------------------------------------------------------------
# References and errors
# ---------------------------------------------------------------------------------------------

def fine_reference(mi, mh, mix):
    """L in Float64 by 'arc' at tol 1e-8 (numpy float64)."""
    n, a, b1, b2 = to_jit(mi, mix, double=True)
    return np.array(mh.L(n, a, b1, b2, method="arc", tol=1e-8), dtype=np.float64)


def check_reference(mix, ref, count, seed=2):
    """Max relative difference of ``ref`` from tests/helpers/oracles.L_sum on ``count`` random lanes."""
    try:
        sys.path.insert(0, os.path.join(_util.ROOT, "tests"))
        from helpers.oracles import L_sum
    except ImportError as e:  # pragma: no cover - oracle module missing
        return {"error": f"tests/helpers/oracles.py unavailable: {e}"}
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(ref), min(count, len(ref)), replace=False)
    s = subset(mix, idx)
    worst = 0.0
    for n in np.unique(s["n"]):
        j = s["n"] == n
        o = L_sum(int(n), s["alpha"][j], s["beta1"][j], s["beta2"][j], s["horizon"][j])
        worst = max(worst, float(np.max(rel_err(ref[idx][j], o))))
    return {"lanes": int(len(idx)), "max_rel_diff_vs_oracle": worst}


def rel_err(y, ref):
    """|y / ref - 1| (ref > 0), |y| where ref == 0."""
    y = np.asarray(y, dtype=np.float64)
    safe = np.where(ref > 0, ref, 1.0)
    return np.where(ref > 0, np.abs(y - ref) / safe, np.abs(y))


def err_stats(y, ref):
    e = rel_err(y, ref)
    e = np.where(np.isfinite(e), e, np.inf)
    return {"max_rel_err": float(np.max(e)), "mean_rel_err": float(np.mean(np.minimum(e, 1e30)))}


# ---------------------------------------------------------------------------------------------
# numpy float64 implementations (what a user would write) and evaluation counters
# ---------------------------------------------------------------------------------------------

def _gauss_table(symmetric, mmax):
    """Padded node/weight tables [M, i] of the general (on (0, 1)) or symmetric Gauss rules."""
    T = np.zeros((mmax + 1, mmax))
    W = np.zeros((mmax + 1, mmax))
    for M in range(1, mmax + 1):
        if symmetric:
            x, w = np.polynomial.legendre.leggauss(2 * M)
            t, w = x[x > 0], w[x > 0]
        else:
            x, w = np.polynomial.legendre.leggauss(M)
            t, w = (x + 1) / 2, w / 2
        T[M, :M], W[M, :M] = t, w
    return T, W


def _order(x, thresholds):
    """Gauss order per lane: 1 + the number of thresholds that x exceeds."""
    M = np.ones(x.shape, np.int64)
    for X in thresholds:
        M += x > X
    return M


def arc_numpy(mix, tol):
    """The arc-length rule of ``kernel/arc.py`` in numpy float64. Returns (L, nodes per lane).

    Same pieces as the kernel: n = 1 exact, trivial cutoff f(beta1) <= delta, cut at lambda_c with
    the exact tail, Gauss order from x = h sqrt(n + 1) and the calibrated thresholds, the
    symmetric half rule when lambda1 = 0, and the dual form (foot and split lanes) where its
    calibrated bounds hold and it needs fewer nodes.
    """
    from scipy.special import gammaln
    from mitsuba_hintegral.kernel import arc as arc_mod
    from mitsuba_hintegral.kernel import arc_rule
    lvl = arc_mod.level(tol)
    log_delta = math.log(arc_rule.DELTA[lvl])
    n1 = mix["n"] + 1
    m = n1 / 2
    hor = mix["horizon"]
    sigma, k = np.sin(mix["alpha"]), np.maximum(np.cos(mix["alpha"]), 0)
    sb1, cb1 = np.sin(mix["beta1"]), np.cos(mix["beta1"])
    sb2, cb2 = np.where(hor, 1.0, np.sin(mix["beta2"])), np.where(hor, 0.0, np.cos(mix["beta2"]))
    dphi = mix["beta2"] - mix["beta1"]
    lam1 = np.arctan2(sigma * sb1, cb1)
    dlam = np.where(hor, HP - lam1,
                    np.arctan2(sigma * np.sin(dphi), cb1 * cb2 + sigma ** 2 * sb1 * sb2))
    lam2 = lam1 + dlam
    c1 = np.maximum(np.cos(lam1), 0)
    c2, s2 = np.where(hor, 0.0, np.cos(lam2)), np.where(hor, 1.0, np.sin(lam2))
    with np.errstate(divide="ignore", invalid="ignore"):
        exact1 = n1 == 2
        trivial = (n1 * (np.log(k) + np.log(c1)) <= log_delta) & ~exact1
        ell = log_delta / n1 - np.log(k)
    lamc = np.where(ell < 0, 2 * np.arcsin(np.sqrt(np.maximum(-np.expm1(np.minimum(ell, 0)) / 2, 0))), 0)
    cut = (lam2 > lamc) & (dlam > lamc / 4) & ~trivial
    h = np.where(cut, np.maximum(lamc - lam1, 0), dlam)
    sym = lam1 == 0
    x = h * np.sqrt(n1)
    M = np.where(sym, _order(x, arc_rule.SYMMETRIC[lvl][:-1]), _order(x, arc_rule.GENERAL[lvl][:-1]))
    active = ~trivial & ~exact1 & (sigma > 0) & (h > 0)
    M = np.where(active, M, 0)
    # the dual form (kernel/arc.py, docs/design.md §2.12)
    y, x1 = sigma * np.sqrt(n1), lam1 * np.sqrt(n1)
    Md = np.where(sym, _order(y, arc_rule.DUAL_CUT[lvl][:-1]), _order(y, arc_rule.DUAL_SPLIT[lvl][:-1]))
    Ms = np.where(sym, 0, _order(x1, arc_rule.SYMMETRIC_SPLIT[lvl][:-1]))
    ymax = np.where(sym, arc_rule.DUAL_Y_MAX[lvl], arc_rule.SPLIT_Y_MAX[lvl])
    split_ok = sym | ((x1 <= arc_rule.SPLIT_X1) & (lam1 <= lamc / 2))
    dual = (active & ((lam2 > lamc) | hor) & (sigma <= arc_rule.DUAL_SIGMA_MAX) & (y <= ymax)
            & split_ok & (Md + Ms < M))
    acc = _arc_gauss_sum(np.where(dual, 0, M), sym, m, sigma ** 2, k ** 2, lam1, h)
    acc01 = _arc_gauss_sum(np.where(dual, Ms, 0), np.ones_like(sym), m, sigma ** 2, k ** 2, 0 * lam1, lam1)
    acc_d = _dual_gauss_sum(np.where(dual, Md, 0), m, sigma ** 2)
    tail = np.where(cut, np.arctan2(sigma * np.sin(lam2 - lamc),
                                    sigma ** 2 * np.cos(lamc) * c2 + np.sin(lamc) * s2), 0)
    L = sigma * h * acc + tail
    C = np.sqrt(np.pi) * np.exp(gammaln(m + 0.5) - gammaln(m))
    L = np.where(dual, sigma * (C * acc_d - lam1 * acc01) - np.arctan2(sigma * c2, s2), L)
    L = np.where(exact1, sigma * dlam, L)
    L = np.where(trivial, dphi, L)
    return np.clip(L, 0, dphi), np.where(dual, Md + Ms, M)


def _dual_gauss_sum(M, m, sig2):
    """sum_i w_i (1 - sigma^2 t_i^2)^(m-1) over the first M[lane] nodes of the symmetric rule."""
    mmax = int(M.max(initial=0))
    acc = np.zeros(M.shape)
    if mmax == 0:
        return acc
    T, W = _gauss_table(True, mmax)
    for i in range(mmax):
        j = np.nonzero(M > i)[0]
        t = T[M[j], i]
        acc[j] += W[M[j], i] * np.exp((m[j] - 1) * np.log1p(-sig2[j] * t * t))
    return acc


def _arc_gauss_sum(M, sym, m, sig2, k2, lam1, h):
    """sum_i w_i S_m(sigma^2 + k^2 sin^2(lam1 + h t_i)) over the first M[lane] nodes."""
    mmax = int(M.max(initial=0))
    acc = np.zeros(M.shape)
    if mmax == 0:
        return acc
    tabs = [_gauss_table(False, mmax), _gauss_table(True, mmax)]
    for i in range(mmax):
        j = np.nonzero(M > i)[0]
        s = sym[j].astype(int)
        t = np.where(s == 1, tabs[1][0][M[j], i], tabs[0][0][M[j], i])
        w = np.where(s == 1, tabs[1][1][M[j], i], tabs[0][1][M[j], i])
        sl = np.sin(lam1[j] + h[j] * t)
        D = np.minimum(sig2[j] + k2[j] * sl * sl, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            S = np.where(D > 1e-300, -np.expm1(m[j] * np.log1p(-D)) / D, m[j])
        acc[j] += w * S
    return acc


def gauss_phi_numpy(mix, M):
    """Fixed M-point Gauss-Legendre in phi, textbook form (beta2 - beta1) - sum w f, float64."""
    x, w = np.polynomial.legendre.leggauss(M)
    b1, db = mix["beta1"], mix["beta2"] - mix["beta1"]
    t2 = np.tan(mix["alpha"]) ** 2
    m = (mix["n"] + 1) / 2
    total = np.zeros_like(b1)
    for xi, wi in zip(x, w):
        c = np.cos(b1 + db * (xi + 1) / 2) ** 2
        total += wi / 2 * (c / (t2 + c)) ** m
    return db - db * total


def quad_per_point(mix, count, seed=3):
    """scipy.integrate.quad of 1 - f over [beta1, beta2] per point (epsrel 1e-6, epsabs 0).

    Returns (seconds per point, lane indices, values).
    """
    from scipy.integrate import quad
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(mix["n"]), min(count, len(mix["n"])), replace=False)
    out = np.empty(len(idx))
    t0 = time.perf_counter()
    for o, i in enumerate(idx):
        t2, m = math.tan(mix["alpha"][i]) ** 2, (mix["n"][i] + 1) / 2

        def g(phi, t2=t2, m=m):
            c = math.cos(phi) ** 2
            return -math.expm1(m * math.log1p(-t2 / (t2 + c))) if t2 + c > 0 else 1.0
        out[o] = quad(g, mix["beta1"][i], mix["beta2"][i], epsabs=0, epsrel=1e-6, limit=200)[0]
    return (time.perf_counter() - t0) / len(idx), idx, out


def paper_nodes(dr, mi, mix, jit_args):
    """Integrand evaluations per lane of 'paper' (Gauss branches only) and its branch shares."""
    from mitsuba_hintegral.kernel import paper
    n, a, b1, b2 = jit_args
    hor = mi.Bool(mix["horizon"])
    dbeta = mi.Float(np.float32(mix["beta2"] - mix["beta1"]))
    code = np.array(paper.branch(n, a, b1, b2, dbeta, hor), dtype=np.int64)
    x = mix["alpha"] * np.sqrt(mix["n"])

    def order(orders):
        M = np.full(x.shape, orders[-1])
        for Mi in reversed(orders[:-1]):
            M = np.where(x > paper.A_M[Mi], Mi, M)
        return M
    names = list(paper.BRANCHES)
    nodes = np.where(code == names.index("gauss 4-12"), order((4, 8, 12)), 0)
    nodes = np.where(code == names.index("gauss 16-24"), order((16, 20, 24)), nodes)
    shares = {b: float(np.mean(code == i)) for i, b in enumerate(names)}
    return nodes, shares


# ---------------------------------------------------------------------------------------------
# The arc-length entry point and the bare 8-node rule (issue 10's yardstick)
# ---------------------------------------------------------------------------------------------

def arc_inputs(mix):
    """(n, sigma, lambda1, lambda2) float64 numpy of a mix, tan(lambda) = sigma tan(beta)."""
    sigma = np.sin(mix["alpha"])
    lam1 = np.arctan2(sigma * np.sin(mix["beta1"]), np.cos(mix["beta1"]))
    lam2 = np.where(mix["horizon"], HP,
                    np.arctan2(sigma * np.sin(mix["beta2"]), np.cos(mix["beta2"])))
    return mix["n"], sigma, lam1, np.maximum(lam2, lam1)


def arc_jit(mi, mh, mix):
    """Evaluated Float32 (n, sigma, lambda1, lambda2) of a mix (horizon = float32(pi/2)) and the
    Float64 reference L_arc at tol 1e-8 on exactly these float32 values."""
    import drjit as dr
    n, sigma, lam1, lam2 = arc_inputs(mix)
    f32 = lambda v: np.ascontiguousarray(v, dtype=np.float32)
    sigma, lam1 = f32(sigma), f32(lam1)
    lam2 = np.maximum(f32(np.minimum(lam2, F32_BELOW_HP)), lam1)
    hor = mix["horizon"]
    F64 = mi.Float64
    ref = np.array(mh.L_arc(F64(n), F64(sigma.astype(np.float64)), F64(lam1.astype(np.float64)),
                            F64(np.where(hor, HP, lam2.astype(np.float64))), tol=1e-8), dtype=np.float64)
    args = tuple(mi.Float(f32(v)) for v in (n, sigma, lam1, np.where(hor, F32_HP, lam2)))
    dr.eval(*args)
    return args, ref


def bare_g8(dr, T, n1, sigma, lam1, lam2, fast=False):
    """8-point Gauss-Legendre on [lambda1, lambda2] of sigma S_m(sigma^2 + k^2 sin^2 lambda).

    Nodes and weights as literals, no trivial test, no cut, no tail, no loop: 8 integrand
    evaluations and the least setup (m, k^2, sigma^2, h). Not accurate (the yardstick of issue 10).
    ``fast=False``: the integrand as the yardstick was first timed (``kernel.arc.S``, ``dr.sin``);
    ``fast=True``: with the Float32 polynomial versions the shipped node loop uses
    (``kernel.arc.S_fast``, ``kernel._jit.sin_arc``), the stricter yardstick.
    """
    from mitsuba_hintegral.kernel.arc import S, S_fast
    from mitsuba_hintegral.kernel._jit import sin_arc
    sin = sin_arc if fast else dr.sin
    if fast:
        S = S_fast
    x, w = np.polynomial.legendre.leggauss(8)
    m = n1 * 0.5
    k2 = (1 - sigma) * (1 + sigma)
    sig2 = sigma * sigma
    h = lam2 - lam1
    acc = T(0)
    for xi, wi in zip(x, w):
        sl = sin(dr.fma(h, float((xi + 1) / 2), lam1))
        acc = dr.fma(float(wi / 2), S(m, dr.fma(k2, sl * sl, sig2)), acc)
    return sigma * h * acc


NO_DUAL = "L_arc tol 1e-5 without the dual form"
NO_STRAIGHT = "L_arc tol 1e-5 with every node in the loop (the kernel before the straight-line nodes)"
NO_WORD = ("L_arc tol 1e-5 with every node in the loop and the 2-vector packet gather "
           "(the kernel before the 64-bit one)")
BARE = "bare G8 (arc-length, 8 nodes, no cut/tail)"


def traced_without(module, flag, fn):
    """``fn()`` traced with the kernel's switch ``module.flag`` (read when a kernel is traced) off;
    the switch's previous value is restored after."""
    old = getattr(module, flag)
    setattr(module, flag, False)
    try:
        return fn()
    finally:
        setattr(module, flag, old)


def without_dual(fn):
    """``fn()`` traced with the arc kernel's dual form (docs/design.md §2.12) switched off."""
    from mitsuba_hintegral.kernel import arc
    return traced_without(arc, "DUAL_FORM", fn)


def without_straight(fn):
    """``fn()`` traced with every node of a lane's rule in the node loop (``kernel.arc.STRAIGHT``
    off: no straight-line first nodes, docs/design.md §2.10, "The first node before the loop")."""
    from mitsuba_hintegral.kernel import arc
    return traced_without(arc, "STRAIGHT", fn)


def without_word_gather(fn):
    """``fn()`` traced with the node reads by the 2-vector packet gather instead of one 64-bit
    gather (``kernel.gauss.WORD_GATHER``, docs/design.md §2.10)."""
    from mitsuba_hintegral.kernel import gauss
    return traced_without(gauss, "WORD_GATHER", fn)

BARE_FAST = "bare G8, fast integrand (S_fast, sin_arc)"


def arc_entry_rows(dr, mi, mh, mix, reps):
    """L_arc at tol 1e-3/1e-5/1e-6 against the bare 8-node rule, timed interleaved on one mix."""
    args, ref = arc_jit(mi, mh, mix)
    n, s, l1, l2 = args
    n1 = n + 1
    dr.eval(n1)
    fns = {f"L_arc tol {t:g}": (lambda t=t: mh.L_arc(n, s, l1, l2, tol=t)) for t in (1e-3, 1e-5, 1e-6)}
    fns[NO_DUAL] = lambda: without_dual(lambda: mh.L_arc(n, s, l1, l2, tol=1e-5))
    fns[NO_STRAIGHT] = lambda: without_straight(lambda: mh.L_arc(n, s, l1, l2, tol=1e-5))
    fns[NO_WORD] = lambda: without_straight(lambda: without_word_gather(
        lambda: mh.L_arc(n, s, l1, l2, tol=1e-5)))
    fns[BARE] = lambda: bare_g8(dr, mi.Float, n1, s, l1, l2)
    fns[BARE_FAST] = lambda: bare_g8(dr, mi.Float, n1, s, l1, l2, fast=True)
    load0 = os.getloadavg()[0]
    stats, outs = _util.time_group(fns, reps)
    N = len(ref)
    bare, fast = stats[BARE], stats[BARE_FAST]
    rows = [{"label": k, **st, "L_per_s": N / st["kernel_s_min"],
             "time_over_bare_min": st["kernel_s_min"] / bare["kernel_s_min"],
             "time_over_bare_median": st["kernel_s_median"] / bare["kernel_s_median"],
             "time_over_bare_fast_min": st["kernel_s_min"] / fast["kernel_s_min"],
             "time_over_bare_fast_median": st["kernel_s_median"] / fast["kernel_s_median"],
             **err_stats(np.array(outs[k], dtype=np.float64), ref)} for k, st in stats.items()]
    return {"rows": rows, "load_avg_before": load0, "load_avg_after": os.getloadavg()[0]}


# ---------------------------------------------------------------------------------------------
# Timed rows
# ---------------------------------------------------------------------------------------------

#: (label, method, keyword arguments of mitsuba_hintegral.L) of the main tables.
ROWS = [("arc tol 1e-3", "arc", {"tol": 1e-3}),
        ("arc tol 1e-5", "arc", {"tol": 1e-5}),
        ("arc tol 1e-6", "arc", {"tol": 1e-6}),
        ("paper", "paper", {}),
        ("G4 (gauss, M=4)", "gauss", {"order": 4}),
        ("G8", "gauss", {"order": 8}),
        ("G12", "gauss", {"order": 12}),
        ("G24", "gauss", {"order": 24}),
        ("C8 precomputed", "chebyshev", {"order": 8, "chebyshev_precomputed": True}),
        ("C8 per-call coeffs", "chebyshev", {"order": 8, "chebyshev_precomputed": False})]


def has_precomputed_kw(mh):
    import inspect
    return "chebyshev_precomputed" in inspect.signature(mh.L).parameters


def jit_row(mh, args, method, kw, reps):
    """Time one ``mh.L`` call on evaluated inputs; (stats, numpy result)."""
    stats, outs = jit_rows(mh, args, {"row": (method, kw)}, reps)
    return stats["row"], outs["row"]


def jit_rows(mh, args, rows, reps, extra=None):
    """Time ``mh.L`` rows {name: (method, kw)} (plus ``extra`` callables) interleaved.

    Returns ({name: stats}, {name: numpy result}).
    """
    n, a, b1, b2 = args
    fns = {name: (lambda m=m, kw=kw: mh.L(n, a, b1, b2, method=m, **kw))
           for name, (m, kw) in rows.items()}
    fns.update(extra or {})
    stats, outs = _util.time_group(fns, reps)
    return stats, {k: np.array(v, dtype=np.float64) for k, v in outs.items() if k in rows}


#: SIMD width assumed for the packet-effective evaluation count (Dr.Jit's LLVM backend runs 16
#: float32 lanes per packet on AVX-512, 8 on AVX2): a packet loops until its largest M is done.
SIMD = 16


def packet_evals(M, width=SIMD):
    """Mean over lanes of the largest M within each packet of ``width`` consecutive lanes."""
    k = len(M) // width * width
    return float(np.mean(np.max(M[:k].reshape(-1, width), axis=1)))


def evals_per_lane(method, kw, mix, arc_counts, paper_counts):
    if method == "arc":
        return float(np.mean(arc_counts[kw["tol"]]))
    if method == "paper":
        return float(np.mean(paper_counts))
    return float(kw["order"])


def bench_mix(dr, mi, mh, kind, N, reps, cfg):
    """All rows of one mix: Dr.Jit methods, numpy, scipy quad."""
    t0 = time.perf_counter()
    mix = make_mix(kind, N)
    args = to_jit(mi, mix)
    ref = fine_reference(mi, mh, mix)
    out = {"mix": kind, "lanes": N, "reference": "arc Float64 tol 1e-8",
           "reference_check": check_reference(mix, ref, cfg["oracle_lanes"])}
    arc_counts, arc_np_vals = {}, {}
    sub = np.arange(min(N, cfg["numpy_lanes"]))
    for tol in (1e-3, 1e-5, 1e-6):
        Lnp, M = arc_numpy(mix, tol)
        arc_counts[tol], arc_np_vals[tol] = M, Lnp
    pn, shares = paper_nodes(dr, mi, mix, args)
    out["paper_branch_shares"] = shares
    rows, paper_err = [], None
    todo = {}
    for label, method, kw in ROWS:
        if "chebyshev_precomputed" in kw and not has_precomputed_kw(mh):
            continue
        todo[label] = (method, kw)
    stats, ys = jit_rows(mh, args, todo, reps, extra=roofline_kernels(dr, mi, N))
    out["roofline"] = roofline(stats, N)
    for label, method, kw in ROWS:
        if label not in todo:
            rows.append({"label": label, "skipped": "L has no chebyshev_precomputed yet"})
            continue
        y = ys[label]
        row = {"label": label, "method": method, "kw": kw, **stats[label],
               "L_per_s": N / stats[label]["kernel_s_min"],
               "evals_per_L": evals_per_lane(method, kw, mix, arc_counts, pn), **err_stats(y, ref)}
        if method == "arc":
            row["numpy_vs_kernel_max_rel_diff"] = float(np.max(rel_err(arc_np_vals[kw["tol"]], y)))
            row["packet_evals_per_L"] = packet_evals(arc_counts[kw["tol"]])
        if method == "paper":
            paper_err = rel_err(y, ref)
            row["packet_evals_per_L"] = packet_evals(pn)
        rows.append(row)
        if method == "arc":
            out["roofline"]["arc"].append(arc_vs_roofline(out["roofline"], row, N))
    out["rows"] = rows
    out["arc_entry"] = arc_entry_rows(dr, mi, mh, mix, reps)
    out["numpy"] = numpy_rows(subset(mix, sub), ref[sub], reps)
    out["scipy_quad"] = scipy_row(mix, ref, cfg["quad_points"])
    out["paper_reachable"] = paper_reachable(mi, mh, mix, ref, paper_err, reps)
    out["seconds"] = time.perf_counter() - t0
    return out


def numpy_rows(mix, ref, reps):
    """numpy float64 arc rule (tol 1e-5) and G8-in-phi on a subset (single-threaded)."""
    rows = []
    N = len(ref)
    for label, fn, ev in (("numpy arc tol 1e-5", lambda: arc_numpy(mix, 1e-5), None),
                          ("numpy G8 in phi", lambda: gauss_phi_numpy(mix, 8), 8.0)):
        stats, y = _util.time_wall(fn, max(1, reps - 1))
        if isinstance(y, tuple):
            y, M = y
            ev = float(np.mean(M))
        rows.append({"label": label, "lanes": N, **stats, "L_per_s": N / stats["wall_s_min"],
                     "evals_per_L": ev, **err_stats(y, ref)})
    return rows


def scipy_row(mix, ref, count):
    per_point, idx, y = quad_per_point(mix, count)
    return {"label": f"scipy quad per point ({len(idx)} pts, extrapolated)", "points": int(len(idx)),
            "s_per_point": per_point, "L_per_s": 1 / per_point, **err_stats(y, ref[idx])}


def paper_reachable(mi, mh, mix, ref, paper_err, reps):
    """'arc' tol 1e-3 vs 'paper' on the lanes where 'paper' reaches 1e-3 (equal accuracy)."""
    if paper_err is None:
        return None
    keep = np.nonzero(paper_err <= 1e-3)[0]
    if len(keep) < 1024:
        return {"lanes": int(len(keep))}
    s = subset(mix, keep)
    args = to_jit(mi, s)
    res = {"lanes": int(len(keep)), "share": len(keep) / len(ref)}
    rows = {"paper": ("paper", {}), "arc tol 1e-3": ("arc", {"tol": 1e-3}),
            "arc tol 1e-5": ("arc", {"tol": 1e-5})}
    stats, ys = jit_rows(mh, args, rows, reps)
    for label in rows:
        res[label] = {**stats[label], "L_per_s": len(keep) / stats[label]["kernel_s_min"],
                      **err_stats(ys[label], ref[keep])}
    res["speedup_arc1e-3_over_paper"] = res["paper"]["kernel_s_min"] / res["arc tol 1e-3"]["kernel_s_min"]
    return res


# ---------------------------------------------------------------------------------------------
# Roofline and G vs C
# ---------------------------------------------------------------------------------------------

def roofline_kernels(dr, mi, N):
    """Callables evaluating S_m(D) once per lane, and the full arc integrand once per lane, with
    the general functions (``arc.S``, ``dr.sin``) and with the Float32 polynomial versions the
    node loop uses (``arc.S_fast``, ``_jit.sin_arc``)."""
    from mitsuba_hintegral.kernel import S
    from mitsuba_hintegral.kernel.arc import S_fast
    from mitsuba_hintegral.kernel._jit import sin_arc
    rng = np.random.default_rng(5)
    m = mi.Float(np.float32((rng.choice(NS, N) + 1) / 2))
    D = mi.Float(np.float32(rng.uniform(1e-6, 1, N)))
    lam = mi.Float(np.float32(rng.uniform(0, HP, N)))
    sig = mi.Float(np.float32(rng.uniform(0, 1, N)))
    dr.eval(m, D, lam, sig)

    def integrand():
        sl = dr.sin(lam)
        return S(m, dr.fma(1 - sig * sig, sl * sl, sig * sig))
    def integrand_fast():
        sl = sin_arc(lam)
        return S_fast(m, dr.fma(1 - sig * sig, sl * sl, sig * sig))
    return {"roofline S(D)": lambda: S(m, D), "roofline integrand": integrand,
            "roofline S_fast(D)": lambda: S_fast(m, D), "roofline integrand (fast)": integrand_fast}


def roofline(stats, N):
    """Per-evaluation times of the roofline kernels (timed with the mix's rows)."""
    t_s = stats["roofline S(D)"]["kernel_s_min"] / N
    t_f = stats["roofline integrand"]["kernel_s_min"] / N
    out = {"S_ns_per_eval": t_s * 1e9, "S_evals_per_s": 1 / t_s,
           "integrand_ns_per_eval": t_f * 1e9, "integrand_evals_per_s": 1 / t_f, "arc": []}
    if "roofline integrand (fast)" in stats:
        out["S_fast_ns_per_eval"] = stats["roofline S_fast(D)"]["kernel_s_min"] / N * 1e9
        out["integrand_fast_ns_per_eval"] = stats["roofline integrand (fast)"]["kernel_s_min"] / N * 1e9
    return out


def arc_vs_roofline(rf, row, N):
    """'arc' time per evaluation against the roofline kernels."""
    ns_L = row["kernel_s_min"] / N * 1e9
    per_eval = ns_L / max(row["evals_per_L"], 1e-9)
    return {"label": row["label"], "evals_per_L": row["evals_per_L"],
            "packet_evals_per_L": row["packet_evals_per_L"], "ns_per_L": ns_L, "ns_per_eval": per_eval,
            "ratio_to_S": per_eval / rf["S_ns_per_eval"],
            "ratio_to_integrand": per_eval / rf["integrand_ns_per_eval"],
            "setup_ns_per_L": ns_L - row["packet_evals_per_L"] * rf["integrand_ns_per_eval"],
            # the node loop evaluates the fast integrand (arc.S_fast, _jit.sin_arc)
            "ratio_to_integrand_fast": per_eval / rf.get("integrand_fast_ns_per_eval", math.nan),
            "setup_ns_per_L_fast": ns_L - row["packet_evals_per_L"] * rf.get("integrand_fast_ns_per_eval", math.nan)}


def g_vs_c(dr, mi, mh, N, reps, cfg):
    """The note's T_C ~ 2.2 T_G at equal M and at equal accuracy, on the benign mix (c)."""
    mix = make_mix("benign", N, seed=7)
    args = to_jit(mi, mix)
    ref = fine_reference(mi, mh, mix)
    variants = [("G", "gauss", {}), ("C precomputed", "chebyshev", {"chebyshev_precomputed": True}),
                ("C per-call", "chebyshev", {"chebyshev_precomputed": False})]
    if not has_precomputed_kw(mh):
        variants = variants[:2]
        variants[1] = ("C", "chebyshev", {})
    # Accuracy sweep over M on a subset (cheap), then timings.
    k = min(N, cfg["sweep_lanes"])
    sargs = to_jit(mi, subset(mix, np.arange(k)))
    sweep = {}
    for name, method, kw in variants[:2]:
        sweep[name] = {}
        for M in cfg["sweep_orders"]:
            y = np.array(mh.L(*sargs, method=method, order=M, **kw), dtype=np.float64)
            sweep[name][M] = err_stats(y, ref[:k])["max_rel_err"]
    rows = {(M, name): (method, dict(kw, order=M)) for M in cfg["equal_orders"]
            for name, method, kw in variants}
    stats, ys = jit_rows(mh, args, rows, reps)
    equal_m = []
    for M in cfg["equal_orders"]:
        row = {"M": M}
        for name, _, _ in variants:
            row[name] = {**stats[(M, name)], "L_per_s": N / stats[(M, name)]["kernel_s_min"],
                         **err_stats(ys[(M, name)], ref)}
        for name, _, _ in variants[1:]:
            row[f"T_{name}/T_G"] = row[name]["kernel_s_min"] / row["G"]["kernel_s_min"]
        equal_m.append(row)
    equal_acc = []
    for target in (1e-3, 1e-5):
        need = {name: next((M for M in cfg["sweep_orders"] if sweep[name][M] <= target), None)
                for name, _, _ in variants[:2]}
        row = {"target": target, "M_needed": need}
        if None not in need.values():
            Ms = {name: need["G"] if name == "G" else need[variants[1][0]] for name, _, _ in variants}
            rows = {name: (method, dict(kw, order=Ms[name])) for name, method, kw in variants}
            stats, ys = jit_rows(mh, args, rows, reps)
            for name in rows:
                row[name] = {"M": Ms[name], **stats[name], **err_stats(ys[name], ref)}
            for name, _, _ in variants[1:]:
                row[f"T_{name}/T_G"] = row[name]["kernel_s_min"] / row["G"]["kernel_s_min"]
        equal_acc.append(row)
    return {"mix": "benign", "lanes": N, "sweep_max_rel_err": sweep, "equal_M": equal_m,
            "equal_accuracy": equal_acc}


# ---------------------------------------------------------------------------------------------
# Error plot over (alpha, n)
# ---------------------------------------------------------------------------------------------

def error_map(mi, mh, na, nn):
    """log10 rel. error over an (alpha, n) grid for (0, pi/2): 'paper', 'arc' 1e-3 and 1e-5."""
    from scipy.special import betainc
    alphas = np.geomspace(1e-4, float(F32_BELOW_HP), na).astype(np.float32).astype(np.float64)
    ns = np.unique(np.round(np.geomspace(1, 5000, nn)))
    A, Nn = np.meshgrid(alphas, ns)
    ref = HP * betainc(0.5, (Nn + 1) / 2, np.sin(A) ** 2)
    z = np.zeros(A.size)
    mix = dict(n=Nn.ravel(), alpha=A.ravel(), beta1=z, beta2=z + HP, horizon=z == 0)
    args = to_jit(mi, mix)
    maps = {}
    for label, method, kw in (("paper", "paper", {}), ("arc tol 1e-3", "arc", {"tol": 1e-3}),
                              ("arc tol 1e-5", "arc", {"tol": 1e-5})):
        y = np.array(mh.L(*args, method=method, **kw), dtype=np.float64).reshape(A.shape)
        maps[label] = rel_err(y, ref)
    return alphas, ns, maps


def plot_error_map(alphas, ns, maps, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(maps), figsize=(5 * len(maps), 4.2), sharey=True)
    for ax, (label, e) in zip(axes, maps.items()):
        im = ax.pcolormesh(alphas, ns, np.log10(np.maximum(e, 1e-9)), vmin=-9, vmax=0,
                           cmap="magma", shading="nearest")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("alpha [rad]")
        ax.set_title(f"{label}: max {np.max(e):.1e}")
        ax.contour(alphas, ns, np.log10(np.maximum(e, 1e-12)), levels=[-3], colors="c",
                   linewidths=0.8)
    axes[0].set_ylabel("n")
    fig.colorbar(im, ax=axes, label="log10 rel. error, (beta1, beta2) = (0, pi/2), float32; "
                                   "cyan: 1e-3")
    _util.save_figure(fig, path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Driver and Markdown
# ---------------------------------------------------------------------------------------------

CONFIG = {"full": dict(lanes=1 << 22, reps=4, oracle_lanes=1 << 14, numpy_lanes=1 << 20,
                       quad_points=300, sweep_lanes=1 << 18, sweep_orders=[2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32],
                       equal_orders=[4, 8, 12, 24], grid=(160, 90)),
          "quick": dict(lanes=1 << 20, reps=2, oracle_lanes=1 << 11, numpy_lanes=1 << 18,
                        quad_points=60, sweep_lanes=1 << 16, sweep_orders=[2, 4, 6, 8, 12, 16, 24, 32],
                        equal_orders=[8], grid=(60, 40))}


def run(quick=False):
    """Run the kernel benchmark; writes results/kernel.json and kernel_error.png, returns the dict."""
    dr, mi, mh = _util.setup()
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    res = {"machine": _util.machine(), "quick": quick, "config": cfg, "mixes": {}}
    for kind in ("uniform", "render"):
        res["mixes"][kind] = bench_mix(dr, mi, mh, kind, cfg["lanes"], cfg["reps"], cfg)
    res["g_vs_c"] = g_vs_c(dr, mi, mh, cfg["lanes"], cfg["reps"], cfg)
    alphas, ns, maps = error_map(mi, mh, *cfg["grid"])
    plot_error_map(alphas, ns, maps, os.path.join(_util.RESULTS, "kernel_error.png"))
    res["error_map"] = {k: {"max_rel_err": float(np.max(e)),
                            "share_within_1e-3": float(np.mean(e <= 1e-3))} for k, e in maps.items()}
    res["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "kernel.json"), res)
    return res


def _e(x):
    return "—" if x is None else f"{x:.1e}"


def _rate(x):
    return f"{x / 1e6:.2f} M" if x >= 1e5 else f"{x / 1e3:.1f} k"


def markdown(res):
    """The kernel section of SUMMARY.md."""
    lines = []
    lanes = res["config"]["lanes"]
    for kind, m in res["mixes"].items():
        rc = m["reference_check"]
        lines += [f"### Kernel, mix ({'a' if kind == 'uniform' else 'b'}) `{kind}` — {lanes} Float32 lanes",
                  "",
                  f"Reference: {m['reference']}; its max rel. diff. from the positive-term sums of "
                  f"`tests/helpers/oracles.py` on {rc.get('lanes', 0)} lanes: {_e(rc.get('max_rel_diff_vs_oracle'))}.",
                  "",
                  "| method | L/s (min kernel time) | kernel ms min / median | evals per L | max rel. err | mean rel. err |",
                  "|---|---:|---:|---:|---:|---:|"]
        for r in m["rows"]:
            if "skipped" in r:
                lines.append(f"| {r['label']} | skipped: {r['skipped']} | | | | |")
                continue
            lines.append(f"| {r['label']} | {_rate(r['L_per_s'])} | {r['kernel_s_min'] * 1e3:.0f} / "
                         f"{r['kernel_s_median'] * 1e3:.0f} | {r['evals_per_L']:.2f} | "
                         f"{_e(r['max_rel_err'])} | {_e(r['mean_rel_err'])} |")
        for r in m["numpy"]:
            lines.append(f"| {r['label']} (float64, 1 thread, {r['lanes']} lanes, wall) | {_rate(r['L_per_s'])} | "
                         f"{r['wall_s_min'] * 1e3:.0f} / {r['wall_s_median'] * 1e3:.0f} | "
                         f"{r['evals_per_L']:.2f} | {_e(r['max_rel_err'])} | {_e(r['mean_rel_err'])} |")
        q = m["scipy_quad"]
        lines.append(f"| {q['label']} | {_rate(q['L_per_s'])} | {q['s_per_point'] * 1e6:.0f} µs/pt | adaptive | "
                     f"{_e(q['max_rel_err'])} | {_e(q['mean_rel_err'])} |")
        ae = m.get("arc_entry")
        if ae:
            lines += ["", f"Arc-length entry point `L_arc` against the bare 8-node rule, timed interleaved "
                          f"(load average {ae['load_avg_before']:.1f} before, {ae['load_avg_after']:.1f} after):", "",
                      "| kernel | L/s (min kernel time) | kernel ms min / median | time ÷ bare G8 (min / median) "
                      "| time ÷ bare G8 fast integrand (min / median) | max rel. err |",
                      "|---|---:|---:|---:|---:|---:|"]
            for r in ae["rows"]:
                fm, fd = r.get("time_over_bare_fast_min", math.nan), r.get("time_over_bare_fast_median", math.nan)
                lines.append(f"| {r['label']} | {_rate(r['L_per_s'])} | {r['kernel_s_min'] * 1e3:.0f} / "
                             f"{r['kernel_s_median'] * 1e3:.0f} | {r['time_over_bare_min']:.2f} / "
                             f"{r['time_over_bare_median']:.2f} | {fm:.2f} / {fd:.2f} | {_e(r['max_rel_err'])} |")
        sh = ", ".join(f"{k} {v:.0%}" for k, v in m["paper_branch_shares"].items() if v > 0)
        lines += ["", f"'paper' branches: {sh} (evals per L counts Gauss nodes only)."]
        pr = m.get("paper_reachable")
        if pr and "paper" in pr:
            lines.append(f"Where 'paper' reaches 1e-3 ({pr['share']:.2%} of lanes): 'paper' "
                         f"{_rate(pr['paper']['L_per_s'])} L/s (max err {_e(pr['paper']['max_rel_err'])}), "
                         f"'arc' tol 1e-3 {_rate(pr['arc tol 1e-3']['L_per_s'])} L/s (max err "
                         f"{_e(pr['arc tol 1e-3']['max_rel_err'])}), 'arc' tol 1e-5 "
                         f"{_rate(pr['arc tol 1e-5']['L_per_s'])} L/s: arc 1e-3 is "
                         f"**{pr['speedup_arc1e-3_over_paper']:.2f}×** paper's speed.")
        lines.append("")
    lines += ["### Roofline: cost per integrand evaluation (timed interleaved with each mix's rows)", "",
              "| mix | kernel | evals per L (mean M) | per 16-lane packet (max M) | ns per L | ns per eval "
              "| ÷ S(D) | ÷ integrand | rest (setup) ns per L |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for kind, m in res["mixes"].items():
        rf = m["roofline"]
        lines.append(f"| {kind} | S_m(D) once per lane | 1 | 1 | {rf['S_ns_per_eval']:.1f} | "
                     f"{rf['S_ns_per_eval']:.1f} | 1 | | |")
        lines.append(f"| {kind} | S_m(σ²+k² sin²λ) once per lane | 1 | 1 | {rf['integrand_ns_per_eval']:.1f} | "
                     f"{rf['integrand_ns_per_eval']:.1f} | {rf['integrand_ns_per_eval'] / rf['S_ns_per_eval']:.1f} | 1 | |")
        fast = rf.get("integrand_fast_ns_per_eval")
        if fast:
            lines.append(f"| {kind} | fast integrand (S_fast, sin_arc) once per lane | 1 | 1 | {fast:.1f} | "
                         f"{fast:.1f} | {fast / rf['S_ns_per_eval']:.1f} | {fast / rf['integrand_ns_per_eval']:.2f} | |")
        for a in rf["arc"]:
            rest = a.get("setup_ns_per_L_fast", a["setup_ns_per_L"])
            lines.append(f"| {kind} | {a['label']} | {a['evals_per_L']:.2f} | {a['packet_evals_per_L']:.2f} | "
                         f"{a['ns_per_L']:.1f} | {a['ns_per_eval']:.1f} | {a['ratio_to_S']:.1f} | "
                         f"{a['ratio_to_integrand']:.1f} | {rest:.1f} |")
    lines += ["", "ns per eval = ns per L / mean M; rest = ns per L − (packet max M) × the fast integrand's ns "
                  "(the integrand the node loop evaluates).", ""]
    g = res["g_vs_c"]
    names = [k for k in g["equal_M"][0] if k not in ("M",) and not k.startswith("T_")]
    lines += ["", "### G vs C (the note's T_C ≈ 2.2·T_G), mix (c) `benign` (α√n ≥ 0.7, n ≥ 20)", "",
              "| M | " + " | ".join(f"{n} L/s (max err)" for n in names) + " | " +
              " | ".join(f"T_{n}/T_G" for n in names[1:]) + " |",
              "|---:|" + "---:|" * (2 * len(names) - 1)]
    for r in g["equal_M"]:
        lines.append(f"| {r['M']} | " + " | ".join(f"{_rate(r[n]['L_per_s'])} ({_e(r[n]['max_rel_err'])})"
                                                    for n in names) + " | " +
                     " | ".join(f"{r[f'T_{n}/T_G']:.2f}" for n in names[1:]) + " |")
    lines.append("")
    for r in g["equal_accuracy"]:
        if names[0] not in r:
            lines.append(f"- Equal accuracy {r['target']:.0e}: M needed {r['M_needed']} (not reached).")
            continue
        lines.append(f"- Equal accuracy {r['target']:.0e} (max err over the mix): G needs M = {r['G']['M']}, "
                     f"C needs M = {r[names[1]]['M']}; " +
                     ", ".join(f"T_{n}/T_G = {r[f'T_{n}/T_G']:.2f}" for n in names[1:]) + ".")
    em = res["error_map"]
    lines += ["", "### Error over (α, n), (β1, β2) = (0, π/2), float32 (`kernel_error.png`)", "",
              "| method | max rel. err | share of grid ≤ 1e-3 |", "|---|---:|---:|"]
    for k, v in em.items():
        lines.append(f"| {k} | {_e(v['max_rel_err'])} | {v['share_within_1e-3']:.1%} |")
    b = next(r for r in res["mixes"]["render"]["rows"] if r.get("label") == "arc tol 1e-5")
    lines += ["", f"Target 'arc' tol 1e-5 ≥ 1e8 L/s over mix (b): measured {_rate(b['L_per_s'])} L/s "
                  f"({b['L_per_s'] / 1e8:.2f}× target)."]
    ae = res["mixes"]["render"].get("arc_entry")
    if ae:
        a = next(r for r in ae["rows"] if r["label"] == "L_arc tol 1e-05")
        lines.append(f"`L_arc` tol 1e-5 over mix (b): {_rate(a['L_per_s'])} L/s, "
                     f"{a['time_over_bare_min']:.2f}× the bare 8-node rule's time (min; "
                     f"{a['time_over_bare_median']:.2f}× by medians); "
                     f"{a.get('time_over_bare_fast_min', math.nan):.2f}× (min; "
                     f"{a.get('time_over_bare_fast_median', math.nan):.2f}× by medians) that of the bare rule "
                     f"with the same fast integrand.")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
