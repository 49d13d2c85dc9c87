"""The README gallery: every shipped scene analytic beside path-traced, and error against spp.

For every ``scenes/*.xml`` (at ``--res`` x ``--res``, default 96):

* **analytic**: this package's ``hintegral`` integrator (its defaults: ``shadows="residual"``)
  with the scene's own pixel sampler (``multijitter`` in the shipped scenes, docs/design.md §2.11;
  recorded in the table) at ``--analytic-spp`` (default 16) samples per pixel -- in scenes
  without occluders the only noise left is the pixel footprint (anti-aliasing) integral; in the
  scenes with occluders (ball_over_floor, box_two_lights, coloured_lights, light_hides_light,
  shelf, star_slot) the shadow term's Monte Carlo noise is added, in penumbra and umbra only;
* **target**: the same at 16x the spp (another seed): "the analytic image" that path tracing is
  measured against (unbiased with shadows too; its own noise, 1/16 of the analytic image's
  variance, is not subtracted);
* **path**: Mitsuba's ``path`` integrator (``max_depth = 2``: direct lighting, the same quantity)
  with an ``independent`` sampler (where ``c / sqrt(spp)`` holds) at 1, 4, 16, ..., ``--max-path-spp`` spp.

Relative RMSE = RMSE / mean|target| over all pixels and channels. Path tracing's error follows
``c / sqrt(spp)`` (fit with the slope fixed at -1/2 on the points up to 256 spp, where noise
dominates the target's own residual). The analytic image's own error level ``e_A`` is its
relative RMSE against the target; path tracing reaches it at ``spp_eq = (c / e_A)^2`` spp, and the
**equal-error time ratio** is ``time(path at spp_eq) / time(analytic)``, with path time per spp
measured at the largest spp. Times are wall-clock on the machine that ran the script, after a
warm-up render (JIT compilation excluded).

Writes ``docs/gallery.png`` (rows: scenes; columns: analytic | path at the same spp | path at
the largest spp), ``docs/rmse_vs_spp.png`` (log-log per scene, with the ``c/sqrt(spp)`` line),
``docs/gallery.md`` (the table) and ``docs/gallery.json`` (every number).

Run: ``make gallery`` (or ``python scripts/gallery.py [--res N] [SCENE ...]``), ~2-5 min on two cores.
"""
import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def _timed_render(mi, scene, integrator, spp, seed, repeats=1):
    """(image, seconds): median of ``repeats`` timed renders after one warm-up."""
    np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed + 7919))
    times, image = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        image = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed),
                         dtype=np.float64)
        times.append(time.perf_counter() - t0)
    return image[..., :3], float(np.median(times))


def _rel_rmse(a, target):
    return float(np.sqrt(np.mean((a - target) ** 2)) / np.mean(np.abs(target)))


def run_scene(path, res, analytic_spp, max_path_spp):
    import mitsuba as mi

    from mitsuba_hintegral import reference

    scene_a = reference.load_scene(path, resolution=(res, res))
    sampler = scene_a.sensors()[0].sampler().class_name()
    hint = reference.make_integrator("hintegral")
    analytic, t_analytic = _timed_render(mi, scene_a, hint, analytic_spp, seed=1, repeats=3)
    target, t_target = _timed_render(mi, scene_a, hint, 16 * analytic_spp, seed=2)
    e_analytic = _rel_rmse(analytic, target)

    scene_p = reference.load_scene(path, resolution=(res, res), params={"sampler": "independent"})
    path_integ = reference.make_integrator("path", max_depth=2)
    spps, errors, times, images = [], [], [], {}
    spp = 1
    while spp <= max_path_spp:
        img, t = _timed_render(mi, scene_p, path_integ, spp, seed=3 + spp,
                               repeats=3 if spp <= 64 else 1)
        spps.append(spp)
        errors.append(_rel_rmse(img, target))
        times.append(t)
        if spp in (analytic_spp, max_path_spp):
            images[spp] = img
        spp *= 4
    if analytic_spp not in images:
        images[analytic_spp], _ = _timed_render(mi, scene_p, path_integ, analytic_spp, seed=5)

    from mitsuba_hintegral.analysis.figures import fit_inverse_sqrt

    fit = [(s, e) for s, e in zip(spps, errors) if s <= 256]
    c = fit_inverse_sqrt([s for s, _ in fit], [e for _, e in fit])
    per_spp = times[-1] / spps[-1]
    spp_eq = (c / e_analytic) ** 2 if e_analytic > 0 else math.inf
    ratio = spp_eq * per_spp / t_analytic if t_analytic > 0 else math.nan
    del scene_a, scene_p
    return {
        "name": os.path.splitext(os.path.basename(path))[0],
        "resolution": res, "analytic_spp": analytic_spp, "target_spp": 16 * analytic_spp,
        "analytic_sampler": sampler,
        "analytic_seconds": t_analytic, "analytic_rel_rmse": e_analytic,
        "spp": spps, "rel_rmse": errors, "path_seconds": times, "c": c,
        "path_seconds_per_spp": per_spp, "spp_equal": spp_eq, "ratio": ratio,
        "target": e_analytic,
        "_images": (analytic, images[analytic_spp], images[max(images)]),
    }


def write_outputs(results, out_dir, analytic_spp, max_path_spp):
    from mitsuba_hintegral.analysis import figures

    os.makedirs(out_dir, exist_ok=True)
    rows = []
    for r in results:
        a, p_same, p_max = r["_images"]
        i_same = r["spp"].index(analytic_spp) if analytic_spp in r["spp"] else None
        rows.append((r["name"], [a, p_same, p_max], [
            f"{r['analytic_seconds'] * 1e3:.0f} ms, rel. RMSE {r['analytic_rel_rmse']:.2g}",
            (f"{r['path_seconds'][i_same] * 1e3:.0f} ms, rel. RMSE {r['rel_rmse'][i_same]:.2g}"
             if i_same is not None else ""),
            f"{r['path_seconds'][-1] * 1e3:.0f} ms, rel. RMSE {r['rel_rmse'][-1]:.2g}"]))
    figures.write_gallery(os.path.join(out_dir, "gallery.png"), rows,
                          [f"analytic, {analytic_spp} spp", f"path, {analytic_spp} spp",
                           f"path, {max(r['spp'][-1] for r in results)} spp"])
    figures.write_rmse_plot(os.path.join(out_dir, "rmse_vs_spp.png"), results)

    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    with open(os.path.join(out_dir, "gallery.json"), "w") as f:
        json.dump(clean, f, indent=1)
    lines = [
        "<!-- made by scripts/gallery.py (make gallery); do not edit by hand -->",
        "",
        f"Resolution {results[0]['resolution']}², analytic: `hintegral`, "
        f"{', '.join(sorted({r['analytic_sampler'] for r in results}))}, "
        f"{analytic_spp} spp; target: the same at {16 * analytic_spp} spp; path: Mitsuba "
        "`path`, max_depth 2, independent sampler. Equal error: the spp at which the fit "
        "c/√spp meets the analytic image's own relative RMSE; time ratio = path time at that "
        "spp / analytic time.",
        "",
        "| scene | analytic rel. RMSE | analytic time | path c (rel. RMSE·√spp) | "
        "path spp for equal error | equal-error time ratio |",
        "|---|---|---|---|---|---|",
    ]
    for r in clean:
        lines.append(f"| {r['name']} | {r['analytic_rel_rmse']:.2e} | "
                     f"{r['analytic_seconds'] * 1e3:.0f} ms | {r['c']:.3f} | "
                     f"{r['spp_equal']:.3g} | {r['ratio']:.3g}× |")
    with open(os.path.join(out_dir, "gallery.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", help="scene files (default: scenes/*.xml)")
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--analytic-spp", type=int, default=16, help="a perfect square")
    ap.add_argument("--max-path-spp", type=int, default=1024, help="a power of 4")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs"))
    args = ap.parse_args(argv)

    sys.path.insert(0, ROOT)
    from mitsuba_hintegral import reference

    reference.set_variant("llvm_ad_rgb")
    scenes = args.scenes or sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))
    results = []
    for path in scenes:
        t0 = time.time()
        r = run_scene(path, args.res, args.analytic_spp, args.max_path_spp)
        results.append(r)
        print(f"{r['name']:18s} analytic {r['analytic_rel_rmse']:.2e} in "
              f"{r['analytic_seconds'] * 1e3:6.0f} ms | path c={r['c']:.3f}, equal error at "
              f"{r['spp_equal']:9.3g} spp -> time x{r['ratio']:.3g}  ({time.time() - t0:.0f} s)",
              flush=True)
    write_outputs(results, args.out, args.analytic_spp, args.max_path_spp)
    print(f"wrote {os.path.relpath(args.out, os.getcwd())}/gallery.png, rmse_vs_spp.png, "
          f"gallery.md, gallery.json")


if __name__ == "__main__":
    main()
