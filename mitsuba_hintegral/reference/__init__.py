"""The Monte Carlo reference tooling: references with per-pixel variance, in passes, resumable
and distributable (docs/design.md §7).

Modules, one concern each:

* :mod:`.scene` -- the variant, loading a scene file (with its ``$name`` parameters and a film
  size), the scene's hashes, the box-filter requirement;
* :mod:`.integrators` -- an integrator from a plugin name, a dict or an object;
* :mod:`.sampling` -- one pass traced sample by sample and summed in float64
  (:class:`MomentSums`), deterministic;
* :mod:`.moments` -- a film-based RGB moment integrator for ``mi.render``;
* :mod:`.passes` -- pass plans, pass seeds, the pass loop;
* :mod:`.images` -- :class:`Image`, its metadata, :func:`render_reference` and :func:`render`;
* :mod:`.checkpoint`, :mod:`.job`, :mod:`.distributed`, :mod:`.progress` -- a resumable reference
  run (``hintegral reference``), on this machine or a Dask cluster.

Imports the renderer (:mod:`mitsuba_hintegral.render`, through the plugins) and
:mod:`mitsuba_hintegral.io`; nothing below imports this package.
"""
from .images import VARIANCE_NOTE, Image, image_metadata, render, render_reference
from .integrators import integrator_spec, make_integrator
from .moments import rgb_moment_integrator
from .passes import MAX_LANES_PER_PASS, accumulate, default_spp_per_pass, pass_seed, plan_passes
from .sampling import MomentSums, render_pass, sums_of_samples, trace_samples
from .scene import (DEFAULT_VARIANT, assets_sha256, check_box_filter, film_size, load_scene,
                    scene_assets, scene_sha256, scene_spp, set_resolution, set_variant)

__all__ = [
    "VARIANCE_NOTE", "Image", "image_metadata", "render", "render_reference", "integrator_spec",
    "make_integrator", "rgb_moment_integrator", "MAX_LANES_PER_PASS", "accumulate",
    "default_spp_per_pass", "pass_seed", "plan_passes", "MomentSums", "render_pass",
    "sums_of_samples", "trace_samples", "DEFAULT_VARIANT", "assets_sha256", "check_box_filter",
    "film_size", "load_scene", "scene_assets", "scene_sha256", "scene_spp", "set_resolution",
    "set_variant",
]
