"""Render benchmark: an analytic frame vs Mitsuba's ``path`` at equal error (llvm_ad_rgb).

Scene ``scenes/plane_rect.xml`` at 512^2 (a glossy ``ttphong`` plane, n = 50, under one ``ttarea``
rectangle). Run ``python benchmarks/render_bench.py [--quick]`` or through ``run.py``.

* Times: the sum of the kernels' ``execution_time`` (``dr.kernel_history()``) of one evaluated
  ``mi.render`` (compilation excluded; the analytic frames are timed after a warm-up).
* Error metric: relative RMSE = sqrt(mean over pixels and channels of (I - R)^2) / mean(R).
* Reference R: the *analytic* image at many spp, as two independent renders A1, A2 (seeds differ)
  averaged. The analytic shading is exact up to the kernel tolerance (1e-5), so its only error is
  the pixel antialiasing (box filter) noise, which also decays as 1/sqrt(spp); its size is
  estimated from the two halves, mean((A1 - A2)^2) / 4, and subtracted (in quadrature) from every
  measured mean squared error (``rel_rmse`` is the corrected value, ``rel_rmse_raw`` the measured).
* Samplers: the analytic image uses ``multijitter`` (the README's advice, see
  ``sampler_bench.py``), so its error falls faster than 1/sqrt(spp): the spp it needs for a target
  is interpolated between measured points (``spp_for``). ``path`` uses ``independent``.
* Cost: kernel time per spp of both integrators from 16-spp frames timed interleaved in one run.
* ``path`` (max_depth 2: direct light with MIS, the same expectation as the analytic image) at a
  few spp; its relative RMSE is fitted by c / sqrt(spp) (the fitted free slope is reported as a
  check), and the spp -- hence the time, at the measured time per spp -- it needs for a target
  error is extrapolated from that fit where it exceeds the largest measured spp (flagged).
  The same is done for the analytic image (its AA noise), so that both reach the target.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SCENE = os.path.join(_util.ROOT, "scenes", "plane_rect.xml")

CONFIG = {"full": dict(res=512, ref_spp=256, analytic_spp=[1, 4, 16, 64], path_spp=[1, 4, 16, 64],
                       seeds=2, reps=3),
          "quick": dict(res=256, ref_spp=128, analytic_spp=[1, 4, 16], path_spp=[1, 4, 16],
                        seeds=1, reps=2)}


def render(mi, scene, integrator, spp, seed):
    """(image as float64 numpy, kernel seconds, wall seconds) of one evaluated frame."""
    k, w, img = _util.kernel_seconds(lambda: mi.render(scene, integrator=integrator, spp=spp,
                                                       seed=seed))
    return np.array(img, dtype=np.float64), k, w


def rel_rmse(img, ref, ref_mse=0.0):
    """(corrected, raw) relative RMSE of ``img`` against ``ref`` (see the module docstring)."""
    mse = float(np.mean((img - ref) ** 2))
    mean = float(np.mean(ref))
    return np.sqrt(max(mse - ref_mse, 0.0)) / mean, np.sqrt(mse) / mean


def reference(mi, scene, spp):
    """The averaged analytic reference and its estimated mean squared error (per pixel-channel)."""
    a1, k1, _ = render(mi, scene, scene.integrator(), spp, seed=1000)
    a2, k2, _ = render(mi, scene, scene.integrator(), spp, seed=2000)
    ref = (a1 + a2) / 2
    ref_mse = float(np.mean((a1 - a2) ** 2)) / 4
    return ref, ref_mse, {"spp": 2 * spp, "kernel_s": k1 + k2,
                          "rel_rmse_estimate": np.sqrt(ref_mse) / float(np.mean(ref))}


def measure(mi, scene, integrator, spps, seeds, ref, ref_mse, reps=1):
    """Error and kernel time at each spp (error averaged in mean square over ``seeds`` renders)."""
    rows = []
    for spp in spps:
        if reps > 1:  # repeated timing of the same frame (warm-up included)
            stats, _ = _util.time_kernel(lambda: mi.render(scene, integrator=integrator, spp=spp,
                                                           seed=7), reps)
        else:
            stats = None
        mses, raws, ks = [], [], []
        for s in range(seeds):
            img, k, _ = render(mi, scene, integrator, spp, seed=11 + 17 * s + spp)
            c, r = rel_rmse(img, ref, ref_mse)
            mses.append(c ** 2)
            raws.append(r ** 2)
            ks.append(k)
        k_min = stats["kernel_s_min"] if stats else min(ks)
        rows.append({"spp": spp, "rel_rmse": float(np.sqrt(np.mean(mses))),
                     "rel_rmse_raw": float(np.sqrt(np.mean(raws))), "kernel_s": k_min,
                     "kernel_s_per_spp": k_min / spp,
                     "mean_bias": float(np.mean(img) / np.mean(ref) - 1)})
    return rows


def fit_inv_sqrt(rows):
    """c in rel_rmse = c / sqrt(spp) (least squares on rel_rmse^2 * spp) and the free log slope."""
    spp = np.array([r["spp"] for r in rows], dtype=np.float64)
    e = np.array([r["rel_rmse"] for r in rows])
    c = float(np.sqrt(np.mean(e ** 2 * spp)))
    slope = float(np.polyfit(np.log(spp), np.log(np.maximum(e, 1e-300)), 1)[0]) if len(rows) > 1 else None
    return c, slope


def cost_to(c, t_per_spp, spp_max, target):
    """spp (at least 1) and kernel seconds to reach ``target`` under c / sqrt(spp)."""
    spp = max(1.0, (c / target) ** 2)
    return {"spp": spp, "kernel_s": spp * t_per_spp, "extrapolated": spp > spp_max}


def spp_for(rows, target):
    """spp (at least 1) at which the measured error curve reaches ``target``.

    Piecewise log-log interpolation between the measured (spp, rel_rmse) points (a low-discrepancy
    sampler does not follow one power law); below the smallest measured error, the last segment's
    slope is extended (flagged as extrapolated).
    """
    pts = sorted((r["spp"], r["rel_rmse"]) for r in rows)
    if target >= pts[0][1]:
        return {"spp": float(pts[0][0]), "extrapolated": False}
    for (s0, e0), (s1, e1) in zip(pts, pts[1:]):
        if e1 <= target <= e0 and e1 < e0:
            f = np.log(e0 / target) / np.log(e0 / e1)
            return {"spp": float(s0 * (s1 / s0) ** f), "extrapolated": False}
    (s0, e0), (s1, e1) = pts[-2], pts[-1]
    slope = np.log(e1 / e0) / np.log(s1 / s0) if e1 < e0 else -0.5
    return {"spp": float(s1 * (target / e1) ** (1 / slope)), "extrapolated": True}


def run(quick=False):
    """Run the render benchmark; writes results/render.json (and render_rmse.png), returns it."""
    dr, mi, mh = _util.setup()
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    scene = mi.load_file(SCENE, res=cfg["res"], spp=1, sampler="multijitter")
    sampler = str(scene.sensors()[0].sampler()).split("[")[0].strip()
    scene_p = mi.load_file(SCENE, res=cfg["res"], spp=1, sampler="independent")
    analytic = scene.integrator()
    path = mi.load_dict({"type": "path", "max_depth": 2})
    ref, ref_mse, ref_info = reference(mi, scene, cfg["ref_spp"])
    ana = measure(mi, scene, analytic, cfg["analytic_spp"], cfg["seeds"], ref, ref_mse, cfg["reps"])
    pth = measure(mi, scene_p, path, cfg["path_spp"], cfg["seeds"], ref, ref_mse,
                  reps=cfg["reps"] if quick else 1)
    c_a, slope_a = fit_inv_sqrt(ana)
    c_p, slope_p = fit_inv_sqrt(pth)
    # per-spp costs of both integrators from 16-spp frames timed interleaved (one run, same load)
    T_SPP = 16
    load0 = os.getloadavg()[0]
    tstats, _ = _util.time_group({"analytic": lambda: mi.render(scene, integrator=analytic, spp=T_SPP, seed=5),
                                  "path": lambda: mi.render(scene_p, integrator=path, spp=T_SPP, seed=5)},
                                 cfg["reps"])
    t_a = tstats["analytic"]["kernel_s_min"] / T_SPP
    t_p = tstats["path"]["kernel_s_min"] / T_SPP
    timing = {"spp": T_SPP, "reps": cfg["reps"], "load_avg_before": load0,
              "load_avg_after": os.getloadavg()[0],
              "analytic_kernel_s_median": tstats["analytic"]["kernel_s_median"],
              "path_kernel_s_median": tstats["path"]["kernel_s_median"]}
    targets = [("analytic 1 spp frame's own error", ana[0]["rel_rmse"]), ("1e-2", 1e-2), ("1e-3", 1e-3)]
    compare = []
    for name, tgt in targets:
        p = cost_to(c_p, t_p, max(cfg["path_spp"]), tgt)
        a = spp_for(ana, tgt)
        a["kernel_s"] = a["spp"] * t_a
        if name.startswith("analytic"):
            a = {"spp": 1.0, "kernel_s": t_a, "extrapolated": False}
        compare.append({"target": name, "rel_rmse": tgt, "path": p, "analytic": a,
                        "ratio_path_over_analytic": p["kernel_s"] / a["kernel_s"]})
    res = {"machine": _util.machine(), "quick": quick, "config": cfg, "scene": "scenes/plane_rect.xml",
           "analytic_sampler": sampler, "path_sampler": "independent",
           "metric": "sqrt(mean((I-R)^2) - ref_mse) / mean(R), R = analytic reference",
           "reference": ref_info, "analytic": ana, "path": pth,
           "fit": {"analytic_c": c_a, "analytic_slope": slope_a, "path_c": c_p, "path_slope": slope_p,
                   "analytic_kernel_s_per_spp": t_a, "path_kernel_s_per_spp": t_p},
           "compare": compare, "timing": timing}
    plot(res, os.path.join(_util.RESULTS, "render_rmse.png"))
    res["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "render.json"), res)
    return res


def plot(res, path):
    """Relative RMSE vs kernel time for both integrators, with the 1/sqrt(spp) fits."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    f = res["fit"]
    for key, c, t, mark in (("path", f["path_c"], f["path_kernel_s_per_spp"], "o"),
                            ("analytic", f["analytic_c"], f["analytic_kernel_s_per_spp"], "s")):
        rows = res[key]
        ax.loglog([r["kernel_s"] for r in rows], [r["rel_rmse"] for r in rows], mark, label=key)
        spp = np.geomspace(1, 1e6, 50)
        ax.loglog(spp * t, c / np.sqrt(spp), "--", lw=0.8)
    for tgt in (1e-2, 1e-3):
        ax.axhline(tgt, color="grey", lw=0.5)
    ax.set_xlabel("kernel time [s]")
    ax.set_ylabel("relative RMSE vs analytic reference")
    ax.set_title(f"plane_rect.xml, {res['config']['res']}², dashed: c/√spp")
    ax.legend()
    _util.save_figure(fig, path)
    plt.close(fig)


def _t(s):
    return f"{s * 1e3:.0f} ms" if s < 10 else f"{s:.0f} s" if s < 3600 else f"{s / 3600:.1f} h"


def markdown(res):
    """The render section of SUMMARY.md."""
    cfg, f = res["config"], res["fit"]
    ri = res["reference"]
    tm = res.get("timing", {})
    lines = [f"### Render: `{res['scene']}` at {cfg['res']}², analytic (`hintegral`, tol 1e-5, "
             f"`{res.get('analytic_sampler', '?')}`) vs `path` (max_depth 2, `{res.get('path_sampler', '?')}`)",
             "",
             f"Reference: analytic at {ri['spp']} spp (two seeds averaged); its own AA error, estimated from "
             f"the two halves, {ri['rel_rmse_estimate']:.1e} relative RMSE, is subtracted in quadrature. "
             "Relative RMSE = RMSE / mean pixel value.", "",
             "| integrator | spp | kernel time | rel. RMSE (corrected) | rel. RMSE (raw) | mean bias |",
             "|---|---:|---:|---:|---:|---:|"]
    for key in ("analytic", "path"):
        for r in res[key]:
            lines.append(f"| {key} | {r['spp']} | {_t(r['kernel_s'])} | {r['rel_rmse']:.2e} | "
                         f"{r['rel_rmse_raw']:.2e} | {r['mean_bias']:+.1e} |")
    lines += ["", f"path: rel. RMSE = c/√spp, c = {f['path_c']:.3g} (free slope {f['path_slope']:.2f}); "
                  f"analytic: spp for a target interpolated log-log between the measured points (free slope "
                  f"{f['analytic_slope']:.2f}). Kernel time per spp, from {tm.get('spp', '?')}-spp frames of both "
                  f"timed interleaved ({tm.get('reps', '?')} rounds, min; load average "
                  f"{tm.get('load_avg_before', float('nan')):.1f} → {tm.get('load_avg_after', float('nan')):.1f}): "
                  f"analytic {_t(f['analytic_kernel_s_per_spp'])}, path {_t(f['path_kernel_s_per_spp'])}.", "",
              "| target rel. RMSE | path spp | path time | analytic spp | analytic time | path / analytic |",
              "|---|---:|---:|---:|---:|---:|"]
    for c in res["compare"]:
        p, a = c["path"], c["analytic"]
        star = lambda d: " (extrap.)" if d["extrapolated"] else ""
        lines.append(f"| {c['target']} ({c['rel_rmse']:.1e}) | {p['spp']:.0f}{star(p)} | {_t(p['kernel_s'])} | "
                     f"{a['spp']:.3g}{star(a)} | {_t(a['kernel_s'])} | **{c['ratio_path_over_analytic']:.0f}×** |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
