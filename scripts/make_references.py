"""Regenerate the Monte Carlo reference EXRs in tests/references/ (one per shipped scene).

Each reference is Mitsuba's ``path`` integrator (max_depth = 2, i.e. direct lighting, nothing
of this package but the BSDF/emitter plugins the scene uses), rendered in passes with distinct
seeds, with the per-pixel variance of the mean; stored as half-float mean + float32 variance +
metadata (spp, seeds, versions, scene hash). The regression tests (tests/render/test_regression.py)
compare fresh analytic renders against them.

The shipped scenes declare their pixel sampler as ``$sampler`` with default ``multijitter``
(for analytic renders, docs/design.md §2.11); the references are rendered with
``sampler=independent`` instead (recorded as the metadata's ``sampler``): their per-pixel
variance is the sample variance / N, exact only for independent samples (docs/design.md §7.1),
and ``multijitter`` would round most pass sizes (455 spp per pass at 96²) to another count.

Run: ``make references`` (or ``python scripts/make_references.py [--spp N] [--res N] [SCENE ...]``).
"""
import argparse
import glob
import os
import sys
import time

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
RES = 96
SPP = {"default": 16384, "grazing_n2000": 65536, "strip_n200": 32768}
#: ``$name`` substitutions for the references (see the module docstring).
PARAMS = {"sampler": "independent"}


def _params(path):
    """:data:`PARAMS` for a scene file that declares ``$sampler``, else ``{}``."""
    with open(path, encoding="utf-8") as f:
        return dict(PARAMS) if '<default name="sampler"' in f.read() else {}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", help="scene files (default: scenes/*.xml)")
    ap.add_argument("--spp", type=int, default=None, help="override the samples per pixel")
    ap.add_argument("--res", type=int, default=RES)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)

    sys.path.insert(0, ROOT)
    from mitsuba_hintegral import reference
    reference.set_variant("llvm_ad_rgb")
    from mitsuba_hintegral.io import exrio

    scenes = args.scenes or sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))
    out_dir = os.path.join(ROOT, "tests", "references")
    os.makedirs(out_dir, exist_ok=True)
    for path in scenes:
        name = os.path.splitext(os.path.basename(path))[0]
        spp = args.spp or SPP.get(name, SPP["default"])
        t = time.time()
        img = reference.render_reference(path, spp=spp, seed=args.seed, resolution=(args.res, args.res),
                                         params=_params(path))
        img.metadata["regenerate"] = "make references"
        img.metadata["sampler"] = _params(path).get("sampler", "the scene's")
        out = os.path.join(out_dir, name + ".exr")
        exrio.write_exr(out, img.channels(), img.metadata)
        print(f"{name:20s} {spp:6d} spp  {time.time() - t:6.1f} s  -> {os.path.relpath(out, ROOT)}", flush=True)


if __name__ == "__main__":
    main()
