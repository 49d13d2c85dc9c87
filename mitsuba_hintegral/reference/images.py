"""Rendered images with metadata: a Monte Carlo reference, or a single render.

:func:`render_reference` renders a reference in passes (:func:`~.passes.accumulate`) and returns
its per-pixel mean and variance of the mean; :func:`render` renders one image, by default with
the analytic ``hintegral`` integrator. Both return an :class:`Image` whose metadata comes from
:func:`image_metadata`, the one place that describes an image (also used by
:func:`mitsuba_hintegral.reference.job.run_reference`). ``mi.render`` returns an unevaluated
tensor (converting it to numpy evaluates it).
"""
import contextlib
import datetime
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import HIntegralError, ParameterError, SceneError, root_cause
from ..io.exrio import image_channels
from .integrators import integrator_spec, make_integrator
from .passes import accumulate, default_spp_per_pass, pass_seed
from .sampling import MomentSums
from .scene import (check_box_filter, film_size, load_scene, scene_sha256, scene_spp,
                    set_resolution, set_variant)

__all__ = ["VARIANCE_NOTE", "Image", "image_metadata", "plugin_errors", "render_reference",
           "render"]

#: What the ``var.*`` channels of an image hold (stored in its metadata).
VARIANCE_NOTE = "var.* = unbiased per-pixel sample variance / spp (variance of the pixel mean)"


@dataclass
class Image:
    """A rendered image: ``mean`` (H x W x 3 float32), ``variance`` of the mean (same shape, or
    ``None``), and ``metadata`` (str -> JSON-able, ready for :func:`mitsuba_hintegral.io.exrio.write_exr`)."""

    mean: np.ndarray
    variance: np.ndarray = None
    metadata: dict = field(default_factory=dict)
    sums: MomentSums = None

    def channels(self):
        """Channel dict for :func:`mitsuba_hintegral.io.exrio.write_exr`."""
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


def image_metadata(kind, scene, path, variant, label, spp, seed, sensor, render_seconds,
                   spp_per_pass=None, **extra):
    """The metadata of an image (str -> JSON-able, ready for :func:`~mitsuba_hintegral.io.exrio.write_exr`).

    ``kind`` is ``'reference'`` or ``'render'``; ``path`` the scene file (``None`` for an
    in-memory scene); ``label`` the integrator's description. With ``spp_per_pass`` the image was
    rendered in passes with per-pixel variance: the pass count, pass size, pass seeds and what
    the ``var.*`` channels hold are recorded too. ``extra`` entries are added last.
    """
    import drjit as dr
    import mitsuba as mi

    import mitsuba_hintegral

    w, h = film_size(scene, sensor)
    film = scene.sensors()[sensor].film()
    rfilter = film.rfilter()
    meta = {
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
    if spp_per_pass is not None:
        passes = -(-int(spp) // int(spp_per_pass))
        meta.update({
            "passes": passes,
            "spp_per_pass": min(int(spp_per_pass), int(spp)),
            "pass_seeds": [pass_seed(seed, i) for i in range(passes)],
            "variance": VARIANCE_NOTE,
        })
    meta["render_seconds"] = round(float(render_seconds), 3)
    meta.update(extra)
    return meta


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
        raise ParameterError(f"a reference needs spp >= 2 for its variance, got {spp}")
    scene, path, active = _prepare(scene, variant, resolution, params)
    return _in_passes("reference", scene, path, active, spp, seed, spp_per_pass, integrator,
                      max_depth, sensor, on_pass)


def _in_passes(kind, scene, path, active, spp, seed, spp_per_pass, integrator, max_depth,
               sensor, on_pass=None):
    """An :class:`Image` with per-pixel variance, rendered in passes (:func:`accumulate`)."""
    spec, label = integrator_spec(integrator, max_depth)
    spp_per_pass = int(spp_per_pass or default_spp_per_pass(*film_size(scene, sensor)))
    t0 = time.perf_counter()
    with plugin_errors():
        sums, _ = accumulate(scene, spec if spec is not None else integrator, spp, seed,
                             spp_per_pass, sensor, on_pass=on_pass)
    meta = image_metadata(kind, scene, path, active, label, spp, seed, sensor,
                          time.perf_counter() - t0, spp_per_pass)
    return Image(sums.mean().astype(np.float32), sums.variance_of_mean().astype(np.float32),
                 meta, sums)


@contextlib.contextmanager
def plugin_errors():
    """Re-raise an :class:`~mitsuba_hintegral.errors.HIntegralError` that a plugin raised inside
    ``mi.render`` (which wraps it, :func:`~mitsuba_hintegral.errors.root_cause`) as itself, so
    that callers see the user error and not Dr.Jit's wrapper; anything else propagates as is."""
    try:
        yield
    except Exception as e:
        cause = root_cause(e)
        if cause is not e and isinstance(cause, HIntegralError):
            raise cause from None
        raise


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
    whose pixels still vary with the sub-pixel position. ``variance='auto'`` (what
    ``hintegral render`` does) means True for the analytic ``hintegral`` integrator, whose
    per-pixel variance is its pixel-sampling variance and costs as much as the render itself,
    when the film has a box filter and ``spp >= 2``; otherwise False, with the reason in the
    metadata's ``variance_skipped``. Other arguments as for :func:`render_reference`;
    ``params`` are ``$name`` substitutions for a scene file. Returns an :class:`Image`
    (``variance`` ``None`` unless rendered with it).
    """
    import mitsuba as mi

    scene, path, active = _prepare(scene, variant, resolution, params)
    spp = scene_spp(scene, sensor) if spp is None else int(spp)
    if spp < 1:
        raise ParameterError(f"spp must be >= 1, got {spp}")
    skipped = None
    if isinstance(variance, str):
        if variance != "auto":
            raise ParameterError(f"variance must be True, False or 'auto', got {variance!r}")
        variance, skipped = _auto_variance(scene, integrator, spp, sensor)
    if variance:
        return _in_passes("render", scene, path, active, spp, seed, spp_per_pass, integrator,
                          max_depth, sensor)

    spec, label = integrator_spec(integrator, max_depth)
    integ = make_integrator(spec if spec is not None else integrator)
    t0 = time.perf_counter()
    with plugin_errors():
        image = np.array(mi.render(scene, integrator=integ, spp=spp, seed=int(seed),
                                   sensor=sensor), dtype=np.float32)
    seconds = time.perf_counter() - t0
    mean = _rgb_channels(scene, image, sensor)
    meta = image_metadata("render", scene, path, active, label, spp, seed, sensor, seconds)
    if skipped:
        meta["variance_skipped"] = skipped
    return Image(np.ascontiguousarray(mean), None, meta)


def _auto_variance(scene, integrator, spp, sensor):
    """``(variance, why not)`` for ``variance='auto'``: ``(True, None)`` for the analytic
    integrator where its variance can be had, ``(False, reason)`` where it cannot, ``(False,
    None)`` for other integrators."""
    spec, _ = integrator_spec(integrator, None)
    if spec is None or spec["type"] != "hintegral":
        return False, None
    if spp < 2:
        return False, f"{spp} spp: the per-pixel variance needs at least 2"
    try:
        check_box_filter(scene, sensor)
    except SceneError:
        name = scene.sensors()[sensor].film().rfilter().class_name()
        return False, (f"the film's rfilter is {name}, the per-pixel variance needs 'box' "
                       f"(add <rfilter type=\"box\"/> to the film)")
    return True, None
