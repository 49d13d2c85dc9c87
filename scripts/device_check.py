"""Short check that the package runs unchanged in a CUDA variant (for a machine with a GPU).

Runs in the given variant (default ``cuda_ad_rgb``):

1. the kernel against the stored mpmath reference (tests/data/kernel_reference.npz):
   Float32 inputs at tol 1e-5 and Float64 inputs at tol 1e-6, max relative error must be <= tol;
2. every shipped scene rendered analytically (``hintegral``) and compared with its stored
   path-traced reference (tests/references/*.exr) by the regression criteria
   (:attr:`mitsuba_hintegral.analysis.compare.Stats.ok`: >= 99.75 % of pixels in the 4 sigma
   z-test, bias within the combined SE + 1e-3, no non-finite pixel);
3. the time of a 512^2 analytic frame of scenes/plane_rect.xml (kernel time, after warm-up).

Prints one line per check and exits 1 if any fails. Run: ``python scripts/device_check.py
[--variant cuda_ad_rgb]`` (``--variant llvm_ad_rgb`` runs the same checks on the CPU).
"""
import argparse
import glob
import os
import sys
import time

import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, ROOT)


def kernel_check(mi, mh):
    d = np.load(os.path.join(ROOT, "tests", "data", "kernel_reference.npz"))
    ok = True
    for T, dt, tol in ((mi.Float, np.float32, 1e-5), (mi.Float64, np.float64, 1e-6)):
        b2 = np.where(d["horizon"], dt(np.pi / 2), d["beta2"]).astype(dt)
        got = np.array(mh.L(T(d["n"].astype(dt)), T(d["alpha"].astype(dt)),
                            T(d["beta1"].astype(dt)), T(b2), tol=tol)).astype(np.float64)
        R = d["L"]
        tiny = np.abs(R) < 1e-30
        rel = np.where(tiny, np.abs(got - R), np.abs(got / np.where(tiny, 1, R) - 1))
        passed = bool(np.all(np.isfinite(got)) and rel.max() <= tol)
        ok &= passed
        print(f"kernel {T.__name__:8s} tol {tol:.0e}: max rel. err {rel.max():.2e} "
              f"over {len(R)} points  {'PASS' if passed else 'FAIL'}")
    return ok


OCCLUDED = ("ball_over_floor", "box_two_lights", "coloured_lights", "light_hides_light", "shelf",
            "star_slot", "metal_ball")  # as tests/test_regression.py OCCLUDED


def scene_checks(reference, compare, exrio):
    ok = True
    for ref_path in sorted(glob.glob(os.path.join(ROOT, "tests", "references", "*.exr"))):
        name = os.path.splitext(os.path.basename(ref_path))[0]
        ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(ref_path)[0])
        h, w = ref_mean.shape[:2]
        scene = reference.load_scene(os.path.join(ROOT, "scenes", name + ".xml"), resolution=(w, h),
                                     params={"sampler": "stratified"})
        # the scenes with occluders as in tests/test_regression.py: 16 shadow samples, and the
        # bias bound from both images' standard error (the analytic one carries shadow noise)
        occluded = name in OCCLUDED
        img = reference.render(scene, integrator={"type": "hintegral",
                                                  "shadow_samples": 16 if occluded else 1},
                               spp=256, variance=True)
        st = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
        passed = bool(st.ok)  # the package's acceptance rule (analysis.compare.Stats.ok)
        ok &= passed
        print(f"scene  {name:16s}: z-pass {100 * st.z_pass_fraction:7.3f} %  bias {st.rel_bias:+.2e}  "
              f"{'PASS' if passed else 'FAIL'}")
        del scene
    return ok


def frame_time(mi, dr):
    scene = mi.load_file(os.path.join(ROOT, "scenes", "plane_rect.xml"), res=512)
    integ = mi.load_dict({"type": "hintegral"})
    best = float("inf")
    for i in range(4):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        t = time.perf_counter()
        img = mi.render(scene, integrator=integ, spp=1, seed=i)
        dr.eval(img)
        dr.sync_thread()
        wall = time.perf_counter() - t
        kt = sum(k["execution_time"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT)
        if i:
            best = min(best, kt)
    print(f"render plane_rect 512^2, 1 spp: {best:.2f} ms kernel time (last wall {wall:.3f} s)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="cuda_ad_rgb")
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi
    try:
        mi.set_variant(args.variant)
    except Exception as e:  # no such variant / no GPU
        print(f"device_check: cannot use variant {args.variant}: {e}")
        return 2
    import mitsuba_hintegral as mh
    from mitsuba_hintegral import reference
    from mitsuba_hintegral.analysis import compare
    from mitsuba_hintegral.io import exrio
    print(f"variant {mi.variant()}, mitsuba {mi.__version__}, drjit {dr.__version__}")
    ok = kernel_check(mi, mh)
    ok &= scene_checks(reference, compare, exrio)
    frame_time(mi, dr)
    print("ALL PASS" if ok else "SOME CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
