"""Which scenes the analytic ``hintegral`` integrator accepts, and the lights it integrates.

Lights: ``ttarea`` and stock ``area`` emitters of constant radiance on ``rectangle`` shapes and
triangle meshes (:func:`light_shapes`; their faces become boundary loops and the edge buffer in
:mod:`.edge_topology`); any other emitter is a :class:`~mitsuba_hintegral.errors.SceneError`
naming the object. BSDFs: ``ttphong``, stock ``diffuse`` and ``twosided`` wrappers of them are
shaded analytically; any other BSDF is accepted and shaded by Monte Carlo direct lighting
(:func:`check_bsdfs` lists them, :mod:`.fallback` shades them).
"""
import re

import mitsuba as mi

from ..errors import SceneError
from .emitter import emitted_radiance
from .plugins import plugin_class

__all__ = ["light_shapes", "emitting_shapes", "check_bsdfs"]


def _name(obj):
    i = obj.id()
    return f"{obj.class_name()}" + (f" '{i}'" if i else "")


def _is_plugin(obj, name):
    return isinstance(obj, plugin_class(name))


def _area_radiance(emitter):
    """Constant RGB radiance of a stock 'area' emitter; a textured one is an error (a bitmap or
    procedural texture by its parameters, anything else by differing values, see
    :func:`mitsuba_hintegral.render.emitter.emitted_radiance`)."""
    keys = [k for k in mi.traverse(emitter).keys() if k.startswith("radiance.")]
    rgb, varies = emitted_radiance(emitter)
    if varies or any(k.endswith(".data") or ".color" in k or "to_uv" in k for k in keys):
        raise SceneError(f"hintegral: emitter {_name(emitter)} has a textured radiance "
                         f"({', '.join(keys) or 'none'}); only a constant radiance can be integrated")
    return rgb


def _order_key(shape):
    b = shape.bbox()
    return (tuple(b.min), tuple(b.max), shape.vertex_count() if shape.is_mesh() else 0,
            shape.face_count() if shape.is_mesh() else 0, shape.id())


def emitting_shapes(scene):
    """The shapes that carry an emitter, in an order fixed by their geometry (bounding box, vertex
    and face counts, id). Mitsuba 3.9.1 returns ``scene.shapes()`` in a load-dependent order (two
    lights of one XML file swapped in 3 of 8 loads), which made the shadow term's light choice, and
    so a render with a fixed seed, differ from one process to the next (docs/design.md §5)."""
    return sorted((s for s in scene.shapes() if s.emitter() is not None), key=_order_key)


def light_shapes(scene):
    """The shapes of every light, each checked to be one the integrator supports (a ``ttarea``
    or a constant-radiance stock ``area`` emitter on a triangle mesh); errors for the rest.
    Their geometry becomes the edge buffer in :func:`mitsuba_hintegral.render.edge_topology.gather_edges`."""
    shapes = []
    for shape in emitting_shapes(scene):
        em = shape.emitter()
        if em.class_name() == "AreaLight":
            _area_radiance(em)   # raises for a textured radiance
        elif not _is_plugin(em, "ttarea"):
            raise SceneError(f"hintegral: emitter {_name(em)} is not supported (use 'ttarea' or 'area')")
        if not shape.is_mesh():
            raise SceneError(f"hintegral: the light on shape {_name(shape)} is not a triangle mesh; "
                             "use a 'rectangle' or a flat-shaded mesh (ply/obj)")
        shapes.append(shape)
    others = [e for e in scene.emitters() if not (e.flags() & mi.EmitterFlags.Surface)]
    if others or len(shapes) != len(scene.emitters()):
        bad = others[0] if others else None
        what = _name(bad) if bad is not None else "an emitter not attached to a shape"
        raise SceneError(f"hintegral: emitter {what} cannot be integrated analytically "
                         "(only area lights on rectangles and meshes)")
    return shapes


_ANALYTIC_BSDFS = ("SmoothDiffuse", "TTPhongBSDF")


def _analytic_bsdf(b):
    """Whether the integrator can shade BSDF ``b``: ttphong, diffuse, or twosided of those."""
    if _is_plugin(b, "ttphong") or b.class_name() == "SmoothDiffuse":
        return True
    if b.class_name() == "TwoSidedBRDF":  # its nested BSDFs, from its description
        inner = re.findall(r"brdf\[\d\] = (\w+)\[", str(b))
        return bool(inner) and all(name in _ANALYTIC_BSDFS for name in inner)
    return False


def check_bsdfs(scene):
    """The shapes' BSDFs that the integrator cannot shade analytically (each once, in shape order;
    empty when all are ``ttphong``, ``diffuse`` or ``twosided`` of those). They are shaded by Monte
    Carlo direct lighting (:mod:`.fallback`); no Mitsuba BSDF is an error any more: whatever
    ``bsdf.sample``/``eval_pdf`` implement, the fallback can use (docs/design.md §8.5)."""
    other, seen = [], set()
    for shape in scene.shapes():
        b = shape.bsdf()
        if b is None or id(b) in seen:
            continue
        seen.add(id(b))
        if not _analytic_bsdf(b):
            other.append(b)
    return other
