"""Pass plans, pass seeds and the pass loop of a reference.

Seeds: pass ``i`` of a run with base seed ``s`` uses ``pass_seed(s, i)``, a 32-bit hash of
``(s, i)`` (numpy's ``SeedSequence``), so runs with different base seeds share no pass seed
(consecutive integers ``s + i`` would make two references with seeds 0 and 1 share all but one
pass) and a resumed run continues with the seeds it would have used (docs/design.md §7).
"""
import numpy as np

from ..errors import ParameterError
from .integrators import make_integrator
from .sampling import MomentSums, render_pass
from .scene import check_box_filter, film_size

__all__ = ["MAX_LANES_PER_PASS", "default_spp_per_pass", "plan_passes", "pass_seed", "accumulate"]

#: Upper bound on samples (pixels x spp) traced at once; bounds memory for large spp.
MAX_LANES_PER_PASS = 1 << 22


def default_spp_per_pass(width, height, max_lanes=MAX_LANES_PER_PASS):
    """The largest spp per pass with ``width * height * spp <= max_lanes`` (at least 1)."""
    return max(1, int(max_lanes) // (int(width) * int(height)))


def plan_passes(spp, spp_per_pass):
    """Pass sizes: ``spp`` split into passes of ``spp_per_pass`` (the last may be smaller)."""
    spp, spp_per_pass = int(spp), int(spp_per_pass)
    if spp < 1 or spp_per_pass < 1:
        raise ParameterError(f"spp and spp per pass must be >= 1, got {spp} and {spp_per_pass}")
    full, rest = divmod(spp, spp_per_pass)
    return [spp_per_pass] * full + ([rest] if rest else [])


def pass_seed(seed, index):
    """The 32-bit Mitsuba seed of pass ``index`` of a run with base seed ``seed`` (module doc)."""
    if int(seed) < 0 or int(index) < 0:
        raise ParameterError(f"seed and pass index must be >= 0, got {seed} and {index}")
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)
    return int(state[0])


def accumulate(scene, integrator, spp, seed=0, spp_per_pass=None, sensor=0, start=None,
               on_pass=None):
    """Render ``spp`` samples per pixel in passes and return ``(sums, pass_seeds)``.

    ``integrator`` is anything :func:`make_integrator` takes. ``spp_per_pass`` defaults to
    :func:`default_spp_per_pass`. ``start`` (a :class:`MomentSums` from passes already done,
    e.g. a checkpoint) skips the passes it covers, which must be whole passes of this plan; the
    remaining passes use the seeds they would have had. ``on_pass(index, pass_sums, total_sums)``
    is called after each pass (progress, checkpoints).
    """
    w, h = film_size(scene, sensor)
    spp_per_pass = int(spp_per_pass or default_spp_per_pass(w, h))
    plan = plan_passes(spp, spp_per_pass)
    check_box_filter(scene, sensor)
    integ = make_integrator(integrator)

    total = start if start is not None else MomentSums.zeros(h, w)
    done, first = 0, 0
    while first < len(plan) and done < total.count:
        done += plan[first]
        first += 1
    if done != total.count:
        raise ParameterError(f"start holds {total.count} spp, not a whole number of passes of "
                         f"{spp_per_pass}")
    seeds = [pass_seed(seed, i) for i in range(len(plan))]
    for index in range(first, len(plan)):
        part = render_pass(scene, integ, plan[index], seeds[index], sensor)
        total = total.merge(part)
        if on_pass is not None:
            on_pass(index, part, total)
    return total, seeds

