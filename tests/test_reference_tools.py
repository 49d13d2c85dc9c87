"""Reference tools: EXR I/O, pass-combined moments, references, comparison statistics, CLI.

Scenes are tiny (tests/scenes/stock_quad.xml: 32 x 24 pixels, stock plugins only), so the file
runs in well under a minute on two CPU cores.
"""
import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from mitsuba_hintegral import cli, reference
from mitsuba_hintegral.analysis import compare, figures
from mitsuba_hintegral.errors import SceneError
from mitsuba_hintegral.io import exrio

HERE = os.path.dirname(os.path.abspath(__file__))
STOCK_SCENE = os.path.join(HERE, "scenes", "stock_quad.xml")
HALF_EPS = 2.0 ** -11  # relative rounding error bound of float16 (normal range)


def _image(rng, h=12, w=16, scale=1.0):
    return (scale * rng.uniform(0.05, 4.0, size=(h, w, 3))).astype(np.float32)


# --------------------------------------------------------------------------------------------
# EXR files


def test_exr_round_trip_half_and_metadata(tmp_path):
    rng = np.random.default_rng(1)
    mean = _image(rng)
    var = (rng.uniform(1e-9, 1e-6, size=mean.shape)).astype(np.float32)
    meta = {"spp": 4096, "seed": 7, "pass_seeds": [1, 2, 3], "variant": "llvm_ad_rgb",
            "digits": "0123", "json_like": "[1, 2]", "ratio": 0.25, "flag": True, "none": None,
            "nested": {"a": [1.5, "x"]}, "np_int": np.int64(5)}
    path = tmp_path / "img.exr"
    exrio.write_exr(path, exrio.image_channels(mean, var), meta)

    channels, got = exrio.read_exr(path)
    assert set(channels) == {"R", "G", "B", "var.R", "var.G", "var.B"}
    back, back_var = exrio.image_arrays(channels)
    assert back.dtype == np.float32 and back.shape == mean.shape
    assert np.all(np.abs(back - mean) <= HALF_EPS * np.abs(mean))
    np.testing.assert_array_equal(back_var, var)  # variances are stored as float32
    expected = dict(meta, np_int=5)
    assert got == expected


def test_exr_float32_is_exact_and_foreign_exr_reads(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(2)
    mean = _image(rng)
    path = tmp_path / "full.exr"
    exrio.write_exr(path, exrio.image_channels(mean), {"spp": 1}, half=False)
    channels, meta = exrio.read_exr(path)
    np.testing.assert_array_equal(exrio.image_arrays(channels)[0], mean)
    assert exrio.image_arrays(channels)[1] is None and meta == {"spp": 1}

    # A file written by another program (no hintegral.* attributes, extra channels).
    foreign = tmp_path / "foreign.exr"
    OpenEXR.File({"comments": "hello"}, {c: mean[..., i] for i, c in enumerate("RGB")}
                 | {"A": np.ones(mean.shape[:2], np.float32)}).write(str(foreign))
    channels, meta = exrio.read_exr(foreign)
    assert meta == {} and "A" in channels


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    path = tmp_path / "out.exr"
    exrio.write_exr(path, exrio.image_channels(_image(rng)), {"version": "old"})
    old_bytes = path.read_bytes()

    def failing_encode(tmp, header, pixels):
        with open(tmp, "wb") as f:  # a partial file, then the disk "fills up"
            f.write(b"\x76\x2f\x31\x01partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(exrio, "_encode_file", failing_encode)
    with pytest.raises(OSError, match="No space left"):
        exrio.write_exr(path, exrio.image_channels(_image(rng)), {"version": "new"})
    monkeypatch.undo()

    # Invalid input is rejected before anything is written.
    with pytest.raises(ValueError, match="shape"):
        exrio.write_exr(path, {"R": np.zeros((4, 4)), "G": np.zeros((4, 5)),
                               "B": np.zeros((4, 4))})
    with pytest.raises(ValueError, match="metadata 'bad'"):
        exrio.write_exr(path, exrio.image_channels(_image(rng)), {"bad": object()})

    assert path.read_bytes() == old_bytes
    assert exrio.read_exr(path)[1] == {"version": "old"}
    assert sorted(os.listdir(tmp_path)) == ["out.exr"]  # no temporary file left behind


def _write_bad_files(tmp_path):
    """name -> (path, expected message fragment) for every kind of unusable file."""
    rng = np.random.default_rng(4)
    good = tmp_path / "good.exr"
    exrio.write_exr(good, exrio.image_channels(_image(rng, 64, 64)), half=False)
    data = good.read_bytes()
    cases = {"missing": (tmp_path / "missing.exr", "no such file")}
    (tmp_path / "empty.exr").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.exr", "not an OpenEXR file")
    (tmp_path / "text.exr").write_text("P3\n1 1\n255\n0 0 0\n")
    cases["text"] = (tmp_path / "text.exr", "not an OpenEXR file")
    (tmp_path / "header_only.exr").write_bytes(data[:120])
    cases["cut in header"] = (tmp_path / "header_only.exr", "corrupt or truncated")
    (tmp_path / "truncated.exr").write_bytes(data[: len(data) // 2])
    cases["cut in pixels"] = (tmp_path / "truncated.exr", "corrupt or truncated")
    (tmp_path / "dir.exr").mkdir()
    cases["directory"] = (tmp_path / "dir.exr", "is a directory")
    exrio.write_exr(tmp_path / "gray.exr", {"Y": np.ones((4, 4))})
    cases["no RGB"] = (tmp_path / "gray.exr", "missing channel(s) R, G, B (found: Y)")
    exrio.write_exr(tmp_path / "partvar.exr", {c: np.ones((4, 4)) for c in "RGB"}
                    | {"var.R": np.ones((4, 4))})
    cases["some var"] = (tmp_path / "partvar.exr", "incomplete variance channels")
    return cases


def test_bad_exr_inputs_raise_exr_error(tmp_path, capfd):
    for name, (path, fragment) in _write_bad_files(tmp_path).items():
        with pytest.raises(exrio.ExrError) as info:
            exrio.read_exr(path)
        message = str(info.value)
        assert "\n" not in message, name
        assert message.startswith(str(path)), (name, message)
        assert fragment in message, (name, message)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the OpenEXR library's own chatter is captured


# --------------------------------------------------------------------------------------------
# Moment sums and passes (synthetic)


def test_pass_combined_moments_match_direct_computation():
    rng = np.random.default_rng(5)
    samples = rng.gamma(0.7, 2.0, size=(103, 5, 6, 3))  # skewed, like radiance samples
    sizes = [40, 40, 17, 6]  # unequal passes
    total = reference.MomentSums.zeros(5, 6)
    start = 0
    for n in sizes:
        chunk = samples[start:start + n]
        start += n
        # What one render pass gives: per-pixel mean and mean of squares (film averages).
        total = total + reference.MomentSums.from_moments(n, chunk.mean(0), (chunk ** 2).mean(0))
    assert total.count == 103
    np.testing.assert_allclose(total.mean(), samples.mean(0), rtol=1e-12)
    np.testing.assert_allclose(total.sample_variance(), samples.var(0, ddof=1), rtol=1e-10)
    np.testing.assert_allclose(total.variance_of_mean(), samples.var(0, ddof=1) / 103,
                               rtol=1e-10)
    # Merging is order-independent.
    a = reference.MomentSums.from_moments(3, samples[:3].mean(0), (samples[:3] ** 2).mean(0))
    b = reference.MomentSums.from_moments(9, samples[3:12].mean(0),
                                          (samples[3:12] ** 2).mean(0))
    np.testing.assert_allclose((a + b).sum_sq, (b + a).sum_sq)
    with pytest.raises(ValueError):
        reference.MomentSums.from_moments(1, samples[0], samples[0] ** 2).sample_variance()


def test_pass_plan_and_seeds():
    assert reference.plan_passes(1000, 256) == [256, 256, 256, 232]
    assert reference.plan_passes(512, 256) == [256, 256]
    assert reference.plan_passes(5, 256) == [5]
    with pytest.raises(ValueError):
        reference.plan_passes(0, 4)
    assert reference.default_spp_per_pass(128, 128) == 256
    seeds0 = {reference.pass_seed(0, i) for i in range(200)}
    seeds1 = {reference.pass_seed(1, i) for i in range(200)}
    assert len(seeds0) == 200 and not seeds0 & seeds1  # distinct within and across runs
    assert reference.pass_seed(3, 5) == reference.pass_seed(3, 5)
    assert all(0 <= s < 2 ** 32 for s in seeds0)


# --------------------------------------------------------------------------------------------
# Real renders (stock plugins)


def test_moment_wrapper_matches_nested_and_why_not_moment(clean):
    import mitsuba as mi

    scene = reference.load_scene(STOCK_SCENE)
    path = reference.make_integrator("path", max_depth=2)
    wrapped = reference.rgb_moment_integrator(path)
    plain = np.array(mi.render(scene, integrator=path, spp=32, seed=11))
    moments = np.array(mi.render(scene, integrator=wrapped, spp=32, seed=11))
    assert moments.shape[-1] == 3 + 6
    # Same random numbers, same image (up to float rounding: the kernel differs).
    np.testing.assert_allclose(moments[..., :3], plain, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(moments[..., 3:6], plain, rtol=1e-6, atol=1e-7)  # m1 = RGB mean
    # Mitsuba's own `moment` integrator records XYZ moments, not RGB (hence the wrapper).
    stock = np.array(mi.render(scene, integrator=mi.load_dict(
        {"type": "moment", "nested": {"type": "path", "max_depth": 2}}), spp=32, seed=11))
    assert np.abs(stock[..., 3:6] - plain).max() > 1e-2
    xyz_to_srgb = np.array([[3.240479, -1.537150, -0.498535],
                            [-0.969256, 1.875991, 0.041556],
                            [0.055648, -0.204043, 1.057311]])
    np.testing.assert_allclose(stock[..., 3:6] @ xyz_to_srgb.T, plain, atol=1e-5)


def test_reference_variance_predicts_spread_between_seeds(clean):
    ref0 = reference.render_reference(STOCK_SCENE, spp=256, seed=0, spp_per_pass=64)
    ref1 = reference.render_reference(STOCK_SCENE, spp=256, seed=1, spp_per_pass=64)
    assert ref0.metadata["passes"] == 4 and len(set(ref0.metadata["pass_seeds"])) == 4
    assert not set(ref0.metadata["pass_seeds"]) & set(ref1.metadata["pass_seeds"])
    stats = compare.compare(ref0.mean, ref1.mean, ref0.variance, ref1.variance)
    assert stats.z_pass_fraction >= 0.99, stats.lines()
    assert abs(stats.rel_bias) <= 4 * stats.rel_bias_se, stats.lines()
    # The variance is not just "large enough": the z-scores have unit spread.
    noisy = (ref0.variance + ref1.variance) > 0
    z = (ref0.mean - ref1.mean)[noisy] / np.sqrt(ref0.variance + ref1.variance)[noisy]
    assert 0.85 < z.std() < 1.15, z.std()
    assert 0.85 < stats.rmse / stats.noise_rmse < 1.15


def test_resume_from_partial_sums_equals_full_run(clean):
    scene = reference.load_scene(STOCK_SCENE)
    seen = []
    full, seeds = reference.accumulate(scene, "path", 96, seed=4, spp_per_pass=32,
                                       on_pass=lambda i, part, total: seen.append(
                                           (i, part.count, total.count)))
    assert seen == [(0, 32, 32), (1, 32, 64), (2, 32, 96)]
    half, _ = reference.accumulate(scene, "path", 64, seed=4, spp_per_pass=32)
    resumed, seeds2 = reference.accumulate(scene, "path", 96, seed=4, spp_per_pass=32,
                                           start=half)
    assert seeds == seeds2
    np.testing.assert_allclose(resumed.sum, full.sum, rtol=1e-12)
    np.testing.assert_allclose(resumed.sum_sq, full.sum_sq, rtol=1e-12)


def test_reference_needs_box_filter_and_resolution_override(clean):
    import mitsuba as mi

    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective",
                   "film": {"type": "hdrfilm", "width": 8, "height": 6,
                            "rfilter": {"type": "gaussian"}}},
        "floor": {"type": "rectangle"},
    })
    with pytest.raises(SceneError, match="rfilter to be 'box'"):
        reference.render_reference(scene, spp=4)
    del scene
    img = reference.render(STOCK_SCENE, integrator="path", spp=4, resolution=(20, 10))
    assert img.mean.shape == (10, 20, 3) and img.variance is None
    assert img.metadata["resolution"] == "20x10"


def test_scene_errors_are_one_line(tmp_path, clean):
    bad = tmp_path / "bad.xml"
    bad.write_text(open(STOCK_SCENE).read().replace('type="diffuse"', 'type="nosuchbsdf"'))
    with pytest.raises(SceneError, match='nosuchbsdf') as info:
        reference.load_scene(bad)
    assert "\n" not in str(info.value) and "parser.cpp" not in str(info.value)
    with pytest.raises(SceneError, match="no such file"):
        reference.load_scene(tmp_path / "none.xml")
    with pytest.raises(SceneError, match="nosuchintegrator"):
        reference.make_integrator("nosuchintegrator")


# --------------------------------------------------------------------------------------------
# Comparison statistics (synthetic)


def _noisy_pair(rng, h=60, w=80):
    b = rng.uniform(0.2, 2.0, size=(h, w, 3))
    var_b = (0.01 * b) ** 2
    return b, var_b


def test_compare_known_bias_and_noise():
    rng = np.random.default_rng(6)
    b, var_b = _noisy_pair(rng)
    stats = compare.compare(b * 1.01, b, None, var_b)
    assert stats.rel_bias == pytest.approx(0.01, rel=1e-9)
    assert all(c == pytest.approx(0.01, rel=1e-9) for c in stats.rel_bias_channels)
    assert stats.rel_rmse == pytest.approx(np.sqrt(np.mean((0.01 * b) ** 2)) / np.mean(b))
    se = np.sqrt(var_b.sum()) / b.size / b.mean()
    assert stats.rel_bias_se == pytest.approx(se) and not stats.bias_ok  # 1e-2 >> SE + 1e-3

    # An unbiased image whose noise matches the variance passes both checks.
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    stats = compare.compare(a, b, None, var_b)
    assert stats.z_pass_fraction >= 0.999 and stats.z_ok and stats.bias_ok and stats.ok
    assert stats.rmse / stats.noise_rmse == pytest.approx(1.0, abs=0.05)

    # The same image shifted by 6 sigma fails the z-test everywhere.
    stats = compare.compare(a + 6 * np.sqrt(var_b), b, None, var_b)
    assert stats.z_pass_fraction < 0.01 and not stats.z_ok and not stats.ok
    # ... and A's own variance enters the denominator.
    stats = compare.compare(b + 6 * np.sqrt(var_b), b, 3 * var_b, var_b)
    assert stats.z_ok and stats.rel_bias_se > stats.rel_bias_se_ref


def test_variance_floor_is_relative_to_the_pixel():
    b = np.full((10, 10, 3), 0.5)
    b[:5] = 0.0  # black half: shadow, var = 0
    zero = np.zeros_like(b)
    mean_b = b.mean()  # 0.25
    # Noise-free pixels: 0.2 % off passes (floor sigma = 0.1 % of B), 1 % off fails.
    a = b.copy()
    a[5:] *= 1.002
    assert compare.compare(a, b, None, zero).z_pass_fraction == 1.0
    a[5:] = b[5:] * 1.01
    assert compare.compare(a, b, None, zero).z_pass_fraction == 0.5
    # Black pixels accept only 4e-3 of the image mean, not Mitsuba's absolute 0.04.
    a = b.copy()
    a[:5] = 2e-3 * mean_b
    assert compare.compare(a, b, None, zero).z_pass_fraction == 1.0
    a[:5] = 1e-2 * mean_b
    assert compare.compare(a, b, None, zero).z_pass_fraction == 0.5
    np.testing.assert_allclose(compare.variance_floor(b)[9, 9],
                               (1e-3 * 0.5) ** 2 + (1e-3 * mean_b) ** 2)


def test_compare_non_finite_and_shape_errors():
    b = np.ones((4, 4, 3))
    a = b.copy()
    a[0, 0, 1] = np.nan
    stats = compare.compare(a, b, None, np.full_like(b, 1e-4))
    assert stats.nonfinite_pixels == 1 and stats.z_failed_pixels == 1
    with pytest.raises(ValueError, match="differ in size"):
        compare.compare(np.ones((4, 5, 3)), b)
    stats = compare.compare(b, b)
    assert not stats.has_variance and stats.ok is None and stats.rmse == 0.0


def test_heatmap_png_written_atomically(tmp_path):
    rng = np.random.default_rng(7)
    b, var_b = _noisy_pair(rng, 24, 32)
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    a[3:6, 3:6] += 0.3
    z = compare.z_scores(a, b, var_b)
    png = tmp_path / "diff.png"
    figures.write_heatmap(png, a, b, z=z)
    figures.write_heatmap(png, a, b)  # overwrite
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path)) == ["diff.png"]


# --------------------------------------------------------------------------------------------
# Command line


def _cli(*args, cwd=None):
    env = dict(os.environ)
    env.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    env.pop("HINTEGRAL_TRACEBACK", None)
    return subprocess.run([sys.executable, "-m", "mitsuba_hintegral.cli", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def _assert_one_line_error(proc, fragment):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hintegral: error: "), proc.stderr
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_reference_render_compare(tmp_path):
    ref = tmp_path / "ref.exr"
    proc = _cli("reference", STOCK_SCENE, "-o", ref, "--spp", 128, "--seed", 3,
                "--spp-per-pass", 64)
    assert proc.returncode == 0, proc.stderr
    channels, meta = exrio.read_exr(ref)
    assert "var.R" in channels and channels["R"].shape == (24, 32)
    with open(STOCK_SCENE, "rb") as f:
        assert meta["scene_sha256"] == hashlib.sha256(f.read()).hexdigest()
    assert meta["spp"] == 128 and meta["seed"] == 3 and meta["passes"] == 2
    assert meta["integrator"] == "path(max_depth=2)" and meta["variant"] == "llvm_ad_rgb"
    assert meta["mitsuba_version"] == "3.9.1" and "drjit_version" in meta

    img = tmp_path / "img.exr"
    proc = _cli("render", STOCK_SCENE, "-o", img, "--integrator", "path", "--spp", 8,
                "--resolution", "32x24")
    assert proc.returncode == 0, proc.stderr
    assert exrio.read_exr(img)[1]["spp"] == 8

    png = tmp_path / "diff.png"
    proc = _cli("compare", img, ref, "--png", png)
    assert proc.returncode == 0, proc.stderr
    assert "z-test pass" in proc.stdout and "relative bias" in proc.stdout and png.exists()
    # The reference keeps its checkpoint (running sums) beside it: it can be extended later.
    assert sorted(os.listdir(tmp_path)) == ["diff.png", "img.exr", "ref.exr", "ref.exr.ckpt.npz"]


def test_cli_analytic_render_has_variance_by_default(tmp_path, capsys, clean):
    """hintegral render with the analytic integrator stores its pixel-sampling variance unless
    told not to (--no-variance) or the film cannot give it (not a box filter: a one-line note);
    compare says in one line when A has none (the z-test then treats A as exact)."""
    out, plain = tmp_path / "a.exr", tmp_path / "plain.exr"
    assert cli.main(["render", STOCK_SCENE, "-o", str(out), "--spp", "8"]) == 0
    channels, meta = exrio.read_exr(out)
    assert {"var.R", "var.G", "var.B"} <= set(channels) and meta["spp"] == 8
    assert meta["variance"] == reference.VARIANCE_NOTE and meta["kind"] == "render"
    var = exrio.image_arrays(channels)[1]
    assert np.all(var >= 0) and np.any(var > 0)  # edge pixels vary with the sub-pixel position
    assert cli.main(["render", STOCK_SCENE, "-o", str(plain), "--spp", "8", "--no-variance"]) == 0
    assert "var.R" not in exrio.read_exr(plain)[0]
    # Both estimate the same pixel integrals: they differ by their noise (each with var) only.
    diff = exrio.image_arrays(channels)[0] - exrio.image_arrays(exrio.read_exr(plain)[0])[0]
    assert np.all(np.abs(diff) <= 6 * np.sqrt(2 * var) + 2e-3 * (1 + np.abs(diff)))
    assert "note:" not in capsys.readouterr().out

    gauss = tmp_path / "gauss.xml"
    with open(STOCK_SCENE) as f:
        gauss.write_text(f.read().replace('<rfilter type="box"/>', '<rfilter type="gaussian"/>'))
    assert cli.main(["render", str(gauss), "-o", str(tmp_path / "g.exr"), "--spp", "4"]) == 0
    note = [line for line in capsys.readouterr().out.splitlines() if line.startswith("note:")]
    assert len(note) == 1 and "GaussianFilter" in note[0] and "'box'" in note[0], note
    assert "var.R" not in exrio.read_exr(tmp_path / "g.exr")[0]

    ref = tmp_path / "ref.exr"
    exrio.write_exr(ref, exrio.image_channels(*exrio.image_arrays(channels)))
    for a, expect in ((plain, 1), (out, 0)):
        assert cli.main(["compare", str(a), str(ref)]) == 0
        lines = capsys.readouterr().out.splitlines()
        notes = [line for line in lines if "A has no variance channels" in line]
        assert len(notes) == expect and all("treats A as exact" in n for n in notes), lines


def test_cli_user_errors_are_one_line(tmp_path):
    bad_xml = tmp_path / "bad.xml"
    bad_xml.write_text("<scene version='3.0.0'><shape type='rectangle'>")
    _assert_one_line_error(_cli("render", tmp_path / "none.xml", "-o", tmp_path / "x.exr"),
                           "no such file")
    _assert_one_line_error(_cli("reference", bad_xml, "-o", tmp_path / "x.exr", "--spp", 4),
                           "bad.xml")
    _assert_one_line_error(_cli("render", STOCK_SCENE, "-o", tmp_path / "x.exr",
                                "--integrator", "path", "--max-depth", "-7"),
                           "max_depth")
    assert not (tmp_path / "x.exr").exists()


def test_cli_analytic_render_errors_are_one_line(tmp_path, clean):
    """Errors raised inside mi.render (wrapped by Dr.Jit) and inside a Python plugin's
    constructor (Mitsuba embeds its traceback) still come out as the plugin's one-line message."""
    cases = [
        ("<emitter type='constant'/><shape type='rectangle'/>", "ConstantBackgroundEmitter cannot be integrated"),
        ("<shape type='rectangle'><bsdf type='conductor'/></shape>"
         "<shape type='rectangle'><emitter type='area'/></shape>", "cannot be evaluated analytically"),
        ("<shape type='rectangle'><bsdf type='ttphong'><float name='exponent' value='0.5'/></bsdf></shape>",
         "'exponent' must be a finite float >= 1, got 0.5"),
        ("<integrator type='hintegral'><float name='tol' value='0.5'/></integrator>"
         "<shape type='rectangle'><emitter type='area'/></shape>", "tol must be in [1e-08, 0.01], got 0.5"),
    ]
    for i, (body, fragment) in enumerate(cases):
        scene = tmp_path / f"s{i}.xml"
        scene.write_text(f"<scene version='3.0.0'><sensor type='perspective'><film type='hdrfilm'>"
                         f"<integer name='width' value='8'/><integer name='height' value='8'/></film>"
                         f"</sensor>{body}</scene>")
        proc = _cli("render", scene, "-o", tmp_path / "x.exr")
        _assert_one_line_error(proc, fragment)
        assert "hintegral: error: hintegral:" not in proc.stderr


def test_plugin_parameter_errors_are_hintegral_errors():
    """A bad plugin parameter is a ParameterError (an HIntegralError, also a ValueError) in the
    plugin, and a SceneError naming it after Mitsuba's wrapper exception."""
    import mitsuba as mi

    from mitsuba_hintegral.errors import HIntegralError, ParameterError
    from mitsuba_hintegral.render import plugins

    cls = plugins.plugin_class("hintegral")
    assert cls(mi.Properties()).tol == 1e-5  # the default is fine
    props = mi.Properties()
    props["tol"] = 0.5
    with pytest.raises(ParameterError, match="tol must be in"):
        cls(props)
    with pytest.raises(HIntegralError, match=r"integrator 'hintegral': .*hintegral: tol must be in"):
        reference.make_integrator({"type": "hintegral", "tol": 0.5})


def test_cli_bugs_keep_their_traceback(tmp_path, monkeypatch):
    """Only HIntegralError and OSError are the user's: any other exception (a bug) propagates
    out of cli.main, and the console command prints its traceback and exits with status 1."""
    for exc in (ValueError("bug"), RuntimeError("bug"), TypeError("bug")):
        def broken(*args, _exc=exc, **kwargs):
            raise _exc
        monkeypatch.setattr(reference, "render", broken)
        with pytest.raises(type(exc), match="bug"):
            cli.main(["render", STOCK_SCENE, "-o", str(tmp_path / "x.exr")])
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=os.environ.get(
        "DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"))
    env.pop("HINTEGRAL_TRACEBACK", None)
    code = ("import sys; from mitsuba_hintegral import cli, reference; "
            "reference.render = lambda *a, **k: 1 / 0; sys.exit(cli.main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "render", STOCK_SCENE, "-o",
                           str(tmp_path / "x.exr")], capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 1 and "Traceback" in proc.stderr, proc.stderr
    assert "ZeroDivisionError" in proc.stderr and "hintegral: error" not in proc.stderr


def test_cli_usage_errors_are_one_line(capsys):
    for argv, fragment in ((["render", STOCK_SCENE, "-o", "x.exr", "--spp", "many"], "--spp"),
                           (["reference", STOCK_SCENE, "-o", "x.exr"], "--spp"),
                           (["render", STOCK_SCENE, "-o", "x.exr", "--resolution", "12"],
                            "WIDTHxHEIGHT"),
                           (["frobnicate"], "invalid choice")):
        with pytest.raises(SystemExit) as info:
            cli.main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("hintegral: error: ") and fragment in err


def test_cli_compare_in_process(tmp_path, capsys):
    rng = np.random.default_rng(8)
    b, var_b = _noisy_pair(rng, 20, 30)
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    exrio.write_exr(tmp_path / "b.exr", exrio.image_channels(b, var_b), half=False)
    exrio.write_exr(tmp_path / "a.exr", exrio.image_channels(a), half=False)
    exrio.write_exr(tmp_path / "shift.exr", exrio.image_channels(b + 6 * np.sqrt(var_b)),
                    half=False)
    assert cli.main(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr"),
                     "--check"]) == 0
    assert cli.main(["compare", str(tmp_path / "shift.exr"), str(tmp_path / "b.exr"),
                     "--check"]) == 1
    assert cli.main(["compare", str(tmp_path / "shift.exr"), str(tmp_path / "b.exr")]) == 0
    capsys.readouterr()
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    assert cli.main(["compare", str(tmp_path / "junk.exr"), str(tmp_path / "b.exr")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "junk.exr: not an OpenEXR file" in err
    assert cli.main(["compare", str(tmp_path / "b.exr"), str(tmp_path / "a.exr"),
                     "--check"]) == 2  # no variance in B: --check cannot decide
    assert "has no variance channels" in capsys.readouterr().err
