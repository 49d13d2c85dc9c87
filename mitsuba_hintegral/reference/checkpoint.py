"""Checkpoints of a reference render: the running sums of its passes, on disk, resumable.

A reference (:func:`mitsuba_hintegral.reference.images.render_reference`) is a sum over passes; pass
``i`` has a fixed size (:func:`~mitsuba_hintegral.reference.passes.plan_passes`) and a fixed seed
(:func:`~mitsuba_hintegral.reference.passes.pass_seed`), and its :class:`MomentSums` are a pure function
of (scene, integrator, size, seed) (:func:`~mitsuba_hintegral.reference.sampling.trace_samples`). A
:class:`Checkpoint` keeps

* ``folded``: the sums of passes ``0 .. next_index - 1`` added **in pass-index order**
  (``((p0 + p1) + p2) + ...`` in float64, the order :func:`~mitsuba_hintegral.reference.passes.accumulate` uses), and
* ``pending``: passes with a larger index that finished early (a cluster completes passes out of
  order); a pending pass is folded as soon as every pass before it is in.

Because the addition order is fixed by the pass indices and not by completion order, the final
sums are bit-identical however the passes were scheduled: one process, interrupted and resumed
any number of times, or a Dask cluster whose tasks finish in any order.

File format (``OUT.exr.ckpt.npz``, :func:`numpy.savez`, no pickles; written to a temporary file
in the same directory, fsync'ed and moved over the old one with :func:`os.replace`, so a kill at
any moment leaves the previous checkpoint or the new one, never a mixture)::

    format            int      FORMAT (1)
    identity          str      JSON of RunIdentity: what must match for sums to be mixed
    spp               int      target samples per pixel of the run that wrote it
    next_index        int      passes 0 .. next_index-1 are folded into sum / sum_sq
    count             int      samples per pixel in sum / sum_sq
    sum, sum_sq       float64  H x W x 3: Σx and Σx² of the folded passes
    pass_indices      int64    every pass done (folded and pending), ascending
    pass_seeds        uint32   their seeds (checked against pass_seed(seed, index) on load)
    pass_spp          int64    their sizes
    pending_indices   int64    the pending passes (a subset of pass_indices)
    pending_sum, pending_sum_sq  float64  P x H x W x 3
    render_seconds    float    wall-clock seconds spent rendering, over all sessions
    sessions          int      how many runs contributed

:class:`RunIdentity` holds the scene file's SHA-256 and that of the files it names (meshes,
textures, includes), the resolution, the variant, the integrator, the sensor index, the scene
parameters, the base seed, the pass size and the Mitsuba/Dr.Jit versions: a checkpoint that
differs in any of them is refused (:class:`CheckpointError`, naming the fields). The target
``spp`` may differ: a finished reference can be extended by resuming with a larger ``--spp`` as
long as the passes done are passes of the new plan.
"""
import json
import os
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from ..errors import CheckpointError
from ..io.atomic import write_npz_atomic
from .passes import pass_seed, plan_passes
from .sampling import MomentSums

__all__ = [
    "FORMAT", "RunIdentity", "Checkpoint", "checkpoint_path",
]

FORMAT = 1
SUFFIX = ".ckpt.npz"


def checkpoint_path(output):
    """Where the checkpoint of the reference ``output`` lives: ``output + '.ckpt.npz'``."""
    return os.fspath(output) + SUFFIX


# --------------------------------------------------------------------------------------------
# Identity


@dataclass(frozen=True)
class RunIdentity:
    """Everything that must be equal for two runs' pass sums to be mixed (module doc)."""

    scene_sha256: str
    assets_sha256: str
    resolution: str          # "WxH"
    variant: str
    integrator: str          # label, e.g. "path(max_depth=2)"
    sensor: int
    scene_params: str        # JSON of the $name substitutions, sorted keys
    seed: int
    spp_per_pass: int
    mitsuba_version: str
    drjit_version: str

    _LABELS = {"scene_sha256": "scene file", "assets_sha256": "files the scene names",
               "resolution": "resolution", "variant": "variant", "integrator": "integrator",
               "sensor": "sensor", "scene_params": "scene parameters", "seed": "base seed",
               "spp_per_pass": "spp per pass", "mitsuba_version": "Mitsuba version",
               "drjit_version": "Dr.Jit version"}

    def to_json(self):
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        names = {f.name for f in fields(cls)}
        if set(data) != names:
            raise ValueError(f"identity fields {sorted(data)} != {sorted(names)}")
        return cls(**data)

    def differences(self, other):
        """``[(label, mine, theirs)]`` for every field that differs."""
        out = []
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if mine != theirs:
                if f.name.endswith("sha256"):
                    mine, theirs = str(mine)[:12], str(theirs)[:12]
                out.append((self._LABELS.get(f.name, f.name), mine, theirs))
        return out


# --------------------------------------------------------------------------------------------
# Checkpoint


@dataclass
class Checkpoint:
    """The state of a reference run; see the module docstring."""

    identity: RunIdentity
    spp: int
    height: int
    width: int
    folded: MomentSums = None
    next_index: int = 0
    pending: dict = field(default_factory=dict)   # index -> MomentSums
    seeds: dict = field(default_factory=dict)     # index -> seed, every pass done
    sizes: dict = field(default_factory=dict)     # index -> spp, every pass done
    render_seconds: float = 0.0
    sessions: int = 0

    def __post_init__(self):
        if self.folded is None:
            self.folded = MomentSums.zeros(self.height, self.width)

    # -- the plan ---------------------------------------------------------------------------

    @property
    def plan(self):
        """Pass sizes of the target ``spp``."""
        return plan_passes(self.spp, self.identity.spp_per_pass)

    def done(self):
        """Sorted indices of every pass done (folded or pending)."""
        return sorted(self.seeds)

    def remaining(self):
        """Sorted indices of the passes of the plan still to render."""
        return [i for i in range(len(self.plan)) if i not in self.seeds]

    @property
    def complete(self):
        return not self.remaining() and not self.pending

    @property
    def spp_done(self):
        """Samples per pixel in every pass done (folded and pending)."""
        return sum(self.sizes.values())

    # -- adding passes ----------------------------------------------------------------------

    def add(self, index, seed, sums):
        """Record pass ``index`` (its ``seed`` and :class:`MomentSums`); fold what can be
        folded in index order. Returns ``False`` (and changes nothing) for a pass already
        recorded, so a pass delivered twice (a retried task) is never counted twice."""
        index, seed = int(index), int(seed)
        if index in self.seeds:
            return False
        plan = self.plan
        if not 0 <= index < len(plan):
            raise ValueError(f"pass {index} is not in the plan of {len(plan)} passes")
        if seed != pass_seed(self.identity.seed, index):
            raise ValueError(f"pass {index} has seed {seed}, the plan says "
                             f"{pass_seed(self.identity.seed, index)}")
        if sums.count != plan[index]:
            raise ValueError(f"pass {index} has {sums.count} spp, the plan says {plan[index]}")
        if sums.sum.shape != (self.height, self.width, 3):
            raise ValueError(f"pass {index} has shape {sums.sum.shape}, the run is "
                             f"{self.height} x {self.width} x 3")
        self.seeds[index] = seed
        self.sizes[index] = sums.count
        self.pending[index] = sums
        while self.next_index in self.pending:
            self.folded = self.folded.merge(self.pending.pop(self.next_index))
            self.next_index += 1
        return True

    # -- extending / validating -------------------------------------------------------------

    def retarget(self, spp):
        """Change the target spp (resume with another ``--spp``); raises
        :class:`CheckpointError` unless every pass done is a pass of the new plan."""
        new_plan = plan_passes(spp, self.identity.spp_per_pass)
        for index, size in self.sizes.items():
            if index >= len(new_plan) or new_plan[index] != size:
                raise CheckpointError(
                    f"the checkpoint already holds {self.spp_done} spp in passes that are not "
                    f"passes of {spp} spp at {self.identity.spp_per_pass} spp per pass")
        self.spp = int(spp)

    def check_identity(self, identity, path):
        """Raise :class:`CheckpointError` (one line) when ``identity`` differs from ours."""
        diffs = identity.differences(self.identity)
        if diffs:
            what = "; ".join(f"{label} {theirs} (this run: {mine})" for label, mine, theirs in diffs)
            raise CheckpointError(f"{path}: checkpoint of another run, not mixed in: {what}; "
                                  f"use --restart to discard it or another output name")

    # -- results ----------------------------------------------------------------------------

    def total(self):
        """The folded sums (all passes, once :attr:`complete`)."""
        return self.folded

    # -- files ------------------------------------------------------------------------------

    def arrays(self):
        done = self.done()
        pend = sorted(self.pending)
        shape = (len(pend), self.height, self.width, 3)
        return {
            "format": np.int64(FORMAT),
            "identity": np.array(self.identity.to_json()),
            "spp": np.int64(self.spp),
            "next_index": np.int64(self.next_index),
            "count": np.int64(self.folded.count),
            "sum": self.folded.sum,
            "sum_sq": self.folded.sum_sq,
            "pass_indices": np.array(done, dtype=np.int64),
            "pass_seeds": np.array([self.seeds[i] for i in done], dtype=np.uint32),
            "pass_spp": np.array([self.sizes[i] for i in done], dtype=np.int64),
            "pending_indices": np.array(pend, dtype=np.int64),
            "pending_count": np.array([self.pending[i].count for i in pend], dtype=np.int64),
            "pending_sum": (np.stack([self.pending[i].sum for i in pend]) if pend
                            else np.zeros(shape)),
            "pending_sum_sq": (np.stack([self.pending[i].sum_sq for i in pend]) if pend
                               else np.zeros(shape)),
            "render_seconds": np.float64(self.render_seconds),
            "sessions": np.int64(self.sessions),
        }

    def save(self, path):
        """Write atomically (:func:`write_npz_atomic`)."""
        write_npz_atomic(path, self.arrays())

    @classmethod
    def load(cls, path):
        """Read a checkpoint; :class:`CheckpointError` (one line) if it is unreadable or
        inconsistent (truncated file, wrong format, seeds that are not the plan's)."""
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as e:
            raise CheckpointError(f"{path}: not a readable checkpoint ({e}); use --restart to "
                                  f"discard it") from None
        except Exception as e:  # zipfile.BadZipFile and friends
            raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: "
                                  f"{e}); use --restart to discard it") from None
        try:
            return cls._from_arrays(data)
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: corrupt checkpoint ({type(e).__name__}: {e}); use "
                                  f"--restart to discard it") from None

    @classmethod
    def _from_arrays(cls, d):
        if int(d["format"]) != FORMAT:
            raise ValueError(f"format {int(d['format'])}, this version reads {FORMAT}")
        identity = RunIdentity.from_json(str(d["identity"]))
        total_sum, total_sq = np.asarray(d["sum"], np.float64), np.asarray(d["sum_sq"], np.float64)
        if total_sum.ndim != 3 or total_sum.shape[-1] != 3 or total_sq.shape != total_sum.shape:
            raise ValueError(f"sums of shape {total_sum.shape} / {total_sq.shape}")
        h, w, _ = total_sum.shape
        if identity.resolution != f"{w}x{h}":
            raise ValueError(f"sums are {w}x{h}, identity says {identity.resolution}")
        ck = cls(identity, int(d["spp"]), h, w,
                 MomentSums(int(d["count"]), total_sum, total_sq), int(d["next_index"]),
                 render_seconds=float(d["render_seconds"]), sessions=int(d["sessions"]))
        indices = [int(i) for i in d["pass_indices"]]
        seeds = [int(s) for s in d["pass_seeds"]]
        sizes = [int(s) for s in d["pass_spp"]]
        if not len(indices) == len(seeds) == len(sizes):
            raise ValueError("pass lists of different lengths")
        plan = ck.plan
        for index, seed, size in zip(indices, seeds, sizes):
            if seed != pass_seed(identity.seed, index):
                raise ValueError(f"pass {index} has seed {seed}, not the plan's")
            if index >= len(plan) or plan[index] != size:
                raise ValueError(f"pass {index} of {size} spp is not in the plan")
            ck.seeds[index], ck.sizes[index] = seed, size
        pend = [int(i) for i in d["pending_indices"]]
        counts = [int(c) for c in d["pending_count"]]
        psum, psq = d["pending_sum"], d["pending_sum_sq"]
        if len(pend) != len(counts) or psum.shape != (len(pend), h, w, 3) or psq.shape != psum.shape:
            raise ValueError("pending passes inconsistent")
        for k, index in enumerate(pend):
            if index not in ck.seeds or index < ck.next_index or counts[k] != ck.sizes[index]:
                raise ValueError(f"pending pass {index} inconsistent")
            ck.pending[index] = MomentSums(counts[k], np.array(psum[k], np.float64),
                                           np.array(psq[k], np.float64))
        folded = [i for i in indices if i not in ck.pending]
        if folded != list(range(ck.next_index)):
            raise ValueError("folded passes are not 0 .. next_index - 1")
        if ck.folded.count != sum(ck.sizes[i] for i in folded):
            raise ValueError(f"count {ck.folded.count} != spp of the folded passes")
        return ck
