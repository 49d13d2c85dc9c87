"""The hintegral command line: commands end to end, one-line user errors (status 2), bugs with
their traceback (status 1), the analytic render's default variance. Scenes are tiny
(tests/scenes/stock_quad.xml: 32 x 24 pixels, stock plugins only)."""
import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from mitsuba_hintegral import cli, reference
from mitsuba_hintegral.io import exrio

from helpers import command
from helpers.paths import ROOT
from helpers.images import noisy_pair
from helpers.paths import STOCK_SCENE


def test_cli_reference_render_compare(tmp_path):
    ref = tmp_path / "ref.exr"
    proc = command.run("reference", STOCK_SCENE, "-o", ref, "--spp", 128, "--seed", 3,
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
    proc = command.run("render", STOCK_SCENE, "-o", img, "--integrator", "path", "--spp", 8,
                "--resolution", "32x24")
    assert proc.returncode == 0, proc.stderr
    assert exrio.read_exr(img)[1]["spp"] == 8

    png = tmp_path / "diff.png"
    proc = command.run("compare", img, ref, "--png", png)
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


def test_cli_render_shadows(tmp_path, clean):
    """--shadows sets the hintegral integrator's shadows parameter (recorded in the file)."""
    out = tmp_path / "exact.exr"
    scene = os.path.join(ROOT, "scenes", "ball_over_floor.xml")
    assert cli.main(["render", scene, "-o", str(out), "--spp", "2", "--resolution", "16x16",
                     "--shadows", "exact"]) == 0
    assert exrio.read_exr(out)[1]["integrator"] == "hintegral(shadows=exact)"


def test_cli_user_errors_are_one_line(tmp_path):
    bad_xml = tmp_path / "bad.xml"
    bad_xml.write_text("<scene version='3.0.0'><shape type='rectangle'>")
    command.assert_user_error(command.run("render", tmp_path / "none.xml", "-o", tmp_path / "x.exr"),
                           "no such file")
    command.assert_user_error(command.run("reference", bad_xml, "-o", tmp_path / "x.exr", "--spp", 4),
                           "bad.xml")
    command.assert_user_error(command.run("render", STOCK_SCENE, "-o", tmp_path / "x.exr",
                                "--integrator", "path", "--max-depth", "-7"),
                           "max_depth")
    command.assert_user_error(command.run("render", STOCK_SCENE, "-o", tmp_path / "x.exr",
                                "--integrator", "path", "--shadows", "exact"),
                           "--shadows applies to --integrator hintegral")
    assert not (tmp_path / "x.exr").exists()


def test_cli_analytic_render_errors_are_one_line(tmp_path, clean):
    """Errors raised inside mi.render (wrapped by Dr.Jit) and inside a Python plugin's
    constructor (Mitsuba embeds its traceback) still come out as the plugin's one-line message."""
    cases = [
        ("<emitter type='constant'/><shape type='rectangle'/>", "ConstantBackgroundEmitter cannot be integrated"),
        ("<shape type='rectangle'><emitter type='area'><texture name='radiance' type='checkerboard'/>"
         "</emitter></shape>", "has a textured radiance"),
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
        proc = command.run("render", scene, "-o", tmp_path / "x.exr")
        command.assert_user_error(proc, fragment)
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
    code = ("import sys; from mitsuba_hintegral import cli, reference; "
            "reference.render = lambda *a, **k: 1 / 0; sys.exit(cli.main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "render", STOCK_SCENE, "-o",
                           str(tmp_path / "x.exr")], capture_output=True, text=True,
                          env=command.env(), timeout=120)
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
    b, var_b = noisy_pair(rng, 20, 30)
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
