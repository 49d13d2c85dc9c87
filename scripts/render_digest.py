"""Renders every shipped scene at a fixed seed and stores the images, for "no behaviour change"
checks across a refactor: run it at two commits and compare the files bit for bit.

    python scripts/render_digest.py OUT.npz            # render (llvm_ad_rgb, small films)
    python scripts/render_digest.py --compare A.npz B.npz

Each scene is rendered by ``hintegral`` with every ``shadows`` mode and both kernels (``arc``,
``paper``), plus a reverse-mode gradient of the image sum with respect to every differentiable
parameter of one scene per feature (materials, light geometry). Besides the images it records how
many kernels each render launched and how many distinct kernels that was, and each launch's size
(operations, inputs, outputs, width), so that a refactor which makes Dr.Jit trace more (or other)
kernels shows up as well.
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
    """(launches, distinct kernels) of the renders since the last call, and the launches' sizes
    (operation, input and output counts, width), sorted (box_two_lights' gradient pass launched
    two small kernels in either order from run to run). Distinct kernels are counted by
    those sizes, not by hash: Dr.Jit specializes a kernel on whether each input pointer is
    aligned, and the small copy kernels that read numpy buffers (``jit._owned``, scene loading)
    get one of two or three hashes at random, so that the number of distinct hashes of one
    commit varied by up to 2 from run to run."""
    hist = dr.kernel_history()
    launches = [h for h in hist if str(h.get("type", "")).endswith("JIT")]
    sizes = sorted((h["operation_count"], h["input_count"], h["output_count"], h["size"]) for h in launches)
    return np.array([len(launches), len(set(sizes))]), np.array(sizes, dtype=np.int64).reshape(-1, 4)


def _gradients(p, keys):
    """The gradients of ``keys`` by names that do not depend on the process: a parameter of an
    object without an id is keyed ``object_<address>`` by ``mi.traverse``, so those are named by
    their suffix and their rank among the parameters with that suffix (by value, then gradient)."""
    import drjit as dr

    out, anon = {}, {}
    for key in keys:
        g = np.array(dr.grad(p[key]), dtype=np.float32)
        if key.startswith("object_"):
            suffix = key.split(".", 1)[1]
            value = np.array(p[key], dtype=np.float32).tobytes()
            anon.setdefault(suffix, []).append((value, g.tobytes(), g))
        else:
            out[key] = g
    for suffix, items in anon.items():
        for rank, (_, _, g) in enumerate(sorted(items, key=lambda t: t[:2])):
            out[f"object#{rank}.{suffix}"] = g
    return out


def render_all(out):
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    # one worker thread: the reverse pass scatter-adds the lanes' gradients into each parameter
    # with float atomics, whose order (and so the gradients' last bits, e.g. box_two_lights'
    # diffuse_reflectance by up to 8e-6) varied from run to run with several threads
    dr.set_thread_count(1)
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
            data[f"{name}/{k}/kernels"], data[f"{name}/{k}/kernel_sizes"] = _kernels(dr)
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
            for key, g in _gradients(p, keys).items():
                data[f"{name}/grad/{key}"] = g
            data[f"{name}/grad/kernels"], data[f"{name}/grad/kernel_sizes"] = _kernels(dr)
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
