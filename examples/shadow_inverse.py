"""Inverse rendering from a shadow: recover an occluder's position and rotation, and in a second
case a light's position, from a soft shadow, with ``shadows="exact"``'s exact shadow derivatives
against Mitsuba's ``prb_projective``.

Scene (:func:`build_scene`): a diffuse floor under a square ``area`` light, and between them a
``cube`` (Mitsuba's, 24 vertices); the camera sees neither the cube nor the light (a silhouette
in the image is a visibility discontinuity of the camera rays, which hintegral does not
differentiate; the script checks that neither is hit by a camera ray at the start and the true
pose). Two cases, each with its own unknowns (:data:`CASES`):

* ``occluder``: the cube's offset t (a 3-vector) and its rotation phi about the vertical axis
  through its centre; its vertex buffer is set each iteration as ``c + t + R_z(phi) (P0 - c)``;
* ``light``: the light's offset t, its ``to_world`` set as ``translate(t) @ M0`` (the shadow moves,
  and with it the covered part of the light, whose derivative with respect to the light's corners
  hintegral takes exactly; the unshadowed part's too).

Dr.Jit operations set the parameters, so the gradient reaches the unknowns. Target: ``path``
(max_depth 2) at ``--target-spp`` at the true pose (one image for both cases). The hintegral
image at the true pose is compared with it first (the package's acceptance rule); the script
stops if it fails. Each method then runs ``mi.ad.Adam`` from the case's start with the same
rates, schedule and iteration count, minimising the mean squared difference to the target:

* ``hintegral`` with ``shadows="exact"`` (1 spp), its render + loss + backward frozen by
  ``dr.freeze`` (the parameters set and Adam stepping outside), and the same as a plain loop;
* ``prb_projective`` (``guiding="none"``, max_depth 2) at each of ``--mc-spp``.

Parameter error: the largest displacement of a vertex (cube or light) between the estimate and
the truth, relative to its height above the floor. Each iteration (set the parameters, render,
backward, Adam step) is timed by wall clock after two untimed warm-up iterations per method.
"Time to 1 %" is the wall time after which the error stays <= 1 % to the end.

Writes ``<out>/shadow_inverse.png`` (parameter error against iteration and wall time, a row per
case), ``<out>/shadow_inverse.md`` (the tables) and the JSON (``benchmarks/results/shadow_inverse.json``
by default). Run: ``make shadow-inverse``; ``--quick`` is a smoke run for the tests.
"""
import argparse
import importlib.util
import json
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

CENTER = np.array([0.0, 0.3, 1.25])     # the cube's centre at the true pose
HALF = 0.18                             # its half side
LIGHT = (0.0, 0.3, 2.2, 0.3)            # light centre x, y, z and half side
LR_END = 0.02
BETA_2 = 0.9
THRESHOLD = 0.01

#: Per case: what moves, its start and true values, Adam's rates (the same for every method).
CASES = {
    "occluder": {"title": "a cube's offset and rotation about z",
                 "true": {"offset": (0.0, 0.0, 0.0), "phi": 0.0},
                 "init": {"offset": (0.12, -0.1, 0.06), "phi": 0.35},
                 "lr": {"offset": 0.01, "phi": 0.02}},
    "light": {"title": "the light's position",
              "true": {"offset": (0.0, 0.0, 0.0)},
              "init": {"offset": (0.15, -0.12, 0.1)},
              "lr": {"offset": 0.01}},
}


def _helpers():
    """time_to, mc_integrator, render_target of examples/inverse_rendering.py."""
    spec = importlib.util.spec_from_file_location(
        "inverse_rendering", os.path.join(os.path.dirname(os.path.abspath(__file__)), "inverse_rendering.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _mi():
    import mitsuba as mi
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    import mitsuba_hintegral  # noqa: F401  (registers hintegral, ttphong, ttarea)
    return mi


def build_scene(mi, res, occluder=True, light=True):
    T = mi.ScalarTransform4f
    lx, ly, lz, lh = LIGHT
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, -1.3, 0.9], target=[0, 0.35, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "floor": {"type": "rectangle", "to_world": T().scale([2.5, 2.5, 1]),
                   "bsdf": {"type": "diffuse", "reflectance": 0.6}}}
    if light:
        d["light"] = {"type": "rectangle",
                      "to_world": T().translate([lx, ly, lz]).rotate([1, 0, 0], 180).scale(lh),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [12.0] * 3}}}
    if occluder:
        d["occ"] = {"type": "cube", "bsdf": {"type": "diffuse", "reflectance": 0.5},
                    "to_world": T().translate(CENTER.tolist()).scale(HALF)}
    return mi.load_dict(d)


class Pose:
    """The ``occluder`` case: the cube's vertex buffer as a function of (offset t, angle phi)."""

    KEY = "occ.vertex_positions"
    case = CASES["occluder"]

    def __init__(self, mi, params):
        import drjit as dr
        self.mi, self.dr, self.params = mi, dr, params
        self.P0 = np.asarray(params[self.KEY], dtype=np.float64).reshape(-1, 3)
        Q = self.P0 - CENTER
        self.Qx, self.Qy, self.Qz = (mi.Float(Q[:, i]) for i in range(3))

    def vertices(self, offset, phi):
        dr, mi = self.dr, self.mi
        c, s = dr.cos(phi), dr.sin(phi)
        cx, cy, cz = (float(v) for v in CENTER)      # (numpy scalars would take over the sums)
        x = offset.x + cx + c * self.Qx - s * self.Qy
        y = offset.y + cy + s * self.Qx + c * self.Qy
        z = offset.z + cz + self.Qz
        return dr.ravel(mi.Point3f(x, y, z))

    def optimizer(self, init):
        mi = self.mi
        opt = mi.ad.Adam(lr=self.case["lr"]["offset"], beta_2=BETA_2)
        opt["offset"] = mi.Vector3f(*init["offset"])
        if "phi" in init:
            opt["phi"] = mi.Float(init["phi"])
        opt.set_learning_rate(dict(self.case["lr"]))
        return opt

    def apply(self, opt):
        self.params[self.KEY] = self.vertices(opt["offset"], opt["phi"])
        self.params.update()

    @staticmethod
    def state(opt):
        off = [float(opt["offset"][i][0]) for i in range(3)]
        return off, (float(opt["phi"][0]) if "phi" in opt else None)

    def error(self, opt):
        """Largest vertex displacement from the true pose over the cube's height."""
        off, phi = self.state(opt)
        c, s = math.cos(phi), math.sin(phi)
        Q = self.P0 - CENTER
        P = CENTER + off + np.c_[c * Q[:, 0] - s * Q[:, 1], s * Q[:, 0] + c * Q[:, 1], Q[:, 2]]
        return float(np.linalg.norm(P - self.P0, axis=1).max() / CENTER[2]), off, phi


class LightPose(Pose):
    """The ``light`` case: the light's ``to_world`` as a function of its offset t."""

    KEY = "light.to_world"
    case = CASES["light"]

    def __init__(self, mi, params):
        import drjit as dr
        self.mi, self.dr, self.params = mi, dr, params
        self.M0 = mi.AffineTransform4f(params[self.KEY])

    def apply(self, opt):
        self.params[self.KEY] = self.mi.AffineTransform4f().translate(opt["offset"]) @ self.M0
        self.params.update()

    def error(self, opt):
        """Every corner's displacement over the light's height (a translation moves them alike)."""
        off, _ = self.state(opt)
        return float(np.linalg.norm(off) / LIGHT[2]), off, None


POSES = {"occluder": Pose, "light": LightPose}


def optimise(mi, scene, target, integrator, spp, iterations, seed0=0, log=None, lr_end=LR_END,
             grad_sign=1.0, freeze=False, case="occluder"):
    """Adam from the case's start (:data:`CASES`); per iteration: loss, parameter error, the pose,
    wall seconds.
    ``grad_sign = -1`` ascends the loss (the tests' negative control). ``freeze``: the render,
    the loss and ``dr.backward`` as one ``dr.freeze`` function (recorded in the warm-up, then
    replayed; the vertices are set and Adam steps outside it)."""
    import drjit as dr
    params = mi.traverse(scene)
    pose = POSES[case](mi, params)
    spec = CASES[case]
    target_t = mi.TensorXf(np.asarray(target, dtype=np.float32))

    def render_loss(scene, integrator, target_t, seed):
        img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed)
        loss = dr.mean(dr.square(img[..., :3] - target_t).array)
        dr.backward(loss * grad_sign)
        return loss

    frozen = dr.freeze(render_loss, auto_opaque=False) if freeze else None

    def step(opt, it, do_step=True):
        pose.apply(opt)
        if frozen is not None:
            loss = frozen(scene, integrator, target_t, mi.UInt32(seed0 + 2 * (it + 1)))
        else:
            loss = render_loss(scene, integrator, target_t, seed0 + 2 * (it + 1))
        if do_step:
            f = lr_end ** (it / max(iterations - 1, 1))
            opt.set_learning_rate({k: v * f for k, v in spec["lr"].items()})
            opt.step()
        else:
            for k in spec["lr"]:
                dr.clear_grad(opt[k])
        dr.eval(*(opt[k] for k in spec["lr"]))
        value = float(loss[0])
        dr.sync_thread()
        return value

    t0 = time.perf_counter()
    warm = pose.optimizer(spec["init"])
    if frozen is not None:   # hintegral reads the scene's plan on the host once, outside
        pose.apply(warm)
        mi.render(scene, params, integrator=integrator, spp=spp)
    # warm-up, two untimed iterations for every method: the kernels compile; the frozen function
    # records at its first call and once more at its second (seen: n_recordings 2; why, not
    # traced), then replays
    for _ in range(2):
        step(warm, -1, do_step=False)
    compile_s = time.perf_counter() - t0
    opt = pose.optimizer(spec["init"])
    err, off, phi = pose.error(opt)
    rows = [{"it": 0, "time": 0.0, "loss": None, "err": err, "offset": off, "phi": phi}]
    elapsed = 0.0
    for it in range(iterations):
        t0 = time.perf_counter()
        loss = step(opt, it)
        elapsed += time.perf_counter() - t0
        err, off, phi = pose.error(opt)
        rows[-1]["loss"] = loss
        rows.append({"it": it + 1, "time": elapsed, "loss": None, "err": err, "offset": off, "phi": phi})
        if log and (it % 20 == 0 or it == iterations - 1):
            log(f"  iteration {it:4d}  {elapsed:7.2f} s  loss {loss:.3e}  err {err:.4f}  "
                f"t ({off[0]:+.4f}, {off[1]:+.4f}, {off[2]:+.4f})"
                + ("" if phi is None else f"  phi {phi:+.4f}"))
    pose.apply(pose.optimizer(spec["true"]))
    out = {"rows": rows, "compile_s": compile_s, "spp": spp}
    if frozen is not None:
        out["recordings"] = frozen.n_recordings
    return out


def out_of_view(mi, res):
    """No camera ray meets the cube or the light, at either case's start and the true pose: the
    depth image equals that of the floor alone."""
    integ = mi.load_dict({"type": "aov", "aovs": "z:depth"})
    bare = np.asarray(mi.render(build_scene(mi, res, occluder=False, light=False), integrator=integ, seed=3))
    for case, P in POSES.items():
        scene = build_scene(mi, res)
        pose = P(mi, mi.traverse(scene))
        for p in (CASES[case]["init"], CASES[case]["true"]):
            pose.apply(pose.optimizer(p))
            img = np.asarray(mi.render(scene, integrator=integ, seed=3))
            if not np.allclose(img, bare, rtol=1e-6, atol=0):
                return False
    return True


def plot(cases, path):
    """A row per case: the parameter error against iteration and against wall time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(cases), 2, figsize=(10, 4 * len(cases)), squeeze=False)
    for row, (case, runs) in zip(axes, cases.items()):
        for run in runs.values():
            rows = run["rows"]
            err = [r["err"] for r in rows]
            row[0].semilogy([r["it"] for r in rows], err, label=run["label"])
            row[1].semilogy([r["time"] for r in rows], err, label=run["label"])
        for ax, xl in zip(row, ("iteration", "wall time [s] (render + backward + Adam step)")):
            ax.axhline(THRESHOLD, color="k", lw=0.8, ls="--")
            ax.set_xlabel(xl)
            ax.set_ylabel("error (max vertex displacement / height)")
            ax.set_title(f"{case}: {CASES[case]['title']}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
        row[0].legend(fontsize=8)
    fig.suptitle("Recovering an occluder's pose, and a light's position, from a shadow (Adam, same rates)")
    fig.tight_layout()
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def summarise(runs, time_to):
    out = {}
    for name, run in runs.items():
        rows = run["rows"]
        stay, first = time_to(rows)
        n = len(rows) - 1
        out[name] = {"label": run["label"], "spp": run["spp"], "iterations": n, "to_1pct": stay,
                     "first_below_1pct": first, "final_error": rows[-1]["err"],
                     "min_error": min(r["err"] for r in rows), "total_s": rows[-1]["time"],
                     "per_iteration_s": rows[-1]["time"] / max(n, 1), "compile_s": run["compile_s"]}
    h = out["hintegral"]
    for name, m in out.items():
        if name != "hintegral" and h["to_1pct"] and m["to_1pct"]:
            m["speedup_to_1pct"] = m["to_1pct"]["time"] / h["to_1pct"]["time"]
    return out


def write_table(summaries, meta, path):
    fmt = lambda t: "not reached" if t is None else f"{t['time']:.2f} s (iteration {t['it']})"
    lines = ["# Inverse rendering from a shadow: hintegral (exact) against prb_projective", "",
             f"`{meta['command']}` on {meta['machine']} (load average at the start {meta['load']}).",
             f"Image {meta['res']}², target: `path` (max_depth 2) at {meta['target_spp']} spp; model "
             f"check at the true pose: hintegral vs target {'PASS' if meta['check_ok'] else 'FAIL'} "
             f"(z-test {100 * meta['check_z']:.2f} %, relative bias {meta['check_bias']:+.2e}).",
             f"Adam rates decaying to {meta['lr_end']:g}× by the last of {meta['iterations']} "
             f"iterations, β₂ = {BETA_2:g} (every method). Error: largest vertex displacement / its "
             "height above the floor. Time to 1 %: wall time after which the error stays ≤ 1 %."]
    for case, summary in summaries.items():
        spec = CASES[case]
        lines += ["", f"## {case}: {spec['title']}", "",
                  f"Start {spec['init']}, rates {spec['lr']}.", "",
                  "| method | spp / iteration | time per iteration | time to 1 % | first below 1 % | "
                  "final error | lowest error |", "|---|---|---|---|---|---|---|"]
        for s in summary.values():
            lines.append(f"| {s['label']} | {s['spp']} | {1e3 * s['per_iteration_s']:.0f} ms | "
                         f"{fmt(s['to_1pct'])} | {fmt(s['first_below_1pct'])} | {s['final_error']:.2%} | "
                         f"{s['min_error']:.2%} |")
        lines.append("")
        for name, m in summary.items():
            if name == "hintegral":
                continue
            if "speedup_to_1pct" in m and name.startswith("hintegral"):
                lines.append(f"{m['label']}: dr.freeze reaches 1 % {m['speedup_to_1pct']:.1f}× sooner.")
            elif "speedup_to_1pct" in m:
                lines.append(f"{m['label']}: hintegral (frozen) reaches 1 % **{m['speedup_to_1pct']:.1f}×** "
                             "sooner (target ≥ 10×).")
            else:
                lines.append(f"{m['label']}: no ratio (one of the two did not stay below 1 %; its "
                             f"lowest error {m['min_error']:.2%}).")
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(path, suffix=".md") as tmp:
        with open(tmp, "w") as f:
            f.write("\n".join(lines) + "\n")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--mc-spp", type=int, nargs="+", default=[4, 32, 128])
    ap.add_argument("--mc-integrator", default="prb_projective",
                    choices=("prb_projective", "direct_projective"))
    ap.add_argument("--target-spp", type=int, default=4096)
    ap.add_argument("--out", default=None, help="output folder (default: docs/, JSON in benchmarks/results/)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 24², 12 iterations, 4 spp")
    args = ap.parse_args(argv)
    lr_end = LR_END
    if args.quick:
        args.res, args.iterations, args.target_spp, args.mc_spp, lr_end = 24, 12, 1024, [4], 0.5
    out_dir, json_dir = ((args.out, args.out) if args.out else
                         (os.path.join(ROOT, "docs"), os.path.join(ROOT, "benchmarks", "results")))
    for d in (out_dir, json_dir):
        os.makedirs(d, exist_ok=True)
    mi = _mi()
    helpers = _helpers()
    log = (lambda s: print(s, flush=True))
    load = os.getloadavg()
    if not out_of_view(mi, args.res):
        raise SystemExit("the cube or the light is in view: its silhouette would be a discontinuity of the image")
    scene = build_scene(mi, args.res)
    # (16 passes each: a variance estimated from a few passes has heavy tails in the z-test)
    target, target_var, target_s = helpers.render_target(mi, scene, args.target_spp, passes=16)
    from mitsuba_hintegral.analysis.compare import compare
    exact = lambda: mi.load_dict({"type": "hintegral", "shadows": "exact"})
    integ = exact()
    stack = np.stack([np.array(mi.render(scene, integrator=integ, spp=16, seed=2000 + i),
                               dtype=np.float64)[..., :3] for i in range(16)])
    stats = compare(stack.mean(0), target, var_a=stack.var(0, ddof=1) / 16, var_b=target_var)
    log("hintegral (exact) at the true pose vs the path target:\n  " + "\n  ".join(stats.lines()))
    if not stats.ok:
        raise SystemExit("hintegral does not match the path target at the true pose")
    cases, summaries = {}, {}
    for case in args.cases:
        specs = [("hintegral", exact(), 1, "hintegral (exact shadows, dr.freeze)", True),
                 ("hintegral_plain", exact(), 1, "hintegral (exact shadows, not frozen)", False)]
        for spp in args.mc_spp:
            specs.append((f"{args.mc_integrator}_{spp}spp", helpers.mc_integrator(mi, args.mc_integrator),
                          spp, f"{args.mc_integrator} {spp} spp (Monte Carlo)", False))
        runs = {}
        for name, integ, spp, label, freeze in specs:
            log(f"[{case}] {label}, {args.iterations} iterations")
            # (a fresh scene per run: each starts from the same state, whatever the last left)
            runs[name] = optimise(mi, build_scene(mi, args.res), target, integ, spp, args.iterations,
                                  log=log, lr_end=lr_end, freeze=freeze, case=case)
            runs[name]["label"] = label
        cases[case] = runs
        summaries[case] = summarise(runs, helpers.time_to)
    import platform
    meta = {"command": "python examples/shadow_inverse.py " + " ".join(argv or sys.argv[1:]),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {mi.variant()}",
            "load": " ".join(f"{x:.1f}" for x in load), "res": args.res,
            "target_spp": args.target_spp, "target_s": target_s, "iterations": args.iterations,
            "cases": {c: CASES[c] for c in args.cases}, "lr_end": lr_end, "check_ok": bool(stats.ok),
            "check_z": stats.z_pass_fraction, "check_bias": stats.rel_bias}
    plot(cases, os.path.join(out_dir, "shadow_inverse.png"))
    lines = write_table(summaries, meta, os.path.join(out_dir, "shadow_inverse.md"))
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(os.path.join(json_dir, "shadow_inverse.json"), suffix=".json") as tmp:
        with open(tmp, "w") as f:
            json.dump({"meta": meta, "summary": summaries,
                       "runs": {c: {k: {"label": v["label"], "spp": v["spp"], "rows": v["rows"]}
                                    for k, v in runs.items()} for c, runs in cases.items()}}, f, indent=1)
    log("\n".join(lines))
    return summaries


if __name__ == "__main__":
    main()
