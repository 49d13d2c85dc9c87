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
flat-shaded triangle meshes (coplanar faces are merged into boundary loops); BSDFs ``ttphong``
and stock ``diffuse`` (its reflectance as :math:`k_d`), and ``twosided`` wrappers of them. Anything else (an environment, point or
spot light, a textured area light, another BSDF) is an error at the first render, naming the
object. Shading is front side only, like the two BSDFs (both sides under ``twosided``).

**Shadows.** The analytic value :math:`U = \int g\,d\omega` of the lights ignores occluders.
With ``shadows="residual"`` (the default) the integrator picks one light per sample by its
analytic value (probability :math:`P_j = U_j / U`), draws ``shadow_samples`` directions
:math:`\omega_k` towards it (a mixture of uniform solid-angle sampling of its triangles and the
Phong lobe, density :math:`p`) and traces shadow rays with ``scene.ray_test``:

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
does not grow as they shrink (docs/design.md §10); all others by the edge sum.

**Differentiable** in forward and reverse mode (``mi.render`` + ``dr.backward`` / ``dr.forward``)
with respect to the ttphong ``exponent``, ``diffuse_reflectance`` and ``specular_reflectance``, the
stock ``diffuse`` reflectance, the ``ttarea`` / ``area`` radiance and the light geometry (a mesh's
``vertex_positions``, a rectangle's ``to_world``), with the H-integrals' exact partials.
Visibility discontinuities are not differentiated, as in Mitsuba's non-projective integrators:
a silhouette moving across the image (a light or an object edge in view) contributes nothing to
the gradient.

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
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import ParameterError
from ..kernel.arc import level
from . import adjoint, edge_topology, shadows, small_light
from .geometry import clipped_edge_terms, close_polygon, horizon_center
from .scene_support import check_bsdfs, light_shapes

METHODS = ("arc", "paper")


def _rgb(x):
    """A colour as ``mi.Color3f`` (a monochrome value is repeated in R, G, B)."""
    return mi.Color3f(x) if dr.size_v(type(x)) == 3 else mi.Color3f(x[0])


def _spectrum(rgb):
    """The integrator's RGB sum as the variant's spectrum (luminance in monochrome variants)."""
    return mi.Spectrum(rgb) if mi.is_rgb else mi.Spectrum(mi.luminance(rgb))


def _owned(T, values):
    """``values`` (numpy) as an array of type ``T`` in memory Dr.Jit allocated itself.

    Dr.Jit specializes a kernel on whether each input pointer is aligned; arrays made from numpy
    buffers may or may not be, which would make renders compile extra kernel variants at random.
    """
    x = T(np.ascontiguousarray(values))
    y = dr.empty(T, dr.width(x))
    dr.scatter(y, x, dr.arange(dr.uint32_array_t(T), dr.width(x)))
    dr.eval(y)
    return y


def _if(cond, args, true_fn, false_fn, label, both=None):
    """``dr.if_stmt`` or, where an argument carries derivatives, both branches and a select.

    Dr.Jit 1.5's forward-mode AD failed on these conditionals inside the edge loop ("evaluate a
    symbolic variable ... not permitted" for light-vertex derivatives), so differentiated renders
    evaluate both branches; primal renders and the reverse-mode adjoint pass
    (:func:`.adjoint.render_backward`, where the symbolic conditional differentiates correctly)
    keep the conditional: packets skip what no lane needs, and evaluating every branch cost the
    adjoint pass 3.6x its time (docs/design.md §9.4). ``both`` overrides the test (for detached
    arguments in a differentiated render).
    """
    if (dr.grad_enabled(args) if both is None else both) and not adjoint.symbolic_branches():
        t, f = true_fn(*args), false_fn(*args)
        if isinstance(t, tuple):
            return tuple(dr.select(cond, a, b) for a, b in zip(t, f))
        return dr.select(cond, t, f)
    return dr.if_stmt(args=args, cond=cond, true_fn=true_fn, false_fn=false_fn, label=label)


def _group_start(edges, i, x, shade, N, R, n1, oa, nf):
    """(p, |p|, rho, fan rule for the diffuse term, for the specular term) of the light group
    starting at edge ``i``: p = c - x from c = center + center_lo (rounded about once, however
    large |x| is), rho = radius / |p|."""
    p = (dr.gather(mi.Vector3f, edges["center"], i) - x
         + dr.gather(mi.Vector3f, edges["center_lo"], i))
    pn = dr.norm(p)
    rho = dr.gather(mi.Float, edges["radius"], i) / pn
    front = shade & (dr.dot(-(p + oa), nf) > 0)
    # (every array the branches read is passed as an argument: Dr.Jit 1.5's reverse-mode AD
    # emitted invalid code for AD values captured by a conditional inside the edge loop)
    small_d, small_s = _if(
        front & (rho < small_light.RHO_MAX), (p, pn, rho, n1, i, N, R),
        lambda p, pn, rho, n1, i, N, R: _small_flags(
            N, R, p / pn, rho, dr.gather(mi.Float, edges["fan"], i), n1, edges["log_budget"]),
        lambda p, pn, rho, n1, i, N, R: (mi.Bool(False), mi.Bool(False)),
        label="hintegral_small_light")
    return p, pn, rho, small_d, small_s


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


def _small_light_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                      tol, method):
    """The same for a light with rho < RHO_MAX: the fan rule where its bound holds (flags from
    the group's first edge), else the telescoped n = 1 sum or the clipped edge form."""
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
        front & has_spec, (R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s: _specular(
            R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s, tol, method),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s: (mi.Float(0), mi.Float(0)),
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


def _specular(R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s, tol, method):
    """(T_e, Phi_e) of the specular term of one edge: fan rule or clipped edge form."""
    return _if(
        small_s, (R, N, c0, pa, pb, n1, p, pn, wa, wb),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb: (
            n1 * small_light.triangle(R, n1, p / pn, small_light.cross_accurate(R, p) / pn, wa, wb),
            mi.Float(0)),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb: clipped_edge_terms(
            R, N, c0, pa, pb, n1, tol, True, method=method),
        label="hintegral_specular_form")


@dr.syntax
def _edge_sums(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method):
    """The analytic value of every light group at the shading points, summed (a Color3f), and the
    shadow reservoir after offering it every group (``res``; ``None`` without shadows).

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
            (rho < small_light.RHO_MAX) & front,
            (R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_du != 0, small_su != 0, front),
            lambda *a: _small_light_edge(*a, has_spec, tol, method),
            lambda *a: _plain_edge(*a, has_spec, tol, method),
            label="hintegral_edge_form")
        Td += td
        Ts += ts
        Ps += ps
        rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
        Is = dr.select(has_spec, close_polygon(Ts, Ps, R, d), 0)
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
    return p, pn, rho, dr.select(sd, one, 0), dr.select(ss, one, 0)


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

        def aov_names(self):
            return []

        def to_string(self):
            return (f"HIntegralIntegrator[tol={self.tol:g}, method={self.method}, "
                    f"hide_emitters={self.hide_emitters}, shadows={self.shadows}, "
                    f"shadow_samples={self.shadow_samples}]")

        def _edges(self, scene):
            # validation on the host; the endpoints and radiance are gathered from the shapes'
            # and emitters' (differentiable) parameters, only the topology comes from the host
            check_bsdfs(scene)
            edges = edge_topology.gather_edges(light_shapes(scene))
            if edges is not None:  # the fan rule's error budget (docs/design.md §10)
                edges["log_budget"] = dr.opaque(mi.Float, math.log(0.1 * self.tol))
            if edges is not None and self.shadows != "none":
                edges["shadow"] = shadows.shadow_buffers(scene, edges, _owned)
            return edges

        def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
            return adjoint.render_forward(self, scene, params, sensor, seed, spp)

        def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
            adjoint.render_backward(self, scene, params, grad_in, sensor, seed, spp)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            edges = self._edges(scene)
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
            # one-sided BSDFs shade the front only; 'twosided' ones mirror the frame for the back
            cos_o = mi.Frame3f.cos_theta(si.wi)
            back = valid & (cos_o < 0) & mi.has_flag(bsdf.flags(), mi.BSDFFlags.BackSide)
            shade = valid & ((cos_o > 0) | back)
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
            res = shadows.reservoir_init(sampler.next_1d(shade)) if sb is not None else None

            # --- Sum over the light edges (one symbolic loop over a flat edge buffer) ------------
            acc, res = _edge_sums(edges, sb, res, x, shade, N, R, n1, kd, ks, has_spec, tol, method)
            if sb is not None:  # --- Shadows: minus the occluded part of the chosen light --------
                acc += shadows.shadow_correction(self.shadows, scene, sampler, si, N, R, n, kd, ks,
                                                 res, self.shadow_samples, sb, shade)
            result += dr.select(shade, acc, 0)
            return _spectrum(result), valid, []

    return HIntegralIntegrator
