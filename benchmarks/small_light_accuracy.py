"""Float32 accuracy of ``lobe_integral`` for small and distant lights (issue 11, docs/design.md §10).

Float32 against Float64 **on the same float32 inputs**, error relative to I + (2/(n+1)) I_1
(I_1: the n = 1 integral about the light's own direction, Float64), over random lights:

* size/distance s in {2e-1, ..., 2e-6} (a 1 x 0.7 rectangle, tilted up to ~25 deg off facing the
  shading point, at range 10^U(-1, 2)), the shading point at distance D in {1, 1e2, 1e4} from the
  world origin, n in {1, 10, 100, 1e3, 1e4};
* the whole light >= 1 deg above the clip horizon N (centroid elevation U(1, 89) deg + its radius);
* axes: ``normal`` (A = N: the diffuse term), ``near`` (within ~3 s of the light), ``lobe``
  (~0.3 ... 3 lobe widths 1/sqrt(n) off the light), ``random`` (uniform on the sphere).

``new``: :func:`lobe_integral` with the integrator's inputs: the light's reference point c (its
centroid, stored as two float32 c_hi + c_lo) relative to the float32 shading point x, formed as
p = (c_hi - x) + c_lo in float32, and the corners' float32 offsets from c.
``old``: the edge sum alone (:func:`edge_sum_integral`) on the float32 corners minus the float32
shading point, as the integrator formed them before (its own input rounding not counted).

Run: ``PYTHONPATH=$PWD python benchmarks/small_light_accuracy.py [--lanes N]``.
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from helpers import small_lights as sl  # noqa: E402  (the cases and the error measure)

SIZES = (2e-1, 2e-2, 2e-3, 2e-4, 2e-5, 2e-6)
NS = (1.0, 10.0, 100.0, 1e3, 1e4)
KINDS = sl.KINDS


def evaluate(cases, tol=1e-5):
    """(err_new, err_old, fan_rule_used) per lane."""
    return (sl.errors(cases, tol), sl.errors(cases, tol, old=True), sl.fan_rule_used(cases, tol))


def table(e_new, e_old, used, labels, key, values, name):
    idx = {v: [] for v in values}
    for i, lab in enumerate(labels):
        idx[lab[key]].append(i)
    print(f"{name:>8s} {'old max':>9s} {'old med':>9s} {'new max':>9s} {'new med':>9s} {'fan rule':>8s}")
    for v in values:
        j = np.array(idx[v])
        print(f"{v:8.0e} {np.max(e_old[j]):9.2e} {np.median(e_old[j]):9.2e} {np.max(e_new[j]):9.2e} "
              f"{np.median(e_new[j]):9.2e} {100 * np.mean(used[j]):7.1f}%")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=200, help="lanes per (s, D, n, axis) cell")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--tol", type=float, default=1e-5, help="kernel tolerance (the fan rule's budget is tol/10)")
    args = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    cases, labels = sl.cells(np.random.default_rng(args.seed), SIZES, NS, args.lanes)
    e_new, e_old, used = evaluate(cases, args.tol)
    print(f"tol = {args.tol:g}; {len(labels)} lanes; error = |f32 - f64| / (I + 2/(n+1) I_1), same float32 inputs\n")
    table(e_new, e_old, used, labels, 0, SIZES, "s")
    for s in SIZES:
        print(f"\ns = {s:.0e}: by n and axis (new max / old max)")
        for n in NS:
            row = []
            for kind in KINDS:
                j = [i for i, lab in enumerate(labels) if lab[0] == s and lab[2] == n and lab[3] == kind]
                if j:
                    row.append(f"{kind}: {np.max(e_new[j]):8.1e} / {np.max(e_old[j]):8.1e}")
            print(f"  n={n:<6g} " + "   ".join(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
