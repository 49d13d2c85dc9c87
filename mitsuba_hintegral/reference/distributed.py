"""Where the passes of a reference are rendered: in this process, or on a Dask cluster.

Both executors run the same task function, :func:`render_pass_task`, on a :class:`PassJob`
(scene file, resolution, parameters, variant, integrator, pass index / size / seed) and hand
``(index, seed, MomentSums, seconds)`` back to the caller, which folds them into a
:class:`~mitsuba_hintegral.reference.checkpoint.Checkpoint` in pass-index order. A pass's sums depend only
on the job (:func:`mitsuba_hintegral.reference.sampling.trace_samples` is deterministic), so the same
seeds give bit-identical references locally and on a cluster of identical machines.

:class:`LocalExecutor` renders the passes one after the other in this process (the default).

:class:`DaskExecutor` (``--scheduler tcp://HOST:8786``) submits one task per pass to a Dask
distributed scheduler, at most a couple per worker thread at a time (so finished results do not
pile up in worker memory), and collects them as they complete, in any order:

* the task's key is derived from the run identity, the pass index, size and seed
  (:func:`task_key`), so a pass is one task however often it is asked for;
* a worker that dies with a task (killed, out of memory, machine gone) makes the scheduler run
  the task again elsewhere (up to its ``distributed.scheduler.allowed-failures``, default 3);
  a task that *raises* is retried ``retries`` times;
* a result is folded once: :meth:`Checkpoint.add` ignores a pass it already has.

Workers need this package (and the same Mitsuba, Dr.Jit, numpy) installed, ``DRJIT_LIBLLVM_PATH``
in their environment for LLVM variants, and the scene file (and its meshes/textures) at the same
path, e.g. on a shared file system; each task checks the file's SHA-256 against the client's and
refuses to render another scene. Bit-identity across machines additionally needs the same CPU
type (the JIT compiles for the host's vector width and instruction set).
"""
import hashlib
import json
import os
import socket
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import DistributedError, ParameterError, SceneError
from .integrators import make_integrator
from .sampling import MomentSums, render_pass
from .scene import assets_sha256, check_box_filter, load_scene, scene_sha256, set_variant

__all__ = ["PassJob", "render_pass_task", "scene_and_integrator", "release_scene", "task_key",
           "LocalExecutor", "DaskExecutor"]


@dataclass(frozen=True)
class PassJob:
    """What a task needs to render pass ``index``: plain data, picklable, no Mitsuba objects."""

    scene: str                 # absolute path of the scene file
    scene_sha256: str
    assets_sha256: str
    resolution: tuple          # (width, height) override, or None
    params: tuple              # ((name, value), ...) $name substitutions, sorted
    variant: str
    integrator: str            # JSON of the mi.load_dict spec
    sensor: int
    index: int
    spp: int
    seed: int

    def scene_key(self):
        return (self.scene, self.scene_sha256, self.assets_sha256, self.resolution, self.params,
                self.variant, self.integrator)


def task_key(job):
    """A deterministic Dask key for ``job``: same run identity + pass -> same key."""
    text = json.dumps(asdict(job), sort_keys=True, default=list)
    digest = hashlib.sha256(text.encode()).hexdigest()[:24]
    return f"hintegral-pass-{job.index:06d}-{digest}"


# --------------------------------------------------------------------------------------------
# The task (runs in a worker process, or in this process for LocalExecutor)

_cache = {}  # scene_key -> (scene, integrator); one entry at a time


def scene_and_integrator(job):
    """The loaded scene and integrator of ``job`` (cached for the next pass of the same run);
    checks that the scene file and the files it names are the client's (SHA-256)."""
    key = job.scene_key()
    hit = _cache.get(key)
    if hit is not None:
        return hit
    _cache.clear()
    set_variant(job.variant)
    if not os.path.isfile(job.scene):
        raise SceneError(f"{job.scene}: no such file on {socket.gethostname()}")
    if scene_sha256(job.scene) != job.scene_sha256:
        raise SceneError(f"{job.scene} on {socket.gethostname()} differs from the "
                                   f"client's file (SHA-256 mismatch); refusing to mix scenes")
    if assets_sha256(job.scene) != job.assets_sha256:
        raise SceneError(f"the files {job.scene} names differ on "
                                   f"{socket.gethostname()} from the client's (SHA-256)")
    scene = load_scene(job.scene, job.resolution, dict(job.params) or None)
    check_box_filter(scene, job.sensor)
    integrator = make_integrator(json.loads(job.integrator))
    _cache[key] = (scene, integrator)
    return scene, integrator


def release_scene():
    """Drop the cached scene (the caller of an in-process run does, so that no scene outlives
    the run: a scene kept across a Dr.Jit registry clean-up is unsafe to use)."""
    _cache.clear()


def render_pass_task(job):
    """Render pass ``job.index``; returns a dict of plain data: ``index``, ``seed``, ``count``,
    ``sum``, ``sum_sq`` (float64 H x W x 3), ``seconds``, ``host``, ``pid``."""
    scene, integrator = scene_and_integrator(job)
    t0 = time.perf_counter()
    sums = render_pass(scene, integrator, job.spp, job.seed, job.sensor)
    return {"index": job.index, "seed": job.seed, "count": sums.count, "sum": sums.sum,
            "sum_sq": sums.sum_sq, "seconds": time.perf_counter() - t0,
            "host": socket.gethostname(), "pid": os.getpid()}


def _deliver(job, result, on_result):
    if result["index"] != job.index or result["seed"] != job.seed or result["count"] != job.spp:
        raise DistributedError(f"pass {job.index}: the task returned pass {result['index']} "
                               f"(seed {result['seed']}, {result['count']} spp)")
    sums = MomentSums(int(result["count"]), np.asarray(result["sum"], np.float64),
                      np.asarray(result["sum_sq"], np.float64))
    on_result(job.index, job.seed, sums, float(result["seconds"]))


# --------------------------------------------------------------------------------------------
# Executors


class LocalExecutor:
    """Renders the passes in this process, in the order given."""

    name = "local"

    def __init__(self, task=render_pass_task):
        self.task = task

    def describe(self):
        return "in-process"

    def run(self, jobs, on_result):
        for job in jobs:
            _deliver(job, self.task(job), on_result)


class DaskExecutor:
    """Renders the passes on a Dask distributed cluster (module docstring).

    ``address`` is the scheduler's address (``tcp://host:8786``), or pass a connected
    ``client``. ``task`` is the function submitted (tests wrap :func:`render_pass_task`).
    ``window`` bounds the tasks in flight (default two per worker thread, at least 2).
    """

    name = "dask"

    def __init__(self, address=None, client=None, retries=2, window=None, timeout=30,
                 task=render_pass_task):
        if address is None and client is None:
            raise ParameterError("DaskExecutor needs a scheduler address or a client")
        self.address, self.client, self.retries = address, client, int(retries)
        self.window, self.timeout, self.task = window, timeout, task

    def describe(self):
        return f"Dask scheduler {self.address or self.client.scheduler.address}"

    def _connect(self):
        try:
            from distributed import Client
        except ImportError:
            raise DistributedError("--scheduler needs Dask: pip install "
                                   "'mitsuba-hintegral[dist]' (dask, distributed)") from None
        try:
            return Client(self.address, timeout=self.timeout, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise DistributedError(f"cannot reach the Dask scheduler at {self.address}: "
                                   f"{' '.join(str(e).split()) or type(e).__name__}") from None

    def _window(self, client):
        if self.window:
            return int(self.window)
        try:
            threads = sum(client.nthreads().values())
        except Exception:  # noqa: BLE001 (scheduler hiccup: keep a small window)
            threads = 0
        return max(2, 2 * threads)

    def run(self, jobs, on_result):
        from distributed import as_completed
        from distributed.client import FutureCancelledError

        try:
            from distributed.scheduler import KilledWorker
        except ImportError:  # pragma: no cover
            KilledWorker = RuntimeError  # noqa: N806

        client = self.client or self._connect()
        queue = list(jobs)
        running = {}
        completed = as_completed(loop=client.loop)
        try:
            def refill():
                limit = self._window(client)
                while queue and len(running) < limit:
                    job = queue.pop(0)
                    future = client.submit(self.task, job, key=task_key(job),
                                           retries=self.retries, pure=False)
                    running[future.key] = (future, job)
                    completed.add(future)

            refill()
            for future in completed:
                entry = running.pop(future.key, None)
                if entry is None:
                    continue
                job = entry[1]
                try:
                    result = future.result()
                except KilledWorker as e:
                    raise DistributedError(
                        f"pass {job.index} was lost with its worker too often ({e}); the passes "
                        f"done are kept: --resume continues") from None
                except FutureCancelledError:
                    raise DistributedError(f"pass {job.index} was cancelled on the cluster") from None
                future.release()
                _deliver(job, result, on_result)
                refill()
        finally:
            if running:
                client.cancel([f for f, _ in running.values()])
            if self.client is None:
                client.close()
