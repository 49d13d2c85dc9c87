"""``shadows="exact"`` (docs/design.md §8.6) against independent references in Float64.

* Occluder meshes: closed or open as decided on welded vertices, against an independent check
  (tests/helpers/exact_visibility.py), for Mitsuba's own ``cube`` (24 vertices for 12 faces),
  ``rectangle``, the shipped PLY occluders and broken variants (a face missing, a face flipped,
  an edge with three faces).
* The covered integral: the renderer's value with R left out is U - I_cov; at random points it
  is compared with I_cov from exact polygon clipping (every counted triangle cut by the light's
  plane and clipped to the cone of each light triangle, integrated by
  ``helpers.bruteforce.lobe_reference``), for a closed convex mesh, a closed non-convex one (its
  own faces shaded too: it shadows itself), an open plate with a hole, two meshes whose shadows
  overlap, and a non-convex light. Negative controls: a wrong crossing sign, the silhouettes left
  out.
* The shadowed value with R: where layers overlap, the mean over independent calls against a
  midpoint rule over the light with true visibility; where they do not, R is exactly 0 (the
  image with and without R is the same: no shadow noise).
* Fallbacks: a light that an occluder pierces, a shading point inside a closed mesh, a shape that
  is no mesh (a sphere): still the shadowed value, by Monte Carlo there.
"""
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import exact_scenes, exact_visibility as ev
from helpers.exact_scenes import KD, KS, OCCLUDERS, RAD, EXP
from helpers.paths import ROOT
from mitsuba_hintegral.render import exact_shadows, occluders, polygons

T = mi.ScalarTransform4f
MESHES = os.path.join(ROOT, "scenes", "meshes")
_floor, _light, _ttphong = exact_scenes.floor, exact_scenes.light, exact_scenes.ttphong


def _scene(occ, mode="exact", star=False, samples=1):
    d = {"type": "scene", "integrator": {"type": "hintegral", "shadows": mode, "shadow_samples": samples},
         "floor": _floor(), "light": _light(star)}
    d.update(occ)
    return mi.load_dict(d)


def _arrays(shape):
    P, F, _ = polygons.mesh_arrays(shape)
    return P, F


def _geometry(scene):
    """(light triangles, light front normal, [(P, F, closed)] of the occluder meshes)."""
    light = [s for s in scene.shapes() if s.is_emitter()][0]
    LP, LF = _arrays(light)
    tris = LP[LF]
    n = np.cross(tris[0][1] - tris[0][0], tris[0][2] - tris[0][0])
    n /= np.linalg.norm(n)
    meshes = []
    for s in scene.shapes():
        if s.is_mesh() and not s.is_emitter():
            P, F = ev.weld(*_arrays(s))
            meshes.append((P, F, ev.is_closed(F)))
    return tris, n, meshes


def _points(scene, count, seed, on_occluder=False):
    """Random points on the floor (normal +z) and, with ``on_occluder``, on the occluders' upward
    faces, away from the occluders' own edges."""
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-1.3, 1.3, (count, 2)), np.zeros(count)]
    N = np.tile([0.0, 0.0, 1.0], (count, 1))
    if on_occluder:
        _, _, meshes = _geometry(scene)
        pts, nrm = [], []
        for Pm, Fm, _ in meshes:
            for f in Fm:
                a, b, c = Pm[f]
                n = np.cross(b - a, c - a)
                if np.linalg.norm(n) < 1e-9 or a[2] + b[2] + c[2] == 0:
                    continue
                n /= np.linalg.norm(n)
                if n[2] < 0.2:
                    continue
                for _ in range(2):
                    u, v = rng.dirichlet([2, 2, 2])[:2]
                    pts.append(a + u * (b - a) + v * (c - a))
                    nrm.append(n)
        P, N = np.concatenate([P, pts]), np.concatenate([N, nrm])
    return P, N


def _references(scene, P, N):
    """(U, I_cov) per point, exact (Float64), with R = N (seen along the normal)."""
    tris, nl, meshes = _geometry(scene)
    U, C = [], []
    for p, n in zip(P, N):
        counted = np.concatenate([ev.counted_triangles(Pm, Fm, cl, p) for Pm, Fm, cl in meshes])
        U.append(ev.unshadowed_reference(p, n, n, EXP, KD, KS, RAD, tris))
        C.append(ev.covered_reference(p, n, n, EXP, KD, KS, RAD, tris, counted, nl))
    return np.array(U), np.array(C)


@pytest.fixture
def control():
    """exact_shadows.CONTROL for one test, restored afterwards."""
    old = dict(exact_shadows.CONTROL)
    yield exact_shadows.CONTROL
    exact_shadows.CONTROL.update(old)


# ------------------------------------------------------------------------------------------------
#  Closed or open
# ------------------------------------------------------------------------------------------------

def _closed(P, F):
    Pw, Fw, _ = occluders.weld(P, F)
    return occluders.edge_records(Fw)[1]


def test_closed_or_open_on_welded_vertices(clean):
    """Mitsuba's cube (24 vertices) is closed once welded; a rectangle and the plate are open;
    a U block and an icosphere closed; broken variants open: by the package and by the tests'
    own check."""
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube"}, "rect": {"type": "rectangle"},
                          "u": {"type": "ply", "filename": os.path.join(MESHES, "u_block.ply")},
                          "ball": {"type": "ply", "filename": os.path.join(MESHES, "icosphere5120.ply")},
                          "plate": {"type": "ply", "filename": os.path.join(MESHES, "star_hole_plate.ply")}})
    got = {}
    for s in scene.shapes():
        P, F = _arrays(s)
        got[(len(P), len(F))] = _closed(P, F)
        assert _closed(P, F) == ev.is_closed(ev.weld(P, F)[1])
    cube = [s for s in scene.shapes() if s.face_count() == 12][0]
    P, F = _arrays(cube)
    assert len(P) == 24 and not ev.is_closed(F)          # by index it looks open
    assert got[(24, 12)] and got[(2562, 5120)] and got[(20, 36)]
    assert not got[(4, 2)] and not got[(20, 20)]
    assert not _closed(P, F[1:])                          # a face missing
    assert not _closed(P, np.concatenate([F[:1, ::-1], F[1:]]))   # a face flipped
    extra = np.concatenate([F, F[:1] + 0])                # an edge with three (here: a doubled face)
    assert not _closed(P, extra)


@pytest.mark.parametrize("split_meshes", [False, True])
def test_tree_holds_every_edge(split_meshes):
    """Every record is in exactly one leaf; every node's sphere holds its records' ends; with
    mesh indices, no leaf holds edges of two meshes."""
    V, Fv = [], []
    rng = np.random.default_rng(0)
    P = rng.normal(size=(300, 3))
    F = rng.integers(0, 300, (500, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    (ia, ib, f1, o1, f2, o2), _ = occluders.edge_records(F)
    fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    fn /= np.linalg.norm(fn, axis=1)[:, None]
    fd = np.einsum("ij,ij->i", fn, P[F[:, 0]])
    mesh = rng.integers(0, 5, len(ia)) if split_meshes else None
    order, nodes = occluders.build_tree(P[ia], P[ib], fn, fd, np.stack([f1, f2], 1),
                                        (f2 != occluders.NO_FACE) & (o1 + o2 == 0), leaf=8, mesh=mesh)
    assert sorted(order.tolist()) == list(range(len(ia)))
    if split_meshes:
        for j in np.flatnonzero(nodes["count"]):
            ids = order[nodes["start"][j]:nodes["start"][j] + nodes["count"][j]]
            assert len(np.unique(mesh[ids])) == 1
    A, B = P[ia][order], P[ib][order]
    for i in range(len(nodes["count"])):
        lo, hi = i, nodes["escape"][i]
        leaves = [j for j in range(lo, hi) if nodes["count"][j] > 0]
        ids = np.concatenate([np.arange(nodes["start"][j], nodes["start"][j] + nodes["count"][j]) for j in leaves])
        for X in (A[ids], B[ids]):
            assert np.all(np.linalg.norm(X - nodes["center"][i], axis=1) <= nodes["radius"][i])


# ------------------------------------------------------------------------------------------------
#  The covered integral against exact clipping
# ------------------------------------------------------------------------------------------------

CASES = [("cube", False, False), ("u_block", False, True), ("plate", False, False),
         ("overlap", False, False), ("cube", True, False), ("beyond", False, False)]


@pytest.mark.parametrize("name,star,on_occ", CASES,
                         ids=[f"{n}{'-star_light' if s else ''}{'-self' if o else ''}" for n, s, o in CASES])
def test_covered_integral_against_clipping(clean, control, name, star, on_occ):
    """U - I_cov (R left out) at random points equals the exact reference to float32 accuracy,
    where a tenth of the points or more are covered."""
    control["no_residual"] = True
    scene = _scene(OCCLUDERS[name], star=star)
    P, N = _points(scene, 40, seed=len(name), on_occluder=on_occ)
    got = ev.renderer_values(scene, P, N)
    U, C = _references(scene, P, N)
    covered = C[:, 0] > 1e-3 * U[:, 0].max()
    assert covered.mean() > 0.1
    err = np.abs(got - (U - C))
    assert err.max() < 2e-5 * U.max(), (err.max(), U.max())


@pytest.mark.parametrize("name", ["cube", "plate"])
def test_no_specks(clean, control, name):
    """U - I_cov (R left out) is never below 0 on 100 000 random floor points under a single
    layer (a speck where an edge sum and a layer count disagree would be: with the light
    vertices' layers counted from an offset ray origin instead of x, 4 (cube) and 27 (plate)
    points of these were, by up to -0.3)."""
    control["no_residual"] = True
    scene = _scene(OCCLUDERS[name])
    P, N = _points(scene, 100_000, seed=1)
    got = ev.renderer_values(scene, P, N)
    assert got.min() >= -1e-5 * got.max(), (np.sum(got[:, 0] < -1e-5 * got.max()), got.min())


@pytest.mark.parametrize("hook", ["flip_crossings", "drop_silhouettes"])
def test_negative_controls_fail(clean, control, hook):
    """A wrong crossing sign or missing silhouettes: the same check fails by far."""
    control["no_residual"] = True
    control[hook] = True
    scene = _scene(OCCLUDERS["cube"])
    P, N = _points(scene, 40, seed=4)
    got = ev.renderer_values(scene, P, N)
    U, C = _references(scene, P, N)
    assert np.abs(got - (U - C)).max() > 100 * 2e-5 * U.max()


# ------------------------------------------------------------------------------------------------
#  The shadowed value with R
# ------------------------------------------------------------------------------------------------

def _mean_over_calls(scene, P, N, calls):
    """Mean and standard error of ``calls`` independent evaluations at each point (one
    ``sample()`` call over the points repeated: each lane has its own random stream)."""
    k = len(P)
    vals = ev.renderer_values(scene, np.tile(P, (calls, 1)), np.tile(N, (calls, 1)), seed=3)
    vals = vals.reshape(calls, k, 3)
    return vals.mean(0), vals.std(0, ddof=1) / np.sqrt(calls)


@pytest.mark.parametrize("name", ["overlap", "u_block"])
def test_shadowed_value_where_layers_overlap(clean, name):
    """Where two counted layers overlap, U - I_cov + R (mean of 256 calls of 4 light samples) is
    the shadowed value of a midpoint rule with true visibility, within 4 standard errors plus the
    rule's error."""
    scene = _scene(OCCLUDERS[name], samples=4)
    P, N = _points(scene, 8, seed=7)
    _, _, meshes = _geometry(scene)
    se = _check_mean(scene, P, N, np.concatenate([Pm[Fm] for Pm, Fm, _ in meshes]))
    assert se.max() > 0                  # R was needed at some point (two layers there)


def test_no_shadow_noise_without_overlaps(clean, control):
    """A closed convex occluder and an open plate (no two layers): the renderer's value is the
    same with and without R at every point, i.e. R's samples are exactly 0."""
    for name in ("cube", "plate"):
        scene = _scene(OCCLUDERS[name], samples=4)
        P, N = _points(scene, 40, seed=11)
        a = ev.renderer_values(scene, P, N, seed=1)
        control["no_residual"] = True
        scene = _scene(OCCLUDERS[name], samples=4)
        b = ev.renderer_values(scene, P, N, seed=1)
        control["no_residual"] = False
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------------------------------------
#  Fallbacks
# ------------------------------------------------------------------------------------------------

def _check_mean(scene, P, N, occ_tris, calls=256, spheres=()):
    tris, _, _ = _geometry(scene)
    ref = np.array([ev.visible_reference(p, n, n, EXP, KD, KS, RAD, tris, occ_tris, M=200,
                                         spheres=spheres) for p, n in zip(P, N)])
    mean, se = _mean_over_calls(scene, P, N, calls)
    assert np.all(np.abs(mean - ref) <= 4 * se + 3e-3 * ref.max())
    return se


def test_pierced_light_falls_back(clean):
    """A box that pierces the light: the light is marked as touched (so exact falls back to Monte
    Carlo for it) and the value stays the shadowed one."""
    occ = {"occ": {"type": "cube", "to_world": T().translate([0.3, 0.1, 2.0]).scale([0.15, 0.15, 0.4]),
                   "bsdf": {"type": "diffuse"}}}
    scene = _scene(occ, samples=4)
    P, N = _points(scene, 8, seed=5)
    integ = scene.integrator()
    ev.renderer_values(scene, P, N)
    assert integ._plan["occluders"].touching == [True]
    _, _, meshes = _geometry(scene)
    _check_mean(scene, P, N, np.concatenate([Pm[Fm] for Pm, Fm, _ in meshes]))


BALL = {"type": "sphere", "center": [-0.3, 0.2, 1.2], "radius": 0.25, "bsdf": {"type": "diffuse"}}


def test_analytic_sphere_beside_a_mesh(clean):
    """A sphere (its proxy polygon in the edge sums, the sliver to R) beside a cube: the mean is
    the shadowed value of the midpoint rule with the true sphere."""
    occ = dict(OCCLUDERS["cube"], ball=BALL)
    scene = _scene(occ, samples=4)
    P, N = _points(scene, 8, seed=6)
    _, _, meshes = _geometry(scene)
    _check_mean(scene, P, N, np.concatenate([Pm[Fm] for Pm, Fm, _ in meshes]),
                spheres=[(BALL["center"], BALL["radius"])])


#: Area of the regular 32-gon over that of its circumscribed circle.
POLYGON_SHARE = 32 * np.sin(2 * np.pi / 32) / (2 * np.pi)
DISK_T = T().translate([0.2, -0.1, 1.1]).rotate([1, 0, 0], 35).rotate([0, 0, 1], 20).scale([0.35, 0.2, 1])
DISK = {"type": "disk", "to_world": DISK_T, "bsdf": {"type": "diffuse"}}


@pytest.mark.parametrize("shape", ["sphere", "disk"])
def test_proxy_shadow_noise_against_residual(clean, shape):
    """Under a sphere (uniformly scaled) or a disk (elliptic: scaled unevenly) alone, exact's
    mean is the midpoint rule's with the true shape (within 4 standard errors, plus the
    sliver's share of the covered part where no sample fell in it), and its variance (the
    sliver only; measured 1.4 % for the sphere, 0.6 % for the disk) is at most a tenth of
    residual's, summed over the points; with a 4-sided proxy (a sliver of 36 % of the area) the
    bound fails."""
    occ, spheres, disks = (({"ball": BALL}, [(BALL["center"], BALL["radius"])], [])
                           if shape == "sphere" else
                           ({"disk": DISK}, [], [np.array(DISK_T.matrix, dtype=np.float64).reshape(4, 4)]))
    P, N = None, None
    var = {}
    for mode, sides in (("exact", 32), ("residual", 32), ("exact", 4)):
        exact_shadows.PROXY_SIDES = sides
        try:
            scene = _scene(occ, mode=mode, samples=4)
            if P is None:
                P, N = _points(scene, 48, seed=5)
            vals = ev.renderer_values(scene, np.tile(P, (64, 1)), np.tile(N, (64, 1)), seed=3)
        finally:
            exact_shadows.PROXY_SIDES = 32
        vals = vals.reshape(64, len(P), 3)
        var[(mode, sides)] = vals.var(0, ddof=1).sum()
        if (mode, sides) == ("exact", 32):
            tris, _, _ = _geometry(scene)
            ref = np.array([ev.visible_reference(p, n, n, EXP, KD, KS, RAD, tris, np.zeros((0, 3, 3)),
                                                 M=200, spheres=spheres, disks=disks) for p, n in zip(P, N)])
            U = np.array([ev.visible_reference(p, n, n, EXP, KD, KS, RAD, tris, np.zeros((0, 3, 3)),
                                               M=200) for p, n in zip(P, N)])
            # the sliver is a rare event for R: where no sample lands in it (se = 0) the mean
            # misses it whole, at most its share of the covered part (1.5: the perspective
            # map to the light and g's variation over the sliver)
            se = vals.std(0, ddof=1) / 8
            sliver = 1 - POLYGON_SHARE
            assert np.all(np.abs(vals.mean(0) - ref) <= 4 * se + 1.5 * sliver * (U - ref) + 1e-4 * ref.max())
    assert var[("residual", 32)] > 0
    assert var[("exact", 32)] <= 0.1 * var[("residual", 32)], var
    assert var[("exact", 4)] > 0.1 * var[("residual", 32)], var


# ------------------------------------------------------------------------------------------------
#  Derivatives (Mitsuba's API, against central differences of exact renders)
# ------------------------------------------------------------------------------------------------

def _grad_scene(shadows="exact"):
    d = {"type": "scene", "integrator": {"type": "hintegral", "shadows": shadows, "hide_emitters": True},
         "sensor": {"type": "perspective", "fov": 45,
                    "to_world": T().look_at(origin=[0, -2.5, 3.5], target=[0, 0, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "floor": _floor(), "light": _light()}
    d.update(OCCLUDERS["cube"])
    return mi.load_dict(d)


def _image_derivative(scene, key, mode, h, seed_grads=(3,)):
    """(AD, central difference) of sum(img) along params[key] (scaled by 1 + theta), one pair
    per gradient seed: the AD render's pixel samples are those of the seed ``seed_grad``, so the
    differences are taken with that seed (lists when there are several seeds)."""
    params = mi.traverse(scene)
    x0 = type(params[key])(params[key])
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    ads = []
    for sg in seed_grads:       # (a propagation consumes the graph: set the parameter each time)
        params[key] = x0 * (1 + theta)
        params.update()
        img = mi.render(scene, params, seed=sg + 1000, seed_grad=sg)
        if mode == "reverse":
            dr.backward(dr.sum(img.array))
            ads.append(float(dr.grad(theta)[0]))
        else:
            dr.forward(theta)
            ads.append(float(dr.sum(dr.grad(img).array)[0]))
    dr.disable_grad(theta)
    fds = []
    for sg in seed_grads:
        vals = []
        for s in (1, -1):
            params[key] = x0 * (1 + s * h)
            params.update()
            vals.append(float(np.sum(np.asarray(mi.render(scene, params, seed=sg), dtype=np.float64))))
        fds.append((vals[0] - vals[1]) / (2 * h))
    params[key] = x0
    params.update()
    return (ads[0], fds[0]) if len(ads) == 1 else (np.array(ads), np.array(fds))


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.parametrize("what", ["floor.bsdf.diffuse_reflectance.value", "floor.bsdf.specular_reflectance.value"])
def test_material_derivatives_through_exact_shadows(clean, what, mode):
    """d(image)/d(k_d), d/d(k_s) of an exact render with a shadowing cube equal central
    differences (the covered part and R are linear in them: exact derivatives)."""
    scene = _grad_scene()
    ad, fd = _image_derivative(scene, what, mode, h=0.05)
    assert abs(ad - fd) <= 2e-3 * abs(fd), (ad, fd)


@pytest.mark.parametrize("what", ["light.emitter.radiance", "floor.bsdf.exponent"])
def test_radiance_and_exponent_derivatives_through_exact_shadows(clean, what):
    """d(image)/d(radiance), d/d(exponent) of an exact render: U's exactly, the covered part's by
    the residual estimator's derivative (unbiased, with its sampling fixed). The mean over 8
    gradient seeds equals central differences of the exact (noise-free here) image at the same
    pixel samples within 4 standard errors + 2e-3."""
    scene = _grad_scene()
    ads, fds = _image_derivative(scene, what, "forward", h=0.02, seed_grads=range(10, 18))
    diff = ads - fds
    mean, se = float(np.mean(diff)), float(np.std(diff, ddof=1) / np.sqrt(len(diff)))
    assert abs(mean) <= 4 * se + 2e-3 * abs(np.mean(fds)), (mean, se, np.mean(fds))


def test_frozen_exact_render_replays(clean):
    """A render with shadows="exact" recorded by dr.freeze replays to the same image (the
    occluder tree and the light groups' arrays are made outside the frozen function)."""
    scene = _grad_scene()
    plain = np.asarray(mi.render(scene, seed=3))

    @dr.freeze
    def frozen(scene, seed):
        return mi.render(scene, seed=seed)

    for _ in range(3):
        img = np.asarray(frozen(scene, mi.UInt32(3)))
    np.testing.assert_array_equal(img, plain)


def test_bad_parameters_are_clear_errors():
    with pytest.raises(Exception, match="'shadows' must be one of residual, ratio, none, exact"):
        mi.load_dict({"type": "hintegral", "shadows": "exactly"})
