"""mitsuba-hintegral: analytic polygonal area-light shading (Tanaka-Takahashi H-integral) for Mitsuba 3.

``import mitsuba_hintegral`` after ``mi.set_variant(...)`` (a JIT variant: ``llvm_ad_rgb``,
``cuda_ad_rgb``, ...) registers the plugins ``ttphong``, ``ttarea`` and ``hintegral``; they are
registered again whenever the variant changes.
"""
from .kernel import L, L_arc
from .render import loader, plugins
from .render.geometry import lobe_integral

__version__ = "0.1.0"
__all__ = ["L", "L_arc", "lobe_integral", "register", "__version__"]


def register():
    """Register the plugins for the active variant and for every variant set later, and install
    the scene-loader workaround (:mod:`.render.loader`); done automatically on import."""
    plugins.install()
    loader.install()


register()
