"""The wheel holds what an installed package needs: every module, the shipped scenes and their
meshes as package data, py.typed, the ``hintegral`` console script; and the demo finds its scene
through importlib.resources in an installed layout."""
import importlib.resources
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest

from mitsuba_hintegral import demo

from helpers.paths import ROOT


def _files_under(folder, suffixes):
    out = []
    for base, _, names in os.walk(os.path.join(ROOT, folder)):
        out += [os.path.relpath(os.path.join(base, n), ROOT) for n in names
                if n.endswith(suffixes) and "__pycache__" not in base]
    return sorted(out)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built (pip wheel --no-deps) from a copy of the sources, so that the checkout gets
    no build/ folder."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(os.path.join(ROOT, name), src)
    for name in ("mitsuba_hintegral", "scenes"):
        shutil.copytree(os.path.join(ROOT, name), src / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(src),
                           "-w", str(out)], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0 and "Could not find a version that satisfies" in proc.stderr:
        pytest.skip("pip cannot fetch the build backend (setuptools) here: " +
                    proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stderr
    (path,) = out.glob("*.whl")
    with zipfile.ZipFile(path) as z:
        return z.namelist(), {n: z.read(n).decode() for n in z.namelist() if n.endswith(".txt")}


def test_wheel_holds_modules_scenes_and_py_typed(wheel):
    names, _ = wheel
    modules = _files_under("mitsuba_hintegral", (".py",))
    scenes = [os.path.join("mitsuba_hintegral", p) for p in _files_under("scenes", (".xml", ".ply"))]
    assert modules and len(scenes) >= 10
    missing = [p for p in modules + scenes + ["mitsuba_hintegral/py.typed"] if p not in names]
    assert not missing, missing
    assert not [n for n in names if n.startswith(("tests/", "scenes/", "scripts/"))]


def test_wheel_declares_the_console_script(wheel):
    _, texts = wheel
    entry = next(v for k, v in texts.items() if k.endswith("entry_points.txt"))
    assert "hintegral = mitsuba_hintegral.cli:main" in entry


def test_demo_reads_the_installed_scene_folder(tmp_path, monkeypatch):
    """Installed (mitsuba_hintegral/scenes/ exists) the demo uses it; in a checkout the
    repository's scenes/."""
    assert demo.scenes_dir() == pathlib.Path(ROOT, "scenes").resolve()
    pkg = tmp_path / "mitsuba_hintegral"
    (pkg / "scenes").mkdir(parents=True)
    (pkg / "scenes" / "plane_rect.xml").write_text("<scene version='3.0.0'/>")
    monkeypatch.setattr(importlib.resources, "files", lambda name: pkg)
    assert demo.scenes_dir() == pkg / "scenes"
    assert demo.shipped_scene("plane_rect") == str(pkg / "scenes" / "plane_rect.xml")


def test_cli_demo_in_an_empty_folder(tmp_path, monkeypatch, clean):
    from mitsuba_hintegral import cli

    monkeypatch.chdir(tmp_path)
    status = cli.main(["demo", "-o", "out", "--res", "16", "--spp", "32"])
    assert status in (0, 1)  # 1: the (tiny) comparison failed its check
    assert sorted(os.listdir(tmp_path / "out")) == ["analytic.exr", "path.exr", "side_by_side.png"]
    (tmp_path / "file").write_text("")
    assert cli.main(["demo", "-o", "file"]) == 2
