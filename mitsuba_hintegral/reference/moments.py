"""A film-based RGB moment integrator, for use with ``mi.render``.

Why not Mitsuba's ``moment`` integrator: in Mitsuba 3.9 its first/second-moment channels are
**CIE XYZ**, not RGB (``moment.cpp`` converts each sample with ``srgb_to_xyz`` before squaring),
and without the cross moments the per-channel RGB variance cannot be recovered from them.
:func:`rgb_moment_integrator` is a 20-line Python integrator with six AOVs, the RGB samples and
their squares; its image is the nested integrator's (same random numbers; equal up to float
rounding, ~1 ulp). References do not use it (:mod:`.sampling` sums the samples in float64).
"""
from ..errors import SceneError
from .sampling import to_rgb

__all__ = ["rgb_moment_integrator"]

_moment_classes = {}  # variant -> class


def rgb_moment_integrator(nested):
    """Wrap ``nested`` (an ``mi.SamplingIntegrator``) so that the film also records, per pixel,
    the mean of the RGB samples and of their squares: six AOVs ``m1.R m1.G m1.B m2.R m2.G m2.B``
    appended after the film's own channels. The image itself is the nested integrator's (same
    random numbers; equal to ~1 ulp). The class is built per variant, as Python plugins must
    be."""
    import mitsuba as mi

    cls = _moment_classes.get(mi.variant())
    if cls is None:
        class RGBMomentIntegrator(mi.SamplingIntegrator):
            """Records first and second moments of the nested integrator's RGB samples."""

            def __init__(self, props, nested):
                super().__init__(props)
                self.nested = nested

            def aov_names(self):
                return ["m1.R", "m1.G", "m1.B", "m2.R", "m2.G", "m2.B"]

            def sample(self, scene, sampler, ray, medium=None, active=True):
                value, valid, _ = self.nested.sample(scene, sampler, ray, medium, active)
                rgb = to_rgb(mi, value, ray, active)
                return value, valid, [rgb.x, rgb.y, rgb.z,
                                      rgb.x * rgb.x, rgb.y * rgb.y, rgb.z * rgb.z]

            def to_string(self):
                return f"RGBMomentIntegrator[nested={self.nested}]"

        cls = _moment_classes[mi.variant()] = RGBMomentIntegrator
    if not isinstance(nested, mi.SamplingIntegrator):
        raise SceneError(f"per-pixel variance needs a sampling integrator, got "
                         f"{type(nested).__name__}")
    return cls(mi.Properties(), nested)

