"""The edge loop's hand-written adjoint in the reverse-mode pass (docs/design.md §9.4):
:func:`_edge_sums_adjoint`, one detached loop (:func:`_adjoint_totals`) that forms the values
the primal loop (:mod:`.edge_loop`) forms and the adjoints of its inputs, by a forward tangent
in n or a reverse pass of each edge alone (:func:`_edge_terms_tangent_n`,
:func:`_edge_terms_reverse`), handed to :mod:`.adjoint` (:func:`.adjoint.add_gradient`).
Uses :mod:`.group`, :mod:`.edge_forms`, :mod:`.arcs`, :mod:`.shadows` and :mod:`.jit`.
"""
import math

import drjit as dr
import mitsuba as mi

from . import adjoint, shadows
from .arcs import close_polygon, closed_sum
from .edge_forms import _edge_form, _no_edge
from .group import _group_entry, _spec_kept
from .jit import _if

def _edge_sums_adjoint(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method, dacc,
                       local_reverse=False):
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
    need = dict(kd=dr.grad_enabled(kd), ks=dr.grad_enabled(ks),
                rad=dr.grad_enabled(edges["radiance"]), n1=dr.grad_enabled(n1),
                oa=dr.grad_enabled(edges["oa"], edges["ob"]), N=dr.grad_enabled(N),
                R=dr.grad_enabled(R), reverse=local_reverse)
    dacc = mi.Color3f(dr.select(shade, dr.detach(dacc), 0))
    det = dr.detach((x, N, R, n1, kd, ks))
    with dr.suspend_grad():
        out = _adjoint_totals(edges, sb, res, *det, shade, has_spec, tol, method, dacc, need)
        acc, res, gkd, gks, grad_rad, gn1, gN, gR, goa, gob = out
        # (the loop's outputs and its per-lane inputs in one kernel: else every later kernel
        # would trace the camera rays and evaluate the BSDF again)
        dr.eval(acc, res, gkd, gks, grad_rad, gn1, gN, gR, goa, gob, det, shade, has_spec)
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


def _group_value_parts(rad, kd, ks, Td, Ts, Ps, R, d, has_spec):
    """(|Td|, I_s, the group's value rad (k_d |Td| + k_s I_s) / (2 pi))."""
    Is = dr.select(has_spec, close_polygon(Ts, Ps, R, d), 0)
    aTd = dr.abs(Td)
    return aTd, Is, rad * (kd * aTd + ks * Is) * (0.5 / math.pi)


@dr.syntax
def _adjoint_totals(edges, sb, res, x, N, R, n1, kd, ks, shade, has_spec, tol, method, dacc, need):
    """The loop of :func:`_edge_sums_adjoint` (detached): the loop of :func:`.edge_loop._edge_sums_culled`
    (same values, same reservoir) with the group totals' adjoint parts and the n-tangent or, with
    ``need["reverse"]``, each edge's local reverse pass."""
    W = dr.width(x)
    rev = need["reverse"]
    grad_rad = dr.zeros(mi.Vector3f, edges["E"]) if need["rad"] else None
    goa = dr.zeros(mi.Vector3f, edges["E"]) if rev and need["oa"] else None
    gob = dr.zeros(mi.Vector3f, edges["E"]) if rev and need["oa"] else None
    check = SIGN_CHECK if rev else None
    wrong = dr.zeros(mi.UInt32, 2) if check is not None else None
    zero = dr.zeros(mi.Float, W)
    i = dr.select(shade, mi.UInt32(0), edges["count"])   # edge index (past the end: no edges)
    Td = mi.Float(zero)                  # diffuse edge sum of the current group
    Ts = mi.Float(zero)                  # specular edge sum of the current group
    Ps = mi.Float(zero)                  # azimuth sum of the current group (its winding)
    Sn = mi.Float(zero)                  # d(Ts)/d(n + 1) of the current group (tangent form)
    acc = mi.Color3f(0)                  # the finished groups' analytic values
    gkd = mi.Color3f(0)                  # d(dacc . acc)/d(k_d) so far
    gks = mi.Color3f(0)                  # d(dacc . acc)/d(k_s) so far
    gn1 = mi.Float(zero)                 # d(dacc . acc)/d(n + 1) so far
    gN = mi.Vector3f(zero) if rev and need["N"] else None   # d(dacc . acc)/dN so far
    gR = mi.Vector3f(zero) if rev and need["R"] else None   # d(dacc . acc)/dR so far
    first_u = dr.full(mi.UInt32, 1, W)   # 1 on a group's first edge
    small_du = dr.zeros(mi.UInt32, W)    # the group's fan-rule flag, diffuse term
    small_su = dr.zeros(mi.UInt32, W)    # the same, specular term
    p = mi.Vector3f(zero)                # the group's reference point relative to x
    pn = mi.Float(zero)                  # its distance
    rho = mi.Float(zero)                 # the group's angular radius (radius / distance)
    nf = mi.Vector3f(zero)               # the group's front normal
    scale = 0.5 / math.pi
    while dr.hint(i < edges["count"], label="hintegral_edges_adjoint",
                  exclude=[edges, sb, tol, method, grad_rad, goa, gob, wrong]):
        oa = dr.gather(mi.Vector3f, edges["oa"], i)
        ob = dr.gather(mi.Vector3f, edges["ob"], i)
        last = dr.gather(mi.Bool, edges["last"], i)
        p, pn, rho, small_du, small_su, nf, jump = _group_entry(
            edges, i, first_u != 0, shade, (p, pn, rho, small_du, small_su, nf),
            x, N, R, n1, oa, False, has_spec)
        go = jump == 0
        pa, pb = p + oa, p + ob
        front = go & shade & (dr.dot(-pa, nf) > 0)
        d = -nf
        hs, dropped = _spec_kept(has_spec, small_su, edges)    # as in _edge_sums_culled
        args = (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_du != 0, small_su != 0, front)
        if dr.hint(rev, mode="scalar"):
            # d(dacc . value)/dTd and /dTs of the group (the sign s: the docstring)
            w = dacc * mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i)) * (ORIENTATION * scale)
            wd = dr.sum(w * kd)
            ws = dr.select(hs, dr.sum(w * ks), 0)
            td, ts, ps, g = _edge_terms_reverse(front, args, hs, tol, method, wd, ws, need)
            if dr.hint(goa is not None, mode="scalar"):
                dr.scatter_add(goa, g[0], i, front)
                dr.scatter_add(gob, g[1], i, front)
            if dr.hint(need["n1"], mode="scalar"):
                gn1 += g[2]
            if dr.hint(gN is not None, mode="scalar"):
                gN += g[3]
            if dr.hint(gR is not None, mode="scalar"):
                gR += g[4]
        else:
            td, ts, ps, dts = _edge_terms_tangent_n(front, args, hs, tol, method)
            Sn += dts
        Td += td
        Ts += ts
        Ps += ps
        if dr.hint(wrong is not None, mode="scalar"):
            _count_signs(wrong, last & front, Td, Ts, Ps, R, d, hs, check["floor"])
        acc, res, gkd, gks, gn1 = _adjoint_close(
            last & front, acc, res, gkd, gks, gn1, Td, Ts, Ps, Sn, R, d, kd, ks, hs, i,
            edges, sb, dacc, grad_rad, dropped, tangent=not rev)
        Td = dr.select(last, 0, Td)
        Ts = dr.select(last, 0, Ts)
        Ps = dr.select(last, 0, Ps)
        Sn = dr.select(last, 0, Sn)
        first_u = dr.select(last | ~go, mi.UInt32(1), mi.UInt32(0))
        i = dr.select(go, i + 1, jump)
    if wrong is not None:
        check["lanes"] = check.get("lanes", 0) + int(wrong[0])
        check["wrong"] = check.get("wrong", 0) + int(wrong[1])
    return acc, res, gkd, gks, grad_rad, gn1, gN, gR, goa, gob


def _count_signs(wrong, done, Td, Ts, Ps, R, d, hs, floor):
    """:data:`SIGN_CHECK`'s counts on the lanes ``done`` (a group closed there): all of them, and
    those with Td > floor or (with a specular term) Ts - winding > floor (the sign opposite to
    the adjoint's s = -1)."""
    bad = (Td > floor) | (hs & (closed_sum(Ts, Ps, R, d) > floor))
    dr.scatter_add(wrong, mi.UInt32(1), 0, done)
    dr.scatter_add(wrong, mi.UInt32(1), 1, done & bad)


def _edge_terms_reverse(front, args, has_spec, tol, method, wd, ws, need):
    """(td, ts, ps, gradients) of one edge, detached: the gradients of wd · td + ws · ts with
    respect to the edge's oa, ob, n + 1, N and R (``args[9]``, ``args[10]``, ``args[5]``,
    ``args[1]``, ``args[0]``; None where ``need`` has none) by a reverse pass of this edge's
    terms alone, on fresh leaves: pa = p + oa and pb = p + ob are formed from them again (p, the
    group's reference point, is detached in the primal loop too)."""
    form = lambda *a: _edge_form(*a, has_spec, tol, method)
    R, N, d, pa, pb, n1, p, pn, rho, oa, ob, sd, ss, fr = args
    with dr.resume_grad():
        oa_l, ob_l = mi.Vector3f(dr.detach(oa)), mi.Vector3f(dr.detach(ob))
        n1_l, N_l, R_l = mi.Float(dr.detach(n1)), mi.Vector3f(dr.detach(N)), mi.Vector3f(dr.detach(R))
        leaves = [(oa_l, need["oa"]), (ob_l, need["oa"]), (n1_l, need["n1"]), (N_l, need["N"]),
                  (R_l, need["R"])]
        for v, on in leaves:
            if on:
                dr.enable_grad(v)
        pa_l, pb_l = p + oa_l, p + ob_l
        td, ts, ps = _if(front, (R_l, N_l, d, pa_l, pb_l, n1_l, p, pn, rho, oa_l, ob_l, sd, ss, fr),
                         form, _no_edge, label="hintegral_edge_front")
        dr.backward_from(wd * td + ws * ts)
        grads = tuple(dr.grad(v) if on else None for v, on in leaves)
    return dr.detach(td), dr.detach(ts), dr.detach(ps), grads


def _edge_terms_tangent_n(front, args, has_spec, tol, method):
    """(td, ts, ps, d(ts)/d(n + 1)) of one edge, detached; the tangent by forward-mode AD of the
    edge forms in n + 1 alone (``args[5]``)."""
    form = lambda *a: _edge_form(*a, has_spec, tol, method)
    with dr.resume_grad():
        n1 = dr.detach(args[5])
        dr.enable_grad(n1)
        td, ts, ps = _if(front, args[:5] + (n1,) + args[6:], form, _no_edge,
                         label="hintegral_edge_front")
        dr.set_grad(n1, 1)
        dr.forward_to(ts)
        dts = dr.grad(ts)
    return dr.detach(td), dr.detach(ts), dr.detach(ps), mi.Float(dts)


def _adjoint_close(done, acc, res, gkd, gks, gn1, Td, Ts, Ps, Sn, R, d, kd, ks, has_spec, i,
                   edges, sb, dacc, grad_rad, dropped=None, tangent=True):
    """:func:`.edge_loop._close_group` of :func:`_adjoint_totals`, with the adjoint's parts of the group
    (its docstring) added on lanes ``done``; n's part from the tangent ``Sn`` only with
    ``tangent`` (the local reverse adds it per edge)."""
    has_res, has_rad = res is not None, grad_rad is not None
    has_drop = dropped is not None

    def close(acc, res, gkd, gks, gn1, Td, Ts, Ps, Sn, R, d, kd, ks, has_spec, i, dacc, dropped):
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        aTd, Is, contrib = _group_value_parts(rad, kd, ks, Td, Ts, Ps, R, d, has_spec)
        if has_res:
            res = shadows.reservoir_step(
                res, mi.Bool(True), dr.gather(mi.UInt32, sb["gid"], i),
                contrib, rad * kd * aTd, rad * ks * Is, Is * (0.5 / math.pi),
                dropped=dropped if has_drop else None)
        w = dacc * rad * (0.5 / math.pi)
        if has_rad:
            dr.scatter_add(grad_rad, mi.Vector3f(dacc * (kd * aTd + ks * Is) * (0.5 / math.pi)), i)
        if tangent:
            # dI_s/dTs = sign(Ts - winding), I_s = |closed_sum| (arcs.close_polygon)
            s = closed_sum(Ts, Ps, R, d)
            gn1 = gn1 + dr.sum(w * ks) * dr.select(has_spec, dr.select(s >= 0, Sn, -Sn), 0)
        return acc + contrib, res, gkd + w * aTd, gks + w * Is, gn1

    # (no None among a conditional's arguments: an absent res enters as ())
    acc, res, gkd, gks, gn1 = _if(
        done, (acc, res if has_res else (), gkd, gks, gn1, Td, Ts, Ps, Sn, R, d, kd, ks, has_spec,
               i, dacc, dropped if has_drop else ()),
        close, lambda acc, res, gkd, gks, gn1, *a: (acc, res, gkd, gks, gn1),
        label="hintegral_close_adjoint", both=False)
    return acc, res if has_res else None, gkd, gks, gn1
