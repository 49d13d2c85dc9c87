"""Regression: fresh analytic renders of every shipped scene against stored path-traced references.

The references (tests/references/*.exr) are Mitsuba's ``path`` integrator (max_depth = 2) at high
spp with per-pixel variance, made by ``make references`` (scripts/make_references.py). A scene
passes when

* >= 99.75 % of pixels pass the z-test |A - B| <= 4 sqrt(var_A + var_B + floor), floor =
  (1e-3 |B|)^2 + (1e-3 mean|B|)^2 (see mitsuba_hintegral.compare), and
* the relative bias of the image mean is within its standard error (both images' noise) + 1e-3,

with no non-finite pixel: the acceptance rule of ``mitsuba_hintegral.analysis.compare.Stats.ok``.

A live path render (short, small) guards against stale references hiding a broken BSDF.
"""
import glob
import os

import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio

from helpers import paths

SCENES = sorted(glob.glob(os.path.join(paths.SCENES, "*.xml")))
REFS = paths.REFERENCES
# Scenes with occluders: shadow samples per sample() call for their analytic render (its own
# noise must be small against the reference's for the bias test to mean anything).
OCCLUDED = {"ball_over_floor": 16, "box_two_lights": 16, "coloured_lights": 16,
            "light_hides_light": 16, "shelf": 16, "star_slot": 16, "metal_ball": 16,
            "plate_hole": 16, "u_block": 16, "mesh_ball": 16}


def names():
    return [os.path.splitext(os.path.basename(s))[0] for s in SCENES]


def analytic(scene_path, resolution, shadows="residual", spp=256):
    """The analytic render, its pixel footprints integrated by a stratified 16 x 16 sampler (so
    its own antialiasing error is well below the reference's noise); its variance estimate (from
    the samples as if independent) over-estimates that error, which keeps the z-test fair. With
    occluders it includes the variance of the shadow term."""
    name = os.path.splitext(os.path.basename(scene_path))[0]
    scene = reference.load_scene(scene_path, resolution=resolution, params={"sampler": "stratified"})
    integ = {"type": "hintegral", "shadows": shadows, "shadow_samples": OCCLUDED.get(name, 1)}
    return reference.render(scene, integrator=integ, spp=spp, variance=True)



def test_every_scene_has_a_reference():
    missing = [n for n in names() if not os.path.exists(os.path.join(REFS, n + ".exr"))]
    assert not missing, f"run 'make references' for: {missing}"


@pytest.mark.parametrize("name", names())
def test_analytic_matches_reference(clean, name):
    scene = paths.scene(name)
    ref_path = os.path.join(REFS, name + ".exr")
    if not os.path.exists(ref_path):
        pytest.fail(f"missing reference {ref_path}: run 'make references'")
    channels, meta = exrio.read_exr(ref_path)
    ref_mean, ref_var = exrio.image_arrays(channels)
    assert meta["scene_sha256"] == reference.scene_sha256(scene), \
        f"{name}: the scene changed since its reference was made: run 'make references'"
    h, w = ref_mean.shape[:2]
    img = analytic(scene, (w, h))
    stats = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
    assert stats.ok, "\n".join(stats.lines())


def test_live_path_render_agrees(clean):
    """A short path-traced render now (not a stored file) against the analytic image."""
    scene = paths.scene("plane_rect")
    res = (32, 32)
    traced = reference.render_reference(scene, spp=1024, seed=7, resolution=res,
                                        params={"sampler": "independent"})
    img = analytic(scene, res)
    # 32 x 32 pixels at 1024 spp: the bias check is allowed 4 standard errors here.
    stats = compare.compare(img.mean, traced.mean, var_a=img.variance, var_b=traced.variance,
                            bias_k=4)
    assert stats.ok, "\n".join(stats.lines())


def test_regression_detects_a_wrong_exponent(clean):
    """The comparison has teeth: exponent 50 -> 60 in the analytic render fails the z-test."""
    import mitsuba as mi
    name = "plane_rect"
    ref_path = os.path.join(REFS, name + ".exr")
    if not os.path.exists(ref_path):
        pytest.fail(f"missing reference {ref_path}: run 'make references'")
    ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(ref_path)[0])
    h, w = ref_mean.shape[:2]
    scene = reference.load_scene(paths.scene(name), resolution=(w, h),
                                 params={"sampler": "stratified"})
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("bsdf.exponent")][0]
    params[key] = 60.0
    params.update()
    img = reference.render(scene, integrator="hintegral", spp=256, variance=True)
    stats = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
    assert stats.z_pass_fraction < 0.9975 and not stats.ok
    del params, scene
