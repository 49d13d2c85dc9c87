"""mitsuba-hintegral: analytic polygonal area-light shading (Tanaka-Takahashi H-integral) for Mitsuba 3."""
from .kernel import L, L_arc

__version__ = "0.1.0"
__all__ = ["L", "L_arc", "__version__"]
