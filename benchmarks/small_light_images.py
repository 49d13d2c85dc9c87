"""Floor mean of small distant lights: ``hintegral`` against Mitsuba's ``path`` (docs/design.md §10).

Setups (issue 11): a floor (filling the view, so that pixel antialiasing adds no noise to the mean) under one ttarea square (side 0.02 at height 100; side 0.006 at
height 30), facing down, radiance scaled so the floor is ~1. ``path`` (max_depth 2) samples so
small a light by area with almost no noise; its standard error is printed. Run with the package
of the checkout to measure (``PYTHONPATH=<checkout> python benchmarks/small_light_images.py``).
"""
import os
import sys

import numpy as np

SETUPS = [("side 0.02 at 100", 0.01, 100.0), ("side 0.006 at 30", 0.003, 30.0)]


def scene_dict(mi, half, height, bsdf):
    E = (2 * half) ** 2 / height ** 2          # irradiance per unit radiance (about)
    return {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -5, 3], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(40), "bsdf": bsdf},
        "light": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().look_at(origin=[0.3, 0.2, height], target=[0.3, 0.2, 0],
                                                             up=[0, 1, 0]) @ mi.ScalarTransform4f().scale(half),
                  "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": [2.0 / E] * 3}}},
    }


def main():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitsuba_hintegral  # noqa: F401
    print(f"package: {os.path.dirname(mitsuba_hintegral.__file__)}")
    bsdfs = {"diffuse": {"type": "ttphong", "diffuse_reflectance": {"type": "rgb", "value": [0.5] * 3},
                         "specular_reflectance": 0.0, "exponent": 1.0},
             "ttphong n=50": {"type": "ttphong", "diffuse_reflectance": {"type": "rgb", "value": [0.5] * 3},
                              "specular_reflectance": 0.3, "exponent": 50.0}}
    print(f"{'setup':18s} {'bsdf':13s} {'hintegral':>10s} {'path':>10s} {'rel diff':>10s} {'path SE':>9s}")
    for label, half, height in SETUPS:
        for bname, bsdf in bsdfs.items():
            scene = mi.load_dict(scene_dict(mi, half, height, bsdf), parallel=False)
            a = np.array(mi.render(scene, integrator=mi.load_dict({"type": "hintegral", "hide_emitters": True}),
                                   spp=64, seed=1), dtype=np.float64)
            path = mi.load_dict({"type": "path", "max_depth": 2, "hide_emitters": True})
            imgs = [np.array(mi.render(scene, integrator=path, spp=256, seed=10 + s), dtype=np.float64)
                    for s in range(4)]
            means = np.array([im.mean() for im in imgs])
            p = means.mean()
            se = means.std(ddof=1) / np.sqrt(len(means)) / p
            print(f"{label:18s} {bname:13s} {a.mean():10.6f} {p:10.6f} {a.mean() / p - 1:+10.2e} {se:9.1e}",
                  flush=True)
            del scene


if __name__ == "__main__":
    sys.exit(main())
