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

Seeds: pass ``i`` of a run with base seed ``s`` uses ``pass_seed(s, i)``, a 32-bit hash of
``(s, i)`` (numpy's ``SeedSequence``), so runs with different base seeds share no pass seed
(consecutive integers ``s + i`` would make two references with seeds 0 and 1 share all but one
pass) and a resumed run continues with the seeds it would have used.

Mitsuba notes: ``mi.render(scene, spp=N)`` permanently sets the sensor sampler's sample count to
``N`` (read the scene's own count first, as :func:`scene_spp` does); ``mi.render`` returns an
unevaluated tensor (converting it to numpy evaluates it).
"""
import datetime
import hashlib
import os
import re
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DEFAULT_VARIANT", "MAX_LANES_PER_PASS", "SceneError", "MomentSums", "Image",
    "mitsuba_message", "set_variant", "load_scene", "set_resolution", "scene_sha256",
    "scene_spp", "make_integrator", "rgb_moment_integrator", "check_box_filter",
    "plan_passes", "default_spp_per_pass", "pass_seed", "trace_samples", "sums_of_samples",
    "render_pass", "accumulate",
    "render_reference", "render",
]

DEFAULT_VARIANT = "llvm_ad_rgb"
#: Upper bound on samples (pixels x spp) traced at once; bounds memory for large spp.
MAX_LANES_PER_PASS = 1 << 22
#: Integrators that take ``max_depth`` when given by name.
_DEPTH_INTEGRATORS = {"path", "volpath", "volpathmis", "prb", "prb_basic", "direct_projective",
                      "prb_projective", "ptracer"}


class SceneError(Exception):
    """A scene, integrator or render parameter that cannot be used; ``str()`` is one line."""


def root_cause(exc):
    """The innermost exception of ``exc``'s cause chain when ``exc`` only wraps it.

    ``mi.render`` re-raises any error from inside the render (e.g. the analytic integrator's
    ``SceneError`` naming an unsupported emitter) as "drjit.custom(...): error while performing a
    custom differentiable operation. (see above)"; the useful message is its cause.
    """
    seen = set()
    while "(see above)" in str(exc) and id(exc) not in seen:
        seen.add(id(exc))
        inner = exc.__cause__ or exc.__context__
        if inner is None:
            break
        exc = inner
    return exc


def mitsuba_message(exc):
    """One line from a Mitsuba exception: source-location tags and Python tracebacks that Mitsuba
    embeds for errors raised in Python plugins removed, whitespace collapsed."""
    exc = root_cause(exc)
    text = re.sub(r"\[[A-Za-z0-9_]+\.(?:cpp|h|py):\d+\]\s*", "", str(exc))
    text = re.sub(r"Traceback \(most recent call last\):.*?\b(?:[A-Z]\w*(?:Error|Exception)): ", "",
                  text, flags=re.S)
    return " ".join(text.split()) or type(exc).__name__


# --------------------------------------------------------------------------------------------
# Variant, scene, integrator


def set_variant(variant=None):
    """Make ``variant`` active (default: keep the active one, else :data:`DEFAULT_VARIANT`).

    Then make sure this package's plugins are registered for it (the package registers them from
    a variant callback; importing it here covers the case where mitsuba was imported first).
    Returns the active variant's name. Raises :class:`SceneError` for an unknown variant.
    """
    import mitsuba as mi

    wanted = variant or mi.variant() or DEFAULT_VARIANT
    if mi.variant() != wanted:
        try:
            mi.set_variant(wanted)
        except (ImportError, AttributeError, RuntimeError) as e:
            raise SceneError(f"variant {wanted!r}: {mitsuba_message(e)}") from None
    import mitsuba_hintegral

    mitsuba_hintegral.register()
    return mi.variant()


def scene_sha256(path):
    """Hex SHA-256 of the scene file's bytes (files it references, meshes and textures, are not
    included)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_scene(path, resolution=None, params=None):
    """Load a Mitsuba XML scene file (this package's plugins available), optionally resized.

    ``resolution`` is ``(width, height)`` for the first sensor's film (see
    :func:`set_resolution`); ``params`` are ``$name`` substitutions for the file's
    ``<default>`` values (e.g. ``{'sampler': 'stratified'}`` for the shipped scenes). Raises :class:`SceneError` with Mitsuba's message on one line for a
    missing file, XML errors, unknown plugins or bad parameter values.
    """
    import mitsuba as mi

    path = os.fspath(path)
    if not os.path.exists(path):
        raise SceneError(f"{path}: no such file")
    if os.path.isdir(path):
        raise SceneError(f"{path}: is a directory, not a scene file")
    try:
        scene = mi.load_file(path, **(params or {}))
    except (RuntimeError, ValueError, TypeError) as e:
        message = mitsuba_message(e)
        raise SceneError(message if path in message else f"{path}: {message}") from None
    if not scene.sensors():
        raise SceneError(f"{path}: the scene has no sensor")
    if resolution is not None:
        set_resolution(scene, resolution)
    return scene


def set_resolution(scene, resolution, sensor=0):
    """Set the film of ``scene.sensors()[sensor]`` to ``resolution = (width, height)``, in place.

    Goes through ``mi.traverse`` (``film.size``, ``film.crop_size``, ``film.crop_offset``); the
    camera keeps its field of view along its ``fov_axis``, exactly as if the XML had said that
    size (checked bit-identical for a perspective camera).
    """
    import mitsuba as mi

    width, height = (int(v) for v in resolution)
    if width < 1 or height < 1:
        raise SceneError(f"resolution must be positive, got {width}x{height}")
    params = mi.traverse(scene.sensors()[sensor])
    if "film.size" not in params:
        raise SceneError("the sensor's film has no adjustable size")
    params["film.size"] = mi.ScalarVector2u(width, height)
    params["film.crop_size"] = mi.ScalarVector2u(width, height)
    if "film.crop_offset" in params:
        params["film.crop_offset"] = mi.ScalarPoint2u(0, 0)
    params.update()


def scene_spp(scene, sensor=0):
    """The sample count of the sensor's sampler (the scene's own spp, unless ``mi.render`` with
    ``spp=`` already overwrote it)."""
    return int(scene.sensors()[sensor].sampler().sample_count())


def _resolution(scene, sensor=0):
    w, h = scene.sensors()[sensor].film().crop_size()
    return int(w), int(h)


def _integrator_spec(integrator, max_depth):
    """(dict for mi.load_dict or None, label) for an integrator given by name or dict."""
    if isinstance(integrator, str):
        spec = {"type": integrator}
        if integrator in _DEPTH_INTEGRATORS and max_depth is not None:
            spec["max_depth"] = int(max_depth)
    elif isinstance(integrator, dict):
        spec = dict(integrator)
        if "type" not in spec:
            raise SceneError(f"integrator dict needs a 'type': {integrator!r}")
    else:
        return None, type(integrator).__name__
    params = ", ".join(f"{k}={v}" for k, v in spec.items() if k != "type")
    return spec, f"{spec['type']}({params})" if params else str(spec["type"])


def make_integrator(integrator="path", max_depth=2):
    """An ``mi.Integrator``: from a plugin name (``'path'`` gets ``max_depth``, ``'hintegral'``
    is this package's analytic integrator), a ``mi.load_dict`` dict, or an integrator object
    (returned as is). Raises :class:`SceneError` with Mitsuba's message for unknown plugins or
    bad parameters."""
    import mitsuba as mi

    spec, _ = _integrator_spec(integrator, max_depth)
    if spec is None:
        return integrator
    try:
        return mi.load_dict(spec)
    except (RuntimeError, ValueError, TypeError) as e:
        raise SceneError(f"integrator {spec['type']!r}: {mitsuba_message(e)}") from None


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
                rgb = _to_rgb(mi, value, ray, active)
                return value, valid, [rgb.x, rgb.y, rgb.z,
                                      rgb.x * rgb.x, rgb.y * rgb.y, rgb.z * rgb.z]

            def to_string(self):
                return f"RGBMomentIntegrator[nested={self.nested}]"

        cls = _moment_classes[mi.variant()] = RGBMomentIntegrator
    if not isinstance(nested, mi.SamplingIntegrator):
        raise SceneError(f"per-pixel variance needs a sampling integrator, got "
                         f"{type(nested).__name__}")
    return cls(mi.Properties(), nested)


def _to_rgb(mi, value, ray, active):
    """A sample's spectrum as linear sRGB (what the film averages in RGB variants)."""
    if mi.is_polarized:
        value = mi.unpolarized_spectrum(value)
    if mi.is_spectral:
        return mi.spectrum_to_srgb(value, ray.wavelengths, active)
    if mi.is_monochromatic:
        return mi.Color3f(value.x)
    return mi.Color3f(value)


def check_box_filter(scene, sensor=0):
    """Raise :class:`SceneError` unless the sensor's film uses a ``box`` filter of radius 0.5."""
    rfilter = scene.sensors()[sensor].film().rfilter()
    name = rfilter.class_name() if hasattr(rfilter, "class_name") else type(rfilter).__name__
    if name != "BoxFilter" or abs(rfilter.radius() - 0.5) > 1e-6:
        raise SceneError(
            f"per-pixel variance needs the film's rfilter to be 'box' (radius 0.5), the scene "
            f"uses {name} (radius {rfilter.radius():g}); add <rfilter type=\"box\"/> to the film")
    return name


# --------------------------------------------------------------------------------------------
# Mergeable per-pixel sums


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
            raise ValueError(f"cannot merge sums of shapes {self.sum.shape} and "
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
            raise ValueError("the sample variance needs at least 2 samples per pixel")
        centred = self.sum_sq - self.sum * self.sum / self.count
        return np.maximum(centred, 0.0) / (self.count - 1)

    def variance_of_mean(self):
        """Per-pixel variance of the mean estimator: sample variance / N."""
        return self.sample_variance() / self.count


# --------------------------------------------------------------------------------------------
# Passes


def default_spp_per_pass(width, height, max_lanes=MAX_LANES_PER_PASS):
    """The largest spp per pass with ``width * height * spp <= max_lanes`` (at least 1)."""
    return max(1, int(max_lanes) // (int(width) * int(height)))


def plan_passes(spp, spp_per_pass):
    """Pass sizes: ``spp`` split into passes of ``spp_per_pass`` (the last may be smaller)."""
    spp, spp_per_pass = int(spp), int(spp_per_pass)
    if spp < 1 or spp_per_pass < 1:
        raise ValueError(f"spp and spp per pass must be >= 1, got {spp} and {spp_per_pass}")
    full, rest = divmod(spp, spp_per_pass)
    return [spp_per_pass] * full + ([rest] if rest else [])


def pass_seed(seed, index):
    """The 32-bit Mitsuba seed of pass ``index`` of a run with base seed ``seed`` (module doc)."""
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and pass index must be >= 0, got {seed} and {index}")
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)
    return int(state[0])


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
    sampler.set_samples_per_wavefront(spp)
    if int(sampler.sample_count()) != spp:
        raise SceneError(f"the scene's {type(sampler).__name__} sampler turns {spp} samples per "
                         f"pass into {sampler.sample_count()}; use an 'independent' sampler "
                         f"(or a pass size it accepts) for references")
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
    rgb = _to_rgb(mi, ray_weight * value, ray, True)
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


def accumulate(scene, integrator, spp, seed=0, spp_per_pass=None, sensor=0, start=None,
               on_pass=None):
    """Render ``spp`` samples per pixel in passes and return ``(sums, pass_seeds)``.

    ``integrator`` is anything :func:`make_integrator` takes. ``spp_per_pass`` defaults to
    :func:`default_spp_per_pass`. ``start`` (a :class:`MomentSums` from passes already done,
    e.g. a checkpoint) skips the passes it covers, which must be whole passes of this plan; the
    remaining passes use the seeds they would have had. ``on_pass(index, pass_sums, total_sums)``
    is called after each pass (progress, checkpoints).
    """
    w, h = _resolution(scene, sensor)
    spp_per_pass = int(spp_per_pass or default_spp_per_pass(w, h))
    plan = plan_passes(spp, spp_per_pass)
    check_box_filter(scene, sensor)
    integ = make_integrator(integrator)

    total = start if start is not None else MomentSums.zeros(h, w)
    done, first = 0, 0
    while first < len(plan) and done < total.count:
        done += plan[first]
        first += 1
    if done != total.count:
        raise ValueError(f"start holds {total.count} spp, not a whole number of passes of "
                         f"{spp_per_pass}")
    seeds = [pass_seed(seed, i) for i in range(len(plan))]
    for index in range(first, len(plan)):
        part = render_pass(scene, integ, plan[index], seeds[index], sensor)
        total = total.merge(part)
        if on_pass is not None:
            on_pass(index, part, total)
    return total, seeds


# --------------------------------------------------------------------------------------------
# Results


@dataclass
class Image:
    """A rendered image: ``mean`` (H x W x 3 float32), ``variance`` of the mean (same shape, or
    ``None``), and ``metadata`` (str -> JSON-able, ready for :func:`exrio.write_exr`)."""

    mean: np.ndarray
    variance: np.ndarray = None
    metadata: dict = field(default_factory=dict)
    sums: MomentSums = None

    def channels(self):
        """Channel dict for :func:`mitsuba_hintegral.exrio.write_exr`."""
        from .exrio import image_channels

        return image_channels(self.mean, self.variance)


def _prepare(scene, variant, resolution, params=None):
    """(scene, scene path or None, active variant); loads a path (with ``$name`` ``params``),
    applies a resolution."""
    import mitsuba as mi

    if not isinstance(scene, (str, os.PathLike)) and variant and variant != mi.variant():
        raise SceneError(f"the scene was loaded under variant {mi.variant()!r}, not "
                         f"{variant!r}; pass a scene file to switch variants")
    active = set_variant(variant)
    path = None
    if isinstance(scene, (str, os.PathLike)):
        path = os.fspath(scene)
        scene = load_scene(path, resolution, params)
    elif params:
        raise SceneError("scene parameters need a scene file, not a loaded scene")
    elif resolution is not None:
        set_resolution(scene, resolution)
    return scene, path, active


def _base_metadata(kind, scene, path, variant, label, spp, seed, sensor):
    import drjit as dr
    import mitsuba as mi

    import mitsuba_hintegral

    w, h = _resolution(scene, sensor)
    film = scene.sensors()[sensor].film()
    rfilter = film.rfilter()
    return {
        "kind": kind,
        "integrator": label,
        "spp": int(spp),
        "seed": int(seed),
        "variant": variant,
        "resolution": f"{w}x{h}",
        "rfilter": rfilter.class_name() if hasattr(rfilter, "class_name") else "",
        "scene": os.path.basename(path) if path else "<in-memory scene>",
        "scene_sha256": scene_sha256(path) if path else "",
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "hintegral_version": mitsuba_hintegral.__version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


_VARIANCE_NOTE = "var.* = unbiased per-pixel sample variance / spp (variance of the pixel mean)"


def render_reference(scene, spp, seed=0, spp_per_pass=None, integrator="path", max_depth=2,
                     variant=None, resolution=None, sensor=0, on_pass=None, params=None):
    """A Monte Carlo reference: per-pixel mean and variance of the mean, in passes.

    Parameters
    ----------
    scene : path or ``mi.Scene``
        A scene file (loaded after ``variant`` is set, with this package's plugins) or a
        loaded scene (then ``variant`` must be the active one; ``resolution`` resizes it in
        place).
    spp : int
        Total samples per pixel (>= 2).
    seed : int
        Base seed; pass ``i`` uses :func:`pass_seed` ``(seed, i)``.
    spp_per_pass : int, optional
        Samples per pixel per pass (default: :func:`default_spp_per_pass`), bounds memory.
    integrator, max_depth
        The estimator (default Mitsuba's ``path`` with ``max_depth = 2``: direct lighting).
    resolution : (width, height), optional
        Film size override.
    on_pass : callable, optional
        See :func:`accumulate`.
    params : dict, optional
        ``$name`` substitutions for a scene file (:func:`load_scene`).

    Returns
    -------
    Image
        ``mean``, ``variance`` (of the mean), ``sums`` (the mergeable :class:`MomentSums`) and
        ``metadata`` (spp, seeds, versions, scene hash, ...).
    """
    if int(spp) < 2:
        raise ValueError(f"a reference needs spp >= 2 for its variance, got {spp}")
    scene, path, active = _prepare(scene, variant, resolution, params)
    spec, label = _integrator_spec(integrator, max_depth)
    spp_per_pass = int(spp_per_pass or default_spp_per_pass(*_resolution(scene, sensor)))
    t0 = time.perf_counter()
    sums, seeds = accumulate(scene, spec if spec is not None else integrator, spp, seed,
                             spp_per_pass, sensor, on_pass=on_pass)
    seconds = time.perf_counter() - t0
    meta = _base_metadata("reference", scene, path, active, label, spp, seed, sensor)
    meta.update({
        "passes": len(seeds),
        "spp_per_pass": min(spp_per_pass, int(spp)),
        "pass_seeds": seeds,
        "variance": _VARIANCE_NOTE,
        "render_seconds": round(seconds, 3),
    })
    return Image(sums.mean().astype(np.float32), sums.variance_of_mean().astype(np.float32),
                 meta, sums)


def _rgb_channels(scene, image, sensor):
    """The R, G, B channels of a developed film tensor (rgb and rgba films; a luminance film's
    Y is repeated into R, G, B)."""
    bitmap = scene.sensors()[sensor].film().bitmap()
    struct = bitmap.struct_()
    names = [struct[i].name for i in range(len(struct))]
    if all(c in names for c in ("R", "G", "B")):
        return image[..., [names.index(c) for c in ("R", "G", "B")]]
    if "Y" in names and "X" not in names:  # luminance film (monochrome variants)
        return np.repeat(image[..., names.index("Y"), None], 3, axis=-1)
    raise SceneError(f"the film has channels {', '.join(names)}, not R, G, B; use "
                     f"pixel_format 'rgb' or 'rgba'")


def render(scene, integrator="hintegral", spp=None, seed=0, max_depth=2, variance=False,
           spp_per_pass=None, variant=None, resolution=None, sensor=0, params=None):
    """Render one image, by default with this package's analytic ``hintegral`` integrator.

    ``spp`` defaults to the scene's own sampler count (read before rendering and passed to
    ``mi.render`` explicitly). With ``variance=True`` the image is rendered like a reference
    (:func:`render_reference`: passes, box filter required, integrator must implement
    ``sample()``), so it carries its own per-pixel variance; useful for a z-test of an image
    whose pixels still vary with the sub-pixel position. Other arguments as for
    :func:`render_reference`; ``params`` are ``$name`` substitutions for a scene file. Returns
    an :class:`Image` (``variance`` ``None`` unless asked).
    """
    import mitsuba as mi

    scene, path, active = _prepare(scene, variant, resolution, params)
    spp = scene_spp(scene, sensor) if spp is None else int(spp)
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    if variance:
        result = render_reference(scene, spp, seed, spp_per_pass, integrator, max_depth,
                                  active, None, sensor)
        result.metadata["kind"] = "render"
        if path:
            result.metadata["scene"] = os.path.basename(path)
            result.metadata["scene_sha256"] = scene_sha256(path)
        return result

    spec, label = _integrator_spec(integrator, max_depth)
    integ = make_integrator(spec if spec is not None else integrator)
    t0 = time.perf_counter()
    image = np.array(mi.render(scene, integrator=integ, spp=spp, seed=int(seed),
                               sensor=sensor), dtype=np.float32)
    seconds = time.perf_counter() - t0
    mean = _rgb_channels(scene, image, sensor)
    meta = _base_metadata("render", scene, path, active, label, spp, seed, sensor)
    meta["render_seconds"] = round(seconds, 3)
    return Image(np.ascontiguousarray(mean), None, meta)
