"""Mitsuba 3.9.1 scene-loader workarounds for Python plugins (docs/design.md §5).

``install()`` (called by :func:`mitsuba_hintegral.render.plugins.install`) replaces
``mi.load_dict``, ``mi.load_file`` and ``mi.load_string`` with the functions of this module;
everything not described below is passed through to Mitsuba's own functions unchanged.
"""
import mitsuba as mi

from .plugins import PLUGINS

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


def install():
    """Replace ``mi.load_dict``/``load_file``/``load_string`` with the functions above (once)."""
    if _mitsuba:
        return
    for f in (load_dict, load_file, load_string):
        _mitsuba[f.__name__] = getattr(mi, f.__name__)
        setattr(mi, f.__name__, f)
