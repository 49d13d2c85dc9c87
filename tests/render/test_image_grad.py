"""Image gradients of ``hintegral`` through Mitsuba's own API, against central differences.

``dr.enable_grad(params[k]); params.update(); img = mi.render(scene, params, seed=S, seed_grad=G)``,
then ``dr.backward(loss)`` (reverse) or ``dr.forward(theta)`` (forward), for a weighted image
sum ``loss = sum(W * img)`` with fixed random weights W. The analytic image is noise-free, so a
central difference of the primal image rendered with seed G (the seed of the derivative pass:
same pixel jitter) is a sharp reference. Each reference is taken at two step sizes h and h/2; they
must agree (the difference quotient has converged), and the AD value must match the finer one
to 2e-3 relative plus the two quotients' own spread (float32 rendering rounding).

Two scenes: ``scenes/plane_rect.xml`` (ttphong floor, ttarea rectangle light) and a dict scene with
a stock ``diffuse`` floor, a ttphong sphere and a stock ``area`` emitter on an L-shaped ply mesh
(``scenes/meshes/lshape.ply``), both seen from a camera that keeps the light out of view (a
light's silhouette is a visibility discontinuity, which hintegral does not differentiate, as
documented; emitters are also hidden). Negative
control: a wrong n-partial in the kernel makes the exponent check fail.
"""
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.kernel import grad as kgrad
from mitsuba_hintegral.render import edge_topology

from helpers import paths

ROOT = pathlib.Path(paths.ROOT)
RES, SPP, SEED, SEED_GRAD = 32, 1, 3, 7


def _integrator(shadows="residual"):
    return mi.load_dict({"type": "hintegral", "hide_emitters": True, "shadows": shadows})


# Cameras that keep the lights out of view (a light's silhouette is not differentiated)
_VIEW = mi.ScalarTransform4f().look_at(origin=[0, -2, 4], target=[0, -0.5, 0], up=[0, 0, 1])


def _plane_rect():
    scene = mi.load_file(str(ROOT / "scenes" / "plane_rect.xml"), res=RES, spp=SPP)
    params = mi.traverse(scene)
    cam = [k[: -len("x_fov")] for k in params.keys() if k.endswith("x_fov")][0]
    params[cam + "to_world"] = mi.Transform4f(_VIEW)
    params.update()
    return scene


def _mesh_scene(ball=True):
    d = {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": _VIEW,
                   "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": SPP}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}},
        "ball": {"type": "sphere", "center": [0.4, -0.4, 0.35], "radius": 0.35,
                 "bsdf": {"type": "ttphong", "exponent": 20.0, "specular_reflectance": 0.4,
                          "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.3, 0.3]}}},
        "light": {"type": "ply", "filename": str(ROOT / "scenes" / "meshes" / "lshape.ply"),
                  "face_normals": True,
                  "to_world": mi.ScalarTransform4f().translate([0.2, 1.2, 2.2]).rotate([1, 0, 0], 180)
                  .scale(0.4),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 4, 3]}}},
    }
    if not ball:
        del d["ball"]
    return mi.load_dict(d)


SCENES = {"plane_rect": _plane_rect, "mesh": _mesh_scene, "mesh_floor": lambda: _mesh_scene(False)}


def _key(params, suffix, contains=""):
    ks = [k for k in params.keys() if k.endswith(suffix) and contains in k]
    assert len(ks) == 1, (suffix, contains, list(params.keys()))
    return ks[0]


class Param:
    """A scalar theta and how it sets a scene parameter (``apply(params, theta)``)."""

    def __init__(self, scene, suffix, contains="", kind="scalar", h=None):
        self.scene, self.suffix, self.contains, self.kind, self.h = scene, suffix, contains, kind, h

    def setup(self, params):
        self.key = _key(params, self.suffix, self.contains)
        self.x0 = type(params[self.key])(params[self.key])
        return 0.0

    def apply(self, params, theta):
        x0 = self.x0
        if self.kind == "scalar":        # params[key] + theta (every channel)
            params[self.key] = x0 + theta
        elif self.kind == "scale":       # params[key] * (1 + theta)
            params[self.key] = x0 * (1 + theta)
        elif self.kind == "translate":   # a rectangle's to_world, moved along (0.3, 0.5, 0.2)
            params[self.key] = mi.Transform4f().translate(mi.Vector3f(0.3, 0.5, 0.2) * theta) @ x0
        elif self.kind == "vertices":    # every vertex of a mesh moved along (0.3, -0.2, 0.4)
            P = dr.unravel(mi.Vector3f, x0)
            params[self.key] = dr.ravel(P + mi.Vector3f(0.3, -0.2, 0.4) * theta)
        elif self.kind == "vertex":      # one vertex moved (changes the light's shape)
            P = dr.unravel(mi.Vector3f, x0)
            mask = dr.arange(mi.UInt32, dr.width(P)) == 2
            params[self.key] = dr.ravel(P + dr.select(mask, mi.Vector3f(0.3, -0.2, 0.0) * theta, 0))
        params.update()

    def __repr__(self):
        return f"{self.scene}:{self.suffix}:{self.kind}"


PARAMS = [
    Param("plane_rect", "bsdf.exponent", h=0.5),
    Param("plane_rect", "bsdf.diffuse_reflectance.value", h=0.05),
    Param("plane_rect", "bsdf.specular_reflectance.value", h=0.05),
    Param("plane_rect", "emitter.radiance", h=0.5),
    Param("plane_rect", "to_world", contains="", kind="translate", h=2e-2),
    Param("mesh", "floor.bsdf.reflectance.value", h=0.05),
    Param("mesh", "ball.bsdf.exponent", h=0.5),
    # The ball shadows the floor here, and the shadow term is Monte Carlo (shadows="residual"):
    # with a fixed seed, finite differences measure the derivative only along directions that
    # leave its sampling (light choice, diffuse/specular technique shares) unchanged, so the
    # radiance is scaled rather than shifted per channel.
    Param("mesh", "light.emitter.radiance.value", kind="scale", h=0.1),
    Param("mesh_floor", "light.vertex_positions", kind="vertices", h=2e-2),
    Param("mesh_floor", "light.vertex_positions", kind="vertex", h=2e-2),
]
# Light-vertex derivatives with the ttphong sphere in view (formerly a known defect: an empty arc
# piece beyond the lobe's horizon got a lambda1-derivative, fixed in kernel/grad.py arc_core_ad).
# The ball shadows the floor, and the shadow term's light-geometry derivative is not
# differentiated (docs/design.md §9.5): they are checked on the analytic image (shadows="none",
# every pixel) and on the shadowed image with the pixels excluded where the shadow term is not 0.
SPHERE_VERTEX = [Param("mesh", "light.vertex_positions", kind="vertices", h=2e-2),
                 Param("mesh", "light.vertex_positions", kind="vertex", h=2e-2)]


def _weights(img):
    rng = np.random.default_rng(0)
    return mi.TensorXf(rng.uniform(0.5, 1.5, img.shape).astype(np.float32))


def _loss(img, W):
    return dr.sum((img * W).array)


def _value(x):
    return float(dr.detach(x)[0])


def _setup(p):
    scene = SCENES[p.scene]()
    params = mi.traverse(scene)
    if p.kind == "translate":   # the light rectangle's to_world (the one with an emitter)
        emitter_shape = [k[: -len("emitter.radiance")] for k in params.keys() if k.endswith("emitter.radiance")][0]
        p.contains = emitter_shape
    p.setup(params)
    return scene, params


def _fd(scene, params, p, W, integ, h):
    vals = []
    for s in (1, -1):
        p.apply(params, s * h)
        img = np.asarray(mi.render(scene, params, integrator=integ, seed=SEED_GRAD), dtype=np.float64)
        vals.append(float(np.sum(img * np.asarray(W, dtype=np.float64))))   # float64 sum
    p.apply(params, 0.0)
    return (vals[0] - vals[1]) / (2 * h)


def _unshadowed(scene, params, p, integ):
    """1 on the pixels whose shadow term is exactly 0 in every image the central differences
    render (theta in {0, +-h, +-h/2}), else 0: the residual image equals the analytic one there.
    Computed from primal renders alone, independently of the AD result."""
    analytic = _integrator("none")
    keep = None
    for theta in (0.0, p.h, -p.h, p.h / 2, -p.h / 2):
        p.apply(params, theta)
        a = np.asarray(mi.render(scene, params, integrator=integ, seed=SEED_GRAD))
        b = np.asarray(mi.render(scene, params, integrator=analytic, seed=SEED_GRAD))
        k = np.all(a == b, axis=2, keepdims=True)
        keep = k if keep is None else keep & k
    p.apply(params, 0.0)
    return np.broadcast_to(keep, a.shape).astype(np.float32)


def image_gradient_check(p, mode, shadows="residual", exclude_shadowed=False):
    """(AD value, FD at h, FD at h/2) of d(loss)/d(theta). ``exclude_shadowed``: the loss weights
    are 0 on the pixels where the shadow term is not 0 (:func:`_unshadowed`)."""
    scene, params = _setup(p)
    integ = _integrator(shadows)
    img0 = mi.render(scene, params, integrator=integ, seed=SEED_GRAD)
    W = _weights(img0)
    if exclude_shadowed:
        keep = _unshadowed(scene, params, p, integ)
        assert 0.2 < keep.mean() < 0.99, keep.mean()   # some pixels shadowed, most not
        W = mi.TensorXf(np.asarray(W) * keep)
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    p.apply(params, theta)
    img = mi.render(scene, params, integrator=integ, seed=SEED, seed_grad=SEED_GRAD)
    if mode == "reverse":
        dr.backward(_loss(img, W))
        ad = float(dr.grad(theta)[0])
    else:
        dr.forward(theta)
        ad = _value(_loss(dr.grad(img), W))
    dr.disable_grad(theta)
    p.apply(params, 0.0)
    fd1 = _fd(scene, params, p, W, integ, p.h)
    fd2 = _fd(scene, params, p, W, integ, p.h / 2)
    del scene, params, integ
    return ad, fd1, fd2


def _assert_close(p, ad, fd1, fd2):
    spread = abs(fd1 - fd2)
    assert spread <= 2e-3 * abs(fd2), f"{p}: central differences not converged: {fd1} vs {fd2}"
    assert abs(fd2) > 0, p
    assert abs(ad - fd2) <= 2e-3 * abs(fd2) + 2 * spread, f"{p}: AD {ad} vs FD {fd2} (h: {fd1})"


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("p", PARAMS, ids=repr)
def test_image_gradient_vs_central_differences(clean, p, mode):
    ad, fd1, fd2 = image_gradient_check(p, mode)
    print(f"\n{p} {mode}: AD {ad:.6g}, FD {fd2:.6g} (h) / {fd1:.6g} (2h), rel {abs(ad / fd2 - 1):.1e}")
    _assert_close(p, ad, fd1, fd2)


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("p", SPHERE_VERTEX, ids=repr)
def test_vertex_gradient_with_sphere_analytic(clean, p, mode):
    """Light vertices, the glossy sphere in view, the analytic image (every pixel)."""
    ad, fd1, fd2 = image_gradient_check(p, mode, shadows="none")
    print(f"\n{p} {mode} (shadows none): AD {ad:.6g}, FD {fd2:.6g} (h) / {fd1:.6g} (2h)")
    _assert_close(p, ad, fd1, fd2)


@pytest.mark.parametrize("p", SPHERE_VERTEX[:1], ids=repr)
def test_vertex_gradient_with_sphere_unshadowed_pixels(clean, p):
    """The same with shadows="residual", on the pixels whose shadow term is 0 (the shadow term's
    light-geometry derivative is not differentiated, docs/design.md §9.5)."""
    ad, fd1, fd2 = image_gradient_check(p, "reverse", exclude_shadowed=True)
    print(f"\n{p} reverse (unshadowed pixels): AD {ad:.6g}, FD {fd2:.6g} (h) / {fd1:.6g} (2h)")
    _assert_close(p, ad, fd1, fd2)


@pytest.mark.parametrize("p", SPHERE_VERTEX[:1], ids=repr)
def test_vertex_gradient_with_sphere_without_specular_cull(clean, monkeypatch, p):
    """The same without the specular cull (docs/design.md §4.4.3): the specular terms it drops
    (lights far outside the sphere's lobe, many of them cut by R's horizon) are differentiated
    too; the negative control below fails this very check."""
    monkeypatch.setattr(edge_topology, "CULL_SPECULAR", False)
    ad, fd1, fd2 = image_gradient_check(p, "reverse", shadows="none")
    print(f"\n{p} reverse (shadows none, no specular cull): AD {ad:.6g}, FD {fd2:.6g} (h) / {fd1:.6g} (2h)")
    _assert_close(p, ad, fd1, fd2)


def test_negative_control_empty_piece_at_horizon(clean, monkeypatch):
    """The former defect put back (an empty arc piece's end pinned to the horizon, so it gets a
    lambda1-derivative): the sphere's vertex gradient no longer matches central differences.
    Without the specular cull: the pieces at R's horizon belong to lights far outside the lobe,
    whose specular terms the cull drops (no derivative of them is formed)."""
    monkeypatch.setattr(edge_topology, "CULL_SPECULAR", False)
    true_fn = kgrad.arc_partials

    def pinned(n1, sigma, k, lam1, dlam, horizon, *rest):
        return true_fn(n1, sigma, k, lam1, dlam, horizon | (lam1 + dlam >= np.pi / 2), *rest)

    monkeypatch.setattr(kgrad, "arc_partials", pinned)
    ad, fd1, fd2 = image_gradient_check(SPHERE_VERTEX[0], "reverse", shadows="none")
    with pytest.raises(AssertionError):
        _assert_close(SPHERE_VERTEX[0], ad, fd1, fd2)


def test_negative_control_wrong_n_partial(clean, monkeypatch):
    """dL/dn off by 20 %: the exponent gradient no longer matches central differences."""
    true_fn = kgrad.arc_partials

    def wrong(*args):
        d_n, d_s, d_1, d_2 = true_fn(*args)
        return d_n * 1.2, d_s, d_1, d_2

    monkeypatch.setattr(kgrad, "arc_partials", wrong)
    ad, fd1, fd2 = image_gradient_check(PARAMS[0], "reverse")
    with pytest.raises(AssertionError):
        _assert_close(PARAMS[0], ad, fd1, fd2)


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_paper_method_refuses_derivatives(clean, mode):
    """hintegral with method='paper' under AD: one clear error naming the method (not a Dr.Jit
    loop error or silently wrong gradients); the primal render itself still works."""
    from mitsuba_hintegral.errors import ParameterError, root_cause
    scene = _plane_rect()
    params = mi.traverse(scene)
    integ = mi.load_dict({"type": "hintegral", "method": "paper", "shadows": "none"})
    key = _key(params, "bsdf.exponent")
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    params[key] = params[key] + theta
    params.update()
    img = mi.render(scene, params, integrator=integ, seed=1)
    assert np.all(np.isfinite(np.asarray(dr.detach(img))))
    with pytest.raises(Exception) as e:
        if mode == "reverse":
            dr.backward(dr.sum(img.array))
        else:
            dr.forward(theta)
    err = root_cause(e.value)
    assert isinstance(err, ParameterError), repr(err)
    assert "method='paper'" in str(err) and "'arc'" in str(err)


_SCRIPT = r"""
import sys
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
dr.set_log_level(dr.LogLevel.Warn)
import mitsuba_hintegral
for path in sys.argv[1:]:
    scene = mi.load_file(path, res=16, spp=1)
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith(("exponent", "emitter.radiance", "reflectance.value"))]
    light = [k[: -len("emitter.radiance")] + "to_world" for k in keys if k.endswith("emitter.radiance")][0]
    T0 = mi.Transform4f(params[light])
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    for k in keys:
        dr.enable_grad(params[k])
    params[light] = mi.Transform4f().translate(mi.Vector3f(0.01, 0.02, 0.0) * theta) @ T0
    params.update()
    img = mi.render(scene, params, seed=1, seed_grad=2)
    dr.backward(dr.sum(img.array))
    print("grads", path, dr.grad(theta), [dr.grad(params[k]) for k in keys])
    for k in keys:
        dr.disable_grad(params[k])
    dr.disable_grad(theta)
    params[light] = T0
    params.update()
    theta = mi.Float(0.0)   # forward mode as in Mitsuba's tutorials: a scalar driving a parameter
    dr.enable_grad(theta)
    params[keys[0]] = params[keys[0]] + theta
    params.update()
    img = mi.render(scene, params, seed=1, seed_grad=2)
    dr.forward(theta)
    print("tangent", path, dr.sum(dr.grad(img).array))
"""

# shadows on without occluders, with an occluding ball (non-zero shadow term), and the
# small-light forms (fan rule, telescoped n = 1 sum)
_WARN_SCENES = ["plane_rect.xml", "ball_over_floor.xml", "small_light.xml"]


def test_backward_and_forward_print_no_warnings():
    """Reverse passes (material, radiance and light-geometry parameters at once) and forward
    passes through mi.render print nothing on stderr (Dr.Jit logs its warnings, e.g. 'forcing
    conditional statement to symbolic mode', there), in a subprocess, on scenes with shadows on
    (with and without an occluder) and with the small-light forms."""
    import os
    import subprocess
    import sys
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    scenes = [str(ROOT / "scenes" / s) for s in _WARN_SCENES]
    r = subprocess.run([sys.executable, "-c", _SCRIPT, *scenes],
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("grads") == len(scenes) and r.stdout.count("tangent") == len(scenes)
    assert "forcing conditional" not in r.stderr
    assert r.stderr.strip() == "", r.stderr[:3000]
