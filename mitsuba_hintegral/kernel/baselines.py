"""Fixed-order quadratures in phi: the paper's G formula and Tanaka's C method (baselines).

Both integrate eq. (1) of Tsumagari's note directly in the paper's variable phi,

    L = int_{beta1}^{beta2} (1 - f(n, alpha; phi)) dphi,
    f(n, alpha; phi) = (cos^2 phi / (tan^2 alpha + cos^2 phi))^((n+1)/2)              (eq. 3)
                     = (1 - q)^m,   q = sin^2 alpha / (sin^2 alpha + cos^2 alpha cos^2 phi),

with m = (n+1)/2. The integrand is evaluated as 1 - f = -expm1(m log1p(-q)) (``one_minus_f``), so
the sum has only positive terms: the textbook form (beta2 - beta1) - sum w f cancels
catastrophically in float32 when L << beta2 - beta1 (docs/design.md §3 gives the measured relative error
of 1.8). Neither method is adaptive: both lose accuracy for small alpha near the horizon, where f has
a spike of width ~ alpha sqrt(n) at phi = pi/2 (the poles pi/2 +- i asinh(tan alpha) of section 2
of the note approach the real axis).

* :func:`L_gauss_phi` -- M-point Gauss-Legendre on [beta1, beta2] (the note's "G formula",
  section 2; eq. (4): cost ~ M evaluations of f).
* :func:`L_chebyshev` -- the "C method" of Tanaka and Takahashi that the note compares against
  (section 2, eq. (5): T_C ~ 2.2 T_G): interpolate the integrand by a Chebyshev series at the M
  Chebyshev points (zeros of T_M) of [beta1, beta2] and integrate that series exactly. With
  ``precomputed=True`` interpolation and integration are folded into M fixed weights (Fejer's first
  rule); with ``precomputed=False`` the M Chebyshev coefficients are computed in the kernel from a
  precomputed cosine table (M^2 multiply-adds per call, as in Tanaka's program) and then integrated.
  The two give the same value up to rounding; the second shows where the note's 2.2x came from.
"""
from functools import lru_cache

import drjit as dr
import numpy as np

from . import gauss
from ._jit import expm1, log1p


def one_minus_f(m, s2, c2, phi):
    """1 - f(n, alpha; phi) of eq. (3) without cancellation (m = (n+1)/2, s2/c2 = sin^2/cos^2 alpha)."""
    cp = dr.cos(phi)
    den = dr.fma(c2, cp * cp, s2)
    q = dr.select(den > 0, s2 / dr.select(den > 0, den, 1), 0)
    q = dr.minimum(q, 1)
    return -expm1(m * log1p(-q))


def _setup(n, alpha):
    s, c = dr.sincos(alpha)
    c = dr.maximum(c, 0)  # float32(pi/2) > pi/2: cos < 0 there
    return (n + 1) * 0.5, s * s, c * c


def _finish(L, alpha, dbeta):
    L = dr.select(alpha > 0, L, 0)
    return dr.clip(L, 0, dbeta)


def L_gauss_phi(n, alpha, beta1, beta2, dbeta, horizon, order):
    """Eq. (1) by ``order``-point Gauss-Legendre in phi on [beta1, beta2] (the note's G formula).

    ``n``, ``alpha``, ``beta1``, ``dbeta`` are arrays of one float type T; ``dbeta`` is beta2 - beta1
    (exact, with the float32 horizon correction), so ``beta2``/``horizon`` are not needed.
    Computes dbeta * sum_i w_i (1 - f(beta1 + dbeta t_i)). The order enters the kernel as an opaque
    value (1 <= order <= 32): changing it does not recompile. Accurate to 1e-3 for
    (beta1, beta2) = (0, pi/2) when alpha > A_M / sqrt(n), n > 20 (Table 1; see :mod:`.paper`).
    """
    T = type(alpha)
    UInt = dr.uint32_array_t(T)
    order = int(order)
    if not 1 <= order <= gauss.MMAX:
        raise ValueError(f"order must be in [1, {gauss.MMAX}], got {order}")
    M = dr.opaque(UInt, order)
    m, s2, c2 = _setup(n, alpha)
    L = gauss_sum(T, M, m, s2, c2, beta1, dbeta)
    return _finish(L, alpha, dbeta)


@dr.syntax
def gauss_sum(T, M, m, s2, c2, beta1, dbeta):
    """dbeta * sum_{i<M} w_i (1 - f(beta1 + dbeta t_i)) for a per-lane order M (0 gives 0)."""
    nodes, weights = gauss.tables(T)
    base = gauss.offset(M, False)
    i = dr.uint32_array_t(T)(0)  # node index, 0 .. M-1
    acc = T(0)                    # weighted sum of 1 - f at the nodes
    while dr.hint(i < M, label="hintegral_gauss_phi"):
        t = dr.gather(T, nodes, base + i)
        w = dr.gather(T, weights, base + i)
        acc = dr.fma(w, one_minus_f(m, s2, c2, dr.fma(dbeta, t, beta1)), acc)
        i += 1
    return dbeta * acc


@lru_cache(maxsize=None)
def chebyshev_tables(M):
    """Numpy float64 tables of the C method with M Chebyshev points on [-1, 1].

    Returns (t, w, cos_table, moments):
    * t_i = (1 + x_i) / 2 with x_i = cos(pi (i + 1/2) / M), i = 0..M-1 (the zeros of T_M);
    * w_i: the weights with int_0^1 g ~= sum_i w_i g(t_i) (Fejer's first rule, sum w_i = 1);
    * cos_table[j, i] = cos(pi j (i + 1/2) / M) = T_j(x_i), so the interpolant's coefficients are
      c_j = (2/M) sum_i cos_table[j, i] g(x_i) and p(x) = c_0/2 + sum_{j>=1} c_j T_j(x);
    * moments[j] = (1/2) int_{-1}^{1} T_j(x) dx * (1 for j > 0, 1/2 for j = 0)
      = 1/(1 - j^2) for even j (1/2 for j = 0), 0 for odd j, so int_0^1 g ~= sum_j moments[j] c_j.
    """
    i = np.arange(M)
    x = np.cos(np.pi * (i + 0.5) / M)
    j = np.arange(M)
    cos_table = np.cos(np.pi * np.outer(j, i + 0.5) / M)
    moments = np.zeros(M)
    even = j % 2 == 0
    moments[even] = 1.0 / (1.0 - j[even].astype(np.float64) ** 2)
    moments[0] = 0.5
    w = (2.0 / M) * moments @ cos_table
    return (1 + x) / 2, w, cos_table, moments


_cheb_cache = {}


def _cheb_arrays(T, M):
    key = (T, M)
    if key not in _cheb_cache:
        t, w, ct, mom = chebyshev_tables(M)
        _cheb_cache[key] = (T(t), T(w), T(ct.ravel()), T((2.0 / M) * mom))
    return _cheb_cache[key]


def L_chebyshev(n, alpha, beta1, beta2, dbeta, horizon, order, precomputed=True):
    """Eq. (1) by Tanaka's C method: M-point Chebyshev interpolation in phi, integrated exactly.

    The integrand 1 - f is sampled at the ``order`` = M Chebyshev points (zeros of T_M) mapped to
    [beta1, beta2] and replaced by its Chebyshev interpolant, whose integral is exact.

    precomputed=True
        interpolation + integration folded into M weights (Fejer's first rule): M evaluations
        and M multiply-adds, the same cost as :func:`L_gauss_phi`.
    precomputed=False
        the kernel stores the M samples in local memory, computes the coefficients
        c_j = (2/M) sum_i T_j(x_i) g(x_i) from a precomputed cosine table (O(M^2)) and integrates
        the series term by term; only even j contribute.

    Arguments as in :func:`L_gauss_phi`. The order is fixed per compiled kernel (the local buffer's
    size must be static).
    """
    T = type(alpha)
    UInt = dr.uint32_array_t(T)
    M = int(order)
    if not 1 <= M <= 64:
        raise ValueError(f"order must be in [1, 64], got {M}")
    t, w, ct, mom = _cheb_arrays(T, M)
    m, s2, c2 = _setup(n, alpha)
    Mo = dr.opaque(UInt, M)

    if precomputed:
        return _finish(dbeta * _fejer_sum(T, Mo, t, w, m, s2, c2, beta1, dbeta), alpha, dbeta)
    g = _chebyshev_samples(T, M, Mo, t, m, s2, c2, beta1, dbeta)
    return _finish(dbeta * _chebyshev_integral(T, Mo, ct, mom, g), alpha, dbeta)


@dr.syntax
def _fejer_sum(T, M, t, w, m, s2, c2, beta1, dbeta):
    """sum_{i<M} w_i (1 - f(beta1 + dbeta t_i)): the C method with interpolation and integration
    folded into Fejer weights ``w`` at the Chebyshev points ``t`` (on [0, 1])."""
    i = dr.uint32_array_t(T)(0)  # point index, 0 .. M-1
    acc = T(0)                    # weighted sum
    while dr.hint(i < M, label="hintegral_chebyshev_fejer"):
        ti = dr.gather(T, t, i)
        wi = dr.gather(T, w, i)
        acc = dr.fma(wi, one_minus_f(m, s2, c2, dr.fma(dbeta, ti, beta1)), acc)
        i += 1
    return acc


@dr.syntax
def _chebyshev_samples(T, M_static, M, t, m, s2, c2, beta1, dbeta):
    """The samples g(x_i) = 1 - f at the ``M`` Chebyshev points, in a local array of
    ``M_static`` entries (its size must be static)."""
    g = dr.alloc_local(T, M_static, T(0))  # the samples (local memory, a loop variable)
    i = dr.uint32_array_t(T)(0)            # point index, 0 .. M-1
    while dr.hint(i < M, label="hintegral_chebyshev_sample", include=[g]):
        g[i] = one_minus_f(m, s2, c2, dr.fma(dbeta, dr.gather(T, t, i), beta1))
        i += 1
    return g


@dr.syntax
def _chebyshev_integral(T, M, ct, mom, g):
    """sum over even j of moments_j c_j with c_j = sum_i cos_table[j, i] g_i: the exact integral
    of the Chebyshev interpolant (odd T_j integrate to 0)."""
    j = dr.uint32_array_t(T)(0)  # coefficient index, 0, 2, 4, ... < M
    acc = T(0)                    # integral of the interpolant so far
    while dr.hint(j < M, label="hintegral_chebyshev_integrate", include=[g]):
        i = dr.uint32_array_t(T)(0)  # point index of the inner sum, 0 .. M-1
        cj = T(0)                     # coefficient c_j (times M/2)
        while dr.hint(i < M, label="hintegral_chebyshev_coeff", include=[g]):
            cj = dr.fma(dr.gather(T, ct, j * M + i), g[i], cj)
            i += 1
        acc = dr.fma(dr.gather(T, mom, j), cj, acc)
        j += 2
    return acc
