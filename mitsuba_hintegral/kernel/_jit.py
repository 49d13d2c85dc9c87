"""Dr.Jit helpers shared by the kernel modules: array types, accurate log1p/expm1, opaque scalars.

Dr.Jit 1.5 has no ``log1p``/``expm1``. ``log1p`` uses Kahan's correction trick (W. Kahan,
"Mathematics written in sand", 1983; Goldberg 1991, Theorem 4); ``expm1`` a Taylor polynomial
near 0 and exp(x) - 1 elsewhere. Both are accurate to a few ulp in float32 and float64 (measured
against numpy: expm1 2.3e-7 / 3.4e-16 relative).

The ``*_fast`` functions, ``sin_arc`` and ``atan2_q1`` are the Float32 versions the arc kernel
and the R-form's quadrature (``render/small_light.rest``) evaluate (docs/design.md §2.10,
§10.5): polynomials after integer range reduction on the float's bits, no division where the
general function has one; values only (bit operations do not differentiate). For Float64 they
return the general functions.
"""
import contextlib
import threading

import drjit as dr

_shared = threading.local()


@contextlib.contextmanager
def shared_opaques():
    """Within the block, :func:`opaque` returns one variable per (type, value) instead of a new
    one at each call. Each ``dr.opaque`` is a one-element buffer, filled by a kernel launch (a
    memset) every time the traced code runs, replays of ``dr.freeze`` included; the kernel's
    entry points make the same few dozen constants (thresholds, log delta, ...) at each of the
    hundreds of calls the integrator's edge loop traces, which cost a render ~1 200 and its
    backward pass ~5 900 such launches (docs/design.md §9.7). Nesting reuses the outer cache;
    the cache ends with the outermost block (its variables never outlive a trace)."""
    if getattr(_shared, "cache", None) is not None:
        yield
        return
    _shared.cache = {}
    try:
        yield
    finally:
        _shared.cache = None


def float_type(*args, default=None):
    """The Dr.Jit float type of the first floating-point JIT array in ``args``.

    Falls back to the first JIT array's float32 type, then to ``default`` (by default
    ``mitsuba.Float`` of the active variant).
    """
    for a in args:
        if dr.is_jit_v(a) and dr.is_float_v(a):
            return type(a)
    for a in args:
        if dr.is_jit_v(a):
            return dr.float32_array_t(type(a))
    if default is None:
        import mitsuba as mi
        default = mi.Float
    return default


def array2_t(T):
    """The Dr.Jit 2-vector type of the float JIT array type ``T`` (``Array2f`` / ``Array2f64``)."""
    import importlib
    mod = importlib.import_module(T.__module__)
    return mod.Array2f if dr.type_v(T) == dr.VarType.Float32 else mod.Array2f64


def array4_t(T):
    """The Dr.Jit 4-vector type of the float JIT array type ``T`` (``Array4f`` / ``Array4f64``)."""
    import importlib
    mod = importlib.import_module(T.__module__)
    return mod.Array4f if dr.type_v(T) == dr.VarType.Float32 else mod.Array4f64


def opaque(T, value):
    """A scalar ``T`` that is a kernel input, not a literal (changing it does not recompile);
    one per (T, value) inside :func:`shared_opaques`."""
    cache = getattr(_shared, "cache", None)
    if cache is None:
        return dr.opaque(T, value)
    key = (T, type(value), value)
    v = cache.get(key)
    if v is None:
        v = cache[key] = dr.opaque(T, value)
    return v


def log1p(x):
    """log(1 + x), accurate for small |x| (Kahan)."""
    u = 1 + x
    d = u - 1
    return dr.select(d == 0, x, dr.log(u) * (x / dr.select(d == 0, 1, d)))


def expm1(x):
    """exp(x) - 1, accurate for small |x|.

    For |x| <= 1/2 the Taylor polynomial (to x^9 in float32, x^17 in float64: truncation below
    3e-9 and 7e-22 relative) is evaluated by Horner's rule; elsewhere exp(x) - 1 has no
    cancellation (|result| >= 0.39). This is 1.7x faster than Kahan's exp/log correction in the
    kernel's inner loop, where S_m(D) calls it once per node.
    """
    degree = 9 if dr.type_v(type(x)) == dr.VarType.Float32 else 17
    inv_fact = [1.0]
    for k in range(1, degree + 1):
        inv_fact.append(inv_fact[-1] / k)
    p = x * inv_fact[degree] + inv_fact[degree - 1]
    for k in range(degree - 2, 0, -1):
        p = dr.fma(p, x, inv_fact[k])
    return dr.select(dr.abs(x) <= 0.5, p * x, dr.exp(x) - 1)


# --- Float32 versions for the node loop of the arc kernel (docs/design.md §2.10) -----------------
# Each is a polynomial with coefficients fitted (least squares on 4000-6000 Chebyshev points of
# the interval, weighted by the reciprocal of the function, i.e. for relative error) in float64;
# their accuracy against numpy is asserted by tests/kernel/test_kernel_fastmath.py. Float64 arrays
# get the general functions above (and dr.sin) unchanged.

#: log1p(g) = g P(g) on [sqrt(1/2) - 1, sqrt(2) - 1], degree 8: 3.0e-8 relative (in float64).
_LOG1P_P = (0.9999999741132152, -0.4999999731936105, 0.3333419439265782, -0.25001272133887387,
            0.19955824883338, -0.16579714771396653, 0.1498026548334562, -0.14258541545080758,
            0.08512283554578255)
#: expm1(r) = r P(r) on |r| <= log(2)/2, degree 5: 1.1e-8 relative.
_EXPM1_P = (1.000000010591136, 0.49999997792021517, 0.1666650645719661, 0.041667247690236955,
            0.00836904949687803, 0.0013881428990317511)
#: sin(x) = x P(x^2) on [0, pi/2], degree 4 in x^2: 5.3e-9 relative.
_SIN_P = (0.9999999946699271, -0.16666656661011925, 0.00833302468020312, -0.00019807389465585108,
          2.601844494825562e-06)
#: log(2) split so that k * _LN2_HI is exact for |k| < 2^11 (Cody and Waite).
_LN2_HI, _LN2_LO = 0.693145751953125, 1.428606765330187e-06


def _is_f32(x):
    return dr.type_v(type(x)) == dr.VarType.Float32


def _horner(p, x):
    acc = x * p[-1] + p[-2]
    for c in p[-3::-1]:
        acc = dr.fma(acc, x, c)
    return acc


def log1p_fast(x):
    """log(1 + x) for x in [-1, 1], without a division (Float32; :func:`log1p` otherwise).

    u = 1 + x is split as 2^e f with f in [sqrt(1/2), sqrt(2)) by integer operations on its bits,
    log f = g P(g) with g = f - 1 (exact), and the rounding error c = x - (u - 1) of u (exact, Fast2Sum)
    is added as c (2 - u) ~ c / u: c is non-zero only for u in (1/2, 1 + 2^-24], where
    |1/u - (2 - u)| = (1 - u)^2 / u and the term's error stays below 2e-8 of the result. x = -1
    gives log(1e-30) instead of -inf. Not differentiable (bit operations): values only.
    """
    if not _is_f32(x):
        return log1p(x)
    T = type(x)
    Int = dr.int32_array_t(T)
    u = 1 + x
    c = x - (u - 1)
    u = dr.maximum(u, 1e-30)
    bits = dr.reinterpret_array(Int, u)
    e = (bits - 0x3F3504F3) >> 23          # arithmetic shift: f = u / 2^e in [sqrt(1/2), sqrt(2))
    g = dr.reinterpret_array(T, bits - (e << 23)) - 1
    ef = T(e)
    return dr.fma(ef, _LN2_HI, dr.fma(_horner(_LOG1P_P, g), g, dr.fma(ef, _LN2_LO, c * (2 - u))))


def expm1_fast(x):
    """exp(x) - 1 (Float32; :func:`expm1` otherwise), for x clamped to [-30, 88].

    x = k log 2 + r with |r| <= log(2)/2 (Cody-Waite), expm1(r) = r P(r), and
    exp(x) - 1 = 2^k expm1(r) + (2^k - 1), 2^k formed from its bits: for k = 0 this is the
    polynomial itself (no cancellation near 0); for k != 0, |x| > log(2)/2 and both terms are
    exact or carry one rounding. Not differentiable (bit operations): values only.
    """
    if not _is_f32(x):
        return expm1(x)
    T = type(x)
    x = dr.clip(x, -30.0, 88.0)
    kf = dr.round(x * (1 / 0.6931471805599453))
    r = dr.fma(kf, -_LN2_LO, dr.fma(kf, -_LN2_HI, x))
    p = _horner(_EXPM1_P, r) * r
    s = dr.reinterpret_array(T, dr.uint32_array_t(T)(dr.int32_array_t(T)(kf) + 127) << 23)
    return dr.fma(s, p, s - 1)


def exp_fast(x):
    """exp(x) for x <= 0 (Float32; dr.exp otherwise): 0 below -87 (where float32's normal range
    ends; the callers' integrands are then negligible), else x = k log 2 + r, |r| <= log(2)/2
    (Cody-Waite), exp(x) = 2^k (1 + r P(r)) with :func:`expm1_fast`'s polynomial and 2^k formed
    from its bits: relative error a few ulp wherever the result is normal. Not differentiable
    (bit operations): values only."""
    if not _is_f32(x):
        return dr.exp(x)
    T = type(x)
    xc = dr.clip(x, -87.0, 0.0)
    kf = dr.round(xc * (1 / 0.6931471805599453))
    r = dr.fma(kf, -_LN2_LO, dr.fma(kf, -_LN2_HI, xc))
    s = dr.reinterpret_array(T, dr.uint32_array_t(T)(dr.int32_array_t(T)(kf) + 127) << 23)
    return dr.select(x < -87.0, 0, s * dr.fma(_horner(_EXPM1_P, r), r, 1))


def sin_arc(x):
    """sin(x) for x in [-pi/2, pi/2] (the arc positions lambda of the kernel): one odd polynomial,
    no range reduction (Float32; dr.sin otherwise). Outside that range it is wrong."""
    if not _is_f32(x):
        return dr.sin(x)
    return _horner(_SIN_P, x * x) * x


def sincos_arc(x):
    """(sin x, cos x) for x in [-pi/2, pi/2] (Float32; dr.sincos otherwise): :func:`sin_arc` of x
    and of pi/2 - |x|, the difference formed with pi/2 in two parts (exact for |x| >= pi/4 by
    Sterbenz' lemma, so cos keeps its relative accuracy near pi/2). Slightly outside the range
    (by rounding) cos comes out slightly negative; callers clamp it where that matters."""
    if not _is_f32(x):
        return dr.sincos(x)
    return sin_arc(x), sin_arc((_HALF_PI_HI - dr.abs(x)) + _HALF_PI_LO)


#: atan(t) = t P(t^2) on [0, 1], degree 9 in t^2: 2.7e-9 relative.
_ATAN_P = (0.999999997262452, -0.3333327781016174, 0.19998113816710564, -0.14260397268123992,
           0.10934244482929471, -0.08355089535148227, 0.057178735769592606, -0.030438526008674194,
           0.010533169635151666, -0.0017111516900221425)
#: pi/2 as float32(pi/2) plus the (negative) remainder.
_HALF_PI_HI, _HALF_PI_LO = 1.5707963705062866, -4.371139006309477e-08


#: pi as float32(pi) plus the (negative) remainder.
_PI_HI, _PI_LO = 3.1415927410125732, -8.742278012618954e-08


def atan2_hp(y, x):
    """atan2(y, x) for y >= 0 (the upper half-plane; Float32, dr.atan2 otherwise); 0 for (0, 0)
    and for x = -0.

    :func:`atan2_q1` of (y, |x|), and pi minus it where x < 0 (pi in two parts): about 1.5e-7
    relative, where Dr.Jit's float32 atan2 errs by 8e-7 (and needed a Newton step, a sincos and
    a division, to reach 2e-7). Built of min/max, one division, a polynomial and selects, so it
    is differentiable (its derivative that of the polynomial: a few 1e-7 relative)."""
    if not _is_f32(x):
        return dr.atan2(y, x)
    r = atan2_q1(y, dr.abs(x))
    return dr.select(x < 0, (_PI_HI - r) + _PI_LO, r)


def atan2_q1(y, x):
    """atan2(y, x) for y, x >= 0 (the first quadrant; Float32, dr.atan2 otherwise); 0 for (0, 0).

    t = min/max of the two (one division), atan t = t P(t^2), and pi/2 - atan t, with pi/2 in two
    parts, where y > x. About 1.5e-7 relative (the division, the polynomial's float32 rounding
    and, for y > x, two roundings of a result >= pi/4); Dr.Jit's float32 atan2 errs by 8e-7.
    """
    if not _is_f32(x):
        return dr.atan2(y, x)
    lo, hi = dr.minimum(y, x), dr.maximum(y, x)
    t = lo / dr.select(hi > 0, hi, 1)
    r = _horner(_ATAN_P, t * t) * t
    return dr.select(y > x, (_HALF_PI_HI - r) + _HALF_PI_LO, r)



#: log(Gamma(x + 1/2) / Gamma(x)) - log(x)/2 = -sum c_j x^-j (Stirling's series of the ratio,
#: odd powers); truncated after x^-9 its error at x >= 8 is 4e-13 (checked against mpmath).
_GAMMA_HALF_C = ((1, 1 / 8), (3, -1 / 192), (5, 1 / 640), (7, -17 / 14336), (9, 31 / 18432))
#: the series is evaluated at x = m + s >= shift, s whole (4 in Float32, where the series' error
#: there, 8e-10, is below float32's rounding; 8 in Float64), and brought back by the recurrence
_GAMMA_SHIFT = {True: 4, False: 8}


def gamma_half_ratio(m):
    """Gamma(m + 1/2) / Gamma(m) for m >= 1 (per lane, any float type).

    x = m + s with s = max(0, ceil(shift - m)), Gamma(x + 1/2)/Gamma(x) = sqrt(x) exp(-z) with z the
    series of :data:`_GAMMA_HALF_C` (z <= 1/32; in Float32 exp(-z) by its Taylor polynomial to
    z^4, error below 3e-10), and Gamma(m + 1/2)/Gamma(m) = that times
    prod_{j<s} (m + j)/(m + j + 1/2) (the recurrence Gamma(z + 1) = z Gamma(z)). Relative error a
    few ulp in Float32, below 1e-12 in Float64 (tests/kernel/test_kernel_fastmath.py). It is the
    constant of the dual form, C_m = sqrt(pi) Gamma(m + 1/2)/Gamma(m) (docs/design.md §2.12).
    """
    T = type(m)
    f32 = _is_f32(m)
    shift = _GAMMA_SHIFT[f32]
    s = dr.maximum(dr.ceil(shift - m), 0)
    num, den = T(1), T(1)
    for j in range(shift - 1):
        take = s > j
        num = dr.select(take, num * (m + j), num)
        den = dr.select(take, den * (m + (j + 0.5)), den)
    x = m + s
    r = 1 / x
    r2 = r * r
    z = T(0)
    for _, c in reversed(_GAMMA_HALF_C):
        z = dr.fma(z, r2, c)
    z = z * r
    if f32:
        e = dr.fma(dr.fma(dr.fma(dr.fma(z, 1 / 24, -1 / 6), z, 0.5), z, -1), z, 1)   # exp(-z)
    else:
        e = dr.exp(-z)
    return dr.sqrt(x) * e * (num / den)
