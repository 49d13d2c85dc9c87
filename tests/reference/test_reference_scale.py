"""References at scale: checkpoints and resume, progress, Dask distribution, figures, robustness.

Scenes are tiny (tests/scenes/stock_quad.xml, stock plugins only). The Dask tests start one
LocalCluster of 2 worker processes on loopback for the module (a few seconds) and close it at
the end. The whole file takes about a minute on two cores.
"""
import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mitsuba_hintegral import cli, reference
from mitsuba_hintegral.errors import CheckpointError
from mitsuba_hintegral.io import exrio
from mitsuba_hintegral.io.atomic import write_npz_atomic
from mitsuba_hintegral.reference import checkpoint, job, progress
from mitsuba_hintegral.reference.checkpoint import Checkpoint, RunIdentity

from helpers import command
from helpers.paths import STOCK_SCENE

def _identity(**changes):
    base = dict(scene_sha256="a" * 64, assets_sha256="b" * 64, resolution="6x5",
                variant="llvm_ad_rgb", integrator="path(max_depth=2)", sensor=0,
                scene_params="{}", seed=3, spp_per_pass=4, mitsuba_version="3.9.1",
                drjit_version="1.5.0")
    base.update(changes)
    return RunIdentity(**base)


def _synthetic_pass(rng, n, h=5, w=6):
    x = rng.gamma(0.7, 2.0, size=(h, w, n, 3)).astype(np.float32)
    return reference.sums_of_samples(x)


def _same_sums(a, b):
    return (a.count == b.count and np.array_equal(a.sum, b.sum)
            and np.array_equal(a.sum_sq, b.sum_sq))


# --------------------------------------------------------------------------------------------
# Checkpoint: ordered folding, file round trip, refusal of other runs


def test_fold_order_does_not_depend_on_completion_order(tmp_path):
    rng = np.random.default_rng(1)
    ident = _identity()
    plan = reference.plan_passes(18, 4)  # 4, 4, 4, 4, 2
    parts = [_synthetic_pass(rng, n) for n in plan]
    seeds = [reference.pass_seed(ident.seed, i) for i in range(len(plan))]

    in_order = Checkpoint(ident, 18, 5, 6)
    for i, part in enumerate(parts):
        assert in_order.add(i, seeds[i], part)
    expected = reference.MomentSums.zeros(5, 6)
    for part in parts:  # what reference.accumulate does
        expected = expected.merge(part)
    assert _same_sums(in_order.total(), expected) and in_order.complete

    shuffled = Checkpoint(ident, 18, 5, 6)
    path = tmp_path / "x.exr.ckpt.npz"
    for i in (3, 1, 4, 0, 2):
        assert shuffled.add(i, seeds[i], parts[i])
        assert not shuffled.add(i, seeds[i], parts[i])  # a retried task: counted once
        shuffled.save(path)
        back = Checkpoint.load(path)  # pending passes survive a kill too
        assert back.done() == shuffled.done() and sorted(back.pending) == sorted(shuffled.pending)
    assert shuffled.next_index == 5 and not shuffled.pending
    assert _same_sums(shuffled.total(), expected)
    assert _same_sums(Checkpoint.load(path).total(), expected)
    with np.load(path) as z:
        assert z["sum"].dtype == np.float64 and list(z["pass_indices"]) == [0, 1, 2, 3, 4]
        assert list(z["pass_seeds"]) == seeds and json.loads(str(z["identity"]))["seed"] == 3

    fresh = Checkpoint(ident, 18, 5, 6)
    with pytest.raises(ValueError, match="seed"):
        fresh.add(0, seeds[0] + 1, parts[0])
    with pytest.raises(ValueError, match="spp"):
        fresh.add(4, seeds[4], parts[0])  # pass 4 has 2 spp, not 4
    with pytest.raises(ValueError, match="not in the plan"):
        fresh.add(9, reference.pass_seed(3, 9), parts[0])


def test_parallel_merge_of_float64_sums_is_accurate():
    # A bright, nearly noise-free pixel (relative std 1e-5) split into 7 passes of unequal size:
    # the merged float64 sums give the variance of the union to <1e-5 relative.
    rng = np.random.default_rng(2)
    x = (1000.0 + 0.01 * rng.standard_normal(size=(1, 1, 5000, 3))).astype(np.float32)
    sizes = [1000, 1000, 700, 900, 400, 999, 1]
    total, start = reference.MomentSums.zeros(1, 1), 0
    for n in sizes:
        total = total.merge(reference.sums_of_samples(x[:, :, start:start + n]))
        start += n
    exact = np.var(x.astype(np.float64), axis=2, ddof=1)
    np.testing.assert_allclose(total.sample_variance(), exact, rtol=1e-5)
    np.testing.assert_allclose(total.mean(), x.astype(np.float64).mean(axis=2), rtol=1e-15)


def test_checkpoint_identity_and_corrupt_files(tmp_path):
    ident = _identity()
    ck = Checkpoint(ident, 16, 5, 6)
    ck.add(0, reference.pass_seed(3, 0), _synthetic_pass(np.random.default_rng(3), 4))
    for field, value, label in (("scene_sha256", "c" * 64, "scene file"),
                                ("resolution", "7x5", "resolution"),
                                ("variant", "scalar_rgb", "variant"),
                                ("integrator", "path(max_depth=3)", "integrator"),
                                ("seed", 4, "base seed")):
        with pytest.raises(CheckpointError, match=label) as info:
            ck.check_identity(_identity(**{field: value}), "x.ckpt.npz")
        assert "\n" not in str(info.value) and "not mixed in" in str(info.value)
    ck.check_identity(_identity(), "x.ckpt.npz")
    # Extending the target works when the passes done are passes of the new plan ...
    ck.retarget(64)
    assert len(ck.plan) == 16 and ck.remaining()[0] == 1
    # ... and not when the last pass done was a partial one.
    partial = Checkpoint(ident, 6, 5, 6)
    partial.add(1, reference.pass_seed(3, 1), _synthetic_pass(np.random.default_rng(4), 2))
    with pytest.raises(CheckpointError, match="not passes of"):
        partial.retarget(16)

    path = tmp_path / "c.ckpt.npz"
    ck.save(path)
    data = path.read_bytes()
    for name, content in (("truncated", data[: len(data) // 2]), ("text", b"hello"),
                          ("empty", b"")):
        bad = tmp_path / f"{name}.ckpt.npz"
        bad.write_bytes(content)
        with pytest.raises(CheckpointError) as info:
            Checkpoint.load(bad)
        assert "\n" not in str(info.value) and str(bad) in str(info.value), name
    # A consistent-looking file whose seeds are not the plan's is refused.
    arrays = ck.arrays()
    arrays["pass_seeds"] = arrays["pass_seeds"] + np.uint32(1)
    write_npz_atomic(tmp_path / "seeds.ckpt.npz", arrays)
    with pytest.raises(CheckpointError, match="seed"):
        Checkpoint.load(tmp_path / "seeds.ckpt.npz")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_scene_assets_are_part_of_the_fingerprint(tmp_path):
    mesh = tmp_path / "m.ply"
    mesh.write_bytes(b"ply v1")
    scene = tmp_path / "s.xml"
    scene.write_text('<scene version="3.0.0"><shape type="ply">'
                     '<string name="filename" value="m.ply"/></shape>'
                     '<shape type="ply"><string name="filename" value="$x"/></shape></scene>')
    assert reference.scene_assets(scene) == [str(mesh)]
    before = reference.assets_sha256(scene)
    mesh.write_bytes(b"ply v2")
    assert reference.assets_sha256(scene) != before


# --------------------------------------------------------------------------------------------
# Deterministic passes


def test_pass_is_bit_identical_across_thread_counts_and_matches_mi_render(clean):
    import drjit as dr
    import mitsuba as mi

    scene = reference.load_scene(STOCK_SCENE)
    integ = reference.make_integrator("path", 2)
    threads = dr.thread_count()
    try:
        runs = []
        for n in (1, 3, threads):
            dr.set_thread_count(n)
            runs.append(reference.render_pass(scene, integ, 37, 99))  # odd spp on purpose
    finally:
        dr.set_thread_count(threads)
    assert all(_same_sums(runs[0], r) for r in runs[1:])
    image = np.array(mi.render(scene, integrator=integ, spp=37, seed=99))
    np.testing.assert_allclose(runs[0].mean(), image, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Kill and resume


def test_killed_reference_resumed_equals_uninterrupted(tmp_path):
    common = [STOCK_SCENE, "--spp", 64 * 24, "--spp-per-pass", 64, "--seed", 11,
              "--resolution", "128x96", "--float32", "--progress-interval", 0]
    killed = tmp_path / "killed.exr"
    ckpt = checkpoint.checkpoint_path(killed)
    proc = subprocess.Popen([sys.executable, "-m", "mitsuba_hintegral.cli", "reference",
                             *map(str, common), "-o", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=command.env())
    _wait_for_passes(proc, ckpt, 3)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    err = proc.stderr.read().decode()
    assert proc.returncode == -signal.SIGKILL, err
    at_kill = Checkpoint.load(ckpt)
    assert 3 <= len(at_kill.done()) < 24, "the run finished before it could be killed"
    assert not killed.exists()
    assert "reference: " in err and "spp (" in err and "samples/s, ETA" in err  # plain lines

    resumed = command.run("reference", *common, "-o", killed, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stderr and "resumed at" in resumed.stdout
    straight = tmp_path / "straight.exr"
    run = command.run("reference", *common, "-o", straight, "--quiet")
    assert run.returncode == 0 and run.stderr == "", run.stderr

    a, meta_a = exrio.read_exr(killed)
    b, meta_b = exrio.read_exr(straight)
    for c in ("R", "G", "B", "var.R", "var.G", "var.B"):
        np.testing.assert_array_equal(a[c], b[c])
    assert meta_a["pass_seeds"] == meta_b["pass_seeds"] and meta_a["sessions"] == 2
    assert _same_sums(Checkpoint.load(ckpt).total(),
                      Checkpoint.load(checkpoint.checkpoint_path(straight)).total())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["killed.exr", "killed.exr.ckpt.npz", "straight.exr", "straight.exr.ckpt.npz"])


def _wait_for_passes(proc, ckpt, n, timeout=120):
    done, deadline = 0, time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        with contextlib.suppress(OSError, ValueError, KeyError, EOFError):
            with np.load(ckpt) as z:
                done = len(z["pass_indices"])
        if done >= n:
            return done
        time.sleep(0.01)
    return done


def test_sigterm_stops_with_a_note_and_a_usable_checkpoint(tmp_path):
    out = tmp_path / "t.exr"
    proc = subprocess.Popen([sys.executable, "-m", "mitsuba_hintegral.cli", "reference",
                             STOCK_SCENE, "-o", str(out), "--spp", str(64 * 24),
                             "--spp-per-pass", "64", "--resolution", "128x96"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=command.env())
    assert _wait_for_passes(proc, checkpoint.checkpoint_path(out), 1) >= 1
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    err = err.decode()
    assert proc.returncode == 130, err
    assert "interrupted; " in err and "rerun with --resume" in err and "Traceback" not in err
    assert 1 <= len(Checkpoint.load(checkpoint.checkpoint_path(out)).done()) < 24
    assert not out.exists()


def test_resume_refuses_other_runs_and_extends(tmp_path):
    out = tmp_path / "r.exr"
    base = ["reference", STOCK_SCENE, "-o", out, "--spp", 64, "--spp-per-pass", 16, "--quiet"]
    assert command.run(*base).returncode == 0
    ck = checkpoint.checkpoint_path(out)
    before = open(ck, "rb").read()

    proc = command.run(*base)  # neither --resume nor --restart: never overwrite passes silently
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "use --resume to continue it or --restart")
    proc = command.run(*base, "--resume", "--resolution", "16x12")
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "resolution 32x24 (this run: 16x12)")
    proc = command.run(*base, "--resume", "--variant", "scalar_rgb")
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "variant llvm_ad_rgb (this run: scalar_rgb)")
    edited = tmp_path / "scene.xml"
    edited.write_text(open(STOCK_SCENE).read().replace("0.7, 0.5, 0.3", "0.7, 0.5, 0.31"))
    proc = command.run("reference", edited, *base[2:], "--resume")
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "not mixed in: scene file")
    assert open(ck, "rb").read() == before  # refused checkpoints are left alone

    proc = command.run(*base[:5], 128, *base[6:], "--resume")  # extend 64 -> 128 spp
    assert proc.returncode == 0, proc.stderr
    assert exrio.read_exr(out)[1]["spp"] == 128 and Checkpoint.load(ck).spp_done == 128
    proc = command.run(*base, "--restart", "--discard-checkpoint")
    assert proc.returncode == 0 and not os.path.exists(ck)
    assert exrio.read_exr(out)[1]["spp"] == 64


# --------------------------------------------------------------------------------------------
# Progress


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_lines_bar_and_quiet():
    clock, out = _Clock(), io.StringIO()
    p = progress.Progress(400, initial=100, pixels=1000, mode="auto", stream=out, interval=5,
                          clock=clock)
    assert p.mode == "lines"  # StringIO is not a terminal
    clock.t = 1.0
    p.update(100)   # first line
    clock.t = 2.0
    p.update(50)    # within the interval: silent
    clock.t = 7.0
    p.update(50)
    clock.t = 8.0
    p.update(100)   # the last pass always reports
    lines = out.getvalue().splitlines()
    assert lines == ["reference: 200/400 spp (50.0%), 1e+05 samples/s, ETA 2 s",
                     "reference: 300/400 spp (75.0%), 2.9e+04 samples/s, ETA 4 s",
                     "reference: 400/400 spp (100.0%), 3.8e+04 samples/s, ETA 0 s"]

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    with progress.Progress(64, pixels=10, stream=tty) as bar:
        assert bar.mode == "bar"
        bar.update(32)
        bar.note("hello")
        bar.update(32)
    text = tty.getvalue()
    assert "64/64 spp" in text and "samples/s" in text and "hello" in text

    quiet = io.StringIO()
    with progress.make_progress(64, quiet=True, stream=quiet) as q:
        q.update(64)
        q.note("x")
    assert quiet.getvalue() == ""
    assert progress.format_seconds(3725) == "1 h 02 min"


# --------------------------------------------------------------------------------------------
# Dask distributed (LocalCluster, 2 worker processes on loopback)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    for key, value in command.env().items():  # the workers inherit DRJIT_LIBLLVM_PATH
        os.environ.setdefault(key, value)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  silence_logs=50) as c:
        yield c


def test_distributed_equals_local_exactly(tmp_path, cluster, clean):
    from mitsuba_hintegral.reference.distributed import DaskExecutor

    kw = dict(spp=160, seed=21, spp_per_pass=16, progress="quiet")
    dist, info = job.run_reference(STOCK_SCENE, tmp_path / "d.exr",
                                   executor=DaskExecutor(cluster.scheduler_address), **kw)
    local, _ = job.run_reference(STOCK_SCENE, tmp_path / "l.exr", **kw)
    direct, seeds = reference.accumulate(reference.load_scene(STOCK_SCENE), "path", 160, seed=21,
                                         spp_per_pass=16)
    assert info["passes_rendered"] == 10
    assert _same_sums(dist.sums, local.sums) and _same_sums(dist.sums, direct)
    assert dist.metadata["pass_seeds"] == seeds == local.metadata["pass_seeds"]
    for name in ("d.exr", "l.exr"):
        mean, var = exrio.image_arrays(exrio.read_exr(tmp_path / name)[0])
        np.testing.assert_array_equal(var, direct.variance_of_mean().astype(np.float32))


def test_distributed_worker_death_is_retried_and_counted_once(tmp_path, cluster, clean):
    from mitsuba_hintegral.reference.distributed import DaskExecutor, render_pass_task

    marker = str(tmp_path / "died")

    def dies_once(task):  # pickled by value: the worker runs this closure
        if task.index == 2 and not os.path.exists(marker):
            with open(marker, "w") as f:
                f.write(str(os.getpid()))
            os._exit(17)  # the worker process dies with the task
        return render_pass_task(task)

    out = tmp_path / "w.exr"
    image, info = job.run_reference(STOCK_SCENE, out, spp=96, seed=8, spp_per_pass=16,
                                    progress="quiet",
                                    executor=DaskExecutor(cluster.scheduler_address,
                                                          task=dies_once))
    assert os.path.exists(marker)  # a worker really died
    direct, _ = reference.accumulate(reference.load_scene(STOCK_SCENE), "path", 96, seed=8,
                                     spp_per_pass=16)
    assert image.sums.count == 96 and _same_sums(image.sums, direct)
    assert Checkpoint.load(checkpoint.checkpoint_path(out)).done() == list(range(6))


def test_cli_scheduler_and_resume_across_executors(tmp_path, cluster):
    # Half locally, then resumed on the cluster: still equal to one local run.
    mixed, local = tmp_path / "mixed.exr", tmp_path / "local.exr"
    args = ["reference", STOCK_SCENE, "--spp", 64, "--spp-per-pass", 16, "--seed", 2,
            "--float32", "--quiet"]
    assert command.run(*args[:3], 32, *args[4:], "-o", mixed).returncode == 0
    proc = command.run(*args, "-o", mixed, "--resume", "--scheduler", cluster.scheduler_address)
    assert proc.returncode == 0, proc.stderr
    assert command.run(*args, "-o", local).returncode == 0
    a, b = exrio.read_exr(mixed)[0], exrio.read_exr(local)[0]
    assert all(np.array_equal(a[c], b[c]) for c in a)

    proc = command.run(*args, "-o", tmp_path / "x.exr", "--scheduler", "tcp://127.0.0.1:9",
                "--connect-timeout", 2)
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "cannot reach the Dask scheduler at tcp://127.0.0.1:9")


# --------------------------------------------------------------------------------------------
# Robustness: full disks, read-only folders, bad EXR files


def _reference_args(out, *extra):
    return ["reference", STOCK_SCENE, "-o", str(out), "--spp", "32", "--spp-per-pass", "16",
            "--quiet", *map(str, extra)]


def test_disk_full_keeps_previous_output_and_checkpoint(tmp_path, monkeypatch, capsys, clean):
    out = tmp_path / "r.exr"
    assert cli.main(_reference_args(out)) == 0
    ck = checkpoint.checkpoint_path(out)
    old_exr, old_ck = out.read_bytes(), open(ck, "rb").read()
    capsys.readouterr()

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    # The disk fills while a checkpoint is written: the old one stays, the run stops.
    monkeypatch.setattr(np, "savez", full)
    assert cli.main(_reference_args(out, "--restart")) == 2
    err = capsys.readouterr().err
    command.one_line_error(err, "cannot write the checkpoint (No space left on device)")
    assert "previous checkpoint is untouched" in err
    monkeypatch.undo()
    assert out.read_bytes() == old_exr and open(ck, "rb").read() == old_ck

    # The disk fills while the EXR is written: all passes are in the checkpoint, and
    # --resume writes the EXR without rendering anything.
    monkeypatch.setattr(exrio, "_encode_file", full)
    assert cli.main(_reference_args(out, "--spp", 64, "--resume")) == 2
    err = capsys.readouterr().err
    command.one_line_error(err, "No space left on device")
    assert "all 4 passes are saved" in err and out.read_bytes() == old_exr
    monkeypatch.undo()
    image, info = job.run_reference(STOCK_SCENE, out, spp=64, spp_per_pass=16, resume=True,
                                    progress="quiet")
    assert info["passes_rendered"] == 0 and image.metadata["spp"] == 64
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.exr", "r.exr.ckpt.npz"]


@pytest.fixture
def readonly_dir(tmp_path):
    """A directory holding a previous output, made unwritable even for root (chattr +i)."""
    d = tmp_path / "ro"
    d.mkdir()
    exrio.write_exr(d / "r.exr", exrio.image_channels(np.ones((4, 4, 3))), {"v": "old"})
    if os.geteuid() != 0:
        os.chmod(d, 0o555)
        undo = [lambda: os.chmod(d, 0o755)]
    else:
        chattr = shutil.which("chattr")
        proc = subprocess.run([chattr, "+i", str(d)], capture_output=True) if chattr else None
        if proc is None or proc.returncode != 0:
            pytest.skip("cannot make a directory read-only for root here (no chattr +i)")
        undo = [lambda: subprocess.run([chattr, "-i", str(d)], check=True)]
    try:
        yield d
    finally:
        for fn in undo:
            fn()


def test_read_only_output_folder(readonly_dir, tmp_path):
    old = (readonly_dir / "r.exr").read_bytes()
    proc = command.run(*_reference_args(readonly_dir / "r.exr"))
    assert proc.returncode == 2
    command.one_line_error(proc.stderr, "is not writable")
    assert (readonly_dir / "r.exr").read_bytes() == old
    assert sorted(os.listdir(readonly_dir)) == ["r.exr"]
    # A read-only file system (sysfs for root) and a file where a directory is expected.
    for target, fragment in (("/sys/ref.exr", "not writable"),
                             (str(tmp_path / "ro" / "r.exr" / "x.exr"), "is not a directory")):
        proc = command.run(*_reference_args(target))
        assert proc.returncode == 2
        command.one_line_error(proc.stderr, fragment)


def test_compare_figure_and_bad_reference_files(tmp_path):
    rng = np.random.default_rng(9)
    b = rng.uniform(0.1, 2.0, size=(24, 32, 3))
    var_b = (0.02 * b) ** 2
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    exrio.write_exr(tmp_path / "a.exr", exrio.image_channels(a), {"integrator": "hintegral"})
    exrio.write_exr(tmp_path / "b.exr", exrio.image_channels(b, var_b),
                    {"integrator": "path(max_depth=2)"}, half=False)
    fig = tmp_path / "fig.png"
    assert cli.main(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr"),
                     "--figure", str(fig)]) == 0
    from PIL import Image as PILImage

    with PILImage.open(fig) as im:
        width, height = im.size
    assert width > 3 * height  # four panels side by side
    # Without variance in B the figure is still made (z panel says why it is empty).
    assert cli.main(["compare", str(tmp_path / "b.exr"), str(tmp_path / "a.exr"),
                     "--figure", str(tmp_path / "novar.png")]) == 0

    good = (tmp_path / "b.exr").read_bytes()
    (tmp_path / "trunc.exr").write_bytes(good[: len(good) // 2])
    (tmp_path / "text.exr").write_text("not an exr")
    exrio.write_exr(tmp_path / "gray.exr", {"Y": np.ones((24, 32))})
    for name, fragment in (("trunc.exr", "corrupt or truncated"),
                           ("text.exr", "not an OpenEXR file"),
                           ("gray.exr", "missing channel(s) R, G, B"),
                           ("none.exr", "no such file")):
        out = tmp_path / f"fig-{name}.png"
        proc = command.run("compare", tmp_path / "a.exr", tmp_path / name, "--figure", out)
        assert proc.returncode == 2, (name, proc.stderr)
        command.one_line_error(proc.stderr, fragment)
        assert not out.exists()


def test_gallery_figures_from_synthetic_data(tmp_path):
    from mitsuba_hintegral.analysis import figures

    spp = np.array([1, 2, 4, 8, 16, 32])
    err = 0.3 / np.sqrt(spp)
    c = figures.fit_inverse_sqrt(spp, err)
    assert c == pytest.approx(0.3, rel=1e-12)
    rng = np.random.default_rng(10)
    imgs = [rng.uniform(0, 1, size=(12, 16, 3)) for _ in range(2)]
    figures.write_gallery(tmp_path / "g.png", [("s1", imgs, ["a", "b"]), ("s2", imgs, None)],
                          ["analytic", "path"])
    figures.write_rmse_plot(tmp_path / "p.png", [
        {"name": "s1", "spp": spp, "rel_rmse": err, "c": c, "target": 0.01,
         "spp_equal": (c / 0.01) ** 2, "ratio": 12.5},
        {"name": "s2", "spp": spp, "rel_rmse": err, "c": c}])
    assert (tmp_path / "g.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
