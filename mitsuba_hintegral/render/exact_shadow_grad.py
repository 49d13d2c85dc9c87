"""Derivatives of ``shadows="exact"`` with respect to the mesh vertices of the occluders and of
the lights (docs/design.md §8.7).

The exact term's value at a shading point is -(k_d cd + k_s cs) / (2 pi) + R (:mod:`.exact_shadows`),
cd = sum_j rad_j ORIENT Td_j and cs = sum_j rad_j ORIENT (Ts_j - winding_j), with Td, Ts sums of
edge terms over the counted edges' clipped parts, their crossings with the lights' edges and the
lights' own edges D(a) E(a, b). With the light samples held fixed, R's derivative with respect to
an occluder is 0 (D and the visibility are step functions of it), and so is that of D at the
light's vertices and of every discrete choice (which records count, their multiplicities, which
crossings exist, the winding of the light about a clipped end). What moves smoothly:

* with an occluder's vertices, the clipped ends c, d of each counted edge and its crossing points
  X with the lights' edges;
* with a light's vertices, the crossing points X (a light edge a -> b meets the plane through x
  and the counted edge: :func:`crossing_point`), the ends b of the terms E(X, b), the corners'
  terms D(a) E(a, b), and the slab that clips the counted edges (the light's plane, from its
  reference triangle as :func:`.edge_topology.gather` makes it).

The derivative is therefore a sum over the records the traversal reaches (and the light corners,
and the proxies' edges where lights move) of the derivatives of their own terms, each taken by a
local AD pass of that term alone on fresh leaves (:class:`Leaves`), inside the traversal's loops.

The term enters the render as a Dr.Jit custom operation on the moving meshes' vertex
buffers (:class:`_OccluderCover`, value 0), so both of Mitsuba's passes reach it:

* forward mode (``dr.forward`` through ``mi.render``): the leaves' tangents are gathered from the
  vertex buffers' tangents, a forward pass of each term gives its tangent, summed per lane;
* reverse mode (``dr.backward``): the lane's adjoint weights d(value)/dTd_j, d(value)/dTs_j seed
  a reverse pass of each term; the leaves' gradients are scatter-added to the vertices.

A record's multiplicity is the sum of its faces' shares (m = m1 + m2): each face's share of the
derivative goes to that face's own copies of the edge's vertices (:func:`.occluders.vertex_copies`),
so a mesh with a copy of each corner per face (Mitsuba's ``cube``) gets every copy's own
derivative; the light's leaves carry m. A light that shadows another light is an occluder like
any mesh. Held fixed: spheres' and disks' own geometry (their polygons), R's derivative with
respect to the lights (non-zero only where R is: overlapping layers, the proxies' slivers), the
shading point (a moving receiver's own position), and the visibility of the camera rays (a
silhouette seen by the camera is a discontinuity of the image). Inside ``dr.freeze`` too: there
the records and the tree's bounds are made from the current vertex buffers (:mod:`.occluder_refit`).
"""
import dataclasses
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .exact_shadows import (ORIENT, _E, _light_cone, _pyramid, clip_edge, edge_meets, group_lanes,
                            light_corners, proxy_edges, traverse)
from .jit import _packets

#: Test hooks (tests/render/test_exact_shadow_grad.py, negative controls): ``drop_crossings``
#: leaves the crossing points' terms out of the derivative, ``flip_inside`` gives the clipped
#: edges' own terms the wrong sign, ``drop_corners`` leaves the light corners' terms D(a) E(a, b)
#: out, ``hold_lights`` holds the covered part fixed where lights move (the value is unchanged).
CONTROL = {"drop_crossings": False, "flip_inside": False, "drop_corners": False, "hold_lights": False}


def moving_meshes(occ):
    """The meshes of the :class:`.occluders.OccluderPlan` ``occ`` (occluders and lights) whose
    vertex buffers carry derivatives, as (first vertex, vertex count, buffer) triples."""
    out = []
    for m in occ.meshes:
        if m["records"] == 0 or (m["light"] and CONTROL["hold_lights"]):
            continue
        buf = m["shape"].vertex_positions_buffer()
        if dr.grad_enabled(buf):
            out.append((m["first_vertex"], m["vertices"], buf))
    return out


@dataclass
class GroupRef:
    """A light group's reference triangle at the lanes: ``idx`` its corners' flat vertex
    indices, ``p`` their positions, ``uv`` the centroid's coordinates in it, ``sign`` the
    normal's side (the plane as :func:`.edge_topology.gather` makes it)."""
    idx: tuple
    p: tuple
    uv: object
    sign: object


def _group_ref(cfg, gi, lights):
    """Light group ``gi``'s :class:`GroupRef` (None where no light moves)."""
    if not lights:
        return None
    lg = cfg.lg
    idx = tuple(dr.gather(mi.UInt32, cfg.ob["gref"], 3 * gi + j) for j in range(3))
    p = tuple(dr.gather(mi.Vector3f, r, gi) for r in lg["ref"])
    return GroupRef(idx, p, dr.gather(mi.Vector2f, lg["uv"], gi), dr.gather(mi.Float, lg["sign"], gi))


def _moved_plane(pl, ref, p0, p1, p2, x):
    """``pl`` with its plane (C, nf, h) formed from the reference triangle's corners p0, p1, p2
    (the lanes' differentiable leaves)."""
    e1, e2 = p1 - p0, p2 - p0
    C = p0 + (ref.uv.x * e1 + ref.uv.y * e2)
    nf = ref.sign * dr.normalize(dr.cross(e1, e2))
    return dataclasses.replace(pl, C=C, nf=nf, h=dr.dot(nf, x - C))


def crossing_point(x, a, b, c, d):
    """Where the light edge a -> b meets the plane through x, c and d (the central projection
    of the counted edge c -> d onto the light's plane), relative to x (differentiable in all)."""
    n = dr.cross(c - x, d - x)
    den = dr.dot(n, b - a)
    t = dr.dot(n, x - a) / dr.select(den != 0, den, 1)
    return dr.fma(b - a, t, a - x)


@dataclass
class Leaves:
    """The points a local pass differentiates (or their tangents, or their gradients): ``ca``,
    ``cb`` a counted edge's ends, ``a``, ``b`` a light edge's ends, ``p0``, ``p1``, ``p2`` its
    group's reference triangle (None where no light moves)."""
    ca: object = None
    cb: object = None
    a: object = None
    b: object = None
    p0: object = None
    p1: object = None
    p2: object = None

    def with_ref(self, p):
        """A copy with the reference triangle ``p`` (3 points, or None)."""
        return dataclasses.replace(self, **dict(zip(REF, p or (None,) * 3)))


REF = ("p0", "p1", "p2")


def _names(moving, kind):
    """The fields of :class:`Leaves` that a local pass of ``kind`` makes leaves."""
    own = {"cross": ("ca", "cb"), "inside": ("ca", "cb"), "corner": ()}[kind]
    light = {"cross": ("a", "b") + REF, "inside": REF, "corner": ("a", "b")}[kind] if moving else ()
    return own + light


def _local(cfg, sp, pl, c0, pts, kind, step, coef, active, seed, ref):
    """One term differentiated alone (unit multiplicity), ``coef`` times: a crossing's (kind
    "cross": E(X -> b), step 0, or E(X -> d), step 1, X the crossing of the counted edge
    ca -> cb with the light edge a -> b), a clipped edge's own E(c -> d) ("inside") or a light
    corner's E(a -> b) ("corner"). ``pts`` the points (:class:`Leaves`, values), ``ref`` the
    group's :class:`GroupRef` where lights move (else the plane is held fixed). ``seed``: a
    :class:`Leaves` of tangents (forward: returns the terms' tangents (Td, Ts)), or (wd, ws),
    the weights of Td and Ts (reverse: returns a :class:`Leaves` of gradients)."""
    x = sp.x
    names = _names(ref is not None, kind)
    with dr.resume_grad():
        L = dataclasses.replace(pts)
        for name in names:
            v = mi.Point3f(dr.detach(getattr(pts, name)))
            dr.enable_grad(v)
            setattr(L, name, v)
        if kind == "corner":
            u, v = L.a - x, L.b - x
        else:
            plane = pl if ref is None else _moved_plane(pl, ref, L.p0, L.p1, L.p2, x)
            c, d, _, _, _ = clip_edge(plane, x, L.ca, L.cb, active)
            if kind == "cross":
                u = crossing_point(x, L.a, L.b, c, d)
                v = dr.select(step == 0, L.b - x, d - x)
            else:
                u, v = c - x, d - x
        td, ts, _ = _E(sp, c0, u, v, active, cfg)
        if isinstance(seed, Leaves):
            for name in names:
                dr.set_grad(getattr(L, name), getattr(seed, name))
            dr.forward_to(td, ts)
            return coef * dr.grad(td), coef * dr.grad(ts)
        dr.backward_from(coef * (seed[0] * td + seed[1] * ts))
        return Leaves(**{name: mi.Vector3f(dr.grad(getattr(L, name))) for name in names})


@dataclass
class Pass:
    """A derivative pass's mode and its buffers: forward (``dP``, the vertices' tangents, flat)
    or reverse (``grad``, the vertices' gradients, flat, scatter-added; ``w`` = (wd, ws) the
    lanes' weights of Td and Ts); ``lights`` whether some light's vertices carry derivatives
    (then the light's leaves are made), ``ref`` the group's :class:`GroupRef`."""
    forward: bool
    lights: bool
    ref: object
    dP: object = None
    grad: object = None
    w: tuple = None

    def tangent(self, idx, act):
        return dr.gather(mi.Vector3f, self.dP, idx, act)

    def scatter(self, idx, g, act):
        for c in range(3):
            dr.scatter_add(self.grad, g[c], 3 * idx + c, act)


def _zero(ps):
    """The accumulator of a record's or corner's derivative: (Td, Ts) tangents, or the
    gradients of (ca, cb[, p0, p1, p2])."""
    if ps.forward:
        return (mi.Float(0), mi.Float(0))
    return tuple(mi.Vector3f(0) for _ in range(5 if ps.lights else 2))


def _add(ps, out, g):
    if ps.forward:
        return (out[0] + g[0], out[1] + g[1])
    names = ("ca", "cb") + (REF if ps.lights else ())
    return tuple(o + (getattr(g, n) if getattr(g, n) is not None else mi.Vector3f(0))
                 for o, n in zip(out, names))


def _crossing_setup(cfg, ps, ca, cb, m, tends, k, hx):
    """(pts, seed, idx) of the crossing of the counted edge ca -> cb with light edge k: the
    points, the local passes' seed (forward: the ends' tangents, the light edge's times m;
    reverse: the weights) and the light edge's ends' flat vertex indices (None where no light
    moves)."""
    lg, ob = cfg.lg, cfg.ob
    moving = ps.lights
    A = dr.gather(mi.Vector3f, lg["a"], k, hx)
    B = dr.gather(mi.Vector3f, lg["b"], k, hx)
    idx = (tuple(dr.gather(mi.UInt32, ob["lvi"], 2 * k + j, hx) for j in range(2)) if moving else None)
    pts = Leaves(ca, cb, A, B).with_ref(ps.ref.p if moving else None)
    if not ps.forward:
        return pts, ps.w, idx
    seed = dataclasses.replace(tends)
    if moving:
        seed.a, seed.b = (m * ps.tangent(i, hx) for i in idx)
    return pts, seed, idx


def _crossing_step(cfg, sp, pl, c0, pts, step, s, hx, seed, ps, out, idx, m):
    """``out`` after the crossing's term of ``step`` (:func:`_local`), the light edge's ends'
    gradients scattered (reverse)."""
    g = _local(cfg, sp, pl, c0, pts, "cross", step, dr.select(step == 0, s, -s), hx, seed, ps.ref)
    if not ps.forward and idx is not None:
        ps.scatter(idx[0], m * g.a, hx)
        ps.scatter(idx[1], m * g.b, hx)
    return _add(ps, out, g)


def _inside_step(cfg, sp, pl, c0, ca, cb, w, inside, tends, ps, out):
    """``out`` after the clipped edge's own term w E(c -> d) (:func:`_local`)."""
    coef = -w if CONTROL["flip_inside"] else w
    pts = Leaves(ca, cb).with_ref(ps.ref.p if ps.lights else None)
    g = _local(cfg, sp, pl, c0, pts, "inside", mi.UInt32(0), coef, inside,
               tends if ps.forward else ps.w, ps.ref)
    return _add(ps, out, g)


@dr.syntax
def _record(cfg, sp, pl, c0, ca, cb, m, tends, ps, active):
    """The derivative of one counted edge's terms for light group ``pl``: the loop of
    :func:`.exact_shadows._edge_cover` (the same discrete choices) with each term differentiated
    by :func:`_local`. ``m``: the multiplicity the light's leaves carry (the edge's ends carry
    their faces' shares in ``tends``, forward: their tangents). Forward: returns the tangents
    (Td, Ts); reverse: the gradients of (ca, cb[, the reference triangle]), unit multiplicity,
    the light edges' ends' already scattered (times m) into ``ps.grad``."""
    lg = cfg.lg
    x = sp.x
    c, d, qc, qd, go = clip_edge(pl, x, ca, cb, active)
    out = _zero(ps)
    w = mi.Float(0)
    k = mi.UInt32(pl.first)
    cross_on = not CONTROL["drop_crossings"]
    while dr.hint(go & (k < pl.end), label="hintegral_exact_grad_light_edges", exclude=[cfg, ps, tends]):
        qq = _packets(lg["q"], k, 4)[0]
        qa, qb = mi.Point2f(qq[0], qq[1]), mi.Point2f(qq[2], qq[3])
        dw, hx, s = edge_meets(qa, qb, qc, qd)
        w += dw
        hx &= go & cross_on
        if dr.hint(hx, exclude=[cfg, ps, tends]):
            pts, seed, idx = _crossing_setup(cfg, ps, ca, cb, m, tends, k, hx)
            step = mi.UInt32(0)
            while dr.hint(step < 2, label="hintegral_exact_grad_crossing",
                          exclude=[cfg, ps, tends, pts, seed, idx]):
                out = _crossing_step(cfg, sp, pl, c0, pts, step, s, hx, seed, ps, out, idx, m)
                step += 1
        k += 1
    inside = go & (w != 0)
    if dr.hint(inside, exclude=[cfg, ps, tends]):
        out = _inside_step(cfg, sp, pl, c0, ca, cb, w, inside, tends, ps, out)
    return out


def _group_valid(cfg, spj, pl, c0, front, gi):
    """Where light group ``gi``'s covered part is subtracted (:func:`.exact_shadows.covered`'s
    ``valid``): the light not touched, no proxy reaching its plane or holding x, and consistent
    layer counts at its vertices (counted here on every lane in front of it; the primal pass
    counts them only where the tree reached an occluder, and elsewhere no record counts)."""
    good = mi.Bool(front)
    if cfg.ob["n_proxy"] > 0:
        _, _, _, bad = proxy_edges(cfg, spj, pl, _light_cone(pl, spj.x), _pyramid(pl, spj.x),
                                   mi.Float(0), front, lambda st, ca, cb, ok: st)
        good &= ~bad
    _, ok = light_corners(cfg, spj, pl, mi.Float(0), front, lambda st, k, A, B, D, act: st)
    return good & ok & (dr.gather(mi.Float, cfg.ob["exact_ok"], gi) > 0)


def _light_terms(cfg, sp, pl, c0, ps, active):
    """The derivative of the terms only the lights' motion moves, for group ``pl`` at the lanes
    ``active``: the light corners' D(a) E(a, b) and the proxies' crossings with the light's
    edges (their own ends held fixed). Forward: (Td, Ts) tangents; reverse: scattered into
    ``ps.grad`` (returns None)."""
    ob = cfg.ob
    x = sp.x

    def corner(st, k, A, B, D, act):
        ia = dr.gather(mi.UInt32, ob["lvi"], 2 * k, act)
        ib = dr.gather(mi.UInt32, ob["lvi"], 2 * k + 1, act)
        pts = Leaves(a=A, b=B)
        if ps.forward:
            seed = Leaves(a=ps.tangent(ia, act), b=ps.tangent(ib, act))
            td, ts = _local(cfg, sp, pl, c0, pts, "corner", mi.UInt32(0), D, act, seed, ps.ref)
            return (st[0] + td, st[1] + ts)
        g = _local(cfg, sp, pl, c0, pts, "corner", mi.UInt32(0), D, act, ps.w, ps.ref)
        ps.scatter(ia, g.a, act)
        ps.scatter(ib, g.b, act)
        return st

    st = (mi.Float(0), mi.Float(0))
    if not CONTROL["drop_corners"]:
        st, _ = light_corners(cfg, sp, pl, st, active, corner)
    if ob["n_proxy"] > 0:
        def edge(st, ca, cb, act):
            if ps.forward:
                tends = Leaves(mi.Vector3f(0), mi.Vector3f(0)).with_ref([ps.tangent(i, act) for i in ps.ref.idx])
                td, ts = _record(cfg, sp, pl, c0, ca, cb, mi.Float(1), tends, ps, act)
                return (st[0] + td, st[1] + ts)
            g = _record(cfg, sp, pl, c0, ca, cb, mi.Float(1), None, ps, act)
            for i, q in zip(ps.ref.idx, g[2:]):
                ps.scatter(i, q, act)
            return st

        st, _, _, _ = proxy_edges(cfg, sp, pl, _light_cone(pl, x), _pyramid(pl, x), st, active, edge)
    return st if ps.forward else None


def _group_tangent(cfg, sp, gi, dP, lights):
    """Light group ``gi``'s part of :func:`covered_tangent`."""
    ob, sb = cfg.ob, cfg.sb
    pl, _, front, c0, spj = group_lanes(cfg, sp, gi)
    valid = _group_valid(cfg, spj, pl, c0, front, gi)
    ps = Pass(True, lights, _group_ref(cfg, gi, lights), dP=dP)

    def visit(t, ca, cb, m1, m2, k, act):
        i = [dr.gather(mi.UInt32, ob["vi"], 4 * k + j, act) for j in range(4)]
        P = lambda idx: ps.tangent(idx, act)
        m = m1 + m2
        tends = Leaves(m1 * P(i[0]) + m2 * P(i[2]), m1 * P(i[1]) + m2 * P(i[3])).with_ref(
            [m * P(j) for j in ps.ref.idx] if lights else None)
        td, ts = _record(cfg, spj, pl, c0, ca, cb, m, tends, ps, act)
        return (t[0] + td, t[1] + ts)

    t, _ = traverse(cfg, spj, pl, front & valid, (mi.Float(0), mi.Float(0)), visit)
    if lights:
        tl = _light_terms(cfg, spj, pl, c0, ps, front & valid)
        t = (t[0] + tl[0], t[1] + tl[1])
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], gi))
    dId = ORIENT * t[0]
    dIs = dr.select(spj.has_spec, ORIENT * t[1], 0)
    return dr.select(valid, -rad * (sp.kd * dId + sp.ks * dIs) * (0.5 / math.pi), 0)


@dr.syntax
def covered_tangent(cfg, sp, dP, lights):
    """The tangent (Color3f per lane, detached) of -(k_d cd + k_s cs) / (2 pi) for the vertex
    tangents ``dP`` (flat, the meshes' vertices end to end: ``vi``'s and ``lvi``'s indices)."""
    out = mi.Color3f(0)
    gi = mi.UInt32(0)
    while dr.hint(sp.shade & (gi < cfg.lg["G"]), label="hintegral_exact_grad_groups", exclude=[cfg, dP]):
        out += _group_tangent(cfg, sp, gi, dP, lights)
        gi += 1
    return out


def _group_adjoint(cfg, sp, gi, dvalue, grad, lights):
    """Light group ``gi``'s part of :func:`covered_adjoint`."""
    ob, sb = cfg.ob, cfg.sb
    pl, _, front, c0, spj = group_lanes(cfg, sp, gi)
    valid = _group_valid(cfg, spj, pl, c0, front, gi)
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], gi))
    k2 = -ORIENT * (0.5 / math.pi)
    wd = dr.select(valid, k2 * dr.sum(dvalue * rad * sp.kd), 0)
    ws = dr.select(valid & spj.has_spec, k2 * dr.sum(dvalue * rad * sp.ks), 0)
    ps = Pass(False, lights, _group_ref(cfg, gi, lights), grad=grad, w=(wd, ws))

    def visit(n, ca, cb, m1, m2, k, act):
        m = m1 + m2
        g = _record(cfg, spj, pl, c0, ca, cb, m, None, ps, act)
        i = [dr.gather(mi.UInt32, ob["vi"], 4 * k + j, act) for j in range(4)]
        for idx, q in ((i[0], m1 * g[0]), (i[1], m1 * g[1]), (i[2], m2 * g[0]), (i[3], m2 * g[1])):
            ps.scatter(idx, q, act)
        if lights:
            for idx, q in zip(ps.ref.idx, g[2:]):
                ps.scatter(idx, m * q, act)
        return n

    traverse(cfg, spj, pl, front & valid, mi.UInt32(0), visit)
    if lights:
        _light_terms(cfg, spj, pl, c0, ps, front & valid)


@dr.syntax
def covered_adjoint(cfg, sp, dvalue, grad, lights):
    """Scatter-add into ``grad`` (flat, the meshes' vertices end to end) the gradient of
    sum_lanes dvalue . (-(k_d cd + k_s cs) / (2 pi)), ``dvalue`` the lanes' adjoint (Color3f,
    detached)."""
    gi = mi.UInt32(0)
    while dr.hint(sp.shade & (gi < cfg.lg["G"]), label="hintegral_exact_grad_groups",
                  exclude=[cfg, grad]):
        _group_adjoint(cfg, sp, gi, dvalue, grad, lights)
        gi += 1


class _OccluderCover(dr.CustomOp):
    """The exact term's dependence on the moving meshes' vertex buffers ``bufs``: value 0, with
    the tangent (:func:`covered_tangent`) and the adjoint (:func:`covered_adjoint`) of the
    covered part. ``ctx``: a function returning (cfg, sp, layout, lights), layout the buffers'
    (first vertex, vertex count), lights whether some light moves, so that nothing of it is
    traversed as an input."""

    def eval(self, bufs, ctx):
        self.ctx = ctx
        cfg, sp, layout, lights = ctx()
        return dr.zeros(mi.Color3f, dr.width(sp.x))

    def forward(self):
        cfg, sp, layout, lights = self.ctx()
        tangents = self.grad_in("bufs")
        with dr.suspend_grad():
            dP = dr.zeros(mi.Float, 3 * cfg.ob["n_vertices"])
            for (first, count), g in zip(layout, tangents):
                dr.scatter(dP, g, dr.arange(mi.UInt32, 3 * count) + 3 * first)
            t = covered_tangent(cfg, sp, dP, lights)
        self.set_grad_out(t)

    def backward(self):
        cfg, sp, layout, lights = self.ctx()
        w = self.grad_out()
        with dr.suspend_grad():
            grad = dr.zeros(mi.Float, 3 * cfg.ob["n_vertices"])
            covered_adjoint(cfg, sp, mi.Color3f(dr.select(sp.shade, w, 0)), grad, lights)
            g = [dr.gather(mi.Float, grad, dr.arange(mi.UInt32, 3 * count) + 3 * first)
                 for first, count in layout]
        self.set_grad_in("bufs", g)

    def name(self):
        return "hintegral_occluder_cover"


def occluder_derivative(cfg, occ, sp):
    """0, or where meshes' vertices carry derivatives (occluders', lights') a Color3f per lane
    of value 0 whose derivatives (forward and reverse) are the covered part's with respect to
    them (module docstring; :class:`_OccluderCover`)."""
    movers = moving_meshes(occ) if occ.device is not None else []
    if not movers:
        return 0
    spd = dr.detach(sp)
    layout = [(first, count) for first, count, _ in movers]
    lights = not CONTROL["hold_lights"] and any(
        dr.grad_enabled(m["shape"].vertex_positions_buffer()) for m in occ.meshes if m["light"])
    return dr.custom(_OccluderCover, [buf for _, _, buf in movers], lambda: (cfg, spd, layout, lights))
