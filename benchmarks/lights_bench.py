"""Frame cost against the number of lights, with and without the edge loop's light culling and
its specular cull.

Scene: ``tests/helpers/light_rooms.py``'s room (glossy ``ttphong`` floor, ``diffuse`` walls and
ceiling) with 1, 4, 16 and 64 ``ttarea`` rectangles: three quarters under the ceiling facing
down (the ceiling is behind them), a quarter on the walls facing into the room or up (the wall
they hang on, and for uplights the floor, are behind them). ``shadows="none"``: the analytic edge
sum alone (the shadow rays' cost does not depend on the number of lights). Independent sampler,
1 spp, at 256² and 512².

For each (lights, resolution), three variants timed interleaved in one run (kernel time of one
evaluated ``mi.render`` after a warm-up that compiles, the sum of the kernels' ``execution_time``;
minimum over the rounds, each round one frame of each back to back):

* ``all_edges``: ``edge_topology.CULL_LIGHTS = False`` (every lane visits every edge, the loop
  before docs/design.md §4.4's culling);
* ``culled``: ``CULL_LIGHTS = True``, ``CULL_SPECULAR = False`` (lights behind a lane or below its
  horizon skipped exactly, §4.4.1);
* ``spec_culled``: both True (also the specular terms whose lobe mass is provably at most 0.1 tol
  dropped, §4.4.3).

Their images are compared with the ``all_edges`` one (``identical``: culled equal bit for bit;
``max_abs_diff``, ``spec_max_abs_diff``: the largest pixel difference, and ``spec_budget``, a
bound on it that the specular cull guarantees: 0.1 tol max(k_s) L_e Y per light, summed over the
lights, with its yardstick Y <= 1 taken as 1 here, docs/design.md §4.4.3). The
speed-ups are the medians over the rounds of each round's ratios (on a shared machine the load
moves between rounds).

Run ``python benchmarks/lights_bench.py [--quick]`` or through ``run.py --only lights``.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

CONFIG = {"full": dict(lights=[1, 4, 16, 64], res=[256, 512], reps=5),
          "quick": dict(lights=[1, 4, 16, 64], res=[256], reps=2)}


def run(quick=False):
    """Run the benchmark; writes results/lights.json and returns it."""
    dr, mi, mh = _util.setup()
    sys.path.insert(0, os.path.join(_util.ROOT, "tests"))
    from helpers import light_rooms
    from mitsuba_hintegral.render import edge_topology
    cfg = CONFIG["quick" if quick else "full"]
    variants = {"all_edges": (False, False), "culled": (True, False), "spec_culled": (True, True)}
    t0 = time.perf_counter()
    machine = _util.machine()
    rows = []
    try:
        for res in cfg["res"]:
            for n in cfg["lights"]:
                d = light_rooms.room(mi, n, res=res, spp=1, shadows="none")
                scene = mi.load_dict(d)

                def frame(cull, spec):
                    def f():
                        edge_topology.CULL_LIGHTS = cull
                        edge_topology.CULL_SPECULAR = spec
                        return mi.render(scene, seed=1)
                    return f
                load0 = os.getloadavg()[0]
                fns = {k: frame(*v) for k, v in variants.items()}
                for fn in fns.values():          # warm-up: compiles
                    _util.kernel_seconds(fn)
                ks = {k: [] for k in fns}
                outs = {}
                for _ in range(cfg["reps"]):     # rounds: before, after, back to back
                    for k, fn in fns.items():
                        t, _, outs[k] = _util.kernel_seconds(fn)
                        ks[k].append(t)
                ratios = [b / a for a, b in zip(ks["all_edges"], ks["culled"])]
                s_ratios = [b / a for a, b in zip(ks["all_edges"], ks["spec_culled"])]
                s_c_ratios = [b / a for a, b in zip(ks["culled"], ks["spec_culled"])]
                a, b, c = (np.array(outs[k]) for k in variants)
                # a bound on a pixel's change that the specular cull guarantees: 0.1 tol k_s L_e Y
                # per light with Y <= 1 (the room's largest k_s, each light's radiance; tol: the
                # integrator's default)
                tol = getattr(scene.integrator(), "tol", 1e-5)
                ks_max = max(v["bsdf"]["specular_reflectance"] for v in d.values()
                             if isinstance(v, dict) and v.get("bsdf", {}).get("type") == "ttphong")
                le = sum(v["emitter"]["radiance"]["value"][0] for v in d.values()
                         if isinstance(v, dict) and "emitter" in v)
                row = {"lights": n, "res": res, "identical": bool(np.array_equal(a, b)),
                       "max_abs_diff": float(np.max(np.abs(a - b))),
                       "spec_max_abs_diff": float(np.max(np.abs(a - c))),
                       "spec_max_abs_diff_vs_culled": float(np.max(np.abs(b - c))),
                       "spec_budget": 0.1 * tol * ks_max * le,
                       "load_avg_before": load0, "load_avg_after": os.getloadavg()[0]}
                for k in variants:
                    row[k + "_kernel_s"] = min(ks[k])
                    row[k + "_kernel_s_median"] = float(np.median(ks[k]))
                    row[k + "_ms_per_light"] = min(ks[k]) * 1e3 / n
                # the ratio of each round's frames (taken seconds apart, under the same load),
                # median over the rounds: steadier than the ratio of minima on a loaded machine
                row["culled_over_all_edges"] = float(np.median(ratios))
                row["spec_culled_over_all_edges"] = float(np.median(s_ratios))
                row["spec_culled_over_culled"] = float(np.median(s_c_ratios))
                row["round_ratios"] = ratios
                row["round_ratios_spec_over_culled"] = s_c_ratios
                rows.append(row)
                print(f"{res}² {n:3d} lights: all edges {row['all_edges_kernel_s'] * 1e3:7.1f} ms, "
                      f"culled {row['culled_kernel_s'] * 1e3:7.1f} ms ({row['culled_over_all_edges']:.2f}×), "
                      f"+ specular cull {row['spec_culled_kernel_s'] * 1e3:7.1f} ms "
                      f"({row['spec_culled_over_all_edges']:.2f}×, {row['spec_culled_over_culled']:.2f}× culled; "
                      f"{row['spec_culled_ms_per_light']:.2f} ms/light), identical {row['identical']}, "
                      f"spec max diff {row['spec_max_abs_diff']:.1e} (budget {row['spec_budget']:.1e}), "
                      f"load {load0:.1f}", flush=True)
                del scene
    finally:
        edge_topology.CULL_LIGHTS = True
        edge_topology.CULL_SPECULAR = True
    slopes = {}
    for res in cfg["res"]:
        r = [x for x in rows if x["res"] == res]
        ns = np.array([x["lights"] for x in r], dtype=np.float64)
        for k in variants:
            t = np.array([x[k + "_kernel_s"] for x in r]) * 1e3
            slope, icpt = np.polyfit(ns, t, 1)
            slopes[f"{res}_{k}"] = {"ms_per_light": float(slope), "ms_intercept": float(icpt)}
    out = {"machine": machine, "quick": quick, "config": cfg, "rows": rows, "fit": slopes,
           "scene": "tests/helpers/light_rooms.py room(n), shadows=none, independent, 1 spp",
           "seconds": time.perf_counter() - t0}
    _util.write_json(os.path.join(_util.RESULTS, "lights.json"), out)
    return out


def markdown(res):
    """The lights section of SUMMARY.md."""
    lines = ["### Frame cost against the number of lights (`benchmarks/lights_bench.py`)", "",
             f"Scene: {res['scene']}. Kernel time of one frame (min of {res['config']['reps']} rounds "
             "after a warm-up): the loop that visits every edge (before), the culled loop (culled) and "
             "the culled loop with the specular cull (spec), timed back to back in each round; ratios: "
             "the medians of the rounds' ratios; `identical`: the culled image equal to before bit for "
             "bit; spec diff: the specular cull's largest pixel change against before, and a bound it "
             "guarantees (0.1 tol k_s L_e per light). Load average before → after each row.", "",
             "| res | lights | before | per light | culled | per light | spec | per light "
             "| culled/before | spec/before | spec/culled | identical | spec diff (bound) | load |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|---:|---:|"]
    for r in res["rows"]:
        lines.append(f"| {r['res']}² | {r['lights']} | {r['all_edges_kernel_s'] * 1e3:.1f} ms | "
                     f"{r['all_edges_ms_per_light']:.2f} ms | {r['culled_kernel_s'] * 1e3:.1f} ms | "
                     f"{r['culled_ms_per_light']:.2f} ms | {r['spec_culled_kernel_s'] * 1e3:.1f} ms | "
                     f"{r['spec_culled_ms_per_light']:.2f} ms | {r['culled_over_all_edges']:.2f} | "
                     f"{r['spec_culled_over_all_edges']:.2f} | {r['spec_culled_over_culled']:.2f} | "
                     f"{'yes' if r['identical'] else 'no (max %.1e)' % r['max_abs_diff']} | "
                     f"{r['spec_max_abs_diff']:.1e} ({r['spec_budget']:.1e}) | "
                     f"{r['load_avg_before']:.1f} → {r['load_avg_after']:.1f} |")
    lines += ["", "Least-squares line through the four points (kernel ms = a + b · lights):", ""]
    names = {"all_edges": "before", "culled": "culled", "spec_culled": "culled + specular cull"}
    for k, v in res["fit"].items():
        r, which = k.split("_", 1)
        lines.append(f"- {r}², {names[which]}: b = {v['ms_per_light']:.2f} ms "
                     f"per light, a = {v['ms_intercept']:.1f} ms")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
