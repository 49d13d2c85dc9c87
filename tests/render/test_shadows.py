"""Shadows (docs/design.md section 8): the light sampler of the visibility term and the plugin's
parameters. Image-level checks against Mitsuba's path tracer are in tests/test_shadow_scenes.py."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.render.edge_topology import NO_GROUP

from mitsuba_hintegral import lobe_integral
from mitsuba_hintegral.render import shadows
from mitsuba_hintegral.render.jit import _owned


def _sb(tris, rgb=(1.0, 1.0, 1.0)):
    """A one-group shadow buffer (as shadows.shadow_buffers makes) from a (T, 3, 3) array."""
    T = np.asarray(tris, dtype=np.float64)
    V = lambda A: mi.Vector3f(*(_owned(mi.Float, A[:, j]) for j in range(3)))
    return dict(p0=V(T[:, 0]), p1=V(T[:, 1]), p2=V(T[:, 2]), first=mi.UInt32([0]),
                count=mi.UInt32([len(T)]), radiance=V(np.array([rgb])), gid=mi.UInt32([0]),
                max_count=len(T), face_offset=mi.UInt32([NO_GROUP, NO_GROUP]),
                face_group=mi.UInt32([NO_GROUP, NO_GROUP]))   # no light face in a scene: every hit occludes


# An L-shaped light in the plane z = 1 (4 triangles, non-convex), facing down.
L_TRIS = np.array([[[0, 0, 1], [1, 0, 1], [1, .4, 1]], [[0, 0, 1], [1, .4, 1], [0, .4, 1]],
                   [[0, .4, 1], [.4, .4, 1], [.4, 1, 1]], [[0, .4, 1], [.4, 1, 1], [0, 1, 1]]])
L_LOOP = np.array([[0, 0, 1], [1, 0, 1], [1, .4, 1], [.4, .4, 1], [.4, 1, 1], [0, 1, 1]])


@pytest.mark.parametrize("x, n, c_lobe, normal", [
    ((0.3, 0.3, 0.0), 1.0, 0.0, (0, 0, 1)),      # diffuse only: solid-angle sampling alone
    ((0.8, -0.5, 0.2), 30.0, 0.6, (0, 0, 1)),    # glossy, mixture
    ((-1.0, 0.2, 0.4), 200.0, 0.9, (0, 0, 1)),   # sharp lobe, mostly lobe samples
    ((0.5, 0.5, 0.7), 10.0, 0.7, (0.8, 0, 0.6)), # light straddles the surface's horizon
])
def test_light_sampler_is_unbiased_for_the_unshadowed_integral(x, n, c_lobe, normal):
    """E[g/p] over the mixture sampler equals U = int g dw (the analytic lobe integrals), for
    g = kd/pi max(N.w,0) + ks (n+1)/(2 pi) max(R.w,0)^n [N.w >= 0]: the density is right where
    it is used, every part of the light is covered, and the lobe technique's success
    probability (from the lobe's analytic mass q on the light) is right."""
    N_s = 1 << 20
    x = np.array(x, dtype=np.float64)
    Nn = np.array(normal, dtype=np.float64) / np.linalg.norm(normal)
    N = mi.Vector3f(*map(float, Nn))
    wo = np.array([0.6, -0.2, 0.5]); wo /= np.linalg.norm(wo)
    Rn = 2 * (wo @ Nn) * Nn - wo
    R = mi.Vector3f(*map(float, Rn))
    kd, ks = mi.Color3f(0.4, 0.3, 0.2), mi.Color3f(0.5, 0.5, 0.5) if c_lobe > 0 else mi.Color3f(0)
    sb = _sb(L_TRIS)
    verts = [mi.Vector3f(*map(float, v - x)) for v in L_LOOP]
    I1 = float(lobe_integral(N, 1, verts)[0])
    In = float(lobe_integral(R, n, verts, clip_normal=N)[0])
    q = (n + 1) / (2 * math.pi) * In
    rng = mi.PCG32(N_s, 7)
    xs = mi.Point3f(*[dr.full(mi.Float, float(c), N_s) for c in x])
    nf = mi.Float(n)
    sp = shadows.ShadingPoint(xs, N, R, None, kd, ks, None, mi.Bool(True), n=nf)
    w, t, pdf, hit = shadows.sample_light(sp, shadows.LightChoice(mi.UInt32(0), mi.Float(c_lobe), mi.Float(q)),
                                          sb, rng, mi.Bool(True))
    g = shadows.integrand(w, sp, mi.Color3f(1))
    f = dr.select(hit & (pdf > 0), g / dr.select(pdf > 0, pdf, 1), 0)
    est = np.array(f, dtype=np.float64)  # (3, N_s)
    mean, se = est.mean(axis=1), est.std(axis=1) / math.sqrt(N_s)
    U = np.array(kd, dtype=np.float64).ravel() / math.pi * I1 + \
        np.array(ks, dtype=np.float64).ravel() * (n + 1) / (2 * math.pi) * In
    assert np.all(np.abs(mean - U) <= 5 * se + 1e-4 * U), (mean, U, se)
    # the sampled points lie on the light: its plane z = 1 at distance t along w
    p = np.array(xs + t * w)[:, np.array(hit)]
    assert np.abs(p[2] - 1).max() < 1e-4


def test_reservoir_picks_lights_in_proportion_to_their_value():
    """One uniform offered four lights one after the other keeps light j with probability
    w_j / sum w (Pearson chi-square on the counts), lanes without a light pick none."""
    from scipy.stats import chi2
    N_s = 200_000
    weights = [0.5, 0.0, 2.0, 1.25]
    u = np.random.default_rng(2).random(N_s).astype(np.float32)
    res = shadows.reservoir_init(mi.Float(u))
    for j, wj in enumerate(weights):
        U = mi.Color3f(wj, 0.5 * wj, 1.5 * wj)
        res = shadows.reservoir_step(res, mi.Bool(True), mi.UInt32(j), shadows.Offer(U, U, 0 * U, mi.Float(0)))
    g = np.array(res[2])
    counts = np.bincount(g, minlength=4)
    assert counts[1] == 0
    p = np.array([w / sum(weights) for w in weights])
    keep = p > 0
    stat = float((((counts - N_s * p) ** 2)[keep] / (N_s * p[keep])).sum())
    assert chi2.sf(stat, keep.sum() - 1) > 1e-3, (counts, N_s * p)
    assert np.allclose(np.array(res[1]), sum(weights))


@pytest.mark.parametrize("kw, msg", [
    ({"shadows": "soft"}, "'shadows' must be one of residual, ratio, none"),
    ({"shadow_samples": 0}, "'shadow_samples' must be an integer >= 1"),
    ({"shadow_samples": 2.5}, "'shadow_samples' must be an integer >= 1"),
])
def test_bad_parameters_are_clear_errors(kw, msg):
    with pytest.raises(Exception, match=msg):
        mi.load_dict({"type": "hintegral", **kw})


def test_parameters_load_from_xml():
    xml = """<scene version="3.0.0"><integrator type="hintegral">
        <string name="shadows" value="ratio"/><integer name="shadow_samples" value="4"/>
        </integrator></scene>"""
    integ = mi.load_string(xml).integrator()
    assert "shadows=ratio" in str(integ) and "shadow_samples=4" in str(integ)
    assert "shadows=residual, shadow_samples=1" in str(mi.load_dict({"type": "hintegral"}))


def _penumbra_crop_means(name, sampler, K, seeds=8, spp=64, shadows="residual"):
    """Means over the penumbra pixels of ball_over_floor-like scenes: the stored ``path`` reference
    (with its SE from the stored per-pixel variance) and ``seeds`` independent hintegral renders
    (``shadows``, ``shadow_samples`` K, the given pixel sampler; SE from their spread)."""
    import os
    from mitsuba_hintegral import reference
    from mitsuba_hintegral.io import exrio
    from test_regression import REFS
    from helpers import paths
    ref, var_ref = exrio.image_arrays(exrio.read_exr(os.path.join(REFS, name + ".exr"))[0])
    ref, var_ref = ref.astype(np.float64), var_ref.astype(np.float64)
    h, w = ref.shape[:2]
    scene = reference.load_scene(paths.scene(name), resolution=(w, h), params={"sampler": sampler})
    U = np.array(mi.render(scene, integrator=mi.load_dict({"type": "hintegral", "shadows": "none"}),
                           spp=64, seed=1), dtype=np.float64)[..., :3].mean(axis=2)
    r = ref.mean(axis=2)
    pen = (r > 0.05 * U) & (r < 0.95 * U)            # partly shadowed pixels
    assert pen.sum() > 200
    integ = mi.load_dict({"type": "hintegral", "shadows": shadows, "shadow_samples": K})
    m = [float(np.array(mi.render(scene, integrator=integ, spp=spp, seed=17 + s),
                        dtype=np.float64)[..., :3][pen].mean()) for s in range(seeds)]
    del scene, integ
    return (float(ref[pen].mean()), float(np.sqrt(var_ref[pen].sum()) / (3 * pen.sum())),
            float(np.mean(m)), float(np.std(m, ddof=1) / np.sqrt(seeds)))


@pytest.mark.parametrize("sampler, K", [("multijitter", 1), ("multijitter", 4), ("stratified", 1),
                                        ("stratified", 4)])
def test_stratified_shadow_samples_are_unbiased_in_the_penumbra(clean, sampler, K):
    """The shadow term's primary pair comes from the pixel sampler (stratified over the pixel's
    samples) and, for K > 1, a lattice shift of it (docs/design.md §8.2): over the penumbra of
    ball_over_floor the mean of 8 independent 64-spp renders matches the stored path reference
    within 4 combined SE (the pair must be used once per sample: reusing a sampler dimension
    for correlated draws is what once gave -0.17 % here)."""
    ref, se_ref, mean, se = _penumbra_crop_means("ball_over_floor", sampler, K)
    print(f"{sampler} K={K}: penumbra mean {mean:.5f} +- {se:.1e}, path {ref:.5f} +- {se_ref:.1e}")
    assert abs(mean - ref) <= 4 * math.hypot(se, se_ref), (mean, ref, se, se_ref)
    assert se < 2e-3 * ref   # the check resolves a bias well below the 1e-2 target



def test_penumbra_bias_check_detects_a_biased_estimator(clean):
    """Negative control for the check above: the same comparison with occluders ignored fails."""
    ref, se_ref, mean, se = _penumbra_crop_means("ball_over_floor", "multijitter", 1, seeds=4,
                                                 shadows="none")
    assert abs(mean - ref) > 4 * math.hypot(se, se_ref), (mean, ref, se, se_ref)


def test_shadow_ray_ignores_its_own_light_group_only():
    """``occluded``: a segment ending on the sampled group is not blocked by that group (even
    when the segment is extended past it, as an edge-on view's uncertain hit distance does), but
    it is blocked by another group of the same light mesh and by any other shape in between."""
    import mitsuba as mi
    import drjit as dr
    from mitsuba_hintegral.render import edge_topology, scene_support
    from mitsuba_hintegral.render.shadows import occluded, shadow_buffers
    # one mesh light of two groups: a horizontal quad A (z = 1) and a vertical quad B (x = 0.5)
    props = mi.Properties()
    props["emitter"] = mi.load_dict({"type": "area"})
    m = mi.Mesh("two", 8, 4, has_vertex_normals=False, has_vertex_texcoords=False, props=props)
    p = mi.traverse(m)
    p["vertex_positions"] = dr.ravel(mi.Point3f(
        [-0.5, 0.5, 0.5, -0.5, 0.5, 0.5, 0.5, 0.5], [-0.5, -0.5, 0.5, 0.5, -0.5, 0.5, 0.5, -0.5],
        [1, 1, 1, 1, 0.2, 0.2, 0.9, 0.9]))
    p["faces"] = dr.ravel(mi.Vector3u([0, 0, 4, 4], [2, 3, 5, 6], [1, 2, 6, 7]))
    p.update()
    scene = mi.load_dict({"type": "scene", "light": m,
                          "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(3)},
                          "blocker": {"type": "disk", "to_world":
                                      mi.ScalarTransform4f().translate([-0.3, 0, 0.5]).scale(0.1)}})
    plan = edge_topology.LightPlan(scene_support.light_shapes(scene), with_triangles=True)
    edges = edge_topology.gather(plan)
    sb = shadow_buffers(plan, edges)
    # which group is A: the one whose triangles lie at z = 1
    z = np.array(sb["p0"].z)
    first = np.array(sb["first"])
    gA = int(np.argmax([z[f] for f in first]))
    gB = 1 - gA
    si = dr.zeros(mi.SurfaceInteraction3f, 3)
    si.p = mi.Point3f([0.2, 0.9, -0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    si.n = si.sh_frame.n = mi.Normal3f(0, 0, 1)
    # 0: straight up to A, extended 1 % past it; 1: from x = 0.9 to A at x = 0.1, through B;
    # 2: from (-0.3, 0, 0) to A above it, through the blocker disk
    target = mi.Point3f([0.2, 0.1, -0.3], [0.0, 0.0, 0.0], [1.01, 1.0, 1.0])
    got = occluded(scene, si, target, mi.UInt32(gA), sb, mi.Bool(True))
    assert list(np.array(got)) == [False, True, True]
    # negative control: attributing the hits to the other group makes the first one blocked
    got = occluded(scene, si, target, mi.UInt32(gB), sb, mi.Bool(True))
    assert bool(np.array(got)[0])
