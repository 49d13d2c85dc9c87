"""Random small and distant lights, and the float32 error measure of docs/design.md §10.

Shared by ``tests/render/test_small_lights.py`` and ``benchmarks/small_light_accuracy.py``. A cell
is (size/distance s, the shading point's distance D from the origin, n, axis kind): a 1 x 0.7
rectangle facing the shading point (tilted up to ~25 deg) at range 10^U(-1, 2), the whole light
>= 1 deg above the clip horizon N; axes ``normal`` (A = N: the diffuse term), ``near`` (within ~3 s
of the light), ``lobe`` (~0.3 ... 3 lobe widths 1/sqrt(n) off it), ``random``. The error is
Float32 against Float64 **on the same float32 inputs**, relative to I + (2/(n+1)) I_1 (I_1: the
n = 1 integral about the light's own direction).
"""
import math

import numpy as np

DISTS = (1.0, 1e2, 1e4)
KINDS = ("normal", "near", "lobe", "random")


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def make_cases(rng, L, s, D, n, kind):
    """float32 inputs of L random lanes in one (s, D, n, axis) cell: a dict with the reference
    point p (relative to the shading point, as the integrator forms it), the corners' offsets
    ``off`` (L, 4, 3), the corners as the integrator formed them before (``old``), the axis A, the
    clip normal N, the light's direction u and n."""
    N = unit(rng.normal(size=(L, 3)))
    e1 = unit(np.cross(N, rng.normal(size=(L, 3))))
    el = np.radians(rng.uniform(1.0, 89.0, L)) + 0.7 * s        # whole light >= 1 deg up
    u = np.cos(el)[:, None] * e1 + np.sin(el)[:, None] * N
    r = 10.0 ** rng.uniform(-1, 2, L)
    nl = unit(-u + 0.4 * unit(rng.normal(size=(L, 3))))         # facing, tilted <= ~24 deg
    f1 = unit(np.cross(nl, rng.normal(size=(L, 3))))
    f2 = np.cross(nl, f1)
    xy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array([0.5, 0.35])
    O = (s * r)[:, None, None] * (xy[None, :, 0:1] * f1[:, None, :] + xy[None, :, 1:2] * f2[:, None, :])
    x = unit(rng.normal(size=(L, 3))) * D
    C = x + u * r[:, None]
    C32, x32 = C.astype(np.float32), x.astype(np.float32)
    Clo32 = (C - C32.astype(np.float64)).astype(np.float32)
    p = ((C32 - x32).astype(np.float32) + Clo32).astype(np.float32)
    old = ((C[:, None, :] + O).astype(np.float32) - x32[:, None, :]).astype(np.float32)
    if kind == "normal":
        A = N
    elif kind == "near":
        A = unit(u + s * rng.uniform(0, 3, L)[:, None] * unit(rng.normal(size=(L, 3))))
    elif kind == "lobe":
        A = unit(u + rng.uniform(0.3, 3, L)[:, None] / math.sqrt(n) * unit(rng.normal(size=(L, 3))))
    else:
        A = unit(rng.normal(size=(L, 3)))
    return dict(p=p, off=O.astype(np.float32), old=old, A=A.astype(np.float32),
                N=N.astype(np.float32), u=unit(p.astype(np.float64)), n=np.full(L, n))


def cells(rng, sizes, ns, lanes):
    """All (s, D, n, axis) cells of ``sizes`` x DISTS x ``ns`` x KINDS (n = 1 with the normal axis
    only), ``lanes`` each: (cases, concatenated; labels (s, D, n, axis) per lane)."""
    parts, labels = [], []
    for s in sizes:
        for D in DISTS:
            for n in ns:
                for kind in KINDS:
                    if (kind == "normal") != (n == 1.0):
                        continue
                    parts.append(make_cases(rng, lanes, s, D, n, kind))
                    labels += [(s, D, n, kind)] * lanes
    return {k: np.concatenate([c[k] for c in parts]) for k in parts[0]}, labels


def _vec(Vec, a):
    return Vec(*np.asarray(a, dtype=np.float64).T)


def errors(cases, tol=1e-5, old=False):
    """|f32 - f64| / (I + 2/(n+1) I_1) per lane (inf where not finite): ``lobe_integral`` on the
    integrator's inputs, or with ``old=True`` the edge sum alone on the corners as the integrator
    formed them before."""
    import drjit as dr
    import mitsuba as mi
    from drjit.llvm.ad import Array3f64
    from mitsuba_hintegral.render import geometry
    out = {}
    for prec, Vec in (("f32", mi.Vector3f), ("f64", Array3f64)):
        Flt = dr.value_t(Vec)
        A, N, n = _vec(Vec, cases["A"]), _vec(Vec, cases["N"]), Flt(cases["n"])
        c = _vec(Vec, cases["p"])
        offs = [_vec(Vec, cases["off"][:, k]) for k in range(4)]
        corners = [_vec(Vec, cases["old"][:, k]) for k in range(4)]
        if old:
            val = geometry.edge_sum_integral(A, n, corners, tol=tol, clip_normal=N)
        else:
            val = geometry.lobe_integral(A, n, offs, tol=tol, clip_normal=N, center=c)
        out[prec] = np.array(val, dtype=np.float64)
        if prec == "f64":   # the scale: I_1 of the light, Float64 (for both forms alike)
            out["I1"] = np.array(geometry.lobe_integral(_vec(Vec, cases["u"]), 1.0, offs, center=c),
                                 dtype=np.float64)
    nn = cases["n"]
    with np.errstate(all="ignore"):
        e = np.abs(out["f32"] - out["f64"]) / (out["f64"] + 2 / (nn + 1) * out["I1"])
    return np.where(np.isfinite(e), e, np.inf)


def fan_rule_used(cases, tol=1e-5):
    """Per lane, whether ``lobe_integral`` takes the fan rule (Float32 inputs)."""
    import drjit as dr
    import mitsuba as mi
    from mitsuba_hintegral.render import geometry
    Vec = mi.Vector3f
    n = mi.Float(cases["n"])
    offs = [_vec(Vec, cases["off"][:, k]) for k in range(4)]
    use, _ = geometry._small_light(geometry._Lobe(dr.normalize(_vec(Vec, cases["A"])), dr.normalize(_vec(Vec, cases["N"])), n + 1),
                                   _vec(Vec, cases["p"]), offs, tol)
    return np.array(use)
