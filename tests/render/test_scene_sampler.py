"""The shipped scenes' pixel sampler (docs/design.md §2.11, §6.4).

Every shipped scene declares ``$sampler`` with default ``multijitter``, kept at its default spp.
The regression tests (test_regression.py) render the analytic image with ``stratified`` 16 x 16;
here an occluded scene is rendered with the scene's own sampler, which also feeds the shadow
term (light choice ``next_1d``, each shadow sample's main pair ``next_2d``; §8.2), and must pass
the same acceptance rule against the same ``path`` reference, i.e. the default ``residual``
estimator stays unbiased with it; the negative control (occluders ignored) must still fail with
the variance estimate of stratified samples, which over-estimates the error of their mean.
"""
import os

import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio

from helpers import paths
from test_regression import OCCLUDED, REFS, names

SAMPLER = "MultijitterSampler"


def test_shipped_scenes_use_multijitter_at_their_spp(clean):
    for name in names():
        scene = reference.load_scene(paths.scene(name), resolution=(8, 8))
        sampler = scene.sensors()[0].sampler()
        assert sampler.class_name() == SAMPLER, name
        assert int(sampler.sample_count()) == 64, name  # the files' default spp, kept as is
        del scene, sampler


def _with_scene_sampler(name, shadows):
    ref_path = os.path.join(REFS, name + ".exr")
    channels, meta = exrio.read_exr(ref_path)
    assert meta["scene_sha256"] == reference.scene_sha256(paths.scene(name)), \
        f"{name}: the scene changed since its reference was made: run 'make references'"
    ref_mean, ref_var = exrio.image_arrays(channels)
    h, w = ref_mean.shape[:2]
    scene = reference.load_scene(paths.scene(name), resolution=(w, h))
    assert scene.sensors()[0].sampler().class_name() == SAMPLER
    integ = {"type": "hintegral", "shadows": shadows, "shadow_samples": OCCLUDED[name]}
    img = reference.render(scene, integrator=integ, spp=256, variance=True)
    del scene
    return compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)


@pytest.mark.parametrize("name", ["ball_over_floor", "star_slot"])
def test_residual_shadows_with_the_scene_sampler_match_path(clean, name):
    """star_slot is where correlated sampler dimensions once biased the shadow term (§8.2)."""
    stats = _with_scene_sampler(name, "residual")
    assert stats.ok, "\n".join(stats.lines())


def test_ignoring_occluders_fails_with_the_scene_sampler(clean):
    stats = _with_scene_sampler("ball_over_floor", "none")
    assert not stats.ok, "\n".join(stats.lines())


def test_a_count_the_sampler_rounds_is_a_clear_error(clean):
    """multijitter turns 5 spp into 6: the reference tooling says so (a SceneError naming the
    sampler and the fix), instead of Mitsuba's samples-per-wavefront RuntimeError."""
    from mitsuba_hintegral.errors import SceneError
    with pytest.raises(SceneError, match="MultijitterSampler turns 5 samples per pass into 6"):
        reference.render_reference(paths.scene("plane_rect"), spp=5, resolution=(4, 4))
    ref = reference.render_reference(paths.scene("plane_rect"), spp=5, resolution=(4, 4),
                                     params={"sampler": "independent"})
    assert ref.metadata["spp"] == 5
