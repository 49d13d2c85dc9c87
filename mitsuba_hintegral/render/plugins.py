"""Plugin registration: ``ttphong`` (BSDF), ``ttarea`` (emitter), ``hintegral`` (integrator).

Mitsuba registers plugins per variant and a Python plugin class must derive from the active
variant's base classes, so each plugin module exposes ``define()`` which builds its class for the
current variant (called after ``mi.set_variant``), and registration is repeated from a variant
callback (docs/design.md §5). The scene-loader workaround is :mod:`.loader`, which reads
:data:`PLUGINS` (both are installed by :func:`mitsuba_hintegral.register`).

The plugin modules are named in :data:`PLUGINS`, not imported: :func:`plugin_class` imports one
when its class is first needed, so that this module imports none of the renderer and the modules
that ask for a plugin class (:mod:`.scene_support`) can import it.
"""
import importlib

import mitsuba as mi

# (plugin name, module, mitsuba registration function name)
PLUGINS = (
    ("ttphong", "mitsuba_hintegral.render.bsdf", "register_bsdf"),
    ("ttarea", "mitsuba_hintegral.render.emitter", "register_emitter"),
    ("hintegral", "mitsuba_hintegral.render.integrator", "register_integrator"),
)

_classes = {}  # (plugin name, variant) -> class


def plugin_class(name, variant=None):
    """The plugin class ``name`` for ``variant`` (default: the active one), defining it if needed."""
    variant = variant or mi.variant()
    key = (name, variant)
    if key not in _classes:
        for pname, module, _ in PLUGINS:
            if pname == name:
                _classes[key] = importlib.import_module(module).define()
                break
        else:
            raise KeyError(f"unknown plugin {name!r}")
    return _classes[key]


_registered = set()  # variants whose plugins are registered


def register(variant=None):
    """Register all plugins for the active variant (JIT variants only; scalar ones are skipped).

    Once per variant: registering a plugin again replaces its constructor in Mitsuba's plugin
    manager, and doing so while scenes may still be built from the old one corrupted memory in
    Mitsuba 3.9.1's parallel scene loader (seen as random std::bad_alloc / basic_string errors).
    """
    variant = variant or mi.variant()
    if variant is None or not (variant.startswith("llvm_") or variant.startswith("cuda_")):
        return False
    if variant in _registered:
        return True
    for name, module, fn in PLUGINS:
        cls = plugin_class(name, variant)
        getattr(mi, fn)(name, lambda props, _cls=cls: _cls(props))
    _registered.add(variant)
    return True


def _variant_callback(old, new):
    if new is not None:
        register(new)


_installed = False


def install():
    """Register for the active variant now and for every variant set later."""
    global _installed
    if not _installed:
        mi.detail.add_variant_callback(_variant_callback)
        _installed = True
    if mi.variant() is not None:
        register()
