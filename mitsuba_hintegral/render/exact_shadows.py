"""``shadows="exact"``: the covered part of every light by edge sums, Monte Carlo only where two
counted layers overlap (docs/design.md §8.6).

For a shading point x and light group j (polygon P, integrand g of :func:`.shadows.integrand`),
with D(w) the number of *counted* crossings of the segment from x towards P along w (faces of a
closed mesh that face x, every face of an open one; :mod:`.occluders`) and V the visibility,

    int_P g V = U_j - I_cov + R,    I_cov = int_P g D,    R = int_P g (V - 1 + D).

I_cov is a sum of the renderer's own edge terms E(u, v) (:func:`.arcs.clipped_edge_terms`: the
diffuse and specular terms, clipped to the surface's hemisphere, the same kernel and ``tol``):

    I_cov = sum_e m_e [ w(c_e) E(c_e, d_e) - sum_x s_x E(x, d_e) ]
          + sum_{light edges a -> b} [ D(a) E(a, b) + sum_x m s_x E(x, b) ],

e = c_e -> d_e the counted edges with multiplicity m_e (:mod:`.occluders`) clipped to the slab
between x and the light's plane, w(c) = 1 where c's projection from x lies inside P (a crossing
number in P's plane), x their crossings with P's edges (s_x = +1 where the light edge enters the
counted region), D(a) the counted crossings of the segment x -> a (one multi-hit ray,
:func:`count_layers`). The candidates come from the occluder tree (:mod:`.occluders`, packed
rows): a lane visits the nodes whose bounding sphere meets the cone from x around the light's
bounding sphere and the pyramid from x over its outline box, short of its plane, and skips
nodes whose faces all face x or all face away (no silhouette) and flat nodes that no segment to
the light crosses.

A ``sphere`` (uniformly scaled) counts as the regular polygon inscribed in its silhouette circle
seen from x, a ``disk`` as the polygon inscribed in it (:class:`Proxy`: in the edge sums as
counted edges, in D along every ray), so the sliver between the curve and the polygon is all R
sees of them; other shapes that are no mesh (``cylinder``, ellipsoids) are left to R whole.

R is estimated with light samples as :mod:`.shadows` draws them (solid-angle sampling of the
chosen light's triangles), D counted along each shadow ray by the same rule: a sample's value is
g (D - B) / p, B = 1 where the ray is blocked. It is exactly 0 wherever the ray crosses at most
one counted layer and nothing uncounted: such pixels carry no shadow noise. The light is chosen
by its covered value (the edge sums' I_cov), plus, where Monte Carlo must see more (a light an
occluder touches, a lane whose ray counts disagree, a proxy's sliver, a scene with shapes that
are neither mesh, sphere nor disk), a share by its size, so the estimate stays unbiased everywhere.

Derivatives: exact with respect to k_d and k_s (the edge sums and R are linear in them); with
respect to n and the lights' radiance, those of the residual estimator (:mod:`.shadows`, whose
correction has the same expectation as -I_cov + R: the integrator adds its derivative, not its
value, in differentiated renders), so exactly what ``residual`` gives; with respect to the mesh
vertices of occluders and lights, the covered part's exact derivative (:mod:`.exact_shadow_grad`,
docs/design.md §8.7).
"""
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from . import group_bounds
from .arcs import clipped_edge_terms, closed_sum, horizon_center
from .edge_topology import NO_GROUP
from .jit import _if, _packets
from ..kernel._jit import array4_t
from .lanes import ShadingPoint
from .shadows import PHI, INV_PI, LightChoice, _frac, sample_light
from .spherical_sampling import cosine_power_pdf

#: Hits a layer-counting ray follows at most (a lane that needs more falls back to Monte Carlo).
MAX_LAYERS = 32

#: Sides of the polygon inscribed in a sphere's silhouette circle (or in a disk) that stands in
#: for it in D (the sliver between the curve and the polygon, 0.64 % of the area, is left to R).
PROXY_SIDES = 32

#: The light's boundary winds negatively in the edge terms' sense seen from its front: the sign
#: that turns the sums of covered edges into the covered integral (checked by the tests).
ORIENT = -1.0

#: Test hooks (tests/render/test_exact_shadows.py): ``flip_crossings`` gives every crossing the
#: wrong sign and ``drop_silhouettes`` leaves the occluders' edges out (negative controls);
#: ``no_residual`` leaves R out (the value is then U - I_cov, which the tests check exactly).
CONTROL = {"flip_crossings": False, "drop_silhouettes": False, "no_residual": False}


@dataclass(frozen=True)
class ExactConfig:
    """What the exact shadow term reads that no lane changes: ``scene``; ``ob``, the occluder
    buffers (:class:`.occluders.OccluderPlan`'s ``device``, with ``n_nodes``); ``sb``, the shadow
    buffers (:func:`.shadows.shadow_buffers`); ``lg``, the light groups' arrays
    (:func:`light_groups`); ``K``, the light samples per ``sample()`` call; ``tol``, ``method``,
    the kernel's; ``uncounted``, whether the scene has occluders that are no mesh; ``log_budget``,
    the edge buffer's log(0.1 tol) (the specular cull's, :mod:`.group_bounds`)."""
    scene: object
    ob: dict
    sb: dict
    lg: dict
    K: int
    tol: float
    method: str
    uncounted: bool
    log_budget: object


@dataclass
class Plane:
    """A light group at the lanes: ``C`` its reference point, ``nf`` its front normal, ``rho`` its
    bounding radius, ``h`` the lanes' height above its plane, ``t1``, ``t2`` a frame of the plane
    (right-handed about nf), ``first``, ``end`` its edges in the edge buffer, ``g`` its index,
    ``box`` its outline's bounding box in the frame (:func:`light_groups`)."""
    C: object
    nf: object
    rho: object
    h: object
    t1: object
    t2: object
    first: object
    end: object
    g: object
    box: object


@dataclass
class Cover:
    """A light group's covered sums at the lanes: Td (diffuse), Ts, Ps (specular T and azimuth
    spans), any (1 where an occluder's bounds meet the light's shadow cone)."""
    Td: object
    Ts: object
    Ps: object
    any: object


def _frame(nf):
    """A frame (t1, t2) of the plane with normal nf, right-handed about it."""
    t1 = dr.normalize(dr.cross(nf, dr.select(dr.abs(nf.x) < 0.9, mi.Vector3f(1, 0, 0),
                                             mi.Vector3f(0, 1, 0))))
    return t1, dr.cross(nf, t1)


@dr.syntax
def _outline_box(q, first, end):
    """Per group (lanes): the bounding box (x_min, y_min, x_max, y_max) of its edges' plane
    coordinates ``q`` (packed rows a.x, a.y, b.x, b.y), one loop over its edges."""
    k = mi.UInt32(first)
    lo = mi.Point2f(math.inf, math.inf)
    hi = mi.Point2f(-math.inf, -math.inf)
    while k < end:
        qq = _packets(q, k, 4)[0]
        lo = dr.minimum(lo, mi.Point2f(qq[0], qq[1]))
        hi = dr.maximum(hi, mi.Point2f(qq[0], qq[1]))
        k += 1
    return mi.Vector4f(lo.x, lo.y, hi.x, hi.y)


def light_groups(edges, sb):
    """Per light group (device arrays, detached): its first edge and one past its last
    (``first``, ``end``, made on the host with the light plan: ``sb["group_first"]``,
    ``sb["group_end"]``), front normal ``nf``, reference point ``C``, bounding radius ``rho``,
    plane frame ``t1``, ``t2``, the bounding box of its outline in that frame (``box``: x_min,
    y_min, x_max, y_max) and the reference triangle that C and nf come from (``ref``, its
    corners; ``uv``, ``sign``: :func:`.edge_topology.gather`); per edge its ends ``a``, ``b`` and their plane coordinates as one packed
    row of 4 floats (``q``: a.x, a.y, b.x, b.y; read by one packet gather). From the edge buffer
    ``edges`` and its shadow buffers ``sb``; device operations only (so a frozen function can
    record them)."""
    from .edge_topology import _interleave
    f, e = sb["group_first"], sb["group_end"]
    with dr.suspend_grad():
        C = dr.gather(mi.Vector3f, dr.detach(edges["center"] + edges["center_lo"]), f)
        nf = dr.gather(mi.Vector3f, dr.detach(edges["normal"]), f)
        rho = dr.gather(mi.Float, dr.detach(edges["radius"]), f)
        t1, t2 = _frame(nf)
        a, b = dr.detach(edges["a"]), dr.detach(edges["b"])
        gid = sb["gid"]
        Ce, t1e, t2e = (dr.gather(mi.Vector3f, v, gid) for v in (C, t1, t2))
        qa = mi.Point2f(dr.dot(a - Ce, t1e), dr.dot(a - Ce, t2e))
        qb = mi.Point2f(dr.dot(b - Ce, t1e), dr.dot(b - Ce, t2e))
        q = _interleave([qa.x, qa.y, qb.x, qb.y])
        box = _outline_box(q, f, e)
        ref = tuple(dr.gather(mi.Vector3f, dr.detach(r), f) for r in edges["ref"])
        uv, sign = dr.gather(mi.Vector2f, edges["uv"], f), dr.gather(mi.Float, edges["sign"], f)
    lg = dict(first=f, end=e, C=C, nf=nf, rho=rho, t1=t1, t2=t2, a=a, b=b, q=q, box=box,
              ref=ref, uv=uv, sign=sign, G=sb["groups"])
    dr.eval(lg["C"], lg["nf"], lg["rho"], t1, t2, a, b, q, box, ref, uv, sign)
    return lg


def _eps(x):
    """The dead zone of the side tests at x: a face whose plane passes closer than this to x is
    seen edge-on (s = 0: it counts nowhere)."""
    return 2e-6 * (1 + dr.max(dr.abs(x)))


def _side(ob, f, x, g, eps, active):
    """s_f in {-1, 0, +1}: the side of face f's plane that x lies on (0 in the dead zone, for no
    face, and for faces of light group g itself)."""
    ok = active & (f != 0xFFFFFFFF)
    n = dr.gather(mi.Vector3f, ob["fn"], f, ok)
    p = dr.gather(mi.Vector3f, ob["fp"], f, ok)
    ok &= dr.gather(mi.UInt32, ob["fgroup"], f, ok) != g
    v = dr.dot(n, x - p)
    return dr.select(ok & (v > eps), 1.0, dr.select(ok & (v < -eps), -1.0, 0.0))


def _plane_side(pk, x, eps, ok):
    """s in {-1, 0, +1}: the side of the plane n . y = d (packet (n, d)) that x lies on, 0 in
    the dead zone and where not ``ok``."""
    v = pk[0] * x.x + pk[1] * x.y + pk[2] * x.z - pk[3]
    return dr.select(ok & (v > eps), 1.0, dr.select(ok & (v < -eps), -1.0, 0.0))


@dr.syntax
def count_layers(cfg, x, ray, g, active):
    """Along ``ray`` (a segment towards light group ``g``): (D, blocked, ok), D the counted
    crossings (as :mod:`.occluders` counts them, seen from the shading point ``x``), blocked
    whether anything but group g's own faces is hit, ok false where the closed meshes' entries
    and exits differ (x or the end inside a closed mesh) or more than :data:`MAX_LAYERS` hits."""
    ob = cfg.ob
    eps = _eps(x)
    D = mi.Float(0)
    bal = mi.Float(0)
    blocked = mi.Bool(False)
    length = dr.norm(ray.d)
    o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d / dr.maximum(length, 1e-30))
    maxt = mi.Float(ray.maxt * length)
    inside = mi.Bool(False)
    if dr.hint(ob["n_proxy"] > 0, mode="scalar"):
        D, inside = _proxy_crossings(cfg, x, o, d, maxt, active)
    hits = mi.UInt32(0)
    go = mi.Bool(active)
    while dr.hint(go, label="hintegral_exact_layers", exclude=[cfg]):
        seg = mi.Ray3f(o, d)
        seg.maxt = maxt        # (Ray3f(o, d, x) would take x as the time)
        pi = cfg.scene.ray_intersect_preliminary(seg, active=go)
        hit = go & pi.is_valid()
        sid = dr.reinterpret_array(mi.UInt32, pi.shape)
        known = hit & (sid < dr.width(ob["face_offset"]))
        off = dr.gather(mi.UInt32, ob["face_offset"], sid, known)
        counted = known & (off != NO_GROUP)
        f = off + pi.prim_index
        own = counted & (dr.gather(mi.UInt32, ob["fgroup"], f, counted) == g)
        s = _side(ob, f, x, g, eps, counted & ~own)
        closed = dr.gather(mi.Bool, ob["fclosed"], f, counted)
        D += dr.select(counted & ~own & dr.select(closed, s > 0, s != 0), 1.0, 0.0)
        bal += dr.select(counted & closed, s, 0.0)
        blocked |= hit & ~own
        step = pi.t + 1e-5 * (1 + dr.max(dr.abs(o)))
        o = dr.fma(d, step, o)
        maxt = maxt - step
        hits += 1
        go = hit & (maxt > 0) & (hits < MAX_LAYERS)
    return D, blocked, active & (bal == 0) & (hits < MAX_LAYERS) & ~inside


@dataclass
class Proxy:
    """A sphere or disk seen from the lanes x: the polygon p + rc (cos phi_k e1 + sin phi_k e2),
    phi_k = 2 pi k / :data:`PROXY_SIDES`, with e1 x e2 towards x (it winds as a counted face
    that faces x); ``f1``, ``f2`` the dual basis of e1, e2 in its plane. A sphere's is the
    regular polygon inscribed in its silhouette circle (orthonormal e1, e2), a disk's the
    polygon inscribed in the disk itself (its transformed axes: a regular polygon's affine
    image). ``c``, ``r``: the shape's bounding sphere; ``use`` where it counts in D (not where x
    lies on the sphere, which is then all below x's horizon, or in the disk's plane),
    ``inside`` where x lies inside the sphere (the lane falls back)."""
    p: object
    rc: object
    e1: object
    e2: object
    f1: object
    f2: object
    c: object
    r: object
    use: object
    inside: object

    def vertex(self, k):
        """Corner k (k = 0 ... PROXY_SIDES; the last is the first again)."""
        phi = mi.Float(k) * (2 * math.pi / PROXY_SIDES)
        sn, cs = dr.sincos(phi)
        return self.p + self.rc * (cs * self.e1 + sn * self.e2)

    def holds(self, q):
        """Whether the point q of the polygon's plane lies inside the polygon."""
        a, b = dr.dot(q - self.p, self.f1), dr.dot(q - self.p, self.f2)
        step = 2 * math.pi / PROXY_SIDES
        mid = (dr.floor(dr.atan2(b, a) / step) + 0.5) * step
        sn, cs = dr.sincos(mid)
        return a * cs + b * sn <= self.rc * math.cos(math.pi / PROXY_SIDES)


def _proxy(ob, s, x):
    """The :class:`Proxy` of proxy s (rows of ``ob["proxy"]``, :func:`.occluders.proxy_of`) at
    the lanes x."""
    A4 = array4_t(mi.Float)
    r0, r1, r2, r3, r4 = (dr.gather(A4, ob["proxy"], 5 * s + j) for j in range(5))
    c, r = mi.Point3f(r0[0], r0[1], r0[2]), r0[3]
    disk = r1[3] > 0.5
    v = c - x
    # a sphere: the circle where the tangent cone from x touches it
    dist = dr.norm(v)
    vh = v / dr.maximum(dist, 1e-30)
    tol = 1e-4 * r + 1e-5 * (1 + dr.max(dr.abs(x)))
    q = r / dr.maximum(dist, 1e-30)
    s1, s2 = mi.coordinate_system(-vh)
    # a disk: its own axes, swapped where x sees its back
    E1, E2 = mi.Vector3f(r1[0], r1[1], r1[2]), mi.Vector3f(r2[0], r2[1], r2[2])
    F1, F2 = mi.Vector3f(r3[0], r3[1], r3[2]), mi.Vector3f(r4[0], r4[1], r4[2])
    n = dr.cross(E1, E2)
    side = dr.dot(n, x - c) / dr.maximum(dr.norm(n), 1e-30)
    back = side < 0
    e1 = dr.select(disk, dr.select(back, E2, E1), s1)
    e2 = dr.select(disk, dr.select(back, E1, E2), s2)
    f1 = dr.select(disk, dr.select(back, F2, F1), s1)
    f2 = dr.select(disk, dr.select(back, F1, F2), s2)
    p = dr.select(disk, c, c - vh * (r * q))
    rc = dr.select(disk, 1.0, r * dr.safe_sqrt(1 - q * q))
    use = dr.select(disk, dr.abs(side) > _eps(x), (r > 0) & (dist > r + tol))
    inside = ~disk & (dist < r - tol)
    return Proxy(p, rc, e1, e2, f1, f2, c, r, use, inside)


@dr.syntax
def _proxy_crossings(cfg, x, o, d, maxt, active):
    """The proxies (spheres, disks) the segment o -> o + maxt d (unit d) crosses, seen from x, and
    whether x lies inside a sphere."""
    ob = cfg.ob
    D = mi.Float(0)
    inside = mi.Bool(False)
    s = mi.UInt32(0)
    while dr.hint(active & (s < ob["n_proxy"]), label="hintegral_exact_proxy_rays", exclude=[cfg]):
        px = _proxy(ob, s, x)
        n = dr.cross(px.e1, px.e2)
        dn = dr.dot(n, d)
        t = dr.dot(n, px.p - o) / dr.select(dn != 0, dn, 1)
        hit = px.use & (dn != 0) & (t > 0) & (t < maxt)
        D += dr.select(hit & px.holds(dr.fma(d, t, o)), 1.0, 0.0)
        inside |= px.inside
        s += 1
    return D, inside


@dr.syntax
def proxy_edges(cfg, sp, pl, cone, pyr, state, active, visit):
    """The proxies' edges (spheres, disks) as counted edges (m = 1) for light group ``pl``
    where a sphere's or disk's bounding sphere meets the pyramid from x over the light and lies
    wholly in front of the light's plane: ``state = visit(state, ca, cb, ok)`` for each (ends
    ca, cb, at the lanes ok). Returns (state, counted, near, bad): counted where some proxy's
    edges were visited, near where some proxy meets the pyramid (the slivers make R non-zero:
    Monte Carlo gets a share), bad where such a shape reaches the light's plane or a sphere
    holds x (the lane falls back for this light)."""
    ob = cfg.ob
    x = sp.x
    counted = mi.Bool(False)
    near = mi.Bool(False)
    bad = mi.Bool(False)
    s = mi.UInt32(0)
    while dr.hint(active & (s < ob["n_proxy"]), label="hintegral_exact_proxies", exclude=[cfg]):
        px = _proxy(ob, s, x)
        h = dr.dot(pl.nf, px.c - pl.C)
        meets = _sphere_in_cone(px.c, px.r, x, cone) & (h > -px.r)
        for n in pyr:
            meets &= dr.dot(n, px.c - x) >= -px.r * (1 + 1e-5)
        meets &= px.use | px.inside
        wrong = meets & (px.inside | (h < px.r))
        near |= meets
        bad |= wrong
        ok = meets & ~wrong
        if dr.hint(ok, exclude=[cfg]):
            k = mi.UInt32(0)
            while dr.hint(k < PROXY_SIDES, label="hintegral_exact_proxy_edges", exclude=[cfg]):
                state = visit(state, px.vertex(k), px.vertex(k + 1), ok)
                k += 1
        counted |= ok
        s += 1
    return state, counted, near, bad


def _proxy_cover(cfg, sp, pl, c0, cone, pyr, cov, active):
    """The proxies' part of light group ``pl``'s Cover (:func:`proxy_edges`, each edge by
    :func:`_edge_cover`). Returns (cov, near, bad)."""
    visit = lambda cov, ca, cb, ok: _edge_cover(cfg, sp, pl, c0, ca, cb, mi.Float(1), cov, ok)
    cov, counted, near, bad = proxy_edges(cfg, sp, pl, cone, pyr, cov, active, visit)
    return Cover(cov.Td, cov.Ts, cov.Ps, cov.any | counted), near, bad


def _E(sp, c0, u, v, active, cfg):
    """(Td, Ts, Ps): the edge terms of the arc u -> v (relative to the shading point) by the
    renderer's clipped edge form (diffuse about N; specular about R where the lane has one).
    Its conditional differentiates (:func:`.jit._if`), for the occluder derivatives' local
    passes (:mod:`.exact_shadow_grad`); detached, it is a symbolic conditional."""
    td = clipped_edge_terms(sp.N, sp.N, c0, u, v, None, cfg.tol, active, lambert=True)
    ts, ps = _if(active & sp.has_spec, (sp.R, sp.N, c0, u, v, sp.n1),
                 lambda R, N, c0, u, v, n1: clipped_edge_terms(R, N, c0, u, v, n1, cfg.tol, True,
                                                               method=cfg.method),
                 lambda R, N, c0, u, v, n1: (mi.Float(0), mi.Float(0)),
                 label="hintegral_exact_specular")
    return td, ts, ps


def _to_plane(pl, x, y):
    """The 2-D coordinates in light group ``pl``'s plane of the central projection from x of the
    point y (in the slab between x and the plane)."""
    v = y - x
    k = pl.h / dr.maximum(-dr.dot(pl.nf, v), 1e-30)
    z = v * k + (x - pl.C)
    return mi.Point2f(dr.dot(z, pl.t1), dr.dot(z, pl.t2))


def _cross2(a, b):
    return a.x * b.y - a.y * b.x


#: The part of the height above the light's plane next to the shading point that the edge sums
#: leave to R (an occluder touching x): the slab of counted edges ends at (1 - SLAB_TOP) h.
SLAB_TOP = 1e-4


def _slab(pl):
    """(lo, hi): the heights above light group ``pl``'s plane between which counted edges are
    kept (:func:`clip_edge`) and light-vertex segments counted (:func:`_vertex_cover`)."""
    return 1e-6 * (1 + pl.rho) + 1e-7 * dr.max(dr.abs(pl.C)), pl.h * (1 - SLAB_TOP)


def clip_edge(pl, x, ca, cb, active):
    """(c, d, qc, qd, go): the counted edge ca -> cb clipped to the slab between x and light
    group ``pl``'s plane (c -> d), its ends' plane coordinates, and the lanes where a part of it
    is left whose box meets the light outline's (differentiable in ca, cb)."""
    da, db = dr.dot(pl.nf, ca - pl.C), dr.dot(pl.nf, cb - pl.C)
    lo, hi = _slab(pl)
    # the parameter interval of the segment within lo <= dist <= hi
    dd = db - da
    inv = dr.select(dd != 0, 1 / dr.select(dd != 0, dd, 1), 0)
    t_lo = (lo - da) * inv
    t_hi = (hi - da) * inv
    t0 = dr.select(dd > 0, dr.maximum(t_lo, 0), dr.select(dd < 0, dr.maximum(t_hi, 0), 0))
    t1 = dr.select(dd > 0, dr.minimum(t_hi, 1), dr.select(dd < 0, dr.minimum(t_lo, 1), 1))
    inside = dr.select(dd == 0, (da >= lo) & (da <= hi), t1 > t0)
    go = active & inside
    # (an end that is not clipped is the vertex itself, bit for bit: the neighbouring edge's
    # end there projects to the same point, edge_meets)
    c = dr.select(t0 > 0, dr.fma(cb - ca, t0, ca), ca)
    d = dr.select(t1 < 1, dr.fma(cb - ca, t1, ca), cb)
    qc, qd = _to_plane(pl, x, c), _to_plane(pl, x, d)
    # a segment whose box misses the outline's box neither crosses it nor starts inside it
    go &= ((dr.maximum(qc.x, qd.x) >= pl.box.x) & (dr.minimum(qc.x, qd.x) <= pl.box.z)
           & (dr.maximum(qc.y, qd.y) >= pl.box.y) & (dr.minimum(qc.y, qd.y) <= pl.box.w))
    return c, d, qc, qd, go


def light_point(pl, x, q):
    """A point of light group ``pl``'s plane from its plane coordinates q, relative to x (the
    light's corners lie in its plane, so no gather of the 3-D corners is needed)."""
    return pl.t1 * q.x + pl.t2 * q.y + (pl.C - x)


def crossing(qa, qb, qc, qd):
    """tl: where the light edge qa -> qb meets the line of the clipped counted edge qc -> qd in
    the plane, qa + tl (qb - qa) (differentiable in qc, qd)."""
    r, sdir = qb - qa, qd - qc
    den = _cross2(r, sdir)
    return _cross2(qc - qa, sdir) / dr.select(den != 0, den, 1)


def edge_meets(qa, qb, qc, qd):
    """(dw, hx, s) of the light edge qa -> qb and the clipped counted edge qc -> qd in the
    plane: dw its part in the winding of the light about qc (the +x ray from qc crosses it),
    hx whether the two segments cross, s the sign of the crossing's terms (+1 where the light
    edge runs from the counted edge's left to its right).

    Every decision is a side-of-line test whose arguments two neighbours share exactly: the side
    of qc or qd of the light edge's line (the same number for the corner that two consecutive
    counted edges share, so the crossing there is counted once, not twice or never, and the
    winding about it agrees), and the side of qa or qb of the counted edge's line (the same for
    the corner that two light edges share). A test by the crossing's parameters (tl, uo in
    [0, 1)) missed or doubled crossings at shared corners to rounding: a dark or bright speck
    on about 1 point in 3 000 under a plate's shadow."""
    r, sdir = qb - qa, qd - qc
    lc, ld = _cross2(r, qc - qa) > 0, _cross2(r, qd - qa) > 0
    ya, yb = qa.y > qc.y, qb.y > qc.y
    dw = dr.select((ya != yb) & (lc == yb), dr.select(yb, 1.0, -1.0), 0.0)
    hx = (lc != ld) & ((_cross2(sdir, qa - qc) > 0) != (_cross2(sdir, qb - qc) > 0))
    return dw, hx, dr.select(ld, -1.0, 1.0)


@dr.syntax
def _edge_cover(cfg, sp, pl, c0, ca, cb, m, cov, active):
    """Cover after the counted edge ca -> cb (world points, multiplicity m) of the light group
    ``pl``: clipped to the slab between x and the light's plane, its part inside the light and
    its crossings with the light's edges (module docstring)."""
    lg = cfg.lg
    x = sp.x
    c, d, qc, qd, go = clip_edge(pl, x, ca, cb, active)
    w = mi.Float(0)                       # winding of P about qc (the +u ray's crossings)
    sign = -1.0 if CONTROL["flip_crossings"] else 1.0
    at = lambda q: light_point(pl, x, q)
    k = mi.UInt32(pl.first)
    while dr.hint(go & (k < pl.end), label="hintegral_exact_light_edges", exclude=[cfg]):
        qq = _packets(lg["q"], k, 4)[0]
        qa, qb = mi.Point2f(qq[0], qq[1]), mi.Point2f(qq[2], qq[3])
        dw, hx, sx = edge_meets(qa, qb, qc, qd)
        w += dw
        hx &= go
        if dr.hint(hx, exclude=[cfg]):
            # the crossing x: +s E(x -> b) along the light edge, -s E(x -> d) along the
            # occluder's (one edge term per step of a two-step loop: one place in the code)
            X = at(qa + (qb - qa) * crossing(qa, qb, qc, qd))
            s = sign * m * sx
            step = mi.UInt32(0)
            while dr.hint(step < 2, label="hintegral_exact_crossing", exclude=[cfg]):
                v = dr.select(step == 0, at(qb), d - x)
                wt = dr.select(step == 0, s, -s)
                t_, s_, p_ = _E(sp, c0, X, v, hx, cfg)
                cov = Cover(cov.Td + wt * t_, cov.Ts + wt * s_, cov.Ps + wt * p_, cov.any)
                step += 1
        k += 1
    if dr.hint(go & (w != 0), exclude=[cfg]):
        t_c, s_c, p_c = _E(sp, c0, c - x, d - x, go & (w != 0), cfg)
        cov = Cover(cov.Td + m * w * t_c, cov.Ts + m * w * s_c, cov.Ps + m * w * p_c, cov.any)
    return cov


def _light_cone(pl, x):
    """(axis u = C - x, |u|, sin, cos of the half-angle): the cone from x around the light
    group's bounding sphere."""
    u = pl.C - x
    un = dr.norm(u)
    sa = dr.minimum(pl.rho / dr.maximum(un, 1e-30), 1)
    return u, un, sa, dr.safe_sqrt(1 - sa * sa)


def _sphere_in_cone(c, r, x, cone):
    """Whether the sphere (c, r) meets the cone from x (:func:`_light_cone`) or holds x."""
    u, un, sa, ca = cone
    v = c - x
    vn = dr.norm(v)
    sd = dr.minimum(r / dr.maximum(vn, 1e-30), 1)
    cd = dr.safe_sqrt(1 - sd * sd)
    cos_b = dr.dot(v, u) / dr.maximum(vn * un, 1e-30)
    return (vn <= r) | (sa >= 1) | (cos_b >= ca * cd - sa * sd)


def _pyramid(pl, x):
    """The inward unit normals of the four side planes of the pyramid from x over the light's
    outline box (its corners in 3-D from the plane frame): every segment from x to the light
    lies inside it (x in front of the light)."""
    b = pl.box
    corner = lambda u, v: pl.t1 * u + pl.t2 * v + (pl.C - x)
    Q = [corner(b.x, b.y), corner(b.z, b.y), corner(b.z, b.w), corner(b.x, b.w)]
    mid = corner(0.5 * (b.x + b.z), 0.5 * (b.y + b.w))
    out = []
    for k in range(4):
        n = dr.cross(Q[k], Q[(k + 1) % 4])
        n = dr.select(dr.dot(n, mid) < 0, -n, n)
        out.append(n / dr.maximum(dr.norm(n), 1e-30))
    return out


def _node_test(ob, i, sp, pl, pyr, eps):
    """(overlap, facing_skip, leaf, start, count, escape) of tree node i for light group ``pl``
    (the last three: its records and the node after its subtree): whether its bounding
    sphere meets the cone from x around the light's bounding sphere and the pyramid ``pyr``
    (:func:`_pyramid`) short of the light's plane (and a flat node is crossed by some segment
    to the light), and whether all its faces face x or all face away (no record of it has
    m != 0)."""
    x = sp.x
    # one packed row per node (occluders.OccluderPlan._packed_nodes)
    A4 = array4_t(mi.Float)
    sph, cone, pln, fb, ix = (dr.gather(A4, ob["node"], 5 * i + j) for j in range(5))
    c = mi.Point3f(sph[0], sph[1], sph[2])
    r = sph[3]
    v = c - x
    vn = dr.norm(v)
    u = pl.C - x
    un = dr.norm(u)
    sa = dr.minimum(pl.rho / dr.maximum(un, 1e-30), 1)
    ca = dr.safe_sqrt(1 - sa * sa)
    sd = dr.minimum(r / dr.maximum(vn, 1e-30), 1)
    cd = dr.safe_sqrt(1 - sd * sd)
    cos_b = dr.dot(v, u) / dr.maximum(vn * un, 1e-30)
    in_cone = (vn <= r) | (un <= pl.rho) | (cos_b >= ca * cd - sa * sd)
    slack = -(r + 1e-5 * (vn + r))
    for n in pyr:
        in_cone &= dr.dot(n, v) >= slack
    beyond = dr.dot(pl.nf, c - pl.C) < -r
    flat = (fb[2] == 2) | (fb[2] == 3)
    pn = mi.Vector3f(pln[0], pln[1], pln[2])
    pd = pln[3]
    dp = dr.dot(pn, x) - pd
    dc = dr.dot(pn, pl.C) - pd
    one_side = flat & (((dp >= -eps) & (dc - pl.rho >= 0)) | ((dp <= eps) & (dc + pl.rho <= 0)))
    overlap = in_cone & ~beyond & ~one_side
    # facing bounds: s_f = n_f . (x - c) + n_f . (c - p_f), the first within vn cos(gamma -+
    # theta) (n_f in the node's normal cone), the second within [e_min, e_max]
    axis = mi.Vector3f(cone[0], cone[1], cone[2])
    ct = cone[3]
    st = dr.safe_sqrt(1 - ct * ct)
    cg = dr.dot(axis, -v) / dr.maximum(vn, 1e-30)
    sg = dr.safe_sqrt(1 - cg * cg)
    cos_minus = dr.select(cg >= ct, 1.0, cg * ct + sg * st)          # cos(max(0, gamma - theta))
    cos_plus = dr.select(cg * ct - sg * st <= -1, -1.0, cg * ct - sg * st)
    cos_plus = dr.select((ct <= -1) | (cg <= -ct), -1.0, cos_plus)   # gamma + theta >= pi
    all_back = vn * cos_minus + fb[1] < -eps
    all_front = vn * cos_plus + fb[0] > eps
    skip = ((fb[2] == 1) | (fb[2] == 3)) & (ct > -1) & (all_back | all_front)
    start, count, escape = mi.UInt32(ix[0]), mi.UInt32(fb[3]), mi.UInt32(ix[1])
    return overlap, skip, count > 0, start, count, escape


def record_shares(p1, p2, oc, x, eps, g):
    """(m1, m2): the shares of a record's two faces in its multiplicity m = m1 + m2 seen from x
    for light group g (its packed rows p1, p2, oc: :class:`.occluders.OccluderPlan`): a closed
    mesh's face counts where x is on its front, o_f [s_f > 0]; an open mesh's o_f s_f."""
    gf = mi.Float(g)
    s1 = _plane_side(p1, x, eps, oc[2] != gf)
    s2 = _plane_side(p2, x, eps, oc[3] != gf)
    closed = dr.abs(oc[0]) > 1.5
    o1 = dr.select(closed, 0.5, 1.0) * oc[0]
    o2 = dr.select(closed, 0.5, 1.0) * oc[1]
    return (dr.select(closed, dr.select(s1 > 0, o1, 0.0), o1 * s1),
            dr.select(closed, dr.select(s2 > 0, o2, 0.0), o2 * s2))


@dr.syntax
def traverse(cfg, sp, pl, active, state, visit):
    """A stackless traversal of the occluder tree for light group ``pl`` at the lanes
    ``active``: ``state = visit(state, ca, cb, m1, m2, k, act)`` for every record k (ends ca, cb,
    face shares m1, m2: :func:`record_shares`) of the leaves it reaches with m1 + m2 != 0 at the
    lanes ``act``. Returns (state, any), any where an occluder's bounds meet the light's shadow
    cone."""
    ob = cfg.ob
    x = sp.x
    eps = _eps(x)
    any_ = mi.Bool(False)
    i = mi.UInt32(0)
    n_nodes = ob["n_nodes"]
    keep = mi.Bool(not CONTROL["drop_silhouettes"])
    A4 = array4_t(mi.Float)
    pyr = _pyramid(pl, x)
    while dr.hint(active & (i < n_nodes), label="hintegral_exact_tree", exclude=[cfg]):
        overlap, skip, leaf, start, count, escape = _node_test(ob, i, sp, pl, pyr, eps)
        any_ |= overlap & (leaf | skip)
        visit_here = overlap & leaf & ~skip & keep
        if dr.hint(visit_here, exclude=[cfg]):
            k = mi.UInt32(start)
            kend = start + count
            while dr.hint(k < kend, label="hintegral_exact_records", exclude=[cfg]):
                # one packed row per record (occluders.OccluderPlan._packed_records)
                p1, p2, oc = (dr.gather(A4, ob["rec"], 5 * k + j) for j in range(3))
                m1, m2 = record_shares(p1, p2, oc, x, eps, pl.g)
                m = m1 + m2
                if dr.hint(m != 0, exclude=[cfg]):
                    e1, e2 = (dr.gather(A4, ob["rec"], 5 * k + j, m != 0) for j in (3, 4))
                    state = visit(state, mi.Point3f(e1[0], e1[1], e1[2]),
                                  mi.Point3f(e1[3], e2[0], e2[1]), m1, m2, k, m != 0)
                k += 1
        i = dr.select(overlap & ~leaf & ~skip, i + 1, escape)
    return state, any_


def _cover_group(cfg, sp, pl, c0, active):
    """The occluders' part of light group ``pl``'s Cover at the lanes ``active``: the records the
    tree traversal reaches (:func:`traverse`), each by :func:`_edge_cover`."""
    cov = Cover(mi.Float(0), mi.Float(0), mi.Float(0), mi.Bool(False))
    visit = lambda cov, ca, cb, m1, m2, k, act: _edge_cover(cfg, sp, pl, c0, ca, cb, m1 + m2, cov, act)
    cov, any_ = traverse(cfg, sp, pl, active, cov, visit)
    return Cover(cov.Td, cov.Ts, cov.Ps, any_)


def _vertex_segment(pl, x, A):
    """The part of the segment x -> A (A a corner of light group ``pl``) in the slab of
    :func:`_slab`, as a ray (maxt in units of |d|): from x itself, not from an origin offset
    along the surface's normal (spawn_ray_to), since the edge sums project from x: from the
    offset origin, a ray that passed within ~1e-4 of a silhouette edge could count a layer that
    the silhouette seen from x does not hold (a dark speck on about 1 point in 10 000 near a
    cube's shadow)."""
    lo, hi = _slab(pl)
    t0 = 1 - hi / dr.maximum(pl.h, 1e-30)
    t1 = 1 - lo / dr.maximum(pl.h, 1e-30)
    ray = mi.Ray3f(dr.fma(A - x, t0, x), A - x)
    ray.maxt = dr.maximum(t1 - t0, 0)
    return ray


@dr.syntax
def light_corners(cfg, sp, pl, state, active, visit):
    """For every edge a -> b of light group ``pl`` (its index k): D(a), the counted crossings of
    the segment from x to a (:func:`count_layers` along :func:`_vertex_segment`), and
    ``state = visit(state, k, A, B, D, act)`` at the lanes act where D != 0. Returns (state, ok),
    ok where every count was consistent."""
    lg = cfg.lg
    x = sp.x
    ok = mi.Bool(active)
    k = mi.UInt32(pl.first)
    while dr.hint(active & (k < pl.end), label="hintegral_exact_vertices", exclude=[cfg]):
        A = dr.gather(mi.Vector3f, lg["a"], k)
        B = dr.gather(mi.Vector3f, lg["b"], k)
        D, _, good = count_layers(cfg, x, _vertex_segment(pl, x, A), pl.g, active)
        ok &= good
        if dr.hint(D != 0, exclude=[cfg]):
            state = visit(state, k, A, B, D, D != 0)
        k += 1
    return state, ok


def _vertex_cover(cfg, sp, pl, c0, cov, active):
    """The light's own edges' part of the Cover: D(a) E(a, b) for every edge a -> b of group
    ``pl`` (:func:`light_corners`; also whether every count was consistent)."""
    x = sp.x

    def visit(cov, k, A, B, D, act):
        t_, s_, p_ = _E(sp, c0, A - x, B - x, act, cfg)
        return Cover(cov.Td + D * t_, cov.Ts + D * s_, cov.Ps + D * p_, cov.any)

    return light_corners(cfg, sp, pl, cov, active, visit)


def _plane(cfg, gi, x):
    """Light group ``gi`` at the lanes x (:class:`Plane`)."""
    lg = cfg.lg
    C = dr.gather(mi.Vector3f, lg["C"], gi)
    nf = dr.gather(mi.Vector3f, lg["nf"], gi)
    return Plane(C, nf, dr.gather(mi.Float, lg["rho"], gi), dr.dot(nf, x - C),
                 dr.gather(mi.Vector3f, lg["t1"], gi), dr.gather(mi.Vector3f, lg["t2"], gi),
                 dr.gather(mi.UInt32, lg["first"], gi), dr.gather(mi.UInt32, lg["end"], gi),
                 mi.UInt32(gi), dr.gather(mi.Vector4f, lg["box"], gi))


def group_lanes(cfg, sp, gi):
    """(pl, d, front, c0, spj) of light group ``gi`` at the shading points ``sp``: its
    :class:`Plane`, its side d = -nf, the lanes in front of it and above whose horizon it
    reaches, the horizon point c0 of its side, and ``sp`` without the specular term where the
    edge loop's specular cull dropped this group's (then its covered part is dropped too: the
    same bound, group_bounds.specular_log_bound)."""
    x = sp.x
    pl = _plane(cfg, gi, x)
    d = -pl.nf
    front = sp.shade & (pl.h > 0) & (dr.dot(sp.N, pl.C - x) > -pl.rho)
    c0 = horizon_center(sp.N, d)
    p = pl.C - x
    pn = dr.norm(p)
    rho = pl.rho / dr.maximum(pn, 1e-30)
    drop = (group_bounds.specular_log_bound(sp.R, sp.n1, p, pn, rho)
            <= cfg.log_budget + group_bounds.specular_log_yardstick(rho))
    spj = ShadingPoint(x, sp.N, sp.R, sp.n1, sp.kd, sp.ks, sp.has_spec & ~drop, sp.shade, sp.n)
    return pl, d, front, c0, spj


@dataclass
class Choice:
    """The exact term's light reservoir: ``u`` its uniform, ``W`` the weights so far, ``g`` the
    chosen group, ``w`` its weight, ``valid`` 1 where its covered part was subtracted."""
    u: object
    W: object
    g: object
    w: object
    valid: object


@dr.syntax
def covered(cfg, si, sp, u):
    """(cd, cs, choice): the covered sums sum_j rad_j I_d,j and sum_j rad_j I_s,j (Color3f,
    detached; the value subtracted is (k_d cd + k_s cs) / (2 pi)) over every light group at the
    lanes ``sp.shade``, and the reservoir's choice for R (:class:`Choice`)."""
    sb, lg = cfg.sb, cfg.lg
    x = sp.x
    cd, cs = mi.Color3f(0), mi.Color3f(0)
    ch = Choice(mi.Float(u), mi.Float(0), mi.UInt32(0), mi.Float(0), mi.Float(0))
    gi = mi.UInt32(0)
    G = lg["G"]
    while dr.hint(sp.shade & (gi < G), label="hintegral_exact_groups", exclude=[cfg]):
        pl, d, front, c0, spj = group_lanes(cfg, sp, gi)
        cov = _cover_group(cfg, spj, pl, c0, front)
        good = mi.Bool(front)
        near = mi.Bool(False)
        if dr.hint(cfg.ob["n_proxy"] > 0, mode="scalar"):
            cov, near, bad = _proxy_cover(cfg, spj, pl, c0, _light_cone(pl, x), _pyramid(pl, x), cov, front)
            good &= ~bad
        if dr.hint(front & cov.any, exclude=[cfg]):
            cov, good = _vertex_cover(cfg, spj, pl, c0, cov, front & cov.any)
        rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], gi))
        valid = good & (dr.gather(mi.Float, cfg.ob["exact_ok"], gi) > 0)
        Id = ORIENT * cov.Td
        Is = dr.select(spj.has_spec, ORIENT * closed_sum(cov.Ts, cov.Ps, sp.R, d), 0)
        cd += dr.select(valid, rad * Id, 0)
        cs += dr.select(valid, rad * Is, 0)
        # the weight for R: the covered value, plus a share by size where Monte Carlo sees more
        w = dr.select(valid, dr.maximum(dr.mean(rad * (sp.kd * Id + sp.ks * Is)), 0) * (0.5 / math.pi), 0)
        if dr.hint(cfg.uncounted, mode="scalar"):
            mc = front
        else:
            mc = front & ((~valid & cov.any) | near)
        dist2 = dr.squared_norm(pl.C - x)
        size = dr.mean(rad * (sp.kd + sp.ks)) * dr.minimum(pl.rho * pl.rho / dr.maximum(dist2, 1e-30), 1)
        w += dr.select(mc, size, 0)
        ch = _offer(ch, w, gi, dr.select(valid, 1.0, 0.0))
        gi += 1
    return cd, cs, ch


def _offer(ch, w, g, valid):
    """The reservoir after offering group g with weight w (one uniform for every light:
    streaming inverse CDF, as :func:`.shadows.reservoir_step`)."""
    W1 = ch.W + w
    p = w / dr.select(W1 > 0, W1, 1)
    keep = (w > 0) & (ch.u < p)
    u = dr.select(keep, ch.u / dr.select(p > 0, p, 1), (ch.u - p) / dr.select(p < 1, 1 - p, 1))
    return Choice(dr.clip(u, 0, 0.99999994), W1, dr.select(keep, g, ch.g), dr.select(keep, w, ch.w),
                  dr.select(keep, valid, ch.valid))


@dr.syntax
def residual_sums(cfg, sampler, si, sp, ch, active):
    """(Sd, Ss): sums over K light samples of the chosen group of G_d (D - B) / p and
    G_s (D - B) / p (D counted only where the group's covered part was subtracted), as
    :func:`.shadows.shadow_sums` draws them (solid-angle sampling, a lattice over the call)."""
    scene, sb, K = cfg.scene, cfg.sb, cfg.K
    N, R, n = sp.N, sp.R, sp.n
    x = si.p
    uv_pix = sampler.next_2d(active)
    inv_K = dr.opaque(mi.Float, 1.0 / K)
    h0, h1 = mi.sample_tea_32(dr.reinterpret_array(mi.UInt32, uv_pix.x),
                              dr.reinterpret_array(mi.UInt32, uv_pix.y), 8)
    rng = mi.PCG32(dr.width(x), (mi.UInt64(h0) << 32) | mi.UInt64(h1))
    Sd, Ss = mi.Float(0), mi.Float(0)
    pt = ShadingPoint(x, N, R, None, None, None, None, None, n)
    light = LightChoice(ch.g, mi.Float(0), mi.Float(0))
    k = mi.UInt32(0)
    while dr.hint(active & (k < K), label="hintegral_exact_samples", exclude=[cfg]):
        kf = mi.Float(k)
        uv = mi.Point2f(_frac(uv_pix.x + kf * inv_K), _frac(uv_pix.y + kf * PHI))
        w, t, pdf, hit = sample_light(pt, light, sb, rng, active, uv)
        cn = dr.dot(N, w)
        Gd = INV_PI * dr.maximum(cn, 0)
        Gs = dr.select(cn >= 0, cosine_power_pdf(R, n, w), 0)
        hit &= (pdf > 0) & ((Gd > 0) | (Gs > 0))
        D, blocked, _ = count_layers(cfg, x, si.spawn_ray_to(x + t * w), ch.g, hit)
        X = dr.select(ch.valid > 0, D, 0.0) - dr.select(blocked, 1.0, 0.0)
        inv_p = dr.select(hit, X / dr.select(hit, pdf, 1), 0)
        Sd += Gd * inv_p
        Ss += Gs * inv_p
        k += 1
    return Sd, Ss


def exact_correction(cfg, sampler, si, sp):
    """The amount to add to the analytic value U at the lanes ``sp.shade``: minus the covered
    part of every light plus the estimate of R (module docstring). ``sp``: the shading points
    (:class:`.lanes.ShadingPoint`, ``n`` set)."""
    active = sp.shade
    u = sampler.next_1d(active)
    with dr.suspend_grad():
        spd = ShadingPoint(dr.detach(sp.x), dr.detach(sp.N), dr.detach(sp.R), dr.detach(sp.n1),
                           dr.detach(sp.kd), dr.detach(sp.ks), sp.has_spec, active, dr.detach(sp.n))
        cd, cs, ch = covered(cfg, si, spd, u)
        go = active & (ch.W > 0) & (ch.w > 0) & (not CONTROL["no_residual"])
        Sd, Ss = residual_sums(cfg, sampler, si, spd, ch, go)
        rad = mi.Color3f(dr.gather(mi.Vector3f, cfg.sb["radiance"], ch.g, go))
        scale = dr.select(go, ch.W / dr.select(go, ch.w, 1) / cfg.K, 0)
    value = -(sp.kd * cd + sp.ks * cs) * (0.5 / math.pi) + rad * scale * (sp.kd * Sd + sp.ks * Ss)
    return dr.select(active, value, 0)
