"""The edge loop: the analytic value of every light group at the shading points, one symbolic
loop over the flat edge buffer (docs/design.md §4.4), and the shadow reservoir offered each
group (:func:`_edge_sums`). The culled loop (:func:`_edge_sums_culled`) jumps over groups that
cannot reach a lane; :func:`_edge_sums_unculled` visits every edge; in the reverse-mode pass
:func:`_edge_sums` hands over to the hand-written adjoint (:mod:`.adjoint_loop`). Per group
:mod:`.group` decides the forms, per edge :mod:`.edge_forms` forms the terms; the lane state is
named by :mod:`.lanes`.
"""
import dataclasses
import math

import drjit as dr
import mitsuba as mi

from . import adjoint, adjoint_loop, shadows
from .arcs import horizon_center
from .edge_forms import _edge_form, _no_edge, _plain_edge, _small_light_edge
from .group import (_group_entry, _group_state, _small_forms, _spec_kept, _with_winding,
                    group_value_parts, lobe_frame)
from .jit import _if
from .lanes import Edge, GroupEnd, GroupState, LoopConfig, Sums
from .reads import _edge_reads

def _edge_sums(edges, sb, res, sp, tol, method):
    """The analytic value of every light group at the shading points ``sp``
    (:class:`.lanes.ShadingPoint`), summed (a Color3f), and the shadow reservoir after offering it
    every group (``res``; ``None`` without shadows): by :func:`_edge_sums_culled`, or by
    :func:`_edge_sums_unculled` where the edge buffer was made with
    ``edge_topology.CULL_LIGHTS = False``."""
    dacc = adjoint.edge_adjoint_weight()
    ad = dr.grad_enabled(edges["oa"], edges["ob"], sp.n1, sp.N, sp.R)
    # the hand-written adjoints of the reverse pass (docs/design.md §9.4): where n is the only
    # edge-level input with derivatives, one loop with a forward tangent in n; where the light
    # geometry (oa, ob), N or R carry derivatives, one loop with a local reverse pass per edge
    if dacc is not None and edges.get("cull", False):
        geometry = dr.grad_enabled(edges["oa"], edges["ob"], sp.N, sp.R)
        if geometry and adjoint.EDGE_ADJOINT_GEOMETRY or not geometry and dr.grad_enabled(sp.n1):
            return adjoint_loop._edge_sums_adjoint(LoopConfig(edges, sb, tol, method), res, sp,
                                                   dacc, local_reverse=geometry)
    fn = _edge_sums_culled if edges.get("cull", False) else _edge_sums_unculled
    with lobe_frame(not ad):
        return fn(LoopConfig(edges, sb, tol, method, ad), res, sp)


@dr.syntax
def _edge_sums_culled(cfg, res, sp):
    """:func:`_edge_sums` by one symbolic loop over the flat edge buffer (docs/design.md §4.4); a
    group's value is complete at its ``last`` edge. The shading point ``sp`` is loop state
    although the loop does not change it: Dr.Jit 1.5's reverse-mode replay failed on AD values
    that a loop captures and hands on to nested conditionals (docs/design.md §9);
    ``max_iterations`` is the replay's trip count (an upper bound: lanes that skip groups take
    fewer).

    Culling (docs/design.md §4.4.1): a lane tests each group on its first edge and, where the
    group cannot reach it (:func:`.group_bounds._culled`: its value there is exactly 0), jumps to the next
    group's first edge (``edges["next"]``) instead of visiting its edges; lanes that shade nothing
    visit none. The edge terms are computed only on lanes in front of the light (the others' are
    0 and masked), the group's value only on its last edge, so packets with no lane there skip
    that work.
    """
    edges, ad = cfg.edges, cfg.ad
    W = dr.width(sp.x)
    zero = dr.zeros(mi.Float, W)
    i = dr.select(sp.shade, mi.UInt32(0), edges["count"])   # edge index (past the end: no edges)
    s = Sums(mi.Float(zero), mi.Float(zero), mi.Float(zero))   # the current group's sums
    acc = mi.Color3f(0)                  # the finished groups' analytic values
    # flags as UInt32: Bool loop state broke Dr.Jit 1.5's reverse-mode loop recording (its stored
    # trajectories hold masks as bytes)
    first_u = dr.full(mi.UInt32, 1, W)   # 1 on a group's first edge
    g = GroupState(mi.Vector3f(zero), mi.Float(zero), mi.Float(zero), dr.zeros(mi.UInt32, W),
                   dr.zeros(mi.UInt32, W), mi.Vector3f(zero))
    while dr.hint(i < edges["count"], label="hintegral_edges", max_iterations=edges["E"],
                  exclude=[cfg, edges]):
        oa, ob, last = _edge_reads(edges, i, not ad)
        # per group, on its first edge: its normal, the offset p of its reference point, the
        # fan-rule flags (docs/design.md §10) and whether to skip it; detached, since they only
        # choose the forms (every derivative flows through oa, ob, n1, N and R)
        g, jump = _group_entry(cfg, i, first_u != 0, sp, g, dr.detach(oa))
        go = jump == 0
        pa, pb = g.p + oa, g.p + ob
        front = go & sp.shade & (dr.dot(-pa, g.nf) > 0)
        d = -g.nf
        # the lanes that form the group's specular term (not where the specular cull drops it)
        hs, dropped = _spec_kept(sp.has_spec, g.small_su, edges)
        # edge terms only on lanes in front of the light (not culled)
        e = Edge(sp.R, sp.N, d, pa, pb, sp.n1, g.p, g.pn, g.rho, oa, ob, g.small_du != 0,
                 g.small_su, front)
        td, ts, ps = _if(front, (e,), lambda e: _edge_form(e, hs, cfg), _no_edge,
                         label="hintegral_edge_front")
        s = Sums(s.Td + td, s.Ts + ts, s.Ps + ps)
        # (a differentiated render gathers the radiance here: captured by the conditional, its
        # gradient would be lost, docs/design.md §9)
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i)) if ad else None
        end = GroupEnd(rad, Sums(s.Td, *_with_winding(s.Ts, s.Ps, g.small_su)), sp.R, d, sp.kd,
                       sp.ks, hs, i, dropped)
        acc, res = _close_group(cfg, last & front, acc, res, end)
        s = Sums(dr.select(last, 0, s.Td), dr.select(last, 0, s.Ts), dr.select(last, 0, s.Ps))
        first_u = dr.select(last | ~go, mi.UInt32(1), mi.UInt32(0))
        # a culled group: on to the next group's first edge
        i = dr.select(go, i + 1, jump)
    return acc, res


def _close_group(cfg, done, acc, res, end):
    """(acc, res) after the group ``end`` (:class:`.lanes.GroupEnd`) closes on lanes ``done``: its
    value rad (k_d |Td| + k_s I_s) / (2 pi) added to ``acc`` and offered to the shadow reservoir
    ``res`` (None without shadows). Elsewhere both are kept, which is what adding 0 and offering a
    weight of 0 would give (shadows.reservoir_step leaves a reservoir as it is for w = 0).
    ``end.rad``: the radiance at its last edge, or None to gather it here (primal renders; a
    differentiated render gathers it in the loop). ``end.dropped``: where the specular cull
    dropped the group's specular term (None without it; :func:`.group._spec_kept`)."""
    edges, sb = cfg.edges, cfg.sb
    has_res, has_rad = res is not None, end.rad is not None

    def close(acc, res, end):
        rad = end.rad if has_rad else mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], end.i))
        aTd, Is, contrib = group_value_parts(rad, end)
        if has_res:
            # (detached: the light choice is part of the sampling, not differentiated)
            res = shadows.reservoir_step(
                res, mi.Bool(True), dr.gather(mi.UInt32, sb["gid"], end.i),
                shadows.Offer(*dr.detach((contrib, rad * end.kd * aTd, rad * end.ks * Is,
                                          Is * (0.5 / math.pi))),
                              dropped=end.dropped))
        return acc + contrib, res

    # (no None among a conditional's arguments: an absent res enters as ())
    both = has_rad or dr.grad_enabled(acc, end.sums.Td, end.sums.Ts, end.kd, end.ks)
    acc, res = _if(done, (acc, res if has_res else (), end), close,
                   lambda acc, res, end: (acc, res), label="hintegral_close", both=both)
    return acc, res if has_res else None


@dr.syntax
def _edge_sums_unculled(cfg, res, sp):
    """:func:`_edge_sums` without culling: every lane visits every edge (the loop as it was before
    docs/design.md §4.4's culling; ``edge_topology.CULL_LIGHTS = False``). Same values.

    One symbolic loop over the flat edge buffer (docs/design.md §4.4); a group's value is complete
    at its ``last`` edge. The shading point ``sp`` is loop state although the loop does not change
    it: Dr.Jit 1.5's reverse-mode replay failed on AD values that a loop captures and hands on to
    nested conditionals (docs/design.md §9); ``max_iterations`` is the replay's trip count.
    """
    edges = cfg.edges
    W = dr.width(sp.x)
    zero = dr.zeros(mi.Float, W)
    i = mi.UInt32(0)                     # edge index
    s = Sums(mi.Float(zero), mi.Float(zero), mi.Float(zero))   # the current group's sums
    acc = mi.Color3f(0)                  # the finished groups' analytic values
    # (the group's normal is gathered per edge, so no loop state: nf None)
    g = GroupState(mi.Vector3f(zero), mi.Float(zero), mi.Float(zero), dr.zeros(mi.UInt32, W),
                   dr.zeros(mi.UInt32, W))
    while dr.hint(i < edges["count"], label="hintegral_edges", max_iterations=edges["E"],
                  exclude=[cfg, edges]):
        # a group starts where the previous edge was its group's last
        first = (i == 0) | dr.gather(mi.Bool, edges["last"], dr.select(i > 0, i - 1, 0))
        oa = dr.gather(mi.Vector3f, edges["oa"], i)
        ob = dr.gather(mi.Vector3f, edges["ob"], i)
        nf = dr.gather(mi.Vector3f, edges["normal"], i)
        last = dr.gather(mi.Bool, edges["last"], i)
        # per group, on its first edge: the offset p of its reference point and the fan-rule
        # flags (docs/design.md §10); detached, since they only choose the forms (every
        # derivative flows through oa, ob, n1, N and R)
        # (cfg.ad: whether oa, ob, n1, N or R carry derivatives)
        g = _group_state(cfg, i, first, sp, dataclasses.replace(g, nf=nf), dr.detach(oa))
        pa, pb = g.p + oa, g.p + ob
        front = sp.shade & (dr.dot(-pa, nf) > 0)
        d = -nf
        c0 = horizon_center(sp.N, d)
        # lights with rho < RHO_MAX (decided per group) take the small-light forms, the others
        # the plain edge form (one branch per edge)
        e = Edge(sp.R, sp.N, c0, pa, pb, sp.n1, g.p, g.pn, g.rho, oa, ob, g.small_du != 0,
                 g.small_su, front)
        td, ts, ps = _if(
            _small_forms(g.rho, g.small_su) & front, (e,),
            lambda e: _small_light_edge(e, sp.has_spec, cfg),
            lambda e: _plain_edge(e, sp.has_spec, cfg),
            label="hintegral_edge_form")
        s = Sums(s.Td + td, s.Ts + ts, s.Ps + ps)
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        end = GroupEnd(rad, Sums(s.Td, *_with_winding(s.Ts, s.Ps, g.small_su)), sp.R, d, sp.kd,
                       sp.ks, sp.has_spec, i)
        aTd, Is, contrib = group_value_parts(rad, end)
        acc += dr.select(last & front, contrib, 0)
        if dr.hint(res is not None, mode="scalar"):
            # (detached: the light choice is part of the sampling, not differentiated)
            res = shadows.reservoir_step(
                res, last & front, dr.gather(mi.UInt32, cfg.sb["gid"], i),
                shadows.Offer(*dr.detach((contrib, rad * sp.kd * aTd, rad * sp.ks * Is,
                                          Is * (0.5 / math.pi)))))
        s = Sums(dr.select(last, 0, s.Td), dr.select(last, 0, s.Ts), dr.select(last, 0, s.Ps))
        i += 1
    return acc, res
