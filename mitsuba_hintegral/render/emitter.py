r"""
.. _emitter-ttarea:

Tanaka-Takahashi area light (:monosp:`ttarea`)
----------------------------------------------

.. pluginparameters::

 * - radiance
   - |spectrum|
   - Emitted radiance (a constant: a float, an RGB colour or a ``<spectrum>``, converted as
     Mitsuba's ``area`` converts it; default 1). A textured radiance is an error because the
     analytic integrator needs one value per light.
   - |exposed|, |differentiable|

A one-sided Lambertian area light attached to a ``rectangle`` or a flat-shaded triangle mesh
(``ply``/``obj`` with ``face_normals=true``). It emits like Mitsuba's ``area`` emitter (same
``eval``, ``sample_direction``, ``pdf_direction``, ``eval_direction``, ``sample_ray`` and
``sample_position``, so ``path``, ``direct``, ``volpath`` and ``ptracer`` render it as they render
``area``), and it additionally tells the analytic integrator ``hintegral`` its boundary
polygons (:func:`mitsuba_hintegral.render.polygons.boundary_polygons`): coplanar adjacent faces are merged
into boundary loops (a rectangle is 4 edges, not 6), other faces are polygons of their own.

Emission is on the side of the faces' normals only, as for ``area``.

.. tabs::

    .. code-tab:: xml

        <shape type="rectangle">
            <emitter type="ttarea">
                <rgb name="radiance" value="5, 5, 5"/>
            </emitter>
        </shape>

    .. code-tab:: python

        'light': {
            'type': 'rectangle',
            'emitter': {'type': 'ttarea', 'radiance': {'type': 'rgb', 'value': [5, 5, 5]}},
        }
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import ParameterError


def _rgb_list(v):
    """Lane 0 of a colour (3 channels, or 1 repeated) as a Python RGB list."""
    if dr.size_v(type(v)) == 3:
        return [float(dr.slice(v[c], 0)) for c in range(3)]
    x = v[0] if dr.size_v(type(v)) == 1 else v
    return [float(dr.slice(x, 0))] * 3


def emitted_radiance(emitter):
    """(RGB radiance, varies over the surface) of an area-like emitter, read through its own
    ``eval`` on the front side at two different surface points, so that every kind of constant
    radiance (uniform, sRGB, sampled spectrum) comes out exactly as Mitsuba converts it."""
    values = []
    for uv, p in (((0.13, 0.71), (0.3, -0.2, 0.1)), ((0.87, 0.29), (-0.6, 0.4, 0.9))):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0, 0, 1)
        si.uv = mi.Point2f(*uv)
        si.p = mi.Point3f(*p)
        values.append(_rgb_list(emitter.eval(si)))
    varies = any(abs(a - b) > 1e-6 * max(abs(a), abs(b), 1e-30) for a, b in zip(*values))
    return values[0], varies


def constant_radiance(value, name="radiance"):
    """A Python RGB triple from a property value (float, colour, or a constant texture)."""
    if isinstance(value, (int, float)):
        rgb = [float(value)] * 3
    elif hasattr(value, "is_uniform") and hasattr(value, "wavelengths"):
        # A <spectrum> (uniform or sampled): convert it exactly as Mitsuba's own 'area' emitter
        # does in this variant (e.g. a uniform spectrum is an equal-energy, not a grey, colour in
        # sRGB), by letting an 'area' emitter read it.
        spec = (float(list(value.values)[0]) if value.is_uniform()
                else [(float(w), float(v)) for w, v in zip(value.wavelengths, value.values)])
        if (np.min(spec) if value.is_uniform() else min(v for _, v in spec)) < 0:
            raise ParameterError(f"ttarea: '{name}' must be >= 0, got a negative spectrum value")
        probe = mi.load_dict({"type": "area", "radiance": {"type": "spectrum", "value": spec}})
        rgb, _ = emitted_radiance(probe)
    elif isinstance(value, mi.Texture) or (hasattr(value, "is_spatially_varying") and not hasattr(value, "__len__")):
        if value.is_spatially_varying():
            raise ParameterError(f"ttarea: '{name}' must be constant (a float or an RGB colour); "
                             f"a spatially varying texture ({value.class_name()}) cannot be "
                             "integrated analytically")
        rgb = _rgb_list(value.eval(dr.zeros(mi.SurfaceInteraction3f)))
    else:
        try:
            rgb = [float(value[i]) for i in range(3)]
        except Exception as e:  # pragma: no cover - unexpected property type
            raise ParameterError(f"ttarea: '{name}' must be a float or an RGB colour, got {value!r}") from e
    if any(not (c >= 0) or c == float("inf") for c in rgb):
        raise ParameterError(f"ttarea: '{name}' must be finite and >= 0, got {rgb}")
    return rgb


def define():
    """Build the ``ttarea`` class for the active variant."""

    class TTAreaEmitter(mi.Emitter):
        __doc__ = __doc__

        def __init__(self, props):
            super().__init__(props)
            if not mi.variant().endswith("_rgb") and not mi.variant().endswith("_mono"):
                raise ParameterError(f"ttarea: variant {mi.variant()} is not supported (use an *_rgb variant)")
            props.get("hintegral_instance", 0)  # set by mitsuba_hintegral's load_dict (plugins.py)
            value = props.get("radiance", 1.0)
            self.radiance = mi.Color3f(*constant_radiance(value))
            dr.make_opaque(self.radiance)
            self.m_flags = mi.EmitterFlags.Surface

        # --- emission (as Mitsuba's 'area') -------------------------------------------------
        def _spectrum(self):
            r = self.radiance
            return mi.Spectrum(r) if mi.is_rgb else mi.Spectrum(mi.luminance(r))

        def eval(self, si, active=True):
            front = mi.Frame3f.cos_theta(si.wi) > 0
            return dr.select(active & front, self._spectrum(), 0)

        def sample_direction(self, it, sample, active=True):
            ds = self.get_shape().sample_direction(it, sample, active)
            active &= (dr.dot(ds.d, ds.n) < 0) & (ds.pdf != 0)
            ds.emitter = mi.EmitterPtr(self)
            weight = self._spectrum() / dr.select(active, ds.pdf, 1)
            return ds, dr.select(active, weight, 0)

        def pdf_direction(self, it, ds, active=True):
            active &= dr.dot(ds.d, ds.n) < 0
            pdf = self.get_shape().pdf_direction(it, ds, active)
            return dr.select(active, pdf, 0)

        def eval_direction(self, it, ds, active=True):
            active &= dr.dot(ds.d, ds.n) < 0
            return dr.select(active, self._spectrum(), 0)

        def sample_position(self, time, sample, active=True):
            ps = self.get_shape().sample_position(time, sample, active)
            weight = dr.select(active & (ps.pdf > 0), dr.rcp(dr.select(ps.pdf > 0, ps.pdf, 1)), 0)
            return ps, weight

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            ps = self.get_shape().sample_position(time, sample2, active)
            local = mi.warp.square_to_cosine_hemisphere(sample3)
            si = mi.SurfaceInteraction3f(ps, dr.zeros(mi.SurfaceInteraction3f).wavelengths)
            ray = si.spawn_ray(si.to_world(local))  # offset: not hitting the light itself at t = 0
            # radiance * area * pi (cosine-weighted hemisphere sampling of a Lambertian emitter)
            weight = self._spectrum() * dr.pi / dr.select(ps.pdf > 0, ps.pdf, 1)
            return ray, dr.select(active & (ps.pdf > 0), weight, 0)

        def sample_wavelengths(self, si, sample, active=True):
            # RGB / monochrome variants: no wavelengths to sample, the weight is the radiance
            return dr.zeros(type(si.wavelengths)), dr.select(active, self._spectrum(), 0)

        def pdf_position(self, ps, active=True):
            return self.get_shape().pdf_position(ps, active)

        # --- parameters ---------------------------------------------------------------------
        def traverse(self, callback):
            callback.put("radiance", self.radiance, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys=[]):
            r = _rgb_list(self.radiance) if dr.width(self.radiance) == 1 else None
            if r is not None and any(not (c >= 0) for c in r):
                raise ParameterError(f"ttarea: 'radiance' must be >= 0, got {r}")
            dr.make_opaque(self.radiance)

        def radiance_rgb(self):
            """The constant radiance as a Python RGB list (for the analytic integrator)."""
            return _rgb_list(self.radiance)

        def to_string(self):
            return f"TTAreaEmitter[radiance={self.radiance_rgb()}]"

    return TTAreaEmitter
