"""Dr.Jit helpers shared by the kernel modules: array types, accurate log1p/expm1, opaque scalars.

Dr.Jit 1.5 has no ``log1p``/``expm1``; the versions here use Kahan's correction tricks
(W. Kahan, "Mathematics written in sand", 1983; also Goldberg 1991, Theorem 4), which are
accurate to a few ulp in float32 and float64 given a correctly rounded log/exp.
"""
import drjit as dr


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


def is_double(T):
    return dr.type_v(T) == dr.VarType.Float64


def as_float(T, x):
    """Convert ``x`` (Python number or any JIT array) to float array type ``T``."""
    if isinstance(x, T):
        return x
    return T(x)


def opaque(T, value):
    """A scalar ``T`` that is a kernel input, not a literal (changing it does not recompile)."""
    return dr.opaque(T, value)


def log1p(x):
    """log(1 + x), accurate for small |x| (Kahan)."""
    u = 1 + x
    d = u - 1
    return dr.select(d == 0, x, dr.log(u) * (x / dr.select(d == 0, 1, d)))


def expm1(x):
    """exp(x) - 1, accurate for small |x| (Kahan). Valid for x <= 0 and moderate x > 0."""
    u = dr.exp(x)
    d = u - 1
    lu = dr.log(u)
    r = d * (x / dr.select(lu == 0, 1, lu))
    r = dr.select(d == 0, x, r)
    return dr.select(d == -1, -1, r)
