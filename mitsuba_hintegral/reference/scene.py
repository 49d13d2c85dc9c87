"""Scene loading for references and renders: the variant, the scene file, its film, its hash.

Every function raises :class:`~mitsuba_hintegral.errors.SceneError` (one line, Mitsuba's message
cleaned by :func:`~mitsuba_hintegral.errors.mitsuba_message`) for what a user can get wrong: a
missing file, XML errors, unknown plugins, bad parameter values, an unusable film.

Mitsuba notes: ``mi.render(scene, spp=N)`` permanently sets the sensor sampler's sample count to
``N`` (read the scene's own count first, as :func:`scene_spp` does).
"""
import hashlib
import os
import xml.etree.ElementTree as ET

from ..errors import SceneError, mitsuba_message

__all__ = [
    "DEFAULT_VARIANT", "set_variant", "check_scene_file", "load_scene", "set_resolution", "film_size", "scene_spp",
    "scene_sha256", "scene_assets", "assets_sha256", "check_box_filter",
]

DEFAULT_VARIANT = "llvm_ad_rgb"


def set_variant(variant=None):
    """Make ``variant`` active (default: keep the active one, else :data:`DEFAULT_VARIANT`).

    Then make sure this package's plugins are registered for it (the package registers them from
    a variant callback; importing it here covers the case where mitsuba was imported first).
    Returns the active variant's name. Raises :class:`SceneError` for an unknown variant.
    """
    import mitsuba as mi

    wanted = variant or mi.variant() or DEFAULT_VARIANT
    if mi.variant() != wanted:
        try:
            mi.set_variant(wanted)
        except (ImportError, AttributeError, RuntimeError) as e:
            raise SceneError(f"variant {wanted!r}: {mitsuba_message(e)}") from None
    import mitsuba_hintegral

    mitsuba_hintegral.register()
    return mi.variant()


def scene_sha256(path):
    """Hex SHA-256 of the scene file's bytes (files it references, meshes and textures, are not
    included)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_scene(path, resolution=None, params=None):
    """Load a Mitsuba XML scene file (this package's plugins available), optionally resized.

    ``resolution`` is ``(width, height)`` for the first sensor's film (see
    :func:`set_resolution`); ``params`` are ``$name`` substitutions for the file's
    ``<default>`` values (e.g. ``{'sampler': 'stratified'}`` for the shipped scenes). Raises :class:`SceneError` with Mitsuba's message on one line for a
    missing file, XML errors, unknown plugins or bad parameter values.
    """
    import mitsuba as mi

    path = os.fspath(path)
    check_scene_file(path)
    try:
        scene = mi.load_file(path, **(params or {}))
    except (RuntimeError, ValueError, TypeError) as e:
        message = mitsuba_message(e)
        raise SceneError(message if path in message else f"{path}: {message}") from None
    if not scene.sensors():
        raise SceneError(f"{path}: the scene has no sensor")
    if resolution is not None:
        set_resolution(scene, resolution)
    return scene


def check_scene_file(path, shown=None):
    """Raise :class:`SceneError` unless ``path`` is an existing file (named ``shown`` in the
    message, default ``path``)."""
    if not os.path.isfile(path):
        shown = os.fspath(shown if shown is not None else path)
        raise SceneError(f"{shown}: is a directory, not a scene file" if os.path.isdir(path)
                         else f"{shown}: no such file")


def set_resolution(scene, resolution, sensor=0):
    """Set the film of ``scene.sensors()[sensor]`` to ``resolution = (width, height)``, in place.

    Goes through ``mi.traverse`` (``film.size``, ``film.crop_size``, ``film.crop_offset``); the
    camera keeps its field of view along its ``fov_axis``, exactly as if the XML had said that
    size (checked bit-identical for a perspective camera).
    """
    import mitsuba as mi

    width, height = (int(v) for v in resolution)
    if width < 1 or height < 1:
        raise SceneError(f"resolution must be positive, got {width}x{height}")
    params = mi.traverse(scene.sensors()[sensor])
    if "film.size" not in params:
        raise SceneError("the sensor's film has no adjustable size")
    params["film.size"] = mi.ScalarVector2u(width, height)
    params["film.crop_size"] = mi.ScalarVector2u(width, height)
    if "film.crop_offset" in params:
        params["film.crop_offset"] = mi.ScalarPoint2u(0, 0)
    params.update()


def scene_spp(scene, sensor=0):
    """The sample count of the sensor's sampler (the scene's own spp, unless ``mi.render`` with
    ``spp=`` already overwrote it)."""
    return int(scene.sensors()[sensor].sampler().sample_count())


def film_size(scene, sensor=0):
    """``(width, height)`` of the sensor's film (its crop size)."""
    w, h = scene.sensors()[sensor].film().crop_size()
    return int(w), int(h)


def scene_assets(path):
    """Files a scene file names (``filename`` properties, ``<include>``), recursively: a sorted
    list of absolute paths that exist. ``$name`` substitutions cannot be resolved and are
    skipped, as are files that do not exist (Mitsuba reports those when it loads the scene)."""
    found, todo, seen = set(), [os.path.abspath(os.fspath(path))], set()
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        try:
            root = ET.parse(current).getroot()
        except (ET.ParseError, OSError):
            continue
        base = os.path.dirname(current)
        for el in root.iter():
            name = None
            if el.tag == "include" or el.get("name") == "filename":
                name = el.get("filename") if el.tag == "include" else el.get("value")
            if not name or "$" in name:
                continue
            target = os.path.normpath(os.path.join(base, name))
            if os.path.isfile(target):
                found.add(target)
                if el.tag == "include" or target.endswith(".xml"):
                    todo.append(target)
    return sorted(found)


def assets_sha256(path):
    """SHA-256 over (name relative to the scene, SHA-256) of every file in :func:`scene_assets`;
    the empty-string hash when the scene names no files."""
    base = os.path.dirname(os.path.abspath(os.fspath(path)))
    h = hashlib.sha256()
    for asset in scene_assets(path):
        digest = hashlib.sha256()
        with open(asset, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        h.update(f"{os.path.relpath(asset, base)}\0{digest.hexdigest()}\n".encode())
    return h.hexdigest()


def check_box_filter(scene, sensor=0):
    """Raise :class:`SceneError` unless the sensor's film uses a ``box`` filter of radius 0.5."""
    rfilter = scene.sensors()[sensor].film().rfilter()
    name = rfilter.class_name() if hasattr(rfilter, "class_name") else type(rfilter).__name__
    if name != "BoxFilter" or abs(rfilter.radius() - 0.5) > 1e-6:
        raise SceneError(
            f"per-pixel variance needs the film's rfilter to be 'box' (radius 0.5), the scene "
            f"uses {name} (radius {rfilter.radius():g}); add <rfilter type=\"box\"/> to the film")
    return name

