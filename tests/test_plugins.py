"""Registration and the scene-loader wrappers of plugins.py."""
import os

import mitsuba as mi
import pytest

from mitsuba_hintegral.render import loader, plugins

HERE = os.path.dirname(__file__)


@pytest.fixture
def recorder(monkeypatch):
    calls = []
    for name in ("load_file", "load_string", "load_dict"):
        monkeypatch.setitem(loader._mitsuba, name,
                            lambda *args, _n=name, **kw: calls.append((_n, args, kw)))
    return calls


def test_scenes_with_our_plugins_load_sequentially(recorder):
    mi.load_file(os.path.join(HERE, "..", "scenes", "plane_rect.xml"))
    mi.load_file(os.path.join(HERE, "scenes", "stock_quad.xml"))  # stock plugins only
    mi.load_file(os.path.join(HERE, "..", "scenes", "plane_rect.xml"), parallel=True)
    mi.load_string("<scene version='3.0.0'><bsdf type='ttphong'/></scene>")
    mi.load_dict({"type": "scene", "s": {"type": "rectangle", "bsdf": {"type": "ttphong"}}})
    mi.load_dict({"type": "scene", "s": {"type": "rectangle"}})
    parallel = [args[1] for _, args, _ in recorder]
    assert parallel == [False, True, True, False, False, True]


def test_plugins_are_registered_once_per_variant():
    assert plugins.register() is True
    assert mi.variant() in plugins._registered
    assert mi.load_dict({"type": "ttphong"}).class_name()  # still loadable
