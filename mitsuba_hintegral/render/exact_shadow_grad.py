"""Derivatives of ``shadows="exact"`` with respect to the occluders' mesh vertices
(docs/design.md §8.7).

The exact term's value at a shading point is -(k_d cd + k_s cs) / (2 pi) + R (:mod:`.exact_shadows`),
cd = sum_j rad_j ORIENT Td_j and cs = sum_j rad_j ORIENT (Ts_j - winding_j), with Td, Ts sums of
edge terms over the counted edges' clipped parts and their crossings with the lights' edges. With
the light samples held fixed, R's derivative with respect to an occluder is 0 (D and the
visibility are step functions of it), and so is that of D at the light's vertices and of every
discrete choice (which records count, their multiplicities, which crossings exist, the winding
of the light about a clipped end); what moves smoothly with the vertices are the clipped ends c,
d of each counted edge and its crossing points X with the lights' edges. The derivative is
therefore a sum over the records the traversal reaches of the derivatives of their own terms,
each taken by a local AD pass of that term alone on fresh leaves (the record's ends), inside the
traversal's loops:

The term enters the render as a Dr.Jit custom operation on the moving meshes' vertex
buffers (:class:`_OccluderCover`, value 0), so both of Mitsuba's passes reach it:

* forward mode (``dr.forward`` through ``mi.render``): the ends' tangents are gathered from the
  vertex buffers' tangents, a forward pass of each term gives its tangent, summed per lane;
* reverse mode (``dr.backward``): the lane's adjoint weights d(value)/dTd_j, d(value)/dTs_j seed
  a reverse pass of each term; the ends' gradients are scatter-added to the vertices.

A record's multiplicity is the sum of its faces' shares (m = m1 + m2): each face's share of the
derivative goes to that face's own copies of the edge's vertices (:func:`.occluders.vertex_copies`),
so a mesh with a copy of each corner per face (Mitsuba's ``cube``) gets every copy's own
derivative. Held fixed: lights as occluders of other lights (their geometry's derivative is
``residual``'s, :mod:`.exact_shadows`), spheres and disks (their polygons), the shading point
(a moving receiver's own position), and the visibility of the camera rays (a silhouette seen by
the camera is a discontinuity of the image). Inside ``dr.freeze`` too: there the records and the
tree's bounds are made from the current vertex buffers (:mod:`.occluder_refit`).
"""
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .exact_shadows import (ORIENT, Cover, _E, _light_cone, _proxy_cover, _pyramid, _vertex_cover,
                            clip_edge, crossing, edge_meets, group_lanes, light_point, traverse)
from .jit import _packets

#: Test hooks (tests/render/test_exact_shadow_grad.py, negative controls): ``drop_crossings``
#: leaves the crossing points' terms out of the derivative, ``flip_inside`` gives the clipped
#: edges' own terms the wrong sign (the value is unchanged).
CONTROL = {"drop_crossings": False, "flip_inside": False}


def moving_meshes(occ):
    """The occluder meshes (not lights) of the :class:`.occluders.OccluderPlan` ``occ`` whose
    vertex buffers carry derivatives, as (first vertex, vertex count, buffer) triples."""
    out = []
    for m in occ.meshes:
        if m["light"] or m["records"] == 0:
            continue
        buf = m["shape"].vertex_positions_buffer()
        if dr.grad_enabled(buf):
            out.append((m["first_vertex"], m["vertices"], buf))
    return out


@dataclass
class Tangent:
    """Per lane, the tangents of a light group's Td and Ts."""
    Td: object
    Ts: object


def _local(cfg, sp, pl, c0, ca, cb, qa, qb, step, coef, active, seed, at_crossing):
    """One term of a record (unit multiplicity) differentiated alone: ``coef`` E(X -> b) (step
    0) or E(X -> d) (step 1) at the crossing with the light edge qa -> qb, or ``coef`` E(c -> d)
    (``at_crossing`` False). ``seed``: (ta, tb), the ends' tangents (forward: returns the terms'
    tangents (Td, Ts)), or (wd, ws), the weights of Td and Ts (reverse: returns the ends'
    gradients)."""
    x = sp.x
    with dr.resume_grad():
        A, B = mi.Point3f(dr.detach(ca)), mi.Point3f(dr.detach(cb))
        dr.enable_grad(A, B)
        c, d, qc, qd, _ = clip_edge(pl, x, A, B, active)
        if at_crossing:
            u = light_point(pl, x, qa + (qb - qa) * crossing(qa, qb, qc, qd))
            v = dr.select(step == 0, light_point(pl, x, qb), d - x)
        else:
            u, v = c - x, d - x
        td, ts, _ = _E(sp, c0, u, v, active, cfg)
        if isinstance(seed[0], mi.Vector3f):
            dr.set_grad(A, seed[0])
            dr.set_grad(B, seed[1])
            dr.forward_to(td, ts)
            return coef * dr.grad(td), coef * dr.grad(ts)
        dr.backward_from(coef * (seed[0] * td + seed[1] * ts))
        return mi.Vector3f(dr.grad(A)), mi.Vector3f(dr.grad(B))


@dr.syntax
def _record(cfg, sp, pl, c0, ca, cb, seed, zero, active):
    """The derivative of one record's terms (unit multiplicity) for light group ``pl``: the
    loop of :func:`.exact_shadows._edge_cover` (the same discrete choices) with each term
    differentiated by :func:`_local`. Returns a pair like ``zero``: the tangents (Td, Ts) or the
    gradients of the ends."""
    lg = cfg.lg
    x = sp.x
    c, d, qc, qd, go = clip_edge(pl, x, ca, cb, active)
    out0, out1 = zero
    w = mi.Float(0)
    k = mi.UInt32(pl.first)
    cross_on = not CONTROL["drop_crossings"]
    while dr.hint(go & (k < pl.end), label="hintegral_exact_grad_light_edges", exclude=[cfg, seed]):
        qq = _packets(lg["q"], k, 4)[0]
        qa, qb = mi.Point2f(qq[0], qq[1]), mi.Point2f(qq[2], qq[3])
        dw, hx, s = edge_meets(qa, qb, qc, qd)
        w += dw
        hx &= go & cross_on
        if dr.hint(hx, exclude=[cfg, seed]):
            step = mi.UInt32(0)
            while dr.hint(step < 2, label="hintegral_exact_grad_crossing", exclude=[cfg, seed]):
                g0, g1 = _local(cfg, sp, pl, c0, ca, cb, qa, qb, step,
                                dr.select(step == 0, s, -s), hx, seed, True)
                out0 += g0
                out1 += g1
                step += 1
        k += 1
    if dr.hint(go & (w != 0), exclude=[cfg, seed]):
        coef = -w if CONTROL["flip_inside"] else w
        g0, g1 = _local(cfg, sp, pl, c0, ca, cb, qc, qd, mi.UInt32(0), coef, go & (w != 0), seed, False)
        out0 += g0
        out1 += g1
    return out0, out1


def _group_valid(cfg, spj, pl, c0, front, gi):
    """Where light group ``gi``'s covered part is subtracted (:func:`.exact_shadows.covered`'s
    ``valid``): the light not touched, no proxy reaching its plane or holding x, and consistent
    layer counts at its vertices (counted here on every lane in front of it; the primal pass
    counts them only where the tree reached an occluder, and elsewhere no record counts)."""
    good = mi.Bool(front)
    if cfg.ob["n_proxy"] > 0:
        _, _, bad = _proxy_cover(cfg, spj, pl, c0, _light_cone(pl, spj.x), _pyramid(pl, spj.x),
                                 Cover(mi.Float(0), mi.Float(0), mi.Float(0), mi.Bool(False)), front)
        good &= ~bad
    _, ok = _vertex_cover(cfg, spj, pl, c0,
                          Cover(mi.Float(0), mi.Float(0), mi.Float(0), mi.Bool(False)), front)
    return good & ok & (dr.gather(mi.Float, cfg.ob["exact_ok"], gi) > 0)


def _group_tangent(cfg, sp, gi, dP):
    """Light group ``gi``'s part of :func:`covered_tangent`."""
    ob, sb = cfg.ob, cfg.sb
    pl, _, front, c0, spj = group_lanes(cfg, sp, gi)
    valid = _group_valid(cfg, spj, pl, c0, front, gi)

    def visit(t, ca, cb, m1, m2, k, act):
        i = [dr.gather(mi.UInt32, ob["vi"], 4 * k + j, act) for j in range(4)]
        P = lambda idx: dr.gather(mi.Vector3f, dP, idx, act)
        ta = m1 * P(i[0]) + m2 * P(i[2])
        tb = m1 * P(i[1]) + m2 * P(i[3])
        td, ts = _record(cfg, spj, pl, c0, ca, cb, (ta, tb), (mi.Float(0), mi.Float(0)), act)
        return Tangent(t.Td + td, t.Ts + ts)

    t, _ = traverse(cfg, spj, pl, front & valid, Tangent(mi.Float(0), mi.Float(0)), visit)
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], gi))
    dId = ORIENT * t.Td
    dIs = dr.select(spj.has_spec, ORIENT * t.Ts, 0)
    return dr.select(valid, -rad * (sp.kd * dId + sp.ks * dIs) * (0.5 / math.pi), 0)


@dr.syntax
def covered_tangent(cfg, sp, dP):
    """The tangent (Color3f per lane, detached) of -(k_d cd + k_s cs) / (2 pi) for the vertex
    tangents ``dP`` (flat, the occluder meshes' vertices end to end: ``vi``'s indices)."""
    out = mi.Color3f(0)
    gi = mi.UInt32(0)
    while dr.hint(sp.shade & (gi < cfg.lg["G"]), label="hintegral_exact_grad_groups", exclude=[cfg, dP]):
        out += _group_tangent(cfg, sp, gi, dP)
        gi += 1
    return out


def _group_adjoint(cfg, sp, gi, dvalue, grad):
    """Light group ``gi``'s part of :func:`covered_adjoint`."""
    ob, sb = cfg.ob, cfg.sb
    pl, _, front, c0, spj = group_lanes(cfg, sp, gi)
    valid = _group_valid(cfg, spj, pl, c0, front, gi)
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], gi))
    k2 = -ORIENT * (0.5 / math.pi)
    wd = dr.select(valid, k2 * dr.sum(dvalue * rad * sp.kd), 0)
    ws = dr.select(valid & spj.has_spec, k2 * dr.sum(dvalue * rad * sp.ks), 0)

    def visit(n, ca, cb, m1, m2, k, act):
        ga, gb = _record(cfg, spj, pl, c0, ca, cb, (wd, ws), (mi.Vector3f(0), mi.Vector3f(0)), act)
        i = [dr.gather(mi.UInt32, ob["vi"], 4 * k + j, act) for j in range(4)]
        for idx, g in ((i[0], m1 * ga), (i[1], m1 * gb), (i[2], m2 * ga), (i[3], m2 * gb)):
            for c in range(3):
                dr.scatter_add(grad, g[c], 3 * idx + c, act)
        return n

    traverse(cfg, spj, pl, front & valid, mi.UInt32(0), visit)


@dr.syntax
def covered_adjoint(cfg, sp, dvalue, grad):
    """Scatter-add into ``grad`` (flat, the occluder meshes' vertices end to end) the gradient of
    sum_lanes dvalue . (-(k_d cd + k_s cs) / (2 pi)), ``dvalue`` the lanes' adjoint (Color3f,
    detached)."""
    gi = mi.UInt32(0)
    while dr.hint(sp.shade & (gi < cfg.lg["G"]), label="hintegral_exact_grad_groups",
                  exclude=[cfg, grad]):
        _group_adjoint(cfg, sp, gi, dvalue, grad)
        gi += 1


class _OccluderCover(dr.CustomOp):
    """The exact term's dependence on the occluder meshes' vertex buffers ``bufs``: value 0, with
    the tangent (:func:`covered_tangent`) and the adjoint (:func:`covered_adjoint`) of the
    covered part. ``ctx``: a function returning (cfg, sp, layout), layout the buffers'
    (first vertex, vertex count), so that nothing of it is traversed as an input."""

    def eval(self, bufs, ctx):
        self.ctx = ctx
        cfg, sp, layout = ctx()
        return dr.zeros(mi.Color3f, dr.width(sp.x))

    def forward(self):
        cfg, sp, layout = self.ctx()
        tangents = self.grad_in("bufs")
        with dr.suspend_grad():
            dP = dr.zeros(mi.Float, 3 * cfg.ob["n_vertices"])
            for (first, count), g in zip(layout, tangents):
                dr.scatter(dP, g, dr.arange(mi.UInt32, 3 * count) + 3 * first)
            t = covered_tangent(cfg, sp, dP)
        self.set_grad_out(t)

    def backward(self):
        cfg, sp, layout = self.ctx()
        w = self.grad_out()
        with dr.suspend_grad():
            grad = dr.zeros(mi.Float, 3 * cfg.ob["n_vertices"])
            covered_adjoint(cfg, sp, mi.Color3f(dr.select(sp.shade, w, 0)), grad)
            g = [dr.gather(mi.Float, grad, dr.arange(mi.UInt32, 3 * count) + 3 * first)
                 for first, count in layout]
        self.set_grad_in("bufs", g)

    def name(self):
        return "hintegral_occluder_cover"


def occluder_derivative(cfg, occ, sp):
    """0, or where occluder meshes' vertices carry derivatives a Color3f per lane of value 0
    whose derivatives (forward and reverse) are the covered part's with respect to them
    (module docstring; :class:`_OccluderCover`)."""
    movers = moving_meshes(occ) if occ.device is not None else []
    if not movers:
        return 0
    spd = dr.detach(sp)
    layout = [(first, count) for first, count, _ in movers]
    return dr.custom(_OccluderCover, [buf for _, _, buf in movers], lambda: (cfg, spd, layout))
