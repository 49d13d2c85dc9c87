"""The shadow inverse-rendering example (``examples/shadow_inverse.py``) in its ``--quick`` mode.

Runs it on a 24² image for a few iterations into a temporary folder: it writes its figure, table
and JSON, the model check at the true pose passed (the exact-shadow image matches the ``path``
target by the package's acceptance rule), and in both cases the hintegral iterations reduced the
loss and the parameter error (a descent of the occluder's offset and rotation through its shadow
alone, the cube out of view; and of the light's position, the light out of view). Negative
control: the same steps with the gradient's sign flipped move away.
The Monte Carlo run uses ``direct_projective`` here (cheaper to compile than ``prb_projective``).
"""
import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("shadow_inverse", ROOT / "examples" / "shadow_inverse.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("shadow_inverse")
    mod = _example()
    summary = mod.main(["--quick", "--mc-integrator", "direct_projective", "--out", str(out)])
    return mod, out, summary


def test_files_written_and_descent(quick_run, clean):
    _, out, _ = quick_run
    for name in ("shadow_inverse.png", "shadow_inverse.md", "shadow_inverse.json"):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / "shadow_inverse.json").read_text())
    assert data["meta"]["check_ok"] is True
    assert set(data["runs"]) == {"occluder", "light"}
    for case, runs in data["runs"].items():
        assert set(runs) == {"hintegral", "hintegral_plain", "direct_projective_4spp"}, case
        rows = runs["hintegral"]["rows"]
        losses = [r["loss"] for r in rows if r["loss"] is not None]
        assert losses[-1] < 0.5 * losses[0], (case, losses)
        # (the light's error falls more slowly in 12 steps: its height first moves away while
        # its x, y offset, which dominates the image, is corrected; the full run reaches 0.1 %)
        assert rows[-1]["err"] < (0.7 if case == "occluder" else 0.95) * rows[0]["err"], \
            (case, rows[0]["err"], rows[-1]["err"])
        # the frozen loop takes the plain loop's steps (a replay that kept the recording's
        # occluder or light would drift away)
        for a, b in zip(rows, runs["hintegral_plain"]["rows"]):
            assert abs(a["err"] - b["err"]) <= 1e-3 * rows[0]["err"], (case, a, b)


@pytest.mark.parametrize("case", ["occluder", "light"])
def test_negative_control_ascent_increases_error(quick_run, clean, case):
    import mitsuba as mi
    mod, _, _ = quick_run
    scene = mod.build_scene(mi, 24)
    target, _, _ = mod._helpers().render_target(mi, scene, 256, passes=2)
    integ = mi.load_dict({"type": "hintegral", "shadows": "exact"})
    rows = mod.optimise(mi, scene, target, integ, 1, 6, lr_end=0.5, grad_sign=-1.0, case=case)["rows"]
    assert rows[-1]["err"] > rows[0]["err"], (rows[0]["err"], rows[-1]["err"])
