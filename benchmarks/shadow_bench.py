"""Shadow benchmark: ``hintegral`` with occluders (residual, ratio) vs Mitsuba's ``path`` (llvm_ad_rgb).

For every shipped scene with occluders (tests/test_regression.py ``OCCLUDED``), at the resolution
of its stored reference (96^2). Run ``python benchmarks/shadow_bench.py [--quick]`` or through
``run.py`` (``make bench``).

* Reference R: the stored ``path`` reference, tests/references/<scene>.exr (max_depth 2, 16384
  spp), with its per-pixel variance of the mean var_R. Its own noise is subtracted from every
  mean squared error: E[(I - R)^2] = E[(I - truth)^2] + var_R for an independent I, so
  ``rel_rmse`` = sqrt(max(mean((I - R)^2) - mean(var_R), 0)) / mean(R) (``rel_rmse_raw``: without).
* Penumbra pixels: from R and the analytic unshadowed image U (``shadows="none"``, 256 spp
  stratified, noise-free up to antialiasing), channel means, the pixels that are partly shadowed
  beyond the reference's noise: U - R > 0.01 U + 3 sqrt(var_R) and R > 0.01 U. The same error
  metric over those pixels only (normalised by their mean of R).
* Rows: ``hintegral`` residual (the default, shadow_samples 1), residual with shadow_samples 4
  (``residual_k4``), ratio (shadow_samples 1) and ``path`` (max_depth 2), each at a few spp, all timed interleaved in one run (warm-up, then
  round-robin, minimum kernel time; ``_util.time_group``), one error render per row.
* Equal-error time: spp(1e-2) per unbiased integrator (residual, residual_k4, path) by log-log
  interpolation between the measured rows around 1e-2 relative RMSE, or beyond the largest spp
  by c/sqrt(spp) through that row (flagged as extrapolated; conservative for the residual,
  whose shadow samples are stratified over the pixel's samples and fall faster than 1/sqrt(spp)
  at low spp); time = spp(1e-2) * kernel time per spp, taken from the row with the most spp
  (96^2 frames at 1-4 spp are too small to time per spp on a loaded machine); the ratios path /
  residual are reported. The free slope of the log-log fit and the older estimate (one
  c/sqrt(spp) fit through all rows, ``*_fit_all``) are kept in the JSON.
* Ratio's bias against shadow_samples K: mean relative bias of the image (and of the penumbra)
  against R, with its standard error from var_R and the render's own pixel noise.
* Cost of shadows where nothing occludes: ``scenes/plane_rect.xml`` frame time, residual vs none.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SCENES = ["ball_over_floor", "box_two_lights", "coloured_lights", "light_hides_light", "shelf",
          "star_slot"]
CONFIG = {"full": dict(residual_spp=[1, 4, 16, 64], ratio_spp=[1, 4, 16], path_spp=[4, 16, 64, 256],
                       reps=5, ratio_K=[1, 4, 16, 64], ratio_bias_spp=64, cost_res=256),
          "quick": dict(residual_spp=[1, 4], ratio_spp=[1, 4], path_spp=[4, 16, 64], reps=2,
                        ratio_K=[1, 4, 16], ratio_bias_spp=16, cost_res=128)}
TARGET = 1e-2


def _errors(img, ref, var_ref, mask):
    """(rel_rmse corrected, raw, mean bias) over the pixels in ``mask`` (all channels)."""
    d2 = (img - ref) ** 2
    mean = float(np.mean(ref[mask]))
    mse, noise = float(np.mean(d2[mask])), float(np.mean(var_ref[mask]))
    return (np.sqrt(max(mse - noise, 0)) / mean, np.sqrt(mse) / mean,
            float(np.mean(img[mask]) / mean - 1))


def penumbra_mask(ref, var_ref, unshadowed):
    """Partly shadowed pixels (module docstring), as an (H, W) bool array."""
    r, u = ref.mean(axis=2), unshadowed.mean(axis=2)
    s = np.sqrt(var_ref.mean(axis=2))
    return (u - r > 0.01 * u + 3 * s) & (r > 0.01 * u)


def _fit(rows, key):
    spp = np.array([r["spp"] for r in rows], dtype=np.float64)
    e = np.array([r[key] for r in rows])
    c = float(np.sqrt(np.mean(e ** 2 * spp)))
    slope = float(np.polyfit(np.log(spp), np.log(np.maximum(e, 1e-300)), 1)[0]) if len(rows) > 1 else None
    return c, slope


def _spp_to(rows, key, target):
    """spp at which the error reaches ``target``: log-log interpolation between the two measured
    rows around it; beyond the largest spp, c/sqrt(spp) through that row (conservative for the
    stratified shadow term, whose error falls at least that fast); below the smallest, through
    the smallest."""
    spp = np.array([r["spp"] for r in rows], dtype=np.float64)
    e = np.maximum(np.array([r[key] for r in rows]), 1e-300)
    if e[-1] > target:
        return max(1.0, spp[-1] * (e[-1] / target) ** 2)
    if e[0] <= target:
        return max(1.0, spp[0] * (e[0] / target) ** 2)
    i = int(np.nonzero(e <= target)[0][0])   # first row at or below the target
    a = np.log(e[i] / e[i - 1]) / np.log(spp[i] / spp[i - 1])
    return float(spp[i - 1] * np.exp(np.log(target / e[i - 1]) / a)) if a < 0 else float(spp[i])


def _time_to(rows, key, target):
    c, slope = _fit(rows, key)
    t = rows[-1]["kernel_s"] / rows[-1]["spp"]   # the largest frame: least overhead per spp
    spp = float(_spp_to(rows, key, target))
    spp_fit = max(1.0, (c / target) ** 2)        # one c/sqrt(spp) fit through all rows
    return {"c": c, "slope": slope, "kernel_s_per_spp": t, "spp": spp, "kernel_s": spp * t,
            "spp_fit_all": spp_fit, "kernel_s_fit_all": spp_fit * t,
            "extrapolated": bool(spp > max(r["spp"] for r in rows)),
            # the reference's own noise is over half the raw squared error of the largest row:
            # the corrected error (and so this time) is then uncertain
            "reference_noise_limited": bool(rows[-1][key] ** 2 < 0.5 * rows[-1][key + "_raw"] ** 2)}


def scene_reference(name):
    """(scene path, reference mean, its variance, penumbra mask) of a shipped occluded scene: the
    stored ``path`` reference (float64) and :func:`penumbra_mask` from a 256-spp unshadowed
    analytic render."""
    from mitsuba_hintegral import reference
    from mitsuba_hintegral.io import exrio
    path = os.path.join(_util.ROOT, "scenes", name + ".xml")
    ref, var_ref = exrio.image_arrays(exrio.read_exr(
        os.path.join(_util.ROOT, "tests", "references", name + ".exr"))[0])
    ref, var_ref = ref.astype(np.float64), var_ref.astype(np.float64)
    h, w = ref.shape[:2]
    unsh = reference.render(path, integrator={"type": "hintegral", "shadows": "none"}, spp=256,
                            resolution=(w, h), params={"sampler": "stratified"}).mean
    return path, ref, var_ref, penumbra_mask(ref, var_ref, unsh)


def bench_scene(dr, mi, name, cfg):
    from mitsuba_hintegral import reference
    path, ref, var_ref, pen = scene_reference(name)
    h, w = ref.shape[:2]
    full = np.ones_like(pen)
    scene = mi.load_file(path, res=w, spp=1)  # the scene's own sampler (multijitter)
    scene_p = mi.load_file(path, res=w, spp=1, sampler="independent")  # path: c/sqrt(spp) holds
    scenes = {"residual": scene, "residual_k4": scene, "ratio": scene, "path": scene_p}
    integ = {"residual": mi.load_dict({"type": "hintegral"}),
             "residual_k4": mi.load_dict({"type": "hintegral", "shadow_samples": 4}),
             "ratio": mi.load_dict({"type": "hintegral", "shadows": "ratio"}),
             "path": mi.load_dict({"type": "path", "max_depth": 2})}
    fns, keys = {}, []
    for kind, spps in (("residual", cfg["residual_spp"]), ("residual_k4", cfg["residual_spp"]),
                       ("ratio", cfg["ratio_spp"]), ("path", cfg["path_spp"])):
        for spp in spps:
            fns[(kind, spp)] = (lambda i=integ[kind], s=spp, sc=scenes[kind]:
                                mi.render(sc, integrator=i, spp=s, seed=5))
            keys.append((kind, spp))
    stats, _ = _util.time_group(fns, cfg["reps"])
    rows = {"residual": [], "residual_k4": [], "ratio": [], "path": []}
    for kind, spp in keys:
        img = np.array(mi.render(scenes[kind], integrator=integ[kind], spp=spp, seed=101 + spp),
                       dtype=np.float64)
        img = img[..., :3]
        e_all = _errors(img, ref, var_ref, full)
        e_pen = _errors(img, ref, var_ref, pen) if pen.any() else (float("nan"),) * 3
        rows[kind].append({"spp": spp, "kernel_s": stats[(kind, spp)]["kernel_s_min"],
                           "rel_rmse": e_all[0], "rel_rmse_raw": e_all[1], "mean_bias": e_all[2],
                           "penumbra_rel_rmse": e_pen[0], "penumbra_rel_rmse_raw": e_pen[1],
                           "penumbra_mean_bias": e_pen[2]})
    equal = {}
    for region, key in (("image", "rel_rmse"), ("penumbra", "penumbra_rel_rmse")):
        if region == "penumbra" and not pen.any():
            continue
        p = _time_to(rows["path"], key, TARGET)
        a = _time_to(rows["residual"], key, TARGET)
        a4 = _time_to(rows["residual_k4"], key, TARGET)
        equal[region] = {"path": p, "residual": a, "residual_k4": a4,
                         "ratio_path_over_residual": p["kernel_s"] / a["kernel_s"],
                         "ratio_path_over_residual_k4": p["kernel_s"] / a4["kernel_s"],
                         "ratio_path_over_residual_fit_all": p["kernel_s_fit_all"] / a["kernel_s_fit_all"]}
    # ratio's bias against shadow_samples (one render each, error bars from both images' noise)
    bias = []
    for K in cfg["ratio_K"]:
        img = reference.render(scene, integrator={"type": "hintegral", "shadows": "ratio",
                                                  "shadow_samples": K},
                               spp=cfg["ratio_bias_spp"], variance=True)
        row = {"shadow_samples": K, "spp": cfg["ratio_bias_spp"]}
        for region, m in (("image", full), ("penumbra", pen)):
            if not m.any():
                continue
            mean = float(np.mean(ref[m]))
            n = m.sum() * 3
            se = float(np.sqrt(np.sum(var_ref[m]) + np.sum(img.variance[m]))) / n / mean
            row[region] = {"rel_bias": float(np.mean(img.mean[m]) / mean - 1), "se": se}
        bias.append(row)
    del scene, scene_p, scenes, integ, fns
    return {"scene": f"scenes/{name}.xml", "res": [w, h], "penumbra_pixels": int(pen.sum()),
            "pixels": int(pen.size), "rows": rows, "equal_error": equal, "ratio_bias": bias}


def shadow_cost(mi, cfg):
    """Frame time on an unoccluded scene: residual (default) vs none, interleaved."""
    path = os.path.join(_util.ROOT, "scenes", "plane_rect.xml")
    scene = mi.load_file(path, res=cfg["cost_res"], spp=1)
    ints = {m: mi.load_dict({"type": "hintegral", "shadows": m}) for m in ("none", "residual", "ratio")}
    fns = {m: (lambda i=i: mi.render(scene, integrator=i, spp=4, seed=3)) for m, i in ints.items()}
    stats, _ = _util.time_group(fns, cfg["reps"] + 2)
    out = {"scene": "scenes/plane_rect.xml", "res": cfg["cost_res"], "spp": 4,
           "kernel_s": {m: s["kernel_s_min"] for m, s in stats.items()}}
    out["residual_over_none"] = out["kernel_s"]["residual"] / out["kernel_s"]["none"]
    del scene, ints, fns
    return out


def run(quick=False, scenes=None):
    """Run the shadow benchmark; writes results/shadow.json, returns it."""
    dr, mi, mh = _util.setup()
    from mitsuba_hintegral import reference
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    out = {"machine": _util.machine(), "quick": quick, "config": cfg, "target": TARGET,
           "metric": "sqrt(mean((I-R)^2) - mean(var_R)) / mean(R), R = stored path reference",
           "penumbra": "U - R > 0.01 U + 3 sqrt(var_R) and R > 0.01 U (channel means; U = analytic, shadows='none')",
           "scenes": []}
    for name in scenes or SCENES:
        out["scenes"].append(bench_scene(dr, mi, name, cfg))
        print(f"shadow bench {name}: {time.perf_counter() - t0:.0f} s", flush=True)
        reference.set_variant("llvm_ad_rgb")
    out["cost"] = shadow_cost(mi, cfg)
    out["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "shadow.json"), out)
    return out


def _ratio(x):
    """An equal-error ratio for the table: two significant digits below 10 (0.53×, not 1×)."""
    return f"{x:.2g}" if x < 10 else f"{x:.0f}"


def _t(s):
    return f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.1f} s" if s < 3600 else f"{s / 3600:.1f} h"


def markdown(res):
    """The shadow section of SUMMARY.md."""
    lines = ["### Shadows: `hintegral` (residual, ratio) vs `path` (max_depth 2) on the occluded scenes", "",
             f"Reference: the stored `path` references (96², 16384 spp), their own variance subtracted "
             f"from the mean squared error. Penumbra: {res['penumbra']}. Kernel times, rows of one "
             "scene timed interleaved.", "",
             "| scene | integrator | spp | kernel time | rel. RMSE image | rel. RMSE penumbra | mean bias |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for s in res["scenes"]:
        nm = os.path.basename(s["scene"])
        for kind in ("residual", "residual_k4", "ratio", "path"):
            for r in s["rows"][kind]:
                lines.append(f"| {nm} | {kind} | {r['spp']} | {_t(r['kernel_s'])} | {r['rel_rmse']:.2e} | "
                             f"{r['penumbra_rel_rmse']:.2e} | {r['mean_bias']:+.1e} |")
    lines += ["", f"Equal error ({res['target']:.0e} relative RMSE; spp by log-log interpolation "
                  "between the measured rows, beyond the largest spp c/√spp through it, * = "
                  "extrapolated so; † = the reference's own noise is over half the raw squared "
                  "error of the largest row, so the time is uncertain):", "",
              "| scene | penumbra px | region | path time | residual time | path / residual | "
              "residual_k4 time | path / residual_k4 |",
              "|---|---:|---|---:|---:|---:|---:|---:|"]
    for s in res["scenes"]:
        nm = os.path.basename(s["scene"])
        for region, e in s["equal_error"].items():
            star = lambda d: ("*" if d["extrapolated"] else "") + \
                ("†" if d.get("reference_noise_limited") else "")
            lines.append(f"| {nm} | {s['penumbra_pixels']} | {region} | {_t(e['path']['kernel_s'])}"
                         f"{star(e['path'])} | {_t(e['residual']['kernel_s'])}{star(e['residual'])} | "
                         f"**{_ratio(e['ratio_path_over_residual'])}×** | {_t(e['residual_k4']['kernel_s'])}"
                         f"{star(e['residual_k4'])} | **{_ratio(e['ratio_path_over_residual_k4'])}×** |")
    lines += ["", "Ratio estimator: relative bias of the mean against shadow_samples (± 1 SE):", "",
              "| scene | K | spp | bias image | bias penumbra |", "|---|---:|---:|---:|---:|"]
    for s in res["scenes"]:
        nm = os.path.basename(s["scene"])
        for b in s["ratio_bias"]:
            f = lambda r: f"{r['rel_bias']:+.2e} ± {r['se']:.1e}" if r else "–"
            lines.append(f"| {nm} | {b['shadow_samples']} | {b['spp']} | {f(b.get('image'))} | "
                         f"{f(b.get('penumbra'))} |")
    c = res["cost"]
    lines += ["", f"Cost of shadows without occluders (`{c['scene']}`, {c['res']}², {c['spp']} spp): "
                  f"none {_t(c['kernel_s']['none'])}, residual {_t(c['kernel_s']['residual'])}, ratio "
                  f"{_t(c['kernel_s']['ratio'])} per frame: residual / none = "
                  f"**{c['residual_over_none']:.2f}×**.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv, scenes=[a for a in sys.argv[1:] if not a.startswith("--")] or None)
    print(markdown(r))
