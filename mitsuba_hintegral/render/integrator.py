r"""
.. _integrator-hintegral:

Analytic polygonal-light integrator (:monosp:`hintegral`)
---------------------------------------------------------

.. pluginparameters::

 * - tol
   - |float|
   - Target relative error of every H-integral, in [1e-8, 1e-2] (Default: 1e-5). Changing it
     does not recompile the kernel.
 * - method
   - |string|
   - ``arc`` (the arc-length kernel, default) or ``paper`` (Tsumagari's adaptive program,
     about 1e-3 where it can reach it).
 * - hide_emitters
   - |bool|
   - Hide directly visible emitters (Default: no, i.e. false).
 * - shadows
   - |string|
   - How occluders are accounted for: ``residual`` (default) subtracts an unbiased Monte Carlo
     estimate of the occluded part of the light from the analytic value; ``ratio`` scales the
     analytic value by an estimated visible fraction (Heitz, Hill & McGuire 2018; consistent,
     biased for few ``shadow_samples``); ``none`` ignores occluders (the paper's model, no
     shadow rays, no noise).
 * - shadow_samples
   - |int|
   - Light samples (shadow rays) per ``sample()`` call for ``residual`` and ``ratio``, an integer
     >= 1 (Default: 1). For ``ratio`` it also sets the bias (more samples, less bias).

Renders, for each camera-ray hit, the Tanaka-Takahashi brightness in closed form (no light
sampling, no noise): for every polygonal light of radiance :math:`L_e`,

.. math::

    L_o = \frac{L_e}{2\pi}\Big[k_d \sum_e L(1, \alpha_e(N), \dots)
          + k_s \sum_e L(n, \alpha_e(R), \dots)\Big],

with the diffuse sum over the light clipped to the surface's hemisphere and the specular sum
over the light clipped to both the surface's hemisphere and the lobe's (axis R, the mirror
direction of the view). This is exactly what Mitsuba's ``path`` integrator (``max_depth=2``)
converges to with the ``ttphong`` BSDF, so the two can be compared pixel by pixel.

Supported: lights ``ttarea`` and stock ``area`` (constant radiance) on ``rectangle`` shapes and
flat-shaded triangle meshes (coplanar faces are merged into boundary loops); any other emitter
(an environment, point or spot light, a textured area light, an area light on a sphere) is an
error at the first render, naming the object. BSDFs ``ttphong`` and stock ``diffuse`` (its
reflectance as :math:`k_d`), and ``twosided`` wrappers of them, are shaded analytically, front
side only like the two BSDFs (both sides under ``twosided``). Surfaces in view with **any other
BSDF** (``roughconductor``, ``conductor``, ``dielectric``, ``plastic``, ``roughplastic``,
``blendbsdf``, ...) are shaded by Monte Carlo direct lighting instead, exactly what ``path`` with
``max_depth=2`` computes there: one emitter sample and one BSDF sample per ``sample()`` call,
combined by the power heuristic (delta lobes by BSDF sampling alone; light reached through glass
is a longer path and not counted; ``shadows`` does not apply: these emitter samples always test
visibility). Those pixels carry Monte Carlo noise like ``path``'s; the
analytic pixels are unchanged, and a scene without such BSDFs renders as before
(``mitsuba_hintegral/render/fallback.py``).

**Shadows.** The analytic value :math:`U = \int g\,d\omega` of the lights ignores occluders.
With ``shadows="residual"`` (the default) the integrator picks one light per sample by its
analytic value (probability :math:`P_j = U_j / U`), draws ``shadow_samples`` directions
:math:`\omega_k` towards it (a mixture of uniform solid-angle sampling of its triangles and the
Phong lobe, density :math:`p`) and traces shadow rays (``scene.ray_intersect_preliminary``; a hit on the sampled light itself does not count):

.. math::

    L_o = U - \frac{1}{P_j K}\sum_k \frac{g(\omega_k)\,(1 - V(\omega_k))}{p(\omega_k)},

unbiased, and exactly :math:`U` (no noise) where every sample sees the light. Any shape with any
BSDF occludes, lights included (a light behind another one is shadowed by it).
``shadows="ratio"`` instead uses :math:`U_j` times the ratio of the shadowed to the whole
:math:`\sum g/p` of the same samples (exact where the light is all visible or all hidden,
biased for small ``shadow_samples``); ``shadows="none"`` is the paper's model, in which every
light is fully visible from every point that faces it (bit-identical to earlier versions).

Lights that subtend little (a bulb across a room, a lamp down a street) are integrated over
their area by a fan rule with a proven error bound where it holds, so that their float32 error
does not grow as they shrink (docs/design.md §10); all others by the edge sum. A light's specular
term is left out where a bound from its bounding sphere proves its lobe mass below 0.1 ``tol``
times min(1, Omega_cap / pi), Omega_cap the solid angle of the sphere's cap (the value dropped is
then at most 0.1 ``tol`` k_s L_e min(1, Omega_cap / pi), docs/design.md §4.4.3;
``edge_topology.CULL_SPECULAR = False`` keeps every term).

**Differentiable** in forward and reverse mode (``mi.render`` + ``dr.backward`` / ``dr.forward``)
with respect to the ttphong ``exponent``, ``diffuse_reflectance`` and ``specular_reflectance``, the
stock ``diffuse`` reflectance, the ``ttarea`` / ``area`` radiance and the light geometry (a mesh's
``vertex_positions``, a rectangle's ``to_world``), with the H-integrals' exact partials.
Visibility discontinuities are not differentiated, as in Mitsuba's non-projective integrators:
a silhouette moving across the image (a light or an object edge in view) contributes nothing to
the gradient.
On the Monte Carlo (non-analytic BSDF) lanes the derivatives are whatever Mitsuba's BSDF and
emitter plugins give through their ``sample``/``eval`` (nothing detached, sampled directions not
reparameterised); they are not validated against finite differences.

**Frozen functions.** A render, and a render with its backward pass, can be recorded by
``dr.freeze`` and replayed: the integrator reads the scene on the host (which lights, their
boundary loops, which BSDFs are analytic) only outside a frozen function and keeps it; inside
one, everything is gathered on the device from the scene's current buffers, so a replay after
``params.update()`` renders the new materials, radiance and light positions. Two rules: render
the scene once outside the frozen function first (else a ``SceneError`` says so), and pass the
integrator to the frozen function as an argument (or use the scene's own integrator), so that
``dr.freeze`` sees its arrays. A replay keeps the recording's light topology (which faces merge
into which polygon), exact for any affine motion of a light; after changing a light's faces,
render once outside the frozen function again. A ``seed`` that changes between calls should be
an ``mi.UInt32`` (a Python int re-records). docs/design.md §9.7.

.. tabs::

    .. code-tab:: xml

        <integrator type="hintegral">
            <float name="tol" value="1e-5"/>
            <string name="shadows" value="residual"/>
            <integer name="shadow_samples" value="1"/>
        </integrator>

    .. code-tab:: python

        'integrator': {'type': 'hintegral', 'tol': 1e-5,
                       'shadows': 'residual', 'shadow_samples': 1}
"""
import contextlib
import math
import threading
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from ..errors import ParameterError, SceneError
from ..kernel import gauss
from ..kernel._jit import shared_opaques
from ..kernel.arc import level
from . import adjoint, edge_topology, fallback, shadows, small_light
from .jit import _if, _packets, _rgb, _spectrum
from .arcs import (NO_REST, clipped_edge_terms, close_polygon, closed_sum, edge_lambert, edge_term,
                       horizon_center)
from .scene_support import light_shapes

METHODS = ("arc", "paper")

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
# the specular cull's float32 allowance on cos(psi_min) (specular_log_bound): well above the
# rounding of the dot and cross products that form it (a few ulp of 1)
COS_MARGIN = 2e-6
# _rest_certain's allowance on cos(theta_c) against cos(delta) (the same roundings, with room)
CAP_MARGIN = 1e-5


class _Frame(threading.local):
    on = False                # whether the edge loop being traced may use the lobe's frame


_FRAME = _Frame()


@contextlib.contextmanager
def lobe_frame(on):
    """Within it, the edge loops traced use the lobe's frame and the R-form for the specular
    term where it applies (docs/design.md §10.4); :func:`_edge_sums` turns it on for primal
    renders only (not where the edge buffer, n, N or R carry derivatives: as in
    ``geometry.lobe_integral``, the R quadrature made the AD kernels take minutes to compile;
    differentiated renders keep the plain edge form's values and derivatives)."""
    old = _FRAME.on
    _FRAME.on = bool(on)
    try:
        yield
    finally:
        _FRAME.on = old


def _edge_reads(edges, i, packed):
    """(oa, ob, last) of edge ``i``: two packet gathers of ``edges["edge_pack"]`` where ``packed``
    (primal renders: the pack is detached), else three gathers of the differentiable arrays."""
    if not packed:
        return (dr.gather(mi.Vector3f, edges["oa"], i), dr.gather(mi.Vector3f, edges["ob"], i),
                dr.gather(mi.Bool, edges["last"], i))
    u, v = _packets(edges["edge_pack"], i, edge_topology.EDGE_ROW)
    return mi.Vector3f(u[0], u[1], u[2]), mi.Vector3f(v[0], v[1], v[2]), u[3] != 0


class GroupReads(NamedTuple):
    """A light group's data read at its first edge (:func:`_group_reads`)."""
    center: object
    center_lo: object
    radius: object
    fan: object
    normal: object
    next: object                          # the next group's first edge
    last_oa: object                       # oa of the group's last edge (the culling test's)


def _group_reads(edges, i, packed=False):
    """The :class:`GroupReads` at edge ``i`` (detached): four packet gathers of
    ``edges["group_pack"]`` where ``packed``, else one gather per array (the same values)."""
    if not packed:
        nxt = dr.gather(mi.UInt32, edges["next"], i)
        return GroupReads(dr.gather(mi.Vector3f, edges["center"], i),
                dr.gather(mi.Vector3f, edges["center_lo"], i),
                dr.gather(mi.Float, edges["radius"], i), dr.gather(mi.Float, edges["fan"], i),
                dr.gather(mi.Vector3f, edges["normal"], i), nxt,
                dr.gather(mi.Vector3f, edges["oa_detached"], nxt - 1))
    r = _packets(edges["group_pack"], i, edge_topology.GROUP_ROW)
    v = lambda a: mi.Vector3f(a[0], a[1], a[2])
    return GroupReads(v(r[0]), v(r[1]), r[0][3], r[1][3], v(r[2]),
                      dr.reinterpret_array(mi.UInt32, r[2][3]), v(r[3]))


def _group_start(edges, i, x, shade, N, R, n1, oa, nf, cull=False, spec_cull=False, has_spec=None,
                 reads=None):
    """(p, |p|, rho, fan rule for the diffuse term, the specular term's form) of the light group
    starting at edge ``i``: p = c - x from c = center + center_lo (rounded about once, however
    large |x| is), rho = radius / |p|; with ``cull``, also whether the group cannot reach the
    lane (:func:`_culled`; the fan-rule flags, which it would not use, are then not formed).
    ``reads``: the group's data at ``i`` as :func:`_group_reads` gives it (None: read here).

    The specular form (UInt32): :data:`FAN` (the fan rule), :data:`LOBE` (the lobe's frame and
    the R-form, docs/design.md §10.4: primal renders only, see :func:`lobe_frame`; where no clip
    horizon cuts the light, rho < RHO_FRAME and n > N_FRAME - 1; :data:`LOBE_R` where, in
    addition, :func:`_rest_certain` holds), else :data:`EDGE` (the clipped edge form); with
    ``spec_cull``, :data:`SKIP` where :func:`specular_log_bound` is
    within ``edges["log_budget"]`` = log(0.1 tol) of the yardstick
    (:func:`specular_log_yardstick`): the loop then forms no specular edge term of the group on
    that lane, and its value 0 is within 0.1 tol k_s L_e min(1, 2 (1 - cos delta)) of the true
    one (docs/design.md §4.4.3). The bound is formed only on the lanes ``has_spec`` (None: all),
    in a conditional: lanes without a specular term never read their form's SKIP (it decides
    nothing else: their n + 1 = 2 keeps them off the LOBE form), so packets of diffuse surfaces
    skip its logarithms."""
    g = _group_reads(edges, i) if reads is None else reads
    p = (g.center - x) + g.center_lo
    pn = dr.norm(p)
    rho = g.radius / pn
    front = shade & (dr.dot(-(p + oa), nf) > 0)
    skip = _culled(edges, i, shade, N, p, pn, nf, g) if cull else mi.Bool(False)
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
                     lambda R, n1, p, pn, rho: _rest_certain(R, n1, p, pn, rho),
                     lambda R, n1, p, pn, rho: mi.Bool(False), label="hintegral_lobe_r")
        form = dr.select(lobe_r, mi.UInt32(LOBE_R), form)
    if spec_cull:
        drop = _if(~skip if has_spec is None else has_spec & ~skip, (R, n1, p, pn, rho),
                   lambda R, n1, p, pn, rho: (specular_log_bound(R, n1, p, pn, rho)
                                              <= edges["log_budget"] + specular_log_yardstick(rho)),
                   lambda R, n1, p, pn, rho: mi.Bool(False), label="hintegral_spec_cull")
        form = dr.select(drop, mi.UInt32(SKIP), form)
    small_s = form
    if not cull:
        return p, pn, rho, small_d, small_s
    return p, pn, rho, small_d, small_s, skip


def _rest_certain(R, n1, p, pn, rho):
    """Where a light group's specular value is certainly the R-form with winding 0, -sum_e R_e
    (the ``LOBE_R`` form; docs/design.md §10.4): from its bounding sphere (p, rho = r / |p| < 1,
    every point of the light within delta = asin(rho) of p^), the lobe axis R lies outside the
    cap and its antipode too, delta < theta_c < pi - delta (theta_c = angle(R, p^), tested on
    the cosines with :data:`CAP_MARGIN`), so neither lies inside the polygon and its azimuth
    spans about R sum to 0; and cos^(n+1) <= small_light.REST_C on the whole cap, from
    cos(psi_min) = cos(theta_c - delta) + :data:`COS_MARGIN` (as :func:`specular_log_bound`),
    so that every edge has c_e <= REST_C, where :func:`small_light.edge_rest` would take R_e
    (the same values: only the spans that would give w = 0 and T_e are not formed)."""
    _, c_d, c_t, c_psi = _cap_cosines(R, p, pn, rho)
    outside = (c_t < c_d - CAP_MARGIN) & (c_t > CAP_MARGIN - c_d)
    low = (c_psi <= 0) | (n1 * dr.log(dr.maximum(c_psi, 1e-30)) <= math.log(small_light.REST_C))
    return outside & (rho < 1) & low


def _cap_cosines(R, p, pn, rho):
    """(sin delta, cos delta, cos theta_c, cos psi_min + COS_MARGIN) of a light group's bounding
    cap about the axis R (:func:`specular_log_bound`, :func:`_rest_certain`): delta = asin(rho)
    its angular radius, theta_c = angle(R, p^), psi_min = max(0, theta_c - delta) the least angle
    from R to the cap, its cosine cos theta_c cos delta + sin theta_c sin delta (1 where
    theta_c <= delta) plus the float32 allowance, at most 1."""
    s_d = dr.minimum(rho, 1)                                   # sin delta
    c_d = dr.sqrt(dr.maximum(1 - s_d * s_d, 0))                # cos delta
    inv = 1 / dr.select(pn > 0, pn, 1)
    c_t = dr.dot(R, p) * inv                                   # cos theta_c
    s_t = dr.norm(dr.cross(R, p)) * inv                        # sin theta_c
    c_psi = dr.select(c_t >= c_d, 1, c_t * c_d + s_t * s_d)
    return s_d, c_d, c_t, dr.minimum(c_psi + COS_MARGIN, 1)


def specular_log_bound(R, n1, p, pn, rho):
    """log of an upper bound on the normalised lobe mass of a light group at a lane,

        q = (n + 1)/(2 pi) int_{P, N.w >= 0, R.w >= 0} (R.w)^n dw   (= I_s / (2 pi)),

    the very quantity whose k_s L_e q the group's specular term adds (:func:`_group_value_parts`:
    rad k_s I_s / (2 pi)); q <= 1 (the whole normalised lobe). From the group's bounding sphere
    (centre c, p = c - x, |p| = d, radius r, rho = r / d): for d > r every direction w to the light
    is within delta = asin(rho) of p^ = p / d, so by the triangle inequality on the sphere
    angle(R, w) >= psi_min = max(0, theta_c - delta), theta_c = angle(R, p^), and the light's
    solid angle is at most the cap's, 2 pi (1 - cos delta) (a plane region seen from one side
    projects one-to-one into the cap). Hence

        q <= (n + 1)/(2 pi) max(cos psi_min, 0)^n 2 pi (1 - cos delta)
           = (n + 1) max(cos psi_min, 0)^n (1 - cos delta)        (docs/design.md §4.4.3),

    and 0 where psi_min >= pi/2 (the lobe's own horizon). Formed in log space (no underflow for
    large n): log(n + 1) + n log(cos psi_min + COS_MARGIN) + 2 log(rho) - log(1 + cos delta), with
    cos psi_min = cos theta_c cos delta + sin theta_c sin delta (1 where theta_c <= delta) and
    1 - cos delta = rho^2 / (1 + cos delta) (no cancellation for small rho); ``COS_MARGIN`` covers
    the float32 rounding of cos psi_min. +inf (no bound) where d <= r. ``n1`` = n + 1."""
    inside = rho < 1
    s_d, c_d, _, c_psi = _cap_cosines(R, p, pn, rho)
    log_lobe = dr.select(c_psi > 0, (n1 - 1) * dr.log(dr.maximum(c_psi, 1e-30)), -math.inf)
    log_cap = 2 * dr.log(s_d) - dr.log(1 + c_d)                # log(1 - cos delta)
    return dr.select(inside, dr.log(n1) + log_lobe + log_cap, math.inf)


def specular_log_yardstick(rho):
    """log of the specular cull's yardstick Y = min(1, 2 (1 - cos delta)), delta = asin(rho): the
    group is dropped where q <= 0.1 tol Y (:func:`specular_log_bound`), so that the value dropped,
    k_s L_e q, is at most 0.1 tol k_s L_e (the largest a normalised lobe can give) and at most
    0.1 tol k_s L_e Omega_cap / pi, a tenth of tol of what the light would give a cosine lobe of
    albedo k_s if it filled its bounding cap (Omega_cap = 2 pi (1 - cos delta)): relative to the
    light's size, so that a small bright light (L_e large, Omega small) keeps its highlight
    (docs/design.md §4.4.3). 0 (Y = 1) where rho >= 1."""
    s_d = dr.minimum(rho, 1)
    c_d = dr.sqrt(dr.maximum(1 - s_d * s_d, 0))
    return dr.minimum(0, math.log(2) + 2 * dr.log(s_d) - dr.log(1 + c_d))


def _culled(edges, i, shade, N, p, pn, nf, reads=None):
    """Lanes that the light group starting at edge ``i`` cannot reach, where the edge loop's value
    of the group is exactly 0 (docs/design.md §4.4.1):

    * the shading point is not in front of the light's plane (a one-sided light seen from
      behind): the loop's own test on the group's last edge, ``front`` (the group's value is
      masked by it there), repeated here bit for bit;
    * the light lies entirely below the surface's horizon: its bounding sphere (centre p,
      radius r) below N's plane with a margin, N.p < -(1.001 r + 1e-5 (|p| + r)), that exceeds
      the float32 rounding of every corner's N.(p + o) (a few ulp of |p| + r), so every corner is
      below N's horizon in the loop's own arithmetic as well: every diffuse and specular edge term
      (clipped to N) is then 0, and so are the fan rule's diffuse nodes.
    """
    g = _group_reads(edges, i) if reads is None else reads
    last_oa, r = g.last_oa, g.radius
    facing = shade & (dr.dot(-(p + last_oa), nf) > 0)
    below = dr.dot(N, p) < -(r * 1.001 + 1e-5 * (pn + r))
    return ~facing | below


def _small_flags(N, R, p_hat, rho, fan, n1, log_budget):
    """Whether the diffuse and the specular term of a light use the fan rule (small_light.py)."""
    small_d, _ = small_light.usable(N, mi.Float(2), p_hat, rho, fan, log_budget)
    small_s, _ = small_light.usable(R, n1, p_hat, rho, fan, log_budget, clip=N)
    return small_d, small_s


def _plain_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                tol, method):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge by the edge form, clipped to N."""
    td = clipped_edge_terms(N, N, c0, pa, pb, None, tol, front, lambert=True)
    # specular term only where a lane needs it (packets of diffuse-only or back-facing lanes
    # skip it)
    ts, ps = _if(
        front & has_spec, (R, N, c0, pa, pb, n1),
        lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
            R, N, c0, pa, pb, n1, tol, True, method=method),
        lambda R, N, c0, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular")
    return td, ts, ps


def _lobe_edge(R, n1, p, oa, ob, tol, method, ss):
    """(T_e, R_e) of the specular term of one edge in the lobe's frame (:func:`small_light.edge_rest`):
    the LOBE form's loop sums these in place of (T_e, Phi_e), :func:`_with_winding` closes them;
    for the LOBE_R form (0, R_e) by :func:`small_light.edge_rest_only`."""
    Axp = small_light.cross_accurate(R, p)
    return _if(ss == LOBE_R, (R, Axp, n1, p, oa, ob),
               lambda R, Axp, n1, p, oa, ob: (mi.Float(0),
                                              small_light.edge_rest_only(R, Axp, p, oa, ob, n1)),
               lambda R, Axp, n1, p, oa, ob: small_light.edge_rest(R, Axp, p, oa, ob, n1, tol,
                                                                   method),
               label="hintegral_specular_lobe_r")


def _is_lobe(ss):
    """Lanes whose group's specular form is LOBE or LOBE_R (the lobe's frame)."""
    return (ss == LOBE) | (ss == LOBE_R)


def _or_lobe(ss, R, n1, p, oa, ob, tol, method, other, args):
    """:func:`_lobe_edge` where the group's specular form ``ss`` is LOBE, else ``other(*args)``;
    outside :func:`lobe_frame` just ``other(*args)`` (nothing of the lobe's frame traced)."""
    if not _FRAME.on:
        return other(*args)
    return _if(_is_lobe(ss), (R, n1, p, oa, ob, ss) + tuple(args),
               lambda R, n1, p, oa, ob, ss, *a: _lobe_edge(R, n1, p, oa, ob, tol, method, ss),
               lambda R, n1, p, oa, ob, ss, *a: other(*a), label="hintegral_specular_lobe")


def _small_forms(rho, ss):
    """Lanes whose group takes :func:`_small_light_edge` (rho < RHO_MAX, or the LOBE specular
    form: its diffuse term is then the clipped edge form, as :func:`_plain_edge`'s), the others
    the plain edge form; so packets of large lights test no LOBE branch (docs/design.md §10.4)."""
    small = rho < small_light.RHO_MAX
    return (small | _is_lobe(ss)) if _FRAME.on else small


def _with_winding(Ts, Ps, ss):
    """(sum of T_e, sum of Phi_e) of a group's specular term at its close, for close_polygon:
    (Ts, Ps) themselves, or for the LOBE form, where Ps sums the R_e (:func:`_lobe_edge`):

    * sum R_e finite (cos^(n+1) <= 1/2 on the whole boundary): the R-form, 2 pi w - sum R_e with
      2 pi w = 2 pi round((Ts + Ps) / 2 pi) (sum T_e + sum R_e = sum Phi_e = 2 pi w up to a
      rounding far below pi), exact whatever the rounding of the spans, and Phi = Ts + Ps;
    * else the L-form, Ts, with Phi = 0: the lobe reaches the light, so (rho < 1/2) the polygon
      cannot contain -A, and close_polygon's winding correction is 0 (docs/design.md §10.4);
    * the LOBE_R form (Ts = 0, Ps = sum R_e; :func:`_rest_certain`: w = 0): -Ps, with Phi = 0.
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


def _small_light_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                      tol, method):
    """The same for a light with rho < RHO_MAX or the LOBE specular form: the fan rule where its
    bound holds (flags from the group's first edge), else the telescoped n = 1 sum or the clipped
    edge form; the specular term by the group's form (:func:`_specular`)."""
    p_hat = p / pn
    wa, wb = oa / pn, ob / pn
    td = _if(
        small_d, (N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front),
        lambda N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front: 2 * small_light.triangle(
            N, mi.Float(2), p_hat, dr.cross(N, p_hat), wa, wb, diffuse=True),
        lambda N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front: _diffuse_edge(
            N, c0, pa, pb, p, pn, rho, oa, ob, tol, front),
        label="hintegral_diffuse")
    ts, ps = _if(
        front & has_spec, (R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s: _specular(
            R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s, tol, method),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_small")
    return td, ts, ps


def _diffuse_edge(N, c0, pa, pb, p, pn, rho, oa, ob, tol, front):
    """T_e of the diffuse (n = 1) term by the edge form: for a small light wholly above the
    horizon with its cancelling part summed exactly (small_light.lambert_telescoped), else
    clipped to the horizon."""
    tele = front & (rho < small_light.RHO_MAX) & (dr.dot(N, p) > (rho * 1.001 + 1e-6) * pn)
    return _if(
        tele, (N, c0, pa, pb, p, oa, ob, front),
        lambda N, c0, pa, pb, p, oa, ob, front: small_light.lambert_telescoped(N, p, oa, ob),
        lambda N, c0, pa, pb, p, oa, ob, front: clipped_edge_terms(
            N, N, c0, pa, pb, None, tol, front, lambert=True),
        label="hintegral_diffuse_form")


def _specular(R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s, tol, method):
    """(T_e, Phi_e) of the specular term of one edge by the group's form ``small_s``: fan rule,
    the lobe's frame ((T_e, R_e): :func:`_lobe_edge`) or clipped edge form."""
    return _if(
        small_s == FAN, (R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, ss: (
            n1 * small_light.triangle(R, n1, p / pn, small_light.cross_accurate(R, p) / pn, wa, wb),
            mi.Float(0)),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, ss: _or_lobe(
            ss, R, n1, p, oa, ob, tol, method,
            lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
                R, N, c0, pa, pb, n1, tol, True, method=method), (R, N, c0, pa, pb, n1)),
        label="hintegral_specular_form")


def _edge_form(R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec, tol,
               method):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge, by the small-light forms for
    rho < RHO_MAX or the LOBE form (:func:`_small_forms`), else by the plain edge form (one
    branch per edge); c0, the horizon point of
    the light's side ``d`` (arcs.horizon_center), is formed only where a form needs it."""
    return _if(
        _small_forms(rho, small_s),
        (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front),
        lambda R, N, d, *a: _small_light_edge(R, N, horizon_center(N, d), *a, has_spec, tol, method),
        lambda *a: _split_edge(*a, has_spec, tol, method),
        label="hintegral_edge_form")


def _split_edge(R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec, tol,
                method):
    """The plain edge form, with the common case of an edge wholly above N's horizon (both ends,
    N.pa >= 0 and N.pb >= 0, the clipped form's own test) apart: nothing to clip there, so the
    terms are the unclipped ones (the clipped form's body plus a horizon term that is exactly 0),
    the same numbers without the horizon arc's and the cut point's work."""
    above = (dr.dot(N, pa) >= 0) & (dr.dot(N, pb) >= 0)
    return _if(
        above, (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front),
        lambda R, N, d, pa, pb, n1, p, pn, rho, oa, ob, sd, ss, front: _above_edge(
            R, N, pa, pb, n1, front, has_spec, tol, method),
        lambda R, N, d, *a: _plain_edge(R, N, horizon_center(N, d), *a, has_spec, tol, method),
        label="hintegral_edge_above")


def _above_edge(R, N, pa, pb, n1, front, has_spec, tol, method):
    """:func:`_plain_edge` for an edge wholly above N's horizon."""
    td = edge_lambert(N, pa, pb)
    ts, ps = _if(
        front & has_spec, (R, pa, pb, n1),
        lambda R, pa, pb, n1: edge_term(R, pa, pb, n1, tol, True, method),
        lambda R, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_above")
    return td, ts, ps


def _spec_kept(has_spec, small_su, edges):
    """(the lanes that form the current group's specular term, the lanes on which the specular
    cull dropped it): ``has_spec`` without the lanes whose group form is :data:`SKIP`, and those
    lanes; ``(has_spec, None)`` (the same variable, so the same kernel) where the edge buffer was
    made with ``edge_topology.CULL_SPECULAR = False``. A dropped group contributes k_d |Td|
    alone: no specular edge term is formed (the conditionals on it skip), its I_s is 0
    (:func:`_close_group`, masked by it), and the shadow reservoir is offered the value with
    I_s = 0, q = 0 and the flag that the group's specular part is not in its analytic value
    (shadows.reservoir_step), so that the shadow estimator leaves the specular integrand out
    for it as well (docs/design.md §4.4.3)."""
    if not edges.get("spec_cull", False):
        return has_spec, None
    dropped = has_spec & (small_su == SKIP)
    return has_spec & ~dropped, dropped


def _no_edge(*args):
    """The edge terms of a lane behind the light or culled: 0 (what the masked forms give)."""
    return mi.Float(0), mi.Float(0), mi.Float(0)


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
            return _edge_sums_adjoint(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol,
                                      method, dacc, local_reverse=geometry)
    fn = _edge_sums_culled if edges.get("cull", False) else _edge_sums_unculled
    with lobe_frame(not dr.grad_enabled(edges["oa"], edges["ob"], n1, N, R)):
        return fn(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method)


def _edge_sums_adjoint(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method, dacc,
                       local_reverse=False):
    """:func:`_edge_sums_culled` in the reverse-mode adjoint pass with a hand-written adjoint:
    returns the same (acc, res), detached, and hands :func:`.adjoint.add_gradient` the adjoints
    d(Σ dacc · acc)/dv of the per-lane and per-edge inputs v it depends on (docs/design.md §9.4).

    ``dacc`` (Color3f per lane, detached): the adjoint of ``acc``. A group's value is
    rad (k_d |Td| + k_s I_s) / (2 pi), I_s = |Ts - winding| (arcs.close_polygon), with Td, Ts
    sums of per-edge terms. One detached loop (:func:`_adjoint_totals`) computes the values and
    the reservoir as :func:`_edge_sums_culled` does, and from each group's totals the adjoint's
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
    """The loop of :func:`_edge_sums_adjoint` (detached): the loop of :func:`_edge_sums_culled`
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
    """:func:`_close_group` of :func:`_adjoint_totals`, with the adjoint's parts of the group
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


@dr.syntax
def _edge_sums_culled(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method):
    """:func:`_edge_sums` by one symbolic loop over the flat edge buffer (docs/design.md §4.4); a
    group's value is complete at its ``last`` edge. n1, x, N, R are loop state although the loop
    does not change them: Dr.Jit 1.5's reverse-mode replay failed on AD values that a loop
    captures and hands on to nested conditionals (docs/design.md §9); ``max_iterations`` is the
    replay's trip count (an upper bound: lanes that skip groups take fewer).

    Culling (docs/design.md §4.4.1): a lane tests each group on its first edge and, where the
    group cannot reach it (:func:`_culled`: its value there is exactly 0), jumps to the next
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
    specular cull dropped the group's specular term (None without it; :func:`_spec_kept`)."""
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


def _group_entry(edges, i, first, shade, state, x, N, R, n1, oa, ad, has_spec):
    """(p, |p|, rho, diffuse flag, specular flag, normal, jump) of the group that edge ``i``
    belongs to: computed on the group's first edge (:func:`_group_start`, with the specular cull
    where ``edges["spec_cull"]``), else ``state`` kept (detached); ``jump`` (UInt32) is nonzero
    on a first edge the lane skips, and is then the next group's first edge (``edges["next"]``,
    read with the group's data: :func:`_group_reads`, packed where ``ad`` is false). ``has_spec``: the lanes with a specular term (the specular
    cull's bound is formed on those only)."""
    one = mi.UInt32(1)
    spec_cull = edges.get("spec_cull", False)

    def enter(p, pn, rho, sd, ss, nf, i, oa, x, N, R, n1, has_spec):
        g = _group_reads(edges, i, not ad)
        nf = g.normal
        p, pn, rho, sd, ss, skip = _group_start(edges, i, x, shade, N, R, n1, oa, nf, cull=True,
                                                spec_cull=spec_cull, has_spec=has_spec, reads=g)
        u = lambda f: dr.select(f, one, 0)
        return p, pn, rho, u(sd), ss, nf, dr.select(skip, g.next, 0)

    with dr.suspend_grad():
        # (see _if: differentiated renders evaluate both branches)
        return _if(first, tuple(state) + (i, oa, x, N, R, n1, has_spec), enter,
                   lambda p, pn, rho, sd, ss, nf, *a: (p, pn, rho, sd, ss, nf, mi.UInt32(0)),
                   label="hintegral_group", both=ad)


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


def _group_state(edges, i, first, shade, p, pn, rho, small_du, small_su, x, N, R, n1, oa, nf, ad):
    """(p, |p|, rho, diffuse flag, specular flag) of the group that edge ``i`` belongs to:
    recomputed on the group's first edge (:func:`_group_start`), kept otherwise (detached)."""
    one = mi.UInt32(1)
    with dr.suspend_grad():
        # (see _if: differentiated renders evaluate both branches)
        new = _if(first, (p, pn, rho, small_du, small_su, i, oa, nf, x, N, R, n1),
                  lambda p, pn, rho, sd, ss, i, oa, nf, x, N, R, n1: _flags_as_uint(
                      _group_start(edges, i, x, shade, N, R, n1, oa, nf), one),
                  lambda p, pn, rho, sd, ss, i, oa, nf, x, N, R, n1: (p, pn, rho, sd, ss),
                  label="hintegral_group", both=ad)
    return new


def _flags_as_uint(g, one):
    p, pn, rho, sd, ss = g
    return p, pn, rho, dr.select(sd, one, 0), ss


def define():
    """Build the ``hintegral`` class for the active variant."""

    class HIntegralIntegrator(mi.SamplingIntegrator):
        __doc__ = __doc__

        def __init__(self, props):
            super().__init__(props)
            self.tol = float(props.get("tol", 1e-5))
            try:
                level(self.tol)
            except ValueError as e:
                raise ParameterError(f"hintegral: {e}") from None
            self.method = str(props.get("method", "arc"))
            if self.method not in METHODS:
                raise ParameterError(f"hintegral: method must be one of {', '.join(METHODS)}, got {self.method!r}")
            self.hide_emitters = bool(props.get("hide_emitters", False))
            self.shadows, self.shadow_samples = shadows.check_params(
                props.get("shadows", "residual"), props.get("shadow_samples", 1))
            # the kernel's node tables, made here (never inside a frozen function) and held so
            # that dr.freeze, which traverses the integrator, sees them as inputs
            self._kernel_tables = (gauss.pairs(mi.Float), gauss.tables(mi.Float), gauss.words(mi.Float))
            self._plan, self._plan_arrays = None, None

        def aov_names(self):
            return []

        def to_string(self):
            return (f"HIntegralIntegrator[tol={self.tol:g}, method={self.method}, "
                    f"hide_emitters={self.hide_emitters}, shadows={self.shadows}, "
                    f"shadow_samples={self.shadow_samples}]")

        def _scene_plan(self, scene):
            """What the integrator reads from ``scene`` on the host: the lights' plan
            (:class:`edge_topology.LightPlan`) and the Monte Carlo lanes' table. Remade outside a
            frozen function when the scene or its lights' geometry changed; inside one (recording
            by ``dr.freeze``, which forbids reads back to the host) the last one is used."""
            plan = self.__dict__.get("_plan")
            if dr.flag(dr.JitFlag.FreezingScope):
                if plan is None or plan["scene"] != id(scene):
                    raise SceneError(
                        "hintegral: inside dr.freeze, the scene must have been rendered once with "
                        "this integrator outside the frozen function (the light topology and the "
                        "BSDF table are read on the host, which a frozen function cannot do)")
                return plan
            # validation on the host; the endpoints and radiance are gathered from the shapes'
            # and emitters' (differentiable) parameters, only the topology comes from the host
            table = fallback.table(scene)
            lights = light_shapes(scene)
            key = (id(scene), self.shadows != "none",
                   tuple((id(s), s.has_flipped_normals(), edge_topology.geometry_key(s)) for s in lights))
            if plan is None or plan["key"] != key:
                plan = {"key": key, "scene": id(scene),
                        "lights": edge_topology.LightPlan(lights, key, self.shadows != "none")}
            plan["fallback"] = table
            self._plan = plan
            # what dr.freeze must see as the integrator's inputs (it traverses __dict__)
            self._plan_arrays = {"lights": plan["lights"].device, "fallback": table}
            return plan

        def _edges(self, plan):
            edges = edge_topology.gather(plan["lights"])
            if edges is not None:  # the fan rule's error budget (docs/design.md §10)
                edges["log_budget"] = dr.opaque(mi.Float, math.log(0.1 * self.tol))
            if edges is not None and self.shadows != "none":
                edges["shadow"] = shadows.shadow_buffers(plan["lights"], edges)
            return edges

        def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
            return adjoint.render_forward(self, scene, params, sensor, seed, spp)

        def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
            adjoint.render_backward(self, scene, params, grad_in, sensor, seed, spp)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            with shared_opaques():
                return self._sample(scene, sampler, ray, active)

        def _sample(self, scene, sampler, ray, active):
            plan = self._scene_plan(scene)
            edges = self._edges(plan)
            ray = mi.Ray3f(ray)
            si = scene.ray_intersect(ray, active)
            valid = active & si.is_valid()
            result = mi.Color3f(0)

            # --- Emitters seen directly --------------------------------------------------------
            if not self.hide_emitters:
                em = si.emitter(scene, valid)
                result += _rgb(dr.select(valid & (em != None), em.eval(si, valid), 0))  # noqa: E711

            if edges is None:
                return _spectrum(result), valid, []

            # --- BSDF parameters per lane ------------------------------------------------------
            bsdf = si.bsdf(ray)
            # lanes whose BSDF has no analytic form: Monte Carlo direct lighting (fallback.py);
            # None where the scene has none (then nothing of it is traced)
            mc = fallback.lanes(plan["fallback"], bsdf, valid)
            # one-sided BSDFs shade the front only; 'twosided' ones mirror the frame for the back
            cos_o = mi.Frame3f.cos_theta(si.wi)
            back = valid & (cos_o < 0) & mi.has_flag(bsdf.flags(), mi.BSDFFlags.BackSide)
            shade = valid & ((cos_o > 0) | back)
            if mc is not None:
                shade &= ~mc
            kd = _rgb(bsdf.eval_diffuse_reflectance(si, shade))
            has_spec = shade & bsdf.has_attribute("exponent", shade)
            n = dr.select(has_spec, bsdf.eval_attribute_1("exponent", si, has_spec), 1)
            ks = dr.select(has_spec, _rgb(bsdf.eval_attribute_3("specular_reflectance", si, has_spec)), 0)
            has_spec &= dr.max(ks) > 0
            n1 = n + 1

            x = si.p
            N = dr.select(back, -si.sh_frame.n, si.sh_frame.n)
            wo = si.to_world(si.wi)
            R = dr.normalize(2 * dr.dot(N, wo) * N - wo)
            tol, method = self.tol, self.method
            sb = edges.get("shadow")
            # shadows: a reservoir picks one light by its analytic value as the loop produces it
            # (with the specular cull, it also keeps whether the chosen group's specular part was
            # kept: integrator._spec_kept)
            res = (shadows.reservoir_init(sampler.next_1d(shade),
                                          spec_flag=edges["cull"] and edges["spec_cull"])
                   if sb is not None else None)

            # --- Sum over the light edges (one symbolic loop over a flat edge buffer) ------------
            acc, res = _edge_sums(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method)
            if sb is not None:  # --- Shadows: minus the occluded part of the chosen light --------
                acc += shadows.shadow_correction(self.shadows, scene, sampler, si, N, R, n, kd, ks,
                                                 res, self.shadow_samples, sb, shade)
            result += dr.select(shade, acc, 0)
            if mc is not None:  # (its sampler dimensions come after the analytic path's)
                result += _rgb(fallback.direct(scene, sampler, si, bsdf, mc))
            return _spectrum(result), valid, []

    return HIntegralIntegrator
