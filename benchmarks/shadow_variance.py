"""Per-sample variance of the shadow estimators over penumbra and umbra pixels (docs/design.md §8).

    python benchmarks/shadow_variance.py [SCENE] [--spp N]

For one occluded scene (default ball_over_floor) at its reference's resolution: the per-pixel
variance of one sample (variance of the mean x spp, from the repository's own
``reference.render(variance=True)``, independent sampler), averaged over all pixels, the penumbra
pixels (as in shadow_bench.py) and the umbra pixels (R <= 0.01 U), for ``hintegral`` with
shadows none / residual / ratio and for ``path`` (max_depth 2). Not part of ``make bench``.

    python benchmarks/shadow_variance.py [SCENE ...] --rmse [--spp 16,64] [--seeds 4]

instead gives the relative RMSE of the default ``hintegral`` (residual, the scene's own
``multijitter`` sampler) against the stored ``path`` reference, its noise subtracted as in
shadow_bench.py, pooled over ``--seeds`` independent renders, image and penumbra: the figure for
comparing two versions of the shadow term (run it once with each checkout on PYTHONPATH).
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402


def rmse(mi, name, spps, seeds):
    """Relative RMSE of the default hintegral against the stored reference (module docstring)."""
    import shadow_bench
    path, ref, var, pen = shadow_bench.scene_reference(name)
    w = ref.shape[1]
    scene = mi.load_file(path, res=w, spp=1)
    integ = mi.load_dict({"type": "hintegral"})
    for spp in spps:
        a, b = [], []
        for s in range(seeds):
            img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=1000 * s + spp),
                           dtype=np.float64)[..., :3]
            d2 = (img - ref) ** 2
            a.append(d2.mean() - var.mean())
            b.append(d2[pen].mean() - var[pen].mean())
        print(f"{name:18s} spp {spp:4d}: rel. RMSE image {np.sqrt(max(np.mean(a), 0)) / ref.mean():.4f}"
              f"  penumbra {np.sqrt(max(np.mean(b), 0)) / ref[pen].mean():.4f}", flush=True)
    del scene, integ


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="*", default=["ball_over_floor"])
    ap.add_argument("--spp", default="64")
    ap.add_argument("--rmse", action="store_true")
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args(argv)
    _, mi, mh = _util.setup()
    print(f"package: {mh.__file__}")
    if args.rmse:
        for name in args.scene:
            rmse(mi, name, [int(s) for s in args.spp.split(",")], args.seeds)
        return
    args.scene, args.spp = args.scene[0], int(args.spp)
    import shadow_bench
    from mitsuba_hintegral import reference
    from mitsuba_hintegral.io import exrio
    path = os.path.join(_util.ROOT, "scenes", args.scene + ".xml")
    ref, var_ref = exrio.image_arrays(exrio.read_exr(
        os.path.join(_util.ROOT, "tests", "references", args.scene + ".exr"))[0])
    h, w = ref.shape[:2]
    unsh = reference.render(path, integrator={"type": "hintegral", "shadows": "none"}, spp=256,
                            resolution=(w, h), params={"sampler": "stratified"}).mean
    pen = shadow_bench.penumbra_mask(ref, var_ref, unsh)
    umb = (ref.mean(axis=2) <= 0.01 * unsh.mean(axis=2)) & (unsh.mean(axis=2) > 0)
    print(f"{args.scene}: {pen.sum()} penumbra, {umb.sum()} umbra pixels of {pen.size}")
    for label, integ in (("hintegral none", {"type": "hintegral", "shadows": "none"}),
                         ("hintegral residual", {"type": "hintegral"}),
                         ("hintegral ratio", {"type": "hintegral", "shadows": "ratio"}),
                         ("path", "path")):
        img = reference.render(path, integrator=integ, spp=args.spp, resolution=(w, h), variance=True)
        v = img.variance * args.spp
        print(f"{label:20s} per-sample variance: all {v.mean():.3e}  penumbra {v[pen].mean():.3e}  "
              f"umbra {v[umb].mean() if umb.any() else float('nan'):.3e}")


if __name__ == "__main__":
    main()
