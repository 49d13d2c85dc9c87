"""Monte Carlo reference images with per-pixel variance, and single renders.

A *reference* is a high-spp render with Mitsuba's ``path`` integrator at ``max_depth = 2``
(emitters seen directly + direct lighting, the quantity the analytic integrator computes),
rendered in passes with distinct seeds. Each pass yields, per pixel and RGB channel, the sample
count ``n``, the sum of the samples ``Σx`` and the sum of their squares ``Σx²`` (float64,
:class:`MomentSums`); passes are merged by adding these sums, so a pass loop can be checkpointed,
resumed or distributed by shipping :class:`MomentSums` around. From the merged sums::

    mean               = Σx / N
    sample variance s² = (Σx² − (Σx)²/N) / (N − 1)        (unbiased)
    variance of mean   = s² / N                            (what the EXR's var.* channels hold)

How a pass is computed: :func:`trace_samples` runs Mitsuba's camera-sample loop itself and
returns every sample (float32 RGB), and :func:`sums_of_samples` adds them per pixel in float64 in
a fixed order. So a pass's sums are a pure function of (scene, integrator, spp, seed): bit-identical
whatever Dr.Jit's thread count, in any process, and on any machine with the same CPU type and
software (``mi.render``'s film instead adds a pixel's samples with float32 atomics from several
threads, whose order, and so whose rounding, changes from call to call). This is what lets a
killed-and-resumed or a distributed reference equal an uninterrupted one exactly. The squares are
formed in float64 from the float32 samples (exact), so ``Σx² − (Σx)²/N`` only loses precision
where the relative standard deviation of a pixel is below ~1e-7 (the film-based way below loses it
below ~2.4e-4, float32's epsilon, because it averages x² in float32).

Why not Mitsuba's ``moment`` integrator: in Mitsuba 3.9 its first/second-moment channels are
**CIE XYZ**, not RGB (``moment.cpp`` converts each sample with ``srgb_to_xyz`` before squaring),
and without the cross moments the per-channel RGB variance cannot be recovered from them.
:func:`rgb_moment_integrator` is a film-based alternative kept for use with ``mi.render``: a
20-line Python integrator with six AOVs, the RGB samples and their squares; its image is the
nested integrator's (same random numbers; equal up to float rounding, ~1 ulp).

Requirements for the variance to be right: the film's reconstruction filter must be ``box``
(radius 0.5), so that every sample lands in exactly one pixel with weight 1 and the per-pixel
sample count is the spp. Other filters splat a sample into several pixels, which correlates
neighbours and changes the effective count; :func:`render_reference` refuses them.
Mitsuba notes: ``mi.render(scene, spp=N)`` permanently sets the sensor sampler's sample count to
``N`` (read the scene's own count first, as :func:`scene_spp` does); ``mi.render`` returns an
unevaluated tensor (converting it to numpy evaluates it).
"""
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError, SceneError

__all__ = ["MomentSums", "trace_samples", "sums_of_samples", "render_pass", "to_rgb"]


@dataclass
class MomentSums:
    """Per-pixel sums over samples, mergeable across passes, runs and machines.

    ``count`` samples per pixel (the same for every pixel), ``sum`` = Σx and ``sum_sq`` = Σx²,
    float64 arrays of shape H x W x 3.
    """

    count: int
    sum: np.ndarray
    sum_sq: np.ndarray

    @classmethod
    def zeros(cls, height, width, channels=3):
        """The empty sums (identity of :meth:`merge`)."""
        shape = (height, width, channels)
        return cls(0, np.zeros(shape), np.zeros(shape))

    @classmethod
    def from_moments(cls, count, m1, m2):
        """Sums from a pass's per-pixel sample mean ``m1`` and mean of squares ``m2``."""
        m1 = np.asarray(m1, dtype=np.float64)
        m2 = np.asarray(m2, dtype=np.float64)
        return cls(int(count), m1 * count, m2 * count)

    def merge(self, other):
        """Sums of the union of both sample sets (a new object)."""
        if self.count and other.count and self.sum.shape != other.sum.shape:
            raise ParameterError(f"cannot merge sums of shapes {self.sum.shape} and "
                             f"{other.sum.shape}")
        if not self.count:
            return MomentSums(other.count, other.sum.copy(), other.sum_sq.copy())
        if not other.count:
            return MomentSums(self.count, self.sum.copy(), self.sum_sq.copy())
        return MomentSums(self.count + other.count, self.sum + other.sum,
                          self.sum_sq + other.sum_sq)

    __add__ = merge

    def mean(self):
        """Per-pixel sample mean Σx / N."""
        return self.sum / self.count

    def sample_variance(self):
        """Per-pixel unbiased sample variance (Σx² − (Σx)²/N) / (N − 1), clamped at 0."""
        if self.count < 2:
            raise ParameterError("the sample variance needs at least 2 samples per pixel")
        centred = self.sum_sq - self.sum * self.sum / self.count
        return np.maximum(centred, 0.0) / (self.count - 1)

    def variance_of_mean(self):
        """Per-pixel variance of the mean estimator: sample variance / N."""
        return self.sample_variance() / self.count


def trace_samples(scene, integrator, spp, seed, sensor=0):
    """Trace one pass and return its samples: an ``H x W x spp x 3`` float32 array (linear RGB).

    This is Mitsuba's own camera-sample loop (``SamplingIntegrator::render`` for a box filter
    of radius 0.5), written out so that the samples come back instead of being splatted into a
    film: the sensor's sampler is forked, given ``spp`` samples per pixel and seeded with
    ``(seed, W*H*spp)``; lane ``p*spp + j`` is sample ``j`` of pixel ``p`` (row-major); it takes
    the pixel position ``next_2d``, then an aperture sample, a shutter time and a wavelength
    sample where the sensor needs them, scales the ray differentials by ``1/sqrt(spp)`` and
    calls ``integrator.sample()``. The per-pixel mean therefore equals ``mi.render(scene,
    integrator, spp=spp, seed=seed)`` up to float rounding (checked to ~3e-7 in the tests).

    Why not ``mi.render``: its film adds the samples of a pixel with float32 atomic adds from
    several threads, so the result depends on how Dr.Jit split the launch (thread count, block
    boundaries inside a pixel) and was seen to differ between two identical calls in one
    process. Each lane here is computed independently, so the samples are bit-identical for
    the same seed whatever the thread count, process or (identical) machine.
    """
    import drjit as dr
    import mitsuba as mi

    spp = int(spp)
    sensor = scene.sensors()[sensor]
    film = sensor.film()
    width, height = (int(v) for v in film.crop_size())
    sampler = sensor.sampler().fork()
    sampler.set_sample_count(spp)
    if int(sampler.sample_count()) != spp:  # checked first: set_samples_per_wavefront would throw
        raise SceneError(f"the scene's {sampler.class_name()} turns {spp} samples per "
                         f"pass into {sampler.sample_count()}; use an 'independent' sampler "
                         f"(-D sampler=independent for the shipped scenes), or a sample count "
                         f"and pass size it keeps")
    sampler.set_samples_per_wavefront(spp)
    lanes = width * height * spp
    sampler.seed(int(seed), lanes)
    pixel = dr.arange(mi.UInt32, lanes) // spp
    pos = mi.Vector2f(mi.Float(pixel % width), mi.Float(pixel // width))
    film_pos = (pos + sampler.next_2d()) / mi.ScalarVector2f(width, height)
    aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
    time = mi.Float(sensor.shutter_open())
    if sensor.shutter_open_time() > 0:
        time += sampler.next_1d() * sensor.shutter_open_time()
    wavelength = sampler.next_1d() if mi.is_spectral else mi.Float(0.0)
    ray, ray_weight = sensor.sample_ray_differential(time, wavelength, film_pos, aperture)
    if ray.has_differentials:
        ray.scale_differential(dr.rsqrt(mi.ScalarFloat(spp)))
    value, _, _ = integrator.sample(scene, sampler, ray, sensor.get_medium(), True)
    rgb = to_rgb(mi, ray_weight * value, ray, True)
    dr.eval(rgb)
    samples = np.stack([np.asarray(rgb.x), np.asarray(rgb.y), np.asarray(rgb.z)], axis=-1)
    return samples.reshape(height, width, spp, 3)


def sums_of_samples(samples):
    """:class:`MomentSums` of an ``H x W x n x 3`` sample array, in float64, deterministically:
    sample ``j`` of every pixel is added in order ``j = 0, 1, ...`` (no pairwise or threaded
    reduction whose order could depend on the array's shape), and squares are formed in float64
    (exact for float32 samples)."""
    samples = np.asarray(samples)
    h, w, n, c = samples.shape
    total = np.zeros((h, w, c))
    total_sq = np.zeros((h, w, c))
    for j in range(n):
        x = samples[:, :, j, :].astype(np.float64)
        total += x
        total_sq += x * x
    return MomentSums(n, total, total_sq)


def render_pass(scene, integrator, spp, seed, sensor=0):
    """One pass: the :class:`MomentSums` of ``spp`` samples per pixel with ``seed``.

    ``integrator`` is an ``mi.SamplingIntegrator`` (an :func:`rgb_moment_integrator` wrapper
    is unwrapped to its nested integrator). Deterministic: see :func:`trace_samples`.
    """
    import mitsuba as mi

    integrator = getattr(integrator, "nested", integrator)
    if not isinstance(integrator, mi.SamplingIntegrator):
        raise SceneError(f"per-pixel variance needs a sampling integrator, got "
                         f"{type(integrator).__name__}")
    return sums_of_samples(trace_samples(scene, integrator, spp, seed, sensor))


def to_rgb(mi, value, ray, active):
    """A sample's spectrum as linear sRGB (what the film averages in RGB variants)."""
    if mi.is_polarized:
        value = mi.unpolarized_spectrum(value)
    if mi.is_spectral:
        return mi.spectrum_to_srgb(value, ray.wavelengths, active)
    if mi.is_monochromatic:
        return mi.Color3f(value.x)
    return mi.Color3f(value)

