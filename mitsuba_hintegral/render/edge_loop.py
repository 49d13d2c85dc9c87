"""The edge loop: the analytic value of every light group at the shading points, one symbolic
loop over the flat edge buffer (docs/design.md §4.4), and the shadow reservoir offered each
group (:func:`_edge_sums`). The culled loop (:func:`_edge_sums_culled`) jumps over groups that
cannot reach a lane; :func:`_edge_sums_unculled` visits every edge; in the reverse-mode pass
:func:`_edge_sums` hands over to the hand-written adjoint (:mod:`.adjoint_loop`). Per group
:mod:`.group` decides the forms, per edge :mod:`.edge_forms` forms the terms.
"""
import math

import drjit as dr
import mitsuba as mi

from . import adjoint, adjoint_loop, shadows
from .arcs import close_polygon, horizon_center
from .edge_forms import _edge_form, _no_edge, _plain_edge, _small_light_edge
from .group import _group_entry, _group_state, _small_forms, _spec_kept, _with_winding, lobe_frame
from .jit import _if
from .reads import _edge_reads

def _edge_sums(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method):
    """The analytic value of every light group at the shading points, summed (a Color3f), and the
    shadow reservoir after offering it every group (``res``; ``None`` without shadows): by
    :func:`_edge_sums_culled`, or by :func:`_edge_sums_unculled` where the edge buffer was made
    with ``edge_topology.CULL_LIGHTS = False``."""
    dacc = adjoint.edge_adjoint_weight()
    # the hand-written adjoints of the reverse pass (docs/design.md §9.4): where n is the only
    # edge-level input with derivatives, one loop with a forward tangent in n; where the light
    # geometry (oa, ob), N or R carry derivatives, one loop with a local reverse pass per edge
    if dacc is not None and edges.get("cull", False):
        geometry = dr.grad_enabled(edges["oa"], edges["ob"], N, R)
        if geometry and adjoint.EDGE_ADJOINT_GEOMETRY or not geometry and dr.grad_enabled(n1):
            return adjoint_loop._edge_sums_adjoint(edges, sb, res, x, shade, N, R, n1, kd, ks,
                                                   has_spec, tol, method, dacc,
                                                   local_reverse=geometry)
    fn = _edge_sums_culled if edges.get("cull", False) else _edge_sums_unculled
    with lobe_frame(not dr.grad_enabled(edges["oa"], edges["ob"], n1, N, R)):
        return fn(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method)


@dr.syntax
def _edge_sums_culled(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method):
    """:func:`_edge_sums` by one symbolic loop over the flat edge buffer (docs/design.md §4.4); a
    group's value is complete at its ``last`` edge. n1, x, N, R are loop state although the loop
    does not change them: Dr.Jit 1.5's reverse-mode replay failed on AD values that a loop
    captures and hands on to nested conditionals (docs/design.md §9); ``max_iterations`` is the
    replay's trip count (an upper bound: lanes that skip groups take fewer).

    Culling (docs/design.md §4.4.1): a lane tests each group on its first edge and, where the
    group cannot reach it (:func:`.group_bounds._culled`: its value there is exactly 0), jumps to the next
    group's first edge (``edges["next"]``) instead of visiting its edges; lanes that shade nothing
    visit none. The edge terms are computed only on lanes in front of the light (the others' are
    0 and masked), the group's value only on its last edge, so packets with no lane there skip
    that work.
    """
    ad = dr.grad_enabled(edges["oa"], edges["ob"], n1, N, R)
    zero = dr.zeros(mi.Float, dr.width(x))
    i = dr.select(shade, mi.UInt32(0), edges["count"])   # edge index (past the end: no edges)
    Td = mi.Float(zero)                  # diffuse edge sum of the current group
    Ts = mi.Float(zero)                  # specular edge sum of the current group
    Ps = mi.Float(zero)                  # azimuth sum of the current group (its winding)
    acc = mi.Color3f(0)                  # the finished groups' analytic values
    # flags as UInt32: Bool loop state broke Dr.Jit 1.5's reverse-mode loop recording (its stored
    # trajectories hold masks as bytes)
    first_u = dr.full(mi.UInt32, 1, dr.width(x))   # 1 on a group's first edge
    small_du = dr.zeros(mi.UInt32, dr.width(x))    # the group's fan-rule flag, diffuse term
    small_su = dr.zeros(mi.UInt32, dr.width(x))    # the same, specular term
    p = mi.Vector3f(zero)                # the group's reference point relative to x
    pn = mi.Float(zero)                  # its distance
    rho = mi.Float(zero)                 # the group's angular radius (radius / distance)
    nf = mi.Vector3f(zero)               # the group's front normal
    while dr.hint(i < edges["count"], label="hintegral_edges", max_iterations=edges["E"],
                  exclude=[edges, sb, tol, method]):
        oa, ob, last = _edge_reads(edges, i, not ad)
        # per group, on its first edge: its normal, the offset p of its reference point, the
        # fan-rule flags (docs/design.md §10) and whether to skip it; detached, since they only
        # choose the forms (every derivative flows through oa, ob, n1, N and R)
        p, pn, rho, small_du, small_su, nf, jump = _group_entry(
            edges, i, first_u != 0, shade, (p, pn, rho, small_du, small_su, nf),
            *dr.detach((x, N, R, n1, oa)), ad, has_spec)
        go = jump == 0
        pa, pb = p + oa, p + ob
        front = go & shade & (dr.dot(-pa, nf) > 0)
        d = -nf
        # the lanes that form the group's specular term (not where the specular cull drops it)
        hs, dropped = _spec_kept(has_spec, small_su, edges)
        # edge terms only on lanes in front of the light (not culled)
        td, ts, ps = _if(
            front, (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_du != 0, small_su, front),
            lambda *a: _edge_form(*a, hs, tol, method), _no_edge,
            label="hintegral_edge_front")
        Td += td
        Ts += ts
        Ps += ps
        # (a differentiated render gathers the radiance here: captured by the conditional, its
        # gradient would be lost, docs/design.md §9)
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i)) if ad else None
        acc, res = _close_group(last & front, acc, res, rad, Td, *_with_winding(Ts, Ps, small_su),
                                R, d, kd, ks, hs, i, edges, sb, ad, dropped)
        Td = dr.select(last, 0, Td)
        Ts = dr.select(last, 0, Ts)
        Ps = dr.select(last, 0, Ps)
        first_u = dr.select(last | ~go, mi.UInt32(1), mi.UInt32(0))
        # a culled group: on to the next group's first edge
        i = dr.select(go, i + 1, jump)
    return acc, res


def _close_group(done, acc, res, rad, Td, Ts, Ps, R, d, kd, ks, has_spec, i, edges, sb, ad,
                 dropped=None):
    """(acc, res) after the group whose last edge is ``i`` on lanes ``done``: its value
    rad (k_d |Td| + k_s I_s) / (2 pi) added to ``acc`` and offered to the shadow reservoir ``res``
    (None without shadows). Elsewhere both are kept, which is what adding 0 and offering a weight
    of 0 would give (shadows.reservoir_step leaves a reservoir as it is for w = 0). ``rad``: the
    radiance at ``i``, or None to gather it here (primal renders). ``dropped``: where the
    specular cull dropped the group's specular term (None without it; :func:`.group._spec_kept`)."""
    has_res, has_rad, has_drop = res is not None, rad is not None, dropped is not None

    def close(acc, res, rad, Td, Ts, Ps, R, d, kd, ks, has_spec, i, dropped):
        if not has_rad:
            rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        Is = dr.select(has_spec, close_polygon(Ts, Ps, R, d), 0)
        contrib = rad * (kd * dr.abs(Td) + ks * Is) * (0.5 / math.pi)
        if has_res:
            # (detached: the light choice is part of the sampling, not differentiated)
            res = shadows.reservoir_step(
                res, mi.Bool(True), dr.gather(mi.UInt32, sb["gid"], i),
                *dr.detach((contrib, rad * kd * dr.abs(Td), rad * ks * Is, Is * (0.5 / math.pi))),
                dropped=dropped if has_drop else None)
        return acc + contrib, res

    # (no None among a conditional's arguments: an absent res or rad enters as ())
    both = ad or dr.grad_enabled(acc, Td, Ts, kd, ks)
    acc, res = _if(done, (acc, res if has_res else (), rad if has_rad else (),
                          Td, Ts, Ps, R, d, kd, ks, has_spec, i, dropped if has_drop else ()),
                   close, lambda acc, res, *a: (acc, res), label="hintegral_close", both=both)
    return acc, res if has_res else None


@dr.syntax
def _edge_sums_unculled(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method):
    """:func:`_edge_sums` without culling: every lane visits every edge (the loop as it was before
    docs/design.md §4.4's culling; ``edge_topology.CULL_LIGHTS = False``). Same values.

    One symbolic loop over the flat edge buffer (docs/design.md §4.4); a group's value is complete
    at its ``last`` edge. n1, x, N, R are loop state although the loop does not change them: Dr.Jit
    1.5's reverse-mode replay failed on AD values that a loop captures and hands on to nested
    conditionals (docs/design.md §9); ``max_iterations`` is the replay's trip count.
    """
    zero = dr.zeros(mi.Float, dr.width(x))
    i = mi.UInt32(0)                     # edge index
    Td = mi.Float(zero)                  # diffuse edge sum of the current group
    Ts = mi.Float(zero)                  # specular edge sum of the current group
    Ps = mi.Float(zero)                  # azimuth sum of the current group (its winding)
    acc = mi.Color3f(0)                  # the finished groups' analytic values
    # the group's fan-rule flags (diffuse, specular) as UInt32: Bool loop state broke Dr.Jit 1.5's
    # reverse-mode loop recording (its stored trajectories hold masks as bytes)
    small_du = dr.zeros(mi.UInt32, dr.width(x))
    small_su = dr.zeros(mi.UInt32, dr.width(x))
    p = mi.Vector3f(zero)                # the group's reference point relative to x
    pn = mi.Float(zero)                  # its distance
    rho = mi.Float(zero)                 # the group's angular radius (radius / distance)
    while dr.hint(i < edges["count"], label="hintegral_edges", max_iterations=edges["E"],
                  exclude=[edges, sb, tol, method]):
        # a group starts where the previous edge was its group's last
        first = (i == 0) | dr.gather(mi.Bool, edges["last"], dr.select(i > 0, i - 1, 0))
        oa = dr.gather(mi.Vector3f, edges["oa"], i)
        ob = dr.gather(mi.Vector3f, edges["ob"], i)
        nf = dr.gather(mi.Vector3f, edges["normal"], i)
        last = dr.gather(mi.Bool, edges["last"], i)
        # per group, on its first edge: the offset p of its reference point and the fan-rule
        # flags (docs/design.md §10); detached, since they only choose the forms (every
        # derivative flows through oa, ob, n1, N and R)
        p, pn, rho, small_du, small_su = _group_state(
            edges, i, first, shade, p, pn, rho, small_du, small_su,
            *dr.detach((x, N, R, n1, oa)), nf, dr.grad_enabled(oa, ob, n1, N, R))
        pa, pb = p + oa, p + ob
        front = shade & (dr.dot(-pa, nf) > 0)
        d = -nf
        c0 = horizon_center(N, d)
        # lights with rho < RHO_MAX (decided per group) take the small-light forms, the others
        # the plain edge form (one branch per edge)
        td, ts, ps = _if(
            _small_forms(rho, small_su) & front,
            (R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_du != 0, small_su, front),
            lambda *a: _small_light_edge(*a, has_spec, tol, method),
            lambda *a: _plain_edge(*a, has_spec, tol, method),
            label="hintegral_edge_form")
        Td += td
        Ts += ts
        Ps += ps
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        Is = dr.select(has_spec, close_polygon(*_with_winding(Ts, Ps, small_su), R, d), 0)
        contrib = rad * (kd * dr.abs(Td) + ks * Is) * (0.5 / math.pi)
        acc += dr.select(last & front, contrib, 0)
        if dr.hint(res is not None, mode="scalar"):
            # (detached: the light choice is part of the sampling, not differentiated)
            res = shadows.reservoir_step(
                res, last & front, dr.gather(mi.UInt32, sb["gid"], i),
                *dr.detach((contrib, rad * kd * dr.abs(Td), rad * ks * Is, Is * (0.5 / math.pi))))
        Td = dr.select(last, 0, Td)
        Ts = dr.select(last, 0, Ts)
        Ps = dr.select(last, 0, Ps)
        i += 1
    return acc, res
