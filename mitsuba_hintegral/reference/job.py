"""A resumable reference render: plan, checkpoint after every pass, executor, progress, EXR.

:func:`run_reference` is what ``hintegral reference`` runs::

    plan    = plan_passes(spp, spp_per_pass); pass i has seed pass_seed(seed, i)
    resume  : load OUT.exr.ckpt.npz, refuse it unless its RunIdentity matches this run
    for every pass not done (in this process, or on a Dask cluster, in any order):
        checkpoint.add(i, seed, sums)      # folded in pass-index order (checkpoint.py)
        checkpoint.save()                  # atomic: a kill loses at most the passes in flight
    write OUT.exr atomically from the folded sums

A run holds an exclusive lock (``fcntl.flock`` on ``OUT.exr.ckpt.npz.lock``, released by the
kernel even on SIGKILL) so two runs never work on one checkpoint. Every error a user can cause
is raised as an exception whose ``str()`` is one line (:class:`~mitsuba_hintegral.errors.JobError`,
:class:`~mitsuba_hintegral.errors.CheckpointError`, ...), and says what is kept.
"""
import contextlib
import dataclasses
import errno
import fcntl
import glob
import json
import os
import time

import numpy as np

from ..errors import CheckpointError, JobError, ParameterError
from ..io.exrio import write_exr
from .checkpoint import Checkpoint, RunIdentity, checkpoint_path
from .distributed import LocalExecutor, PassJob, release_scene, scene_and_integrator
from .images import Image, image_metadata
from .integrators import integrator_spec
from .passes import default_spp_per_pass, pass_seed
from .progress import make_progress
from .scene import assets_sha256, check_scene_file, film_size, scene_sha256, set_variant

__all__ = ["run_reference"]


@contextlib.contextmanager
def _locked(ckpt):
    lock_path = ckpt + ".lock"
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise JobError(f"{lock_path}: cannot create the lock file ({e.strerror}); is the "
                       f"output directory writable?") from None
    locked = False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise JobError(f"{ckpt}: another run is working on this checkpoint (lock "
                               f"{lock_path} is held); wait for it or use another output") from None
            raise
        locked = True
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        # Temporary files of a killed writer: nobody else can be writing them now.
        directory, base = os.path.split(os.path.abspath(ckpt))
        for stale in glob.glob(os.path.join(directory, "." + glob.escape(base) + ".*.npz")):
            with contextlib.suppress(OSError):
                os.unlink(stale)
        yield
    finally:
        if locked:
            with contextlib.suppress(OSError):
                os.unlink(lock_path)
        os.close(fd)


def _params_tuple(params):
    return tuple(sorted((str(k), str(v)) for k, v in (params or {}).items()))


def run_reference(scene, output, spp, seed=0, spp_per_pass=None, integrator="path",
                  max_depth=2, variant=None, resolution=None, params=None, sensor=0,
                  resume=False, restart=False, executor=None, progress="auto", quiet=False,
                  progress_interval=10.0, progress_stream=None, half=True, checkpoint=None,
                  keep_checkpoint=True, write=True):
    """Render (or finish) the reference of the scene file ``scene`` into ``output``.

    ``resume``: continue from the checkpoint if there is one (else start at pass 0);
    ``restart``: ignore an existing checkpoint (it is replaced after the first new pass).
    Without either, an existing checkpoint is an error (so hours of passes are never
    overwritten by accident). ``executor``: :class:`~.distributed.LocalExecutor` (default) or
    :class:`~.distributed.DaskExecutor`. ``progress``: ``auto``, ``bar``, ``lines`` or
    ``quiet`` (:mod:`~.progress`). ``checkpoint``: its
    path (default ``output + '.ckpt.npz'``). ``keep_checkpoint=False`` deletes it once the EXR
    is written (by default it stays, so the reference can be extended with a larger ``spp``).

    Returns ``(image, info)``: the :class:`~.images.Image` and a dict with
    ``checkpoint``, ``passes``, ``passes_rendered`` (this session), ``resumed_from`` (spp).
    """
    try:
        return _run(**locals())
    finally:
        release_scene()  # no scene outlives the run in this process


def _run(scene, output, spp, seed, spp_per_pass, integrator, max_depth, variant, resolution,
         params, sensor, resume, restart, executor, progress, quiet, progress_interval,
         progress_stream, half, checkpoint, keep_checkpoint, write):
    if int(spp) < 2:
        raise ParameterError(f"a reference needs spp >= 2 for its variance, got {spp}")
    if resume and restart:
        raise ParameterError("--resume and --restart exclude each other")
    output = os.fspath(output)
    ckpt_path = os.fspath(checkpoint) if checkpoint else checkpoint_path(output)
    active = set_variant(variant)
    path = os.path.abspath(os.fspath(scene))
    spec, label = integrator_spec(integrator, max_depth)
    if spec is None:
        raise ParameterError("run_reference needs the integrator as a plugin name or a dict")
    check_scene_file(path, shown=scene)
    base_job = PassJob(scene=path, scene_sha256=scene_sha256(path),
                       assets_sha256=assets_sha256(path),
                       resolution=tuple(int(v) for v in resolution) if resolution else None,
                       params=_params_tuple(params), variant=active,
                       integrator=json.dumps(spec, sort_keys=True), sensor=int(sensor),
                       index=0, spp=1, seed=0)
    scene_obj, _ = scene_and_integrator(base_job)   # errors now, before any rendering
    width, height = film_size(scene_obj, sensor)

    import drjit as dr
    import mitsuba as mi

    with _locked(ckpt_path):
        ck = None
        if os.path.exists(ckpt_path) and not restart:
            if not resume:
                raise CheckpointError(
                    f"{ckpt_path} exists (an earlier run of {output}); use --resume to continue "
                    f"it or --restart to discard it")
            ck = Checkpoint.load(ckpt_path)
            if spp_per_pass is None:
                spp_per_pass = ck.identity.spp_per_pass
        spp_per_pass = int(spp_per_pass or default_spp_per_pass(width, height))
        identity = RunIdentity(
            scene_sha256=base_job.scene_sha256, assets_sha256=base_job.assets_sha256,
            resolution=f"{width}x{height}", variant=active, integrator=label,
            sensor=int(sensor), scene_params=json.dumps(dict(base_job.params), sort_keys=True),
            seed=int(seed), spp_per_pass=spp_per_pass, mitsuba_version=mi.__version__,
            drjit_version=dr.__version__)
        if ck is not None:
            ck.check_identity(identity, ckpt_path)
            if ck.spp != int(spp):
                ck.retarget(int(spp))
        else:
            ck = Checkpoint(identity, int(spp), height, width)
        resumed_from = ck.spp_done
        plan = ck.plan
        ck.sessions += 1
        todo = ck.remaining()
        executor = executor or LocalExecutor()

        bar = make_progress(int(spp), resumed_from, width * height, quiet=quiet, mode=progress,
                            interval=progress_interval, stream=progress_stream)
        if resumed_from:
            bar.note(f"reference: resuming {ckpt_path}: {len(ck.done())}/{len(plan)} passes "
                     f"({resumed_from} spp) done")
        if todo and executor.name != "local":
            bar.note(f"reference: {len(todo)} passes on {executor.describe()}")
        session_start = time.perf_counter()
        seconds_before = ck.render_seconds
        rendered = []

        def on_result(index, pass_seed, sums, seconds):
            if not ck.add(index, pass_seed, sums):
                return  # delivered twice (retried task): counted once
            rendered.append(index)
            ck.render_seconds = seconds_before + (time.perf_counter() - session_start)
            try:
                ck.save(ckpt_path)
            except OSError as e:
                raise CheckpointError(
                    f"{ckpt_path}: cannot write the checkpoint ({e.strerror or e}); stopped, "
                    f"the previous checkpoint is untouched ({len(ck.done()) - 1}/{len(plan)} "
                    f"passes): fix it and rerun with --resume") from None
            bar.update(sums.count)

        jobs = [dataclasses.replace(base_job, index=i, spp=plan[i],
                                    seed=pass_seed(seed, i)) for i in todo]
        try:
            executor.run(jobs, on_result)
        except KeyboardInterrupt:
            bar.close()
            bar.note(f"reference: interrupted; {ckpt_path} keeps {len(ck.done())}/{len(plan)} "
                     f"passes: rerun with --resume to continue")
            raise
        finally:
            bar.close()
        if not ck.complete:  # an executor that returned early
            raise JobError(f"{output}: only {len(ck.done())}/{len(plan)} passes were rendered; "
                           f"rerun with --resume")
        if not os.path.exists(ckpt_path) or rendered == []:
            ck.render_seconds = seconds_before
            try:
                ck.save(ckpt_path)
            except OSError as e:
                raise CheckpointError(f"{ckpt_path}: cannot write the checkpoint "
                                      f"({e.strerror or e})") from None

        sums = ck.total()
        meta = image_metadata(
            "reference", scene_obj, path, active, label, spp, seed, sensor, ck.render_seconds,
            spp_per_pass, sessions=ck.sessions, assets_sha256=identity.assets_sha256,
            checkpoint=os.path.basename(ckpt_path))
        if params:
            meta["scene_params"] = dict(base_job.params)
        image = Image(sums.mean().astype(np.float32),
                                sums.variance_of_mean().astype(np.float32), meta, sums)
        if write:
            try:
                write_exr(output, image.channels(), meta, half=half)
            except OSError as e:
                raise JobError(f"{output}: cannot write ({e.strerror or e}); the previous file "
                               f"is untouched and all {len(plan)} passes are saved in "
                               f"{ckpt_path}: rerun with --resume to write it without "
                               f"rendering") from None
            if not keep_checkpoint:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(ckpt_path)
        info = {"checkpoint": ckpt_path, "passes": len(plan), "passes_rendered": len(rendered),
                "resumed_from": resumed_from}
        return image, info
