"""Partial derivatives of the H-integral (``mitsuba_hintegral.kernel.grad``), forward and reverse mode.

* ``L``'s partials in n, alpha, beta1, beta2 against the mpmath reference
  ``tests/data/grad_reference.npz`` (``scripts/make_grad_reference.py``): relative error
  <= 1e-6 in Float64 at tol = 1e-8, <= 10 tol in Float32. In Float32 the error is relative with an
  absolute floor of 10 tol * L (a partial below it moves L by less than the kernel's own error
  per unit change of the input): the float32 inputs alone (cos of a float32 angle near pi/2 is
  good to ~1e-8 absolute) limit partials of size ~1e-27.
* ``L_arc``'s partials in n, sigma, lambda1, lambda2 against the same file's ``arc_*`` rows
  (mp.diff of the arc-length quadrature, integer and non-integer n), same bounds (with an
  absolute floor of 1e-25 in Float64: mp.diff of an O(1) function at 34 digits).
* a negative control: each partial perturbed by 1e-5 (relative) makes the Float64 check fail.
* ``lobe_integral`` gradients (vertices, axis, clip normal, n) against central differences.
* a fuzz of the closed domain (alpha = 0, pi/2, beta1 = beta2, sigma = 0, 1, degenerate
  polygons): every gradient finite, both modes, both precisions.
* a backward pass prints no Dr.Jit warnings (run in a subprocess, stderr read back).
"""
import math
import os
import pathlib
import subprocess
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitsuba_hintegral as mh
from mitsuba_hintegral.kernel import grad as kgrad

from helpers import paths

HALF_PI = math.pi / 2
F32_HALF_PI = float(np.float32(HALF_PI))
DATA = pathlib.Path(paths.DATA) / "grad_reference.npz"
TYPES = {"Float32": (lambda: mi.Float, np.float32), "Float64": (lambda: mi.Float64, np.float64)}
L_KEYS = ("dn", "dalpha", "dbeta1", "dbeta2")
ARC_KEYS = ("arc_dn", "arc_dsigma", "arc_dlambda1", "arc_dlambda2")


@pytest.fixture(scope="module")
def ref():
    if not DATA.exists():
        pytest.fail(f"{DATA} missing: run scripts/make_grad_reference.py")
    with np.load(DATA) as z:
        return {k: z[k] for k in z.files}


def _arr(name, x):
    T, dt = TYPES[name][0](), TYPES[name][1]
    return T(np.ascontiguousarray(np.asarray(x, dtype=np.float64).astype(dt)))


def _grads(fn, inputs, mode):
    """Partials of the lane-wise ``fn(*inputs)`` in each input, by reverse or forward mode."""
    if mode == "reverse":
        xs = [type(x)(x) for x in inputs]
        for x in xs:
            dr.enable_grad(x)
        dr.backward(fn(*xs))
        return [np.asarray(dr.grad(x), dtype=np.float64) for x in xs]
    out = []
    for i in range(len(inputs)):
        xs = [type(x)(x) for x in inputs]
        for x in xs:
            dr.enable_grad(x)
        y = fn(*xs)
        dr.forward(xs[i])
        out.append(np.asarray(dr.grad(y), dtype=np.float64))
    return out


def _err(g, r, floor):
    """|g - r| / max(|r|, floor) (floor: an array or a number)."""
    return np.abs(g - r) / np.maximum(np.abs(r), np.maximum(floor, 1e-300))


def _L_inputs(ref, name):
    b2 = np.where(ref["horizon"], F32_HALF_PI if name == "Float32" else HALF_PI, ref["beta2"])
    return [_arr(name, ref["n"]), _arr(name, ref["alpha"]), _arr(name, ref["beta1"]), _arr(name, b2)]


def _arc_inputs(ref, name):
    l2 = np.where(ref["arc_lambda2"] == HALF_PI, F32_HALF_PI if name == "Float32" else HALF_PI,
                  ref["arc_lambda2"])
    return [_arr(name, ref["arc_n"]), _arr(name, ref["arc_sigma"]), _arr(name, ref["arc_lambda1"]),
            _arr(name, l2)]


def _floor(name, tol, L64):
    return 1e-30 if name == "Float64" else 10 * tol * L64


def check_L_partials(ref, name, tol, mode):
    """Worst error per partial of ``L`` over the reference rows (see the module docstring)."""
    xs = _L_inputs(ref, name)
    g = _grads(lambda *a: mh.L(*a, tol=tol), xs, mode)
    L64 = np.asarray(mh.L(*_L_inputs(ref, "Float64"), tol=1e-8), dtype=np.float64)
    worst = {}
    for k, gi in zip(L_KEYS, g):
        assert np.all(np.isfinite(gi)), k
        e = _err(gi, ref[k], _floor(name, tol, L64))
        i = int(e.argmax())
        worst[k] = (float(e[i]), f"n={ref['n'][i]:g} alpha={ref['alpha'][i]!r} beta1={ref['beta1'][i]!r} "
                                 f"beta2={ref['beta2'][i]!r} ref={ref[k][i]!r} got={gi[i]!r}")
    return worst


def check_arc_partials(ref, name, tol, mode):
    xs = _arc_inputs(ref, name)
    g = _grads(lambda *a: mh.L_arc(*a, tol=tol), xs, mode)
    L64 = np.asarray(mh.L_arc(*_arc_inputs(ref, "Float64"), tol=1e-8), dtype=np.float64)
    worst = {}
    for k, gi in zip(ARC_KEYS, g):
        assert np.all(np.isfinite(gi)), k
        ok = np.isfinite(ref[k])   # d/dsigma is not stored at sigma = 1 (one-sided there)
        # the arc rows are mp.diff of a quadrature at 34 digits: absolute accuracy ~1e-30
        e = _err(gi[ok], ref[k][ok], _floor(name, tol, L64[ok]) if name == "Float32" else 1e-25)
        i = int(e.argmax())
        worst[k] = (float(e[i]), f"n={ref['arc_n'][ok][i]:g} sigma={ref['arc_sigma'][ok][i]!r} "
                                 f"l1={ref['arc_lambda1'][ok][i]!r} l2={ref['arc_lambda2'][ok][i]!r} "
                                 f"ref={ref[k][ok][i]!r} got={gi[ok][i]!r}")
    return worst


CASES = [("Float64", 1e-8, 1e-6), ("Float64", 1e-7, 1e-6), ("Float64", 1e-6, 1e-5), ("Float64", 1e-5, 1e-4),
         ("Float32", 1e-5, 1e-4), ("Float32", 1e-3, 1e-2)]


def test_reference_covers_the_domain(ref):
    assert len(ref["n"]) >= 1000 and {1, 10000} <= set(ref["n"].astype(int).tolist())
    assert ref["alpha"].min() <= 1.01e-4 and ref["alpha"].max() >= HALF_PI - 1.01e-4
    assert ref["horizon"].any() and np.any(ref["beta2"] - ref["beta1"] < 2e-6)
    assert np.any(ref["arc_n"] != np.floor(ref["arc_n"]))          # non-integer n
    assert np.all(ref["dn"] >= 0) and np.all(ref["dalpha"] >= 0)


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("name,tol,bound", CASES)
def test_L_partials_vs_mpmath(ref, name, tol, bound, mode):
    worst = check_L_partials(ref, name, tol, mode)
    print(f"\n{name} tol={tol:g} {mode}: " + ", ".join(f"{k} {v[0]:.1e}" for k, v in worst.items()))
    for k, (e, where) in worst.items():
        assert e <= bound, f"{k}: error {e:.3e} at {where}"


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("name,tol,bound", CASES)
def test_L_arc_partials_vs_mpmath(ref, name, tol, bound, mode):
    worst = check_arc_partials(ref, name, tol, mode)
    print(f"\n{name} tol={tol:g} {mode}: " + ", ".join(f"{k} {v[0]:.1e}" for k, v in worst.items()))
    for k, (e, where) in worst.items():
        assert e <= bound, f"{k}: error {e:.3e} at {where}"


@pytest.mark.parametrize("which", range(4))
def test_negative_control_wrong_partial_is_caught(ref, monkeypatch, which):
    """One partial off by 1e-5 relative: the Float64 check (bound 1e-6) must report it."""
    true_fn = kgrad.beta_partials

    def wrong(*args):
        p = list(true_fn(*args))
        p[which] = p[which] * (1 + 1e-5)
        return tuple(p)

    monkeypatch.setattr(kgrad, "beta_partials", wrong)
    worst = check_L_partials(ref, "Float64", 1e-8, "reverse")
    assert worst[L_KEYS[which]][0] > 1e-6
    monkeypatch.setattr(kgrad, "beta_partials", true_fn)
    assert check_L_partials(ref, "Float64", 1e-8, "reverse")[L_KEYS[which]][0] <= 1e-6


def test_no_grad_inputs_skip_the_partials():
    """Without gradients the kernel is the plain adaptive kernel (bit-identical values)."""
    a = mh.L(20, mi.Float64(0.3), mi.Float64(0.1), mi.Float64(1.2), tol=1e-8)
    x = mi.Float64(0.3)
    dr.enable_grad(x)
    b = mh.L(20, x, mi.Float64(0.1), mi.Float64(1.2), tol=1e-8)
    assert dr.grad_enabled(b) and not dr.grad_enabled(a)
    assert float(a[0]) == float(dr.detach(b)[0])


# ---------------------------------------------------------------------------------------------
# lobe_integral against central differences
# ---------------------------------------------------------------------------------------------

V64, F64 = mi.Vector3d, mi.Float64
# (polygon, axis, clip normal or None, n): values from 1e-5 to 0.2
LOBE_CASES = [
    ([(-0.5, -0.3, 1.0), (0.6, -0.4, 1.2), (0.5, 0.7, 0.9), (-0.4, 0.5, 1.1)], (0.1, 0.2, 1.0), None, 25.0),
    ([(0.2, -0.6, 0.3), (1.4, -0.1, 0.2), (1.1, 0.9, -0.4), (0.1, 0.4, -0.1)], (0.8, 0.1, 0.3),
     (0.1, 0.0, 1.0), 25.0),                                     # crosses the clip horizon
    ([(0.2, -0.6, 0.3), (1.4, -0.1, 0.2), (1.1, 0.9, -0.4), (0.1, 0.4, -0.1)], (0.3, -0.2, 0.9),
     (0.0, 0.1, 1.0), 3.5),                                      # non-integer n, far off axis
]


def _lobe(x, K, clip, tol=1e-8):
    n, ax = x[0], V64(x[1], x[2], x[3])
    vs = [V64(x[4 + 3 * i], x[5 + 3 * i], x[6 + 3 * i]) for i in range(K)]
    cn = V64(x[-3], x[-2], x[-1]) if clip else None
    return mh.lobe_integral(ax, n, vs, tol=tol, clip_normal=cn)


def _opaque(x0):
    return [dr.opaque(F64, v) for v in x0]   # literals would recompile the kernel per value


def _lanes(rows):
    """Input j of every row as one Float64 array (a row per lane): many evaluations of the same
    function in one kernel, compiled once (a loop of scalar calls would trace one per call)."""
    rows = np.asarray(rows, dtype=np.float64)
    return [F64(np.ascontiguousarray(rows[:, j])) for j in range(rows.shape[1])]


@pytest.mark.parametrize("case", range(len(LOBE_CASES)))
def test_lobe_integral_gradient_vs_central_differences(case):
    """Reverse mode (all partials of one lane), forward mode (one partial per lane: lane k's
    tangent is the unit vector of input fwd_idx[k]) and central differences at two step sizes
    (one lane per input, step and sign), each one evaluation of the lobe integral."""
    P, A, C, n = LOBE_CASES[case]
    clip = C is not None
    x0 = [n, *A, *(c for v in P for c in v)] + (list(C) if clip else [])
    K, D = len(P), len(x0)
    xs = _opaque(x0)
    for x in xs:
        dr.enable_grad(x)
    y = _lobe(xs, K, clip)
    value = float(dr.detach(y)[0])
    dr.backward(y)
    g_rev = np.array([dr.grad(x)[0] for x in xs])
    fwd_idx = [0, 1, 3, 4, 8, D - 1]   # n, the axis, two vertex coordinates, the last input
    xs = _lanes([x0] * len(fwd_idx))
    for j, x in enumerate(xs):
        dr.enable_grad(x)
        dr.set_grad(x, F64([1.0 if i == j else 0.0 for i in fwd_idx]))
    y = _lobe(xs, K, clip)
    dr.forward_to(y)
    g_fwd = np.array(dr.grad(y))
    steps = (1e-5, 2e-5)   # two step sizes: the difference quotient must have converged
    rows = []
    for h in steps:
        for i in range(D):
            for sign in (1, -1):
                r = list(x0)
                r[i] += sign * h
                rows.append(r)
    v = np.array(_lobe(_lanes(rows), K, clip)).reshape(len(steps), D, 2)
    fd = (v[:, :, 0] - v[:, :, 1]) / (2 * np.array(steps)[:, None])
    scale = np.abs(fd[0]).max()
    assert value > 1e-6 and scale > 1e-6
    assert np.abs(fd[0] - fd[1]).max() <= 1e-6 * scale
    assert np.abs(g_rev - fd[0]).max() <= 1e-6 * scale, (g_rev, fd[0])
    assert np.abs(g_fwd - fd[0][fwd_idx]).max() <= 1e-6 * scale, (g_fwd, fd[0][fwd_idx])


# ---------------------------------------------------------------------------------------------
# Fuzz: no NaN / Inf gradient anywhere in the closed domain
# ---------------------------------------------------------------------------------------------

def _domain_L(name):
    a = [0.0, 1e-30, 1e-8, 1e-3, 0.3, 1.0, HALF_PI - 1e-7, HALF_PI, F32_HALF_PI if name == "Float32" else HALF_PI]
    b = [0.0, 1e-7, 0.5, 1.3, HALF_PI - 1e-6, HALF_PI]
    n = [1.0, 1.0001, 1.5, 2.0, 7.0, 300.0, 1e4, 1e6]
    rows = [(ni, ai, b1, b2) for ni in n for ai in a for b1 in b for b2 in b if b1 <= b2]
    rng = np.random.default_rng(3)
    for _ in range(4000):
        b1, b2 = np.sort(rng.uniform(0, HALF_PI, 2))
        rows.append((1 + 10 ** rng.uniform(-3, 5), rng.uniform(0, HALF_PI), b1, b1 if rng.random() < 0.2 else b2))
    R = np.array(rows, dtype=np.float64)
    R[:, 1:] = np.minimum(R[:, 1:], F32_HALF_PI if name == "Float32" else HALF_PI)
    return [_arr(name, R[:, j]) for j in range(4)]


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("name", ["Float32", "Float64"])
def test_fuzz_L_and_L_arc_gradients_finite(name, mode):
    xs = _domain_L(name)
    for g in _grads(lambda *a: mh.L(*a, tol=1e-5), xs, mode):
        assert np.all(np.isfinite(g))
    s = [0.0, 1e-30, 1e-6, 0.2, 0.9, 1 - 1e-7, 1.0]
    lam = [0.0, 1e-7, 0.4, 1.5, HALF_PI]
    n = [1.0, 1.3, 2.0, 50.0, 1e5]
    R = np.array([(ni, si, l1, l2) for ni in n for si in s for l1 in lam for l2 in lam if l1 <= l2])
    xs = [_arr(name, R[:, j]) for j in range(4)]
    for g in _grads(lambda *a: mh.L_arc(*a, tol=1e-5), xs, mode):
        assert np.all(np.isfinite(g))


def test_fuzz_lobe_integral_gradients_finite():
    """Degenerate configurations: the axis in an edge's plane (sigma = 0), the axis along an
    edge's normal (an edge on the axis' horizon), a vertex on the axis, a zero-length edge, a
    vertex on the clip horizon, the clip normal along the axis. The cases of one shape (number
    of corners, clipped or not) and every n are lanes of one evaluation per mode."""
    V = mi.Vector3f
    cases = [
        ((0, 0, 1), [(0, 0, 1), (1, 0, 1), (1, 1, 1)], None),            # vertex on the axis
        ((1, 0, 0), [(0, -1, 1), (0, 1, 1), (0.5, 0, 2)], None),          # axis in an edge plane
        ((0, 0, 1), [(1, 0, 0), (0, 1, 0), (0.5, 0.5, 1)], None),        # edge on the horizon
        ((0, 0.2, 1), [(0.2, 0, 1), (0.2, 0, 1), (0.5, 0.6, 1), (0, 0.7, 1)], None),  # a == b
        ((0.3, 0, 1), [(-1, -1, 0), (1, -1, 0), (1, 1, 1), (-1, 1, 1)], (0, 0, 1)),  # on N's horizon
        ((0, 0, 1), [(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)], (0, 0, 1)),    # N = axis
        ((0, 0, 1), [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1)], (0, 0, 1)),  # below
    ]
    shapes = {}
    for A, P, C in cases:
        shapes.setdefault((len(P), C is not None), []).append((A, P, C))
    assert len(shapes) == 3 and sum(map(len, shapes.values())) == len(cases)
    # every value opaque (not a literal: no constant folding, one kernel per shape)
    col = lambda rows, j: mi.Float(np.ascontiguousarray(np.array([r[j] for r in rows], np.float32)))
    vec = lambda rows: V(col(rows, 0), col(rows, 1), col(rows, 2))
    one = lambda v: V(*(dr.opaque(mi.Float, c) for c in v))
    for (K, clipped), group in shapes.items():
        lanes = [(n, A, P, C) for n in (1.0, 20.0, 1e4) for A, P, C in group]
        # forward mode: the shape's cases and every n as lanes of one evaluation
        ax = vec([A for _, A, _, _ in lanes])
        vs = [vec([P[k] for _, _, P, _ in lanes]) for k in range(K)]
        nn = mi.Float(np.array([n for n, _, _, _ in lanes], np.float32))
        params = [ax, nn, *vs]
        for p in params:
            dr.enable_grad(p)
            dr.set_grad(p, 1.0)
        y = mh.lobe_integral(ax, nn, vs, tol=1e-5,
                             clip_normal=vec([C for _, _, _, C in lanes]) if clipped else None)
        assert np.all(np.isfinite(np.asarray(dr.detach(y)))), (K, clipped)
        dr.forward_to(y)
        assert np.all(np.isfinite(np.asarray(dr.grad(y)))), (K, clipped, lanes)
        # reverse mode one lane at a time (lobe_integral's reverse pass is limited to one lane:
        # with more, Dr.Jit 1.5 refuses to evaluate a symbolic variable in its loops' replay)
        for n, A, P, C in lanes:
            ax, vs, nn = one(A), [one(v) for v in P], dr.opaque(mi.Float, n)
            params = [ax, nn, *vs]
            for p in params:
                dr.enable_grad(p)
            y = mh.lobe_integral(ax, nn, vs, tol=1e-5, clip_normal=None if C is None else one(C))
            assert np.all(np.isfinite(np.asarray(dr.detach(y)))), (A, P, C, n)
            dr.backward(y)
            for p in params:
                assert np.all(np.isfinite(np.asarray(dr.grad(p)))), (A, P, C, n)


# A light wholly below the lobe's horizon (a glossy sphere's grazing point under a ceiling light,
# the geometry of the former image-gradient defect, docs/design.md §9.4): the integral is 0 (to
# rounding) whatever the light's position, so its derivative is 0; edges with lambda > pi/2 hand
# the kernel empty pieces starting beyond the horizon.
_BELOW_X = np.array([0.0541243, -0.364441, 0.390069])
_BELOW = dict(axis=(-0.136235, 0.428062, -0.893422), clip=(-0.988216, 0.101598, 0.114483),
              corners=[np.array(v) - _BELOW_X for v in
                       ([-0.2, 0.8, 2.2], [0.6, 0.8, 2.2], [0.6, 1.6, 2.2], [-0.2, 1.6, 2.2])])


def _below_horizon_gradient():
    """(AD, central difference) of the lobe integral for the light moved along (0.3, -0.2, 0.4)."""
    def f(t, grad=False):
        th = F64(t)
        if grad:
            dr.enable_grad(th)
        vs = [V64(*map(float, c)) + V64(0.3, -0.2, 0.4) * th for c in _BELOW["corners"]]
        y = mh.lobe_integral(V64(*_BELOW["axis"]), 20.0, vs, tol=1e-8, clip_normal=V64(*_BELOW["clip"]))
        if grad:
            dr.backward(y)
            return float(dr.grad(th)[0])
        return float(y[0])
    h = 1e-5
    return f(0.0, True), (f(h) - f(-h)) / (2 * h)


def test_lobe_integral_gradient_light_below_the_axis_horizon():
    ad, fd = _below_horizon_gradient()
    assert abs(fd) < 1e-9 and abs(ad - fd) < 1e-9, (ad, fd)


def test_negative_control_empty_piece_pinned_to_the_horizon(monkeypatch):
    """The former defect put back: an empty piece's end pinned to pi/2 gives it a derivative."""
    true_fn = kgrad.arc_partials

    def pinned(n1, sigma, k, lam1, dlam, horizon, *rest):
        return true_fn(n1, sigma, k, lam1, dlam, horizon | (lam1 + dlam >= math.pi / 2), *rest)

    monkeypatch.setattr(kgrad, "arc_partials", pinned)
    ad, fd = _below_horizon_gradient()
    assert abs(ad - fd) > 1e-4, (ad, fd)


# ---------------------------------------------------------------------------------------------
# No warnings, no max_iterations error
# ---------------------------------------------------------------------------------------------

_SCRIPT = r"""
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
dr.set_log_level(dr.LogLevel.Warn)
import mitsuba_hintegral as mh
x = [mi.Float64(v) for v in ([1.0, 20.0, 1e4], [0.3, 0.1, 1.2], [0.0, 0.4, 1.0], [1.5707963267948966, 1.0, 1.2])]
for v in x:
    dr.enable_grad(v)
dr.backward(mh.L(*x, tol=1e-8))
V = mi.Vector3f
ax, n = V(0.1, 0.2, 1.0), mi.Float(30.0)
vs = [V(-0.5, -0.3, 1.0), V(0.6, -0.4, 1.2), V(0.5, 0.7, 0.9)]
for p in [ax, n, *vs]:
    dr.enable_grad(p)
dr.backward(mh.lobe_integral(ax, n, vs, clip_normal=V(0.2, 0.0, 1.0)))
print("grads", dr.grad(x[1]), dr.grad(n))
"""


def test_backward_prints_no_warnings():
    env = dict(os.environ)
    env["PYTHONPATH"] = paths.ROOT + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "grads" in r.stdout
    assert "max_iterations" not in r.stderr
    assert "forcing conditional" not in r.stderr
    assert "warn" not in r.stderr.lower(), r.stderr[:2000]
