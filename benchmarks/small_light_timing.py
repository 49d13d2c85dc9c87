"""Render time before/after the small-light formulation (docs/design.md §10), interleaved.

Each row is one fresh process (``--child``) rendering a scene analytically with one checkout's
package (the frame's kernel time, ``dr.kernel_history()``, minimum of ``--reps`` after a warm-up,
compilation excluded); rows alternate old, new, old, new, ... so that machine load hits both
alike. Scenes: ``plane_rect.xml`` at 512^2 (``render_bench.py``'s scene) and ``small_light.xml``.

Run (the old package from a clean export of the base commit):

    git archive <base> | tar -x -C /tmp/hint-old
    PYTHONPATH=$PWD python benchmarks/small_light_timing.py --old /tmp/hint-old
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SCENES = ("plane_rect", "small_light")


def child(args):
    sys.path.append(HERE)          # after PYTHONPATH: the package comes from the checkout given
    import _util
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(_util.VARIANT)
    import mitsuba_hintegral as mh
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    from mitsuba_hintegral import reference
    scene = reference.load_scene(os.path.join(ROOT, "scenes", args.scene + ".xml"),
                                 resolution=(args.res, args.res))
    stats, _ = _util.time_kernel(lambda: mi.render(scene, spp=args.spp, seed=3), args.reps)
    print(json.dumps({"package": os.path.dirname(mh.__file__), "kernel_s": stats["kernel_s_min"]}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="root of the old checkout (its package is imported from there)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--scene", default="plane_rect")
    args = ap.parse_args(argv)
    if args.child:
        return child(args)
    if not args.old:
        ap.error("--old is required")
    times = {(v, s): [] for v in ("old", "new") for s in SCENES}
    for r in range(args.rounds):
        for s in SCENES:
            for v, root in (("old", args.old), ("new", ROOT)):
                env = dict(os.environ, PYTHONPATH=os.path.abspath(root))
                out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", "--scene", s,
                                      "--res", str(args.res), "--spp", str(args.spp), "--reps", str(args.reps)],
                                     env=env, capture_output=True, text=True, check=True)
                row = json.loads(out.stdout.strip().splitlines()[-1])
                times[(v, s)].append(row["kernel_s"])
                print(f"round {r} {s:12s} {v}: {row['kernel_s']:.3f} s  ({row['package']})", flush=True)
    print(f"\n{'scene':12s} {'old (s)':>9s} {'new (s)':>9s} {'new/old':>8s}   (median of {args.rounds} rounds, "
          f"{args.res}^2, {args.spp} spp)")
    for s in SCENES:
        o, n = statistics.median(times[("old", s)]), statistics.median(times[("new", s)])
        print(f"{s:12s} {o:9.3f} {n:9.3f} {n / o:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
