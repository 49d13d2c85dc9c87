"""Per light group decisions of the edge loop, taken on a group's first edge from its reads
(:func:`.reads._group_reads`): its reference point, angular radius and which form each term takes
(:func:`_group_start`: the fan rule, the lobe's frame, the specular cull; the form constants
:data:`EDGE`, :data:`FAN`, :data:`LOBE`, :data:`SKIP`, :data:`LOBE_R`), whether the lane skips
it (:func:`_group_entry`), and how its sums close (:func:`_with_winding`, :func:`_spec_kept`).
Uses :mod:`.reads`, :mod:`.group_bounds` (culling and the cull's bounds), :mod:`.small_light`
(the fan rule's test) and :mod:`.jit`.
"""
import contextlib
import dataclasses
import math
import threading

import drjit as dr
import mitsuba as mi

from . import group_bounds, small_light
from .arcs import NO_REST, close_polygon
from .jit import _if
from .lanes import GroupState, without
from .reads import _group_reads

# The specular term's form per light group and lane (the loop's UInt32 ``small_su``): the clipped
# edge form, the fan rule, or the lobe's frame with the R-form (docs/design.md §10.4).
EDGE, FAN, LOBE = 0, 1, 2


# ... or, where the specular cull drops the group's specular term on the lane (its lobe mass is
# provably below the budget: specular_log_bound, specular_log_yardstick, docs/design.md §4.4.3), SKIP:
# no specular edge term
SKIP = 3


# ... or, for a LOBE group whose value is known to be -sum_e R_e (the lobe axis outside the
# group's bounding cap, and cos^(n+1) <= small_light.REST_C on all of the cap: _rest_certain),
# LOBE_R: each edge forms R_e alone, no azimuth spans (docs/design.md §10.4)
LOBE_R = 4


RHO_FRAME = 0.15              # the lobe's frame only for lights with rho below this ...


N_FRAME = 2.0                 # ... and n + 1 above this (n > 1: the R-form's condition, §10.5)


class _Frame(threading.local):
    on = False                # whether the edge loop being traced may use the lobe's frame


_FRAME = _Frame()


@contextlib.contextmanager
def lobe_frame(on):
    """Within it, the edge loops traced use the lobe's frame and the R-form for the specular
    term where it applies (docs/design.md §10.4); :func:`.edge_loop._edge_sums` turns it on for primal
    renders only (not where the edge buffer, n, N or R carry derivatives: as in
    ``geometry.lobe_integral``, the R quadrature made the AD kernels take minutes to compile;
    differentiated renders keep the plain edge form's values and derivatives)."""
    old = _FRAME.on
    _FRAME.on = bool(on)
    try:
        yield
    finally:
        _FRAME.on = old


def _group_start(edges, i, sp, oa, reads, cull=False):
    """(p, |p|, rho, fan rule for the diffuse term, the specular term's form) of the light group
    starting at edge ``i`` at the shading points ``sp`` (:class:`.lanes.ShadingPoint`, detached;
    kd, ks unread): p = c - x from c = center + center_lo (rounded about once, however
    large |x| is), rho = radius / |p|; with ``cull``, also whether the group cannot reach the
    lane (:func:`.group_bounds._culled`; the fan-rule flags, which it would not use, are then not formed).
    ``reads``: the group's data at ``i`` as :func:`.reads._group_reads` gives it (its ``normal``,
    nf, the group's front normal); ``oa``: the offset of edge ``i``'s first end.

    The specular form (UInt32): :data:`FAN` (the fan rule), :data:`LOBE` (the lobe's frame and
    the R-form, docs/design.md §10.4: primal renders only, see :func:`lobe_frame`; where no clip
    horizon cuts the light, rho < RHO_FRAME and n > N_FRAME - 1; :data:`LOBE_R` where, in
    addition, :func:`.group_bounds._rest_certain` holds), else :data:`EDGE` (the clipped edge form); with
    the specular cull (with ``cull``, where ``edges["spec_cull"]``), :data:`SKIP` where :func:`.group_bounds.specular_log_bound` is
    within ``edges["log_budget"]`` = log(0.1 tol) of the yardstick
    (:func:`.group_bounds.specular_log_yardstick`): the loop then forms no specular edge term of the group on
    that lane, and its value 0 is within 0.1 tol k_s L_e min(1, 2 (1 - cos delta)) of the true
    one (docs/design.md §4.4.3). The bound is formed only on the lanes ``sp.has_spec`` (None: all),
    in a conditional: lanes without a specular term never read their form's SKIP (it decides
    nothing else: their n + 1 = 2 keeps them off the LOBE form), so packets of diffuse surfaces
    skip its logarithms."""
    x, N, R, n1, has_spec = sp.x, sp.N, sp.R, sp.n1, sp.has_spec
    g, nf = reads, reads.normal
    spec_cull = cull and edges.get("spec_cull", False)
    p = (g.center - x) + g.center_lo
    pn = dr.norm(p)
    rho = g.radius / pn
    front = sp.shade & (dr.dot(-(p + oa), nf) > 0)
    skip = group_bounds._culled(g, sp.shade, N, p, pn) if cull else mi.Bool(False)
    # (every array the branches read is passed as an argument: Dr.Jit 1.5's reverse-mode AD
    # emitted invalid code for AD values captured by a conditional inside the edge loop)
    small_d, small_s = _if(
        front & ~skip & (rho < small_light.RHO_MAX), (p, pn, rho, n1, i, N, R),
        lambda p, pn, rho, n1, i, N, R: _small_flags(
            N, R, p / pn, rho, g.fan, n1, edges["log_budget"]),
        lambda p, pn, rho, n1, i, N, R: (mi.Bool(False), mi.Bool(False)),
        label="hintegral_small_light")
    form = dr.select(small_s, mi.UInt32(FAN), mi.UInt32(EDGE))
    if _FRAME.on:
        lobe = (front & ~skip & ~small_s & (rho < RHO_FRAME) & (n1 > N_FRAME)
                & (dr.dot(N, p) > (rho * 1.001 + 1e-6) * pn))
        form = dr.select(lobe, mi.UInt32(LOBE), form)
        lobe_r = _if(lobe, (R, n1, p, pn, rho),
                     lambda R, n1, p, pn, rho: group_bounds._rest_certain(R, n1, p, pn, rho),
                     lambda R, n1, p, pn, rho: mi.Bool(False), label="hintegral_lobe_r")
        form = dr.select(lobe_r, mi.UInt32(LOBE_R), form)
    if spec_cull:
        drop = _if(~skip if has_spec is None else has_spec & ~skip, (R, n1, p, pn, rho),
                   lambda R, n1, p, pn, rho: (
                       group_bounds.specular_log_bound(R, n1, p, pn, rho)
                       <= edges["log_budget"] + group_bounds.specular_log_yardstick(rho)),
                   lambda R, n1, p, pn, rho: mi.Bool(False), label="hintegral_spec_cull")
        form = dr.select(drop, mi.UInt32(SKIP), form)
    small_s = form
    if not cull:
        return p, pn, rho, small_d, small_s
    return p, pn, rho, small_d, small_s, skip


def _small_flags(N, R, p_hat, rho, fan, n1, log_budget):
    """Whether the diffuse and the specular term of a light use the fan rule (small_light.py)."""
    small_d, _ = small_light.usable(N, mi.Float(2), p_hat, rho, fan, log_budget)
    small_s, _ = small_light.usable(R, n1, p_hat, rho, fan, log_budget, clip=N)
    return small_d, small_s


def group_value_parts(rad, end):
    """(|Td|, I_s, the group's value rad (k_d |Td| + k_s I_s) / (2 pi)) of the group ``end``
    (:class:`.lanes.GroupEnd`) at the radiance ``rad``: the one formula of a light group's value,
    which the primal loops (:mod:`.edge_loop`) and the adjoint loop (:mod:`.adjoint_loop`) close
    a group with."""
    s = end.sums
    Is = dr.select(end.has_spec, close_polygon(s.Ts, s.Ps, end.R, end.d), 0)
    aTd = dr.abs(s.Td)
    return aTd, Is, rad * (end.kd * aTd + end.ks * Is) * (0.5 / math.pi)


def _is_lobe(ss):
    """Lanes whose group's specular form is LOBE or LOBE_R (the lobe's frame)."""
    return (ss == LOBE) | (ss == LOBE_R)


def _small_forms(rho, ss):
    """Lanes whose group takes :func:`.edge_forms._small_light_edge` (rho < RHO_MAX, or the LOBE specular
    form: its diffuse term is then the clipped edge form, as :func:`.edge_forms._plain_edge`'s), the others
    the plain edge form; so packets of large lights test no LOBE branch (docs/design.md §10.4)."""
    small = rho < small_light.RHO_MAX
    return (small | _is_lobe(ss)) if _FRAME.on else small


def _with_winding(Ts, Ps, ss):
    """(sum of T_e, sum of Phi_e) of a group's specular term at its close, for close_polygon:
    (Ts, Ps) themselves, or for the LOBE form, where Ps sums the R_e (:func:`.edge_forms._lobe_edge`):

    * sum R_e finite (cos^(n+1) <= 1/2 on the whole boundary): the R-form, 2 pi w - sum R_e with
      2 pi w = 2 pi round((Ts + Ps) / 2 pi) (sum T_e + sum R_e = sum Phi_e = 2 pi w up to a
      rounding far below pi), exact whatever the rounding of the spans, and Phi = Ts + Ps;
    * else the L-form, Ts, with Phi = 0: the lobe reaches the light, so (rho < 1/2) the polygon
      cannot contain -A, and close_polygon's winding correction is 0 (docs/design.md §10.4);
    * the LOBE_R form (Ts = 0, Ps = sum R_e; :func:`.group_bounds._rest_certain`: w = 0): -Ps, with Phi = 0.
      (Not the formula above with Ts = 0: sum R_e alone may exceed pi for large n.)
    """
    if not _FRAME.on:
        return Ts, Ps
    lobe_r = ss == LOBE_R
    lobe = (ss == LOBE) | lobe_r
    rest = lobe & (dr.abs(Ps) < 0.5 * NO_REST)
    phi = Ts + Ps
    w = dr.round(phi * (0.5 / math.pi)) * (2 * math.pi)
    return (dr.select(lobe_r, -Ps, dr.select(rest, w - Ps, Ts)),
            dr.select(lobe_r, 0, dr.select(rest, phi, dr.select(lobe, 0, Ps))))


def _spec_kept(has_spec, small_su, edges):
    """(the lanes that form the current group's specular term, the lanes on which the specular
    cull dropped it): ``has_spec`` without the lanes whose group form is :data:`SKIP`, and those
    lanes; ``(has_spec, None)`` (the same variable, so the same kernel) where the edge buffer was
    made with ``edge_topology.CULL_SPECULAR = False``. A dropped group contributes k_d |Td|
    alone: no specular edge term is formed (the conditionals on it skip), its I_s is 0
    (:func:`.edge_loop._close_group`, masked by it), and the shadow reservoir is offered the value with
    I_s = 0, q = 0 and the flag that the group's specular part is not in its analytic value
    (shadows.reservoir_step), so that the shadow estimator leaves the specular integrand out
    for it as well (docs/design.md §4.4.3)."""
    if not edges.get("spec_cull", False):
        return has_spec, None
    dropped = has_spec & (small_su == SKIP)
    return has_spec & ~dropped, dropped


def _group_entry(cfg, i, first, sp, g, oa):
    """(:class:`.lanes.GroupState`, jump) of the group that edge ``i`` belongs to: computed on the
    group's first edge (:func:`_group_start`, with the specular cull where ``edges["spec_cull"]``),
    else the state ``g`` kept (detached); ``jump`` (UInt32) is nonzero on a first edge the lane
    skips, and is then the next group's first edge (``edges["next"]``, read with the group's
    data: :func:`.reads._group_reads`, packed where ``cfg.ad`` is false: the loop's
    :class:`.lanes.LoopConfig`). ``sp``: the shading points
    (:class:`.lanes.ShadingPoint`; ``sp.has_spec``, the lanes with a specular term: the specular
    cull's bound is formed on those only)."""
    edges, ad = cfg.edges, cfg.ad
    one = mi.UInt32(1)

    def enter(g, i, oa, pt):
        r = _group_reads(edges, i, not ad)
        nf = r.normal
        p, pn, rho, sd, ss, skip = _group_start(edges, i, dataclasses.replace(pt, shade=sp.shade),
                                                oa, r, cull=True)
        u = lambda f: dr.select(f, one, 0)
        return p, pn, rho, u(sd), ss, nf, dr.select(skip, r.next, 0)

    with dr.suspend_grad():
        # (see _if: differentiated renders evaluate both branches; the point's x, N, R, n1 enter
        # detached, shade as the closure's)
        pt = without(dr.detach(sp), "kd", "ks", "shade")
        *state, jump = _if(first, (g, i, oa, pt), enter,
                           lambda g, *a: (g.p, g.pn, g.rho, g.small_du, g.small_su, g.nf,
                                          mi.UInt32(0)),
                           label="hintegral_group", both=ad)
    return GroupState(*state), jump


def _group_state(cfg, i, first, sp, g, oa):
    """The :class:`.lanes.GroupState` (without its normal) of the group that edge ``i`` belongs
    to: recomputed on the group's first edge (:func:`_group_start`; ``g.nf``: the normal gathered
    at ``i``), kept otherwise (detached; ``cfg``: the loop's :class:`.lanes.LoopConfig`)."""
    edges, ad = cfg.edges, cfg.ad
    one = mi.UInt32(1)
    with dr.suspend_grad():
        # (see _if: differentiated renders evaluate both branches; the point's x, N, R, n1 enter
        # detached, shade as the closure's)
        pt = without(dr.detach(sp), "kd", "ks", "has_spec", "shade")
        new = _if(first, (without(g, "nf"), i, oa, g.nf, pt),
                  lambda g, i, oa, nf, pt: _flags_as_uint(_group_start(
                      edges, i, dataclasses.replace(pt, shade=sp.shade), oa,
                      _group_reads(edges, i)._replace(normal=nf)), one),
                  lambda g, i, oa, nf, pt: (g.p, g.pn, g.rho, g.small_du, g.small_su),
                  label="hintegral_group", both=ad)
    return GroupState(*new)


def _flags_as_uint(g, one):
    p, pn, rho, sd, ss = g
    return p, pn, rho, dr.select(sd, one, 0), ss
