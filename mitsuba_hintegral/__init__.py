"""mitsuba-hintegral: analytic polygonal area-light shading (Tanaka-Takahashi H-integral) for Mitsuba 3.

``import mitsuba_hintegral`` after ``mi.set_variant(...)`` (a JIT variant: ``llvm_ad_rgb``,
``cuda_ad_rgb``, ...) registers the plugins ``ttphong``, ``ttarea`` and ``hintegral``; they are
registered again whenever the variant changes.
"""
from .kernel import L, L_arc

__version__ = "0.1.0"
__all__ = ["L", "L_arc", "lobe_integral", "register", "__version__"]


def __getattr__(name):
    # geometry imports mitsuba; keep ``import mitsuba_hintegral.kernel`` light.
    if name == "lobe_integral":
        from .render.geometry import lobe_integral
        return lobe_integral
    raise AttributeError(name)


def register():
    """Register the plugins for the active variant (done automatically on import)."""
    from .render import plugins

    plugins.install()


register()
