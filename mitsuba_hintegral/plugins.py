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


def register(variant=None):
    """Register all plugins for the active variant (JIT variants only; scalar ones are skipped)."""
    variant = variant or mi.variant()
    if variant is None or not (variant.startswith("llvm_") or variant.startswith("cuda_")):
        return False
    for name, module, fn in PLUGINS:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:  # plugin not written yet
            if e.name == module:
                continue
            raise
        cls = plugin_class(name, variant)
        getattr(mi, fn)(name, lambda props, _cls=cls: _cls(props))
    return True


def _variant_callback(old, new):
    if new is not None:
        register(new)


# --- Mitsuba 3.9.1's dict parser and identical Python emitter dicts ------------------------------
# ``mi.load_dict`` merges equivalent scene nodes; it spares emitters and shapes, but it cannot tell
# that a Python plugin is an emitter (PluginManager.plugin_type() is Unknown for them), so two
# identical ``ttarea`` dicts became one emitter shared by two shapes ("An endpoint can be only be
# attached to a single shape"). ``load_dict`` below gives each ``ttarea`` node of the dict a
# distinct ``hintegral_instance`` property (the emitter accepts and ignores it) on a copy of the
# dict, then calls Mitsuba's own function; nothing else changes.
INSTANCE_KEY = "hintegral_instance"
_mitsuba_load_dict = None


def _tag_emitters(node, counter):
    if not isinstance(node, dict):
        return node
    out = {k: _tag_emitters(v, counter) for k, v in node.items()}
    if out.get("type") == "ttarea" and INSTANCE_KEY not in out:
        counter[0] += 1
        out[INSTANCE_KEY] = counter[0]
    return out


def load_dict(dict, parallel=True, optimize=True):
    """``mitsuba.load_dict`` with distinct ``ttarea`` nodes (see the comment above)."""
    return _mitsuba_load_dict(_tag_emitters(dict, [0]), parallel, optimize)


load_dict.__doc__ += "\n\n" + (mi.load_dict.__doc__ or "")

_installed = False


def install():
    """Register for the active variant now and for every variant set later."""
    global _installed, _mitsuba_load_dict
    if not _installed:
        mi.detail.add_variant_callback(_variant_callback)
        _mitsuba_load_dict = mi.load_dict
        mi.load_dict = load_dict
        _installed = True
    if mi.variant() is not None:
        register()
