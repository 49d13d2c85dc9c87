"""The scene-loader workaround (render/loader.py): distinct ttarea nodes, and sequential loading
for scenes that instantiate this package's plugins (includes followed), on Mitsuba 3.9.x."""
import mitsuba as mi
import pytest

from mitsuba_hintegral.render import loader

from helpers import paths


@pytest.fixture
def recorder(monkeypatch):
    calls = []
    for name in ("load_file", "load_string", "load_dict"):
        monkeypatch.setitem(loader._mitsuba, name,
                            lambda *args, _n=name, **kw: calls.append((_n, args, kw)))
    return calls


def test_scenes_with_our_plugins_load_sequentially(recorder):
    mi.load_file(paths.scene("plane_rect"))
    mi.load_file(paths.STOCK_SCENE)  # stock plugins only
    mi.load_file(paths.scene("plane_rect"), parallel=True)
    mi.load_string("<scene version='3.0.0'><bsdf type='ttphong'/></scene>")
    mi.load_dict({"type": "scene", "s": {"type": "rectangle", "bsdf": {"type": "ttphong"}}})
    mi.load_dict({"type": "scene", "s": {"type": "rectangle"}})
    parallel = [args[1] for _, args, _ in recorder]
    assert parallel == [False, True, True, False, False, True]


# --------------------------------------------------------------------------------------------
# Sequential loading decided on what the scene instantiates, includes followed


SENSOR = """<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="4"/>
<integer name="height" value="4"/></film></sensor>"""
LIGHT = """<scene version="3.0.0"><shape type="rectangle">
<emitter type="$light"><rgb name="radiance" value="1"/></emitter></shape></scene>"""


@pytest.fixture
def spy(monkeypatch):
    """Records the ``parallel`` argument each Mitsuba loader receives, then really loads."""
    calls = []
    for name in ("load_file", "load_string"):
        real = loader._mitsuba[name]

        def wrapped(what, parallel, optimize, *args, _real=real, **kwargs):
            calls.append(parallel)
            return _real(what, parallel, optimize, *args, **kwargs)
        monkeypatch.setitem(loader._mitsuba, name, wrapped)
    return calls


def _write_include_scenes(tmp_path):
    """main.xml includes parts/mid.xml, which includes light.xml (relative to parts/), whose
    emitter type is the $light default of main.xml: 'ttarea'."""
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "light.xml").write_text(LIGHT)
    (tmp_path / "parts" / "mid.xml").write_text(
        '<scene version="3.0.0"><include filename="light.xml"/></scene>')
    main = tmp_path / "main.xml"
    main.write_text(f'<scene version="3.0.0"><default name="light" value="ttarea"/>{SENSOR}'
                    f'<include filename="parts/mid.xml"/></scene>')
    return main


def test_plugins_arriving_through_include_load_sequentially(tmp_path, spy, clean):
    main = _write_include_scenes(tmp_path)
    scene = mi.load_file(str(main))
    assert [type(e).__name__ for e in scene.emitters()] == ["TTAreaEmitter"]
    scene = mi.load_file(str(main), light="area")  # the call's parameter wins: stock plugins only
    assert [e.class_name() for e in scene.emitters()] == ["AreaLight"]
    del scene
    assert spy == [False, True]


def test_loader_decides_on_instantiated_types_not_text(tmp_path, spy, clean):
    # Our plugin's name in a comment or a string value instantiates nothing of ours.
    (tmp_path / "mention.xml").write_text(
        f'<scene version="3.0.0"><!-- "ttarea" --> {SENSOR}'
        f'<shape type="rectangle" id="ttphong"/></scene>')
    mi.load_file(str(tmp_path / "mention.xml"))
    # Undecidable: an include that does not exist -> sequential (Mitsuba reports the error).
    (tmp_path / "missing.xml").write_text(
        '<scene version="3.0.0"><include filename="nowhere.xml"/></scene>')
    with pytest.raises(RuntimeError):
        mi.load_file(str(tmp_path / "missing.xml"))
    mi.load_string(f'<scene version="3.0.0"><default name="b" value="ttphong"/>{SENSOR}'
                   f'<bsdf type="$b"/></scene>')
    assert spy == [True, False, False]


def test_sequential_loading_is_gated_on_the_measured_version(tmp_path, spy, monkeypatch, clean):
    main = _write_include_scenes(tmp_path)
    monkeypatch.setattr(loader, "SEQUENTIAL_VERSIONS", ("3.99.",))
    mi.load_file(str(main))
    monkeypatch.setattr(loader, "SEQUENTIAL_VERSIONS", (mi.__version__[:4],))
    mi.load_file(str(main))
    assert mi.__version__.startswith("3.9.") and spy == [True, False]
