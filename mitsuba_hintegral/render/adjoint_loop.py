"""The edge loop's hand-written adjoint in the reverse-mode pass (docs/design.md §9.4):
:func:`_edge_sums_adjoint`, one detached loop (:func:`_adjoint_totals`) that forms the values
the primal loop (:mod:`.edge_loop`) forms and the adjoints of its inputs, by a forward tangent
in n or a reverse pass of each edge alone (:func:`_edge_terms_tangent_n`,
:func:`_edge_terms_reverse`), handed to :mod:`.adjoint` (:func:`.adjoint.add_gradient`).
Uses :mod:`.group`, :mod:`.edge_forms`, :mod:`.arcs`, :mod:`.shadows`, :mod:`.lanes` and
:mod:`.jit`.
"""
import dataclasses
import math

import drjit as dr
import mitsuba as mi

from . import adjoint, shadows
from .arcs import closed_sum
from .edge_forms import _edge_form, _no_edge
from .group import _group_entry, _spec_kept, group_value_parts
from .jit import _if
from .lanes import Edge, GroupEnd, GroupState, Sums, Totals, without

def _edge_sums_adjoint(cfg, res, sp, dacc, local_reverse=False):
    """:func:`.edge_loop._edge_sums_culled` in the reverse-mode adjoint pass with a hand-written adjoint:
    returns the same (acc, res), detached, and hands :func:`.adjoint.add_gradient` the adjoints
    d(Σ dacc · acc)/dv of the per-lane and per-edge inputs v it depends on (docs/design.md §9.4).

    ``dacc`` (Color3f per lane, detached): the adjoint of ``acc``. A group's value is
    rad (k_d |Td| + k_s I_s) / (2 pi), I_s = |Ts - winding| (arcs.close_polygon), with Td, Ts
    sums of per-edge terms. One detached loop (:func:`_adjoint_totals`) computes the values and
    the reservoir as :func:`.edge_loop._edge_sums_culled` does, and from each group's totals the adjoint's
    parts: dacc · rad |Td| / (2 pi) per lane (for k_d), dacc · rad I_s / (2 pi) (for k_s),
    dacc · (k_d |Td| + k_s I_s) / (2 pi) per edge (for the radiance). The edge-level inputs:

    * ``local_reverse=False`` (passes in which n is the only one with derivatives):
      dacc · rad k_s sign(Ts - winding) dTs/dn / (2 pi), dTs/dn = Σ_e dT_e/dn accumulated by a
      forward-mode tangent of each edge term in n alone;
    * ``local_reverse=True`` (the light geometry, N or R with derivatives, n too where it has
      them): each edge's terms are differentiated by a reverse pass of that edge alone
      (:func:`_edge_terms_reverse`), weighted by d(value)/dTd = s dacc · rad k_d / (2 pi) and
      d(value)/dTs = s dacc · rad k_s / (2 pi), where s = -1 is the sign of Td and of
      Ts - winding on every lane in front of a light: the loops are oriented about the light's
      front normal (edge_topology.light_topology), so both signed sums are the clipped
      (lobe-weighted) solid angle with the orientation's sign, which does not depend on the lane
      (tests/render/test_edge_adjoint.py counts the lanes where it fails). The endpoints'
      gradients are scatter-added per edge, then per vertex into each light's vertex buffer
      (:func:`_vertex_gradient`; the group's reference point is detached, so d/da = d/d(oa)),
      those of n, N and R summed per lane.

    Nothing is recorded per edge and the loop is not replayed (Dr.Jit's reverse-mode loop records
    a trajectory, then replays every edge backwards)."""
    edges, kd, ks, n1, N, R = cfg.edges, sp.kd, sp.ks, sp.n1, sp.N, sp.R
    need = dict(kd=dr.grad_enabled(kd), ks=dr.grad_enabled(ks),
                rad=dr.grad_enabled(edges["radiance"]), n1=dr.grad_enabled(n1),
                oa=dr.grad_enabled(edges["oa"], edges["ob"]), N=dr.grad_enabled(N),
                R=dr.grad_enabled(R), reverse=local_reverse)
    dacc = mi.Color3f(dr.select(sp.shade, dr.detach(dacc), 0))
    det = dr.detach(sp)
    with dr.suspend_grad():
        out = _adjoint_totals(cfg, res, det, dacc, need)
        acc, res, gkd, gks, grad_rad, gn1, gN, gR, goa, gob = out
        # (the loop's outputs and its per-lane inputs in one kernel: else every later kernel
        # would trace the camera rays and evaluate the BSDF again)
        dr.eval(acc, res, gkd, gks, grad_rad, gn1, gN, gR, goa, gob,
                without(det, "has_spec", "shade"), det.shade, det.has_spec)
    if need["n1"]:
        adjoint.add_gradient(n1, gn1)
    if need["kd"]:
        adjoint.add_gradient(kd, gkd)
    if need["ks"]:
        adjoint.add_gradient(ks, gks)
    if need["rad"]:
        adjoint.add_gradient(edges["radiance"], mi.Vector3f(grad_rad))
    if local_reverse and need["N"]:
        adjoint.add_gradient(N, gN)
    if local_reverse and need["R"]:
        adjoint.add_gradient(R, gR)
    if local_reverse and need["oa"]:
        # oa = a - c with c detached (edge_topology.gather), so d/da = d/d(oa): the endpoints'
        # gradients go to the lights' vertex buffers directly (Dr.Jit 1.5 raised "not legal to mix
        # different types of scatter-reductions" on the reverse pass of the buffer's gathers here)
        for j, shape in enumerate(edges["lights"]):
            flat = shape.vertex_positions_buffer()
            if dr.grad_enabled(flat):
                adjoint.add_gradient(flat, _vertex_gradient(edges, j, dr.width(flat), goa, gob))
    return acc, res


def _vertex_gradient(edges, j, size, goa, gob):
    """The flat vertex-buffer gradient (Float, ``size`` entries) of light ``j`` from the edge
    buffer's per-edge endpoint gradients ``goa``, ``gob`` (detached)."""
    g = dr.zeros(mi.Float, size)
    mine = edges["lid"] == j
    for k in range(3):
        dr.scatter_add(g, goa[k], 3 * edges["ia"] + k, mine)
        dr.scatter_add(g, gob[k], 3 * edges["ib"] + k, mine)
    return g


#: The sign of a light group's signed sums Td and Ts - winding on every lane in front of it (the
#: sign the edge terms give a loop oriented about the light's front normal,
#: edge_topology.light_topology); the local-reverse adjoint's d|T|/dT (:func:`_edge_sums_adjoint`)
ORIENTATION = -1.0


#: tests only: a dict to which :func:`_adjoint_totals` (local reverse) adds ``"lanes"``, the
#: number of (lane, group) pairs it closed, and ``"wrong"``, those on which Td or Ts - winding
#: was above ``check["floor"]`` (the sign opposite to the one the adjoint assumes): the premise
#: of :func:`_edge_sums_adjoint`'s local reverse
SIGN_CHECK = None


@dr.syntax
def _adjoint_totals(cfg, res, sp, dacc, need):
    """The loop of :func:`_edge_sums_adjoint` (detached): the loop of :func:`.edge_loop._edge_sums_culled`
    (same values, same reservoir) with the group totals' adjoint parts and the n-tangent or, with
    ``need["reverse"]``, each edge's local reverse pass."""
    edges = cfg.edges
    W = dr.width(sp.x)
    rev = need["reverse"]
    grad_rad = dr.zeros(mi.Vector3f, edges["E"]) if need["rad"] else None
    goa = dr.zeros(mi.Vector3f, edges["E"]) if rev and need["oa"] else None
    gob = dr.zeros(mi.Vector3f, edges["E"]) if rev and need["oa"] else None
    check = SIGN_CHECK if rev else None
    wrong = dr.zeros(mi.UInt32, 2) if check is not None else None
    zero = dr.zeros(mi.Float, W)
    i = dr.select(sp.shade, mi.UInt32(0), edges["count"])   # edge index (past the end: no edges)
    # the current group's sums, with d(Ts)/d(n + 1) (tangent form)
    s = Sums(mi.Float(zero), mi.Float(zero), mi.Float(zero), mi.Float(zero))
    tot = Totals(mi.Color3f(0), res, mi.Color3f(0), mi.Color3f(0), mi.Float(zero))
    gN = mi.Vector3f(zero) if rev and need["N"] else None   # d(dacc . acc)/dN so far
    gR = mi.Vector3f(zero) if rev and need["R"] else None   # d(dacc . acc)/dR so far
    first_u = dr.full(mi.UInt32, 1, W)   # 1 on a group's first edge
    g = GroupState(mi.Vector3f(zero), mi.Float(zero), mi.Float(zero), dr.zeros(mi.UInt32, W),
                   dr.zeros(mi.UInt32, W), mi.Vector3f(zero))
    scale = 0.5 / math.pi
    while dr.hint(i < edges["count"], label="hintegral_edges_adjoint",
                  exclude=[cfg, edges, grad_rad, goa, gob, wrong]):
        oa = dr.gather(mi.Vector3f, edges["oa"], i)
        ob = dr.gather(mi.Vector3f, edges["ob"], i)
        last = dr.gather(mi.Bool, edges["last"], i)
        g, jump = _group_entry(cfg, i, first_u != 0, sp, g, oa)   # (cfg.ad is False)
        go = jump == 0
        pa, pb = g.p + oa, g.p + ob
        front = go & sp.shade & (dr.dot(-pa, g.nf) > 0)
        d = -g.nf
        hs, dropped = _spec_kept(sp.has_spec, g.small_su, edges)    # as in _edge_sums_culled
        e = Edge(sp.R, sp.N, d, pa, pb, sp.n1, g.p, g.pn, g.rho, oa, ob, g.small_du != 0,
                 g.small_su != 0, front)
        if dr.hint(rev, mode="scalar"):
            # d(dacc . value)/dTd and /dTs of the group (the sign s: the docstring)
            w = dacc * mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i)) * (ORIENTATION * scale)
            wd = dr.sum(w * sp.kd)
            ws = dr.select(hs, dr.sum(w * sp.ks), 0)
            td, ts, ps, grads = _edge_terms_reverse(e, hs, cfg, wd, ws, need)
            if dr.hint(goa is not None, mode="scalar"):
                dr.scatter_add(goa, grads[0], i, front)
                dr.scatter_add(gob, grads[1], i, front)
            if dr.hint(need["n1"], mode="scalar"):
                tot = dataclasses.replace(tot, gn1=tot.gn1 + grads[2])
            if dr.hint(gN is not None, mode="scalar"):
                gN += grads[3]
            if dr.hint(gR is not None, mode="scalar"):
                gR += grads[4]
        else:
            td, ts, ps, dts = _edge_terms_tangent_n(e, hs, cfg)
            s = dataclasses.replace(s, Sn=s.Sn + dts)
        s = Sums(s.Td + td, s.Ts + ts, s.Ps + ps, s.Sn)
        # (the local reverse adds n's part per edge: no tangent at the close)
        end = GroupEnd(None, s if not rev else without(s, "Sn"), sp.R, d, sp.kd, sp.ks, hs, i,
                       dropped)
        if dr.hint(wrong is not None, mode="scalar"):
            _count_signs(wrong, last & front, end, check["floor"])
        tot = _adjoint_close(cfg, last & front, tot, end, dacc, grad_rad)
        s = Sums(dr.select(last, 0, s.Td), dr.select(last, 0, s.Ts), dr.select(last, 0, s.Ps),
                 dr.select(last, 0, s.Sn))
        first_u = dr.select(last | ~go, mi.UInt32(1), mi.UInt32(0))
        i = dr.select(go, i + 1, jump)
    if wrong is not None:
        check["lanes"] = check.get("lanes", 0) + int(wrong[0])
        check["wrong"] = check.get("wrong", 0) + int(wrong[1])
    return tot.acc, tot.res, tot.gkd, tot.gks, grad_rad, tot.gn1, gN, gR, goa, gob


def _count_signs(wrong, done, end, floor):
    """:data:`SIGN_CHECK`'s counts on the lanes ``done`` (the group ``end`` closed there): all of
    them, and those with Td > floor or (with a specular term) Ts - winding > floor (the sign
    opposite to the adjoint's s = -1)."""
    s = end.sums
    bad = (s.Td > floor) | (end.has_spec & (closed_sum(s.Ts, s.Ps, end.R, end.d) > floor))
    dr.scatter_add(wrong, mi.UInt32(1), 0, done)
    dr.scatter_add(wrong, mi.UInt32(1), 1, done & bad)


def _edge_terms_reverse(e, has_spec, cfg, wd, ws, need):
    """(td, ts, ps, gradients) of one edge ``e`` (:class:`.lanes.Edge`), detached: the gradients
    of wd · td + ws · ts with respect to the edge's oa, ob, n + 1, N and R (None where ``need``
    has none) by a reverse pass of this edge's terms alone, on fresh leaves: pa = p + oa and
    pb = p + ob are formed from them again (p, the group's reference point, is detached in the
    primal loop too)."""
    form = lambda e: _edge_form(e, has_spec, cfg)
    with dr.resume_grad():
        oa_l, ob_l = mi.Vector3f(dr.detach(e.oa)), mi.Vector3f(dr.detach(e.ob))
        n1_l, N_l = mi.Float(dr.detach(e.n1)), mi.Vector3f(dr.detach(e.N))
        R_l = mi.Vector3f(dr.detach(e.R))
        leaves = [(oa_l, need["oa"]), (ob_l, need["oa"]), (n1_l, need["n1"]), (N_l, need["N"]),
                  (R_l, need["R"])]
        for v, on in leaves:
            if on:
                dr.enable_grad(v)
        pa_l, pb_l = e.p + oa_l, e.p + ob_l
        e_l = dataclasses.replace(e, R=R_l, N=N_l, pa=pa_l, pb=pb_l, n1=n1_l, oa=oa_l, ob=ob_l)
        td, ts, ps = _if(e.front, (e_l,), form, _no_edge, label="hintegral_edge_front")
        dr.backward_from(wd * td + ws * ts)
        grads = tuple(dr.grad(v) if on else None for v, on in leaves)
    return dr.detach(td), dr.detach(ts), dr.detach(ps), grads


def _edge_terms_tangent_n(e, has_spec, cfg):
    """(td, ts, ps, d(ts)/d(n + 1)) of one edge ``e``, detached; the tangent by forward-mode AD of
    the edge forms in n + 1 alone."""
    form = lambda e: _edge_form(e, has_spec, cfg)
    with dr.resume_grad():
        n1 = dr.detach(e.n1)
        dr.enable_grad(n1)
        td, ts, ps = _if(e.front, (dataclasses.replace(e, n1=n1),), form, _no_edge,
                         label="hintegral_edge_front")
        dr.set_grad(n1, 1)
        dr.forward_to(ts)
        dts = dr.grad(ts)
    return dr.detach(td), dr.detach(ts), dr.detach(ps), mi.Float(dts)


def _adjoint_close(cfg, done, tot, end, dacc, grad_rad):
    """:func:`.edge_loop._close_group` of :func:`_adjoint_totals`: the :class:`.lanes.Totals`
    ``tot`` after the group ``end`` closes on lanes ``done``, with the adjoint's parts of the
    group (:func:`_edge_sums_adjoint`'s docstring) added there; n's part from the tangent
    ``end.sums.Sn`` only where it has one (the local reverse adds it per edge). ``grad_rad``:
    the per-edge radiance adjoints (None where the radiance has no derivatives)."""
    edges, sb = cfg.edges, cfg.sb
    has_res, has_rad = tot.res is not None, grad_rad is not None
    tangent = end.sums.Sn is not None

    def close(tot, end, dacc):
        i = end.i
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        aTd, Is, contrib = group_value_parts(rad, end)
        kd, ks, res, gn1 = end.kd, end.ks, tot.res, tot.gn1
        if has_res:
            res = shadows.reservoir_step(
                res, mi.Bool(True), dr.gather(mi.UInt32, sb["gid"], i),
                shadows.Offer(contrib, rad * kd * aTd, rad * ks * Is, Is * (0.5 / math.pi),
                              dropped=end.dropped))
        w = dacc * rad * (0.5 / math.pi)
        if has_rad:
            dr.scatter_add(grad_rad, mi.Vector3f(dacc * (kd * aTd + ks * Is) * (0.5 / math.pi)), i)
        if tangent:
            # dI_s/dTs = sign(Ts - winding), I_s = |closed_sum| (arcs.close_polygon)
            s, Sn = closed_sum(end.sums.Ts, end.sums.Ps, end.R, end.d), end.sums.Sn
            gn1 = gn1 + dr.sum(w * ks) * dr.select(end.has_spec, dr.select(s >= 0, Sn, -Sn), 0)
        return Totals(tot.acc + contrib, res, tot.gkd + w * aTd, tot.gks + w * Is, gn1)

    return _if(done, (tot, end, dacc), close, lambda tot, end, dacc: tot,
               label="hintegral_close_adjoint", both=False)
