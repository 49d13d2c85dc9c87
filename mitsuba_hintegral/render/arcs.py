"""One edge of a spherical polygon: its terms of a lobe integral, with hemisphere clipping.

For a unit axis A and a polygon P (corners relative to the shading point), docs/design.md §1:

    int_{P & {A.w >= 0}} (A.w)^n dw = (1/(n+1)) |sum_edges T_e|,

where for the great-circle arc of edge e (from v_i to v_{i+1}, in the positive sense about its
normal m_e) T_e = sign(A.m_e) * L(n, alpha_e, ...) with sin(alpha_e) = |A.m_e| (eqs. 1-3 of the
note, in the arc-length form of :mod:`mitsuba_hintegral.kernel.arc`).

No polygon is ever clipped explicitly, so every edge is independent (the renderer runs them in a
symbolic loop over a flat edge buffer and any polygon, convex or not, works):

* Clipping to the axis' own hemisphere is implicit: in polar coordinates about A, the radial
  integral saturates at 1/(n+1) beyond the horizon, so the part of an edge below A's horizon
  contributes exactly its signed azimuth span about A. The arc position lambda of a point on the
  edge's great circle is measured from the edge's foot (the point nearest A); the part with
  |lambda| <= pi/2 is above the horizon and is split at the foot into pieces [0, .] / [l1, l2].
* Clipping to a second hemisphere N.w >= 0 (the surface's horizon, for the specular lobe about R):
  an edge crossing N's horizon is cut at the crossing X, and the boundary arcs of P & H_N along
  N's horizon (from each exit to the next entry) are accounted for by +-E(c0 -> X), the
  contribution of the horizon arc from a reference point c0 to X. c0 is the centre of the half
  of N's horizon circle that faces the polygon's plane, which contains every crossing and every
  boundary arc, so E is single-valued there and pairing exits with entries is unnecessary.

Whole polygons are integrated from these terms in :mod:`.geometry` (``lobe_integral``), and by
the renderer's edge loop (:mod:`.edge_forms`, :mod:`.edge_loop`); :mod:`.small_light` forms the
same terms in the lobe's frame (:func:`arc_terms`, :func:`arc_rest`). Uses the kernel
(:mod:`mitsuba_hintegral.kernel`) only.
"""
import math

import drjit as dr

from ..errors import ParameterError
from ..kernel._jit import sincos_arc
from ..kernel.arc import atan2, phi_span
from ..kernel.grad import any_grad, arc_core_ad
from ..kernel.paper import L_paper

HALF_PI = math.pi / 2


def _norm(v):
    """|v| with a finite (zero) gradient at v = 0, where dr.norm's is NaN."""
    q = dr.squared_norm(v)
    ok = q > 0
    return dr.select(ok, dr.sqrt(dr.select(ok, q, 1)), 0)


def _vtypes(v):
    V = type(v)
    return V, dr.value_t(V)


def _piece(method, n1, sigma, k, lam1, dlam, tol):
    """L over [lam1, lam1 + dlam] by the arc kernel or, for ``method='paper'``, Tsumagari's program.

    The arc kernel is differentiable through its exact partials (:mod:`mitsuba_hintegral.kernel.grad`); the paper's
    program is not (AD would trace its loops)."""
    if method == "arc":
        return arc_core_ad(n1, sigma, k, lam1, dlam, tol)
    if any_grad(n1, sigma, lam1, dlam):
        raise ParameterError(f"method={method!r} is not differentiable, but gradients are "
                             "enabled on its inputs; use method='arc'")
    lam2 = lam1 + dlam
    ok = sigma > 0
    s = dr.select(ok, sigma, 1)
    beta1 = dr.atan2(dr.sin(lam1), s * dr.cos(lam1))
    horizon = lam2 >= HALF_PI
    beta2 = dr.select(horizon, HALF_PI, dr.atan2(dr.sin(lam2), s * dr.maximum(dr.cos(lam2), 0)))
    alpha = dr.atan2(sigma, k)
    L = L_paper(n1 - 1, alpha, beta1, beta2, dr.maximum(beta2 - beta1, 0), horizon)
    return dr.select(ok & (dlam > 0), L, 0)


def edge_lambert(A, a, b):
    """n = 1 edge term (exact): (A . m) * angle(a, b), with m = normalize(a x b)."""
    c = dr.cross(a, b - a)   # = a x b; b - a keeps float32 precision for small/far edges
    sc = _norm(c)
    ok = sc > 0
    # kernel.arc.atan2 (a polynomial, 1.5e-7): Dr.Jit's float32 atan2 errs by up to 8e-7,
    # which the cancelling sum of a small light amplifies (docs/design.md §10)
    return dr.select(ok, dr.dot(A, c) / dr.select(ok, sc, 1) * atan2(sc, dr.dot(a, b)), 0)


@dr.syntax
def edge_term(A, a, b, n1, tol=1e-5, active=True, method='arc'):
    """Signed edge term T_e and signed azimuth span Phi_e for the arc from ``a`` to ``b``.

    ``a``, ``b``: any length > 0 vectors, angle < pi. ``A`` is the unit lobe axis, ``n1 = n + 1``
    (a float array). The part of the arc above A's horizon gives sign(A.m) * L; the part below
    gives its signed azimuth span about A. Phi_e (the whole arc's signed azimuth span) sums to
    +-2 pi over a polygon that winds around A or -A, which :func:`close_polygon` needs.
    """
    V, T = _vtypes(a)
    c = dr.cross(a, b - a)   # = a x b; b - a keeps float32 precision for small/far edges
    sc = _norm(c)
    ok = active & (sc > 0)
    m = c / dr.select(ok, sc, 1)
    s = dr.dot(A, m)
    f = A - s * m
    kf = _norm(f)
    # Edge on A's horizon (A = +-m): any in-plane frame works, L is then the plain arc length.
    has_foot = kf > 1e-6
    fdir = dr.select(has_foot, f / dr.select(has_foot, kf, 1), dr.normalize(a))
    k = dr.select(has_foot, kf, 0)
    t = dr.cross(m, fdir)
    la = dr.atan2(dr.dot(a, t), dr.dot(a, fdir))
    delta = atan2(sc, dr.dot(a, b))
    T_e, Phi_e, _, _ = arc_terms(s, k, la, delta, n1, tol, ok, method)
    return T_e, Phi_e


def _arc_parts(la, delta, ok):
    """The part of the arc [la, la + delta] above A's horizon and its split at the foot:
    (lb, u1, u2, inside, straddle, p_lo, p_hi, q_hi); pieces [p_lo, p_hi] (>= 0) and, where
    ``straddle``, [0, q_hi] (see :func:`arc_terms`)."""
    lb = la + delta

    # The part of [la, lb] above the horizon: [-pi/2, pi/2] or its copy shifted by 2 pi.
    u1, u2 = dr.maximum(la, -HALF_PI), dr.minimum(lb, HALF_PI)
    wrap = lb > 3 * HALF_PI
    u1 = dr.select(wrap, -HALF_PI, u1)
    u2 = dr.select(wrap, lb - 4 * HALF_PI, u2)
    inside = ok & (u2 > u1)
    u2 = dr.select(inside, u2, u1)

    # Split at the foot: one piece [p_lo, p_hi] (>= 0) and, when straddling, a second [0, q_hi].
    straddle = (u1 < 0) & (u2 > 0)
    pos = u1 >= 0
    p_lo = dr.select(straddle, 0, dr.select(pos, u1, -u2))
    p_hi = dr.select(straddle, -u1, dr.select(pos, u2, -u1))
    q_hi = dr.select(straddle, u2, 0)
    p_lo = dr.maximum(p_lo, 0)
    return lb, u1, u2, inside, straddle, p_lo, p_hi, q_hi


def _c_near(k, n1, inside, straddle, p_lo):
    """c_e = cos^(n+1)(theta) at the point of the edge's part above A's horizon nearest A (the
    foot where the part straddles it, else its start p_lo): cos(theta) = k cos(lambda); 0 where
    there is no such part."""
    kc = k * sincos_arc(dr.select(straddle, 0, p_lo))[1]
    return dr.select(inside & (kc > 0), dr.exp(n1 * dr.log(dr.select(kc > 0, kc, 1))), 0)


def _spans(sigma, la, lb, u1, u2, delta, inside):
    """(span_all, below): the (unsigned) azimuth spans about A of the whole arc [la, lb] and of
    its part below A's horizon (0 exactly where there is none), as in :func:`arc_terms`."""
    sa, ca = dr.sincos(la)
    sb, cb = dr.sincos(lb)
    span_all = phi_span(sigma, ca, sa, cb, sb, dr.sin(delta))
    s1, c1 = sincos_arc(u1)              # (u1, u2 in [-pi/2, pi/2]: the polynomial ones in float32)
    s2, c2 = sincos_arc(u2)
    span_in = dr.select(inside, phi_span(sigma, c1, s1, c2, s2, dr.sin(u2 - u1)), 0)
    # No part below the horizon: 0 exactly (span_all - span_in would leave u * span_all).
    full = (la >= -HALF_PI) & (lb <= HALF_PI)
    return span_all, dr.select(full, 0, dr.maximum(span_all - span_in, 0))


NO_REST = 1e30                  # arc_rest's R_e where the R-form does not apply (a marker)


@dr.syntax
def arc_rest(s, k, la, delta, n1, tol, ok, rest, rest_c, method='arc'):
    """(T_e, R_e) of an edge from its frame about A (as :func:`arc_terms`), for the renderer's
    choice between the L-form sum_e T_e and the R-form 2 pi w - sum_e R_e (docs/design.md §10.4).

    Where the largest cos^(n+1)(theta) on the edge's part above A's horizon, c_e, is <= ``rest_c``,
    R_e = sign(s) int cos^(n+1)(theta) dphi over that part (``rest``) and T_e = Phi_e - R_e (Phi_e
    the edge's signed azimuth span; R_e <= Phi_e / 2 there, so the difference keeps T_e to a few
    eps of itself); elsewhere T_e from the kernel's L, as :func:`arc_terms`, and R_e = NO_REST
    (so a boundary's sum of R_e is >= NO_REST / 2 exactly where the R-form does not apply to
    it). Per lane only one of the two integrals is evaluated (a symbolic conditional)."""
    T = type(s)
    sigma = dr.minimum(dr.abs(s), 1)
    lb, u1, u2, inside, straddle, p_lo, p_hi, q_hi = _arc_parts(la, delta, ok)
    c_e = _c_near(k, n1, inside, straddle, p_lo)
    span_all, below = _spans(sigma, la, lb, u1, u2, delta, inside)
    dlam = dr.select(inside, p_hi - p_lo, 0)
    use_r = c_e <= rest_c
    val = T(0)                           # R or L over the first piece
    if dr.hint(use_r, label="hintegral_rest_form"):
        val = rest(n1, sigma, k, p_lo, dlam)
    else:
        val = _piece(method, n1, sigma, k, p_lo, dlam, tol)
    second = T(0)                        # the same over the second piece [0, q_hi]
    if dr.hint(inside & straddle, label="hintegral_rest_second_piece"):
        if dr.hint(use_r, label="hintegral_rest_form_second"):
            second = rest(n1, sigma, k, T(0), q_hi)
        else:
            second = _piece(method, n1, sigma, k, T(0), q_hi, tol)
    val += second
    sgn = dr.select(ok, dr.sign(s), 0)
    T_e = sgn * dr.select(use_r, span_all - val, val + below)
    return T_e, dr.select(use_r, sgn * val, NO_REST)


@dr.syntax
def arc_rest_only(s, k, la, delta, ok, n1, rest):
    """R_e alone (as :func:`arc_rest` gives it where c_e <= rest_c), for an edge of a light group
    known to need the R-form with winding 0 (the integrator's ``LOBE_R`` form: the lobe axis
    outside the group's bounding cap and cos^(n+1) <= REST_C on all of it, docs/design.md
    §10.4): neither the azimuth spans nor c_e are formed."""
    T = type(s)
    sigma = dr.minimum(dr.abs(s), 1)
    lb, u1, u2, inside, straddle, p_lo, p_hi, q_hi = _arc_parts(la, delta, ok)
    val = rest(n1, sigma, k, p_lo, dr.select(inside, p_hi - p_lo, 0))
    second = T(0)                        # R over the second piece [0, q_hi]
    if dr.hint(inside & straddle, label="hintegral_rest_only_second_piece"):
        second = rest(n1, sigma, k, T(0), q_hi)
    return dr.select(ok, dr.sign(s), 0) * (val + second)


@dr.syntax
def arc_terms(s, k, la, delta, n1, tol, ok, method='arc', rest=None):
    """(T_e, Phi_e, R_e, c_e) of an edge from its frame about A: s = A.m (m the edge's unit
    normal), k = |A - s m|, la the arc position of its start from the foot, delta its angle.

    With ``rest`` (a function (n1, sigma, k, lam1, dlam) -> int cos^(n+1)(theta) dphi over the
    piece, :func:`mitsuba_hintegral.render.small_light.rest`), also R_e = sign(s) * the integral
    of cos^(n+1)(theta) dphi over the edge's part above A's horizon (so that T_e = Phi_e - R_e
    exactly, docs/design.md §10.5) and c_e, the largest cos^(n+1)(theta) on that part; else 0, 0.
    """
    T = type(s)
    sigma = dr.minimum(dr.abs(s), 1)
    lb, u1, u2, inside, straddle, p_lo, p_hi, q_hi = _arc_parts(la, delta, ok)
    L_in = _piece(method, n1, sigma, k, p_lo, dr.select(inside, p_hi - p_lo, 0), tol)
    # The second piece only where the edge straddles its foot: a symbolic conditional, so SIMD
    # packets (GPU warps) without such a lane skip its setup entirely.
    second = T(0)                        # L over the second piece [0, q_hi]
    if dr.hint(inside & straddle, label="hintegral_edge_second_piece"):
        second = _piece(method, n1, sigma, k, T(0), q_hi, tol)
    L_in += second

    # Azimuth span of the whole arc and of its part below the horizon.
    span_all, below = _spans(sigma, la, lb, u1, u2, delta, inside)
    sgn = dr.select(ok, dr.sign(s), 0)
    R_e, c_e = T(0), T(0)
    if dr.hint(rest is not None, mode="scalar"):
        R_in = rest(n1, sigma, k, p_lo, dr.select(inside, p_hi - p_lo, 0))
        R_in += dr.select(inside & straddle, rest(n1, sigma, k, T(0), q_hi), 0)
        c_e = _c_near(k, n1, inside, straddle, p_lo)
        R_e = sgn * dr.select(inside, R_in, 0)
    return sgn * (L_in + below), sgn * span_all, R_e, c_e


def closed_sum(T_sum, Phi_sum, A, d):
    """The signed sum whose magnitude :func:`close_polygon` returns: T_sum less the winding where
    the polygon contains -A (its sign is the boundary's orientation about A)."""
    winding = dr.round(Phi_sum * (0.5 / math.pi)) * (2 * math.pi)
    return T_sum - dr.select(dr.dot(d, A) < 0, winding, 0)


def close_polygon(T_sum, Phi_sum, A, d):
    """(n+1) * lobe integral from the sums of T_e and Phi_e over a closed boundary.

    The edge sum integrates from each boundary point outward in polar coordinates about A; a
    polygon containing -A (the azimuth sum is +-2 pi and the polygon lies on -A's side of the
    origin, d.A < 0) needs its winding subtracted (:func:`closed_sum`). ``d``: a direction with P
    inside d.w > 0.
    """
    return dr.abs(closed_sum(T_sum, Phi_sum, A, d))


def horizon_center(N, d):
    """Unit vector on N's horizon circle closest to direction ``d`` (the polygon's side)."""
    c = d - dr.dot(d, N) * N
    nc = _norm(c)
    ok = nc > 1e-7
    # Any vector on the horizon will do when d is along N (then no edge crosses the horizon).
    alt = dr.cross(N, dr.select(dr.abs(N.x) < 0.9, type(N)(1, 0, 0), type(N)(0, 1, 0)))
    return dr.select(ok, c / dr.select(ok, nc, 1), dr.normalize(alt))


@dr.syntax
def clipped_edge_terms(A, N, c0, a, b, n1, tol=1e-5, active=True, lambert=False, method='arc'):
    """T_e of edge a -> b for the polygon clipped to N.w >= 0, plus its horizon-arc term.

    With ``lambert=True`` the n = 1 exact form is used (``n1`` ignored).
    """
    da, db = dr.dot(N, a), dr.dot(N, b)
    ina, inb = da >= 0, db >= 0
    cross = ina != inb
    t = da / dr.select(cross, da - db, 1)
    X = dr.fma(b - a, t, a)
    a2 = dr.select(ina, a, X)
    b2 = dr.select(inb, b, X)
    act = active & (ina | inb)
    # exit (a inside, b outside): the boundary goes on along the horizon from X: -E(c0 -> X)
    sgn = dr.select(ina, -1, 1)
    if dr.hint(lambert, mode="scalar"):
        body = dr.select(act, edge_lambert(A, a2, b2), 0)
        arc = dr.select(active & cross, edge_lambert(A, c0, X), 0)
        return body + sgn * arc
    body, body_phi = edge_term(A, a2, b2, n1, tol, act, method)
    # The horizon arc only for edges that cross N's horizon (a symbolic conditional: packets
    # without a crossing skip it).
    T = type(da)
    arc, arc_phi = T(0), T(0)            # E(c0 -> X) and its azimuth span
    if dr.hint(active & cross, label="hintegral_horizon_arc"):
        arc, arc_phi = edge_term(A, c0, X, n1, tol, True, method)
    return body + sgn * arc, body_phi + sgn * arc_phi
