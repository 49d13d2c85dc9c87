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
     biased for few ``shadow_samples``); ``exact`` subtracts the covered part of each light by
     edge sums over the occluders' silhouettes (meshes; spheres and disks as polygons) and
     leaves only overlapping layers and slivers to Monte Carlo (noise-free single-layer
     shadows, docs/design.md §8.6); ``none`` ignores occluders (the paper's model, no shadow
     rays, no noise).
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
``vertex_positions``, a rectangle's ``to_world``), with the H-integrals' exact partials; with
``shadows="exact"`` also with respect to occluder meshes' ``vertex_positions`` (a rectangle's or
cube's ``to_world``), and a light's geometry moves its shadows in the gradient: the covered
part's derivative is exact (docs/design.md §8.7).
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
import dataclasses
import math

import drjit as dr
import mitsuba as mi

from ..errors import ParameterError, SceneError
from ..kernel import gauss
from ..kernel._jit import shared_opaques
from ..kernel.arc import level
from . import (adjoint, edge_topology, exact_shadow_grad, exact_shadows, fallback, occluder_refit,
               occluders, shadows)
from .edge_loop import _edge_sums
from .jit import _rgb, _spectrum
from .lanes import ShadingPoint
from .scene_support import light_shapes

METHODS = ("arc", "paper")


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
            if self.shadows == "exact":
                okey = occluders.scene_key(scene)
                occ = plan.get("occluders")
                if occ is None or occ.key != (okey, key):
                    occ = occluders.OccluderPlan(scene, plan["lights"], (okey, key))
                plan["occluders"] = occ
            self._plan = plan
            # what dr.freeze must see as the integrator's inputs (it traverses __dict__)
            self._plan_arrays = {"lights": plan["lights"].device, "fallback": table,
                                 "occluders": plan["occluders"].device if "occluders" in plan else None}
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
            # kept: group._spec_kept)
            exact = sb is not None and self.shadows == "exact"
            # a differentiated exact render takes the derivatives of its covered part with
            # respect to n and the radiance from the residual estimator (exact_shadows docstring)
            exact_ad = exact and dr.grad_enabled(n, edges["group_radiance"])
            res = (shadows.reservoir_init(sampler.next_1d(shade),
                                          spec_flag=edges["cull"] and edges["spec_cull"])
                   if sb is not None and (not exact or exact_ad) else None)

            # --- Sum over the light edges (one symbolic loop over a flat edge buffer) ------------
            sp = ShadingPoint(x, N, R, n1, kd, ks, has_spec, shade)
            acc, res = _edge_sums(edges, sb, res, sp, tol, method)
            if exact:  # --- Exact shadows: minus the covered part of every light, plus R -------
                # (the lights are meshes, so there is always an occluder tree)
                occ = plan["occluders"]
                ob = dict(occ.device, n_nodes=dr.opaque(mi.UInt32, occ.n_nodes),
                          n_proxy=len(occ.proxies), n_vertices=occ.n_vertices)
                if dr.flag(dr.JitFlag.FreezingScope):
                    # a frozen render: the rows that depend on where the vertices are, from the
                    # current buffers, so that its replays follow moving occluder meshes (outside
                    # dr.freeze the host remade them when the geometry changed: _scene_plan)
                    ob.update(occluder_refit.refit(occ))
                cfg = exact_shadows.ExactConfig(scene, ob, sb, exact_shadows.light_groups(edges, sb),
                                                self.shadow_samples, tol, method,
                                                bool(occ.uncounted), edges["log_budget"])
                acc += exact_shadows.exact_correction(cfg, sampler, si, dataclasses.replace(sp, n=n))
                acc += exact_shadow_grad.occluder_derivative(cfg, occ, dataclasses.replace(sp, n=n))
                if exact_ad:
                    rcfg = shadows.ShadowConfig("residual", scene, sb, self.shadow_samples)
                    corr = shadows.shadow_correction(
                        rcfg, sampler, si, dataclasses.replace(sp, n=n, kd=dr.detach(kd),
                                                               ks=dr.detach(ks)), res)
                    acc += corr - dr.detach(corr)
            elif sb is not None:  # --- Shadows: minus the occluded part of the chosen light ------
                cfg = shadows.ShadowConfig(self.shadows, scene, sb, self.shadow_samples)
                acc += shadows.shadow_correction(cfg, sampler, si, dataclasses.replace(sp, n=n), res)
            result += dr.select(shade, acc, 0)
            if mc is not None:  # (its sampler dimensions come after the analytic path's)
                result += _rgb(fallback.direct(scene, sampler, si, bsdf, mc))
            return _spectrum(result), valid, []

    return HIntegralIntegrator
