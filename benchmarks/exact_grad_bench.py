"""Shadow-geometry derivatives of ``shadows="exact"`` (occluder and light): their cost against the
primal frame.

Scene ``scenes/plate_hole.xml`` (an open plate with a star-shaped hole between a rectangle light
and a glossy floor) at ``--res``² (512 by default), 1 spp, rendered by
``hintegral`` with ``shadows="exact"``. Rows, interleaved round-robin in one process (so
machine load hits all alike), each the minimum over ``--reps`` after a warm-up:

* ``primal``: ``mi.render``, no gradients;
* ``backward``: the plate's ``vertex_positions`` = P0 + theta d (a translation), ``mi.render``,
  then ``dr.backward`` of a weighted image sum: the render and its reverse pass, as in an
  optimisation step;
* ``forward``: the same render, then ``dr.forward(theta)``;
* ``light_backward``: the light's ``to_world`` translated by theta d instead, render + backward
  (the unshadowed part's derivative and the covered part's with respect to the light's corners).

Times: Dr.Jit kernel execution (``dr.kernel_history()``) and wall clock (tracing included; these
rows are not frozen). The run sets Dr.Jit's log level to warnings and records
whether anything was printed on stderr (the benchmark runs itself in a subprocess for that).
Ratios are against the primal row of the same run. Writes
``benchmarks/results/exact_grad.json``; run: ``python benchmarks/exact_grad_bench.py [--res
512] [--reps 3] [--rounds 2]``.
"""
import argparse
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SCENE = os.path.join(_util.ROOT, "scenes", "plate_hole.xml")
MODES = ("primal", "backward", "forward", "light_backward")


def _rows(res, reps, rounds):
    dr, mi, _ = _util.setup()
    dr.set_log_level(dr.LogLevel.Warn)
    import numpy as np
    scene = mi.load_file(SCENE, res=res, spp=1)
    integ = mi.load_dict({"type": "hintegral", "shadows": "exact"})
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("vertex_positions") and dr.width(params[k]) > 12][0]
    P0 = mi.Float(params[key])
    d = mi.Float(np.tile([0.3, 0.2, 0.1], dr.width(P0) // 3))
    lkey = next(k.split(".emitter.")[0] + ".to_world" for k in params.keys() if ".emitter." in k)
    M0 = mi.AffineTransform4f(params[lkey])
    W = mi.TensorXf(np.random.default_rng(0).uniform(0.5, 1.5, (res, res, 3)).astype(np.float32))
    dr.eval(P0, d, W)

    def step(mode):
        if mode == "primal":
            img = mi.render(scene, params, integrator=integ, seed=1)
            dr.eval(img)
            return img
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        if mode == "light_backward":
            params[lkey] = mi.AffineTransform4f().translate(mi.Vector3f(0.3, 0.2, 0.1) * theta) @ M0
        else:
            params[key] = P0 + theta * d
        params.update()
        img = mi.render(scene, params, integrator=integ, seed=1, seed_grad=2)
        if mode != "forward":
            dr.backward(dr.sum((img * W).array))
            out = dr.grad(theta)
        else:
            dr.forward(theta)
            out = dr.grad(img)
        dr.eval(out)
        params[key] = P0
        params[lkey] = M0
        params.update()
        return out

    times = {m: [] for m in MODES}
    for m in MODES:                       # warm-up: compile every kernel once
        step(m)
    for _ in range(rounds):
        for m in MODES:
            for _ in range(reps):
                dr.sync_thread()
                dr.kernel_history()
                t0 = time.perf_counter()
                step(m)
                dr.sync_thread()
                wall = time.perf_counter() - t0
                k = sum(x["execution_time"] for x in dr.kernel_history()) / 1e3
                times[m].append((k, wall))
    out = {m: {"kernel_s_min": min(t[0] for t in v), "wall_s_min": min(t[1] for t in v)}
           for m, v in times.items()}
    for m in MODES[1:]:
        out[m]["kernel_ratio"] = out[m]["kernel_s_min"] / out["primal"]["kernel_s_min"]
        out[m]["wall_ratio"] = out[m]["wall_s_min"] / out["primal"]["wall_s_min"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        import json
        print("RESULT " + json.dumps(_rows(args.res, args.reps, args.rounds)))
        return
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--res", str(args.res),
           "--reps", str(args.reps), "--rounds", str(args.rounds)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(r.stderr[-3000:])
    import json
    rows = json.loads(next(line for line in r.stdout.splitlines() if line.startswith("RESULT "))[7:])
    result = {"machine": _util.machine(), "scene": "scenes/plate_hole.xml", "res": args.res,
              "spp": 1, "reps": args.reps, "rounds": args.rounds, "rows": rows,
              "stderr_empty": r.stderr.strip() == "", "stderr": r.stderr[:2000]}
    _util.write_json(os.path.join(_util.ROOT, "benchmarks", "results", "exact_grad.json"), result)
    p = rows["primal"]
    print(f"primal {1e3 * p['kernel_s_min']:.1f} ms kernel, {1e3 * p['wall_s_min']:.0f} ms wall")
    for m in MODES[1:]:
        q = rows[m]
        print(f"{m}: {1e3 * q['kernel_s_min']:.1f} ms kernel ({q['kernel_ratio']:.2f}x), "
              f"{1e3 * q['wall_s_min']:.0f} ms wall ({q['wall_ratio']:.2f}x)")
    print("stderr empty:", result["stderr_empty"])


if __name__ == "__main__":
    main()
