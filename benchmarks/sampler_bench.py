"""Pixel-sampler benchmark: relative RMSE vs spp of the analytic image for Mitsuba's samplers.

    python benchmarks/sampler_bench.py [--quick]      (or through run.py --only sampler)

Two scenes at 128², each rendered by ``hintegral`` (tol 1e-5) with each of ``independent``,
``stratified``, ``multijitter``, ``orthogonal`` and ``ldsampler`` at each spp, two seeds,
compared with a reference; the relative RMSE (RMSE / mean pixel value) is averaged in mean
square over the seeds. The sample count each sampler actually used is recorded (``stratified``
rounds up to a square, ``orthogonal`` to the square of a prime, ``ldsampler`` to a power of 4,
``multijitter`` to r·ceil(n/r) with r = floor(sqrt(n))).

* ``scenes/plane_rect.xml`` (no occluder): the analytic image has no shading noise, its only
  error is pixel antialiasing (box filter), so how fast it converges is decided by the sampler.
* ``scenes/ball_over_floor.xml`` with ``shadows="residual"`` (the default, 1 shadow sample): a
  ball shadows the glossy floor, so the image also carries the shadow term's Monte Carlo noise.
  That term draws its light choice from the pixel sampler (``next_1d``) and its light samples
  from a PCG32 stream per lane seeded by a ``next_2d`` of the pixel sampler
  (docs/design.md §8.2), so the sampler also decides whether it stays unbiased: the reference is
  rendered with ``multijitter`` and with ``independent``, and their difference is reported
  against their estimated own errors (a sampler-dependent bias would show as an excess).

Reference: the analytic image at ``ref_spp`` with ``multijitter`` and, separately, with
``independent`` as a check that does not favour any low-discrepancy sampler; each is the mean of
two seeds, and its own error is estimated from the two halves (reported).
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
SCENES = ("plane_rect", "ball_over_floor")
INTEGRATOR = {"plane_rect": None,
              "ball_over_floor": {"type": "hintegral", "shadows": "residual", "shadow_samples": 1}}
CONFIG = {"full": dict(res=128, spps=[1, 4, 16, 64, 256], ref_spp=4096, seeds=(1, 2)),
          "quick": dict(res=64, spps=[1, 4, 16, 64], ref_spp=1024, seeds=(1, 2))}


def _scene_path(name):
    return os.path.join(_util.ROOT, "scenes", name + ".xml")


def _render(mi, name, sampler, res, spp, seed, cache={}):
    key = (name, sampler, res, spp)
    if key not in cache:
        cache.clear()  # one scene alive at a time
        scene = mi.load_file(_scene_path(name), res=res, spp=spp, sampler=sampler)
        spec = INTEGRATOR[name]
        cache[key] = (scene, mi.load_dict(spec) if spec else scene.integrator())
    scene, integ = cache[key]
    used = scene.sensors()[0].sampler().sample_count()
    img = mi.render(scene, integrator=integ, spp=used, seed=seed)
    return np.array(img, dtype=np.float64), used


def reference(mi, name, sampler, res, spp):
    """Mean of two seeds and its own relative RMSE, estimated from the halves."""
    a1, used = _render(mi, name, sampler, res, spp, seed=1000)
    a2, _ = _render(mi, name, sampler, res, spp, seed=2000)
    ref = (a1 + a2) / 2
    return ref, {"sampler": sampler, "spp": 2 * used,
                 "rel_rmse_estimate": float(np.sqrt(np.mean((a1 - a2) ** 2) / 4) / np.mean(ref)),
                 "mean": float(np.mean(ref))}


def run_scene(mi, name, cfg):
    ref, info = reference(mi, name, "multijitter", cfg["res"], cfg["ref_spp"])
    ref_i, info_i = reference(mi, name, "independent", cfg["res"], cfg["ref_spp"])
    info["rel_diff_to_independent_reference"] = float(np.sqrt(np.mean((ref - ref_i) ** 2)) / np.mean(ref))
    # if both are unbiased, the expected RMS difference is the two own errors in quadrature
    info["expected_rel_diff"] = float(np.hypot(info["rel_rmse_estimate"], info_i["rel_rmse_estimate"]))
    info["rel_diff_of_means"] = float(np.mean(ref) / np.mean(ref_i) - 1)
    info["independent_reference"] = info_i
    mean = float(np.mean(ref))
    rows = []
    for sampler in SAMPLERS:
        for spp in cfg["spps"]:
            mses, used = [], None
            for seed in cfg["seeds"]:
                img, used = _render(mi, name, sampler, cfg["res"], spp, seed)
                mses.append(float(np.mean((img - ref) ** 2)))
            rows.append({"sampler": sampler, "spp_requested": spp, "spp": int(used),
                         "rel_rmse": float(np.sqrt(np.mean(mses))) / mean})
    spec = INTEGRATOR[name]
    label = ("hintegral, " + ", ".join(f"{k}={v!r}" for k, v in spec.items() if k != "type")
             if spec else "the scene's")
    return {"scene": f"scenes/{name}.xml", "integrator": label,
            "reference": info, "rows": rows}


def run(quick=False):
    dr, mi, mh = _util.setup()
    mi.set_log_level(mi.LogLevel.Error)  # the samplers' rounding warnings (recorded per row)
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    res = {"machine": _util.machine(), "uptime_at_start": _util_uptime(), "quick": quick,
           "config": cfg, "scenes": [run_scene(mi, name, cfg) for name in SCENES]}
    res["load_avg_at_end"] = os.getloadavg()[0]
    res["uptime_at_end"] = _util_uptime()
    res["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "sampler.json"), res)
    return res


def _util_uptime():
    """The 1 / 5 / 15 minute load averages, as ``uptime`` prints them."""
    return "load average: " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def _scene_markdown(cfg, sc):
    ri = sc["reference"]
    spps = cfg["spps"]
    lines = [f"#### `{sc['scene']}` (integrator: {sc['integrator']})", "",
             f"Reference: analytic, {ri['sampler']} at {ri['spp']} spp (two seeds averaged; its own "
             f"error from the two halves {ri['rel_rmse_estimate']:.1e}); it differs from an "
             f"independent-sampler reference at {ri['independent_reference']['spp']} spp by "
             f"{ri['rel_diff_to_independent_reference']:.1e} RMS (expected from the two own errors "
             f"{ri.get('expected_rel_diff', float('nan')):.1e}) and by "
             f"{ri.get('rel_diff_of_means', float('nan')):+.1e} in the image mean.", "",
             "| sampler | " + " | ".join(f"{s} spp" for s in spps) + " |",
             "|---|" + "---:|" * len(spps)]
    for sampler in SAMPLERS:
        cells = []
        for r in sc["rows"]:
            if r["sampler"] == sampler:
                used = "" if r["spp"] == r["spp_requested"] else f" ({r['spp']})"
                cells.append(f"{r['rel_rmse']:.1e}{used}")
        lines.append(f"| `{sampler}` | " + " | ".join(cells) + " |")
    return lines


def markdown(res):
    cfg = res["config"]
    if "scenes" not in res:  # a result file from before the second scene
        res = dict(res, scenes=[{"scene": res["scene"], "integrator": "the scene's",
                                 "reference": res["reference"], "rows": res["rows"]}])
    lines = [f"### Pixel samplers: analytic images at {cfg['res']}², relative RMSE vs spp", "",
             f"Run {res['machine']['date']}, {res.get('uptime_at_start', '')} at start, "
             f"{res.get('uptime_at_end', '')} at end. Error: mean square over seeds "
             f"{', '.join(map(str, cfg['seeds']))}; a number in brackets is the spp the sampler "
             "used instead of the one asked for.", ""]
    for sc in res["scenes"]:
        lines += _scene_markdown(cfg, sc) + [""]
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
