"""Mitsuba 3.9.1 scene-loader workarounds for Python plugins (docs/design.md §5).

``install()`` (called by :func:`mitsuba_hintegral.register`) replaces
``mi.load_dict``, ``mi.load_file`` and ``mi.load_string`` with the functions of this module;
everything not described below is passed through to Mitsuba's own functions unchanged.
"""
import os
import re
import xml.etree.ElementTree as ET

import mitsuba as mi

from .plugins import PLUGINS

# --- Working around two Mitsuba 3.9.1 scene-loader problems with Python plugins ------------------
# 1. ``mi.load_dict`` merges equivalent scene nodes; it spares emitters and shapes, but it cannot
#    tell that a Python plugin is an emitter (PluginManager.plugin_type() is Unknown for them), so
#    two identical ``ttarea`` dicts became one emitter shared by two shapes ("An endpoint can be
#    only be attached to a single shape"). ``load_dict`` below gives each ``ttarea`` node a distinct
#    ``hintegral_instance`` property (the emitter accepts and ignores it) on a copy of the dict.
# 2. The parallel scene loader intermittently corrupts memory while Python plugin constructors run
#    (upstream mitsuba3 issue #457; measured on Mitsuba 3.9.1: 15 of 170 fresh-process loads of
#    scenes/plane_rect.xml failed with std::bad_alloc or "basic_string::_M_create" while
#    instantiating a C++ rectangle or film, 0 of 70 with parallel=False; docs/design.md §5).
#    Scenes that instantiate one of this package's plugins therefore load with parallel=False
#    unless the caller asks for ``parallel=True``; other scenes load as before. "Instantiate" is
#    decided on the scene itself, not on its text: every element's ``type`` (with ``$name``
#    resolved from the call's parameters and the file's ``<default>`` values) in the file and in
#    every file it ``<include>``s, recursively, resolved as Mitsuba does (relative to the including
#    file, then Mitsuba's file resolver). Where that cannot be decided (a file that does not parse,
#    a missing include, an unresolved ``$name``) the scene loads sequentially: the safe side. The
#    workaround is gated on Mitsuba 3.9.x, where it was measured (SEQUENTIAL_VERSIONS).
INSTANCE_KEY = "hintegral_instance"
OUR_PLUGINS = tuple(name for name, _, _ in PLUGINS)
#: Mitsuba versions (prefixes) whose parallel loader is avoided for scenes using our plugins.
SEQUENTIAL_VERSIONS = ("3.9.",)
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


class _Undecided(Exception):
    """The scene's plugins cannot be determined from its XML (load it sequentially)."""


def _substitute(text, params):
    def value(m):
        if m.group(1) not in params:
            raise _Undecided(f"${m.group(1)}")
        return str(params[m.group(1)])
    return re.sub(r"\$([A-Za-z_][A-Za-z0-9_]*)", value, text)


def _resolve(name, base):
    """The file an ``<include filename=name>`` in a file in folder ``base`` (None: a string)
    loads: relative to ``base``, else through Mitsuba's file resolver; ``None`` if not found."""
    if base is not None and os.path.isfile(os.path.join(base, name)):
        return os.path.normpath(os.path.join(base, name))
    found = str(mi.file_resolver().resolve(name))
    return found if os.path.isfile(found) else None


def _xml_types(text, base, params, seen):
    """Every plugin type the XML ``text`` (a file in folder ``base``) and its includes name."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise _Undecided(str(e)) from None
    params = dict(params)
    for el in root.iter("default"):  # the call's parameters take precedence
        if el.get("name") is not None:
            params.setdefault(el.get("name"), el.get("value", ""))
    types = set()
    for el in root.iter():
        if el.get("type") is not None:
            types.add(_substitute(el.get("type"), params))
        if el.tag == "include":
            path = _resolve(_substitute(el.get("filename", ""), params), base)
            if path is None:
                raise _Undecided(el.get("filename"))
            if path not in seen:
                seen.add(path)
                with open(path, "r", errors="replace") as f:
                    types |= _xml_types(f.read(), os.path.dirname(path), params, seen)
    return types


def scene_uses_ours(text, base=None, params=None):
    """Whether the scene XML ``text`` (a file in folder ``base``, or a string: ``None``) or a file
    it includes instantiates one of this package's plugins; ``None`` when that cannot be
    decided (see the comment above)."""
    try:
        return bool(_xml_types(text, base, params or {}, set()) & set(OUR_PLUGINS))
    except (_Undecided, OSError):
        return None


def _sequential_here():
    return mi.__version__.startswith(SEQUENTIAL_VERSIONS)


def _parallel_for(uses_ours):
    """The ``parallel`` argument for a scene that does (True), does not (False) or may (None) use
    this package's plugins."""
    return not (_sequential_here() and uses_ours is not False)


def load_dict(dict, parallel=None, optimize=True):
    """``mitsuba.load_dict`` with distinct ``ttarea`` nodes, sequential for scenes using this
    package's plugins unless ``parallel=True`` (see the comment above)."""
    if parallel is None:
        parallel = _parallel_for(_dict_uses_ours(dict))
    return _mitsuba["load_dict"](_tag_emitters(dict, [0]), parallel, optimize)


def load_file(path, parallel=None, optimize=True, **kwargs):
    """``mitsuba.load_file``, sequential for scenes using this package's plugins (also through
    ``<include>``) unless ``parallel=True`` (see the comment above)."""
    if parallel is None:
        try:
            with open(path, "r", errors="replace") as f:
                text = f.read()
        except OSError:
            parallel = True  # let Mitsuba report the missing file
        else:
            base = os.path.dirname(os.path.abspath(os.fspath(path)))
            parallel = _parallel_for(scene_uses_ours(text, base, kwargs))
    return _mitsuba["load_file"](path, parallel, optimize, **kwargs)


def load_string(value, parallel=None, optimize=True, **kwargs):
    """``mitsuba.load_string``, sequential for scenes using this package's plugins (also through
    ``<include>``) unless ``parallel=True`` (see the comment above)."""
    if parallel is None:
        parallel = _parallel_for(scene_uses_ours(value, None, kwargs))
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
