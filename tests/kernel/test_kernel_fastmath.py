"""The Float32 polynomial functions of the arc kernel's node loop (``kernel/_jit.py``,
docs/design.md §2.10) against numpy in float64, on their whole domains, and ``arc.S_fast``
against the general ``arc.S`` and a float64 numpy value.

Bounds: a few float32 ulp (u = 6e-8) of the result; the general functions they replace are
measured on the same points, and the new ones must be no worse than 1.5x those (plus 2 ulp).
Negative control: ``sin_arc`` outside [-pi/2, pi/2] (where it is documented to be wrong) fails
the bound, so the test can see a wrong polynomial.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.kernel import _jit
from mitsuba_hintegral.kernel.arc import S, S_fast

U = 2.0 ** -24


def _rel(y, ref):
    y = np.asarray(y, dtype=np.float64)
    return np.max(np.abs(y / ref - 1))


def _f32(x):
    return np.ascontiguousarray(x, dtype=np.float32)


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(11)


def test_log1p_fast(rng):
    mag = np.exp(rng.uniform(math.log(1e-12), 0, 400_000))
    x = _f32(np.concatenate([-mag, mag, [-1 + 2 ** -24, -0.5, -0.25, 2 ** -24, -2 ** -25, 1.0]]))
    x = x[x != 0]
    ref = np.log1p(x.astype(np.float64))
    X = mi.Float(x)
    new, old = _rel(_jit.log1p_fast(X), ref), _rel(_jit.log1p(X), ref)
    assert new <= max(1.5 * old, 4 * U), (new, old)


def test_expm1_fast(rng):
    mag = np.exp(rng.uniform(math.log(1e-12), math.log(30), 400_000))
    x = _f32(np.concatenate([-mag, mag[mag < 80], [-0.34657, 0.34657, -0.5, 0.5, -1e-30]]))
    ref = np.expm1(x.astype(np.float64))
    X = mi.Float(x)
    new, old = _rel(_jit.expm1_fast(X), ref), _rel(_jit.expm1(X), ref)
    assert new <= max(1.5 * old, 4 * U), (new, old)
    # clamped below: exp(-30) - 1 = -1 in float32, and so for any more negative argument
    assert np.all(np.asarray(_jit.expm1_fast(mi.Float([-30.0, -1e3, -np.inf]))) == -1)


def test_sin_arc(rng):
    x = _f32(np.concatenate([rng.uniform(0, math.pi / 2, 400_000),
                             np.exp(rng.uniform(math.log(1e-30), 0, 100_000)),
                             [float(np.float32(math.pi / 2)), 2e-38]]))
    ref = np.sin(x.astype(np.float64))
    X = mi.Float(x)
    new, old = _rel(_jit.sin_arc(X), ref), _rel(dr.sin(X), ref)
    assert new <= max(1.5 * old, 4 * U), (new, old)
    assert _rel(_jit.sin_arc(-X), -ref) == new          # odd
    # negative control: outside the documented range the polynomial is wrong, and the bound sees it
    out = _f32(rng.uniform(2.5, 3.0, 1000))
    assert _rel(_jit.sin_arc(mi.Float(out)), np.sin(out.astype(np.float64))) > 100 * U


def test_float64_unchanged(rng):
    """Float64 arrays go to the general functions (bit for bit)."""
    x = rng.uniform(-1, 1, 1000)
    X = mi.Float64(x)
    assert np.array_equal(np.asarray(_jit.log1p_fast(X)), np.asarray(_jit.log1p(X)))
    assert np.array_equal(np.asarray(_jit.expm1_fast(X)), np.asarray(_jit.expm1(X)))
    assert np.array_equal(np.asarray(_jit.sin_arc(X)), np.asarray(dr.sin(X)))


def test_S_fast(rng):
    N = 300_000
    D = _f32(np.concatenate([np.exp(rng.uniform(math.log(1e-35), 0, N)), [0.0, 1.0, 1e-30, 2e-30]]))
    m = _f32(np.concatenate([rng.choice([1.0, 1.5, 2.0, 3.5, 10.0, 100.5, 1e3, 1e4, 5e5], N),
                             [3.0, 3.0, 3.0, 3.0]]))
    d64, m64 = D.astype(np.float64), m.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = np.where(d64 > 1e-30, -np.expm1(m64 * np.log1p(-d64)) / np.where(d64 > 0, d64, 1), m64)
    M, DD = mi.Float(m), mi.Float(D)
    new, old = _rel(S_fast(M, DD), ref), _rel(S(M, DD), ref)
    # m log1p(-D) amplifies the relative error of log1p by |m log1p(-D)|, for both versions alike
    assert new <= max(1.5 * old, 8 * U), (new, old)


def test_atan2_q1(rng):
    """First quadrant, ratios y/x over 1e-12 ... 1e12, both arguments from 1e-30 to 1e30."""
    N = 400_000
    y = _f32(np.exp(rng.uniform(math.log(1e-30), math.log(1e30), N)))
    x = _f32(np.clip(y * np.exp(rng.uniform(math.log(1e-12), math.log(1e12), N)), 1e-30, 1e30))
    y = np.concatenate([y, [0.0, 1.0, 1.0, 0.0, 3.0]]).astype(np.float32)
    x = np.concatenate([x, [1.0, 0.0, 1.0, 0.0, 3.0]]).astype(np.float32)
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    Y, X = mi.Float(y), mi.Float(x)
    got = np.asarray(_jit.atan2_q1(Y, X), dtype=np.float64)
    ok = ref > 0
    new = np.max(np.abs(got[ok] / ref[ok] - 1))
    old = _rel(np.asarray(dr.atan2(Y, X))[ok], ref[ok])
    print(f"\natan2_q1 {new:.2e}, dr.atan2 {old:.2e}")
    assert new <= 4 * U and new < old, (new, old)           # 8e-7 for Dr.Jit's float32 atan2
    assert np.all(got[~ok] == 0)                               # atan2(0, x) = atan2(0, 0) = 0
    assert got[-4] == np.float32(math.pi / 2)



def test_exp_fast(rng):
    """exp_fast on x <= 0 (the R-form's integrand, render/small_light.rest): relative error a few
    ulp wherever exp(x) is a normal float32, 0 below -87."""
    x = _f32(np.concatenate([-np.exp(rng.uniform(math.log(1e-12), math.log(87), 400_000)),
                             [0.0, -0.34657, -0.5, -86.99]]))
    ref = np.exp(x.astype(np.float64))
    X = mi.Float(x)
    new, old = _rel(_jit.exp_fast(X), ref), _rel(dr.exp(X), ref)
    assert new <= max(1.5 * old, 4 * U), (new, old)
    assert np.all(np.asarray(_jit.exp_fast(mi.Float([-87.5, -1e3, -np.inf]))) == 0)
    # Float64: dr.exp itself
    X64 = mi.Float64(x.astype(np.float64))
    assert np.array_equal(np.asarray(_jit.exp_fast(X64)), np.asarray(dr.exp(X64)))


def test_atan2_hp(rng):
    """The upper half-plane (y >= 0, x of either sign): kernel/arc.atan2's float32 function."""
    y = _f32(np.exp(rng.uniform(math.log(1e-30), math.log(1e3), 400_000)))
    x = _f32(np.exp(rng.uniform(math.log(1e-30), math.log(1e3), 400_000))
             * rng.choice([-1.0, 1.0], 400_000))
    y = np.concatenate([y, _f32([0.0, 0.0, 1.0, 1.0, 1e-30])])
    x = np.concatenate([x, _f32([0.0, -0.0, -1e-30, 1e-30, -1.0])])
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    got = np.asarray(_jit.atan2_hp(mi.Float(y), mi.Float(x)), dtype=np.float64)
    ok = y > 0
    new = _rel(got[ok], ref[ok])
    old = _rel(np.asarray(dr.atan2(mi.Float(y), mi.Float(x)))[ok], ref[ok])
    assert new <= 4 * U and new < old, (new, old)
    assert np.all(got[~ok] == 0)                      # atan2(0, x >= 0) = 0, also for x = -0
    # differentiable: d/dy atan2(y, x) = x / (x^2 + y^2), within a few 1e-7 of it (arguments
    # of moderate size: the derivative of the extreme ones overflows float32)
    yy = _f32(np.exp(rng.uniform(math.log(1e-3), math.log(1e3), 4000)))
    xx = _f32(np.exp(rng.uniform(math.log(1e-3), math.log(1e3), 4000)) * rng.choice([-1.0, 1.0], 4000))
    Y, X = mi.Float(yy), mi.Float(xx)
    dr.enable_grad(Y)
    dr.backward(_jit.atan2_hp(Y, X))
    d = np.asarray(dr.grad(Y), dtype=np.float64)
    yy, xx = yy.astype(np.float64), xx.astype(np.float64)
    np.testing.assert_allclose(d, xx / (xx * xx + yy * yy), rtol=2e-6)


def test_sincos_arc(rng):
    """sin and cos on [-pi/2, pi/2] (kernel/arc.arc_core's lambda1, lambda2): cos keeps its
    relative accuracy up to pi/2, where it vanishes."""
    x = _f32(np.concatenate([rng.uniform(-math.pi / 2, math.pi / 2, 400_000),
                             math.pi / 2 - np.exp(rng.uniform(math.log(1e-7), 0, 100_000)),
                             [0.0, 1e-30, -1e-30, math.pi / 4]]))
    x = x[np.abs(x) <= np.float32(math.pi / 2)]
    s, c = (np.asarray(v, dtype=np.float64) for v in _jit.sincos_arc(mi.Float(x)))
    xd = x.astype(np.float64)
    ok = x != 0
    assert _rel(s[ok], np.sin(xd[ok])) <= 4 * U
    c_ref = np.cos(xd)
    new = _rel(c, c_ref)
    old = _rel(np.asarray(dr.cos(mi.Float(x)), dtype=np.float64), c_ref)
    assert new <= max(1.5 * old, 4 * U), (new, old)


def test_gamma_half_ratio():
    """Gamma(m + 1/2) / Gamma(m), the dual form's constant (docs/design.md §2.12), against mpmath
    on m in [1, 1e6] (integer and half-integer m as the kernel makes them, and others), across the
    shift boundaries (4 in Float32, 8 in Float64): a few ulp in Float32, 1e-12 in Float64.
    Negative control: the series without its x^-3 term misses the Float32 bound near the shift."""
    import mpmath
    mpmath.mp.dps = 30
    m = np.unique(np.concatenate([np.arange(1, 24, 0.5), np.geomspace(1, 1e6, 300),
                                  [3.999, 4.0, 4.001, 7.999, 8.0, 8.001, 1.0 + 2 ** -20]]))
    m = m.astype(np.float32).astype(np.float64)
    ref = np.array([float(mpmath.gamma(mpmath.mpf(v) + 0.5) / mpmath.gamma(mpmath.mpf(v))) for v in m])
    assert _rel(_jit.gamma_half_ratio(mi.Float64(m)), ref) <= 1e-12
    assert _rel(_jit.gamma_half_ratio(mi.Float(_f32(m))), ref) <= 6 * U
    full = _jit._GAMMA_HALF_C
    try:
        _jit._GAMMA_HALF_C = tuple(c for c in full if c[0] != 3)
        assert _rel(_jit.gamma_half_ratio(mi.Float(_f32(m))), ref) > 6 * U
    finally:
        _jit._GAMMA_HALF_C = full


@pytest.mark.parametrize("word", [True, False])
def test_node_weight_reads_the_table(word, monkeypatch):
    """``gauss.node_weight`` (the node loop's read: one 64-bit gather in Float32, the 2-vector
    packet gather with ``WORD_GATHER = False`` and in Float64) returns every entry's node and
    weight, in that order, equal to numpy's ``leggauss`` values rounded to the float type, at
    indices in a scrambled order (so a read of the wrong half or of a neighbour fails)."""
    from mitsuba_hintegral.kernel import gauss
    monkeypatch.setattr(gauss, "WORD_GATHER", word)
    t, w = gauss._flat()
    idx = np.random.default_rng(5).permutation(len(t)).astype(np.uint32)
    for T, dt in ((mi.Float, np.float32), (mi.Float64, np.float64)):
        tn, wn = gauss.node_weight(T, dr.uint32_array_t(T)(idx))
        np.testing.assert_array_equal(np.array(tn), t[idx].astype(dt))
        np.testing.assert_array_equal(np.array(wn), w[idx].astype(dt))
    # the tables hold what leggauss gives: order 3, general and symmetric layouts
    x, ww = np.polynomial.legendre.leggauss(3)
    np.testing.assert_allclose(t[gauss.offset(3, False) + np.arange(3)], (x + 1) / 2, rtol=1e-15)
    np.testing.assert_allclose(w[gauss.offset(3, False) + np.arange(3)], ww / 2, rtol=1e-15)
    x6, w6 = np.polynomial.legendre.leggauss(6)
    np.testing.assert_allclose(t[gauss.offset(3, True) + np.arange(3)], x6[x6 > 0], rtol=1e-15)
    np.testing.assert_allclose(w[gauss.offset(3, True) + np.arange(3)], w6[x6 > 0], rtol=1e-15)
