"""``hintegral demo``: the demo scene rendered analytically and with Mitsuba's path tracer, compared.

Writes to ``demo-out/`` (or the folder given with ``-o``):

* ``analytic.exr`` -- ``hintegral`` (with per-pixel variance of its pixel-footprint integration),
* ``path.exr``     -- Mitsuba's ``path`` integrator (max_depth=2) with per-pixel variance,
* ``side_by_side.png`` -- analytic | path | 8·|difference| (one tone map,
  :func:`mitsuba_hintegral.analysis.figures.display`), and prints the comparison numbers.

The scene is one of the package's shipped scenes (:func:`scenes_dir`), so the demo runs from an
installed wheel in any folder: ``hintegral demo [-o DIR] [--scene NAME|PATH] [--res N] [--spp N]``.
"""
import importlib.resources
import os
import re
import time
from pathlib import Path

DEFAULT_SCENE = "plane_rect.xml"


def scenes_dir():
    """The folder of the shipped scenes (XML files and ``meshes/``) as a real path.

    Installed, they are package data under ``mitsuba_hintegral/scenes/`` (mapped from the
    repository's top-level ``scenes/`` by pyproject.toml); in a source checkout that is not
    installed as a wheel the repository's ``scenes/`` itself is used.
    """
    installed = importlib.resources.files("mitsuba_hintegral") / "scenes"
    if installed.is_dir():
        return Path(os.fspath(installed))
    return Path(__file__).resolve().parent.parent / "scenes"


def shipped_scene(name):
    """The path of shipped scene ``name`` (``'plane_rect'`` or ``'plane_rect.xml'``), or ``name``
    itself when it names an existing file."""
    if os.path.isfile(name):
        return os.fspath(name)
    return os.fspath(scenes_dir() / (name if name.endswith(".xml") else name + ".xml"))


def path_params(scene_path):
    """``{'sampler': 'independent'}`` for a scene file with a ``$sampler`` default, else ``{}``:
    the path-traced image's substitutions.

    The shipped scenes default to ``multijitter``: the analytic image's only error is pixel
    antialiasing, which a stratified sampler cuts much faster than 1/sqrt(spp)
    (``benchmarks/sampler_bench.py``, docs/design.md §2.11), so the analytic render uses the
    scene's own sampler. The path-traced image is rendered with independent samples, for which
    its per-pixel variance (sample variance / N) is exact (docs/design.md §7.1); the analytic
    image's variance, computed the same way from stratified samples, over-estimates its error,
    which keeps the comparison conservative.
    """
    with open(scene_path, encoding="utf-8") as f:
        text = f.read()
    return {"sampler": "independent"} if re.search(r'<default\s+name="sampler"', text) else {}


def run(outdir="demo-out", scene=DEFAULT_SCENE, res=256, spp=256, variant="llvm_ad_rgb"):
    """Render the demo into ``outdir`` and print the comparison; returns 0 when the analytic
    image passes the acceptance rule against the path-traced one
    (:attr:`mitsuba_hintegral.analysis.compare.Stats.ok`), else 1."""
    # (imported here, not at the top: startup time of ``hintegral`` for the other subcommands)
    from . import reference
    from .analysis import compare, figures
    from .io import exrio

    reference.set_variant(variant)
    scene_path = shipped_scene(scene)
    os.makedirs(outdir, exist_ok=True)
    resolution = (res, res)
    print(f"scene {os.path.basename(scene_path)} at {res}x{res}, variant {variant}")

    t = time.time()
    analytic = reference.render(scene_path, integrator="hintegral", spp=16, variance=True,
                                resolution=resolution)
    ta = time.time() - t
    t = time.time()
    traced = reference.render_reference(scene_path, spp=spp, seed=1, resolution=resolution,
                                        params=path_params(scene_path))
    tp = time.time() - t

    files = {"analytic": os.path.join(outdir, "analytic.exr"),
             "path": os.path.join(outdir, "path.exr")}
    exrio.write_exr(files["analytic"], analytic.channels(), analytic.metadata)
    exrio.write_exr(files["path"], traced.channels(), traced.metadata)
    png = os.path.join(outdir, "side_by_side.png")
    figures.write_side_by_side(png, analytic.mean, traced.mean)

    stats = compare.compare(analytic.mean, traced.mean, var_a=analytic.variance,
                            var_b=traced.variance)
    print(f"analytic (hintegral, 16 spp for pixel antialiasing): {ta:6.2f} s (incl. kernel compilation)")
    print(f"path tracer (path, max_depth=2, {spp} spp):       {tp:6.2f} s")
    print("analytic vs path:")
    for line in stats.lines():
        print("  " + line)
    print("wrote " + ", ".join(os.path.relpath(p) for p in (*files.values(), png)))
    return 0 if stats.ok else 1
