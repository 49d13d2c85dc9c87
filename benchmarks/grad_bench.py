"""Gradient benchmark: reverse- and forward-mode ``hintegral`` derivatives vs the primal frame.

Scene ``scenes/plane_rect.xml`` at 512^2, 1 spp (llvm_ad_rgb), every differentiable kind enabled at
once: the ttphong floor's ``exponent``, ``diffuse_reflectance``, ``specular_reflectance``, the
ttarea ``radiance`` and a translation of the light rectangle (its ``to_world``). Rows:

* ``primal``: ``mi.render`` evaluated, no gradients;
* ``backward``: ``mi.render`` with the parameters grad-enabled, then ``dr.backward`` of a weighted
  image sum (the primal frame is part of it, as in an optimisation step); the derivative part is
  the ``dr.backward`` kernels alone;
* ``forward``: the same render, then ``dr.forward`` of the translation.

Times are Dr.Jit kernel execution times (``dr.kernel_history()``, compilation excluded, after a
warm-up), minimum over ``reps``. Each row runs in its own process, the rows interleaved
round-robin (so machine load hits all alike); peak memory is that process' peak resident set size
minus its size after loading the scene (``resource.getrusage``), i.e. what the frame and its
derivative allocate. Ratios are against the primal row of the same run.

Run: ``python benchmarks/grad_bench.py [--res 512] [--reps 3]``; writes
``benchmarks/results/grad.json``.
"""
import argparse
import json
import os
import resource
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SCENE = os.path.join(_util.ROOT, "scenes", "plane_rect.xml")


def _rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def row(mode, res, reps):
    """One row in this process: {kernel_s_min, wall_s_min, adjoint_s_min, peak_mb}."""
    dr, mi, mh = _util.setup()
    import numpy as np
    scene = mi.load_file(SCENE, res=res, spp=1)
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith(("bsdf.exponent", "diffuse_reflectance.value",
                                                    "specular_reflectance.value", "emitter.radiance"))]
    light = [k[: -len("emitter.radiance")] for k in keys if k.endswith("emitter.radiance")][0] + "to_world"
    T0 = mi.Transform4f(params[light])
    W = mi.TensorXf(np.random.default_rng(0).uniform(0.5, 1.5, (res, res, 3)).astype(np.float32))
    dr.eval(W)
    base = _rss_mb()

    def step():
        if mode == "primal":
            return mi.render(scene, params, spp=1, seed=1), None
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        for k in keys if mode == "backward" else []:   # forward: one direction, the translation
            dr.enable_grad(params[k])
        params[light] = mi.Transform4f().translate(mi.Vector3f(0.3, 0.5, 0.2) * theta) @ T0
        params.update()
        img = mi.render(scene, params, spp=1, seed=1, seed_grad=2)
        loss = dr.sum((img * W).array)
        dr.eval(loss)
        dr.sync_thread()
        part["render"] = sum(x["execution_time"] for x in dr.kernel_history()) / 1e3
        if mode == "backward":
            dr.backward(loss)
            out = [dr.grad(theta)] + [dr.grad(params[k]) for k in keys]
        else:
            dr.forward(theta)
            out = [dr.grad(img)]
        return out, loss

    stats = []
    part = {}
    for i in range(reps + 1):
        part["render"] = 0.0
        dr.sync_thread()
        dr.kernel_history()
        t0 = __import__("time").perf_counter()
        out, loss = step()
        dr.eval(out)
        dr.sync_thread()
        wall = __import__("time").perf_counter() - t0
        hist = dr.kernel_history()
        k = sum(x["execution_time"] for x in hist) / 1e3
        if i > 0:   # (render + derivative, derivative alone, wall)
            stats.append((k + part["render"], k if mode != "primal" else 0.0, wall))
        for kk in keys:
            dr.disable_grad(params[kk])
        params[light] = T0
        params.update()
    return {"kernel_s_min": min(s[0] for s in stats), "derivative_kernel_s_min": min(s[1] for s in stats),
            "wall_s_min": min(s[2] for s in stats), "peak_mb": _rss_mb() - base}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--row", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.row:
        print(json.dumps(row(args.row, args.res, args.reps)))
        return
    modes = ["primal", "backward", "forward"]
    results = {m: [] for m in modes}
    for _ in range(args.rounds):
        for m in modes:
            r = subprocess.run([sys.executable, __file__, "--row", m, "--res", str(args.res),
                                "--reps", str(args.reps)], capture_output=True, text=True, check=True)
            results[m].append(json.loads(r.stdout.strip().splitlines()[-1]))
    best = {m: {k: min(x[k] for x in v) for k in v[0]} for m, v in results.items()}
    p = best["primal"]
    out = {"machine": _util.machine(), "res": args.res,
           "rows": best, "ratio_backward_over_primal_kernel": best["backward"]["kernel_s_min"] / p["kernel_s_min"],
           "ratio_forward_over_primal_kernel": best["forward"]["kernel_s_min"] / p["kernel_s_min"],
           "ratio_adjoint_over_primal_kernel": best["backward"]["derivative_kernel_s_min"] / p["kernel_s_min"],
           "ratio_backward_over_primal_wall": best["backward"]["wall_s_min"] / p["wall_s_min"],
           "peak_mb": {m: best[m]["peak_mb"] for m in modes},
           "command": " ".join(["python", "benchmarks/grad_bench.py"] + sys.argv[1:])}
    _util.write_json(os.path.join(_util.RESULTS, "grad.json"), out)
    for m in modes:
        print(f"{m:9s} kernel {best[m]['kernel_s_min'] * 1e3:8.1f} ms (derivative part "
              f"{best[m]['derivative_kernel_s_min'] * 1e3:8.1f} ms)  wall {best[m]['wall_s_min']:6.2f} s  "
              f"peak +{best[m]['peak_mb']:7.1f} MB")
    print(f"backward / primal: kernel {out['ratio_backward_over_primal_kernel']:.2f}x "
          f"(adjoint alone {out['ratio_adjoint_over_primal_kernel']:.2f}x), "
          f"wall {out['ratio_backward_over_primal_wall']:.2f}x; forward / primal: kernel "
          f"{out['ratio_forward_over_primal_kernel']:.2f}x")


if __name__ == "__main__":
    main()
