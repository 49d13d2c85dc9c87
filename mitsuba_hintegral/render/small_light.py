"""Lobe integrals of lights that subtend little: a fan quadrature with a proven error bound.

The edge sum (:mod:`.arcs`) cancels: its terms are of the order of each edge's
angle (or azimuth span), the polygon's value of the order of its solid angle, so its float32 error
(and the kernel tolerance ``tol`` of every term) grows like distance / size. For a light that is
small compared with the lobe and with its distance to the horizons, this module integrates over
the light's area instead (docs/design.md §10):

* Reference point c (the light's area centroid), p = c - x (the shading point's offset to it,
  rounded once) and small vertex offsets o_i = v_i - c. Each edge (o_a, o_b) spans, with c, the
  triangle y = u (o_a + v (o_b - o_a)), u, v in [0, 1], whose signed solid-angle element is
  dw = det(p, o_a, o_b) u du dv / |p + y|^3 (exact for any c, convex or not: the signed fan of a
  closed loop tiles its region, several loops add).
* On it, with w = y / |p|, p^ = p / |p|, a = A.p^,

      int_T (A.w)^n dw = det(p^, o_a / |p|, o_b / |p|) int int G(w) u du dv,
      G(w) = (A.(p^ + w))^n / |p^ + w|^(n + 3),

  integrated by a q x q Gauss-Legendre product rule in (u, v) (positive weights; exact for
  polynomials of total degree D = 2 q - 2 in w).
* Error bound. Along a ray w = t w0 (|w0| <= rho = max |o_i| / |p|), G is analytic in the complex
  disc |t| <= R while x = R rho < 0.35 and a (1 - x) - x S > 0 (S = |A - a p^|), and there

      |G| <= M = C^n (1 - 2x)^(-3/2),   C = (|a| + x' S) / sqrt(1 - x'^2),   x' = x / (1 - x)

  (|p^ + t w|^2 = z^2 + zeta with z = 1 + t p^.w, |z| in [1 - x, 1 + x], |zeta| <= x^2, and
  A.(p^ + t w) = a z + q, |q| <= x S; so cos(theta) = (a + q/z) / sqrt(1 + zeta/z^2), whose
  first-order change is x S, not x: near the lobe's peak the bound scales with sqrt(n) rho, not
  n rho; |p^ + t w|^2 >= 1 - 2x). Cauchy's estimate bounds the Taylor remainder of degree D at t = 1 by
  M R^-(D+1) / (1 - 1/R); a rule exact to degree D with positive weights errs by at most twice
  that per triangle, so over the fan

      |E| <= 2 sum_T |Omega'_T| M R^-(D+1) / (1 - 1/R),   Omega'_T = det_T / (2 |p|^3).

  Relative to the issue's yardstick (2 / (n + 1)) I_1 (I_1 >= Omega (1 - rho) / (1 + rho) and
  Omega >= sum_T Omega'_T (1 + rho)^-3): |E| / ((2/(n+1)) I_1) <= (n + 1) fan (1 + rho)^4 / (1 - rho)
  M R^-(D+1) / (1 - 1/R), fan = sum |Omega'_T| / |sum Omega'_T| (1 for a convex light about its
  centroid). :func:`log_bound` minimises it over a grid of R.
* Clipping: the rule is used only where the whole light is above the clip horizon (N.p^ > rho)
  and above the axis' horizon (then a > rho) or entirely below it (a < -rho: the value is 0);
  lights that straddle a horizon keep the exact edge form -- unless the lobe is negligible on the
  whole light: (A.w)^n <= cos(angle(A, p^) - asin(rho))^n =: max there, so the value and the rule's (nodes
  clipped at A.w = 0, the clip horizon ignored) both lie in [0, fan (1 + rho)^3 Omega max]; where
  (n + 1)/2 fan (1 + rho)^7 / (1 - rho) max is within the budget, the rule is used whatever the
  horizons (a specular lobe far from a small light, or a light straddling R's horizon).

Also the edge terms in the lobe's frame (:func:`edge_lobe`, :func:`edge_rest`, docs/design.md
§10.5), from :mod:`.arcs`. Used by :mod:`.geometry` and the renderer's edge forms.
"""
import functools
import math

import drjit as dr
import numpy as np

from ..kernel._jit import atan2_q1, exp_fast, expm1, log1p, log1p_fast, sin_arc, sincos_arc
from ..kernel.arc import atan2
from .arcs import _norm, arc_rest, arc_rest_only, arc_terms

Q = 4                         # Gauss-Legendre points per direction
DEGREE = 2 * Q - 2            # total polynomial degree the fan rule integrates exactly
_X_MAX = 0.35                 # x = R rho: keeps |p^ + t w|^2 off the negative real axis
_X_FACTORS = (0.5, 1.0, 2.0)   # R grid: x* times these, and x_max
_X_STEPS = len(_X_FACTORS) + 1
RHO_MAX = 0.05                # no light with rho above this is tried (the bound fails there)


def _rule():
    t, w = np.polynomial.legendre.leggauss(Q)
    t, w = 0.5 * (t + 1), 0.5 * w
    # (u, v, weight) with the Duffy Jacobian u folded into the weight; weights sum to 1/2
    return [(float(t[i]), float(t[j]), float(w[i] * w[j] * t[i])) for i in range(Q) for j in range(Q)]


RULE = _rule()


def log_bound(n1, a, S, rho, fan):
    """log of the bound on |E| / ((2 / (n + 1)) I_1) (module docstring); +inf where none holds.

    n1 = n + 1; a = A.p^; S = |A x p^|; rho = max |o_i| / |p|; fan >= 1 (see the docstring).
    """
    T = type(a)
    n = n1 - 1
    absa = dr.abs(a)
    xcap = dr.minimum(_X_MAX, 0.95 * absa / (absa + S))
    best = T(math.inf)
    rho_safe = dr.maximum(rho, 1e-30)
    # The exponent is about n x S / |a| + n x^2 / 2 - (D + 1) log x: its minimum x* and a few
    # points about it (any x gives a valid bound; the grid only makes it tight)
    g = n * S / dr.maximum(absa, 1e-30)
    xs = (DEGREE + 1) * 2 / (g + dr.sqrt(g * g + 4 * (DEGREE + 1) * dr.maximum(n, 1)))
    for k in range(_X_STEPS):
        x = dr.minimum(xcap, xs * _X_FACTORS[k]) if k < len(_X_FACTORS) else xcap
        R = x / rho_safe
        lg1 = dr.log(1 - 2 * x)
        xr = x / (1 - x)
        logC = dr.log(absa + xr * S) - 0.5 * log1p(-xr * xr)
        lb = (n * logC - 1.5 * lg1 - (DEGREE + 1) * dr.log(R)
              - dr.log(1 - 1 / dr.maximum(R, 1.0001)))
        best = dr.minimum(best, dr.select(R > 1.5, lb, math.inf))
    rel = dr.log(n1 * fan) + 4 * log1p(rho) - log1p(-dr.minimum(rho, 0.5))
    return best + rel


def usable(A, n1, p_hat, rho, fan, log_budget, clip=None):
    """Lanes where the fan rule's bound is within the budget and no horizon cuts the light.

    Returns (use, zero): ``zero`` where the light lies entirely below A's horizon (value 0)."""
    a = dr.dot(A, p_hat)
    S = dr.norm(dr.cross(A, p_hat))
    margin = rho * 1.001 + 1e-6
    above = a > margin
    zero = a < -margin
    ok = (rho < RHO_MAX) & (above | zero)
    if clip is not None:
        ok &= dr.dot(clip, p_hat) > margin
    lb = log_bound(n1, a, S, rho, fan)
    # Negligible lobe: (A.w)^n <= ((a + rho) / (1 - rho))^n on the light; the true value and the
    # rule's (which clips A.w at 0 per node and ignores the clip horizon) both lie in
    # [0, fan (1 + rho)^3 Omega max], so either is within that of the other, whatever the horizons.
    # (every direction of the light is within asin(rho) of p^, so A.w <= cos(angle(A, p^) - asin(rho)))
    gap = dr.maximum(dr.atan2(S, a) - dr.asin(dr.minimum(rho, 0.5)), 0)
    sh = dr.sin(0.5 * gap)
    log_top = dr.select(gap < 0.5 * math.pi, log1p(-2 * sh * sh), -math.inf)
    small = dr.log(n1 * 0.5 * fan) + 7 * log1p(rho) - log1p(-dr.minimum(rho, 0.5)) + (n1 - 1) * log_top
    negligible = (rho < RHO_MAX) & (n1 > 2) & (small <= log_budget)
    return negligible | (ok & (zero | (lb <= log_budget))), zero & ok


def _diff_products(a, b, c, d):
    """a b - c d to about one rounding of the result (Kahan's fma form)."""
    w = c * d
    return dr.fma(a, b, -w) + dr.fma(-c, d, w)


def cross_accurate(a, b):
    """a x b with each component to about one rounding of itself (not of |a| |b|): A x p^ for a
    lobe axis A close to the light's direction p^, where the plain product would leave an error
    of eps relative to the lobe's angle, i.e. eps n theta in cos^n."""
    return type(a)(_diff_products(a.y, b.z, a.z, b.y), _diff_products(a.z, b.x, a.x, b.z),
                   _diff_products(a.x, b.y, a.y, b.x))


def triangle(A, n1, p_hat, Axp, wa, wb, diffuse=False):
    """sum over the rule's nodes of G(w) u du dv times det(p^, wa, wb) for the triangle (0, wa, wb).

    ``p_hat``: unit direction to the reference point; ``Axp`` = A x p^ (per lane, once; from
    :func:`cross_accurate` of A and p, divided by |p|, so that its rounding is relative to it);
    ``wa``, ``wb``: the vertex offsets divided by |p|. Signed (the fan's orientation).
    ``diffuse=True``: n = 1 (``n1`` ignored), without the power.
    """
    T = type(n1)
    n = n1 - 1
    ap = dr.dot(A, p_hat)
    e = wb - wa
    acc = T(0)
    for u, v, wt in RULE:
        y = u * dr.fma(e, v, wa)                          # node offset / |p|
        Ay = ap + dr.dot(A, y)                            # A.(p^ + y)
        uu = 1 + dr.fma(2, dr.dot(p_hat, y), dr.squared_norm(y))   # |p^ + y|^2
        if diffuse:
            g = Ay / (uu * uu)                            # n = 1: cos(theta) / |u|^3
        else:
            c = Axp + dr.cross(A, y)                      # A x (p^ + y), no cancellation
            # 1 - cos(theta) = |A x u|^2 / (|u| (|u| + A.u)), u = p^ + y: cos^n without
            # cancellation (its relative error is then ~ eps n theta, <= eps sqrt(n) where it matters)
            nu = dr.sqrt(uu)
            h = dr.squared_norm(c) / (nu * (nu + Ay))
            g = dr.exp(n * log1p(-dr.minimum(h, 1))) / (uu * nu)
        acc += wt * dr.select(Ay > 0, g, 0)
    return dr.dot(p_hat, dr.cross(wa, wb)) * acc


def lambert_telescoped(A, p, oa, ob):
    """The n = 1 edge term (A.m_e) theta_e of the edge p + oa -> p + ob, rewritten so that the
    part that cancels over a closed loop is summed exactly (docs/design.md §10).

    (A.m_e) theta_e = A.c_e w_e with c_e = a x b = p x (ob - oa) + oa x ob and
    w_e = theta_e / |c_e| = (theta / sin theta) / (|a| |b|). With w = 1 / |p|^2,
    sum_e c_e w = w sum_e oa x ob (the p x (ob - oa) parts telescope), so the term returned,

        A.c_e (w_e - w) + w A.(oa x ob),

    sums to the same over a loop, but each is of the order of the light's solid angle, not of its
    angle: w_e - w = t / (|a| |b|) - (|p|^2 (al_a + al_b) + al_a al_b) / ((|p|^2 + |a||b|) |a||b| |p|^2),
    t = theta / sin(theta) - 1, al = 2 p.o + |o|^2 (= |a|^2 - |p|^2), all without cancellation.
    Valid for a loop wholly above A's horizon (no clipping), as the plain n = 1 form.
    """
    c = dr.cross(p, ob - oa) + dr.cross(oa, ob)
    sc = dr.norm(c)
    pp = dr.squared_norm(p)
    al_a = dr.fma(2, dr.dot(p, oa), dr.squared_norm(oa))
    al_b = dr.fma(2, dr.dot(p, ob), dr.squared_norm(ob))
    ab = dr.sqrt((pp + al_a) * (pp + al_b))
    dot_ab = pp + dr.dot(p, oa + ob) + dr.dot(oa, ob)
    theta = atan2(sc, dot_ab)
    q = theta * theta
    series = q * (1 / 6 + q * (7 / 360 + q * (31 / 15120 + q * (127 / 604800))))
    direct = theta * ab / dr.select(sc > 0, sc, 1) - 1
    t = dr.select(theta < 0.25, series, direct)
    dw = t / ab - dr.fma(pp, al_a + al_b, al_a * al_b) / ((pp + ab) * ab * pp)
    return dr.dot(A, c) * dw + dr.dot(A, dr.cross(oa, ob)) / pp


# ---- the edge sum in the lobe's own frame (docs/design.md §10.5) ------------------------------
REST_Q = 30.0                         # R's integrand is cut where it falls below e^-Q of its start
REST_PANELS = ((0.0, 0.25), (0.25, 1.0))   # graded panels on [lambda1, lambda1 + h]
REST_G = 8                            # Gauss-Legendre points per panel
REST_C = 0.5                          # R-form where cos^(n+1)(theta) <= this on the whole boundary
#: shorter rules for pieces over which the integrand varies little: (largest log-variation
#: a = log(g(lam1) / g(lam1 + dlam)), Gauss-Legendre points on the one panel [lam1, lam1 + dlam]);
#: calibrated in Float64 by benchmarks/rest_calibration.py (docs/design.md §10.5)
REST_TIERS = ((1.5, 5), (4.5, 8))


def _rest_rule(panels=REST_PANELS, G=REST_G):
    t, w = np.polynomial.legendre.leggauss(G)
    t, w = 0.5 * (t + 1), 0.5 * w
    return [(a0 + (a1 - a0) * float(ti), (a1 - a0) * float(wi))
            for a0, a1 in panels for ti, wi in zip(t, w)]


REST_RULE = _rest_rule()


@functools.lru_cache(maxsize=None)
def _tier_rules(tiers):
    """((a_max, one-panel rule), ...) of ``tiers`` (:data:`REST_TIERS`), built once per value."""
    return tuple((a_max, _rest_rule(((0.0, 1.0),), G)) for a_max, G in tiers)


def rest(n1, sigma, k, lam1, dlam):
    """R = int cos^(n+1)(theta) dphi over the piece [lam1, lam1 + dlam] (0 <= lam1, lam1 + dlam
    <= pi/2) of an edge at sin(alpha) = sigma, cos(alpha) = k from A (arc length lambda from its
    foot): R = sigma int (k cos lambda)^(n+1) / D dlambda, D = sigma^2 + k^2 sin^2(lambda).

    The part of the edge term that does not telescope (T_e = Phi_e - R_e), computed directly
    to relative accuracy: the integrand decreases from lam1, and is cut at lam_t where
    cos(lam_t) = cos(lam1) e^(-Q/(n+1)) (the rest is <= e^-Q times its value at lam1, over an
    azimuth span <= pi); Gauss-Legendre on two graded panels of [lam1, lam_t] (design §10.5).
    Without derivatives (the renderer's primal, and lobe_integral's), a piece over which the
    integrand varies little, a = log(g(lam1) / g(lam1 + dlam)) <= 1.5 or <= 4.5 (then a < Q: the
    cut lies beyond it), takes one panel of 5 or 8 points instead (:data:`REST_TIERS`; calibrated
    in Float64, the largest errors 2.6e-7 and 8.3e-8 against 3.4e-7 for the 16-point rule:
    design §10.5).
    """
    T = type(n1)
    # in Float32 without derivatives, the functions are the arc kernel's polynomial ones (lam1
    # and the nodes lie in [0, pi/2]; values only), else the general ones
    fast = not dr.grad_enabled(n1, sigma, k, lam1, dlam)
    sin, exp, log1p_ = (sin_arc, exp_fast, log1p_fast) if fast else (dr.sin, dr.exp, log1p)
    s1, c1 = sincos_arc(lam1) if fast else dr.sincos(lam1)
    m = 0.5 * n1
    k2, sig2 = k * k, sigma * sigma

    def quad(rule, h, lam1, m, k2, sig2):
        acc = T(0)
        for t, w in rule:
            sl = sin(dr.fma(h, t, lam1))
            # (the floor keeps 1/D^2 finite for AD; where the R-form is used D >= ~1.39/(n+1))
            D = dr.clip(dr.fma(k2, sl * sl, sig2), 1e-12, 1 - 2 ** -23)
            acc = dr.fma(w, exp(m * log1p_(-D)) / D, acc)
        return acc

    def cut(dlam, lam1, m, k2, sig2):
        # the piece up to lam_t, where the integrand has fallen to e^-Q of its value at lam1:
        # sin^2(lam_t) = 1 - cos^2(lam1) e^(-2q) = s1^2 - c1^2 expm1(-2q), without cancellation
        q = REST_Q / n1
        st2 = dr.fma(s1, s1, -c1 * c1 * expm1(-2 * q))
        lam_t = (atan2_q1 if fast else dr.atan2)(dr.sqrt(dr.maximum(st2, 0)), c1 * exp(-q))
        h = dr.maximum(dr.minimum(dlam, lam_t - lam1), 0)
        return h * quad(REST_RULE, h, lam1, m, k2, sig2)

    if not fast:
        return sigma * cut(dlam, lam1, m, k2, sig2)
    # the integrand's log-variation over the whole piece, a = log(g(lam1) / g(lam1 + dlam)) =
    # (n+1) log(cos lam1 / cos lam2) + log(D2 / D1) (g decreases in lambda); where it is small
    # (then a < Q: the cut lies beyond the piece), a shorter one-panel rule on [lam1, lam2]
    # (REST_TIERS); a = inf where either ratio exceeds 2, NaN (an empty piece) takes the cut rule
    s2, c2 = sincos_arc(dr.minimum(lam1 + dlam, 0.5 * math.pi))
    x = c1 / c2 - 1
    y = k2 * (s2 - s1) * (s2 + s1) / dr.fma(k2, s1 * s1, sig2)
    a = dr.select((x <= 1) & (y <= 1), n1 * log1p_fast(x) + log1p_fast(y), math.inf)
    (a_lo, rule_lo), (a_hi, rule_hi) = _tier_rules(REST_TIERS)
    args = (dlam, lam1, m, k2, sig2)
    acc = dr.if_stmt(
        args=args, cond=a <= a_hi,
        true_fn=lambda *z: z[0] * dr.if_stmt(
            args=z, cond=a <= a_lo, true_fn=lambda *w: quad(rule_lo, *w),
            false_fn=lambda *w: quad(rule_hi, *w), label="hintegral_rest_short"),
        false_fn=cut, label="hintegral_rest_tier")
    return sigma * acc


def edge_lobe(A, Axp, p, oa, ob, n1, tol=1e-5, method='arc'):
    """(T_e, Phi_e, R_e, c_e) of the edge p + oa -> p + ob about the unit axis A, its frame formed
    from the light's reference point p (relative to the shading point), the small offsets oa, ob
    and Axp = A x p (:func:`cross_accurate`), so that the quantities the large-n kernel is
    sensitive to keep float32 precision relative to themselves (docs/design.md §10.5):

    * s = A.m = (Axp.(ob - oa) + A.(oa x ob)) / |c| (c = p x (ob - oa) + oa x ob = a x b):
      the plain A.m has an absolute error eps, i.e. a relative error eps / sigma, and the in-lobe
      L ~ sigma m dlambda inherits it (1e-4 at n = 1e4 for an edge 5e-4 from A);
    * the arc position of a from the foot, atan2(m.(A x a), A.a) with A x a = Axp + A x oa.

    No clipping to a second horizon (the light must lie wholly above it). R_e, c_e: see
    :func:`mitsuba_hintegral.render.arcs.arc_terms`.
    """
    s, k, la, delta, ok = _lobe_frame(A, Axp, p, oa, ob)
    return arc_terms(s, k, la, delta, n1, tol, ok, method, rest=rest)


def edge_rest(A, Axp, p, oa, ob, n1, tol=1e-5, method='arc'):
    """(T_e, R_e) of the edge p + oa -> p + ob in the lobe's frame (as :func:`edge_lobe`) by
    :func:`mitsuba_hintegral.render.arcs.arc_rest`: R_e by :func:`rest` and T_e = Phi_e - R_e
    where cos^(n+1) <= REST_C on the edge, else T_e by the kernel and R_e = arcs.NO_REST;
    per edge only one integral is evaluated. Over a closed boundary wholly above the clip horizon
    whose sum of R_e is finite, sum_e T_e = 2 pi w - sum_e R_e, 2 pi w = 2 pi round(sum_e (T_e +
    R_e) / 2 pi) (docs/design.md §10.4)."""
    s, k, la, delta, ok = _lobe_frame(A, Axp, p, oa, ob)
    return arc_rest(s, k, la, delta, n1, tol, ok, rest, dr.opaque(type(n1), REST_C), method)


def edge_rest_only(A, Axp, p, oa, ob, n1):
    """R_e of the edge p + oa -> p + ob in the lobe's frame (as :func:`edge_rest` gives it where
    cos^(n+1) <= REST_C on the edge), by :func:`mitsuba_hintegral.render.arcs.arc_rest_only`:
    for a light group whose value is known to be -sum_e R_e (the integrator's ``LOBE_R`` form)."""
    s, k, la, delta, ok = _lobe_frame(A, Axp, p, oa, ob)
    return arc_rest_only(s, k, la, delta, ok, n1, rest)


def _lobe_frame(A, Axp, p, oa, ob):
    """(s = A.m, k, arc position of the start from the foot, angle, ok) of :func:`edge_lobe`."""
    a = p + oa
    e = ob - oa
    oxo = dr.cross(oa, ob)
    c = dr.cross(p, e) + oxo
    sc = _norm(c)
    ok = sc > 0
    inv = 1 / dr.select(ok, sc, 1)
    m = c * inv
    s = dr.clip((dr.dot(Axp, e) + dr.dot(A, oxo)) * inv, -1, 1)
    kk = dr.fma(-s, s, 1)
    k = dr.select(kk > 0, dr.sqrt(dr.select(kk > 0, kk, 1)), 0)   # (a finite gradient at s = +-1)
    la = dr.atan2(dr.dot(m, Axp + dr.cross(A, oa)), dr.dot(a, A))
    dot_ab = dr.squared_norm(p) + dr.dot(p, oa + ob) + dr.dot(oa, ob)
    delta = atan2(sc, dot_ab)
    return s, k, la, delta, ok
