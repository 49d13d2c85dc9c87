"""The H-integral kernel: pure Dr.Jit math, no scene objects.

``L(n, alpha, beta1, beta2)`` is eq. (1) of Tsumagari's note; ``L_arc`` the same integral from
arc-length quantities (what the renderer has). See :mod:`.arc`, :mod:`.paper`, :mod:`.baselines`.
"""
from .api import L, L_arc, METHODS
from .arc import S, TOL_MIN, TOL_MAX

__all__ = ["L", "L_arc", "METHODS", "S", "TOL_MIN", "TOL_MAX"]
