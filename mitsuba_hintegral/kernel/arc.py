"""The arc-length form of the H-integral: the kernel the renderer uses (``method='arc'``).

Substituting tan(lambda) = sin(alpha) tan(phi) in the paper's eq. (2) (lambda is the arc length
along the light's edge from its foot point; cos(theta) = cos(alpha) cos(lambda)) turns eq. (1) into

    L = sigma * int_{lambda1}^{lambda2} S_m(D) dlambda,
    S_m(D) = (1 - (1 - D)^m) / D = -expm1(m log1p(-D)) / D,
    D = sigma^2 + k^2 sin^2(lambda),   sigma = sin(alpha), k = cos(alpha), m = (n + 1) / 2,

whose integrand has no spike (the phi-form has one of width ~alpha sqrt(n) at phi = pi/2) and one
length scale, 1/sqrt(n + 1). See docs/design.md §2. The pieces:

* n = 1 is exact: L = sigma (lambda2 - lambda1).
* Trivial cutoff (the paper's section 4, with its misprint corrected: the test is at the *lower*
  end, f decreases in phi): if f(n, alpha; beta1) = (k cos lambda1)^(n+1) <= delta, L = beta2 - beta1
  to relative accuracy delta / (1 - delta). The test is made as lambda1 >= lambda_c (below).
* Cut: beyond lambda_c, where (k cos lambda_c)^(n+1) = delta, the integrand is sigma/D up to delta,
  whose integral is exactly the phi-span; Gauss-Legendre runs on [lambda1, min(lambda2, lambda_c)].
  One exact phi-span per lane serves both the tail [lambda_c, lambda2] of a cut lane and the value
  [lambda1, lambda2] of a trivial one.
* The Gauss order M per lane is the smallest whose calibrated threshold (``arc_rule.py``, made by
  ``scripts/calibrate_arc.py``) exceeds x = (hi - lambda1) sqrt(n + 1); for lambda1 = 0 the integrand
  is even, and the symmetric 2M-point rule on [-hi, hi] needs only its M positive nodes.
* Dual form (docs/design.md §2.12): a lane from the foot (lambda1 = 0) that reaches the cut has
  L = L_h - phi-span(lambda2, pi/2), with the horizon value
  L_h = C_m sigma int_0^1 (1 - sigma^2 w^2)^(m-1) dw, C_m = sqrt(pi) Gamma(m + 1/2) / Gamma(m)
  (the upper incomplete beta function B(m, 1/2) - B_{k^2}(m, 1/2) written as an integral of
  length scale 1/(sigma sqrt(m))): for small y = sigma sqrt(n + 1), one or two nodes where the
  Gauss rule in lambda needs seven. A lane from a small lambda1 takes L_h - L(0, lambda1) - the
  same span ("split"). Either is taken only where it needs fewer nodes and its calibrated
  bounds (``arc_rule.DUAL_*``, ``SPLIT_*``) hold.

The first node is evaluated in straight-line code and the others by a symbolic loop whose trip
count differs per lane (``STRAIGHT``; one gather per node for node and weight,
``gauss.node_weight``; in Float32 the integrand is evaluated by ``S_fast`` and ``_jit.sin_arc``,
polynomial versions without range reduction, docs/design.md §2.10); ``n``,
``tol`` and every table entry enter the kernel as opaque values, so changing them never recompiles.
"""
import math

import drjit as dr

from . import arc_rule, gauss
from ._jit import (atan2_hp, atan2_q1, expm1, expm1_fast, gamma_half_ratio, log1p,
                   log1p_fast, opaque, sin_arc, sincos_arc)

_SQRT_PI = math.sqrt(math.pi)
#: the dual form for foot and split lanes (docs/design.md §2.12); read when a kernel is traced,
#: False gives the kernel without it (benchmarks/kernel_variants.py times both)
DUAL_FORM = True
#: the first STRAIGHT_NODES nodes of a lane's rule are evaluated before the node loop, in
#: straight-line code masked by i < M (docs/design.md §2.10, "The first node before the loop"): no trip-count branch
#: for them, and a packet whose lanes all need at most that many nodes skips the loop. Read when
#: a kernel is traced; False gives the loop over all nodes (the same values bit for bit)
STRAIGHT = True
STRAIGHT_NODES = 1
TOL_MIN, TOL_MAX = arc_rule.LEVELS[-1], arc_rule.LEVELS[0]
_NX = max(len(r) for r in arc_rule.GENERAL + arc_rule.SYMMETRIC
          + arc_rule.GENERAL_FRACTIONAL + arc_rule.SYMMETRIC_FRACTIONAL)
_ND = max(len(r) for r in arc_rule.DUAL_CUT + arc_rule.DUAL_SPLIT)
_NS = max(len(r) for r in arc_rule.SYMMETRIC_SPLIT)


def level(tol):
    """Index of the calibrated tolerance level used for ``tol`` (the largest level <= tol)."""
    tol = float(tol)
    if not (TOL_MIN * (1 - 1e-9) <= tol <= TOL_MAX * (1 + 1e-9)):
        raise ValueError(f"tol must be in [{TOL_MIN:g}, {TOL_MAX:g}], got {tol!r}")
    for i, t in enumerate(arc_rule.LEVELS):
        if t <= tol * (1 + 1e-9):
            return i
    return len(arc_rule.LEVELS) - 1


def S(m, D):
    """S_m(D) = (1 - (1 - D)^m) / D without cancellation; S_m(0) = m."""
    D = dr.minimum(D, 1)
    tiny = D > 1e-30
    Dsafe = dr.select(tiny, D, 1)
    return dr.select(tiny, -expm1(m * log1p(-Dsafe)) / Dsafe, m)


def S_fast(m, D):
    """:func:`S` for the node loop: in Float32 with :func:`._jit.log1p_fast` (no division) and
    :func:`._jit.expm1_fast` (one polynomial, no exp); values only (not differentiable)."""
    D = dr.minimum(D, 1)
    tiny = D > 1e-30
    Dsafe = dr.select(tiny, D, 1)
    return dr.select(tiny, -expm1_fast(m * log1p_fast(-Dsafe)) / Dsafe, m)


def atan2(y, x):
    """atan2 for y >= 0; in float32 by :func:`._jit.atan2_hp` (a polynomial, 1.5e-7).

    Dr.Jit 1.5's float32 atan2 is off by up to 8e-7 (relative; sin/cos are within 1.2e-7), which
    alone would exceed tol = 1e-6; a Newton step (a sincos and a division) brought it to 2e-7,
    the polynomial is as accurate at a third of the work (docs/design.md §2.10). Float64 is
    Dr.Jit's atan2. atan2(0, 0) is evaluated as atan2(0, 1) (the same value, 0) so that its AD
    derivative is finite.
    """
    x = dr.select((x == 0) & (y == 0), 1, x)
    return atan2_hp(y, x)


def phi_span(sigma, cos_a, sin_a, cos_b, sin_b, sin_ba):
    """phi(b) - phi(a) for tan(phi) = tan(lambda) / sigma, from the sines/cosines of a and b."""
    return atan2(sigma * sin_ba, sigma * sigma * cos_a * cos_b + sin_a * sin_b)


def _order(x, thresholds):
    """Per-lane Gauss order: 1 + number of thresholds that x exceeds."""
    UInt = dr.uint32_array_t(type(x))
    M = UInt(1)
    for X in thresholds:
        M += dr.select(x > X, UInt(1), UInt(0))
    return M


def _thresholds(T, rows, lvl, width=None):
    row = list(rows[lvl]) + [math.inf] * ((width or _NX) - len(rows[lvl]))
    return [opaque(T, min(v, 1e30)) for v in row]


def arc_core(n1, sigma, k, lam1, dlam, dphi=None, tol=1e-5, horizon=None, dual=True):
    """L from arc-length quantities (internal entry point).

    n1: n + 1 as a float array; sigma, k: sin and cos of alpha; lam1: start of the interval;
    dlam: its length (passed separately so tiny intervals keep their precision); dphi: the
    phi-span beta2 - beta1 if the caller has it exactly (otherwise the trivial lanes compute it,
    and the result is clipped to [0, pi/2] instead of [0, dphi]).
    horizon: mask of lanes whose interval ends exactly at pi/2; by default
    ``lam1 + dlam >= float(pi/2)`` in the working precision.
    dual: let foot and split lanes take the dual form (docs/design.md §2.12); False gives the
    kernel without it, bit for bit (the renderer's entry point, ``grad.arc_core_ad``, passes False).
    """
    T = type(sigma)
    lam2 = lam1 + dlam
    if horizon is None:
        horizon = lam2 >= T(math.pi / 2)
    # the polynomial sine and cosine in float32 (docs/design.md §2.10), on [0, pi/2]: an empty
    # interval may start beyond pi/2 (an edge wholly below the lobe's horizon); its value, 0,
    # does not depend on them, and a lane ending past pi/2 is a horizon lane (s2, c2 = 1, 0)
    s1, c1 = sincos_arc(dr.clip(lam1, 0, T(math.pi / 2)))
    s2, c2 = sincos_arc(dr.clip(lam2, 0, T(math.pi / 2)))
    return arc_core_sc(n1, sigma, k, lam1, dlam, s1, c1, s2, c2, dphi, tol, horizon, dual)


def arc_core_sc(n1, sigma, k, lam1, dlam, s1, c1, s2, c2, dphi, tol, horizon, dual=True):
    """:func:`arc_core` given also sin/cos of lambda1 and lambda2.

    Work per lane, in order (docs/design.md §2): one log (of k) and one expm1 give the cut point
    lambda_c, its cosine and sine, and the trivial test lambda1 >= lambda_c (equivalent to
    (k cos lambda1)^(n+1) <= delta); the Gauss order from thresholds selected per lane; the node
    loop; one exact phi-span from lambda_s to lambda2, lambda_s = lambda_c for a cut lane (the
    tail) or lambda1 for a trivial lane (the whole value), by ``_jit.atan2_q1``; a lane that takes
    the dual form (foot or split) subtracts the span from lambda2 to pi/2 instead.
    """
    T = type(sigma)
    UInt = dr.uint32_array_t(T)
    lvl = level(tol)
    log_delta = opaque(T, math.log(arc_rule.DELTA[lvl]))
    # per threshold j: (symmetric integer, symmetric fractional, general integer, general fractional);
    # non-integer n: (k cos lambda)^(n+1) is not analytic at lambda = pi/2, which slows Gauss
    # down for small n; these lanes use a rule calibrated on fractional n as well
    X = list(zip(*(_thresholds(T, r, lvl) for r in (arc_rule.SYMMETRIC, arc_rule.SYMMETRIC_FRACTIONAL,
                                                    arc_rule.GENERAL, arc_rule.GENERAL_FRACTIONAL))))
    m = n1 * 0.5
    lam2 = lam1 + dlam
    c2 = dr.select(horizon, 0, c2)
    s2 = dr.select(horizon, 1, s2)
    c1 = dr.maximum(c1, 0)
    exact1 = n1 == 2  # n = 1 is exact below

    # --- Cut point lambda_c: (k cos lambda_c)^(n+1) = delta, cos lambda_c = exp(ell) -----------
    ell = log_delta / n1 - dr.log(k)
    below = ell < 0
    em = expm1_fast(dr.minimum(ell, 0))                     # cos(lambda_c) - 1, without cancellation
    lamc = dr.select(below, 2 * dr.asin(dr.sqrt(dr.maximum(-em * 0.5, 0))), 0)
    cc = dr.select(below, 1 + em, 1)
    sc = dr.select(below, dr.sqrt(dr.maximum(-em * (2 + em), 0)), 0)

    # --- Trivial cutoff f(n, alpha; beta1) = (k cos lambda1)^(n+1) <= delta, i.e. lambda1 >= lambda_c
    trivial = (lam1 >= lamc) & ~exact1
    cut = (lam2 > lamc) & (dlam > lamc * 0.25) & ~trivial
    # h = hi - lam1, but from dlam when not cut: (lam1 + dlam) - lam1 would lose a tiny dlam
    h = dr.select(cut, dr.maximum(lamc - lam1, 0), dlam)

    # --- Gauss order per lane ------------------------------------------------------------------
    symmetric = lam1 == 0
    sq = dr.sqrt(n1)
    x = h * sq
    integer_n = dr.floor(n1) == n1
    M = UInt(1)
    for xs, xsf, xg, xgf in X:
        Xj = dr.select(symmetric, dr.select(integer_n, xs, xsf), dr.select(integer_n, xg, xgf))
        M += dr.select(x > Xj, UInt(1), UInt(0))
    active = ~trivial & ~exact1 & (sigma > 0) & (h > 0)
    M = dr.select(active, M, 0)

    if not (DUAL_FORM and dual):
        dual = active & False
        H = h
        acc = _gauss_sum(T, M, gauss.offset(M, symmetric), m, sigma * sigma, k * k, lam1, h)
    else:
        dual, H, acc = _dual_and_sum(T, lvl, n1, m, sigma, k, lam1, lam2, h, lamc, sq, symmetric,
                                     active, horizon, M)

    # --- Exact phi-span on [lambda_s, lambda2] (tail of a cut lane, all of a trivial one), or on
    # [lambda2, pi/2] for a dual lane (0 for a horizon lane) -----------------------------------
    cs = dr.select(trivial, c1, cc)
    ss = dr.select(trivial, s1, sc)
    # both atan2 arguments >= 0 where the span is used: the first-quadrant polynomial atan2
    # (values only; the renderer's AD never reaches this, docs/design.md §9)
    span = atan2_q1(sigma * dr.select(dual, c2, sin_arc(dr.select(trivial, dlam, dlam - (lamc - lam1)))),
                    dr.select(dual, s2, sigma * sigma * cs * c2 + ss * s2))
    L = sigma * H * acc + dr.select(cut, span, 0)
    L = dr.select(dual, sigma * H * acc - span, L)
    L = dr.select(exact1, sigma * dlam, L)
    if dphi is None:
        L = dr.select(trivial, span, L)
        return dr.clip(L, 0, T(math.pi / 2))
    L = dr.select(trivial, dphi, L)
    return dr.clip(L, 0, dphi)


def _dual_and_sum(T, lvl, n1, m, sigma, k, lam1, lam2, h, lamc, sq, symmetric, active, horizon, M):
    """The dual form's decision per lane and the node sum (docs/design.md §2.12): returns
    (dual mask, H, sum) with L = sigma H sum (- the span for dual lanes)."""
    UInt = dr.uint32_array_t(T)
    # --- foot lanes, and split lanes from a small lambda1, where the form needs fewer nodes ---
    y = sigma * sq
    x1 = lam1 * sq
    Md = UInt(1)
    for xc, xsp in zip(*(_thresholds(T, r, lvl, _ND) for r in (arc_rule.DUAL_CUT, arc_rule.DUAL_SPLIT))):
        Md += dr.select(y > dr.select(symmetric, xc, xsp), UInt(1), UInt(0))
    Ms = UInt(1)
    for xsp in _thresholds(T, arc_rule.SYMMETRIC_SPLIT, lvl, _NS):
        Ms += dr.select(x1 > xsp, UInt(1), UInt(0))
    Ms = dr.select(symmetric, 0, Ms)
    ymax = dr.select(symmetric, opaque(T, arc_rule.DUAL_Y_MAX[lvl]), opaque(T, arc_rule.SPLIT_Y_MAX[lvl]))
    split_ok = symmetric | ((x1 <= opaque(T, arc_rule.SPLIT_X1)) & (lam1 <= lamc * 0.5))
    dual = (active & ((lam2 > lamc) | horizon) & (sigma <= opaque(T, arc_rule.DUAL_SIGMA_MAX))
            & (y <= ymax) & split_ok & (Md + Ms < M))
    Md = dr.select(dual, Md, 0)
    M = dr.select(dual, Md + Ms, M)
    # one sum: L = sigma H sum_i w_i c_i v_i with v = S_m at a standard node and
    # v = (1 - sigma^2 t^2)^(m-1) at a dual node: H = h, c = 1 (standard lane); H = 1, c = C_m
    # (foot lane); H = -1, c = -C_m at the dual nodes and lambda1 at the others (split lane:
    # C_m sum_d - lambda1 sum_s)
    Cm = gamma_half_ratio(m) * _SQRT_PI
    H = dr.select(dual, dr.select(symmetric, 1, -1), h)
    c_d = dr.select(symmetric, Cm, -Cm)
    c_s = dr.select(dual, lam1, 1)
    base = dr.select(dual, gauss.offset(Ms, True), gauss.offset(M, symmetric)) - Md
    acc = _gauss_sum_dual(T, M, base, Md, gauss.offset(Md, True), c_d, c_s, m, sigma * sigma,
                          k * k, dr.select(dual, 0, lam1), dr.select(dual, lam1, h))
    return dual, H, acc


def _std_term(T, t, w, m, sig2, k2, lam1, h, acc):
    """acc + w S_m(sigma^2 + k^2 sin^2(lambda1 + h t)): one node of the standard rule."""
    sl = sin_arc(dr.fma(h, t, lam1))                      # lambda in [0, pi/2]
    return dr.fma(w, S_fast(m, dr.fma(k2, sl * sl, sig2)), acc)


def _gauss_sum(T, M, base, m, sig2, k2, lam1, h):
    """sum_{i<M} w_i S_m(sigma^2 + k^2 sin^2(lambda1 + h t_i)), nodes t_i of order M at ``base``.

    The first ``STRAIGHT_NODES`` nodes are evaluated before the loop, masked by i < M, in
    straight-line code (see :data:`STRAIGHT`); the loop takes the rest. The same sum bit for bit."""
    acc = dr.zeros(T, dr.width(M))
    i0 = STRAIGHT_NODES if STRAIGHT else 0
    for j in range(i0):
        on = M > j
        t, w = gauss.node_weight(T, base + j, on)
        acc = dr.select(on, _std_term(T, t, w, m, sig2, k2, lam1, h, acc), acc)
    return _gauss_loop(T, M, base, m, sig2, k2, lam1, h, acc, i0)


@dr.syntax
def _gauss_loop(T, M, base, m, sig2, k2, lam1, h, acc, i0):
    """acc + the terms i0 <= i < M of :func:`_gauss_sum`: the symbolic loop."""
    i = dr.zeros(dr.uint32_array_t(T), dr.width(M)) + i0  # node index within the lane's rule
    while dr.hint(i < M, label="hintegral_arc_gauss"):
        t, w = gauss.node_weight(T, base + i)              # one gather: node and weight
        acc = _std_term(T, t, w, m, sig2, k2, lam1, h, acc)
        i += 1
    return acc


def _dual_term(T, i, t, w, Md, c_d, c_s, m, m_d, sig2, k2, a, h, acc):
    """acc + node i's term of :func:`_gauss_sum_dual` (t, w its node and weight)."""
    on_d = i < Md
    # dual node: D = sigma^2 t^2, v = (1 - D)^(m-1) = 1 + e; standard node:
    # D = sigma^2 + k^2 sin^2, v = S_m(D) = -e / D (m where D <= 1e-30); one log1p and one
    # expm1 either way
    q = dr.select(on_d, t, sin_arc(dr.fma(h, t, a)))      # lambda in [0, pi/2]
    D = dr.minimum(dr.fma(dr.select(on_d, sig2, k2), q * q, dr.select(on_d, 0, sig2)), 1)
    big = (D > 1e-30) | on_d
    Dsafe = dr.select(big, D, 1)
    e = expm1_fast(dr.select(on_d, m_d, m) * log1p_fast(-Dsafe))
    v = dr.select(on_d, 1 + e, dr.select(big, -e / Dsafe, m))
    return dr.fma(w * dr.select(on_d, c_d, c_s), v, acc)


def _gauss_sum_dual(T, M, base, Md, base_d, c_d, c_s, m, sig2, k2, a, h):
    """sum over a lane's M nodes of w_i c v_i: its first Md nodes (the dual form's, from ``base_d``)
    with c = c_d and v = (1 - sigma^2 t_i^2)^(m-1), the others (from ``base + i``) with c = c_s
    and v = S_m(sigma^2 + k^2 sin^2(a + h t_i)). For a standard lane (Md = 0, c_s = 1) this is
    bit for bit the sum of w_i S_m. The first ``STRAIGHT_NODES`` nodes are evaluated before the
    loop, as in :func:`_gauss_sum`."""
    UInt = dr.uint32_array_t(T)
    acc = dr.zeros(T, dr.width(M))
    m_d = m - 1
    i0 = STRAIGHT_NODES if STRAIGHT else 0
    for j in range(i0):
        on = M > j
        i = UInt(j)
        t, w = gauss.node_weight(T, dr.select(i < Md, base_d, base) + j, on)
        acc = dr.select(on, _dual_term(T, i, t, w, Md, c_d, c_s, m, m_d, sig2, k2, a, h, acc), acc)
    return _gauss_loop_dual(T, M, base, Md, base_d, c_d, c_s, m, m_d, sig2, k2, a, h, acc, i0)


@dr.syntax
def _gauss_loop_dual(T, M, base, Md, base_d, c_d, c_s, m, m_d, sig2, k2, a, h, acc, i0):
    """acc + the terms i0 <= i < M of :func:`_gauss_sum_dual`: the symbolic loop."""
    i = dr.zeros(dr.uint32_array_t(T), dr.width(M)) + i0  # node index within the lane's rule(s)
    while dr.hint(i < M, label="hintegral_arc_gauss_dual"):
        t, w = gauss.node_weight(T, dr.select(i < Md, base_d, base) + i)  # one gather
        acc = _dual_term(T, i, t, w, Md, c_d, c_s, m, m_d, sig2, k2, a, h, acc)
        i += 1
    return acc
