"""Public entry points of the kernel: ``L`` (the paper's parametrisation) and ``L_arc`` (geometric).

Both take Dr.Jit arrays of any JIT variant (``Float``/``Float64``) or Python numbers and return
the input float type. Python scalars are validated at once; arrays only with ``check=True``
(which evaluates them), because validating a traced value would force a kernel launch.
"""
import math
import numbers

import drjit as dr

from ..errors import ParameterError
from ._jit import atan2_q1, float_type, opaque, sin_arc, sincos_arc
from . import baselines, paper
from . import grad as _grad
from .arc import arc_core, level

#: L's sines and cosines of alpha, beta1, beta2 by the Float32 polynomial (``_jit.sincos_arc``);
#: read when a kernel is traced, False gives Dr.Jit's sincos (benchmarks time both)
POLY_ARGS = True

METHODS = ("auto", "arc", "paper", "gauss", "chebyshev")
HALF_PI = math.pi / 2


def _is_scalar(x):
    return isinstance(x, numbers.Real) and not dr.is_array_v(x)


def _fail(name, rng, got):
    raise ValueError(f"{name} must be {rng}, got {got}")


def _check_scalar(name, x, lo, hi, rng, integer=False):
    if not _is_scalar(x):
        return
    if not math.isfinite(x) or x < lo or x > hi or (integer and x != int(x)):
        _fail(name, rng, repr(x))


def _check_array(name, x, bad, rng):
    """Raise if any lane of the boolean array ``bad`` is set (evaluates)."""
    if dr.is_array_v(bad) and dr.any(bad):
        b = dr.compress(bad)
        i = int(b[0])
        _fail(name, rng, f"{dr.slice(x, i) if dr.is_array_v(x) else x} at index {i} "
                         f"({dr.width(b)} lane(s) out of range)")


def _validate(n, alpha, beta1, beta2, check, integer_n):
    n_rng = "an integer >= 1" if integer_n else "a number >= 1"
    a_rng, b_rng = "in [0, pi/2]", "in [0, pi/2]"
    _check_scalar("n", n, 1, math.inf, n_rng, integer_n)
    _check_scalar("alpha", alpha, 0, HALF_PI, a_rng)
    _check_scalar("beta1", beta1, 0, HALF_PI, b_rng)
    _check_scalar("beta2", beta2, 0, HALF_PI, b_rng)
    if _is_scalar(beta1) and _is_scalar(beta2) and beta1 > beta2:
        _fail("beta1", "<= beta2", f"beta1={beta1!r} > beta2={beta2!r}")
    if not check:
        return
    T = float_type(alpha, beta1, beta2, n)
    hp = T(HALF_PI)
    for name, v, lo, hi, rng in (("alpha", alpha, 0, hp, a_rng), ("beta1", beta1, 0, hp, b_rng),
                                 ("beta2", beta2, 0, hp, b_rng)):
        if dr.is_array_v(v):
            _check_array(name, v, ~((v >= lo) & (v <= hi)), rng)
    if dr.is_array_v(n):
        nf = T(n)
        bad = ~(nf >= 1)
        if integer_n:
            bad |= dr.floor(nf) != nf
        _check_array("n", n, bad, n_rng)
    if dr.is_array_v(beta1) or dr.is_array_v(beta2):
        b1, b2 = T(beta1), T(beta2)
        _check_array("beta1", b1, b1 > b2, "<= beta2")


def _n_plus_1(T, n):
    if _is_scalar(n):
        return opaque(T, float(n) + 1)
    return T(n) + 1


def L(n, alpha, beta1, beta2, method="auto", tol=1e-5, order=8, check=False,
      chebyshev_precomputed=True):
    """The paper's L(n, alpha, beta1, beta2) = (beta2 - beta1) - int_{beta1}^{beta2} f(n, alpha; phi) dphi.

    Eqs. (1)-(3) of Tsumagari's note, f(n, alpha; phi) = (cos^2 phi / (tan^2 alpha + cos^2 phi))^((n+1)/2),
    for n >= 1, 0 <= alpha <= pi/2, 0 <= beta1 <= beta2 <= pi/2 (the closed domain: alpha = 0 gives 0,
    alpha = pi/2 gives beta2 - beta1).

    Parameters
    ----------
    n : int or array
        The Phong exponent (integer for ``method='paper'``; any real >= 1 for ``'arc'``).
    alpha, beta1, beta2 : float or Dr.Jit float array
        In radians. A float32 ``beta2 >= float32(pi/2)`` (which exceeds pi/2) means the horizon exactly.
    method : {'auto', 'arc', 'paper', 'gauss', 'chebyshev'}
        ``'auto'``/``'arc'``: the arc-length kernel (:mod:`.arc`), relative error <= ``tol``.
        ``'paper'``: Tsumagari's adaptive program (:mod:`.paper`), aiming at 1e-3.
        ``'gauss'``: fixed ``order``-point Gauss-Legendre in phi; ``'chebyshev'``: the paper's C method
        with ``order`` Chebyshev points (:mod:`.baselines`).
    tol : float in [1e-8, 1e-2]
        Target relative error of ``'arc'``.
    check : bool
        Validate array arguments eagerly (evaluates them) and raise ``ValueError`` naming the
        first out-of-range parameter.
    chebyshev_precomputed : bool
        ``'chebyshev'`` only: fold interpolation and integration into precomputed weights (True)
        or compute the Chebyshev coefficients in the kernel, as Tanaka did (False).

    Returns
    -------
    Array of the input float type (``mitsuba.Float`` of the active variant for Python scalars).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if method in ("auto", "arc"):
        level(tol)  # validates tol
    _validate(n, alpha, beta1, beta2, check, integer_n=method != "arc" and method != "auto")
    T = float_type(alpha, beta1, beta2, n)
    alpha, beta1, beta2 = T(alpha), T(beta1), T(beta2)

    # Horizon: beta2 at (or, in float32, just above) pi/2 is exactly pi/2.
    hp = T(HALF_PI)
    horizon = beta2 >= hp
    corr = _half_pi_correction(T)
    dbeta = dr.maximum(beta2 - beta1 + dr.select(horizon, corr, 0), 0)

    if method in ("paper", "gauss", "chebyshev"):
        if _grad.any_grad(n, alpha, beta1, beta2):
            # AD would trace these programs' loops (no partials, no max_iterations hint)
            raise ParameterError(
                f"method={method!r} is not differentiable, but gradients are enabled on its "
                "inputs; use method='arc' or 'auto' (exact partials, docs/design.md §9)")
        nn = T(n) if not _is_scalar(n) else opaque(T, float(n))
        if method == "paper":
            return paper.L_paper(nn, alpha, beta1, beta2, dbeta, horizon)
        if method == "gauss":
            return baselines.L_gauss_phi(nn, alpha, beta1, beta2, dbeta, horizon, order)
        return baselines.L_chebyshev(nn, alpha, beta1, beta2, dbeta, horizon, order,
                                     precomputed=chebyshev_precomputed)

    if _grad.any_grad(n, alpha, beta1, beta2):
        # exact partials through a custom op: AD never traces the adaptive loop (docs/design.md §9)
        def fn(n1, alpha, beta1, beta2):
            args = _arc_args(T, alpha, beta1, beta2)
            value = arc_core(n1, *args[:-1], tol, horizon=args[-1])
            sigma, k, lam1, dlam, _, hz = args
            return value, _grad.beta_partials(n1, sigma, k, lam1, dlam, hz, tol)
        return _grad.linear_op(fn, T(_n_plus_1(T, n)), alpha, beta1, beta2)
    args = _arc_args(T, alpha, beta1, beta2)
    return arc_core(_n_plus_1(T, n), *args[:-1], tol, horizon=args[-1])


def _arc_args(T, alpha, beta1, beta2):
    """(sigma, k, lambda1, dlambda, dbeta, horizon) of the paper's (alpha, beta1, beta2)."""
    hp = T(HALF_PI)
    horizon = beta2 >= hp
    dbeta = dr.maximum(beta2 - beta1 + dr.select(horizon, _half_pi_correction(T), 0), 0)
    # alpha, beta1, beta2 and dbeta lie in [0, pi/2]: in Float32 sin and cos by the polynomial
    # without range reduction (1.5e-7 relative, against 1.2e-7 for Dr.Jit's sincos; L at tol 1e-5
    # takes 0.91-0.95x the time, docs/design.md §2.10, "The setup", item 5); Float64 is Dr.Jit's sincos
    sincos, sin = (sincos_arc, sin_arc) if POLY_ARGS else (dr.sincos, dr.sin)
    sigma, k = sincos(alpha)
    sigma = dr.minimum(sigma, 1)  # the polynomial's sin(pi/2) is 1 + 1 ulp
    sb1, cb1 = sincos(beta1)
    cb1 = dr.maximum(cb1, 0)  # cos(float32(pi/2)) < 0
    sb2, cb2 = sincos(beta2)
    cb2 = dr.select(horizon, 0, dr.maximum(cb2, 0))
    sb2 = dr.select(horizon, 1, sb2)
    sin_dbeta = dr.select(horizon, cb1, sin(dbeta))
    # both arguments >= 0: the first-quadrant atan2 (one polynomial, ~1.5e-7 in float32; values
    # only: AD reaches L through the custom op of grad.linear_op, never through this)
    lam1 = atan2_q1(sigma * sb1, cb1)
    # at the horizon this is atan2(cos beta1, sigma sin beta1) = pi/2 - lam1 without the rounding
    # of pi/2 - lam1 (which in float32 loses a short interval below the horizon)
    dlam = atan2_q1(sigma * sin_dbeta, cb1 * cb2 + sigma * sigma * sb1 * sb2)
    return sigma, dr.maximum(k, 0), lam1, dlam, dbeta, horizon


def _half_pi_correction(T):
    """pi/2 minus pi/2 rounded to T's precision (negative in float32)."""
    import numpy as np
    f = np.float32 if dr.type_v(T) == dr.VarType.Float32 else np.float64
    return float(np.float64(HALF_PI) - np.float64(f(HALF_PI)))


def L_arc(n, sin_alpha, lambda1, lambda2, tol=1e-5, check=False):
    """L from geometric quantities: ``sigma * int_{lambda1}^{lambda2} S_m(D) dlambda`` (see :mod:`.arc`).

    ``sin_alpha`` = |A . m_e| for the edge's great-circle normal m_e, and ``lambda1 <= lambda2`` the
    arc positions of the interval's ends measured from the edge's foot point (the point nearest the
    axis A), so the renderer never needs the angles phi. ``lambda2 >= pi/2`` (in the working
    precision) is the horizon exactly. Same result as ``L(n, asin(sin_alpha), beta1, beta2)`` with
    tan(beta) = tan(lambda) / sin_alpha.
    """
    level(tol)
    _check_scalar("n", n, 1, math.inf, "a number >= 1")
    _check_scalar("sin_alpha", sin_alpha, 0, 1, "in [0, 1]")
    _check_scalar("lambda1", lambda1, 0, HALF_PI, "in [0, pi/2]")
    _check_scalar("lambda2", lambda2, 0, HALF_PI, "in [0, pi/2]")
    if _is_scalar(lambda1) and _is_scalar(lambda2) and lambda1 > lambda2:
        _fail("lambda1", "<= lambda2", f"lambda1={lambda1!r} > lambda2={lambda2!r}")
    T = float_type(sin_alpha, lambda1, lambda2, n)
    sigma, lam1, lam2 = T(sin_alpha), T(lambda1), T(lambda2)
    if check:
        hp = T(HALF_PI)
        _check_array("sin_alpha", sigma, ~((sigma >= 0) & (sigma <= 1)), "in [0, 1]")
        _check_array("lambda1", lam1, ~((lam1 >= 0) & (lam1 <= hp)), "in [0, pi/2]")
        _check_array("lambda2", lam2, ~((lam2 >= lam1) & (lam2 <= hp)), "in [lambda1, pi/2]")
        if dr.is_array_v(n):
            _check_array("n", n, ~(T(n) >= 1), "a number >= 1")
    n1 = _n_plus_1(T, n)
    if _grad.any_grad(n, sigma, lam1, lam2):
        # exact partials through a custom op: AD never traces the adaptive loop (docs/design.md §9)
        def fn(n1, sigma, lam1, lam2):
            k, dlam, horizon = _arc_setup(T, sigma, lam1, lam2)
            value = arc_core(n1, sigma, k, lam1, dlam, None, tol, horizon=horizon)
            return value, _grad.arc_partials(n1, sigma, k, lam1, dlam, horizon, tol)
        return _grad.linear_op(fn, T(n1), sigma, lam1, lam2)
    k, dlam, horizon = _arc_setup(T, sigma, lam1, lam2)
    return arc_core(n1, sigma, k, lam1, dlam, None, tol, horizon=horizon)


def _arc_setup(T, sigma, lam1, lam2):
    """k, dlambda and the horizon mask of L_arc's arguments."""
    k = dr.sqrt(dr.maximum((1 - sigma) * (1 + sigma), 0))
    # lambda2 >= pi/2 in T is exactly pi/2: correct for pi/2 rounded to T (as L does for beta2)
    horizon = lam2 >= T(HALF_PI)
    dlam = dr.maximum(lam2 - lam1 + dr.select(horizon, _half_pi_correction(T), 0), 0)
    return k, dlam, horizon
