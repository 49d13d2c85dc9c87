"""Inverse rendering with analytic gradients against Mitsuba's Monte Carlo gradients.

Recovers three unknowns of a scene from one target image:

* the floor's ttphong ``exponent`` n (optimised as log n, so that one Adam step size suits it),
* the floor's ``specular_reflectance`` k_s (a scalar),
* the position of the light: a 3-vector offset t added to the light mesh's vertices each
  iteration (``vertex_positions = ravel(P0 + t)``, Dr.Jit ops, so the gradient reaches t).

Scene (built here, :func:`build_scene`): a glossy ttphong floor (k_d = 0.25 known) and a diffuse
back wall under a flat quad light (stock ``area`` emitter on a two-triangle mesh), seen by a
camera that keeps the light out of view (a light's silhouette in the image is a visibility
discontinuity, which hintegral does not differentiate, docs/design.md §9.3). Nothing occludes the light
from any visible point, so ``hintegral`` with ``shadows="none"`` is exact for this scene: its
image equals the expectation of a path tracer's, and its gradients are those of the exact image
(noise-free apart from the pixel-footprint jitter).

Target: Mitsuba's ``path`` integrator (``max_depth = 2``, direct lighting) at ``--target-spp``
samples per pixel at the true parameters, rendered in passes so that each pixel's variance is
known. Before optimising, the hintegral image at the true parameters is compared with the target
by ``mitsuba_hintegral.analysis.compare`` (the package's acceptance rule); the example stops if
it fails, since the comparison would then be meaningless.

Optimisation, run for each method from the same initial guess with the same ``mi.ad.Adam`` learning rates
and iteration count:

* ``hintegral``: ``mi.render(scene, params, integrator=hintegral, spp=--spp)`` + ``dr.backward``;
* Monte Carlo: Mitsuba's path-replay integrators. ``prb`` itself detaches the light sample's position
  (it differentiates radiance and materials, not emitter geometry: its gradient with respect to
  the light offset is zero), so the Monte Carlo run uses ``--mc-integrator`` (default
  ``prb_projective``, Mitsuba's PRB with projective sampling of the light's silhouette, what a
  Mitsuba user has to use to move a light) with ``guiding="none"`` (:func:`mc_integrator`),
  once for each of ``--mc-spp`` samples per pixel (default 4, 32 and 128: how many samples a
  user spends per iteration is their choice, so the comparison is made at several).

Loss: mean squared difference to the target image. Parameter error (the same for both):

    err = max(|n - n*| / n*, |k_s - k_s*| / k_s*, |t - t*| / h),

h the light's height above the floor (the light-to-surface distance). Every iteration (setting
the parameters, render, backward, Adam step, all kernels finished) is timed by wall clock after
one untimed warm-up iteration per method (JIT compilation excluded; Dr.Jit caches kernels).
"Time to 1 %" is the wall time after which the error stays <= 1 % to the end of the run (the
first crossing is reported too). Seeds are fixed, so a run is reproducible up to timing.

Writes ``<out>/inverse_rendering.png`` (2 x 2: loss and parameter error against iteration and
against wall time), ``<out>/inverse_rendering.md`` (the table) and the JSON (every number;
``benchmarks/results/inverse_rendering.json`` by default). Run: ``make inverse``;
``--quick`` is a smoke run (tiny image, few iterations) for the tests. Measurements and their
discussion: docs/design.md §9.6.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

# Ground truth and the initial guess.
TRUE = {"exponent": 40.0, "ks": 0.5, "offset": (0.0, 0.0, 0.0)}
INIT = {"exponent": 12.0, "ks": 0.25, "offset": (0.3, -0.25, 0.2)}
KD = 0.25                      # the floor's diffuse reflectance (known)
RADIANCE = 10.0                # the light's radiance (known)
LIGHT_Z = 1.2                  # the light's height above the floor: h of the parameter error
LIGHT_RECT = (-0.4, 0.4, 1.65, 2.15)   # x0, x1, y0, y1 of the light quad at the true position
KS_RANGE = (0.01, 1.0 - KD)    # k_d + k_s <= 1
# Adam learning rates per unknown (the same for both methods).
LR = {"log_n": 0.08, "ks": 0.02, "offset": 0.02}
# Schedule (the same for both): rates decay exponentially to LR_END of their start by the last
# iteration, so that Adam settles (and a noisy gradient's jitter shrinks).
LR_END = 0.02
BETA_2 = 0.9     # Adam's second-moment decay (the same for both; 0.999 stalled in the valley)
THRESHOLD = 0.01


def _mi():
    import mitsuba as mi
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    import mitsuba_hintegral  # noqa: F401  (registers hintegral, ttphong, ttarea)
    return mi


def light_mesh(mi):
    """A flat two-triangle quad at height LIGHT_Z emitting downwards (flat shaded: no vertex
    normals, docs/design.md §5.10)."""
    import drjit as dr
    x0, x1, y0, y1 = LIGHT_RECT
    props = mi.Properties()
    props["emitter"] = mi.load_dict({"type": "area",
                                     "radiance": {"type": "rgb", "value": [RADIANCE] * 3}})
    mesh = mi.Mesh("light", 4, 2, has_vertex_normals=False, has_vertex_texcoords=False,
                   props=props)
    p = mi.traverse(mesh)
    p["vertex_positions"] = dr.ravel(mi.Point3f([x0, x1, x1, x0], [y0, y0, y1, y1], [LIGHT_Z] * 4))
    p["faces"] = dr.ravel(mi.Vector3u([0, 0], [2, 3], [1, 2]))   # normal -z
    p.update()
    return mesh


def build_scene(mi, res):
    """The scene at the true parameters (module docstring)."""
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 44,
                   "to_world": T().look_at(origin=[0, -2.2, 3.0], target=[0, 0.4, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "floor": {"type": "rectangle", "to_world": T().scale([2.5, 2.5, 1]),
                  "bsdf": {"type": "ttphong", "exponent": TRUE["exponent"],
                           "specular_reflectance": TRUE["ks"], "diffuse_reflectance": KD}},
        "wall": {"type": "rectangle",
                 "to_world": T().translate([0, 2.4, 1.25]).rotate([1, 0, 0], 90).scale([2.5, 1.25, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": 0.5}},
        "light": light_mesh(mi),
    })


def render_target(mi, scene, spp, passes, seed=1000):
    """``path`` (max_depth 2) at ``spp`` samples per pixel in ``passes`` passes: (mean, variance of
    the mean), float64 H x W x 3, and the seconds it took."""
    integ = mi.load_dict({"type": "path", "max_depth": 2})
    per = max(1, spp // passes)
    t0 = time.perf_counter()
    imgs = [np.array(mi.render(scene, integrator=integ, spp=per, seed=seed + i),
                     dtype=np.float64)[..., :3] for i in range(passes)]
    seconds = time.perf_counter() - t0
    stack = np.stack(imgs)
    return stack.mean(0), stack.var(0, ddof=1) / passes, seconds


def check_model(mi, scene, target, target_var, spp, passes=4, seed=2000):
    """hintegral at the true parameters against the path target (the package's acceptance rule,
    ``mitsuba_hintegral.analysis.compare``); both images carry their per-pixel variance."""
    from mitsuba_hintegral.analysis.compare import compare
    integ = mi.load_dict({"type": "hintegral", "shadows": "none"})
    stack = np.stack([np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed + i),
                               dtype=np.float64)[..., :3] for i in range(passes)])
    return compare(stack.mean(0), target, var_a=stack.var(0, ddof=1) / passes, var_b=target_var)


class Unknowns:
    """The three unknowns, their Adam variables and how they set the scene parameters."""

    KEYS = {"exponent": "floor.bsdf.exponent", "ks": "floor.bsdf.specular_reflectance.value",
            "vertices": "light.vertex_positions"}

    def __init__(self, mi, params):
        import drjit as dr
        self.mi, self.dr, self.params = mi, dr, params
        self.P0 = dr.unravel(mi.Point3f, mi.Float(params[self.KEYS["vertices"]]))  # true vertices
        dr.eval(self.P0)

    def optimizer(self, init):
        mi = self.mi
        opt = mi.ad.Adam(lr=LR["offset"], beta_2=BETA_2)
        opt["log_n"] = mi.Float(math.log(init["exponent"]))
        opt["ks"] = mi.Float(init["ks"])
        opt["offset"] = mi.Vector3f(*init["offset"])
        opt.set_learning_rate({k: v for k, v in LR.items()})
        return opt

    def apply(self, opt):
        """Set the scene from the optimiser's variables (differentiably), after clamping them."""
        dr, mi, p = self.dr, self.mi, self.params
        opt["ks"] = dr.clip(opt["ks"], *KS_RANGE)
        opt["log_n"] = dr.clip(opt["log_n"], 0.0, math.log(1e4))
        p[self.KEYS["exponent"]] = dr.exp(opt["log_n"])
        p[self.KEYS["ks"]] = opt["ks"]
        p[self.KEYS["vertices"]] = dr.ravel(self.P0 + opt["offset"])
        p.update()

    def values(self, opt):
        """(exponent, ks, offset as a numpy 3-vector) of the optimiser's current state."""
        n = math.exp(float(opt["log_n"][0]))
        ks = float(opt["ks"][0])
        off = np.array([float(opt["offset"][i][0]) for i in range(3)])
        return n, ks, off


def parameter_error(n, ks, off):
    """max over the unknowns of the relative error; the offset's error relative to the light's
    height above the floor (module docstring). Returns (max, dict of the three)."""
    e = {"exponent": abs(n - TRUE["exponent"]) / TRUE["exponent"],
         "ks": abs(ks - TRUE["ks"]) / TRUE["ks"],
         "offset": float(np.linalg.norm(off - np.array(TRUE["offset"]))) / LIGHT_Z}
    return max(e.values()), e


def optimise(mi, scene, target, integrator, spp, iterations, seed0=0, log=None, lr_end=LR_END,
             grad_sign=1.0, freeze=False):
    """Adam from INIT; per iteration: loss, parameter error, the three values, wall seconds.
    ``grad_sign = -1`` ascends the loss instead (the tests' negative control). ``freeze``: the
    render, the loss and ``dr.backward`` run as one ``dr.freeze`` function (recorded once in the
    untimed warm-up iteration, then replayed; the parameters are set and Adam steps outside it,
    as Mitsuba's own frozen optimisation loops do)."""
    import drjit as dr
    params = mi.traverse(scene)
    unk = Unknowns(mi, params)
    target_t = mi.TensorXf(np.asarray(target, dtype=np.float32))

    def render_loss(scene, integrator, target_t, seed):
        # seed: an mi.UInt32 (a Python int that changes would make dr.freeze record again);
        # seed_grad left to mi.render, which derives it from seed
        img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed)
        loss = dr.mean(dr.square(img[..., :3] - target_t).array)
        dr.backward(loss * grad_sign)
        return loss

    frozen = dr.freeze(render_loss, auto_opaque=False) if freeze else None

    def step(opt, it, do_step=True):
        unk.apply(opt)
        if frozen is not None:
            loss = frozen(scene, integrator, target_t, mi.UInt32(seed0 + 2 * (it + 1)))
        else:
            img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed0 + 2 * (it + 1))
            loss = dr.mean(dr.square(img[..., :3] - target_t).array)
            dr.backward(loss * grad_sign)
        if do_step:
            f = lr_end ** (it / max(iterations - 1, 1))
            opt.set_learning_rate({k: v * f for k, v in LR.items()})
            opt.step()
        else:
            for k in ("log_n", "ks", "offset"):
                dr.clear_grad(opt[k])
        dr.eval(opt["log_n"], opt["ks"], opt["offset"])
        value = float(loss[0])    # waits for the kernels
        dr.sync_thread()
        return value

    # Warm-up (JIT compilation): an untimed iteration whose gradients are thrown away.
    warm = unk.optimizer(INIT)
    t0 = time.perf_counter()
    if frozen is not None:
        # hintegral reads the scene's light topology on the host at its first render, which a
        # frozen function cannot do: one plain render first (its integrator docstring)
        unk.apply(warm)
        mi.render(scene, params, integrator=integrator, spp=spp)
    step(warm, -1, do_step=False)
    compile_s = time.perf_counter() - t0
    del warm

    opt = unk.optimizer(INIT)
    rows = []
    n, ks, off = unk.values(opt)
    err, parts = parameter_error(n, ks, off)
    rows.append({"it": 0, "time": 0.0, "loss": None, "err": err, "parts": parts,
                 "exponent": n, "ks": ks, "offset": off.tolist()})
    elapsed = 0.0
    for it in range(iterations):
        t0 = time.perf_counter()
        loss = step(opt, it)
        elapsed += time.perf_counter() - t0
        n, ks, off = unk.values(opt)
        err, parts = parameter_error(n, ks, off)
        rows[-1]["loss"] = loss          # the loss of the parameters this iteration rendered
        rows.append({"it": it + 1, "time": elapsed, "loss": None, "err": err, "parts": parts,
                     "exponent": n, "ks": ks, "offset": off.tolist()})
        if log and (it % 10 == 0 or it == iterations - 1):
            log(f"  iteration {it:4d}  {elapsed:7.2f} s  loss {loss:.3e}  err {err:.4f}  "
                f"n {n:.2f} ks {ks:.4f} t ({off[0]:+.3f}, {off[1]:+.3f}, {off[2]:+.3f})")
    # Restore the true parameters (the scene is shared by both runs).
    opt_true = unk.optimizer(TRUE)
    unk.apply(opt_true)
    out = {"rows": rows, "compile_s": compile_s, "spp": spp}
    if frozen is not None:
        out["recordings"] = frozen.n_recordings
    return out


def time_to(rows, threshold=THRESHOLD):
    """(seconds, iteration) after which the error stays <= threshold to the end, or None; and the
    first crossing."""
    errs = [r["err"] for r in rows]
    last_bad = max((i for i, e in enumerate(errs) if e > threshold), default=-1)
    stay = None if last_bad == len(errs) - 1 else rows[last_bad + 1]
    first = next((r for r in rows if r["err"] <= threshold), None)
    pick = (lambda r: None if r is None else {"time": r["time"], "it": r["it"]})
    return pick(stay), pick(first)


def plot(runs, path):
    """The 2 x 2 figure: loss and parameter error against iteration and against wall time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for name, run in runs.items():
        rows = run["rows"]
        its = np.array([r["it"] for r in rows])
        ts = np.array([r["time"] for r in rows])
        err = np.array([r["err"] for r in rows])
        loss = np.array([np.nan if r["loss"] is None else r["loss"] for r in rows])
        label = f"{run['label']}"
        for col, x in enumerate((its, ts)):
            axes[0, col].semilogy(x, loss, label=label)
            axes[1, col].semilogy(x, err, label=label)
    for col, xl in enumerate(("iteration", "wall time [s] (render + backward + Adam step)")):
        axes[0, col].set_ylabel("loss (MSE to the path target)")
        axes[1, col].set_ylabel("parameter error")
        for row in (0, 1):
            axes[row, col].set_xlabel(xl)
            axes[row, col].grid(True, which="both", alpha=0.3)
        axes[1, col].axhline(THRESHOLD, color="k", lw=0.8, ls="--", label="1 %")
    axes[1, 0].legend(fontsize=8)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Recovering exponent, specular reflectance and light position (Adam, same rates)")
    fig.tight_layout()
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _fmt_time(t):
    return "not reached" if t is None else f"{t['time']:.2f} s (iteration {t['it']})"


def summarise(runs):
    """Per method: time and iteration to 1 % (staying below), first crossing, final errors,
    per-iteration time; and the ratio of the times to 1 %."""
    out = {}
    for name, run in runs.items():
        rows = run["rows"]
        stay, first = time_to(rows)
        n_it = len(rows) - 1
        out[name] = {"label": run["label"], "spp": run["spp"], "iterations": n_it,
                     "to_1pct": stay, "first_below_1pct": first,
                     "final_error": rows[-1]["err"], "final_parts": rows[-1]["parts"],
                     "final": {k: rows[-1][k] for k in ("exponent", "ks", "offset")},
                     "total_s": rows[-1]["time"], "per_iteration_s": rows[-1]["time"] / max(n_it, 1),
                     "compile_s": run["compile_s"], "min_error": min(r["err"] for r in rows)}
    h = out.get("hintegral")
    for name, m in list(out.items()):
        if name == "hintegral" or h is None:
            continue
        m["per_iteration_ratio_hintegral_over_this"] = h["per_iteration_s"] / m["per_iteration_s"]
        if h["to_1pct"] and m["to_1pct"]:
            m["speedup_to_1pct"] = m["to_1pct"]["time"] / h["to_1pct"]["time"]
    return out


def write_table(summary, meta, path):
    lines = [
        "# Inverse rendering: hintegral against Monte Carlo gradients",
        "",
        f"`{meta['command']}` on {meta['machine']} (load average at the start {meta['load']}).",
        f"Image {meta['res']}², target: `path` (max_depth 2) at {meta['target_spp']} spp "
        f"({meta['target_s']:.1f} s); model check at the true parameters: hintegral vs target "
        f"{'PASS' if meta['check_ok'] else 'FAIL'} (z-test {100 * meta['check_z']:.2f} %, "
        f"relative bias {meta['check_bias']:+.2e}).",
        f"Unknowns: exponent (true {TRUE['exponent']:g}, start {INIT['exponent']:g}), "
        f"k_s (true {TRUE['ks']:g}, start {INIT['ks']:g}), light offset (true 0, start "
        f"{tuple(INIT['offset'])}); Adam learning rates {LR} decaying exponentially to "
        f"{meta['lr_end']:g}× by the last of {meta['iterations']} iterations, Adam β₂ = "
        f"{BETA_2:g} (both methods).",
        "Parameter error = max(|Δn|/n, |Δk_s|/k_s, |Δt|/h), h = light height "
        f"{LIGHT_Z:g}. Time to 1 %: wall time after which the error stays ≤ 1 %.",
        "",
        "| method | spp / iteration | time per iteration | time to 1 % | first below 1 % | "
        "final error (n, k_s, t) | lowest error |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in summary:
        s = summary[name]
        p = s["final_parts"]
        lines.append(f"| {s['label']} | {s['spp']} | {1e3 * s['per_iteration_s']:.0f} ms | "
                     f"{_fmt_time(s['to_1pct'])} | {_fmt_time(s['first_below_1pct'])} | "
                     f"{s['final_error']:.2%} ({p['exponent']:.2%}, {p['ks']:.2%}, "
                     f"{p['offset']:.2%}) | {s['min_error']:.2%} |")
    lines.append("")
    h = summary["hintegral"]
    for name, m in summary.items():
        if name == "hintegral":
            continue
        if name.startswith("hintegral"):   # the same gradients without dr.freeze
            ratio = m.get("speedup_to_1pct")
            lines.append(f"{m['label']}: time per iteration frozen / plain "
                         f"{m['per_iteration_ratio_hintegral_over_this']:.2f}"
                         + (f"; dr.freeze reaches 1 % {ratio:.1f}× sooner." if ratio else "."))
            lines.append("")
            continue
        head = (f"{m['label']}, {m['spp']} spp: time per iteration hintegral / this "
                f"{m['per_iteration_ratio_hintegral_over_this']:.2f}; ")
        if "speedup_to_1pct" in m:
            lines.append(head + f"hintegral reaches 1 % **{m['speedup_to_1pct']:.1f}×** faster "
                         "(target ≥ 10×).")
        elif h["to_1pct"]:
            lines.append(head + f"did not stay below 1 % (lowest error {m['min_error']:.2%} in "
                         f"{m['iterations']} iterations, {m['total_s']:.1f} s): no speed-up ratio "
                         "to 1 % can be measured (target ≥ 10×).")
        else:
            lines.append(head + "hintegral did not reach 1 % in this run.")
        lines.append("")
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(path, suffix=".md") as tmp:
        with open(tmp, "w") as f:
            f.write("\n".join(lines) + "\n")
    return lines


def mc_integrator(mi, name):
    """Mitsuba's integrator for the Monte Carlo run (max_depth 2: direct lighting, as the target).
    ``prb_projective`` with ``guiding="none"``: with its default octree guiding the first timed
    iteration at 24² took 72 s on this loaded machine (the guiding structure is built in every
    backward pass), with ``"none"`` 0.24 s."""
    props = {"type": name, "max_depth": 2}
    if name.endswith("projective"):
        props["guiding"] = "none"
    return mi.load_dict(props)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=1, help="hintegral spp per iteration")
    ap.add_argument("--mc-spp", type=int, nargs="+", default=[4, 32, 128],
                    help="Monte Carlo spp per iteration (one run per value)")
    ap.add_argument("--mc-integrator", default="prb_projective",
                    choices=("prb_projective", "prb", "direct_projective"))
    ap.add_argument("--target-spp", type=int, default=2048)
    ap.add_argument("--out", default=None,
                    help="output folder (default: docs/, JSON in benchmarks/results/)")
    ap.add_argument("--lr-end", type=float, default=LR_END,
                    help="learning-rate factor reached by the last iteration")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 24², 16 iterations, slower decay of the rates")
    args = ap.parse_args(argv)
    if args.quick:
        args.res, args.iterations, args.target_spp, args.mc_spp = 24, 16, 2048, [4]
        args.lr_end = 0.5
    if args.out:
        out_dir = json_dir = args.out
    else:
        out_dir, json_dir = os.path.join(ROOT, "docs"), os.path.join(ROOT, "benchmarks", "results")
    for d in (out_dir, json_dir):
        os.makedirs(d, exist_ok=True)

    mi = _mi()
    log = (lambda s: print(s, flush=True))
    load = os.getloadavg()
    scene = build_scene(mi, args.res)
    target, target_var, target_s = render_target(mi, scene, args.target_spp, passes=8)
    log(f"target: path, {args.target_spp} spp at {args.res}², {target_s:.1f} s")
    stats = check_model(mi, scene, target, target_var, spp=16)
    log("hintegral at the true parameters vs the path target:\n  " + "\n  ".join(stats.lines()))
    if not stats.ok:
        raise SystemExit("hintegral does not match the path target at the true parameters: "
                         "the comparison would be meaningless")

    runs = {}
    hint = lambda: mi.load_dict({"type": "hintegral", "shadows": "none"})
    # hintegral with its render + backward frozen (dr.freeze), and as a plain loop
    specs = [("hintegral", hint(), args.spp, "hintegral (analytic, dr.freeze)", True),
             ("hintegral_plain", hint(), args.spp, "hintegral (analytic, not frozen)", False)]
    for spp in args.mc_spp:
        specs.append((f"{args.mc_integrator}_{spp}spp", mc_integrator(mi, args.mc_integrator), spp,
                      f"{args.mc_integrator} {spp} spp (Monte Carlo)", False))
    for name, integ, spp, label, freeze in specs:
        log(f"{label}, {spp} spp, {args.iterations} iterations")
        runs[name] = optimise(mi, scene, target, integ, spp, args.iterations, log=log,
                              lr_end=args.lr_end, freeze=freeze)
        runs[name]["label"] = label
    summary = summarise(runs)
    import platform
    meta = {"command": "python examples/inverse_rendering.py " + " ".join(argv or sys.argv[1:]),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {mi.variant()}",
            "load": " ".join(f"{x:.1f}" for x in load), "res": args.res,
            "target_spp": args.target_spp, "target_s": target_s, "iterations": args.iterations,
            "lr": LR, "lr_end": args.lr_end, "beta_2": BETA_2,
            "check_ok": bool(stats.ok), "check_z": stats.z_pass_fraction,
            "check_bias": stats.rel_bias, "mitsuba": mi.__version__}
    plot(runs, os.path.join(out_dir, "inverse_rendering.png"))
    lines = write_table(summary, meta, os.path.join(out_dir, "inverse_rendering.md"))
    from mitsuba_hintegral.io.atomic import atomic_output
    with atomic_output(os.path.join(json_dir, "inverse_rendering.json"), suffix=".json") as tmp:
        with open(tmp, "w") as f:
            json.dump({"meta": meta, "summary": summary, "check": stats.as_dict(),
                       "runs": {k: {"label": v["label"], "spp": v["spp"], "rows": v["rows"]}
                                for k, v in runs.items()}}, f, indent=1)
    log("\n".join(lines))
    return summary


if __name__ == "__main__":
    main()
