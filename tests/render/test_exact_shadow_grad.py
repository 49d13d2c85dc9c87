"""Derivatives of ``shadows="exact"`` with respect to occluder geometry
(mitsuba_hintegral/render/exact_shadow_grad.py) against central differences of exact renders.

Mitsuba's own API: ``params[...] = f(theta)``, ``params.update()``, ``mi.render``, then
``dr.forward(theta)`` or ``dr.backward`` of a weighted sum of the image. The motions are
functions of theta built with Dr.Jit (so the vertex buffer's derivative is Mitsuba's, through
``params.update()``): a translation and a rotation of the whole occluder, one vertex moved
alone, a rectangle's ``to_world``. The occluders: Mitsuba's ``cube`` (closed, a copy of each
corner per face) and a plate with a star-shaped hole (open). The light samples and pixel samples
are those of the gradient seed in every render.

What is compared: the weighted sum over floor pixels (pixels whose camera ray meets the floor at
theta = -h, 0 and +h: there the occluder's motion acts through shadows only; its silhouette in
view is a discontinuity of the camera rays, which nothing differentiates). In these scenes
no two counted layers overlap, so R is exactly 0 and the image is a smooth function of theta
wherever no silhouette changes combinatorics. That is checked, not assumed: the central
differences at h and h/2 agree per pixel (a change inside +-h, a kink of the covered integral,
makes them differ at first order). Negative controls: the crossing points' terms left out of
the derivative, the clipped edges' own terms with the wrong sign.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import exact_scenes
from helpers.exact_grad import RES, RECT, check_smooth, control, derivatives, make_scene  # noqa: F401
from mitsuba_hintegral.render import exact_shadow_grad

CASES = [("cube", "translate"), ("cube", "rotate"), ("plate", "translate"), ("plate", "rotate"),
         ("plate", "vertex"), ("rect", "to_world")]


@pytest.mark.parametrize("name,kind", CASES, ids=[f"{a}-{b}" for a, b in CASES])
def test_occluder_derivative_vs_central_differences(clean, name, kind):
    """d(sum W img)/d(theta) through shadows="exact", forward and reverse, equals central
    differences within 1e-3 of its size (measured: 3e-6 to 5e-4)."""
    occ = RECT if name == "rect" else exact_scenes.OCCLUDERS[name]
    ad, fd, fd2, p1, p2, mask = derivatives(occ, kind)
    check_smooth(p1, p2, mask)
    assert mask.sum() > 0.7 * mask.size
    assert abs(fd) > 0.1, fd                      # the motion moves a shadow on the floor
    for mode, g in ad.items():
        assert abs(g - fd) <= 1e-3 * abs(fd), (mode, g, fd, fd2)


@pytest.mark.parametrize("hook", ["drop_crossings", "flip_inside"])
def test_negative_controls_fail(clean, control, hook):
    """A derivative without the crossing points' terms, or with the clipped edges' own terms of
    the wrong sign, is off by far more than the bound above (the values are unchanged)."""
    control[hook] = True
    ad, fd, _, _, _, _ = derivatives(exact_scenes.OCCLUDERS["cube"], "translate", ("forward",))
    assert abs(ad["forward"] - fd) > 0.05 * abs(fd), (ad, fd)


def test_no_occluder_derivative_without_gradients(clean):
    """A primal render and one whose gradients are only on a material trace no occluder
    derivative (exact_shadow_grad.moving_meshes is empty)."""
    scene = make_scene(exact_scenes.OCCLUDERS["cube"])
    mi.render(scene)
    occ = scene.integrator()._plan["occluders"]
    assert exact_shadow_grad.moving_meshes(occ) == []
    params = mi.traverse(scene)
    dr.enable_grad(params["occ.vertex_positions"])
    assert len(exact_shadow_grad.moving_meshes(occ)) == 1


def test_frozen_render_and_derivatives_follow_the_occluder(clean):
    """Recorded once by dr.freeze and replayed with the cube moved (outside, as in an optimisation
    loop): the image and the occluder derivative equal a plain render's at every pose (the
    records and the tree's bounds are made from the current vertices, occluder_refit)."""
    scene = make_scene(exact_scenes.OCCLUDERS["cube"])
    mi.render(scene)
    params = mi.traverse(scene)
    key = "occ.vertex_positions"
    P0 = mi.Float(params[key])
    D = mi.Float(np.tile([0.3, 0.2, 0.1], dr.width(P0) // 3))
    W = mi.TensorXf(np.random.default_rng(3).random((RES, RES, 3)).astype(np.float32))

    def render_backward(scene, seed):
        # (seed_grad left to mi.render: comparing it with seed would read the seed on the host)
        img = mi.render(scene, params, seed=seed)
        dr.backward(dr.sum(img * W))
        return img

    frozen_render = dr.freeze(lambda scene, seed: mi.render(scene, params, seed=seed), auto_opaque=False)
    frozen_grad = dr.freeze(render_backward, auto_opaque=False)
    poses = (0.02, 0.05, -0.08)   # (not 0: there params.update() would keep the cube's first normals)

    def run(render, grad):
        out = []
        for th in poses:
            params[key] = P0 + th * D
            params.update()
            img = np.asarray(render(scene, mi.UInt32(3)))
            theta = mi.Float(0.0)
            dr.enable_grad(theta)
            params[key] = P0 + (th + theta) * D
            params.update()
            grad(scene, mi.UInt32(3))
            out.append((img, float(dr.grad(theta)[0])))
        return out

    frozen = run(frozen_render, frozen_grad)        # all frozen calls first: one recording each
    plain = run(lambda scene, seed: mi.render(scene, params, seed=seed), render_backward)
    for (a, ga), (b, gb) in zip(frozen, plain):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        assert gb != 0 and abs(ga - gb) <= 1e-4 * abs(gb), (ga, gb)
    assert frozen[0][1] != frozen[2][1]                # the poses differ, and so do the gradients
    # replays, not a recording per pose (the primal function was seen to record a second time
    # at its second pose, after the first backward pass; the gradient one records once)
    assert frozen_grad.n_recordings == 1 and frozen_render.n_recordings <= 2


def test_refitted_rows_bound_the_geometry(clean):
    """The device-made rows (occluder_refit) against the host's: the records' rows equal them to
    float32 rounding; every node's sphere holds its records' ends and its cone their faces'
    normals; a flat node's faces lie in its plane."""
    from mitsuba_hintegral.render import occluder_refit, occluders
    scene = make_scene(exact_scenes.OCCLUDERS["plate"])
    mi.render(scene)
    occ = scene.integrator()._plan["occluders"]
    got = occluder_refit.refit(occ)
    rec_host = np.asarray(occ.device["rec"]).reshape(-1, occluders.REC_ROW)
    rec = np.asarray(got["rec"]).reshape(-1, occluders.REC_ROW)
    np.testing.assert_allclose(rec, rec_host, rtol=0, atol=2e-6 * (1 + np.abs(rec_host).max()))
    node = np.asarray(got["node"]).reshape(-1, 20)
    lo, hi = occluders._node_ranges({k: np.asarray(occ.device[k]) for k in ("count", "start", "escape")})
    A, B = rec[:, 12:15], rec[:, 15:18]
    for i in range(len(node)):
        ends = np.concatenate([A[lo[i]:hi[i]], B[lo[i]:hi[i]]])
        assert np.all(np.linalg.norm(ends - node[i, :3], axis=1) <= node[i, 3])
        normals = np.concatenate([rec[lo[i]:hi[i], 0:3], rec[lo[i]:hi[i], 4:7]])
        d = np.concatenate([rec[lo[i]:hi[i], 3], rec[lo[i]:hi[i], 7]])
        face = np.linalg.norm(normals, axis=1) > 0
        assert np.all(normals[face] @ node[i, 4:7] >= node[i, 7] - 1e-6)
        if int(node[i, 14]) & 2:
            assert np.abs(d[face] - node[i, 11]).max() <= 1e-5
    assert (node[:, 14].astype(int) & 2).any()        # the floor's nodes are flat


_SCRIPT = r"""
import sys
import drjit as dr, mitsuba as mi
import numpy as np
mi.set_variant("llvm_ad_rgb")
dr.set_log_level(dr.LogLevel.Warn)
import mitsuba_hintegral
scene = mi.load_file(sys.argv[1], res=16, spp=1)
integ = mi.load_dict({"type": "hintegral", "shadows": "exact"})
params = mi.traverse(scene)
key = [k for k in params.keys() if k.endswith("vertex_positions") and dr.width(params[k]) > 12][0]
P0 = mi.Float(params[key])
d = mi.Float(np.tile([0.3, 0.2, 0.1], dr.width(P0) // 3))
for mode in ("reverse", "forward"):
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    params[key] = P0 + theta * d
    params.update()
    img = mi.render(scene, params, integrator=integ, seed=1, seed_grad=2)
    if mode == "reverse":
        dr.backward(dr.sum(img.array))
        print("grad", dr.grad(theta))
    else:
        dr.forward(theta)
        print("tangent", dr.sum(dr.grad(img).array))
"""


def test_occluder_derivatives_print_no_warnings():
    """A reverse and a forward pass with occluder derivatives (the plate of plate_hole.xml moving)
    print nothing on stderr (Dr.Jit logs its warnings there), in a subprocess."""
    import os
    import subprocess
    import sys
    from helpers.paths import ROOT, scene
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-c", _SCRIPT, scene("plate_hole")],
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "grad" in r.stdout and "tangent" in r.stdout, r.stdout
    assert r.stderr.strip() == "", r.stderr[:3000]
