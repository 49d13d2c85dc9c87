"""The edge loop's error-bounded specular cull (docs/design.md §4.4.3).

Per lane and light group, the culled loop drops the group's specular H-integrals (keeps the
diffuse ones) where ``group_bounds.specular_log_bound`` -- an upper bound of the group's normalised
lobe mass q = (n+1)/(2 pi) int_{P, N.w >= 0, R.w >= 0} (R.w)^n dw from its bounding sphere -- is
within 0.1 tol of the yardstick Y = min(1, 2 (1 - cos delta)) (``specular_log_yardstick``, delta
the half-angle of the sphere's cap). The value dropped, k_s L_e q, is then at most
0.1 tol k_s L_e Y <= 0.1 tol k_s L_e.

* the bound is an upper bound: random convex and non-convex polygons, shading normals, mirror
  directions (many just outside the light's cap, where the bound is tight) and exponents
  1 ... 1e4, against the brute-force quadrature of exactly q (tests/helpers/bruteforce.py, with
  its error bound added); negative controls: the same bound without the cap's half-angle in
  psi_min, or without the lobe's normalisation n + 1, fails somewhere;
* where the loop's group entry drops a group on the many-light room, brute force finds
  q <= 0.1 tol Y, and it drops a fair share of the (lane, group) pairs;
* images: culled and unculled renders differ by at most 0.1 tol max(k_s) sum_j L_e,j Y_j per
  pixel (Y_j from light j's distance to the nearest other surface; plus float32 rounding) on the
  16-light room and three shipped scenes (small_light.xml: tiny lights of radiance 1e8, where a
  budget of 0.1 tol k_s L_e alone would drop their whole highlight), and the cull does change
  them; a cull with a budget 1e4 times too large exceeds that, and so does the absolute budget
  0.1 tol k_s L_e without Y on small_light.xml (negative controls); the shipped
  scenes still pass their path-traced reference comparisons with the cull on;
* shadows: the shadow estimator leaves the specular integrand out for a chosen group whose
  specular term was dropped (it is unbiased for the analytic value actually used), and the
  reservoir's flag follows the chosen group;
* ``edge_topology.CULL_SPECULAR = False`` renders what the loop computes when the cull never
  fires (up to float32 rounding).
"""
import math
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.render.edge_topology import NO_GROUP

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio
from mitsuba_hintegral.render import edge_topology, group, group_bounds, lanes, polygons, shadows
from mitsuba_hintegral.render.jit import _owned
from mitsuba_hintegral.render.scene_support import light_shapes
from helpers import bruteforce, light_rooms, paths
from helpers.paths import ROOT

TOL = 1e-5                      # the integrator's default tol (the renders below use it)
BUDGET = 0.1 * TOL              # the cull's budget on q
RES = 40
SCENES = ("coloured_lights", "star_mesh", "small_light")


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perp(u, rng):
    """A random unit vector perpendicular to the unit vector ``u``."""
    v = np.cross(u, rng.normal(size=3))
    return v / np.linalg.norm(v)


def _rotate(u, axis, angle):
    """u rotated by ``angle`` about the unit ``axis`` perpendicular to it."""
    return math.cos(angle) * u + math.sin(angle) * np.cross(axis, u)


def _outline(kind, rng):
    """Corners (K, 2) of a plane polygon of extent about 1, counter-clockwise."""
    if kind == "rect":
        a, b = rng.uniform(0.2, 1, 2)
        return np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
    if kind == "tri":
        t = np.sort(rng.uniform(0, 2 * np.pi, 3))
        return np.stack([np.cos(t), np.sin(t)], 1)
    if kind == "L":
        return np.array([[0, 0], [1, 0], [1, .4], [.4, .4], [.4, 1], [0, 1]]) - 0.4
    if kind == "star":
        t = np.arange(10) * np.pi / 5
        r = np.where(np.arange(10) % 2 == 0, 1.0, rng.uniform(0.25, 0.6))
        return np.stack([r * np.cos(t), r * np.sin(t)], 1)
    raise ValueError(kind)


def _cases(seed, K):
    """K random (corners V (relative to the shading point x = 0), R, N, n) with the polygon's
    reference point and radius as the edge buffer makes them (polygons.reference_point)."""
    rng = np.random.default_rng(seed)
    out = []
    kinds = ("rect", "tri", "L", "star")
    while len(out) < K:
        kind = kinds[len(out) % len(kinds)]
        u = _unit(rng.normal(size=3))                        # towards the light
        nrm = _unit(-u + rng.uniform(0, 1.5) * _perp(u, rng))  # its front normal, facing x
        e1 = _perp(nrm, rng)
        e2 = np.cross(nrm, e1)
        size = 10 ** rng.uniform(-2.3, -0.1)                 # rho from about 0.005 to 0.9
        O = _outline(kind, rng) * size
        V = u + O[:, :1] * e1 + O[:, 1:] * e2
        c, r, _ = polygons.reference_point(nrm, [V])
        d = np.linalg.norm(c)
        if r >= 0.98 * d or abs(np.dot(c, nrm)) < 0.05 * d:
            continue
        n = 10 ** rng.uniform(0, 4)
        delta = math.asin(r / d)
        mode = rng.integers(5)
        if mode <= 1:     # just outside the cap, within a few lobe widths: the tight regime
            theta = delta + rng.uniform(0, 6 / math.sqrt(n))
        elif mode == 2:   # inside the cap
            theta = rng.uniform(0, delta)
        elif mode == 3:   # anywhere
            theta = rng.uniform(0, math.pi)
        else:             # near the lobe's horizon
            theta = delta + math.pi / 2 + rng.uniform(-0.3, 0.3)
        ch = c / d
        R = _rotate(ch, _perp(ch, rng), min(theta, math.pi))
        N = _unit(R + rng.uniform(0.1, 2) * _unit(rng.normal(size=3)))
        if np.dot(N, R) <= 0.02:        # the integrator's R has N.R = N.wo > 0
            continue
        out.append(dict(V=V, c=c, r=r, R=R, N=N, n=n))
    return out


def _package_log_bound(cases):
    """group_bounds.specular_log_bound in the loop's float32 arithmetic (p = c - x, rho = r / |p|)."""
    V3 = lambda key: mi.Vector3f(*(mi.Float(np.array([k[key][j] for k in cases])) for j in range(3)))
    p, R = V3("c"), V3("R")
    pn = dr.norm(p)
    rho = mi.Float(np.array([k["r"] for k in cases])) / pn
    n1 = mi.Float(np.array([k["n"] for k in cases])) + 1
    return np.array(group_bounds.specular_log_bound(R, n1, p, pn, rho), dtype=np.float64)


def _numpy_log_bound(k, cap_angle=True, normalised=True):
    """log of (n+1) max(cos psi_min, 0)^n (1 - cos delta) in float64 (the derivation's formula,
    docs/design.md §4.4.3), or the variants of the negative controls: psi_min = theta_c
    (``cap_angle=False``), or without the lobe's normalisation n + 1 (``normalised=False``)."""
    c, r, R, n = k["c"], k["r"], k["R"], k["n"]
    d = np.linalg.norm(c)
    delta = math.asin(r / d)
    theta = math.atan2(np.linalg.norm(np.cross(R, c)), np.dot(R, c))
    psi = max(0.0, theta - delta) if cap_angle else theta
    if psi >= math.pi / 2:
        return -math.inf
    return ((math.log(n + 1) if normalised else 0.0) + n * math.log(math.cos(psi))
            + math.log(1 - math.cos(delta)))


def _numpy_cos_psi(k):
    """cos psi_min of the derivation (float64)."""
    c, r, R = k["c"], k["r"], k["R"]
    theta = math.atan2(np.linalg.norm(np.cross(R, c)), np.dot(R, c))
    return math.cos(max(0.0, theta - math.asin(r / np.linalg.norm(c))))


def _bruteforce_q(k, rtol=1e-6):
    """q = (n+1)/(2 pi) int_{P, N.w >= 0, R.w >= 0} (R.w)^n dw, plus its quadrature error bound."""
    v, e = bruteforce.lobe_reference(k["V"], k["R"], k["n"], N=k["N"], rtol=rtol)
    return (k["n"] + 1) / (2 * math.pi) * (v + e)


@pytest.fixture(scope="module")
def bound_cases():
    cases = _cases(11, 240)
    q = np.array([_bruteforce_q(k) for k in cases])
    return cases, q


def _log(q):
    with np.errstate(divide="ignore"):
        return np.log(q)


def test_bound_is_an_upper_bound_of_the_lobe_mass(variant_llvm_ad_rgb, bound_cases):
    cases, q = bound_cases
    lb = _package_log_bound(cases)
    assert np.all(np.isfinite(lb) | (lb == -np.inf))
    bad = np.flatnonzero(lb < _log(q))
    assert len(bad) == 0, [(cases[i]["n"], lb[i], _log(q[i])) for i in bad[:5]]
    # the cases probe the bound where it matters: many have q near the budget or above, and the
    # bound is within 100x of q on a fair share of those with q > 1e-12 (it is not vacuous)
    lq = _log(q)
    live = lq > math.log(1e-12)
    assert live.sum() > 100
    assert np.mean(lb[live] - lq[live] < math.log(100)) > 0.3
    assert np.sum(lb <= math.log(BUDGET)) > 40      # and many would be dropped


def test_package_bound_is_the_derived_formula(variant_llvm_ad_rgb, bound_cases):
    """The float32 bound agrees with the float64 formula (up to its float32 margin), so the
    negative controls below are variants of the very bound the loop uses."""
    cases, _ = bound_cases
    lb = _package_log_bound(cases)
    ref = np.array([_numpy_log_bound(k) for k in cases])
    fin = np.isfinite(ref) & (ref > -1e4)
    assert fin.sum() > 150
    # COS_MARGIN = 2e-6 on cos(psi_min) raises n log cos psi_min by up to n 2e-6 / cos psi_min,
    # cos psi_min's float32 rounding (a few ulp, 5e-7) moves it by n 5e-7 / cos psi_min more
    n = np.array([k["n"] for k in cases])
    cos_psi = np.array([_numpy_cos_psi(k) for k in cases])
    ref = np.where(fin, ref, 0)
    lo = ref - 1e-4 * np.abs(ref) - 1e-4
    hi = ref + n * 2.5e-6 / np.maximum(cos_psi, 1e-3) + 1e-4 * np.abs(ref) + 1e-4
    assert np.all(lb[fin] >= lo[fin])
    assert np.all(lb[fin] <= hi[fin])


@pytest.mark.parametrize("variant", [dict(cap_angle=False), dict(normalised=False)])
def test_negative_control_a_weaker_bound_fails(variant_llvm_ad_rgb, bound_cases, variant):
    """psi_min = theta_c (the cap's half-angle not subtracted) or the lobe without its
    normalisation n + 1: below the brute-force q somewhere, so the test above has teeth."""
    cases, q = bound_cases
    lb = np.array([_numpy_log_bound(k, **variant) for k in cases])
    assert np.sum(lb < _log(q) - 1e-6) >= 3


def _yardstick(rho):
    """Y = min(1, 2 (1 - cos asin(rho))) in float64."""
    rho = min(float(rho), 1.0)
    return min(1.0, 2 * rho * rho / (1 + math.sqrt(1 - rho * rho)))


def test_yardstick_is_the_formula(variant_llvm_ad_rgb):
    rho = np.array([1e-6, 1e-3, 0.05, 0.3, 0.7, 0.99, 1.0, 3.0])
    y = np.exp(np.array(group_bounds.specular_log_yardstick(mi.Float(rho)), dtype=np.float64))
    assert np.allclose(y, [_yardstick(r) for r in rho], rtol=1e-5)


def _room_edges(n_lights):
    scene = mi.load_dict(light_rooms.room(mi, n_lights, res=8))
    edges = edge_topology.gather_edges(light_shapes(scene))
    edges["log_budget"] = dr.opaque(mi.Float, math.log(BUDGET))
    return scene, edges


def test_group_entry_drops_only_negligible_groups(clean):
    """On the 16-light room, random shading points, normals, mirror directions and exponents:
    where _group_start gives a group the form SKIP, the brute-force q of that light at that point
    is within the budget; it drops a fair share of the pairs, and never without spec_cull."""
    scene, edges = _room_edges(16)
    rng = np.random.default_rng(7)
    K = 300
    X = rng.uniform([-1.9, 0.05, -1.9], [1.9, 2.9, 1.9], size=(K, 3))
    Nn = _unit(rng.normal(size=(K, 3)))
    Rn = _unit(Nn + rng.uniform(0.2, 2, (K, 1)) * _unit(rng.normal(size=(K, 3))))
    Rn = np.where((np.sum(Rn * Nn, 1) > 0.02)[:, None], Rn, Nn)
    n = 10 ** rng.uniform(0, 3, K)
    A = np.array(edges["a"]).reshape(3, -1).T
    starts = np.flatnonzero(np.r_[True, edges["last_host"][:-1]])
    ends = np.flatnonzero(edges["last_host"]) + 1
    V3 = lambda M: mi.Vector3f(*(mi.Float(M[:, j]) for j in range(3)))
    x, N, R, n1 = V3(X), V3(Nn), V3(Rn), mi.Float(n + 1)
    dropped, checked, live = 0, 0, 0
    for s, e in zip(starts, ends):
        i = mi.UInt32(np.full(K, s, np.uint32))
        oa = dr.gather(mi.Vector3f, edges["oa"], i)
        nf = dr.gather(mi.Vector3f, edges["normal"], i)
        out = {}
        for sc in (False, True):
            sp = lanes.ShadingPoint(x, N, R, n1, None, None, None, mi.Bool(True))
            out[sc] = group._group_start(dict(edges, spec_cull=sc), i, sp, oa,
                                         group._group_reads(edges, i)._replace(normal=nf), cull=True)
        assert not np.any(np.array(out[False][4]) == group.SKIP)
        form, skip = np.array(out[True][4]), np.array(out[True][5])
        assert np.array_equal(np.array(out[True][3]), np.array(out[False][3]))  # diffuse flags
        drop = form == group.SKIP
        assert not np.any(drop & skip)                   # a culled light is not also dropped
        # elsewhere the form is the unculled one
        assert np.array_equal(form[~drop], np.array(out[False][4])[~drop])
        rho = np.array(out[True][2], dtype=np.float64)
        for k in np.flatnonzero(drop)[:12]:
            q = _bruteforce_q(dict(V=A[s:e] - X[k], R=Rn[k], N=Nn[k], n=n[k]), rtol=1e-4)
            assert q <= BUDGET * _yardstick(rho[k]), (s, k, q)
            checked += 1
        dropped += int(drop.sum())
        live += int((~skip).sum())
    assert checked > 100
    assert 0.1 < dropped / live < 0.95


# ------------------------------------------------------------------------------------------------
#  Images
# ------------------------------------------------------------------------------------------------
def _render(scene, integ, spec, seed=5, spp=1):
    try:
        edge_topology.CULL_SPECULAR = spec
        return np.array(mi.render(scene, integrator=integ, seed=seed, spp=spp))
    finally:
        edge_topology.CULL_SPECULAR = True


def _rounding(a, b):
    """Float32 rounding allowance of one pixel value (the two loops are different kernels), as
    in tests/render/test_light_culling.py."""
    return 8 * np.finfo(np.float32).eps * np.maximum(np.abs(a), np.abs(b)) + 1e-30


def _box_distance(c, lo, hi):
    """Distance from the point c to the box [lo, hi]."""
    return float(np.linalg.norm(np.maximum(0, np.maximum(lo - c, c - hi))))


def _budget(scene):
    """0.1 tol max(k_s) sum_j max(L_e,j) Y_j: the proven bound on a pixel's change (per channel),
    with Y_j = min(1, 2 (1 - cos delta_j)) at light group j's smallest possible distance d_j to a
    glossy shading point (its reference point c_j to the nearest bounding box of a shape with a
    lobe; only those can lose a specular term): rho_j <= r_j / d_j wherever the cull acts."""
    edges = edge_topology.gather_edges(light_shapes(scene))
    C = np.array(edges["center"], dtype=np.float64).reshape(3, -1).T + \
        np.array(edges["center_lo"], dtype=np.float64).reshape(3, -1).T
    r = np.array(edges["radius"], dtype=np.float64)
    rad = np.array(edges["radiance"], dtype=np.float64).reshape(3, -1).T
    glossy = [o for o in scene.shapes() if o.bsdf() is not None and o.bsdf().has_attribute("exponent")]
    ks = max(float(np.max(np.array(o.bsdf().eval_attribute_3(
        "specular_reflectance", dr.zeros(mi.SurfaceInteraction3f))))) for o in glossy)
    assert glossy and ks > 0
    boxes = [(np.array(o.bbox().min), np.array(o.bbox().max)) for o in glossy]
    total = 0.0
    for s in np.flatnonzero(np.r_[True, edges["last_host"][:-1]]):
        d = min(_box_distance(C[s], lo, hi) for lo, hi in boxes)
        total += float(np.max(rad[s])) * (1.0 if d <= r[s] else _yardstick(r[s] / d))
    assert total > 0
    return BUDGET * ks * total


def _scenes():
    yield "room16", mi.load_dict(light_rooms.room(mi, 16, res=RES))
    for name in SCENES:
        yield name, reference.load_scene(paths.scene(name), resolution=(RES, RES))


def test_culled_images_within_the_budget(clean):
    integ = mi.load_dict({"type": "hintegral", "shadows": "none", "tol": TOL})
    for name, scene in _scenes():
        a, b = _render(scene, integ, True), _render(scene, integ, False)
        assert np.mean(b) > 0.01, name
        diff = np.abs(a - b)
        assert np.all(diff <= _budget(scene) + _rounding(a, b)), (name, diff.max(), _budget(scene))
        assert np.any(a != b), name      # the cull acts on this scene
        assert np.all(a <= b + _rounding(a, b)), name   # it only ever removes light
        del scene


def test_negative_control_a_too_large_budget_exceeds_it(clean, monkeypatch):
    """A cull whose bound is 1e4 times too small (budget 1e4 x 0.1 tol) changes the room's image by
    more than the proven budget: the comparison above can fail."""
    real = group_bounds.specular_log_bound
    monkeypatch.setattr(group_bounds, "specular_log_bound",
                        lambda *a: real(*a) - math.log(1e4))
    integ = mi.load_dict({"type": "hintegral", "shadows": "none", "tol": TOL})
    scene = mi.load_dict(light_rooms.room(mi, 16, res=RES))
    a, b = _render(scene, integ, True), _render(scene, integ, False)
    assert np.max(np.abs(a - b) - _rounding(a, b)) > _budget(scene)


def test_negative_control_an_absolute_budget_loses_small_highlights(clean, monkeypatch):
    """The budget 0.1 tol k_s L_e without the cap's yardstick (Y = 1): on small_light.xml (tiny
    lights of radiance 1e8) it drops most of the highlights, far beyond the proven budget."""
    monkeypatch.setattr(group_bounds, "specular_log_yardstick", lambda rho: mi.Float(0) * rho)
    integ = mi.load_dict({"type": "hintegral", "shadows": "none", "tol": TOL})
    scene = reference.load_scene(paths.scene("small_light"), resolution=(RES, RES))
    a, b = _render(scene, integ, True), _render(scene, integ, False)
    assert np.max(np.abs(a - b)) > 1e3 * _budget(scene)
    assert np.mean(a) < 0.9 * np.mean(b)


def test_room_with_shadows_renders_with_the_cull(clean):
    """With shadows (the reservoir carrying the cull's flag), the culled room is finite and close
    to the unculled one in the mean (the light choice moves with the values, so pixels differ by
    the shadow term's noise)."""
    scene = mi.load_dict(light_rooms.room(mi, 16, res=RES, shadows="residual"))
    integ = scene.integrator()
    a, b = _render(scene, integ, True, spp=4), _render(scene, integ, False, spp=4)
    assert np.all(np.isfinite(a))
    assert abs(np.mean(a) - np.mean(b)) < 0.02 * np.mean(b)


@pytest.mark.parametrize("name", SCENES)
def test_shipped_scene_passes_its_reference_with_the_cull(clean, name):
    """test_regression's comparison with the path-traced reference (tol 1e-5, the default), the
    specular cull on whatever the module's default."""
    from render.test_regression import REFS, analytic
    ref_path = os.path.join(REFS, name + ".exr")
    ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(ref_path)[0])
    h, w = ref_mean.shape[:2]
    old = edge_topology.CULL_SPECULAR
    try:
        edge_topology.CULL_SPECULAR = True
        img = analytic(paths.scene(name), (w, h))
    finally:
        edge_topology.CULL_SPECULAR = old
    stats = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
    assert stats.ok, "\n".join(stats.lines())


# ------------------------------------------------------------------------------------------------
#  Shadows: the estimator leaves a dropped group's specular integrand out
# ------------------------------------------------------------------------------------------------
def test_reservoir_flag_follows_the_chosen_group():
    rng = np.random.default_rng(3)
    W = 4096
    res = shadows.reservoir_init(mi.Float(rng.uniform(size=W)), spec_flag=True)
    assert len(res) == 7
    flags = [False, True, True, False, True]
    for j, f in enumerate(flags):
        U = mi.Color3f(float(j + 1))
        res = shadows.reservoir_step(res, mi.Bool(True), mi.UInt32(j),
                                     shadows.Offer(U, U, 0 * U, mi.Float(0), dropped=mi.Bool(f)))
    g, s = np.array(res[2]), np.array(res[6])
    assert set(np.unique(g)) == set(range(len(flags)))
    assert np.array_equal(s, np.array(flags, dtype=np.float32)[g])


def _shadow_setup():
    """Points on a floor z = 0 under an occluder (z = 0.5) and an L-shaped light (z = 1, facing
    down, tests/render/test_shadows.py's), as shadow_correction sees them."""
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene",
        "floor": {"type": "rectangle", "to_world": T().scale(4)},
        "occ": {"type": "rectangle", "to_world": T().translate([0.3, 0.3, 0.5]) @ T().scale(0.25)}})
    L_TRIS = np.array([[[0, 0, 1], [1, 0, 1], [1, .4, 1]], [[0, 0, 1], [1, .4, 1], [0, .4, 1]],
                       [[0, .4, 1], [.4, .4, 1], [.4, 1, 1]], [[0, .4, 1], [.4, 1, 1], [0, 1, 1]]])
    Vf = lambda A: mi.Vector3f(*(_owned(mi.Float, A[:, j]) for j in range(3)))
    sb = dict(p0=Vf(L_TRIS[:, 0]), p1=Vf(L_TRIS[:, 1]), p2=Vf(L_TRIS[:, 2]), first=mi.UInt32([0]),
              count=mi.UInt32([len(L_TRIS)]), radiance=Vf(np.array([[2.0, 2.0, 2.0]])),
              gid=mi.UInt32([0]), max_count=len(L_TRIS),
              # no light face in the scene: every hit occludes
              face_offset=mi.UInt32([NO_GROUP, NO_GROUP]), face_group=mi.UInt32([NO_GROUP, NO_GROUP]))
    W = 1024
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.3, 1.0, size=(W, 2))
    ray = mi.Ray3f(mi.Point3f(mi.Float(xy[:, 0]), mi.Float(xy[:, 1]), mi.Float(np.full(W, 0.2))),
                   mi.Vector3f(0, 0, -1))
    si = scene.ray_intersect(ray)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, W)
    return scene, sampler, si, sb, W


@pytest.mark.parametrize("kd_value", [0.0, 0.4])
def test_shadow_term_leaves_a_dropped_specular_out(clean, kd_value):
    """shadow_correction with the reservoir's flag set equals the correction of the same samples
    with k_s = 0 (bit for bit; for k_d = 0 it is exactly 0), while with the flag clear it has a
    specular part: the estimate is of the occluded part of the value actually used."""
    out = {}
    for flag, ks_value in ((1.0, 0.5), (0.0, 0.5), (0.0, 0.0)):
        scene, sampler, si, sb, W = _shadow_setup()
        N = mi.Vector3f(0, 0, 1)
        R = dr.normalize(mi.Vector3f(0.2, 0.1, 1.0))
        n = mi.Float(20.0)
        kd, ks = mi.Color3f(kd_value), mi.Color3f(ks_value)
        U = mi.Color3f(1.0)
        res = (mi.Float(0.5), mi.Float(1.0), mi.UInt32(0), U, mi.Float(0), mi.Float(0),
               mi.Float(flag))
        corr = shadows.shadow_correction(shadows.ShadowConfig("residual", scene, sb, 4), sampler, si,
                                         lanes.ShadingPoint(si.p, N, R, None, kd, ks, None, si.is_valid(), n=n), res)
        out[(flag, ks_value)] = np.array(corr)
        del scene
    assert np.array_equal(out[(1.0, 0.5)], out[(0.0, 0.0)])
    assert np.any(out[(0.0, 0.5)] < out[(0.0, 0.0)] - 1e-6)     # the specular part, where kept
    if kd_value == 0:
        assert np.all(out[(1.0, 0.5)] == 0)


# ------------------------------------------------------------------------------------------------
#  CULL_SPECULAR = False: the images of the code before the cull
# ------------------------------------------------------------------------------------------------


def test_off_switch_and_a_never_firing_cull_agree(clean, monkeypatch):
    """``CULL_SPECULAR = False`` renders what the loop computes when the cull never fires (its
    bound made infinite): the switch removes the cull and nothing else. Rows compile to different
    kernels, so equality is up to float32 rounding; a real cull changes the room by more (the
    negative control of test_culled_images_within_the_budget's budget is above)."""
    scenes = [mi.load_dict(light_rooms.room(mi, 16, res=32, shadows="none")),
              reference.load_scene(paths.scene("coloured_lights"), resolution=(32, 32),
                                   params={"spp": "1"})]
    integ = mi.load_dict({"type": "hintegral", "shadows": "none", "tol": TOL})
    try:
        edge_topology.CULL_SPECULAR = False
        off = [np.array(mi.render(sc, integrator=integ, seed=5, spp=1)) for sc in scenes]
        edge_topology.CULL_SPECULAR = True
        on = [np.array(mi.render(sc, integrator=integ, seed=5, spp=1)) for sc in scenes]
        monkeypatch.setattr(group_bounds, "specular_log_bound", lambda *a: mi.Float(math.inf))
        never = [np.array(mi.render(sc, integrator=integ, seed=5, spp=1)) for sc in scenes]
    finally:
        edge_topology.CULL_SPECULAR = True
    for a, b, c in zip(off, never, on):
        assert np.mean(a) > 0.01
        assert np.all(np.abs(a - b) <= _rounding(a, b))
    # the cull does fire in the room: the check above could fail
    assert np.max(np.abs(off[0] - on[0]) - _rounding(off[0], on[0])) > 0
