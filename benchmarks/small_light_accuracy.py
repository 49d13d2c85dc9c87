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
import math
import sys

import numpy as np

SIZES = (2e-1, 2e-2, 2e-3, 2e-4, 2e-5, 2e-6)
NS = (1.0, 10.0, 100.0, 1e3, 1e4)
DISTS = (1.0, 1e2, 1e4)
KINDS = ("normal", "near", "lobe", "random")


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def make_cases(rng, L, s, D, n, kind):
    """float32 inputs of L random lanes: dict with p, offsets (L, 4, 3), old corners, A, N, u."""
    N = unit(rng.normal(size=(L, 3)))
    e1 = unit(np.cross(N, rng.normal(size=(L, 3))))
    el = np.radians(rng.uniform(1.0, 89.0, L)) + 0.7 * s
    u = np.cos(el)[:, None] * e1 + np.sin(el)[:, None] * N
    r = 10.0 ** rng.uniform(-1, 2, L)
    nl = unit(-u + 0.4 * unit(rng.normal(size=(L, 3))))
    f1 = unit(np.cross(nl, rng.normal(size=(L, 3))))
    f2 = np.cross(nl, f1)
    xy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array([0.5, 0.35])
    h = s * r
    O = h[:, None, None] * (xy[None, :, 0:1] * f1[:, None, :] + xy[None, :, 1:2] * f2[:, None, :])
    x = unit(rng.normal(size=(L, 3))) * D
    C = x + u * r[:, None]
    C32 = C.astype(np.float32)
    x32 = x.astype(np.float32)
    # the integrator's reference point: c = c_hi + c_lo (two float32), p = (c_hi - x) + c_lo in
    # float32 arithmetic; offsets from the exact c, computed in float64, stored as float32
    Clo32 = (C - C32.astype(np.float64)).astype(np.float32)
    p = ((C32 - x32).astype(np.float32) + Clo32).astype(np.float32)
    off = O.astype(np.float32)
    old = ((C[:, None, :] + O).astype(np.float32) - x32[:, None, :]).astype(np.float32)
    if kind == "normal":
        A = N
    elif kind == "near":
        A = unit(u + s * rng.uniform(0, 3, L)[:, None] * unit(rng.normal(size=(L, 3))))
    elif kind == "lobe":
        A = unit(u + rng.uniform(0.3, 3, L)[:, None] / math.sqrt(n) * unit(rng.normal(size=(L, 3))))
    else:
        A = unit(rng.normal(size=(L, 3)))
    return dict(p=p, off=off, old=old, A=A.astype(np.float32), N=N.astype(np.float32),
                u=unit(p.astype(np.float64)), n=np.full(L, n))


def batch(rng, lanes):
    """All cells concatenated; returns (cases dict of arrays, labels (s, D, n, kind) per lane)."""
    parts, labels = [], []
    for s in SIZES:
        for D in DISTS:
            for n in NS:
                for kind in KINDS:
                    if kind == "normal" and n != 1.0 or kind != "normal" and n == 1.0:
                        continue
                    parts.append(make_cases(rng, lanes, s, D, n, kind))
                    labels += [(s, D, n, kind)] * lanes
    cases = {k: np.concatenate([c[k] for c in parts]) for k in parts[0]}
    return cases, labels


def evaluate(cases, tol=1e-5):
    """(err_new, err_old, fan_rule_used) per lane."""
    import drjit as dr
    import mitsuba as mi
    from drjit.llvm.ad import Array3f64, Float64
    from mitsuba_hintegral.render import geometry

    def vec(Vec, a):
        return Vec(*np.asarray(a, dtype=np.float64).T)

    out = {}
    for prec, Vec in (("f32", mi.Vector3f), ("f64", Array3f64)):
        Flt = dr.value_t(Vec)
        A, N, n = vec(Vec, cases["A"]), vec(Vec, cases["N"]), Flt(cases["n"])
        c = vec(Vec, cases["p"])
        offs = [vec(Vec, cases["off"][:, k]) for k in range(4)]
        new = geometry.lobe_integral(A, n, offs, tol=tol, clip_normal=N, center=c)
        old = geometry.edge_sum_integral(A, n, [vec(Vec, cases["old"][:, k]) for k in range(4)],
                                         tol=tol, clip_normal=N)
        use, _ = geometry._small_light(dr.normalize(A), n + 1, c, offs, tol, dr.normalize(N))
        out[prec] = (np.array(new, dtype=np.float64), np.array(old, dtype=np.float64), np.array(use))
        if prec == "f64":
            I1 = geometry.lobe_integral(vec(Vec, cases["u"]), 1.0, offs, center=c)
            I1_old = geometry.edge_sum_integral(vec(Vec, cases["u"]), 1.0,
                                                [vec(Vec, cases["old"][:, k]) for k in range(4)])
            out["I1"] = np.array(I1, dtype=np.float64), np.array(I1_old, dtype=np.float64)
    nn = cases["n"]
    e_new = np.abs(out["f32"][0] - out["f64"][0]) / (out["f64"][0] + 2 / (nn + 1) * out["I1"][0])
    with np.errstate(all="ignore"):   # degenerate old inputs (non-finite) count as failures
        e_old = np.abs(out["f32"][1] - out["f64"][1]) / (out["f64"][1] + 2 / (nn + 1) * out["I1"][1])
    return e_new, np.where(np.isfinite(e_old), e_old, np.inf), out["f32"][2]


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
    cases, labels = batch(np.random.default_rng(args.seed), args.lanes)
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
