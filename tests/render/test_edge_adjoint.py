"""The edge loop's hand-written adjoints (adjoint_loop._edge_sums_adjoint, docs/design.md §9.4)
against Dr.Jit's reverse-mode loop replay, which they replace in ``render_backward``:

* the tangent form (``adjoint.EDGE_ADJOINT = False`` for the replay): the same parameter
  gradients for the exponent with both reflectances and the radiance at once;
* the local-reverse form, for passes in which the light geometry carries derivatives
  (``adjoint.EDGE_ADJOINT_GEOMETRY = False`` for the replay): the same gradients for a
  rectangle's translation with every material and radiance parameter, for an
  L-shaped mesh light's vertices next to a glossy sphere (shadows on), and for one light of a
  room with sixteen;
* its premise, that a light group's signed sums Td and Ts - winding have the sign
  ``adjoint_loop.ORIENTATION`` on every lane in front of it, counted on every closed (lane, group)
  pair of six scenes (one, one mesh and sixteen lights, a small light, a mesh light with
  ``flip_normals`` and a mirrored rectangle, whose emitting sides are not their windings');
* negative control: the opposite sign makes the geometry gradients disagree with the replay.

Their agreement with central differences is tests/render/test_image_grad.py's (the exponent rows
and light-vertex rows run through them)."""
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.render import adjoint, adjoint_loop

from helpers import light_rooms, paths

ROOT = pathlib.Path(paths.ROOT)
SUFFIXES = ("exponent", "diffuse_reflectance.value", "specular_reflectance.value",
            "emitter.radiance")


def _keys(params, suffixes):
    # (in the suffixes' order: the keys' object-id prefixes differ between loads)
    return [k for suffix in suffixes for k in params.keys() if k.endswith(suffix)]


VERTEX_MOTION = (0.3, -0.2, 0.4)   # a mesh light's translation, per unit theta
_INTEGRATOR = {}   # id(scene) -> the integrator of a scene made without one


def _backward(scene, params, keys, flags, move=None):
    """Gradients of a weighted image sum for ``keys`` (and the translation theta of the light
    ``move``, a to_world or vertex_positions key), with the adjoint flags ``flags`` set."""
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    for k in keys:
        dr.enable_grad(params[k])
    if move is not None:
        x0 = type(params[move])(params[move])
        if move.endswith("to_world"):
            params[move] = mi.Transform4f().translate(mi.Vector3f(0.3, 0.5, 0.2) * theta) @ x0
        else:   # x0 a leaf too: the per-vertex gradients that theta's sums
            dr.enable_grad(x0)
            P = dr.unravel(mi.Point3f, x0)
            params[move] = dr.ravel(P + mi.Vector3f(*VERTEX_MOTION) * theta)
    params.update()
    old = adjoint.EDGE_ADJOINT, adjoint.EDGE_ADJOINT_GEOMETRY
    adjoint.EDGE_ADJOINT, adjoint.EDGE_ADJOINT_GEOMETRY = flags
    try:
        img = mi.render(scene, params, seed=3, seed_grad=7, integrator=_INTEGRATOR.get(id(scene)))
        W = dr.linspace(mi.Float, 0.5, 1.5, dr.width(img.array))
        dr.backward(dr.sum(img.array * W, axis=None))
    finally:
        adjoint.EDGE_ADJOINT, adjoint.EDGE_ADJOINT_GEOMETRY = old
    out = [np.ravel(np.array(dr.grad(params[k]), dtype=np.float64)) for k in keys]
    if move is not None:
        out.append(np.array([dr.grad(theta)[0]], dtype=np.float64))
        if not move.endswith("to_world"):
            out.append(np.array(dr.grad(x0), dtype=np.float64).reshape(-1, 3))
            x0 = dr.detach(x0)
        params[move] = x0
    for k in keys:
        dr.disable_grad(params[k])
    params.update()
    return out


def _plane_rect():
    scene = mi.load_file(str(ROOT / "scenes" / "plane_rect.xml"), res=24, spp=1)
    return scene, mi.traverse(scene)


def _light_key(params, suffix):
    light = [k.split("emitter.radiance")[0] for k in params.keys() if "emitter.radiance" in k]
    return light[0] + suffix


def _counting(monkeypatch):
    calls = []
    real = adjoint_loop._edge_sums_adjoint
    monkeypatch.setattr(adjoint_loop, "_edge_sums_adjoint",
                        lambda *a, **kw: calls.append(kw.get("local_reverse", False)) or real(*a, **kw))
    return calls


def test_hand_adjoint_matches_loop_replay(clean, monkeypatch):
    calls = _counting(monkeypatch)
    scene, params = _plane_rect()
    keys = _keys(params, SUFFIXES)
    hand = _backward(scene, params, keys, (True, True))
    assert calls == [False], "the tangent form of the hand-written adjoint was not used"
    calls.clear()
    replay = _backward(scene, params, keys, (False, True))
    assert not calls
    assert len(hand) == len(SUFFIXES)
    for h, r in zip(hand, replay):
        assert np.all(np.abs(r) > 0)
        np.testing.assert_allclose(h, r, rtol=2e-5)


def _mesh_scene():
    from test_image_grad import _mesh_scene as make  # the gradient tests' scene
    scene = make()
    # tol 1e-6: the two adjoints evaluate the kernel's partials in different loops and agree
    # to the partials' float32 accuracy (<= 10 tol, design §9.1), not better: the ball's
    # exponent by 6.1e-5 at tol 1e-5 and 1.1e-5 at 1e-6 (the difference shrinks with tol, so it
    # is the partials' quadrature error, probably an adaptive order switched by an ulp of an
    # input); tol is an opaque kernel input, nothing recompiles
    _INTEGRATOR[id(scene)] = mi.load_dict({"type": "hintegral", "hide_emitters": True,
                                           "shadows": "residual", "tol": 1e-6})
    return scene, mi.traverse(scene)


@pytest.mark.parametrize("case", ["rect_all", "mesh_vertices", "room_light"])
def test_local_reverse_matches_loop_replay(clean, monkeypatch, case):
    """The local reverse against the replay; its orientation premise counted on the same pass
    (:func:`test_orientation_of_every_closed_group` for other scenes)."""
    calls = _counting(monkeypatch)
    if case == "room_light":   # one light of sixteen: the vertex gradient of that light only
        scene, params = _room()
        keys = []
        move = "light5.to_world"
    elif case.startswith("rect"):
        scene, params = _plane_rect()
        keys = _keys(params, SUFFIXES) if case == "rect_all" else []
        move = _light_key(params, "to_world")
    else:
        scene, params = _mesh_scene()
        keys = [k for k in _keys(params, ("exponent", "reflectance.value", "radiance.value"))
                if not k.startswith("light.bsdf")]   # (the light's own BSDF is never seen)
        move = [k for k in params.keys() if k.endswith("vertex_positions") and "light" in k][0]
    check = {"floor": 1e-6}
    monkeypatch.setattr(adjoint_loop, "SIGN_CHECK", check)
    hand = _backward(scene, params, keys, (True, True), move)
    monkeypatch.setattr(adjoint_loop, "SIGN_CHECK", None)
    assert calls == [True], "the local-reverse adjoint was not used"
    assert check["lanes"] > 100 and check["wrong"] == 0, check
    calls.clear()
    replay = _backward(scene, params, keys, (True, False), move)
    assert not any(calls)
    if not move.endswith("to_world"):
        # a translation's gradient is a sum of the vertices' of both signs (140x the result for
        # the L-shaped light): the vertices' gradients are compared, and the sum's rounding
        # scaled by the absolute sum of their terms
        gh, gr = hand.pop(), replay.pop()
        np.testing.assert_allclose(gh, gr, rtol=3e-5, atol=3e-5 * np.max(np.abs(gr)))
        terms = np.sum(np.abs(gr @ np.array(VERTEX_MOTION)))
        assert terms > 10 * abs(replay[-1][0]), terms   # (else the scale would not be needed)
    assert len(hand) == len(keys) + 1
    for k, h, r in zip(keys + [move], hand, replay):
        assert np.all(np.abs(r) > 0), (k, r)
        # the exponent's gradient is a small difference of pixels' contributions of both signs
        # (on plane_rect their absolute sum is 86x the result): its float32 rounding, which the
        # two loops accumulate in different orders, is relative to that sum
        atol = (3e-5 * _abs_sum(scene, params, k) if k.endswith("exponent") else
                3e-5 * terms if k == move and not move.endswith("to_world") else 0)
        np.testing.assert_allclose(h, r, rtol=3e-5, atol=atol)


def _abs_sum(scene, params, key, h=0.5):
    """sum over pixels of |W d(image)/d(key)| (a scalar key), by central differences of two
    primal renders: the scale of the float32 rounding of the loss gradient of :func:`_backward`
    (a tolerance's scale, so the differences' own error, a few per cent, does not matter)."""
    x0 = type(params[key])(params[key])
    imgs = []
    for d in (h, -h):
        params[key] = x0 + d
        params.update()
        imgs.append(np.array(mi.render(scene, params, seed=7,
                                       integrator=_INTEGRATOR.get(id(scene))), dtype=np.float64))
    params[key] = x0
    params.update()
    W = np.linspace(0.5, 1.5, imgs[0].size).reshape(imgs[0].shape)
    return float(np.sum(np.abs(W * (imgs[0] - imgs[1]) / (2 * h))))


def test_negative_control_wrong_orientation(clean, monkeypatch):
    scene, params = _plane_rect()
    move = _light_key(params, "to_world")
    replay = _backward(scene, params, [], (True, False), move)[0]
    monkeypatch.setattr(adjoint_loop, "ORIENTATION", -adjoint_loop.ORIENTATION)
    wrong = _backward(scene, params, [], (True, True), move)[0]
    assert not np.allclose(wrong, replay, rtol=0.1)


def _room():
    scene = mi.load_dict(light_rooms.room(mi, 16, res=24, shadows="residual"))
    return scene, mi.traverse(scene)


def _small_light():
    scene = mi.load_file(str(ROOT / "scenes" / "small_light.xml"), res=24, spp=1)
    return scene, mi.traverse(scene)


def _turned(kind):
    """A glossy floor under a light whose emitting side is not its winding's: a star mesh with
    ``flip_normals`` (its winding faces up, it emits down) or a rectangle mirrored by a negative
    scale (its normal turned down, its winding not)."""
    T = mi.ScalarTransform4f
    if kind == "star_flipped":
        light = {"type": "ply", "filename": str(ROOT / "scenes" / "meshes" / "star.ply"),
                 "face_normals": True, "flip_normals": True,
                 "to_world": T().translate([0.1, 0.2, 1.5]).scale(0.5)}
    else:
        light = {"type": "rectangle", "to_world": T().translate([0.1, 0.2, 1.5]).scale([0.5, 0.4, -1])}
    light["emitter"] = {"type": "ttarea", "radiance": 3.0}
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "hintegral", "shadows": "residual"},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0, -3, 2.5], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 24, "height": 24,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "floor": {"type": "rectangle", "to_world": T().scale(3),
                  "bsdf": {"type": "ttphong", "exponent": 30.0, "specular_reflectance": 0.3,
                           "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}},
        "light": light})
    return scene, mi.traverse(scene)


def _first_light(params):
    """A key that moves a light: its to_world or its vertex_positions."""
    for suffix in ("to_world", "vertex_positions"):
        ks = [k for k in params.keys() if k.endswith(suffix)
              and _light_key(params, "").split(".")[0] in k]
        if ks:
            return ks[0]
    raise AssertionError(list(params.keys()))


@pytest.mark.parametrize("make", [_small_light, lambda: _turned("star_flipped"),
                                  lambda: _turned("rect_mirrored")],
                         ids=["small_light", "star_flipped", "rect_mirrored"])
def test_orientation_of_every_closed_group(clean, monkeypatch, make):
    scene, params = make()
    check = {"floor": 1e-6}
    monkeypatch.setattr(adjoint_loop, "SIGN_CHECK", check)
    _backward(scene, params, [], (True, True), _first_light(params))
    assert check["lanes"] > 100
    assert check["wrong"] == 0, check
