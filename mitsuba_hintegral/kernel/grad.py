"""Exact partial derivatives of the H-integral, attached to the kernel without AD tracing it.

The adaptive kernel (:func:`.arc.arc_core`) is a symbolic loop with a per-lane trip count; letting
Dr.Jit's AD trace it would differentiate the quadrature rule (not the integral), and reverse mode
through it needs a ``max_iterations`` hint. Instead the primal runs detached and the derivatives
come from the partials of the exact integral (docs/design.md §9).

With sigma = sin(alpha), k = cos(alpha), m = (n + 1)/2, y = k cos(lambda), D = 1 - y^2 =
sigma^2 + k^2 sin^2(lambda) and the arc-length form L = sigma int_{lambda1}^{lambda2} S_m(D) dlambda:

* ends (closed form): dL/dlambda2 = sigma S_m(D(lambda2)), dL/dlambda1 = -sigma S_m(D(lambda1));
  in the paper's variables dL/dbeta2 = 1 - f(beta2), dL/dbeta1 = f(beta1) - 1, f = y^(n+1);
* alpha at fixed beta (eq. 2 differentiated under the integral, then tan(lambda) = sigma tan(phi)):
  dL/dalpha = (n + 1)/k * K,   K = int y^(n+1) dlambda;
* sigma at fixed lambda (the chain rule with d(lambda)/d(sigma)|_beta = sin(lambda) cos(lambda)/sigma):
  dL/dsigma = (n + 1)/k^2 * K + S_m(D1) sin(l1) cos(l1) - S_m(D2) sin(l2) cos(l2);
* n (at fixed beta or lambda): dL/dn = J = (sigma/2) int y^(n+1) ell(D) dlambda,
  ell(D) = -log(1 - D)/D (ell(0) = 1).

Both integrands are y^(n+1) = (1 - D)^m times a smooth factor: positive, decreasing from the
interval's start. :func:`moments` integrates them with one Gauss-Legendre rule of ``ORDER`` nodes
on [lambda1, hi], hi the point where y^(n+1) has fallen to ``CUT`` times its value at lambda1 (a
*relative* cut, so K and J keep their relative accuracy even where they are tiny; the dropped
part is <= CUT relative). On [lambda1, hi] the integrand spans log(1/CUT) ~ 30 e-folds whatever n
and lambda1 (Gaussian-like for lambda1 = 0, exponential-like far in the tail), so one fixed order
serves every lane; the only non-analytic case is the end lambda = pi/2, where y^(n+1) log y
behaves like t^(n+1) log t. Measured worst relative error over the Float64 reference at
tol = 1e-8 (K: dL/dalpha, J: dL/dn; the J row is set by n = 1 at the horizon):

    ORDER     8        12       16       20       24       32
    K      3.7e-4   6.8e-8   3.1e-11  3.1e-11  2.7e-11  3.0e-11
    J      3.7e-4   7.1e-7   1.3e-7   3.6e-8   1.2e-8   2.3e-9

ORDER = 20 leaves a factor 28 to the 1e-6 target (used for tol < 1e-7); coarser kernel
tolerances use fewer nodes and a larger cut (``RULES``: 6, 8, 12 nodes), each within 10 tol. For short intervals (dlambda sqrt(n+1) <= 1)
dL/dsigma's end terms nearly cancel, and it is integrated directly instead (4, 5 or 8 nodes by
tol, ``DIRECT_RULES``, :func:`_dsigma_direct`; K is then not integrated on those lanes). Every loop here runs on detached values, so AD never sees it.

Two ways of attaching the partials: :func:`linear_op`, a ``dr.CustomOp`` (used by ``L`` and
``L_arc``), and :func:`linear_attach`, plain arithmetic with detached partials (used inside the
renderer's symbolic edge loop and conditionals, whose reverse-mode AD re-records their bodies).
"""
import math

import drjit as dr

from . import gauss
from ._jit import expm1, log1p, opaque
from .arc import S, arc_core

ORDER = 20          # Gauss-Legendre nodes of the moment integrals (tol < 1e-7)
CUT = 1e-13         # relative cut of y^(n+1) on the interval (tol < 1e-7)
# (smallest tol, nodes, cut): the partials' worst error over the Float64 reference is 4.6e-5,
# 6.9e-6, 7.0e-7, 3.6e-8 for these rows (measured), i.e. <= 10 tol at every level
RULES = ((1e-4, 6, 1e-5), (1e-6, 8, 1e-6), (1e-7, 12, 1e-8), (0.0, ORDER, CUT))


# (smallest tol, nodes) of the direct dL/dsigma rule on short intervals (:func:`_dsigma_direct`):
# its worst error over the short rows of the Float64 reference is 4.2e-5, 5.9e-7, 1.3e-7, 5.7e-9
# for 3, 4, 5, 8 nodes (measured), i.e. <= tol / 1.7 at every level (the partials' bound is 10 tol)
DIRECT_RULES = ((1e-6, 4), (1e-7, 5), (0.0, 8))


def direct_order(tol):
    """Nodes of :func:`_dsigma_direct` for kernel tolerance ``tol``."""
    for t, order in DIRECT_RULES:
        if tol >= t * (1 - 1e-9):
            return order
    return DIRECT_RULES[-1][1]


def rule(tol):
    """(nodes, cut) of the moment quadrature for kernel tolerance ``tol``."""
    for t, order, cut in RULES:
        if tol >= t * (1 - 1e-9):
            return order, cut
    return ORDER, CUT


def _safe_pow(base_log, e):
    """exp(e * base_log) with 0 for base_log = -inf (e > 0)."""
    ok = base_log > -math.inf
    return dr.select(ok, dr.exp(e * dr.select(ok, base_log, 0)), 0)


def moments(n1, sigma, k, lam1, dlam, order=ORDER, cut=CUT, want_J=True, active=True):
    """(K, J): K = int y^(n+1) dlambda and J = (sigma/2) int y^(n+1) ell(D) dlambda over
    [lam1, lam1 + dlam] (see the module docstring). Detached inputs; a symbolic loop of ``order``
    iterations on the lanes ``active``; without ``want_J``, J is 0 (not integrated)."""
    T = type(sigma)
    UInt = dr.uint32_array_t(T)
    m = n1 * 0.5
    s1, c1 = dr.sincos(lam1)
    c1 = dr.maximum(c1, 0)
    # relative cut: cos(hi) = cos(lam1) cut^(1/(n+1)); 1 - cos(hi) without cancellation
    ell = opaque(T, math.log(cut)) / n1
    sh = dr.sin(lam1 * 0.5)
    one_minus = 2 * sh * sh - c1 * expm1(ell)
    hi = 2 * dr.asin(dr.sqrt(dr.clip(one_minus * 0.5, 0, 1)))
    h = dr.clip(hi - lam1, 0, dlam)
    h = dr.select(dlam <= hi - lam1, dlam, h)   # keep a tiny dlam exact
    active = (h > 0) & active
    M = dr.select(active, UInt(order), UInt(0))   # idle lanes skip the loop
    base = gauss.offset(UInt(order), False)
    sig2, k2 = sigma * sigma, k * k

    def body(i, K, J):
        t, w = gauss.node_weight(T, base + i)
        sl, cl = dr.sincos(lam1 + h * t)
        D, lp = _D_log(sig2, k2, k, sl, cl)
        yn = _safe_pow(lp, m)                # y^(n+1) = (1 - D)^m
        if not want_J:
            return i + 1, dr.fma(w, yn, K), J
        tiny = D > 1e-30
        ellD = dr.select(tiny, -lp / dr.select(tiny, D, 1), 1)
        ellD = dr.select(yn > 0, ellD, 0)    # 0 * inf at y = 0
        return i + 1, dr.fma(w, yn, K), dr.fma(w, yn * ellD, J)

    _, K, J = dr.while_loop(state=(UInt(0), T(0), T(0)), cond=lambda i, K, J: i < M,
                            body=body, labels=("i", "K", "J"), label="hintegral_grad_moments")
    K = dr.select(active, h * K, 0)
    J = dr.select(active, 0.5 * sigma * h * J, 0)
    return K, J


def _D_log(sig2, k2, k, s, c):
    """D = sigma^2 + k^2 sin^2 = 1 - y^2 and log(1 - D) = 2 log y, each without cancellation:
    log1p(-D) where D is small, log(y^2) from y = k cos(lambda) where y is small (there D rounds
    to 1 and 1 - D would lose y^2 entirely); -inf at y = 0."""
    D = dr.minimum(dr.fma(k2, s * s, sig2), 1)
    y = k * dr.maximum(c, 0)
    y2 = y * y
    lp = dr.select(D < 0.5, log1p(-dr.select(D < 0.5, D, 0)),
                   dr.select(y2 > 0, dr.log(dr.select(y2 > 0, y2, 1)), -math.inf))
    return D, lp


def _S_end(m, sigma, k, lam, horizon=None):
    """S_m(D(lambda)), sin(lambda) cos(lambda) and 1 - y^(n+1) = 1 - f at an interval end."""
    s, c = dr.sincos(lam)
    c = dr.maximum(c, 0)
    if horizon is not None:
        s, c = dr.select(horizon, 1, s), dr.select(horizon, 0, c)
    D, lp = _D_log(sigma * sigma, k * k, k, s, c)
    one_minus_f = dr.select(lp > -math.inf, -expm1(m * dr.select(lp > -math.inf, lp, 0)), 1)
    return S(m, D), s * c, one_minus_f


def _dsigma_direct(n1, sigma, k, lam1, dlam, active, order=8):
    """int_{lam1}^{lam1+dlam} [S_m(D) + 2 sigma^2 cos^2 S_m'(D)] dlambda by ``order``-point Gauss:
    dL/dsigma without the cancellation of the end terms, for short intervals (dlam sqrt(n+1) <= 1,
    where the integrand is smooth on the interval)."""
    T = type(sigma)
    UInt = dr.uint32_array_t(T)
    m = n1 * 0.5
    M = dr.select(active, UInt(order), UInt(0))
    base = gauss.offset(UInt(order), False)
    sig2, k2 = sigma * sigma, k * k

    def body(i, acc):
        t, w = gauss.node_weight(T, base + i)
        sl, cl = dr.sincos(lam1 + dlam * t)
        D, lp = _D_log(sig2, k2, k, sl, cl)
        Sm = S(m, D)
        yn1 = _safe_pow(lp, m - 1)          # (1 - D)^(m - 1)
        ok = D > 1e-30
        dS = dr.select(ok, (m * yn1 - Sm) / dr.select(ok, D, 1), -m * (m - 1) * 0.5)
        return i + 1, dr.fma(w, dr.fma(2 * sig2 * cl * cl, dS, Sm), acc)

    _, acc = dr.while_loop(state=(UInt(0), T(0)), cond=lambda i, acc: i < M, body=body,
                           labels=("i", "acc"), label="hintegral_grad_dsigma")
    return dlam * acc


def _over_k(n1, K, k, power):
    """(n + 1) K / k^power, power in {1, 2}; 0 where k = 0 (K <= k^(n+1) * length there)."""
    ok = k > 0
    kk = dr.select(ok, k, 1)
    return dr.select(ok, n1 * K / (kk if power == 1 else kk * kk), 0)


def arc_partials(n1, sigma, k, lam1, dlam, horizon, tol=1e-8, need=(True, True, True)):
    """(dL/dn, dL/dsigma, dL/dlambda1, dL/dlambda2) of L_arc, lambda2 = lam1 + dlam (pinned to
    pi/2 where ``horizon``), k = sqrt(1 - sigma^2) following sigma.

    ``need``: which of (n, sigma, the lambdas) the caller differentiates; the partials of the
    others are returned as 0 and their quadratures skipped (the moments serve n and sigma, the
    direct dL/dsigma rule sigma alone; the lambda partials are closed form)."""
    m = n1 * 0.5
    need_n, need_sigma, _ = need
    zero = dr.zeros(type(sigma), dr.width(sigma))
    S1, sc1, _ = _S_end(m, sigma, k, lam1)
    S2, sc2, _ = _S_end(m, sigma, k, lam1 + dlam, horizon)
    if not (need_n or need_sigma):
        return zero, zero, -sigma * S1, sigma * S2
    # short intervals: dL/dsigma's end terms nearly cancel; its own integrand is integrated
    # instead (and K, which serves nothing else there, is not, unless n needs J)
    short = dlam * dr.sqrt(n1) <= 1
    K, J = moments(n1, sigma, k, lam1, dlam, *rule(tol), want_J=need_n,
                   active=True if (need_n or not need_sigma) else ~short)
    if not need_sigma:
        return J, zero, -sigma * S1, sigma * S2
    d_sigma = _over_k(n1, K, k, 2) + S1 * sc1 - S2 * sc2
    # k = 0 (sigma = 1): K / k^2 -> int cos^2 for n = 1 only, where L = sigma (lambda2 - lambda1)
    d_sigma = dr.select((k <= 0) & (n1 == 2), dlam, d_sigma)
    d_sigma = dr.select(short, _dsigma_direct(n1, sigma, k, lam1, dlam, short, direct_order(tol)),
                        d_sigma)
    return J, d_sigma, -sigma * S1, sigma * S2


def beta_partials(n1, sigma, k, lam1, dlam, horizon, tol=1e-8):
    """(dL/dn, dL/dalpha, dL/dbeta1, dL/dbeta2) of the paper's L(n, alpha, beta1, beta2)."""
    m = n1 * 0.5
    K, J = moments(n1, sigma, k, lam1, dlam, *rule(tol))
    _, _, g1 = _S_end(m, sigma, k, lam1)
    _, _, g2 = _S_end(m, sigma, k, lam1 + dlam, horizon)
    return J, _over_k(n1, K, k, 1), -g1, g2


class _LinearOp(dr.CustomOp):
    """value = primal(...) with d(value) = sum_i p_i d(x_i): the partials p_i are computed
    (detached) in eval and applied in forward / backward."""

    def eval(self, fn, x0, x1, x2, x3, extra):
        value, self.p = fn(x0, x1, x2, x3, *extra)
        return value

    def forward(self):
        g = self.p[0] * self.grad_in("x0")
        for i in (1, 2, 3):
            g = dr.fma(self.p[i], self.grad_in(f"x{i}"), g)
        self.set_grad_out(g)

    def backward(self):
        g = self.grad_out()
        for i in range(4):
            self.set_grad_in(f"x{i}", self.p[i] * g)

    def name(self):
        return "hintegral_partials"


def any_grad(*xs):
    """Whether any argument is a Dr.Jit array with gradients enabled."""
    return any(dr.is_array_v(x) and dr.grad_enabled(x) for x in xs)


def linear_op(fn, x0, x1, x2, x3, extra=()):
    """``fn(x0..x3, *extra) -> (value, (p0..p3))`` as a differentiable function of x0..x3."""
    return dr.custom(_LinearOp, fn, x0, x1, x2, x3, tuple(extra))


def linear_attach(fn, x0, x1, x2, x3, extra=()):
    """Same as :func:`linear_op`, by plain AD arithmetic instead of a custom op:

        value = fn(detached) + sum_i p_i * (x_i - detach(x_i)),   p_i detached,

    whose value is fn's (each x_i - detach(x_i) is exactly 0 and every p_i is finite) and whose
    derivative in x_i is p_i. Used inside symbolic loops and conditionals, whose AD re-records
    their bodies (a custom op there does not survive Dr.Jit 1.5's re-recording, docs/design.md §9)."""
    xs = (x0, x1, x2, x3)
    with dr.suspend_grad():
        value, p = fn(*(dr.detach(x) for x in xs), *extra)
    out = value
    for pi, xi in zip(p, xs):
        if dr.grad_enabled(xi):
            out = dr.fma(dr.detach(pi), xi - dr.detach(xi), out)
    return out


def arc_core_ad(n1, sigma, k, lam1, dlam, tol):
    """:func:`.arc.arc_core` (no dphi, default horizon) differentiable in n1, sigma, lam1 and dlam
    through the exact partials; ``k`` is treated as sqrt(1 - sigma^2) (its own gradient is
    ignored). Falls back to the plain kernel when no input has gradients enabled.

    The renderer's entry point: without the kernel's dual form (docs/design.md §2.12), which its
    pieces seldom take (the lobe's frame handles the edges near the axis) and whose setup made
    the 64-light room 11 % slower (194 vs 174 ms at 256², one process, interleaved)."""
    if not any_grad(n1, sigma, lam1, dlam):
        return arc_core(n1, sigma, k, lam1, dlam, None, tol, dual=False)

    def fn(n1, sigma, lam1, dlam, k):
        T = type(sigma)
        horizon = lam1 + dlam >= T(math.pi / 2)
        value = arc_core(n1, sigma, k, lam1, dlam, None, tol, horizon=horizon, dual=False)
        # an empty interval (dlam = 0) has no end at the horizon: pinning its end to pi/2 would
        # give it a lambda1-derivative sigma (S_m(D(pi/2)) - S_m(D(lambda1))) although L = 0 for
        # every lambda1 (edge_term hands such pieces, with lambda1 > pi/2, to edges wholly below
        # the lobe's horizon: the wrong vertex gradients of docs/design.md §9.4)
        d_n, d_s, d_l1, d_l2 = arc_partials(n1, sigma, k, lam1, dlam, horizon & (dlam > 0), tol,
                                            need)
        return value, (d_n, d_s, d_l1 + d_l2, d_l2)

    # only the partials of the inputs that carry derivatives (a material-only pass skips the
    # sigma quadrature, a geometry-only pass needs no dL/dn)
    need = (any_grad(n1), any_grad(sigma), any_grad(lam1, dlam))

    T = type(sigma)
    return linear_attach(fn, T(n1), sigma, T(lam1), T(dlam), (dr.detach(T(k)),))
