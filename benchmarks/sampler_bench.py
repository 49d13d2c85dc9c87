"""Pixel-sampler benchmark: relative RMSE vs spp of the analytic image for Mitsuba's samplers.

    python benchmarks/sampler_bench.py [--quick]      (or through run.py --only sampler)

The analytic image (``hintegral``, tol 1e-5) of ``scenes/plane_rect.xml`` has no shading noise:
its only error is pixel antialiasing (box filter), so how fast it converges with spp is decided
by the pixel sampler. For each of ``independent``, ``stratified``, ``multijitter``,
``orthogonal`` and ``ldsampler`` and each spp, two renders with different seeds are compared with
a reference, the relative RMSE (RMSE / mean pixel value) averaged in mean square over the seeds.
The sample count each sampler actually used is recorded (``stratified`` rounds to a square,
``orthogonal`` to the square of a prime, ``ldsampler`` to a power of two).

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

SCENE = os.path.join(_util.ROOT, "scenes", "plane_rect.xml")
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
CONFIG = {"full": dict(res=128, spps=[1, 4, 16, 64, 256], ref_spp=4096, seeds=(1, 2)),
          "quick": dict(res=64, spps=[1, 4, 16, 64], ref_spp=1024, seeds=(1, 2))}


def _render(mi, sampler, res, spp, seed):
    scene = mi.load_file(SCENE, res=res, spp=spp, sampler=sampler)
    used = scene.sensors()[0].sampler().sample_count()
    img = mi.render(scene, spp=used, seed=seed)
    return np.array(img, dtype=np.float64), used


def reference(mi, sampler, res, spp):
    a1, used = _render(mi, sampler, res, spp, seed=1000)
    a2, _ = _render(mi, sampler, res, spp, seed=2000)
    ref = (a1 + a2) / 2
    return ref, {"sampler": sampler, "spp": 2 * used,
                 "rel_rmse_estimate": float(np.sqrt(np.mean((a1 - a2) ** 2) / 4) / np.mean(ref))}


def run(quick=False):
    dr, mi, mh = _util.setup()
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    res = {"machine": _util.machine(), "quick": quick, "config": cfg, "scene": "scenes/plane_rect.xml"}
    ref, info = reference(mi, "multijitter", cfg["res"], cfg["ref_spp"])
    ref_i, info_i = reference(mi, "independent", cfg["res"], cfg["ref_spp"])
    info["rel_diff_to_independent_reference"] = float(np.sqrt(np.mean((ref - ref_i) ** 2)) / np.mean(ref))
    info["independent_reference"] = info_i
    res["reference"] = info
    mean = float(np.mean(ref))
    rows = []
    for sampler in SAMPLERS:
        for spp in cfg["spps"]:
            mses, used = [], None
            for seed in cfg["seeds"]:
                img, used = _render(mi, sampler, cfg["res"], spp, seed)
                mses.append(float(np.mean((img - ref) ** 2)))
            rows.append({"sampler": sampler, "spp_requested": spp, "spp": int(used),
                         "rel_rmse": float(np.sqrt(np.mean(mses))) / mean})
    res["rows"] = rows
    res["load_avg_at_end"] = os.getloadavg()[0]
    res["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "sampler.json"), res)
    return res


def markdown(res):
    cfg, ri = res["config"], res["reference"]
    spps = cfg["spps"]
    lines = [f"### Pixel samplers: analytic `{res['scene']}` at {cfg['res']}², relative RMSE vs spp",
             "",
             f"Reference: analytic, {ri['sampler']} at {ri['spp']} spp (two seeds averaged; its own "
             f"error from the two halves {ri['rel_rmse_estimate']:.1e}; it differs from an "
             f"independent-sampler reference at {ri['independent_reference']['spp']} spp by "
             f"{ri['rel_diff_to_independent_reference']:.1e}, that one's own error being "
             f"{ri['independent_reference']['rel_rmse_estimate']:.1e}). Error: mean square over seeds "
             f"{', '.join(map(str, cfg['seeds']))}; the spp column is what each sampler used.", "",
             "| sampler | " + " | ".join(f"{s} spp" for s in spps) + " |",
             "|---|" + "---:|" * len(spps)]
    for sampler in SAMPLERS:
        cells = []
        for r in res["rows"]:
            if r["sampler"] == sampler:
                used = "" if r["spp"] == r["spp_requested"] else f" ({r['spp']})"
                cells.append(f"{r['rel_rmse']:.1e}{used}")
        lines.append(f"| `{sampler}` | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
