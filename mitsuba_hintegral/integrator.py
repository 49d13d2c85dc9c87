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

Lights that subtend little (a bulb across a room, a lamp down a street) are integrated over
their area by a fan rule with a proven error bound where it holds, so that their float32 error
does not grow as they shrink (docs/design.md §10); all others by the edge sum.

**Not modelled: shadows.** Every light is assumed fully visible from every shading point that
faces it (the paper's model); occluders between a surface and a light are ignored.

.. tabs::

    .. code-tab:: xml

        <integrator type="hintegral">
            <float name="tol" value="1e-5"/>
        </integrator>

    .. code-tab:: python

        'integrator': {'type': 'hintegral', 'tol': 1e-5}
"""
import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np

from . import polygons, small_light
from .emitter import emitted_radiance
from .geometry import clipped_edge_terms, close_polygon, horizon_center
from .kernel.arc import level

METHODS = ("arc", "paper")


class SceneError(ValueError):
    """The scene holds something the analytic integrator cannot integrate."""


def _name(obj):
    i = obj.id()
    return f"{obj.class_name()}" + (f" '{i}'" if i else "")


def _is_plugin(obj, name):
    from .plugins import plugin_class
    return isinstance(obj, plugin_class(name))


def _area_radiance(emitter):
    """Constant RGB radiance of a stock 'area' emitter; a textured one is an error (a bitmap or
    procedural texture by its parameters, anything else by differing values, see
    :func:`mitsuba_hintegral.emitter.emitted_radiance`)."""
    keys = [k for k in mi.traverse(emitter).keys() if k.startswith("radiance.")]
    rgb, varies = emitted_radiance(emitter)
    if varies or any(k.endswith(".data") or ".color" in k or "to_uv" in k for k in keys):
        raise SceneError(f"hintegral: emitter {_name(emitter)} has a textured radiance "
                         f"({', '.join(keys) or 'none'}); only a constant radiance can be integrated")
    return rgb


def scene_lights(scene):
    """Light groups ``(normal, loops, rgb)`` of every supported emitter; errors for the rest."""
    groups, seen = [], 0
    for shape in scene.shapes():
        em = shape.emitter()
        if em is None:
            continue
        seen += 1
        if _is_plugin(em, "ttarea"):
            rgb = em.radiance_rgb()
        elif em.class_name() == "AreaLight":
            rgb = _area_radiance(em)
        else:
            raise SceneError(f"hintegral: emitter {_name(em)} is not supported (use 'ttarea' or 'area')")
        if not shape.is_mesh():
            raise SceneError(f"hintegral: the light on shape {_name(shape)} is not a triangle mesh; "
                             "use a 'rectangle' or a flat-shaded mesh (ply/obj)")
        P, F, Nv = polygons.mesh_arrays(shape)
        flip = shape.has_flipped_normals()  # flip_normals=true: Mitsuba emits to the other side
        for normal, loops in polygons.boundary_polygons_cached(P, F, Nv):
            groups.append((-normal, [V[::-1] for V in loops], rgb) if flip else (normal, loops, rgb))
    others = [e for e in scene.emitters() if not (e.flags() & mi.EmitterFlags.Surface)]
    if others or seen != len(scene.emitters()):
        bad = others[0] if others else None
        what = _name(bad) if bad is not None else "an emitter not attached to a shape"
        raise SceneError(f"hintegral: emitter {what} cannot be integrated analytically "
                         "(only area lights on rectangles and meshes)")
    return groups


_ANALYTIC_BSDFS = ("SmoothDiffuse", "TTPhongBSDF")


def _analytic_bsdf(b):
    """Whether the integrator can shade BSDF ``b``: ttphong, diffuse, or twosided of those."""
    if _is_plugin(b, "ttphong") or b.class_name() == "SmoothDiffuse":
        return True
    if b.class_name() == "TwoSidedBRDF":  # its nested BSDFs, from its description
        inner = re.findall(r"brdf\[\d\] = (\w+)\[", str(b))
        return bool(inner) and all(name in _ANALYTIC_BSDFS for name in inner)
    return False


def check_bsdfs(scene):
    for shape in scene.shapes():
        b = shape.bsdf()
        if b is None:
            continue
        if not _analytic_bsdf(b):
            raise SceneError(f"hintegral: BSDF {_name(b)} of shape {_name(shape)} cannot be evaluated "
                             "analytically (use 'ttphong' or 'diffuse', or 'twosided' of them)")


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


def _group_start(edges, i, x, shade, N, R, n1, oa, nf):
    """(p, |p|, rho, fan rule for the diffuse term, for the specular term) of the light group
    starting at edge ``i``: p = c - x from c = center + center_lo (rounded about once, however
    large |x| is), rho = radius / |p|."""
    p = (dr.gather(mi.Vector3f, edges["center"], i) - x
         + dr.gather(mi.Vector3f, edges["center_lo"], i))
    pn = dr.norm(p)
    rho = dr.gather(mi.Float, edges["radius"], i) / pn
    front = shade & (dr.dot(-(p + oa), nf) > 0)
    small_d, small_s = dr.if_stmt(
        args=(p, pn, rho, n1, i), cond=front & (rho < small_light.RHO_MAX),
        true_fn=lambda p, pn, rho, n1, i: _small_flags(
            N, R, p / pn, rho, dr.gather(mi.Float, edges["fan"], i), n1, edges["log_budget"]),
        false_fn=lambda p, pn, rho, n1, i: (mi.Bool(False), mi.Bool(False)),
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
    ts, ps = dr.if_stmt(
        args=(R, N, c0, pa, pb, n1), cond=front & has_spec,
        true_fn=lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
            R, N, c0, pa, pb, n1, tol, True, method=method),
        false_fn=lambda R, N, c0, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular")
    return td, ts, ps


def _small_light_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                      tol, method):
    """The same for a light with rho < RHO_MAX: the fan rule where its bound holds (flags from
    the group's first edge), else the telescoped n = 1 sum or the clipped edge form."""
    p_hat = p / pn
    wa, wb = oa / pn, ob / pn
    td = dr.if_stmt(
        args=(pa, pb, p, oa, ob, wa, wb), cond=small_d,
        true_fn=lambda pa, pb, p, oa, ob, wa, wb: 2 * small_light.triangle(
            N, mi.Float(2), p_hat, dr.cross(N, p_hat), wa, wb, diffuse=True),
        false_fn=lambda pa, pb, p, oa, ob, wa, wb: _diffuse_edge(N, c0, pa, pb, p, pn, rho, oa, ob,
                                                                 tol, front),
        label="hintegral_diffuse")
    ts, ps = dr.if_stmt(
        args=(R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s), cond=front & has_spec,
        true_fn=lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s: _specular(
            R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s, tol, method),
        false_fn=lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_small")
    return td, ts, ps


def _diffuse_edge(N, c0, pa, pb, p, pn, rho, oa, ob, tol, front):
    """T_e of the diffuse (n = 1) term by the edge form: for a small light wholly above the
    horizon with its cancelling part summed exactly (small_light.lambert_telescoped), else
    clipped to the horizon."""
    tele = front & (rho < small_light.RHO_MAX) & (dr.dot(N, p) > (rho * 1.001 + 1e-6) * pn)
    return dr.if_stmt(
        args=(pa, pb, p, oa, ob), cond=tele,
        true_fn=lambda pa, pb, p, oa, ob: small_light.lambert_telescoped(N, p, oa, ob),
        false_fn=lambda pa, pb, p, oa, ob: clipped_edge_terms(
            N, N, c0, pa, pb, None, tol, front, lambert=True),
        label="hintegral_diffuse_form")


def _specular(R, N, c0, pa, pb, n1, p, pn, wa, wb, small_s, tol, method):
    """(T_e, Phi_e) of the specular term of one edge: fan rule or clipped edge form."""
    return dr.if_stmt(
        args=(R, N, c0, pa, pb, n1, p, pn, wa, wb), cond=small_s,
        true_fn=lambda R, N, c0, pa, pb, n1, p, pn, wa, wb: (
            n1 * small_light.triangle(R, n1, p / pn, small_light.cross_accurate(R, p) / pn, wa, wb),
            mi.Float(0)),
        false_fn=lambda R, N, c0, pa, pb, n1, p, pn, wa, wb: clipped_edge_terms(
            R, N, c0, pa, pb, n1, tol, True, method=method),
        label="hintegral_specular_form")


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
                raise ValueError(f"hintegral: {e}") from None
            self.method = str(props.get("method", "arc"))
            if self.method not in METHODS:
                raise ValueError(f"hintegral: method must be one of {', '.join(METHODS)}, got {self.method!r}")
            self.hide_emitters = bool(props.get("hide_emitters", False))

        def aov_names(self):
            return []

        def to_string(self):
            return f"HIntegralIntegrator[tol={self.tol:g}, method={self.method}, hide_emitters={self.hide_emitters}]"

        def _edges(self, scene):
            check_bsdfs(scene)
            buf = polygons.edge_buffer(scene_lights(scene))
            E = len(buf["last"])
            if E == 0:
                return None
            f = lambda k: mi.Vector3f(*(_owned(mi.Float, buf[k][:, j]) for j in range(3)))
            return dict(center=f("center"), center_lo=f("center_lo"), oa=f("oa"), ob=f("ob"), normal=f("normal"),
                        radiance=f("radiance"), radius=_owned(mi.Float, buf["radius"]),
                        fan=_owned(mi.Float, buf["fan"]), last=_owned(mi.Bool, buf["last"]),
                        count=dr.opaque(mi.UInt32, E),
                        log_budget=dr.opaque(mi.Float, math.log(0.1 * self.tol)))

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

            # --- Sum over the light edges (one symbolic loop over a flat edge buffer) ------------
            def body(i, Td, Ts, Ps, acc, first, small_d, small_s, p, pn, rho):
                oa = dr.gather(mi.Vector3f, edges["oa"], i)
                ob = dr.gather(mi.Vector3f, edges["ob"], i)
                nf = dr.gather(mi.Vector3f, edges["normal"], i)
                last = dr.gather(mi.Bool, edges["last"], i)
                # per group, on its first edge (the same edge for every lane): the offset p of its
                # reference point and the fan-rule flags (docs/design.md §10)
                p, pn, rho, small_d, small_s = dr.if_stmt(
                    args=(p, pn, rho, small_d, small_s, i, oa, nf), cond=first,
                    true_fn=lambda p, pn, rho, sd, ss, i, oa, nf: _group_start(
                        edges, i, x, shade, N, R, n1, oa, nf),
                    false_fn=lambda p, pn, rho, sd, ss, i, oa, nf: (p, pn, rho, sd, ss),
                    label="hintegral_group")
                pa, pb = p + oa, p + ob
                front = shade & (dr.dot(-pa, nf) > 0)
                d = -nf
                c0 = horizon_center(N, d)
                # lights with rho < RHO_MAX (decided per group) take the small-light forms;
                # the others the plain edge form, exactly as before (one branch per edge)
                small = (rho < small_light.RHO_MAX) & front
                td, ts, ps = dr.if_stmt(
                    args=(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front),
                    cond=small,
                    true_fn=lambda *a: _small_light_edge(*a, has_spec, tol, method),
                    false_fn=lambda *a: _plain_edge(*a, has_spec, tol, method),
                    label="hintegral_edge_form")
                Td += td
                Ts += ts
                Ps += ps
                rad = mi.Color3f(dr.gather(mi.Vector3f, edges["radiance"], i))
                Is = dr.select(has_spec, close_polygon(Ts, Ps, R, d), 0)
                contrib = rad * (kd * dr.abs(Td) + ks * Is) * (0.5 / math.pi)
                acc += dr.select(last & front, contrib, 0)
                Td = dr.select(last, 0, Td)
                Ts = dr.select(last, 0, Ts)
                Ps = dr.select(last, 0, Ps)
                return i + 1, Td, Ts, Ps, acc, mi.Bool(last), small_d, small_s, p, pn, rho

            zero = dr.zeros(mi.Float, dr.width(x))
            no = dr.full(mi.Bool, False, dr.width(x))
            # state: edge index; diffuse, specular and azimuth sums of the current group; the
            # radiance sum; whether the edge starts a group; the group's fan-rule flags, its
            # reference point relative to x, that point's distance, the group's angular radius
            _, _, _, _, acc, _, _, _, _, _, _ = dr.while_loop(
                state=(mi.UInt32(0), zero, mi.Float(zero), mi.Float(zero), mi.Color3f(0),
                       ~no, no, mi.Bool(no), mi.Vector3f(zero), mi.Float(zero), mi.Float(zero)),
                cond=lambda i, Td, Ts, Ps, acc, first, sd, ss, p, pn, rho: i < edges["count"],
                body=body, labels=("i", "Td", "Ts", "Ps", "acc", "first", "small_d", "small_s",
                                   "p", "pn", "rho"),
                label="hintegral_edges")
            result += dr.select(shade, acc, 0)
            return _spectrum(result), valid, []

    return HIntegralIntegrator
