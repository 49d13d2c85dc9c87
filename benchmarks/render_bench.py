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
* Samplers: the analytic image uses ``multijitter`` (the shipped scenes' sampler, chosen in
  ``sampler_bench.py``), so its error falls faster than 1/sqrt(spp): the spp it needs for a target
  is interpolated log-log between measured points (``spp_for``), rounded up to a count the
  sampler keeps, and then *rendered and measured* there (stepping up until the target is met), so
  the analytic side of every ratio is a measured frame. ``path`` uses ``independent``.
* Timing: every frame of the tables (each analytic spp, each ``path`` spp) is timed in one
  interleaved group (``_util.time_group``: warm-up, then ``reps`` round-robin rounds, min), so one
  change of machine load hits all rows alike; the load average (as ``uptime`` prints it) is
  recorded before and after.
* ``path`` (max_depth 2: direct light with MIS, the same expectation as the analytic image) at a
  few spp; its relative RMSE is fitted by c / sqrt(spp) (the fitted free slope is reported as a
  check), and the spp it needs for a target error is extrapolated from that fit where it exceeds
  the largest measured spp (flagged); its time there is that spp times the kernel time per spp of
  its largest measured frame.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SCENE = os.path.join(_util.ROOT, "scenes", "plane_rect.xml")

SAMPLER = "multijitter"
CONFIG = {"full": dict(res=512, ref_spp=256, analytic_spp=[1, 2, 4, 8, 16, 64], path_spp=[1, 4, 16, 64],
                       seeds=2, reps=3),
          "quick": dict(res=256, ref_spp=128, analytic_spp=[1, 2, 4, 16], path_spp=[1, 4, 16],
                        seeds=1, reps=2)}


def uptime():
    """The 1 / 5 / 15 minute load averages, as ``uptime`` prints them."""
    return "load average: " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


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


def measure(mi, scene, integrator, spp, seeds, ref, ref_mse):
    """Error of frames at ``spp`` (mean square over ``seeds`` renders) and their mean bias."""
    mses, raws, biases = [], [], []
    for s in range(seeds):
        img, _, _ = render(mi, scene, integrator, spp, seed=11 + 17 * s + spp)
        c, r = rel_rmse(img, ref, ref_mse)
        mses.append(c ** 2)
        raws.append(r ** 2)
        biases.append(float(np.mean(img) / np.mean(ref) - 1))
    return {"spp": int(spp), "rel_rmse": float(np.sqrt(np.mean(mses))),
            "rel_rmse_raw": float(np.sqrt(np.mean(raws))), "mean_bias": float(np.mean(biases))}


def kept_count(mi, n):
    """The smallest sample count >= n that the analytic image's sampler keeps as asked."""
    n = max(1, int(np.ceil(n - 1e-9)))
    while True:
        s = mi.load_dict({"type": SAMPLER, "sample_count": n})
        if int(s.sample_count()) == n:
            return n
        n += 1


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
    mi.set_log_level(mi.LogLevel.Error)
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    up0 = uptime()
    machine = _util.machine()
    scene = mi.load_file(SCENE, res=cfg["res"], spp=1, sampler=SAMPLER)
    scene_p = mi.load_file(SCENE, res=cfg["res"], spp=1, sampler="independent")
    analytic = scene.integrator()
    path = mi.load_dict({"type": "path", "max_depth": 2})
    ref, ref_mse, ref_info = reference(mi, scene, cfg["ref_spp"])
    ana = {spp: measure(mi, scene, analytic, spp, cfg["seeds"], ref, ref_mse) for spp in cfg["analytic_spp"]}
    pth = [measure(mi, scene_p, path, spp, cfg["seeds"], ref, ref_mse) for spp in cfg["path_spp"]]
    c_a, slope_a = fit_inv_sqrt(list(ana.values()))
    c_p, slope_p = fit_inv_sqrt(pth)
    targets = [("analytic 1 spp frame's own error", ana[1]["rel_rmse"]), ("1e-2", 1e-2), ("1e-3", 1e-3)]
    needed = {}
    for name, tgt in targets:
        est = spp_for(list(ana.values()), tgt)
        spp = 1 if name.startswith("analytic") else kept_count(mi, est["spp"])
        while True:  # render at the sampler's count and step up until the target is met
            if spp not in ana:
                ana[spp] = measure(mi, scene, analytic, spp, cfg["seeds"], ref, ref_mse)
            if ana[spp]["rel_rmse"] <= tgt * (1 + 1e-9) or spp >= 16 * max(cfg["analytic_spp"]):
                break
            spp = kept_count(mi, 1.25 * spp + 1)
        needed[name] = {"spp_interpolated": est["spp"], "extrapolated": est["extrapolated"], "spp": spp,
                        "rel_rmse_measured": ana[spp]["rel_rmse"],
                        "target_met": bool(ana[spp]["rel_rmse"] <= tgt * (1 + 1e-9))}
    # every frame of the tables timed in one interleaved group (one run, the same load)
    fns = {("analytic", s): (lambda s=s: mi.render(scene, integrator=analytic, spp=s, seed=5)) for s in sorted(ana)}
    fns.update({("path", r["spp"]): (lambda s=r["spp"]: mi.render(scene_p, integrator=path, spp=s, seed=5))
                for r in pth})
    load0 = uptime()
    tstats, _ = _util.time_group(fns, cfg["reps"])
    load1 = uptime()
    ana_rows = []
    for s in sorted(ana):
        st = tstats[("analytic", s)]
        ana_rows.append(dict(ana[s], kernel_s=st["kernel_s_min"], kernel_s_median=st["kernel_s_median"],
                             kernel_s_per_spp=st["kernel_s_min"] / s))
    for r in pth:
        st = tstats[("path", r["spp"])]
        r.update(kernel_s=st["kernel_s_min"], kernel_s_median=st["kernel_s_median"],
                 kernel_s_per_spp=st["kernel_s_min"] / r["spp"])
    t_p = pth[-1]["kernel_s_per_spp"]  # the largest path frame: per-spp cost with the least overhead
    t_a = ana_rows[0]["kernel_s_per_spp"]
    compare = []
    for name, tgt in targets:
        p = cost_to(c_p, t_p, max(cfg["path_spp"]), tgt)
        n = needed[name]
        a = dict(n, kernel_s=tstats[("analytic", n["spp"])]["kernel_s_min"])
        compare.append({"target": name, "rel_rmse": tgt, "path": p, "analytic": a,
                        "ratio_path_over_analytic": p["kernel_s"] / a["kernel_s"]})
    timing = {"reps": cfg["reps"], "interleaved_rows": len(fns), "uptime_before": load0, "uptime_after": load1,
              "load_avg_before": float(load0.split(": ")[1].split(",")[0]),
              "load_avg_after": float(load1.split(": ")[1].split(",")[0])}
    res = {"machine": machine, "uptime_at_start": up0, "quick": quick, "config": cfg,
           "scene": "scenes/plane_rect.xml", "analytic_sampler": SAMPLER, "path_sampler": "independent",
           "metric": "sqrt(mean((I-R)^2) - ref_mse) / mean(R), R = analytic reference",
           "reference": ref_info, "analytic": ana_rows, "path": pth,
           "fit": {"analytic_c": c_a, "analytic_slope": slope_a, "path_c": c_p, "path_slope": slope_p,
                   "analytic_kernel_s_per_spp": t_a, "path_kernel_s_per_spp": t_p},
           "compare": compare, "timing": timing}
    plot(res, os.path.join(_util.RESULTS, "render_rmse.png"))
    res["uptime_at_end"] = uptime()
    res["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "render.json"), res)
    return res


def plot(res, path):
    """Relative RMSE vs kernel time for both integrators, with path's c/sqrt(spp) fit."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    f = res["fit"]
    for key, mark in (("path", "o-"), ("analytic", "s-")):
        rows = res[key]
        ax.loglog([r["kernel_s"] for r in rows], [r["rel_rmse"] for r in rows], mark, label=key)
    spp = np.geomspace(1, 1e7, 50)
    ax.loglog(spp * f["path_kernel_s_per_spp"], f["path_c"] / np.sqrt(spp), "--", lw=0.8,
              label="path: c/√spp")
    for tgt in (1e-2, 1e-3):
        ax.axhline(tgt, color="grey", lw=0.5)
    ax.set_xlabel("kernel time [s]")
    ax.set_ylabel("relative RMSE vs analytic reference")
    ax.set_title(f"plane_rect.xml, {res['config']['res']}², analytic: {res.get('analytic_sampler', '?')}")
    ax.legend()
    _util.save_figure(fig, path)
    plt.close(fig)


def _t(s):
    return f"{s * 1e3:.0f} ms" if s < 10 else f"{s:.0f} s" if s < 3600 else f"{s / 3600:.1f} h"


def _ratio(x):
    e = int(np.floor(np.log10(x)))
    sup = str(e).translate(str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻"))
    return f"{x:.0f}" if e < 3 else f"{x / 10 ** e:.1f}×10{sup}"


def markdown(res):
    """The render section of SUMMARY.md."""
    cfg, f = res["config"], res["fit"]
    ri = res["reference"]
    tm = res.get("timing", {})
    m = res["machine"]
    lines = [f"### Render: `{res['scene']}` at {cfg['res']}², analytic (`hintegral`, tol 1e-5, "
             f"`{res.get('analytic_sampler', '?')}`) vs `path` (max_depth 2, `{res.get('path_sampler', '?')}`)",
             "",
             f"Machine: {m['cpu']}, {m['cores']} cores, Dr.Jit {m['drjit']} ({m['drjit_threads']} threads), "
             f"`{m['variant']}`, {m['date']}; {res.get('uptime_at_start', '')} at start, "
             f"{tm.get('uptime_before', '?')} → {tm.get('uptime_after', '?')} around the timing, "
             f"{res.get('uptime_at_end', '')} at end.", "",
             f"Reference: analytic at {ri['spp']} spp (two seeds averaged); its own AA error, estimated from "
             f"the two halves, {ri['rel_rmse_estimate']:.1e} relative RMSE, is subtracted in quadrature. "
             f"Relative RMSE = RMSE / mean pixel value. Kernel times: all {tm.get('interleaved_rows', '?')} "
             f"frames below timed interleaved in one group ({tm.get('reps', '?')} rounds, min).", "",
             "| integrator | spp | kernel time | rel. RMSE (corrected) | rel. RMSE (raw) | mean bias |",
             "|---|---:|---:|---:|---:|---:|"]
    for key in ("analytic", "path"):
        for r in res[key]:
            lines.append(f"| {key} | {r['spp']} | {_t(r['kernel_s'])} | {r['rel_rmse']:.2e} | "
                         f"{r['rel_rmse_raw']:.2e} | {r['mean_bias']:+.1e} |")
    lines += ["", f"path: rel. RMSE = c/√spp, c = {f['path_c']:.3g} (free slope {f['path_slope']:.2f}), "
                  f"{_t(f['path_kernel_s_per_spp'])} per spp (its {res['path'][-1]['spp']}-spp frame). "
                  "analytic: the spp for a target interpolated log-log between the measured points, "
                  f"rounded up to a count `{res.get('analytic_sampler', '?')}` keeps, rendered there and "
                  "checked (the time is that frame's).", "",
              "| target rel. RMSE | path spp | path time | analytic spp (measured error) | analytic time | path time / analytic time |",
              "|---|---:|---:|---:|---:|---:|"]
    for c in res["compare"]:
        p, a = c["path"], c["analytic"]
        star = " (extrap.)" if p["extrapolated"] else ""
        lines.append(f"| {c['target']} ({c['rel_rmse']:.1e}) | {p['spp']:.3g}{star} | {_t(p['kernel_s'])} | "
                     f"{a['spp']} ({a.get('rel_rmse_measured', float('nan')):.1e}"
                     f"{'' if a.get('target_met', True) else ', target NOT met'}) | {_t(a['kernel_s'])} | "
                     f"**{_ratio(c['ratio_path_over_analytic'])}** |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
