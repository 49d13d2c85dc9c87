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
from . import adjoint, edge_topology, shadows
from .geometry import clipped_edge_terms, close_polygon, horizon_center
from .scene_support import check_bsdfs, scene_lights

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
            scene_lights(scene)
            edges = edge_topology.gather_edges([s for s in scene.shapes() if s.emitter() is not None])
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
            extra = (shadows.reservoir_init(sampler.next_1d(shade)),) if sb is not None else ()

            # --- Sum over the light edges (one symbolic loop over a flat edge buffer) ------------
            def body(i, Td, Ts, Ps, acc, n1, x, N, R, *res):
                a = dr.gather(mi.Vector3f, edges["a"], i)
                b = dr.gather(mi.Vector3f, edges["b"], i)
                nf = dr.gather(mi.Vector3f, edges["normal"], i)
                last = dr.gather(mi.Bool, edges["last"], i)
                pa, pb = a - x, b - x
                front = shade & (dr.dot(-pa, nf) > 0)
                d = -nf
                c0 = horizon_center(N, d)
                Td += clipped_edge_terms(N, N, c0, pa, pb, None, tol, front, lambert=True)
                # specular term only where a lane needs it (packets of diffuse-only or
                # back-facing lanes skip it)
                ts, ps = dr.if_stmt(
                    args=(R, N, c0, pa, pb, n1), cond=front & has_spec,
                    true_fn=lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
                        R, N, c0, pa, pb, n1, tol, True, method=method),
                    false_fn=lambda R, N, c0, pa, pb, n1: (mi.Float(0), mi.Float(0)),
                    label="hintegral_specular")
                Ts += ts
                Ps += ps
                rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
                Is = dr.select(has_spec, close_polygon(Ts, Ps, R, d), 0)
                contrib = rad * (kd * dr.abs(Td) + ks * Is) * (0.5 / math.pi)
                acc += dr.select(last & front, contrib, 0)
                if res:
                    # (detached: the light choice is part of the sampling, not differentiated)
                    res = (shadows.reservoir_step(
                        res[0], last & front, dr.gather(mi.UInt32, sb["gid"], i),
                        *dr.detach((contrib, rad * kd * dr.abs(Td), rad * ks * Is,
                                    Is * (0.5 / math.pi)))),)
                Td = dr.select(last, 0, Td)
                Ts = dr.select(last, 0, Ts)
                Ps = dr.select(last, 0, Ps)
                return (i + 1, Td, Ts, Ps, acc, n1, x, N, R) + tuple(res)

            zero = dr.zeros(mi.Float, dr.width(x))
            # n1, x, N, R are loop state (unchanged) rather than captured: Dr.Jit 1.5's
            # reverse-mode replay fails on AD values captured by the loop and passed on to the
            # nested conditionals (docs/design.md §9); max_iterations: the replay's trip count
            state = dr.while_loop(
                state=(mi.UInt32(0), zero, mi.Float(zero), mi.Float(zero), mi.Color3f(0),
                       n1, x, N, R) + extra,
                cond=lambda i, *rest: i < edges["count"],
                body=body, labels=("i", "Td", "Ts", "Ps", "acc", "n1", "x", "N", "R")
                + ("reservoir",) * len(extra),
                label="hintegral_edges", max_iterations=edges["E"])
            acc = state[4]
            if sb is not None:  # --- Shadows: minus the occluded part of the chosen light --------
                acc += shadows.shadow_correction(self.shadows, scene, sampler, si, N, R, n, kd, ks,
                                                 state[9], self.shadow_samples, sb, shade)
            result += dr.select(shade, acc, 0)
            return _spectrum(result), valid, []

    return HIntegralIntegrator
