"""The edge loop's hand-written adjoint (integrator._edge_sums_adjoint, docs/design.md §9.2)
against Dr.Jit's reverse-mode loop replay (``adjoint.EDGE_ADJOINT = False``): the same parameter
gradients for the exponent with both reflectances and the radiance at once, and the hand-written
path is the one taken. Its agreement with central differences is tests/render/test_image_grad.py's
(the exponent rows, and the wrong-n-partial negative control, run through it)."""
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np

from mitsuba_hintegral.render import adjoint, integrator

from helpers import paths

ROOT = pathlib.Path(paths.ROOT)
SUFFIXES = ("exponent", "diffuse_reflectance.value", "specular_reflectance.value",
            "emitter.radiance")


def _grads(hand):
    scene = mi.load_file(str(ROOT / "scenes" / "plane_rect.xml"), res=24, spp=1)
    params = mi.traverse(scene)
    # (in SUFFIXES' order: the keys' object-id prefixes differ between loads)
    keys = [k for suffix in SUFFIXES for k in params.keys() if k.endswith(suffix)]
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    old = adjoint.EDGE_ADJOINT
    adjoint.EDGE_ADJOINT = hand
    try:
        img = mi.render(scene, params, seed=3, seed_grad=7)
        W = dr.linspace(mi.Float, 0.5, 1.5, dr.width(img.array))
        dr.backward(dr.sum(img.array * W, axis=None))
    finally:
        adjoint.EDGE_ADJOINT = old
    return [np.ravel(np.array(dr.grad(params[k]), dtype=np.float64)) for k in keys]


def test_hand_adjoint_matches_loop_replay(clean, monkeypatch):
    calls = []
    real = integrator._edge_sums_adjoint
    monkeypatch.setattr(integrator, "_edge_sums_adjoint",
                        lambda *a: calls.append(1) or real(*a))
    hand = _grads(True)
    assert calls, "the hand-written adjoint was not used"
    calls.clear()
    replay = _grads(False)
    assert not calls
    assert len(hand) == len(SUFFIXES)
    for h, r in zip(hand, replay):
        assert np.all(np.abs(r) > 0)
        np.testing.assert_allclose(h, r, rtol=2e-5)
