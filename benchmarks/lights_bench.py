"""Frame cost against the number of lights, with and without the edge loop's light culling.

Scene: ``tests/helpers/light_rooms.py``'s room (glossy ``ttphong`` floor, ``diffuse`` walls and
ceiling) with 1, 4, 16 and 64 ``ttarea`` rectangles: three quarters under the ceiling facing
down (the ceiling is behind them), a quarter on the walls facing into the room or up (the wall
they hang on, and for uplights the floor, are behind them). ``shadows="none"``: the analytic edge
sum alone (the shadow rays' cost does not depend on the number of lights). Independent sampler,
1 spp, at 256² and 512².

For each (lights, resolution): ``edge_topology.CULL_LIGHTS`` False (every lane visits every edge,
the loop before docs/design.md §4.4's culling) and True, timed interleaved in one run (kernel time
of one evaluated ``mi.render`` after a warm-up that compiles, the sum of the kernels'
``execution_time``; minimum over the rounds, each round one frame of each back to back), and
their images compared (``identical``: equal bit for bit). The speed-up is the median over the
rounds of each round's after/before ratio (on a shared machine the load moves between rounds).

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
    t0 = time.perf_counter()
    machine = _util.machine()
    rows = []
    try:
        for res in cfg["res"]:
            for n in cfg["lights"]:
                scene = mi.load_dict(light_rooms.room(mi, n, res=res, spp=1, shadows="none"))

                def frame(cull):
                    def f():
                        edge_topology.CULL_LIGHTS = cull
                        return mi.render(scene, seed=1)
                    return f
                load0 = os.getloadavg()[0]
                fns = {"all_edges": frame(False), "culled": frame(True)}
                for fn in fns.values():          # warm-up: compiles
                    _util.kernel_seconds(fn)
                ks = {k: [] for k in fns}
                outs = {}
                for _ in range(cfg["reps"]):     # rounds: before, after, back to back
                    for k, fn in fns.items():
                        t, _, outs[k] = _util.kernel_seconds(fn)
                        ks[k].append(t)
                ratios = [b / a for a, b in zip(ks["all_edges"], ks["culled"])]
                a, b = np.array(outs["all_edges"]), np.array(outs["culled"])
                row = {"lights": n, "res": res, "identical": bool(np.array_equal(a, b)),
                       "max_abs_diff": float(np.max(np.abs(a - b))),
                       "load_avg_before": load0, "load_avg_after": os.getloadavg()[0]}
                for k in ("all_edges", "culled"):
                    row[k + "_kernel_s"] = min(ks[k])
                    row[k + "_kernel_s_median"] = float(np.median(ks[k]))
                    row[k + "_ms_per_light"] = min(ks[k]) * 1e3 / n
                # the ratio of each round's two frames (taken seconds apart, under the same load),
                # median over the rounds: steadier than the ratio of minima on a loaded machine
                row["culled_over_all_edges"] = float(np.median(ratios))
                row["round_ratios"] = ratios
                rows.append(row)
                print(f"{res}² {n:3d} lights: all edges {row['all_edges_kernel_s'] * 1e3:7.1f} ms, "
                      f"culled {row['culled_kernel_s'] * 1e3:7.1f} ms ({row['culled_over_all_edges']:.2f}×), "
                      f"identical {row['identical']}, load {load0:.1f}", flush=True)
                del scene
    finally:
        edge_topology.CULL_LIGHTS = True
    slopes = {}
    for res in cfg["res"]:
        r = [x for x in rows if x["res"] == res]
        ns = np.array([x["lights"] for x in r], dtype=np.float64)
        for k in ("all_edges", "culled"):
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
             "after a warm-up), the loop that visits every edge (before) and the culled loop (after) "
             "timed back to back in each round; after/before: the median of the rounds' ratios; "
             "`identical`: the two images equal bit for bit. Load average before → after each row.", "",
             "| res | lights | before: kernel | per light | after: kernel | per light | after/before | identical | load |",
             "|---:|---:|---:|---:|---:|---:|---:|:---:|---:|"]
    for r in res["rows"]:
        lines.append(f"| {r['res']}² | {r['lights']} | {r['all_edges_kernel_s'] * 1e3:.1f} ms | "
                     f"{r['all_edges_ms_per_light']:.2f} ms | {r['culled_kernel_s'] * 1e3:.1f} ms | "
                     f"{r['culled_ms_per_light']:.2f} ms | {r['culled_over_all_edges']:.2f} | "
                     f"{'yes' if r['identical'] else 'no (max %.1e)' % r['max_abs_diff']} | "
                     f"{r['load_avg_before']:.1f} → {r['load_avg_after']:.1f} |")
    lines += ["", "Least-squares line through the four points (kernel ms = a + b · lights):", ""]
    for k, v in res["fit"].items():
        r, which = k.split("_", 1)
        lines.append(f"- {r}², {'before' if which == 'all_edges' else 'after'}: b = {v['ms_per_light']:.2f} ms "
                     f"per light, a = {v['ms_intercept']:.1f} ms")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv)
    print(markdown(r))
