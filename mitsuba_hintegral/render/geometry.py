"""Spherical polygons: lobe integrals over a light polygon, edge by edge, with hemisphere clipping.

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
"""
import math

import drjit as dr

from ..errors import ParameterError
from ..kernel._jit import sincos_arc
from ..kernel.arc import atan2, phi_span
from ..kernel.grad import any_grad, arc_core_ad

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
    from ..kernel.paper import L_paper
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
    # atan2 with a Newton step (kernel/arc.py): Dr.Jit's float32 atan2 errs by up to 8e-7,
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


def polygon_normal(vertices):
    """Newell's area vector of a polygon (any origin): sum_i v_i x v_{i+1}."""
    K = len(vertices)
    acc = dr.cross(vertices[0], vertices[1 % K])
    for i in range(1, K):
        acc += dr.cross(vertices[i], vertices[(i + 1) % K])
    return acc


def lobe_integral(axis, n, vertices, tol=1e-5, clip_normal=None, center=None, method='arc'):
    """int over P & {axis.w >= 0} (& {clip_normal.w >= 0}) of (axis.w)^n dw.

    Parameters
    ----------
    axis : Vector3 array (normalised inside)
    n : number or float array, >= 1
    vertices : list of Vector3 arrays, the polygon's corners relative to the shading point (any
        scale, either orientation; planar, not through the origin; convex or not); with
        ``center``, the corners relative to ``center`` instead
    tol : relative tolerance of each H-integral (see :func:`mitsuba_hintegral.L_arc`)
    clip_normal : optional Vector3 array; if given, the polygon is also clipped to its hemisphere
        (the Tanaka-Takahashi specular term uses axis = R, clip_normal = N)
    center : optional Vector3 array, a reference point c in the polygon's plane near it, relative
        to the shading point; ``vertices`` are then the offsets v_i - c (small for a small light,
        so their rounding is relative to its size, not to its distance: the integrator's form,
        docs/design.md §10). Default: c = the mean of the corners.

    method : 'arc' or 'paper', the kernel of the edge terms (as the integrator's ``method``)

    Lights that subtend little (where the bound of :mod:`mitsuba_hintegral.render.small_light` is below
    tol / 10 and no horizon cuts them) are integrated over their area about c; the rest by the
    edge sum. Where no clip horizon cuts the light, the edge terms are formed in the lobe's frame
    from c and the offsets (:func:`small_light.edge_lobe`), and where cos^(n+1) is <= 1/2 on the
    whole boundary (a lobe off the light's edges) summed in the R-form, winding - sum_e R_e, whose
    terms do not cancel (docs/design.md §10.5). Otherwise (:func:`edge_sum_integral`) the absolute
    error floor is about eps * sum_e |T_e| / (n + 1).

    Returns the float array of the vertices' type.
    """
    if len(vertices) < 3:
        raise ValueError(f"vertices must hold at least 3 corners, got {len(vertices)}")
    from . import small_light
    V, T = _vtypes(vertices[0])
    A = dr.normalize(V(axis))
    n1 = (T(n) if dr.is_array_v(n) else dr.opaque(T, float(n))) + 1
    K = len(vertices)
    if center is None:
        corners = [V(v) for v in vertices]
        c = sum(corners[1:], corners[0]) * (1.0 / K)
        offsets = [v - c for v in corners]
    else:
        c = V(center)
        offsets = [V(v) for v in vertices]
        corners = [c + o for o in offsets]
    N = None if clip_normal is None else dr.normalize(V(clip_normal))
    # (a Python n = 1 takes the rule's power-free n = 1 form, as the integrator's diffuse term)
    diffuse = not dr.is_array_v(n) and float(n) == 1.0
    lambert = dr.is_array_v(n) or float(n) == 1.0
    # per-polygon quantities (cheap, unrolled): the side d of the polygon's plane, the reference
    # point's distance, the angular radius and the fan ratio of the rule (small_light.py)
    nP = polygon_normal(corners)
    d = dr.select(dr.dot(nP, corners[0]) >= 0, nP, -nP)
    c0 = horizon_center(N, d) if N is not None else V(0)
    pn, ok, p_hat, w, rho, fan = _fan_setup(c, offsets)
    Axp = small_light.cross_accurate(A, c) / dr.select(ok, pn, 1)
    # the per-edge terms in one symbolic loop over the corners (an unrolled loop made kernels,
    # and their reverse-mode AD, too large to compile in reasonable time)
    # the edge sum in the lobe's frame (small_light.edge_lobe) where no clip horizon cuts the light;
    # not in differentiated calls (design §10.5: the plain edge form's derivatives, and kernels
    # whose AD graph stays small enough to compile quickly)
    frame = not dr.grad_enabled(A, n1, c, offsets, N)
    margin = rho * 1.001 + 1e-6
    rel = ok & (rho < 0.5)
    if N is not None:
        rel &= dr.dot(N, c) > margin * pn
    total, phi, tele, fan_sum, rest, cmax = _polygon_loop(
        A, N, c0, n1, tol, c, p_hat, Axp, _stack(V, corners), _stack(V, offsets), _stack(V, w), K,
        lambert, diffuse, rel, method, frame)
    if frame:
        # R-form (design §10.5): where cos^(n+1) is small on the whole boundary, the edge terms
        # are T_e = Phi_e - R_e, the spans Phi_e sum to the winding exactly, and only the R_e
        # are summed
        winding = dr.round(phi * (0.5 / math.pi)) * (2 * math.pi)
        use_rest = rel & (n1 > 2) & (cmax <= small_light.REST_C)
        total = dr.select(use_rest, winding - rest, total)
    edge_form = close_polygon(total, phi, A, d) / n1
    if lambert:
        margin = rho * 1.001 + 1e-6
        t_ok = (n1 == 2) & ok & (rho < small_light.RHO_MAX) & (dr.dot(A, c) > margin * pn)
        if N is not None:
            t_ok &= dr.dot(N, c) > margin * pn
        edge_form = dr.select(t_ok, 0.5 * dr.abs(tele), edge_form)
    log_budget = dr.opaque(T, math.log(0.1 * tol))
    use, zero = small_light.usable(A, n1, p_hat, rho, fan, log_budget, N)
    return dr.select(use & ok, dr.select(zero, 0, dr.abs(fan_sum)), edge_form)


def edge_sum_integral(axis, n, vertices, tol=1e-5, clip_normal=None):
    """:func:`lobe_integral` by the edge sum alone (any light size; see its error floor there)."""
    V, T = _vtypes(vertices[0])
    A = dr.normalize(V(axis))
    vertices = [V(v) for v in vertices]
    n1 = (T(n) if dr.is_array_v(n) else dr.opaque(T, float(n))) + 1
    K = len(vertices)
    nP = polygon_normal(vertices)
    d = dr.select(dr.dot(nP, vertices[0]) >= 0, nP, -nP)
    total, phi = T(0), T(0)
    if clip_normal is not None:
        N = dr.normalize(V(clip_normal))
        c0 = horizon_center(N, d)
    for i in range(K):
        a, b = vertices[i], vertices[(i + 1) % K]
        if clip_normal is None:
            t, p = edge_term(A, a, b, n1, tol)
        else:
            t, p = clipped_edge_terms(A, N, c0, a, b, n1, tol)
        total += t
        phi += p
    return close_polygon(total, phi, A, d) / n1


def _fan_setup(c, offsets):
    """(|c|, |c| > 0, c/|c|, offsets/|c|, angular radius rho, fan ratio) of a light about its
    reference point ``c`` (relative to the shading point), for the fan rule of
    :mod:`mitsuba_hintegral.render.small_light`."""
    K = len(offsets)
    pn = dr.norm(c)
    ok = pn > 0
    p_hat = c / dr.select(ok, pn, 1)
    w = [o / dr.select(ok, pn, 1) for o in offsets]
    rho = dr.norm(w[0])
    for wi in w[1:]:
        rho = dr.maximum(rho, dr.norm(wi))
    dets = [dr.dot(p_hat, dr.cross(w[i], w[(i + 1) % K])) for i in range(K)]
    signed = sum(dets[1:], dets[0])
    fan = sum((dr.abs(x) for x in dets[1:]), dr.abs(dets[0])) / dr.maximum(dr.abs(signed), 1e-30)
    return pn, ok, p_hat, w, rho, fan


def _stack(V, vs):
    """K Vector3 arrays (broadcast to a common width W) as one array of width K*W, corner-major,
    and W."""
    W = max(dr.width(v) for v in vs)
    out = dr.zeros(V, len(vs) * W)
    lane = dr.arange(dr.uint32_array_t(dr.value_t(V)), W)
    for k, v in enumerate(vs):
        dr.scatter(out, V(v) + dr.zeros(V, W), k * W + lane)
    return out, W


@dr.syntax
def _polygon_loop(A, N, c0, n1, tol, c, p_hat, Axp, corners, offsets, w, K, lambert, diffuse,
                  rel, method, frame):
    """Sums over the K edges of a polygon: edge terms T_e and Phi_e (clipped to N when given; in
    the lobe's frame where ``rel`` if ``frame``), the R_e and the largest cos^(n+1) on the
    boundary (where ``rel``, if ``frame``), the telescoped n = 1 terms, and the fan rule's
    triangles (see :func:`lobe_integral`)."""
    from . import small_light
    (P, W), (O, _), (Wn, _) = corners, offsets, w
    T = type(n1)
    UInt = dr.uint32_array_t(T)
    lane = dr.arange(UInt, W)
    total, phi, tele, fan_sum = T(0), T(0), T(0), T(0)   # T_e, Phi_e, telescoped, fan sums
    rest, cmax = T(0), T(0)                               # sum of R_e; max of c_e
    Axc = small_light.cross_accurate(A, c) if frame else None   # A x c, each component to ~1 rounding
    i = UInt(0)                                           # edge index
    while dr.hint(i < K, label="hintegral_polygon_edges", max_iterations=K,
                  exclude=[P, O, Wn]):
        ia, ib = i * W + lane, ((i + 1) % K) * W + lane
        a, b = dr.gather(type(A), P, ia), dr.gather(type(A), P, ib)
        oa, ob = dr.gather(type(A), O, ia), dr.gather(type(A), O, ib)
        if dr.hint(N is None, mode="scalar"):
            t, p = edge_term(A, a, b, n1, tol, method=method)
        else:
            t, p = clipped_edge_terms(A, N, c0, a, b, n1, tol, method=method)
        if dr.hint(frame, mode="scalar"):
            tr, pr, r, ce = small_light.edge_lobe(A, Axc, c, oa, ob, n1, tol, method)
            t = dr.select(rel, tr, t)
            p = dr.select(rel, pr, p)
            rest += dr.select(rel, r, 0)
            cmax = dr.maximum(cmax, dr.select(rel, ce, 1))
        total += t
        phi += p
        if dr.hint(lambert, mode="scalar"):
            tele += small_light.lambert_telescoped(A, c, oa, ob)
        fan_sum += small_light.triangle(A, n1, p_hat, Axp, dr.gather(type(A), Wn, ia),
                                        dr.gather(type(A), Wn, ib), diffuse=diffuse)
        i += 1
    return total, phi, tele, fan_sum, rest, cmax


def _small_light(A, n1, c, offsets, tol, clip, diffuse=False):
    """(lanes where the fan rule's bound holds, its value) for reference point ``c`` and corner
    offsets ``offsets``: see :mod:`mitsuba_hintegral.render.small_light`."""
    from . import small_light
    T = type(n1)
    K = len(offsets)
    pn, ok, p_hat, w, rho, fan = _fan_setup(c, offsets)
    log_budget = dr.opaque(T, math.log(0.1 * tol))
    use, zero = small_light.usable(A, n1, p_hat, rho, fan, log_budget, clip)
    Axp = small_light.cross_accurate(A, c) / dr.select(ok, pn, 1)
    acc = T(0)
    for i in range(K):
        acc += small_light.triangle(A, n1, p_hat, Axp, w[i], w[(i + 1) % K], diffuse=diffuse)
    return use & ok, dr.select(zero, 0, dr.abs(acc))
