"""The ttarea emitter renders like Mitsuba's own 'area' emitter, and rejects what it cannot do."""
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers.paths import SCENES


def scene_dict(emitter_type, light_shape="rectangle"):
    if light_shape == "rectangle":
        light = {"type": "rectangle"}
    else:
        light = {"type": "ply", "filename": os.path.join(SCENES, "meshes", "star.ply"), "face_normals": True}
    light["to_world"] = mi.ScalarTransform4f().translate([0.2, 0.5, 1.4]).rotate([1, 0, 0], 160).scale(0.6)
    light["emitter"] = {"type": emitter_type, "radiance": {"type": "rgb", "value": [3.0, 2.0, 1.0]}}
    return {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 3], target=[0, 0, 0.3], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}},
        "light": light,
    }


@pytest.mark.parametrize("integrator", ["path", "direct", "volpath", "ptracer"])
@pytest.mark.parametrize("shape", ["rectangle", "star"])
def test_renders_like_area(clean, integrator, shape):
    imgs = []
    for em in ("area", "ttarea"):
        scene = mi.load_dict(scene_dict(em, shape))
        integ = mi.load_dict({"type": integrator, **({"max_depth": 3} if integrator != "direct" else {})})
        imgs.append(np.array(mi.render(scene, integrator=integ, spp=16, seed=3)))
        del scene
    assert imgs[0].mean() > 0.01
    np.testing.assert_allclose(imgs[1], imgs[0], rtol=1e-5, atol=1e-6)


def test_one_sided(clean):
    """Seen from behind, the light is black (as 'area')."""
    scene = mi.load_dict(scene_dict("ttarea"))
    em = [s for s in scene.shapes() if s.emitter() is not None][0].emitter()
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0, 0, -1)
    assert dr.all(em.eval(si) == 0)
    si.wi = mi.Vector3f(0, 0, 1)
    assert np.allclose(np.array(em.eval(si)).ravel(), [3, 2, 1])
    del em, scene


def test_radiance_is_exposed_and_changes_render(clean):
    scene = mi.load_dict(scene_dict("ttarea"))
    params = mi.traverse(scene)
    key = "light.emitter.radiance"
    assert key in params
    integ = mi.load_dict({"type": "direct"})
    a = np.array(mi.render(scene, integrator=integ, spp=4, seed=0))
    params[key] = mi.Color3f(6.0, 4.0, 2.0)
    params.update()
    b = np.array(mi.render(scene, integrator=integ, spp=4, seed=0))
    np.testing.assert_allclose(b, 2 * a, rtol=1e-5, atol=1e-7)
    del params, scene


@pytest.mark.parametrize("radiance,match", [
    ({"type": "checkerboard"}, "constant"),
    (-1.0, ">= 0"),
])
def test_bad_radiance(clean, radiance, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "rectangle", "emitter": {"type": "ttarea", "radiance": radiance}})


def test_xml_load(clean):
    scene = mi.load_string("""<scene version="3.0.0">
        <shape type="rectangle"><emitter type="ttarea"><rgb name="radiance" value="1, 2, 3"/></emitter></shape>
        </scene>""")
    assert len(scene.emitters()) == 1
    del scene


def test_identical_light_dicts_stay_separate(clean):
    """Mitsuba 3.9.1's dict parser would merge identical Python-plugin nodes into one emitter
    shared by two shapes; mitsuba_hintegral's load_dict keeps them apart (plugins.py)."""
    light = lambda z: {"type": "rectangle", "to_world": T().translate([0, 0, z]).rotate([1, 0, 0], 180),
                       "emitter": {"type": "ttarea", "radiance": 2.0}}
    d = {"type": "scene", "a": light(1.0), "b": light(2.0)}
    scene = mi.load_dict(d)
    assert len(scene.emitters()) == 2
    assert "hintegral_instance" not in d["a"]["emitter"]  # the user's dict is not modified
    del scene


T = mi.ScalarTransform4f


@pytest.mark.parametrize("spectrum", [2.5, [(400.0, 1.0), (550.0, 3.0), (700.0, 2.0)]])
def test_spectrum_radiance_like_area(clean, spectrum):
    """A <spectrum> radiance is converted to RGB exactly as the stock emitter converts it."""
    imgs = []
    for em in ("area", "ttarea"):
        d = scene_dict(em)
        d["light"]["emitter"]["radiance"] = {"type": "spectrum", "value": spectrum}
        scene = mi.load_dict(d)
        imgs.append(np.array(mi.render(scene, integrator=mi.load_dict({"type": "direct"}), spp=8, seed=1)))
        del scene
    assert imgs[0].mean() > 0.01
    np.testing.assert_allclose(imgs[1], imgs[0], rtol=1e-5, atol=1e-6)
