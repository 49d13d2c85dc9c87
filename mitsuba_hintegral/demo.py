"""``make demo``: the demo scene rendered analytically and with Mitsuba's path tracer, compared.

Writes to ``demo-out/`` (or the folder given as the first argument):

* ``analytic.exr`` -- ``hintegral`` (with per-pixel variance of its pixel-footprint integration),
* ``path.exr``     -- Mitsuba's ``path`` integrator (max_depth=2) with per-pixel variance,
* ``side_by_side.png`` -- analytic | path | |difference| (tone-mapped), and the comparison numbers.

Run: ``python -m mitsuba_hintegral.demo [OUTDIR] [--scene SCENE.xml] [--res N] [--spp N]``.
"""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_SCENE = os.path.join(HERE, "..", "scenes", "plane_rect.xml")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="hintegral-demo", description=__doc__.splitlines()[0])
    ap.add_argument("outdir", nargs="?", default="demo-out")
    ap.add_argument("--scene", default=DEFAULT_SCENE)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=256, help="path tracer samples per pixel")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    args = ap.parse_args(argv)

    from . import reference
    reference.set_variant(args.variant)
    from .analysis import compare, figures
    from .io import exrio

    os.makedirs(args.outdir, exist_ok=True)
    res = (args.res, args.res)
    print(f"scene {os.path.relpath(args.scene)} at {args.res}x{args.res}, variant {args.variant}")

    t = time.time()
    analytic = reference.render(args.scene, integrator="hintegral", spp=16, variance=True, resolution=res)
    ta = time.time() - t
    t = time.time()
    traced = reference.render_reference(args.scene, spp=args.spp, seed=1, resolution=res)
    tp = time.time() - t

    files = {"analytic": os.path.join(args.outdir, "analytic.exr"), "path": os.path.join(args.outdir, "path.exr")}
    exrio.write_exr(files["analytic"], analytic.channels(), analytic.metadata)
    exrio.write_exr(files["path"], traced.channels(), traced.metadata)
    png = os.path.join(args.outdir, "side_by_side.png")
    figures.write_side_by_side(png, analytic.mean, traced.mean)

    stats = compare.compare(analytic.mean, traced.mean, var_a=analytic.variance, var_b=traced.variance)
    print(f"analytic (hintegral, 16 spp for pixel antialiasing): {ta:6.2f} s (incl. kernel compilation)")
    print(f"path tracer (path, max_depth=2, {args.spp} spp):       {tp:6.2f} s")
    print("analytic vs path:")
    for line in stats.lines():
        print("  " + line)
    print("wrote " + ", ".join(os.path.relpath(p) for p in (*files.values(), png)))
    return 0 if stats.ok else 1


if __name__ == "__main__":
    sys.exit(main())
