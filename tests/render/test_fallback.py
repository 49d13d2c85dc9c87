"""The Monte Carlo fallback for BSDFs without an analytic form (render/fallback.py, docs/design.md
§8.5).

Its regression against a ``path`` reference is scenes/metal_ball.xml in tests/render/test_regression.py
(same rule as every scene). Here: which lanes it takes, that the analytic lanes of a mixed scene
are unchanged, agreement with a live ``path`` render on assorted BSDFs, and negative controls
(each of its two sampling techniques, and the MIS weights, are needed)."""
import os
import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio
from mitsuba_hintegral.render import fallback
from mitsuba_hintegral.render.scene_support import check_bsdfs
from helpers import paths

T = mi.ScalarTransform4f
NON_ANALYTIC = ("roughconductor", "dielectric", "plastic")


def _row_of_spheres(bsdfs):
    d = {"type": "scene"}
    for i, b in enumerate(bsdfs):
        d[f"s{i}"] = {"type": "sphere", "center": [3.0 * i, 0, 0], "radius": 1.0, "bsdf": b}
    return d


def test_lanes_follow_the_hit_bsdf(clean):
    """Per lane: 1 exactly where the hit BSDF is not ttphong, diffuse or twosided of those."""
    bsdfs = [({"type": "roughconductor", "alpha": 0.2}, True), ({"type": "ttphong"}, False),
             ({"type": "diffuse"}, False), ({"type": "twosided", "b": {"type": "diffuse"}}, False),
             ({"type": "twosided", "b": {"type": "conductor"}}, True), ({"type": "plastic"}, True),
             ({"type": "blendbsdf", "weight": 0.5, "a": {"type": "diffuse"}, "b": {"type": "ttphong"}}, True),
             ({"type": "dielectric"}, True)]
    scene = mi.load_dict(_row_of_spheres([b for b, _ in bsdfs]))
    assert len(check_bsdfs(scene)) == sum(f for _, f in bsdfs)
    k = len(bsdfs) + 1  # the last ray misses
    ray = mi.Ray3f(mi.Point3f(3.0 * dr.arange(mi.Float, k), -5, 0), mi.Vector3f(0, 1, 0))
    si = scene.ray_intersect(ray)
    mc = fallback.lanes(fallback.table(scene), si.bsdf(ray), si.is_valid())
    assert np.array(mc).tolist() == [f for _, f in bsdfs] + [False]
    analytic = mi.load_dict(_row_of_spheres([b for b, f in bsdfs if not f]))
    assert check_bsdfs(analytic) == [] and fallback.lanes(fallback.table(analytic), si.bsdf(ray), True) is None
    del scene, analytic, si, mc


def test_power_heuristic():
    w = fallback.power_heuristic(mi.Float(1, 2, 0, 1, float("inf"), 1e30),
                                 mi.Float(1, 1, 1, 0, 1, 1e30))
    np.testing.assert_allclose(np.array(w), [0.5, 0.8, 0, 1, 1, 0.5], rtol=1e-6)


def _diffuse_copy(tmp_path):
    """scenes/metal_ball.xml with each non-analytic BSDF replaced by a stock diffuse one."""
    text = open(paths.scene("metal_ball")).read()
    for name in NON_ANALYTIC:
        text, k = re.subn(rf'<bsdf type="{name}">.*?</bsdf>', '<bsdf type="diffuse"/>', text,
                          flags=re.S)
        assert k == 1, name
    path = tmp_path / "metal_ball_diffuse.xml"
    path.write_text(text)
    return str(path)


def _lanes_of(path, shadows, res=40):
    """hintegral's sample() on one camera ray per pixel of scene ``path`` (seeded sampler), the
    shape each ray hits (its bounding box as a tuple; None for a miss) and each shape's BSDF class
    by the same key (``scene.shapes()`` is not in the same order for every load)."""
    scene = reference.load_scene(path, resolution=(res, res), params={"sampler": "independent"})
    k = res * res
    idx = dr.arange(mi.UInt32, k)
    uv = (mi.Point2f(mi.Float(idx % res), mi.Float(idx // res)) + 0.5) / res
    ray, _ = scene.sensors()[0].sample_ray(0, 0, uv, mi.Point2f(0.5))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, k)
    integ = mi.load_dict({"type": "hintegral", "shadows": shadows, "shadow_samples": 2})
    L, _, _ = integ.sample(scene, sampler, ray, None, mi.Bool(True))
    hit = np.array(dr.reinterpret_array(mi.UInt32, scene.ray_intersect(mi.Ray3f(ray)).shape))

    def key(s):
        b = s.bbox()
        return tuple(round(float(v), 4) for v in (*b.min, *b.max))
    by_id = {int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]): key(s) for s in scene.shapes()}
    where = [by_id.get(int(h)) for h in hit]
    kinds = {key(s): s.bsdf().class_name() for s in scene.shapes()}
    out = np.array(L).T, where, kinds  # (lanes, channels)
    del scene, integ, sampler, L
    return out


@pytest.mark.parametrize("shadows", ["none", "residual"])
def test_analytic_lanes_are_unchanged(clean, tmp_path, shadows):
    """On metal_ball, every lane that hits an analytic BSDF gets bit for bit the value it gets in
    the same scene with the metal, glass and plastic replaced by diffuse (a scene without
    non-analytic BSDFs, which takes exactly the code path of earlier versions: no fallback table,
    no fallback code traced): the fallback is masked out of them and draws its random numbers after
    theirs. The other lanes do change (the test sees them)."""
    mixed, where, kinds = _lanes_of(paths.scene("metal_ball"), shadows)
    plain, where2, kinds2 = _lanes_of(_diffuse_copy(tmp_path), shadows)
    assert kinds.keys() == kinds2.keys() and where == where2
    changed = {k for k in kinds if kinds[k] != kinds2[k]}
    assert sorted(kinds[k] for k in changed) == ["RoughConductor", "SmoothDielectric", "SmoothPlastic"]
    other = np.array([w in changed for w in where])
    assert 0.02 < other.mean() < 0.2
    assert np.array_equal(mixed[~other], plain[~other])
    # (measured: 2/3 of them; the rest are black in both, e.g. facing away from the light)
    assert np.mean(np.any(mixed[other] != plain[other], axis=-1)) > 0.5


def test_analytic_scene_traces_no_fallback(clean, monkeypatch):
    """A scene whose BSDFs are all analytic never reaches the fallback's shading code."""
    def boom(*args, **kwargs):
        raise AssertionError("fallback.direct called on an analytic scene")
    monkeypatch.setattr(fallback, "direct", boom)
    scene = reference.load_scene(paths.scene("ball_over_floor"), resolution=(8, 8))
    img = reference.render(scene, integrator="hintegral", spp=2)
    assert np.isfinite(img.mean).all() and img.mean.max() > 0
    del scene


def _assorted():
    """A small scene of BSDFs without an analytic form, under two lights (ttarea and area)."""
    return {"type": "scene",
            "sensor": {"type": "perspective", "fov": 45,
                       "to_world": T().look_at(origin=[0, -4, 2.5], target=[0, 0, 0.3], up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent"}},
            "floor": {"type": "rectangle", "to_world": T().scale(3),
                      "bsdf": {"type": "roughplastic", "alpha": 0.15,
                               "diffuse_reflectance": {"type": "rgb", "value": [0.3, 0.4, 0.2]}}},
            "ball": {"type": "sphere", "center": [-0.5, 0, 0.45], "radius": 0.45,
                     "bsdf": {"type": "blendbsdf", "weight": 0.4,
                              "a": {"type": "diffuse"}, "b": {"type": "roughconductor", "alpha": 0.3}}},
            "mirror": {"type": "rectangle",
                       "to_world": T().translate([0.8, 0.3, 0.5]).rotate([1, 0, 0], 70).scale(0.4),
                       "bsdf": {"type": "twosided", "b": {"type": "roughconductor", "alpha": 0.05}}},
            "glass": {"type": "sphere", "center": [0.6, -0.6, 0.25], "radius": 0.25,
                      "bsdf": {"type": "dielectric"}},
            "l1": {"type": "rectangle", "to_world": T().translate([0, 0.8, 2]).rotate([1, 0, 0], 160).scale(0.6),
                   "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": [5, 5, 5]}}},
            "l2": {"type": "rectangle", "to_world": T().translate([-1.5, -0.5, 1.2]).rotate([0, 1, 0], 120).scale(0.3),
                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [6, 3, 1]}}}}


def _assorted_stats(path_img, spp=1024):
    scene = mi.load_dict(_assorted())
    img = reference.render(scene, integrator={"type": "hintegral", "shadow_samples": 2}, spp=spp,
                           variance=True)
    del scene
    # a small image against a live path render: the bias check is allowed 4 standard errors (as
    # test_regression's live check)
    return compare.compare(img.mean, path_img.mean, var_a=img.variance, var_b=path_img.variance,
                           bias_k=4)


@pytest.fixture(scope="module")
def assorted_path():
    scene = mi.load_dict(_assorted())
    img = reference.render(scene, integrator={"type": "path", "max_depth": 2}, spp=4096,
                           variance=True, seed=11)
    del scene
    return img


def test_assorted_bsdfs_match_path(clean, assorted_path):
    """roughplastic, blendbsdf, twosided roughconductor and a glass ball, lit by a ttarea and an
    area light (one shadowing the scene for the other), against path (max_depth 2)."""
    assert assorted_path.mean.mean() > 1e-2
    stats = _assorted_stats(assorted_path)
    assert stats.ok, "\n".join(stats.lines())


def _drop_bsdf_term(scene, sampler, si, bsdf, ctx, active):
    sampler.next_1d(active), sampler.next_2d(active)
    return dr.zeros(mi.Spectrum, dr.width(active))


def _drop_emitter_term(scene, sampler, si, bsdf, ctx, active):
    sampler.next_2d(active)
    return dr.zeros(mi.Spectrum, dr.width(active))


# the rough gold ball of metal_ball and the floor behind it (no delta BSDF in it): film pixels
# (x, y) from CROP_OFFSET, CROP_SIZE on a side
CROP_OFFSET, CROP_SIZE = (36, 18), 24


def _gold_ball_stats(spp=256):
    """The rule's statistics of hintegral on the gold-ball crop of metal_ball (the film cropped,
    so only those pixels are rendered) against the stored reference's same pixels."""
    ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(os.path.join(paths.REFERENCES,
                                                                       "metal_ball.exr"))[0])
    scene = reference.load_scene(paths.scene("metal_ball"), resolution=ref_mean.shape[1::-1],
                                 params={"sampler": "stratified"})
    film = mi.traverse(scene.sensors()[0])
    film["film.crop_size"] = mi.ScalarVector2u(CROP_SIZE, CROP_SIZE)
    film["film.crop_offset"] = mi.ScalarPoint2u(*CROP_OFFSET)
    film.update()
    img = reference.render(scene, integrator={"type": "hintegral", "shadow_samples": 4}, spp=spp,
                           variance=True)
    del scene, film
    (x, y), k = CROP_OFFSET, CROP_SIZE
    crop = (slice(y, y + k), slice(x, x + k))
    # bias within 4 combined SE (not the regression rule's 1 SE + 1e-3): the crop's mean has an SE
    # of ~1.2e-3, so the 1-SE check rejected the correct fallback at 4 of 10 seeds, a coin flip on
    # any change to the random numbers; every broken fallback below is off by 24-54 %
    return compare.compare(img.mean, ref_mean[crop], var_a=img.variance, var_b=ref_var[crop],
                           bias_k=4.0)


def test_gold_ball_crop_passes(clean):
    """The positive case of the controls below: the correct fallback passes on the crop."""
    stats = _gold_ball_stats()
    assert stats.ok, "\n".join(stats.lines())


@pytest.mark.parametrize("what,patch", [
    ("no BSDF sampling", ("bsdf_term", _drop_bsdf_term)),
    ("no emitter sampling", ("emitter_term", _drop_emitter_term)),
    ("no MIS (both at full weight)", ("power_heuristic", lambda a, b: dr.select(a > 0, mi.Float(1), 0))),
])
def test_broken_fallback_fails_on_the_rough_metal_ball(clean, monkeypatch, what, patch):
    """Negative controls: each broken fallback fails the regression rule on the gold-ball crop,
    where the correct one passes (test_gold_ball_crop_passes; figures in docs/design.md §8.5)."""
    monkeypatch.setattr(fallback, *patch)
    stats = _gold_ball_stats()
    assert not stats.ok, what + "\n" + "\n".join(stats.lines())
