"""Derivatives of exact renders against central differences: the scene, the motions, the
comparison (tests/render/test_exact_shadow_grad.py: occluders; test_exact_light_grad.py: lights).

Mitsuba's own API: ``params[...] = f(theta)``, ``params.update()``, ``mi.render``, then
``dr.forward(theta)`` or ``dr.backward`` of a weighted sum of the image. The motions are
functions of theta built with Dr.Jit (so the vertex buffer's derivative is Mitsuba's, through
``params.update()``). The light samples and pixel samples are those of the gradient seed in
every render. What is compared: the weighted sum over floor pixels (pixels whose camera ray
meets the floor at theta = -h, 0 and +h). No silhouette may change combinatorics within +-h:
that is checked (:func:`check_smooth`), not assumed.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from . import exact_scenes

T = mi.ScalarTransform4f
RES = 32
H = 1e-3

RECT = {"occ": {"type": "rectangle", "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse"}},
                "to_world": T().translate([0.1, 0.0, 1.0]).rotate([1, 0, 0], 12).scale(0.35)}}


def make_scene(occ, shadows="exact", star=False, integrator=None):
    d = {"type": "scene",
         "integrator": integrator or {"type": "hintegral", "shadows": shadows, "hide_emitters": True},
         "sensor": {"type": "perspective", "fov": 45,
                    "to_world": T().look_at(origin=[0, -2.5, 3.5], target=[0, 0, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "floor": exact_scenes.floor(), "light": exact_scenes.light(star)}
    d.update(occ)
    return mi.load_dict(d)


def motion(kind, P0):
    """A function of theta (Float) giving the moved flat vertex buffer of ``P0`` (numpy, V x 3)."""
    c = P0.mean(axis=0)
    flat = mi.Float(P0.ravel())
    if kind == "translate":
        D = mi.Float(np.tile([0.3, 0.2, 0.1], len(P0)))
        return lambda th: flat + th * D
    if kind == "rotate":   # Rodrigues about the axis k through the centroid
        k = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])
        Q = P0 - c
        kxQ, kkQ = np.cross(k, Q), np.outer(Q @ k, k)
        F = lambda X: mi.Float(X.ravel())
        Qf, kxQf, kkQf, cf = F(Q), F(kxQ), F(kkQ), F(np.tile(c, (len(P0), 1)))
        return lambda th: cf + Qf * dr.cos(th) + kxQf * dr.sin(th) + kkQf * (1 - dr.cos(th))
    # one vertex: on the plate's hole, the one nearest the plate's centre
    i = int(np.argmin(np.linalg.norm(P0[:, :2] - c[:2], axis=1)))
    D = np.zeros_like(P0)
    D[i] = [0.4, -0.3, 0.2]
    Df = mi.Float(D.ravel())
    return lambda th: flat + th * Df


def setter(scene, kind):
    """(params, key, f): the parameter that moves and f(theta) its value."""
    params = mi.traverse(scene)
    if kind in ("to_world", "light-translate", "light-rotate"):
        key = "occ.to_world" if kind == "to_world" else "light.to_world"
        M0 = mi.AffineTransform4f(params[key])
        if kind == "light-rotate":   # about an axis through the light's centre (its local frame)
            return params, key, lambda th: M0 @ mi.AffineTransform4f().rotate(
                mi.Vector3f(0.3, 0.8, 0.2), th * (180 / np.pi))
        return params, key, lambda th: mi.AffineTransform4f().translate(mi.Vector3f(0.3 * th, 0.2 * th, 0.1 * th)) @ M0
    if kind == "star-vertex":        # one outer corner of the star light, moved in its plane
        key = "light.vertex_positions"
        P0 = np.asarray(params[key], dtype=np.float64).reshape(-1, 3)
        D = np.zeros_like(P0)
        D[7] = [0.2, -0.15, 0.0]
        flat, Df = mi.Float(P0.ravel()), mi.Float(D.ravel())
        return params, key, lambda th: flat + th * Df
    key = "occ.vertex_positions"
    P0 = np.asarray(params[key], dtype=np.float64).reshape(-1, 3)
    return params, key, motion(kind, P0)


def render_at(scene, params, key, f, th, seed):
    params[key] = f(mi.Float(th))
    params.update()
    return np.asarray(mi.render(scene, params, seed=seed), dtype=np.float64)


def floor_mask(occ, kind, seed, star):
    """Pixels whose camera ray meets the floor at theta = -h, 0, +h (Mitsuba's ``aov``
    integrator's shape index, the same camera samples): there the motion acts through the
    lighting only, not through what the camera ray hits."""
    scene = make_scene(occ, star=star, integrator={"type": "aov", "aovs": "s:shape_index"})
    params, key, f = setter(scene, kind)
    floor = None
    for th in (-H, 0.0, H):
        img = render_at(scene, params, key, f, th, seed)[..., 0]
        floor = img[-1, RES // 2] if floor is None else floor      # the bottom row sees the floor
        mask = img == floor if th == -H else mask & (img == floor)
    return mask


def derivatives(occ, kind, modes=("forward", "reverse"), sg=5, star=False):
    """({mode: AD}, central differences at h, at h/2, per-pixel differences at h and h/2, mask):
    the derivative of sum(W img) over floor pixels, W fixed random weights, by each mode."""
    mask = floor_mask(occ, kind, sg, star)
    W = np.random.default_rng(7).random((RES, RES, 3)) * mask[..., None]
    scene = make_scene(occ, star=star)
    params, key, f = setter(scene, kind)
    ad = {}
    for mode in modes:
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        params[key] = f(theta)
        params.update()
        img = mi.render(scene, params, seed=sg + 1000, seed_grad=sg)
        if mode == "reverse":
            dr.backward(dr.sum(img * mi.TensorXf(W.astype(np.float32))))
            ad[mode] = float(dr.grad(theta)[0])
        else:
            dr.forward(theta)
            ad[mode] = float(np.sum(np.asarray(dr.grad(img), dtype=np.float64) * W))
        dr.disable_grad(theta)
    fd = {}
    for h in (H, H / 2):
        fd[h] = (render_at(scene, params, key, f, h, sg) - render_at(scene, params, key, f, -h, sg)) / (2 * h)
    return ad, float(np.sum(fd[H] * W)), float(np.sum(fd[H / 2] * W)), fd[H], fd[H / 2], mask


def check_smooth(fd1, fd2, mask):
    """No silhouette changes combinatorics within +-h: the central differences at h and h/2 agree
    per floor pixel, to the O(h^2) term (2e-3 of their largest) and the images' rounding over
    2 (h/2) (4e-7 of a value of 0.5). A change inside +-h makes them differ at first order, and
    so does a jump of the kernel's own tolerance (the specular cull's 1e-6): a translation of the
    rectangle by (0.05, 0.1, 0.9) instead fails this check at 3 pixels (its sum then differs from
    AD by 0.65 %), so the cases are chosen where it holds."""
    scale = np.abs(fd1[mask]).max()
    assert scale > 0
    bound = 2e-3 * scale + 4e-7 * 0.5 / (H / 2)
    assert np.abs(fd1 - fd2)[mask].max() <= bound, (np.abs(fd1 - fd2)[mask].max(), bound)


@pytest.fixture
def exact_control():
    """exact_shadows.CONTROL, restored afterwards."""
    from mitsuba_hintegral.render import exact_shadows
    old = dict(exact_shadows.CONTROL)
    yield exact_shadows.CONTROL
    exact_shadows.CONTROL.update(old)


@pytest.fixture
def control():
    """exact_shadow_grad.CONTROL, restored afterwards."""
    from mitsuba_hintegral.render import exact_shadow_grad
    old = dict(exact_shadow_grad.CONTROL)
    yield exact_shadow_grad.CONTROL
    exact_shadow_grad.CONTROL.update(old)
