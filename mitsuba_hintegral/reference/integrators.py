"""Integrators for references and renders, given by plugin name, ``mi.load_dict`` dict or object."""
from ..errors import SceneError, mitsuba_message

__all__ = ["DEPTH_INTEGRATORS", "integrator_spec", "make_integrator"]

#: Integrators that take ``max_depth`` when given by name.
DEPTH_INTEGRATORS = {"path", "volpath", "volpathmis", "prb", "prb_basic", "direct_projective",
                     "prb_projective", "ptracer"}


def integrator_spec(integrator, max_depth):
    """(dict for mi.load_dict or None, label) for an integrator given by name or dict."""
    if isinstance(integrator, str):
        spec = {"type": integrator}
        if integrator in DEPTH_INTEGRATORS and max_depth is not None:
            spec["max_depth"] = int(max_depth)
    elif isinstance(integrator, dict):
        spec = dict(integrator)
        if "type" not in spec:
            raise SceneError(f"integrator dict needs a 'type': {integrator!r}")
    else:
        return None, type(integrator).__name__
    params = ", ".join(f"{k}={v}" for k, v in spec.items() if k != "type")
    return spec, f"{spec['type']}({params})" if params else str(spec["type"])


def make_integrator(integrator="path", max_depth=2):
    """An ``mi.Integrator``: from a plugin name (``'path'`` gets ``max_depth``, ``'hintegral'``
    is this package's analytic integrator), a ``mi.load_dict`` dict, or an integrator object
    (returned as is). Raises :class:`SceneError` with Mitsuba's message for unknown plugins or
    bad parameters."""
    import mitsuba as mi

    spec, _ = integrator_spec(integrator, max_depth)
    if spec is None:
        return integrator
    try:
        return mi.load_dict(spec)
    except (RuntimeError, ValueError, TypeError) as e:
        raise SceneError(f"integrator {spec['type']!r}: {mitsuba_message(e)}") from None

