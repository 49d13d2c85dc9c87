"""The dual form of the arc kernel (``kernel/arc.py``, docs/design.md §2.12) against the
independent positive-term sums of ``helpers/oracles.py``.

The lanes are the ones the dual form is for: intervals from the foot (beta1 = 0) to the horizon
or to just past the cut point lambda_c, and intervals from a small lambda1 (x1 = lambda1
sqrt(n+1) <= 0.5, "split" lanes), with y = sigma sqrt(n+1) from 1e-3 to the form's bound, for
integer n from 2 to 2000. Every lane must meet tol in Float32 and Float64.

That the lanes do take the dual form is checked by perturbing its constant C_m by 1 %: the
lanes that moved by more than 0.5 % are the dual ones (a standard lane does not read C_m), and
they must be most of them. The perturbed values miss tol (the accuracy assertion can fail).
"""
import math

import mitsuba as mi
import numpy as np
import pytest

import mitsuba_hintegral as mh
from mitsuba_hintegral.kernel import arc, arc_rule
from helpers import oracles

HALF_PI = math.pi / 2
F32_HALF_PI = float(np.float32(HALF_PI))
NS = [2, 3, 5, 10, 31, 100, 316, 1000, 2000]


def _lanes(n, tol):
    """(alpha, beta1, beta2, horizon) float64 arrays, float32-representable, for one n."""
    delta = arc_rule.DELTA[arc.level(tol)]
    y = np.geomspace(1e-3, arc_rule.DUAL_Y_MAX[arc.level(tol)], 24)
    sigma = y / math.sqrt(n + 1)
    sigma = sigma[sigma <= 0.9]
    lamc = np.arccos(np.minimum(np.exp(math.log(delta) / (n + 1)) / np.sqrt(1 - sigma ** 2), 1))
    rows = []
    for s, lc in zip(sigma, lamc):
        if lc <= 0:
            continue
        lam2s = [HALF_PI] + [l for l in (1.02 * lc, 1.5 * lc, 3 * lc) if l < HALF_PI - 1e-3]
        lam1s = [0.0] + [x / math.sqrt(n + 1) for x in (0.02, 0.1, 0.3, 0.48)
                         if x / math.sqrt(n + 1) <= 0.45 * lc]
        for l1 in lam1s:
            for l2 in lam2s:
                rows.append((s, l1, l2))
    s, l1, l2 = (np.array(v) for v in zip(*rows))
    alpha = np.arcsin(s).astype(np.float32).astype(np.float64)
    sig = np.sin(alpha)
    beta1 = np.arctan2(np.tan(l1), sig).astype(np.float32).astype(np.float64)
    horizon = l2 >= HALF_PI
    beta2 = np.where(horizon, HALF_PI, np.arctan2(np.tan(np.minimum(l2, 1.5)), sig)
                     .astype(np.float32).astype(np.float64))
    return alpha, beta1, beta2, horizon


def _kernel(T, n, alpha, beta1, beta2, horizon, tol):
    top = F32_HALF_PI if T is mi.Float else HALF_PI
    b2 = np.where(horizon, top, beta2)
    return np.asarray(mh.L(mi.UInt32(np.full(alpha.size, n, np.uint32)), T(alpha), T(beta1), T(b2),
                           method="arc", tol=tol), dtype=np.float64)


@pytest.mark.parametrize("name,tol", [("Float32", 1e-3), ("Float32", 1e-5), ("Float32", 1e-6),
                                      ("Float64", 1e-6), ("Float64", 1e-8)])
def test_dual_lanes_meet_tol(name, tol):
    T = mi.Float if name == "Float32" else mi.Float64
    worst = 0.0
    for n in NS:
        alpha, beta1, beta2, horizon = _lanes(n, tol)
        ref = oracles.L_sum(n, alpha, beta1, beta2, horizon)
        err = oracles.rel_err(_kernel(T, n, alpha, beta1, beta2, horizon, tol), ref)
        assert np.all(np.isfinite(err)), n
        i = int(err.argmax())
        worst = max(worst, err[i])
        assert err[i] <= tol, (f"n={n}: rel. err {err[i]:.3e} at alpha={alpha[i]!r}, "
                               f"beta1={beta1[i]!r}, beta2={beta2[i]!r}, horizon={horizon[i]}")
    print(f"\n{name} tol={tol:g}: max rel. err {worst:.3e}")


@pytest.mark.parametrize("tol", [1e-5, 1e-6])
def test_dual_lanes_take_the_dual_form(monkeypatch, tol):
    lanes = [(n, *_lanes(n, tol)) for n in NS]
    base = [_kernel(mi.Float, *ln, tol) for ln in lanes]
    refs = [oracles.L_sum(*ln) for ln in lanes]
    real = arc.gamma_half_ratio
    monkeypatch.setattr(arc, "gamma_half_ratio", lambda m: real(m) * 1.01)
    moved, total, failing = 0, 0, 0
    for ln, b, ref in zip(lanes, base, refs):
        p = _kernel(mi.Float, *ln, tol)
        shift = np.abs(p / b - 1)
        moved += int(np.sum(shift > 5e-3))
        total += b.size
        failing += int(np.sum(oracles.rel_err(p, ref) > tol))
    print(f"\ntol={tol:g}: {moved} of {total} lanes take the dual form")
    assert moved >= 0.75 * total
    assert failing >= moved           # a wrong constant fails the accuracy assertion
