"""Gradient benchmark: reverse- and forward-mode ``hintegral`` derivatives vs the primal frame.

Scene ``scenes/plane_rect.xml`` at 512^2, 1 spp (llvm_ad_rgb, default ``shadows="residual"``).
Rows:

* ``primal``: ``mi.render`` evaluated, no gradients;
* ``backward:<set>``: ``mi.render`` with the parameters of ``<set>`` grad-enabled, then
  ``dr.backward`` of a weighted image sum (the primal frame is part of it, as in an optimisation
  step); sets: ``exponent`` (the ttphong floor's), ``diffuse`` (its diffuse_reflectance),
  ``geometry`` (a translation of the light rectangle's ``to_world``, which Mitsuba applies to its
  vertex buffer: the integrator's light-vertex path), ``all`` (those three, the
  specular_reflectance and the ttarea radiance at once);
* ``forward``: the same render, then ``dr.forward`` of the translation;
* ``frozen:primal``, ``frozen:backward:<set>``: the primal and the backward rows with the render
  (and the loss and ``dr.backward``) inside one ``dr.freeze`` function, recorded in the warm-up
  and replayed (parameters set and ``params.update()`` outside it, as in Mitsuba's frozen
  optimisation loops). A replay skips Python and Dr.Jit's tracing, which for the backward rows
  is most of the wall time; the kernels are the same, so these rows compare wall times.

Times are Dr.Jit kernel execution times (``dr.kernel_history()``, compilation excluded, after a
warm-up), minimum over ``reps``. Each row runs in its own process, the rows interleaved
round-robin (so machine load hits all alike); peak memory is that process' peak resident set size
minus its size after loading the scene (``resource.getrusage``), i.e. what the frame and its
derivative allocate. Ratios are against the primal row of the same run and the same code.
``--baseline DIR``: also time the package found in DIR (e.g. an export of an older commit,
``git archive <commit> | tar -x -C DIR``), interleaved with this one, as before/after rows.

Run: ``python benchmarks/grad_bench.py [--res 512] [--reps 3] [--rounds 2] [--baseline DIR]``;
writes ``benchmarks/results/grad.json``.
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


SETS = {"exponent": ("bsdf.exponent",), "diffuse": ("diffuse_reflectance.value",),
        "geometry": (),
        "all": ("bsdf.exponent", "diffuse_reflectance.value", "specular_reflectance.value",
                "emitter.radiance")}
MODES = (["primal"] + [f"backward:{k}" for k in SETS] + ["forward"]
         + ["frozen:primal"] + [f"frozen:backward:{k}" for k in SETS])


def row(mode, res, reps, package_root=None):
    """One row in this process: {kernel_s_min, wall_s_min, adjoint_s_min, peak_mb}."""
    if package_root:
        # ahead of the checkout, which _util.setup() puts on the path where it is missing
        sys.path.insert(0, _util.ROOT)
        sys.path.insert(0, package_root)
    dr, mi, mh = _util.setup()
    where = os.path.dirname(os.path.dirname(os.path.abspath(mh.__file__)))
    if where != os.path.abspath(package_root or _util.ROOT):
        raise RuntimeError(f"grad_bench: imported mitsuba_hintegral from {where}, "
                           f"not {package_root or _util.ROOT}")
    import numpy as np
    scene = mi.load_file(SCENE, res=res, spp=1)
    params = mi.traverse(scene)
    frozen = mode.startswith("frozen:")
    if frozen:
        mode = mode[len("frozen:"):]
    mode, _, which = mode.partition(":")
    suffixes = SETS[which] if which else ()
    keys = [k for k in params.keys() if k.endswith(suffixes)] if suffixes else []
    moves = mode == "forward" or which in ("geometry", "all")
    light = [k[: -len("emitter.radiance")] for k in params.keys()
             if k.endswith("emitter.radiance")][0] + "to_world"
    T0 = mi.Transform4f(params[light])
    W = mi.TensorXf(np.random.default_rng(0).uniform(0.5, 1.5, (res, res, 3)).astype(np.float32))
    dr.eval(W)
    base = _rss_mb()

    def render_backward(scene, W):
        img = mi.render(scene, params, spp=1, seed=1, seed_grad=2)
        loss = dr.sum((img * W).array)
        dr.backward(loss)
        return loss

    if frozen:
        mi.render(scene, params, spp=1, seed=1)   # hintegral reads its plan outside dr.freeze
        render_frozen = dr.freeze(lambda scene: mi.render(scene, params, spp=1, seed=1),
                                  auto_opaque=False)
        backward_frozen = dr.freeze(render_backward, auto_opaque=False)

    def step():
        if mode == "primal":
            if frozen:
                return render_frozen(scene), None
            return mi.render(scene, params, spp=1, seed=1), None
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        for k in keys if mode == "backward" else []:   # forward: one direction, the translation
            dr.enable_grad(params[k])
        if moves:
            params[light] = mi.Transform4f().translate(mi.Vector3f(0.3, 0.5, 0.2) * theta) @ T0
        params.update()
        if frozen:
            loss = backward_frozen(scene, W)
            return [dr.grad(theta)] + [dr.grad(params[k]) for k in keys], loss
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
    ap.add_argument("--baseline", help="a directory holding an older mitsuba_hintegral package")
    ap.add_argument("--row", help=argparse.SUPPRESS)
    ap.add_argument("--package-root", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.row:
        print(json.dumps(row(args.row, args.res, args.reps, args.package_root)))
        return
    codes = {"this": None}
    if args.baseline:
        codes["baseline"] = os.path.abspath(args.baseline)
    # the baseline (an older package) cannot be frozen: its frozen rows are left out
    modes = {c: [m for m in MODES if c == "this" or not m.startswith("frozen:")] for c in codes}
    results = {c: {m: [] for m in modes[c]} for c in codes}
    for _ in range(args.rounds):
        for m in MODES:
            for c, root in codes.items():
                if m not in modes[c]:
                    continue
                cmd = [sys.executable, __file__, "--row", m, "--res", str(args.res), "--reps", str(args.reps)]
                r = subprocess.run(cmd + (["--package-root", root] if root else []),
                                   capture_output=True, text=True, check=True)
                results[c][m].append(json.loads(r.stdout.strip().splitlines()[-1]))
    out = {"machine": _util.machine(), "res": args.res, "baseline": args.baseline,
           "command": " ".join(["python", "benchmarks/grad_bench.py"] + sys.argv[1:]), "codes": {}}
    for c in codes:
        best = {m: {k: min(x[k] for x in v) for k in v[0]} for m, v in results[c].items()}
        p = best["primal"]
        fp = best["frozen:primal"]["wall_s_min"] if "frozen:primal" in best else None
        out["codes"][c] = {"rows": best,
                           "frozen_wall_ratio_over_frozen_primal": {
                               m: best[m]["wall_s_min"] / fp for m in modes[c] if m.startswith("frozen:")},
                           "wall_ratio_over_primal": {
                               m: best[m]["wall_s_min"] / p["wall_s_min"] for m in modes[c]},
                           "ratio_over_primal_kernel": {m: best[m]["kernel_s_min"] / p["kernel_s_min"] for m in modes[c]},
                           "ratio_derivative_over_primal_kernel": {
                               m: best[m]["derivative_kernel_s_min"] / p["kernel_s_min"] for m in modes[c]},
                           "peak_mb": {m: best[m]["peak_mb"] for m in modes[c]}}
    _util.write_json(os.path.join(_util.RESULTS, "grad.json"), out)
    for c in codes:
        print(f"[{c}]")
        d = out["codes"][c]
        for m in modes[c]:
            b = d["rows"][m]
            print(f"  {m:26s} kernel {b['kernel_s_min'] * 1e3:8.1f} ms (derivative part "
                  f"{b['derivative_kernel_s_min'] * 1e3:8.1f} ms)  {d['ratio_over_primal_kernel'][m]:5.2f}x primal  "
                  f"wall {b['wall_s_min']:6.2f} s  peak +{b['peak_mb']:7.1f} MB")


if __name__ == "__main__":
    main()
