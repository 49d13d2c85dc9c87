"""The edge loop's lane state as named structures: the shading point (:class:`ShadingPoint`), the
light group being summed (:class:`GroupState`), one edge at the lanes (:class:`Edge`), a group's
running sums (:class:`Sums`), what its value reads at its last edge (:class:`GroupEnd`), the
adjoint loop's totals (:class:`Totals`), and what one loop's helpers read that no lane changes
(:class:`LoopConfig`).

Dr.Jit 1.5 carries dataclasses as ``@dr.syntax`` loop state and as the arguments of
``dr.if_stmt`` (flattened in field order), ``dr.select`` and ``dr.detach``; a field that is None
is no variable. A conditional's arguments with derivatives are to be exactly those its branches
read (:func:`.jit._if`, docs/design.md §9): :func:`without` hides the fields that a conditional
does not pass. Uses nothing of the renderer.
"""
import dataclasses
from dataclasses import dataclass


def without(obj, *names):
    """A copy of the dataclass ``obj`` with the fields ``names`` None (no argument of a
    conditional that it is passed to)."""
    return dataclasses.replace(obj, **dict.fromkeys(names))


@dataclass
class ShadingPoint:
    """The lanes' shading points, as the edge loop reads them (loop state although the loop does
    not change them: Dr.Jit 1.5's reverse-mode replay failed on AD values that a loop captures
    and hands on to nested conditionals, docs/design.md §9).

    x: the point; N: the shading normal (mirrored for the back of a two-sided BSDF); R: the
    mirror direction of the view, the specular lobe's axis; n1: n + 1 (the lobe's exponent plus
    one); kd, ks: the diffuse and specular albedos (Color3f); has_spec: the lanes with a specular
    term (None: all, where only the group decisions read it); shade: the lanes that are shaded;
    n: the lobe's exponent, which the shadow estimator reads (:mod:`.shadows`; None in the edge
    loop, which reads n1: n1 - 1 does not round back to n).
    """
    x: object
    N: object
    R: object
    n1: object
    kd: object
    ks: object
    has_spec: object
    shade: object
    n: object = None


@dataclass
class GroupState:
    """The light group being summed, set on its first edge (:func:`.group._group_entry`,
    detached: it only chooses the forms) and kept over its other edges.

    p: the group's reference point relative to x; pn: its distance |p|; rho: the group's angular
    radius (radius / distance); small_du: its fan-rule flag of the diffuse term (UInt32: Bool
    loop state broke Dr.Jit 1.5's reverse-mode loop recording, whose stored trajectories hold
    masks as bytes); small_su: its specular term's form (UInt32: :data:`.group.EDGE`,
    :data:`.group.FAN`, ...); nf: its front normal (None in the loop that gathers it per edge).
    """
    p: object
    pn: object
    rho: object
    small_du: object
    small_su: object
    nf: object = None


@dataclass
class Edge:
    """One edge of the current group at the lanes, what its forms read (:mod:`.edge_forms`).

    R, N: the lobe axis and the shading normal; side: the light's side d = -n_f or, where a form
    needs it, the horizon point c0 of that side (arcs.horizon_center: :func:`.edge_forms._plain_edge`
    and :func:`.edge_forms._small_light_edge` take c0); pa, pb: the edge's ends relative to x;
    n1: n + 1; p, pn, rho: the group's reference point, its distance and angular radius
    (:class:`GroupState`); oa, ob: the edge's ends relative to the reference point; small_d: the
    diffuse term's fan-rule flag (Bool); small_s: the specular term's form; front: the lanes in
    front of the light (and, in the culled loop, not skipping its group).
    """
    R: object
    N: object
    side: object
    pa: object
    pb: object
    n1: object
    p: object
    pn: object
    rho: object
    oa: object
    ob: object
    small_d: object
    small_s: object
    front: object


@dataclass
class Sums:
    """A light group's edge sums so far at the lanes: Td, the diffuse term's sum of T_e; Ts, the
    specular term's; Ps, the specular term's sum of Phi_e (its winding; the R_e for the LOBE
    form, :func:`.group._with_winding`); Sn, d(Ts)/d(n + 1) (the adjoint loop's tangent form;
    None elsewhere)."""
    Td: object
    Ts: object
    Ps: object
    Sn: object = None


@dataclass
class GroupEnd:
    """What a light group's value rad (k_d |Td| + k_s I_s) / (2 pi) reads at its last edge
    (:func:`.edge_loop._close_group`, :func:`.adjoint_loop._adjoint_close`).

    rad: the radiance there (None: gathered where the value is formed); sums: the group's
    :class:`Sums` (Ts, Ps as :func:`.group._with_winding` closes them; Sn: the tangent form's,
    None without it); R: the lobe axis; d: the light's side (arcs.close_polygon's); kd, ks: the
    albedos; has_spec: the lanes that form the group's specular term (:func:`.group._spec_kept`);
    i: the group's last edge; dropped: where the specular cull dropped the specular term (None
    without it).
    """
    rad: object
    sums: Sums
    R: object
    d: object
    kd: object
    ks: object
    has_spec: object
    i: object
    dropped: object = None


@dataclass
class Totals:
    """The adjoint loop's per-lane totals (:func:`.adjoint_loop._adjoint_totals`): acc, the
    finished groups' analytic values; res, the shadow reservoir (None without shadows); gkd, gks,
    gn1: d(dacc . acc)/d(k_d), /d(k_s) and /d(n + 1) so far."""
    acc: object
    res: object
    gkd: object
    gks: object
    gn1: object


@dataclass(frozen=True)
class LoopConfig:
    """What the helpers of one edge loop read that no lane changes (excluded from the loop state):
    edges, the edge buffer (edge_topology.gather); sb, its shadow buffers (None without shadows);
    tol, the kernel's tolerance; method, 'arc' or 'paper'; ad, whether the loop's inputs carry
    derivatives (a differentiated render: the edge buffer read unpacked, the radiance gathered in
    the loop, the group's conditionals evaluated on both branches)."""
    edges: dict
    sb: object
    tol: float
    method: str
    ad: bool = False
