"""Renders every shipped scene at a fixed seed and stores the images, for "no behaviour change"
checks across a refactor: run it at two commits and compare the files bit for bit.

    python scripts/render_digest.py OUT.npz            # render (llvm_ad_rgb, small films)
    python scripts/render_digest.py --compare A.npz B.npz

Each scene is rendered by ``hintegral`` with every ``shadows`` mode and both kernels (``arc``,
``paper``), plus a reverse-mode gradient of the image sum with respect to every differentiable
parameter of one scene per feature (materials, light geometry). Besides the images it records how
many kernels each render launched and how many distinct kernels that was, so that a refactor
which makes Dr.Jit trace more (or other) kernels shows up as well.
"""
import argparse
import glob
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE = (24, 16)
SPP = 4
CONFIGS = [
    {"shadows": "none"},
    {"shadows": "residual", "shadow_samples": 2},
    {"shadows": "ratio"},
    {"shadows": "none", "method": "paper", "tol": 1e-3},
]
GRAD_SCENES = ("plane_rect", "sphere_tilted", "small_light", "box_two_lights")


def _scenes():
    return sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml"))
                  + glob.glob(os.path.join(ROOT, "tests", "scenes", "*.xml")))


def _kernels(dr):
    hist = dr.kernel_history()
    launches = [h for h in hist if str(h.get("type", "")).endswith("JIT")]
    return len(launches), len({h["hash"] for h in launches})


def render_all(out):
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    import mitsuba_hintegral  # noqa: F401
    from mitsuba_hintegral import reference

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    data = {}
    for path in _scenes():
        name = os.path.splitext(os.path.basename(path))[0]
        for k, cfg in enumerate(CONFIGS):
            scene = reference.load_scene(path, resolution=SIZE)
            integ = mi.load_dict({"type": "hintegral", **cfg})
            dr.kernel_history()
            img = mi.render(scene, integrator=integ, spp=SPP, seed=7)
            data[f"{name}/{k}"] = np.array(img, dtype=np.float32)
            data[f"{name}/{k}/kernels"] = np.array(_kernels(dr))
            print(f"{name} config {k}: mean {data[f'{name}/{k}'].mean():.6g}", flush=True)
        if name in GRAD_SCENES:
            scene = reference.load_scene(path, resolution=SIZE)
            integ = mi.load_dict({"type": "hintegral", "shadows": "none"})
            p = mi.traverse(scene)
            keys = [key for key in p.keys()
                    if key.endswith(("exponent.value", "reflectance.value", "radiance.value",
                                     "vertex_positions"))]
            for key in keys:
                dr.enable_grad(p[key])
            p.update()
            dr.kernel_history()
            img = mi.render(scene, p, integrator=integ, spp=SPP, seed=7)
            dr.backward(dr.sum(img, axis=None))
            for key in keys:
                data[f"{name}/grad/{key}"] = np.array(dr.grad(p[key]), dtype=np.float32)
            data[f"{name}/grad/kernels"] = np.array(_kernels(dr))
            print(f"{name} gradients of {len(keys)} parameters", flush=True)
    tmp = out + ".tmp.npz"
    np.savez_compressed(tmp, **data)
    os.replace(tmp, out)


def compare(a, b):
    A, B = np.load(a), np.load(b)
    bad = 0
    for key in sorted(set(A.files) | set(B.files)):
        if key not in A.files or key not in B.files:
            print(f"MISSING {key}")
            bad += 1
            continue
        x, y = A[key], B[key]
        if x.shape != y.shape or x.tobytes() != y.tobytes():
            diff = np.max(np.abs(x.astype(np.float64) - y)) if x.shape == y.shape else "shape"
            print(f"DIFFERS {key}: {x.ravel()[:4] if key.endswith('kernels') else ''} "
                  f"{y.ravel()[:4] if key.endswith('kernels') else ''} max |diff| {diff}")
            bad += 1
    print(f"{len(A.files)} entries, {bad} differ")
    return 1 if bad else 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"))
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if not args.out:
        ap.error("give OUT.npz or --compare A B")
    render_all(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
