"""Exact shadows: ``hintegral`` with ``shadows="exact"`` against ``residual`` and Mitsuba's ``path``
(max_depth 2) at equal error, and the exact term's cost against occluder triangles and lights.

Run ``python benchmarks/exact_bench.py [--quick] [SCENE ...]`` or through ``run.py`` (``make
bench``); writes ``benchmarks/results/exact.json``.

* **Equal error.** Every shipped occluded scene (tests/render/test_regression.py ``OCCLUDED``) at
  its reference's resolution (96²) with its own sampler (multijitter, as a user renders it). The
  three estimators are unbiased (their images pass the regression rule against the stored
  ``path`` references: tests/render/test_exact_scenes.py, test_regression.py), so an image's
  error is its spread about the truth: relative RMSE(spp) = the per-pixel standard deviation over
  ``seeds`` independent renders, RMS over the region, / the region's mean. Measured at two spp
  per integrator; the spp that reaches a target follows the measured decay exponent (bounded to
  [-1, -0.5]), its time that spp times the kernel time per spp (rows timed interleaved in one
  run: warm-up, round-robin, minimum kernel time; ``_util.time_group``). Targets 1e-2 and 1e-3,
  over the whole image and over the penumbra pixels (``shadow_bench.penumbra_mask``: partly
  shadowed in the stored reference). The analytic images' error is pixel-footprint noise (plus R
  where two layers overlap or a shape is no mesh); path's is that and the light sampling.
* **Scaling.** An icosphere of 20 · 4^s faces (s = 1 ... 6, and a 12-face cube) over a glossy
  floor under one light, 128², 4 spp: ``exact``, ``residual`` and ``none`` frame kernel times,
  interleaved; and the 5120-face ball under 1, 2, 4 and 8 lights.
"""
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402

CONFIG = {"full": dict(spp={"exact": (4, 16), "residual": (4, 16), "path": (16, 64)}, seeds=4,
                       reps=3, subdiv=[1, 2, 3, 4, 5, 6], lights=[1, 2, 4, 8], scale_res=128,
                       scale_spp=4),
          "quick": dict(spp={"exact": (2, 8), "residual": (2, 8), "path": (8, 32)}, seeds=3,
                        reps=1, subdiv=[1, 3, 4], lights=[1, 2], scale_res=64, scale_spp=2)}
TARGETS = (1e-2, 1e-3)
INTEGRATORS = {"exact": {"type": "hintegral", "shadows": "exact"},
               "residual": {"type": "hintegral", "shadows": "residual"},
               "path": {"type": "path", "max_depth": 2}}


def _seed_error(mi, scene, integ, spp, seeds, mask):
    """Relative RMSE of one image at ``spp`` over ``mask``: the spread of ``seeds`` independent
    renders about their mean (their error, for an unbiased estimator), per pixel and channel,
    divided by the image mean."""
    imgs = np.array([np.array(mi.render(scene, integrator=integ, spp=spp, seed=1000 + 17 * k),
                              dtype=np.float64)[..., :3] for k in range(seeds)])
    var = imgs.var(axis=0, ddof=1)
    return float(np.sqrt(np.mean(var[mask])) / np.mean(imgs.mean(axis=0)[mask]))


def _spp_for(e1, s1, e2, s2, target):
    """spp at which the error reaches ``target``, from the errors e1, e2 at spp s1 < s2: the
    measured decay exponent (bounded to [-1, -0.5]: between a smooth and a random image)."""
    a = np.log(e2 / e1) / np.log(s2 / s1) if e1 > 0 and e2 > 0 else -0.5
    a = float(np.clip(a, -1.0, -0.5))
    return max(1.0, s2 * (target / e2) ** (1 / a)), a


def bench_scene(mi, name, cfg):
    import shadow_bench
    path, ref, var_ref, pen = shadow_bench.scene_reference(name)
    h, w = ref.shape[:2]
    full = np.ones_like(pen)
    scene = mi.load_file(path, res=w, spp=1)          # the scene's own sampler (multijitter)
    integ = {k: mi.load_dict(v) for k, v in INTEGRATORS.items()}
    fns = {k: (lambda i=integ[k], s=cfg["spp"][k][1]: mi.render(scene, integrator=i, spp=s, seed=5))
           for k in INTEGRATORS}
    stats, _ = _util.time_group(fns, cfg["reps"])
    rows = {}
    for k in INTEGRATORS:
        s1, s2 = cfg["spp"][k]
        t = stats[k]["kernel_s_min"] / s2
        row = {"kernel_s_per_spp": t, "spp_rows": [s1, s2], "seeds": cfg["seeds"]}
        for region, m in (("image", full), ("penumbra", pen)):
            if not m.any():
                continue
            e1 = _seed_error(mi, scene, integ[k], s1, cfg["seeds"], m)
            e2 = _seed_error(mi, scene, integ[k], s2, cfg["seeds"], m)
            row[region] = {"rel_rmse": [e1, e2]}
            for tgt in TARGETS:
                spp, a = _spp_for(e1, s1, e2, s2, tgt)
                row[region][f"{tgt:.0e}"] = {"spp": spp, "kernel_s": spp * t, "exponent": a,
                                             "extrapolated": bool(spp > s2)}
        rows[k] = row
    equal = {}
    for region in ("image", "penumbra"):
        if region not in rows["exact"]:
            continue
        for tgt in TARGETS:
            key = f"{tgt:.0e}"
            te = rows["exact"][region][key]["kernel_s"]
            equal[f"{region}_{key}"] = {
                "path_over_exact": rows["path"][region][key]["kernel_s"] / te,
                "residual_over_exact": rows["residual"][region][key]["kernel_s"] / te}
    del scene, integ, fns
    return {"scene": f"scenes/{name}.xml", "res": [w, h], "penumbra_pixels": int(pen.sum()),
            "rows": rows, "equal_error": equal}


def _ball_scene(faces_file, lights, res, spp):
    """A glossy floor, a mesh ball and ``lights`` rectangle lights in a row (XML text)."""
    ls = []
    for i in range(lights):
        x = (i - (lights - 1) / 2) * 0.9
        ls.append(f'''<shape type="rectangle"><transform name="to_world"><scale x="0.35" y="0.3"/>
            <rotate x="1" angle="180"/><translate x="{x}" y="1.1" z="1.7"/></transform>
            <emitter type="ttarea"><rgb name="radiance" value="6, 6, 6"/></emitter></shape>''')
    ball = (f'<shape type="ply"><string name="filename" value="{faces_file}"/>'
            '<boolean name="face_normals" value="true"/>' if faces_file.endswith(".ply")
            else '<shape type="cube">')
    return f'''<scene version="3.0.0">
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, -5, 3" target="0, 0.3, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/>
            <rfilter type="box"/></film></sensor>
    <shape type="rectangle"><transform name="to_world"><scale value="3"/></transform>
        <bsdf type="ttphong"><rgb name="diffuse_reflectance" value="0.35, 0.3, 0.25"/>
        <float name="specular_reflectance" value="0.5"/><float name="exponent" value="50"/></bsdf></shape>
    {ball}<transform name="to_world"><scale value="0.35"/><translate x="0" y="0.7" z="0.55"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf></shape>
    {"".join(ls)}
</scene>'''


def scaling(mi, cfg):
    """Frame kernel times of exact, residual and none against the occluder's faces and the
    number of lights (module docstring)."""
    sys.path.insert(0, os.path.join(_util.ROOT, "scenes"))
    import make_meshes
    out = {"faces": [], "lights": [], "res": cfg["scale_res"], "spp": cfg["scale_spp"]}
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("cube", 12, 1)] + [(f"ico{s}", 20 * 4 ** s, 1) for s in cfg["subdiv"]]
        cases += [("ico4", 5120, n) for n in cfg["lights"] if n > 1]
        for label, faces, lights in cases:
            f = "cube"
            if label != "cube":
                f = os.path.join(tmp, label + ".ply")
                if not os.path.exists(f):
                    make_meshes.write_ply(f, *make_meshes.icosphere(int(label[3:])), binary=True)
            xml = os.path.join(tmp, f"{label}_{lights}.xml")
            with open(xml, "w") as fh:
                fh.write(_ball_scene(f, lights, cfg["scale_res"], cfg["scale_spp"]))
            scene = mi.load_file(xml)
            ints = {m: mi.load_dict({"type": "hintegral", "shadows": m}) for m in ("none", "residual", "exact")}
            fns = {m: (lambda i=i: mi.render(scene, integrator=i, spp=cfg["scale_spp"], seed=3))
                   for m, i in ints.items()}
            stats, _ = _util.time_group(fns, cfg["reps"])
            row = {"faces": faces, "lights": lights,
                   "kernel_s": {m: s["kernel_s_min"] for m, s in stats.items()}}
            row["exact_over_none"] = row["kernel_s"]["exact"] / row["kernel_s"]["none"]
            row["exact_over_residual"] = row["kernel_s"]["exact"] / row["kernel_s"]["residual"]
            (out["faces"] if lights == 1 else out["lights"]).append(row)
            if lights == 1 and faces == 5120:
                out["lights"].insert(0, row)
            print(f"exact scaling {label} x{lights}: exact/none {row['exact_over_none']:.1f}", flush=True)
            del scene, ints, fns
    return out


def run(quick=False, scenes=None):
    """Run the exact-shadow benchmark; writes results/exact.json, returns it."""
    dr, mi, mh = _util.setup()
    from mitsuba_hintegral import reference
    sys.path.insert(0, os.path.join(_util.ROOT, "tests", "render"))
    sys.path.insert(0, os.path.join(_util.ROOT, "tests"))
    from test_regression import OCCLUDED
    cfg = CONFIG["quick" if quick else "full"]
    t0 = time.perf_counter()
    out = {"machine": _util.machine(), "quick": quick, "config": cfg, "targets": list(TARGETS),
           "metric": "relative RMSE = spread of independent renders / image mean, at two spp; "
                     "the spp of a target by the measured decay exponent",
           "scenes": []}
    for name in scenes or sorted(OCCLUDED):
        out["scenes"].append(bench_scene(mi, name, cfg))
        print(f"exact bench {name}: {time.perf_counter() - t0:.0f} s", flush=True)
        reference.set_variant("llvm_ad_rgb")
    out["scaling"] = scaling(mi, cfg)
    out["seconds"] = time.perf_counter() - t0
    _util.write_json(os.path.join(_util.RESULTS, "exact.json"), out)
    return out


def _x(v):
    return "–" if v is None else (f"{v:.2g}" if v < 10 else f"{v:.0f}")


def markdown(res):
    """The exact-shadow section of SUMMARY.md."""
    lines = ["### Exact shadows: time to equal error, `path` / `exact` and `residual` / `exact`", "",
             "96², the scenes' own sampler (multijitter); error = spread of "
             f"{res['config']['seeds']} independent renders at two spp, the spp of a target by the "
             "measured decay; kernel times of one run, interleaved.", "",
             "| scene | penumbra px | exact ms/spp | path/exact 1e-2 | path/exact 1e-3 | "
             "penumbra 1e-3 | residual/exact 1e-2 | residual/exact 1e-3 | penumbra 1e-3 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in res["scenes"]:
        e = s["equal_error"]
        g = lambda k, r: e.get(k, {}).get(r)
        lines.append(f"| {os.path.basename(s['scene'])} | {s['penumbra_pixels']} | "
                     f"{s['rows']['exact']['kernel_s_per_spp'] * 1e3:.1f} | "
                     f"{_x(g('image_1e-02', 'path_over_exact'))}× | **{_x(g('image_1e-03', 'path_over_exact'))}×** | "
                     f"{_x(g('penumbra_1e-03', 'path_over_exact'))}× | "
                     f"{_x(g('image_1e-02', 'residual_over_exact'))}× | {_x(g('image_1e-03', 'residual_over_exact'))}× | "
                     f"{_x(g('penumbra_1e-03', 'residual_over_exact'))}× |")
    sc = res["scaling"]
    lines += ["", f"Cost against the occluder's faces (icosphere, one light) and lights (5120 faces), "
                  f"{sc['res']}², {sc['spp']} spp, kernel time per frame:", "",
              "| faces | lights | none | residual | exact | exact / none |", "|---:|---:|---:|---:|---:|---:|"]
    for r in sc["faces"] + sc["lights"][1:]:
        k = r["kernel_s"]
        lines.append(f"| {r['faces']} | {r['lights']} | {k['none'] * 1e3:.0f} ms | {k['residual'] * 1e3:.0f} ms | "
                     f"{k['exact'] * 1e3:.0f} ms | {r['exact_over_none']:.1f}× |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    r = run(quick="--quick" in sys.argv, scenes=[a for a in sys.argv[1:] if not a.startswith("--")] or None)
    print(markdown(r))
