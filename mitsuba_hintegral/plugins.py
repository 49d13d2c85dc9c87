"""Plugin registration: ``ttphong`` (BSDF), ``ttarea`` (emitter), ``hintegral`` (integrator).

Mitsuba registers plugins per variant and a Python plugin class must derive from the active
variant's base classes, so each plugin module exposes ``define()`` which builds its class for the
current variant (called after ``mi.set_variant``), and registration is repeated from a variant
callback (DESIGN.md section 4).
"""
import importlib

import mitsuba as mi

# (plugin name, module, mitsuba registration function name)
PLUGINS = (
    ("ttphong", "mitsuba_hintegral.bsdf", "register_bsdf"),
    ("ttarea", "mitsuba_hintegral.emitter", "register_emitter"),
    ("hintegral", "mitsuba_hintegral.integrator", "register_integrator"),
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


# --- Working around two Mitsuba 3.9.1 scene-loader problems with Python plugins ------------------
# 1. ``mi.load_dict`` merges equivalent scene nodes; it spares emitters and shapes, but it cannot
#    tell that a Python plugin is an emitter (PluginManager.plugin_type() is Unknown for them), so
#    two identical ``ttarea`` dicts became one emitter shared by two shapes ("An endpoint can be
#    only be attached to a single shape"). ``load_dict`` below gives each ``ttarea`` node a distinct
#    ``hintegral_instance`` property (the emitter accepts and ignores it) on a copy of the dict.
# 2. The parallel scene loader intermittently corrupts memory while Python plugin constructors run
#    (measured: 15 of 170 fresh-process loads of scenes/plane_rect.xml failed with std::bad_alloc or
#    "basic_string::_M_create" while instantiating a C++ rectangle or film; 0 of 70 with
#    parallel=False). Scenes that use this package's plugins therefore load with parallel=False
#    unless the caller asks for ``parallel=True``; other scenes load as before.
# Everything else is passed through to Mitsuba's own functions unchanged.
INSTANCE_KEY = "hintegral_instance"
OUR_PLUGINS = tuple(name for name, _, _ in PLUGINS)
_mitsuba = {}


def _tag_emitters(node, counter):
    if not isinstance(node, dict):
        return node
    out = {k: _tag_emitters(v, counter) for k, v in node.items()}
    if out.get("type") == "ttarea" and INSTANCE_KEY not in out:
        counter[0] += 1
        out[INSTANCE_KEY] = counter[0]
    return out


def _dict_uses_ours(node):
    if not isinstance(node, dict):
        return False
    return node.get("type") in OUR_PLUGINS or any(_dict_uses_ours(v) for v in node.values())


def _text_uses_ours(text):
    return any(f'"{p}"' in text or f"'{p}'" in text for p in OUR_PLUGINS)


def load_dict(dict, parallel=None, optimize=True):
    """``mitsuba.load_dict`` with distinct ``ttarea`` nodes, sequential for scenes using this
    package's plugins unless ``parallel=True`` (see the comment above)."""
    if parallel is None:
        parallel = not _dict_uses_ours(dict)
    return _mitsuba["load_dict"](_tag_emitters(dict, [0]), parallel, optimize)


def load_file(path, parallel=None, optimize=True, **kwargs):
    """``mitsuba.load_file``, sequential for scenes using this package's plugins unless
    ``parallel=True`` (see the comment above)."""
    if parallel is None:
        try:
            with open(path, "r", errors="ignore") as f:
                parallel = not _text_uses_ours(f.read())
        except OSError:
            parallel = True  # let Mitsuba report the missing file
    return _mitsuba["load_file"](path, parallel, optimize, **kwargs)


def load_string(value, parallel=None, optimize=True, **kwargs):
    """``mitsuba.load_string``, sequential for scenes using this package's plugins unless
    ``parallel=True`` (see the comment above)."""
    if parallel is None:
        parallel = not _text_uses_ours(value)
    return _mitsuba["load_string"](value, parallel, optimize, **kwargs)


for _f in (load_dict, load_file, load_string):
    _f.__doc__ += "\n\n" + (getattr(mi, _f.__name__).__doc__ or "")

_installed = False


def install():
    """Register for the active variant now and for every variant set later."""
    global _installed
    if not _installed:
        mi.detail.add_variant_callback(_variant_callback)
        for f in (load_dict, load_file, load_string):
            _mitsuba[f.__name__] = getattr(mi, f.__name__)
            setattr(mi, f.__name__, f)
        _installed = True
    if mi.variant() is not None:
        register()
