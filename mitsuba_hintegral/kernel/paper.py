"""Tsumagari's adaptive program for L (``method='paper'``), as the note describes it.

T. Tsumagari, "A Study on the Numerical Computation of Brightness of Illuminated Objects" (short
note, IPSJ 1994). Notation of the note: s = sin(alpha), c = cos(alpha),
f(n, alpha; phi) = (cos^2 phi / (tan^2 alpha + cos^2 phi))^((n+1)/2) (eq. 3),
L = (beta2 - beta1) - int_{beta1}^{beta2} f dphi (eqs. 1-2). Its pieces:

* **Cutoff** (section 4): if f(n, alpha; beta1) < eps, L = beta2 - beta1. The note prints the test
  at phi = beta2, a misprint: f decreases in phi (f(pi/2) = 0), so the test must be at the lower
  end; then 0 <= (beta2 - beta1) - L_true <= f(beta1) (beta2 - beta1), a relative error
  <= eps / (1 - eps).
* **Closed forms** (section 3.1). Even n = 2 N_e, eqs. (9)-(11):
  L = atan(theta_2) - atan(theta_1) - sum_{j=1}^{N_e} (-1)^j C(N_e, j) E_j,
  theta_k = s^2 sin(beta_k) / (zeta_k c + cos(beta_k)), zeta_k^2 = 1 - c^2 sin^2(beta_k),
  E_j = s^2 / (2j-1) [s_{2,j} - s_{1,j} + 2(j-1) E_{j-1}], s_{k,j} = (s/zeta_k)^2 s_{k,j-1},
  s_{k,1} = c sin(beta_k) / zeta_k.
  Odd n = 2 N_o - 1, eqs. (12)-(14): L = 1/2 sum_{j=1}^{N_o} (-1)^(j+1) C(N_o, j) O_j,
  O_j = [s_{1,j} - s_{2,j} + (j - 3/2)(1 + s^2) O_{j-1} - (j-2) s^2 O_{j-2}] / (j-1),
  O_1 = 2 s [atan(s tan beta2) - atan(s tan beta1)], s_{k,1} = c^2 sin(beta_k) cos(beta_k) with the
  recurrence (10c). Both are evaluated in Float64 whatever the input type (the note used double;
  in float32 they are useless). The sums alternate: the binomial cancellation grows like
  ~2^(n/2), which limits them to n <~ 72 (even) / 77 (odd) in double, except (even n) where the
  terms decay from the start (small alpha, beta2 < pi/2: the note's "finite sum can be cut off");
  the loops stop once a decreasing term is below 2^-54 of the partial sum.
* **Series for beta2 = pi/2** (section 3.2), even n > 20, eqs. (15)-(17):
  L(0, pi/2) = alpha + s c sum_{k=0}^{5} (-1)^k C_{n,k} s^(2k), valid for alpha < 1.939 / n^0.523.
  C_{n,k} comes from the exact sum (16), tabulated once in float64 (positive terms) for even
  n <= ``SERIES_NMAX`` and gathered (the note's asymptotic forms (18)-(20) are not needed).
  For beta1 > 0 the note combines it with the closed form: L(beta1, pi/2) = L(0, pi/2) - L(0, beta1).
* **Gauss-Legendre in phi** (section 2, eq. (6), Table 1): the smallest M in {4, 8, 12} with
  alpha > A_M / sqrt(n), A_M = 1.71, 0.715, 0.349 (n > 20). Evaluated as
  (beta2 - beta1) sum_i w_i (1 - f(phi_i)) with expm1/log1p (:func:`.baselines.one_minus_f`),
  since (beta2 - beta1) - sum w f cancels in float32.

Decision tree (per lane; the note leaves the regions marked * open, the choice here is ours)::

    alpha == 0 or beta1 == beta2           -> 0
    f(n, alpha; beta1) < eps               -> beta2 - beta1                        (cutoff, sec. 4)
    n <= 20                                -> closed form (9) / (12)   ("n < 20: nothing else needed")
    alpha > A_12 / sqrt(n)                 -> Gauss, smallest M in {4, 8, 12}       (eq. 6, Table 1)
    beta2 = pi/2, n even (<= SERIES_NMAX),
        alpha < 1.939 / n^0.523            -> series (15); for beta1 > 0 minus the closed form
                                              (9) on (0, beta1)                     (sec. 3.2)
    closed form usable*                    -> closed form (9) / (12)                (sec. 3.1)
    otherwise*                             -> Gauss, smallest M in {16, 20, 24} with
                                              alpha > A_M / sqrt(n), else M = 24    (Table 1)

* Gauss before the series. The note uses (15) wherever (17) holds and G4 elsewhere, but (17) is
  slightly optimistic: six terms give up to 1.08e-3 (n = 180) just below 1.939 / n^0.523, more
  than 1e-3 for 96 <= n <= 408 (measured against the incomplete beta function; 0.99 times the
  bound is safe for all even n <= 16384). Gauss takes every alpha above
  A_12 / sqrt(n), so the series only runs at alpha < 0.349 / sqrt(n), where its error is < 1e-5.
* "Closed form usable" means n <= ``CLOSED_NMAX_EVEN`` = 72 / ``CLOSED_NMAX_ODD`` = 77 (the measured
  limits of the binomial cancellation in double, docs/design.md §3; the note says ~100), or: n
  even, beta2 < pi/2 and n tan^2(alpha) / cos^2(beta2) <= ``CLOSED_X`` = 3, where the terms of (9)
  decay from the first one and the loop stops early (the note's truncation, sec. 3.1). Not for odd
  n: the three-term recurrence (13) has the homogeneous solutions 1 and s^(2j), it computes the
  decaying one forward and its rounding error, amplified by C(N_o, j), swamps the sum for large n.
* The note's program stops at n <= 100 and M <= 12; the last branch (Table 1's larger orders) is
  our extension and is *not* accurate for small alpha near the horizon (below).

Accuracy (measured by ``benchmarks/paper_region.py`` against positive-term sums in double, in
Float64 and Float32 alike; ``tests/test_kernel_paper.py`` asserts it). ``L_paper`` meets the
cutoff's bound eps / (1 - eps) (1.001e-3 for eps = 1e-3; away from the cutoff the measured maximum
is 7.7e-4) for all n, alpha and 0 <= beta1 <= beta2 <= pi/2 that satisfy at least one of

    (R1) n <= 72 (even n) or n <= 77 (odd n);
    (R2) alpha >= A_12 / sqrt(n) = 0.349 / sqrt(n);
    (R3) beta2 = pi/2 and n even, n <= SERIES_NMAX = 16384;
    (R4) beta2 <= 1.55 (about pi/2 - 0.021).

It cannot meet 1e-3 in the rest: n > 72 / 77, alpha < 0.349 / sqrt(n) and 1.55 < beta2 <= pi/2
with n odd, or n > 16384, or beta2 < pi/2. There only Gauss in phi is left, and it cannot resolve
the spike of width ~ alpha sqrt(n) at phi = pi/2 (relative errors up to 0.5-1 as alpha -> 0, e.g.
odd n = 101, beta2 = pi/2: fails for alpha < 0.008). The arc-length kernel (:mod:`.arc`) has no
such gap.

Everything per lane: ``n`` (an integer-valued float array), ``eps`` and all thresholds enter the
kernel as opaque values, loops with per-lane trip counts are symbolic (``@dr.syntax`` loops).
"""
import math
from functools import lru_cache

import drjit as dr
import numpy as np

from . import baselines
from ._jit import log1p, opaque

#: Table 1 of the note: Gauss-Legendre M is accurate to 1e-3 for alpha > A_M / sqrt(n), n > 20.
A_M = {4: 1.71, 8: 0.715, 12: 0.349, 16: 0.209, 20: 0.138, 24: 0.0988}
#: Eq. (17): six terms of (15) give 1e-3 for alpha < SERIES_A / n^SERIES_P, n > 20.
SERIES_A, SERIES_P, SERIES_TERMS = 1.939, 0.523, 6
#: Largest even n whose C_{n,k} are tabulated.
SERIES_NMAX = 2 ** 14
#: n <= N_SMALL: closed forms only (section 3.1 / Fig. 1).
N_SMALL = 20
#: Measured limits of the closed forms in double for 1e-3 (docs/design.md §3).
CLOSED_NMAX_EVEN, CLOSED_NMAX_ODD = 72, 77
#: Closed forms also used for beta2 < pi/2 when n tan^2(alpha) / cos^2(beta2) <= CLOSED_X.
CLOSED_X = 3.0
#: Stop the closed-form sums once a decreasing term is below this fraction of the partial sum.
_TRUNC = 2.0 ** -54


@lru_cache(maxsize=None)
def series_table(nmax=SERIES_NMAX, terms=SERIES_TERMS):
    """C_{n,k} of eq. (16) for n = 2N, N = 0..nmax/2, k < terms, as a (nmax/2 + 1, terms) array.

    C_{n,k} = (1/k!) sum_{x=k}^{n/2-1} 4^x (x!)^3 / ((2x+1)! (x-k)!) = sum_x t_x binom(x, k), with
    t_x = 4^x (x!)^2 / (2x+1)! = t_{x-1} 2x / (2x+1), t_0 = 1: positive terms, float64 cumsum.
    """
    X = nmax // 2
    x = np.arange(X, dtype=np.float64)
    t = np.ones(X)
    t[1:] = np.cumprod(2 * x[1:] / (2 * x[1:] + 1))
    C = np.zeros((X + 1, terms))
    for k in range(terms):
        b = np.ones(X)
        for i in range(k):
            b *= (x - i) / (i + 1)
        b[x < k] = 0
        C[1:, k] = np.cumsum(t * b)
    return C


_series_cache = {}


def _series_array(D):
    if D not in _series_cache:
        _series_cache[D] = D(series_table().ravel())
    return _series_cache[D]


def _series(D, n, alpha, active):
    """L(n, alpha, 0, pi/2) by eq. (15) with SERIES_TERMS terms, C_{n,k} gathered (Float64)."""
    UInt = dr.uint32_array_t(D)
    tab = _series_array(D)
    s, c = dr.sincos(alpha)
    s2 = s * s
    idx = UInt(dr.select(active, n * 0.5, 0)) * SERIES_TERMS
    acc, p = D(0), D(1)
    for k in range(SERIES_TERMS):
        Ck = dr.gather(D, tab, idx + k, active)
        acc = dr.fma(Ck, p, acc)
        p = -p * s2
    return alpha + s * c * acc


def _closed(D, n, alpha, lo, hi, sin_d, hi_horizon, active):
    """L(n, alpha, lo, hi) by the closed forms (9)-(11) (even n) and (12)-(14) (odd n), in Float64.

    ``sin_d`` = sin(hi - lo) (for the arctangent difference of (14a)); ``hi_horizon``: hi = pi/2.
    The loops stop per lane after N terms or once the terms decrease below _TRUNC of the sum.
    """
    UInt = dr.uint32_array_t(D)
    s, c = dr.sincos(alpha)
    c = dr.maximum(c, 0)
    s2, c2 = s * s, c * c
    sl, cl = dr.sincos(lo)
    sh, ch = dr.sincos(hi)
    sh = dr.select(hi_horizon, 1, sh)
    ch = dr.select(hi_horizon, 0, dr.maximum(ch, 0))
    z1 = dr.sqrt(dr.fma(c2, cl * cl, s2))          # zeta_k^2 = 1 - c^2 sin^2 beta_k
    z2 = dr.sqrt(dr.fma(c2, ch * ch, s2))
    z1s, z2s = dr.select(z1 > 0, z1, 1), dr.select(z2 > 0, z2, 1)
    r1, r2 = s2 / (z1s * z1s), s2 / (z2s * z2s)     # (s / zeta_k)^2 of (10c)
    half = n * 0.5
    even = dr.floor(half) == half
    N = UInt(dr.select(even, half, (n + 1) * 0.5))
    N = dr.select(active, N, 0)

    # --- Even n, eqs. (9)-(11) -------------------------------------------------------------------
    d1 = z1 * c + cl
    d2 = z2 * c + ch
    th1 = dr.select(d1 > 0, s2 * sl / dr.select(d1 > 0, d1, 1), 0)
    th2 = dr.select(d2 > 0, s2 * sh / dr.select(d2 > 0, d2, 1), 0)
    head = dr.atan(th2) - dr.atan(th1)
    Ne = dr.select(even, N, 0)
    L_even = head + _even_terms(D, Ne, s2, c * sl / z1s, c * sh / z2s, r1, r2, head)

    # --- Odd n, eqs. (12)-(14) -------------------------------------------------------------------
    No = dr.select(even, 0, N)
    O1 = 2 * s * dr.atan2(s * sin_d, dr.fma(s2 * sl, sh, cl * ch))
    L_odd = 0.5 * _odd_terms(D, No, s2, c2 * sl * cl, c2 * sh * ch, r1, r2, O1)
    return dr.select(even, L_even, L_odd)


@dr.syntax
def _even_terms(D, N, s2, sj1, sj2, r1, r2, head):
    """The sum of the even-n closed form (9)-(11), n = 2N: sum_{j=1}^{N} -(-1)^j binom(N, j) E_j,
    E_j by its recurrence from s_{k,j} of (10c) (``sj1``, ``sj2`` start at s_{k,1} and advance by
    ``r_k`` = (s/zeta_k)^2). Stops per lane after N terms, or once the terms decrease and fall
    below _TRUNC of ``head`` + the partial sum."""
    trunc = D(_TRUNC)
    Nf = D(N)
    j = dr.uint32_array_t(D)(1)  # term index, 1 .. N
    E = D(0)                      # E_j of (10b), E_0 = 0
    b = D(1)                      # binom(N, j), by its product recurrence
    acc = D(0)                    # partial sum
    last = D(math.inf)            # |previous term|: stop only on decreasing terms
    done = N == 0                 # lane finished
    # sj1, sj2 (arguments) are loop variables too: s_{1,j}, s_{2,j} of (10c)
    while dr.hint((j <= N) & ~done, label="hintegral_paper_closed_even"):
        jf = D(j)
        E = s2 / (2 * jf - 1) * (sj2 - sj1 + 2 * (jf - 1) * E)
        b = b * (Nf - jf + 1) / jf
        term = dr.select(j % 2 == 0, b, -b) * E
        acc = acc - term
        done = (dr.abs(term) <= trunc * dr.abs(head + acc)) & (dr.abs(term) <= last)
        sj1, sj2 = sj1 * r1, sj2 * r2
        last = dr.abs(term)
        j += 1
    return acc


@dr.syntax
def _odd_terms(D, N, s2, sj1, sj2, r1, r2, O1):
    """The sum of the odd-n closed form (12)-(14), n = 2N - 1: sum_{j=1}^{N} (-1)^(j+1) binom(N, j)
    O_j, O_1 = ``O1`` (the arctangent difference of (14a)) and O_j by its three-term recurrence
    from s_{k,j} of (10c) (``sj1``, ``sj2`` start at s_{k,1} and advance by ``r_k`` from j = 2 on).
    Stops like :func:`_even_terms`."""
    trunc = D(_TRUNC)
    Nf = D(N)
    j = dr.uint32_array_t(D)(1)  # term index, 1 .. N
    O = D(0)                      # O_{j-1} (O_j once the body has run)
    Op = D(0)                     # O_{j-2} (O_{j-1} once the body has run)
    b = D(1)                      # binom(N, j)
    acc = D(0)                    # partial sum
    last = D(math.inf)            # |previous term|
    done = N == 0                 # lane finished
    # sj1, sj2 (arguments) are loop variables too: s_{1,j}, s_{2,j} of (10c)
    while dr.hint((j <= N) & ~done, label="hintegral_paper_closed_odd"):
        jf = D(j)
        adv = j >= 2
        sj1 = dr.select(adv, sj1 * r1, sj1)
        sj2 = dr.select(adv, sj2 * r2, sj2)
        On = (sj1 - sj2 + (jf - 1.5) * (1 + s2) * O - (jf - 2) * s2 * Op) / dr.maximum(jf - 1, 1)
        On = dr.select(j == 1, O1, On)
        b = b * (Nf - jf + 1) / jf
        term = dr.select(j % 2 == 1, b, -b) * On
        acc = acc + term
        done = (dr.abs(term) <= trunc * dr.abs(acc)) & (dr.abs(term) <= last)
        O, Op = On, O
        last = dr.abs(term)
        j += 1
    return acc


def _gauss_order(x, orders, T):
    """Smallest M of ``orders`` with x = alpha sqrt(n) > A_M, else the last (UInt array)."""
    UInt = dr.uint32_array_t(T)
    M = UInt(orders[-1])
    for Mi in reversed(orders[:-1]):
        M = dr.select(x > opaque(T, A_M[Mi]), UInt(Mi), M)
    return M


#: Branch codes returned by :func:`branch` (in decision-tree order).
BRANCHES = ("zero", "cutoff", "closed n<=20", "gauss 4-12", "series", "series-closed",
            "closed n>20", "gauss 16-24")


def _regions(n, alpha, beta1, beta2, dbeta, horizon, eps):
    """The decision tree of the module docstring: one mask per branch (disjoint), plus helpers."""
    T = type(alpha)
    log_eps = opaque(T, math.log(eps))
    s, c = dr.sincos(alpha)
    c = dr.maximum(c, 0)
    m, s2, c2 = (n + 1) * 0.5, s * s, c * c

    # --- Cutoff (section 4, corrected): f(n, alpha; beta1) < eps ---------------------------------
    cb1 = dr.cos(beta1)
    den = dr.fma(c2, cb1 * cb1, s2)
    q1 = dr.select(den > 0, s2 / dr.select(den > 0, den, 1), 0)
    zero = (alpha <= 0) | (dbeta <= 0)
    cutoff = ~zero & (m * log1p(-dr.minimum(q1, 1)) < log_eps)

    # --- The other branches, in order ------------------------------------------------------------
    half = n * 0.5
    even = dr.floor(half) == half
    x = alpha * dr.sqrt(n)
    rest = ~zero & ~cutoff
    small_n = rest & (n <= opaque(T, N_SMALL))
    rest &= ~small_n
    gauss_lo = rest & (x > opaque(T, A_M[12]))
    rest &= ~gauss_lo
    series = (rest & horizon & even & (n <= opaque(T, SERIES_NMAX))
              & (alpha * dr.power(n, opaque(T, SERIES_P)) < opaque(T, SERIES_A)))
    series1 = series & (beta1 > 0)
    rest &= ~series
    tb2 = dr.tan(dr.minimum(beta2, opaque(T, math.pi / 2)))   # only used when ~horizon
    decays = even & ~horizon & (n * (s2 / dr.maximum(c2, 1e-30)) * (1 + tb2 * tb2) <= opaque(T, CLOSED_X))
    closed_large = rest & (
        dr.select(even, n <= opaque(T, CLOSED_NMAX_EVEN), n <= opaque(T, CLOSED_NMAX_ODD)) | decays)
    gauss_hi = rest & ~closed_large
    return dict(zero=zero, cutoff=cutoff, small_n=small_n, gauss_lo=gauss_lo, series=series,
                series1=series1, closed_large=closed_large, gauss_hi=gauss_hi,
                m=m, s2=s2, c2=c2, x=x)


def branch(n, alpha, beta1, beta2, dbeta, horizon, eps=1e-3):
    """Index into :data:`BRANCHES` of the branch :func:`L_paper` takes per lane (UInt32 array)."""
    T = type(alpha)
    UInt = dr.uint32_array_t(T)
    r = _regions(T(n), alpha, beta1, beta2, dbeta, horizon, eps)
    code = UInt(0)
    for i, key in enumerate(("cutoff", "small_n", "gauss_lo", "series", "series1",
                             "closed_large", "gauss_hi"), start=1):
        code = dr.select(r[key], UInt(i), code)
    return code


def L_paper(n, alpha, beta1, beta2, dbeta, horizon, eps=1e-3):
    """L(n, alpha, beta1, beta2) by Tsumagari's adaptive program (see the module docstring).

    n: integer-valued float array (type T); alpha, beta1, beta2: T arrays in radians; dbeta: the
    exact beta2 - beta1 (T); horizon: bool mask, beta2 = pi/2 exactly; eps: the cutoff level of
    section 4 (the note's target relative error, 1e-3). Returns T.
    """
    T = type(alpha)
    D = dr.float64_array_t(T)
    Bool = dr.mask_t(T)
    n = T(n)
    r = _regions(n, alpha, beta1, beta2, dbeta, horizon, eps)
    zero, cutoff, series, series1 = r["zero"], r["cutoff"], r["series"], r["series1"]
    gauss_lo, gauss_hi = r["gauss_lo"], r["gauss_hi"]
    closed = r["small_n"] | r["closed_large"]
    m, s2, c2, x = r["m"], r["s2"], r["c2"], r["x"]

    # --- Closed forms and series in Float64 ------------------------------------------------------
    nD, aD = D(n), D(alpha)
    lo = dr.select(series, D(0), D(beta1))
    hi = D(beta2)
    hi = dr.select(series, D(beta1), hi)
    hi_hor = Bool(horizon) & ~series
    sin_d = dr.select(series, dr.sin(D(beta1)), dr.select(horizon, dr.cos(D(beta1)), dr.sin(D(dbeta))))
    Lc = _closed(D, nD, aD, lo, hi, sin_d, hi_hor, closed | series1)
    Ls = _series(D, nD, aD, series)
    Ls = Ls - dr.select(series1, Lc, 0)

    # --- Gauss-Legendre in phi (eq. 6, Table 1) --------------------------------------------------
    UInt = dr.uint32_array_t(T)
    M = dr.select(gauss_lo, _gauss_order(x, (4, 8, 12), T), _gauss_order(x, (16, 20, 24), T))
    M = dr.select(gauss_lo | gauss_hi, M, UInt(0))
    Lg = baselines.gauss_sum(T, M, m, s2, c2, beta1, dbeta)

    # --- Assembly --------------------------------------------------------------------------------
    L = dr.select(closed, T(Lc), dr.select(series, T(Ls), Lg))
    L = dr.select(dr.isfinite(L), L, Lg)
    L = dr.select(cutoff, dbeta, L)
    L = dr.select(zero, 0, L)
    return dr.clip(L, 0, dbeta)


def L_closed(n, alpha, beta1, beta2, dbeta, horizon):
    """The closed forms (9)-(14) alone (all lanes, no cutoff), computed in Float64, returned as T.

    Same arguments as :func:`L_paper`; exposed for tests and benchmarks.
    """
    T = type(alpha)
    D = dr.float64_array_t(T)
    b1 = D(beta1)
    sin_d = dr.select(horizon, dr.cos(b1), dr.sin(D(dbeta)))
    L = _closed(D, D(T(n)), D(alpha), b1, D(beta2), sin_d, dr.mask_t(D)(horizon),
                dr.full(dr.mask_t(D), True, dr.width(alpha)))
    L = dr.select(alpha > 0, T(L), 0)
    return dr.clip(L, 0, dbeta)


def L_series(n, alpha):
    """The series (15) with six terms for (beta1, beta2) = (0, pi/2), even n <= SERIES_NMAX (as T)."""
    T = type(alpha)
    D = dr.float64_array_t(T)
    act = dr.full(dr.mask_t(D), True, dr.width(alpha))
    return T(_series(D, D(T(n)), D(alpha), act))
