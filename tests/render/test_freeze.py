"""hintegral renders recorded by ``dr.freeze`` and replayed after the scene changed.

A replay launches the recorded kernels on the current inputs without running the Python code,
so anything the integrator had read on the host at recording time would be stale. These tests
change the material, the radiance and the light's position between replays and compare each
frozen image (and gradient) with an ordinary render of the same state; the states differ from
each other by much more than the tolerance, so a replay that kept any of the recording's values
fails. docs/design.md §9.7.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.errors import SceneError


def light_mesh(radiance=8.0):
    props = mi.Properties()
    props["emitter"] = mi.load_dict({"type": "area", "radiance": {"type": "rgb", "value": radiance}})
    mesh = mi.Mesh("light", 4, 2, has_vertex_normals=False, has_vertex_texcoords=False, props=props)
    p = mi.traverse(mesh)
    p["vertex_positions"] = dr.ravel(mi.Point3f([-0.4, 0.4, 0.4, -0.4], [-0.3, -0.3, 0.3, 0.3],
                                                [1.3] * 4))
    p["faces"] = dr.ravel(mi.Vector3u([0, 0], [2, 3], [1, 2]))   # normal -z
    p.update()
    return mesh


def scene_dict(res=24, occluders=False):
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 50,
                    "to_world": T().look_at(origin=[0, -2.4, 2.0], target=[0, 0.2, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res,
                             "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "floor": {"type": "rectangle", "to_world": T().scale([2.5, 2.5, 1]),
                   "bsdf": {"type": "ttphong", "exponent": 30.0, "specular_reflectance": 0.4,
                            "diffuse_reflectance": 0.3}},
         "wall": {"type": "rectangle",
                  "to_world": T().translate([0, 1.6, 1.0]).rotate([1, 0, 0], 90).scale([2.5, 1.0, 1]),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
         "light": light_mesh()}
    if occluders:
        d["ball"] = {"type": "sphere", "center": [0.2, 0.1, 0.45], "radius": 0.3,
                     "bsdf": {"type": "ttphong", "exponent": 20.0, "specular_reflectance": 0.3,
                              "diffuse_reflectance": 0.4}}
        d["metal"] = {"type": "sphere", "center": [-0.6, -0.3, 0.25], "radius": 0.25,
                      "bsdf": {"type": "roughconductor", "alpha": 0.2}}
    return d


KEYS = {"n": "floor.bsdf.exponent", "Le": "light.emitter.radiance.value",
        "P": "light.vertex_positions"}


def states(params):
    """Four parameter states beyond the loaded one: exponent, radiance, light translated, light
    moved by a general affine map (rotated, tilted, stretched: the reference point, normal and
    radius the plan derives from the vertices must follow)."""
    P0 = dr.unravel(mi.Point3f, mi.Float(params[KEYS["P"]]))
    dr.eval(P0)
    A = (mi.Transform4f().translate([0.1, 0.2, 0.1]) @ mi.Transform4f().rotate([1, 0, 0], 20)
         @ mi.Transform4f().rotate([0, 0, 1], 35) @ mi.Transform4f().scale([1.4, 0.7, 1.0])
         @ mi.Transform4f().translate([0, 0, -1.3]))
    P1 = A @ P0 + mi.Vector3f(0, 0, 1.3)
    return [{KEYS["n"]: mi.Float(8.0)},
            {KEYS["Le"]: mi.Color3f(3.0, 5.0, 12.0)},
            {KEYS["P"]: dr.ravel(P0 + mi.Vector3f(0.35, -0.2, 0.15))},
            {KEYS["P"]: dr.ravel(P1)}]


@pytest.mark.parametrize("shadows", ["none", "residual"])
def test_replay_renders_the_current_scene(shadows):
    scene = mi.load_dict(scene_dict(occluders=shadows != "none"))
    integ = mi.load_dict({"type": "hintegral", "shadows": shadows})
    seed = mi.UInt32(5)
    base = np.array(mi.render(scene, integrator=integ, spp=2, seed=seed))   # outside: the plan

    frozen = dr.freeze(lambda scene, integ, seed: mi.render(scene, integrator=integ, spp=2, seed=seed))
    params = mi.traverse(scene)
    for state in states(params):
        for k, v in state.items():
            params[k] = v
        params.update()
        got = np.array(frozen(scene, integ, seed))
        want = np.array(mi.render(scene, integrator=integ, spp=2, seed=seed))
        scale = float(np.max(want))
        # the state changed the image a lot, so a stale replay cannot pass the check below
        assert np.max(np.abs(want - base)) > 0.05 * scale
        assert np.max(np.abs(got - want)) <= 1e-6 * scale, state.keys()
        base = want
    assert frozen.n_recordings <= 2


def test_replay_gradients():
    """render + loss + dr.backward inside the frozen function: the gradients of the exponent, the
    radiance and a light offset equal the ordinary ones, at the loaded state and after moving
    the light."""
    scene = mi.load_dict(scene_dict())
    integ = mi.load_dict({"type": "hintegral", "shadows": "none"})
    params = mi.traverse(scene)
    target = mi.TensorXf(np.array(mi.render(scene, integrator=integ, spp=4)) * 0.7)
    P0 = dr.unravel(mi.Point3f, mi.Float(params[KEYS["P"]]))
    dr.eval(P0)

    def grads(fn, offset):
        n, t = mi.Float(30.0), mi.Vector3f(*offset)
        dr.enable_grad(n, t)
        params[KEYS["n"]] = n
        params[KEYS["P"]] = dr.ravel(P0 + t)
        params.update()
        loss = fn(scene, integ, target, mi.UInt32(3))
        out = [float(dr.grad(n)[0])] + [float(dr.grad(t)[i][0]) for i in range(3)]
        return np.array(out), float(loss[0])

    def step(scene, integ, target, seed):
        img = mi.render(scene, params, integrator=integ, spp=1, seed=seed)
        loss = dr.mean(dr.square(img - target).array)
        dr.backward(loss)
        return loss

    frozen = dr.freeze(step)
    for offset in [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.3, -0.15, 0.1), (-0.2, 0.25, 0.05)]:
        g_f, l_f = grads(frozen, offset)
        g_u, l_u = grads(step, offset)
        assert abs(l_f - l_u) <= 1e-6 * abs(l_u)
        assert np.all(np.abs(g_u) > 0)
        np.testing.assert_allclose(g_f, g_u, rtol=2e-5, atol=0)
    assert frozen.n_recordings <= 2


def _causes(e):
    while e is not None:
        yield e
        e = e.__cause__ or e.__context__


def test_first_render_inside_freeze_is_a_clear_error():
    scene = mi.load_dict(scene_dict())
    integ = mi.load_dict({"type": "hintegral", "shadows": "none"})
    frozen = dr.freeze(lambda scene, integ: mi.render(scene, integrator=integ, spp=1))
    with pytest.raises(Exception) as info:
        frozen(scene, integ)
    errors = [c for c in _causes(info.value) if isinstance(c, SceneError)]
    assert errors and "outside the frozen function" in str(errors[0])
    # once rendered outside, the same frozen function records and replays
    want = np.array(mi.render(scene, integrator=integ, spp=1))
    np.testing.assert_array_equal(np.array(frozen(scene, integ)), want)
