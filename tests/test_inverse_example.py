"""The inverse-rendering example (``examples/inverse_rendering.py``) in its ``--quick`` mode.

Runs the example on a 24² image for a few iterations into a temporary folder and checks that it
writes its figure, table and JSON, that the model check at the true parameters passed (the
hintegral image matches the ``path`` target by the package's acceptance rule), that the loss
went down, and that the hintegral iterations reduced the parameter error: a real descent of the
three unknowns (exponent, specular reflectance, light offset) from the initial guess, which a
wrong sign or a zero gradient of any of them would fail (negative control below: the same steps
with the gradient's sign flipped must increase the error). The Monte Carlo run uses ``prb``
here (cheap to compile); ``make inverse`` uses ``prb_projective``.
"""
import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("inverse_rendering",
                                                  ROOT / "examples" / "inverse_rendering.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("inverse")
    mod = _example()
    summary = mod.main(["--quick", "--mc-integrator", "prb", "--out", str(out)])
    return mod, out, summary


def test_files_written(quick_run, clean):
    _, out, _ = quick_run
    for name in ("inverse_rendering.png", "inverse_rendering.md", "inverse_rendering.json"):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / "inverse_rendering.json").read_text())
    assert data["meta"]["check_ok"] is True
    assert set(data["runs"]) == {"hintegral", "hintegral_plain", "prb_4spp"}
    assert "| hintegral (analytic, dr.freeze) |" in (out / "inverse_rendering.md").read_text()
    assert data["summary"]["hintegral"]["spp"] == 1


def test_frozen_run_follows_the_plain_run(quick_run, clean):
    """The frozen loop (render + backward replayed by dr.freeze) takes the same steps as the
    plain one: same seeds, same gradients, so the same parameters after every iteration (a
    replay that kept the recording's light position or material would drift away)."""
    _, out, _ = quick_run
    runs = json.loads((out / "inverse_rendering.json").read_text())["runs"]
    frozen, plain = runs["hintegral"]["rows"], runs["hintegral_plain"]["rows"]
    assert len(frozen) == len(plain) > 10
    moved = abs(frozen[-1]["exponent"] - frozen[0]["exponent"])
    assert moved > 1.0
    for a, b in zip(frozen, plain):
        assert abs(a["exponent"] - b["exponent"]) <= 1e-3 * moved
        assert abs(a["ks"] - b["ks"]) <= 1e-4
        assert max(abs(x - y) for x, y in zip(a["offset"], b["offset"])) <= 1e-4


def test_hintegral_descends(quick_run, clean):
    _, out, _ = quick_run
    rows = json.loads((out / "inverse_rendering.json").read_text())["runs"]["hintegral"]["rows"]
    losses = [r["loss"] for r in rows if r["loss"] is not None]
    assert losses[-1] < 0.5 * losses[0], losses
    e0, e1 = rows[0]["parts"], rows[-1]["parts"]
    # every unknown moved towards the truth, and the overall error fell clearly
    for k in ("exponent", "ks", "offset"):
        assert e1[k] < e0[k], (k, e0, e1)
    assert rows[-1]["err"] < 0.8 * rows[0]["err"], (rows[0]["err"], rows[-1]["err"])


def test_negative_control_ascent_increases_error(quick_run, clean):
    """The same optimiser with the gradient's sign flipped must move away from the truth: the
    descent above is due to the gradients, not to the schedule or the clamping."""
    import mitsuba as mi
    mod, _, _ = quick_run
    scene = mod.build_scene(mi, 24)
    target, _, _ = mod.render_target(mi, scene, 256, passes=2)
    integ = mi.load_dict({"type": "hintegral", "shadows": "none"})
    rows = mod.optimise(mi, scene, target, integ, 1, 6, lr_end=0.5, grad_sign=-1.0)["rows"]
    assert rows[-1]["err"] > rows[0]["err"], (rows[0]["err"], rows[-1]["err"])
