"""Lobe integrals over whole light polygons: :func:`lobe_integral` (the package's
``mitsuba_hintegral.lobe_integral``) and :func:`edge_sum_integral` (the edge sum alone).

The edge terms come from :mod:`.arcs` (docs/design.md §1); lights that subtend little are
integrated by the fan rule of :mod:`.small_light` where its bound holds, and the others' edge
terms formed in the lobe's frame where no clip horizon cuts them (docs/design.md §10). The
renderer does not use this module: its edge loop (:mod:`.edge_loop`) sums the same terms over a
flat edge buffer.
"""
import math
from dataclasses import dataclass

import drjit as dr

from . import small_light
from .arcs import _vtypes, clipped_edge_terms, close_polygon, edge_term, horizon_center


@dataclass
class _Lobe:
    """The lobe being integrated: A, its axis; N, the clip normal (None: no clip); n1, n + 1; c0,
    the horizon point of the light's side (arcs.horizon_center; unread without N)."""
    A: object
    N: object
    n1: object
    c0: object = None


@dataclass
class _Light:
    """A light polygon about its reference point c (relative to the shading point), as
    :func:`_polygon_loop` reads it: p_hat = c / |c|, Axp = A x p_hat; corners, offsets and w (the
    offsets / |c|) stacked by :func:`_stack` ((array, W)); K, its corner count; rel, the lanes
    whose edge terms are formed in the lobe's frame (with ``frame``)."""
    c: object
    p_hat: object
    Axp: object
    corners: tuple
    offsets: tuple
    w: tuple
    K: int
    rel: object


@dataclass(frozen=True)
class _Forms:
    """Which forms :func:`_polygon_loop` takes: tol and method, the kernel's; lambert, the
    telescoped n = 1 terms; diffuse, the fan rule's power-free n = 1 form; frame, the lobe's
    frame where ``rel``."""
    tol: float
    method: str
    lambert: bool
    diffuse: bool
    frame: bool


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
        _Lobe(A, N, n1, c0),
        _Light(c, p_hat, Axp, _stack(V, corners), _stack(V, offsets), _stack(V, w), K, rel),
        _Forms(tol, method, lambert, diffuse, frame))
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
def _polygon_loop(lobe, light, forms):
    """Sums over the K edges of a polygon (``light``, a :class:`_Light`; ``lobe``, a
    :class:`_Lobe`; ``forms``, :class:`_Forms`): edge terms T_e and Phi_e (clipped to N when
    given; in the lobe's frame where ``rel`` if ``frame``), the R_e and the largest cos^(n+1) on
    the boundary (where ``rel``, if ``frame``), the telescoped n = 1 terms, and the fan rule's
    triangles (see :func:`lobe_integral`)."""
    A, N, c0, n1 = lobe.A, lobe.N, lobe.c0, lobe.n1
    c, p_hat, Axp, K, rel = light.c, light.p_hat, light.Axp, light.K, light.rel
    tol, method, lambert, diffuse, frame = (forms.tol, forms.method, forms.lambert, forms.diffuse,
                                            forms.frame)
    (P, W), (O, _), (Wn, _) = light.corners, light.offsets, light.w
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


def _small_light(lobe, c, offsets, tol, diffuse=False):
    """(lanes where the fan rule's bound holds, its value) for reference point ``c`` and corner
    offsets ``offsets``: see :mod:`mitsuba_hintegral.render.small_light`. ``lobe``: a
    :class:`_Lobe` (its N the clip normal, None: none; c0 unread)."""
    A, n1, clip = lobe.A, lobe.n1, lobe.N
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
