"""Reference tools: pass-combined moments, pass plans and seeds, references rendered with stock
plugins (mitsuba_hintegral.reference). Scenes are tiny (tests/scenes/stock_quad.xml: 32 x 24
pixels, stock plugins only), so the file runs in seconds on two CPU cores.
"""
import numpy as np
import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.errors import SceneError

from helpers.paths import STOCK_SCENE


# --------------------------------------------------------------------------------------------
# Moment sums and passes (synthetic)


def test_pass_combined_moments_match_direct_computation():
    rng = np.random.default_rng(5)
    samples = rng.gamma(0.7, 2.0, size=(103, 5, 6, 3))  # skewed, like radiance samples
    sizes = [40, 40, 17, 6]  # unequal passes
    total = reference.MomentSums.zeros(5, 6)
    start = 0
    for n in sizes:
        chunk = samples[start:start + n]
        start += n
        # What one render pass gives: per-pixel mean and mean of squares (film averages).
        total = total + reference.MomentSums.from_moments(n, chunk.mean(0), (chunk ** 2).mean(0))
    assert total.count == 103
    np.testing.assert_allclose(total.mean(), samples.mean(0), rtol=1e-12)
    np.testing.assert_allclose(total.sample_variance(), samples.var(0, ddof=1), rtol=1e-10)
    np.testing.assert_allclose(total.variance_of_mean(), samples.var(0, ddof=1) / 103,
                               rtol=1e-10)
    # Merging is order-independent.
    a = reference.MomentSums.from_moments(3, samples[:3].mean(0), (samples[:3] ** 2).mean(0))
    b = reference.MomentSums.from_moments(9, samples[3:12].mean(0),
                                          (samples[3:12] ** 2).mean(0))
    np.testing.assert_allclose((a + b).sum_sq, (b + a).sum_sq)
    with pytest.raises(ValueError):
        reference.MomentSums.from_moments(1, samples[0], samples[0] ** 2).sample_variance()


def test_pass_plan_and_seeds():
    assert reference.plan_passes(1000, 256) == [256, 256, 256, 232]
    assert reference.plan_passes(512, 256) == [256, 256]
    assert reference.plan_passes(5, 256) == [5]
    with pytest.raises(ValueError):
        reference.plan_passes(0, 4)
    assert reference.default_spp_per_pass(128, 128) == 256
    seeds0 = {reference.pass_seed(0, i) for i in range(200)}
    seeds1 = {reference.pass_seed(1, i) for i in range(200)}
    assert len(seeds0) == 200 and not seeds0 & seeds1  # distinct within and across runs
    assert reference.pass_seed(3, 5) == reference.pass_seed(3, 5)
    assert all(0 <= s < 2 ** 32 for s in seeds0)


# --------------------------------------------------------------------------------------------
# Real renders (stock plugins)


def test_moment_wrapper_matches_nested_and_why_not_moment(clean):
    import mitsuba as mi

    scene = reference.load_scene(STOCK_SCENE)
    path = reference.make_integrator("path", max_depth=2)
    wrapped = reference.rgb_moment_integrator(path)
    plain = np.array(mi.render(scene, integrator=path, spp=32, seed=11))
    moments = np.array(mi.render(scene, integrator=wrapped, spp=32, seed=11))
    assert moments.shape[-1] == 3 + 6
    # Same random numbers, same image (up to float rounding: the kernel differs).
    np.testing.assert_allclose(moments[..., :3], plain, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(moments[..., 3:6], plain, rtol=1e-6, atol=1e-7)  # m1 = RGB mean
    # Mitsuba's own `moment` integrator records XYZ moments, not RGB (hence the wrapper).
    stock = np.array(mi.render(scene, integrator=mi.load_dict(
        {"type": "moment", "nested": {"type": "path", "max_depth": 2}}), spp=32, seed=11))
    assert np.abs(stock[..., 3:6] - plain).max() > 1e-2
    xyz_to_srgb = np.array([[3.240479, -1.537150, -0.498535],
                            [-0.969256, 1.875991, 0.041556],
                            [0.055648, -0.204043, 1.057311]])
    np.testing.assert_allclose(stock[..., 3:6] @ xyz_to_srgb.T, plain, atol=1e-5)


def test_reference_variance_predicts_spread_between_seeds(clean):
    ref0 = reference.render_reference(STOCK_SCENE, spp=256, seed=0, spp_per_pass=64)
    ref1 = reference.render_reference(STOCK_SCENE, spp=256, seed=1, spp_per_pass=64)
    assert ref0.metadata["passes"] == 4 and len(set(ref0.metadata["pass_seeds"])) == 4
    assert not set(ref0.metadata["pass_seeds"]) & set(ref1.metadata["pass_seeds"])
    stats = compare.compare(ref0.mean, ref1.mean, ref0.variance, ref1.variance)
    assert stats.z_pass_fraction >= 0.99, stats.lines()
    assert abs(stats.rel_bias) <= 4 * stats.rel_bias_se, stats.lines()
    # The variance is not just "large enough": the z-scores have unit spread.
    noisy = (ref0.variance + ref1.variance) > 0
    z = (ref0.mean - ref1.mean)[noisy] / np.sqrt(ref0.variance + ref1.variance)[noisy]
    assert 0.85 < z.std() < 1.15, z.std()
    assert 0.85 < stats.rmse / stats.noise_rmse < 1.15


def test_resume_from_partial_sums_equals_full_run(clean):
    scene = reference.load_scene(STOCK_SCENE)
    seen = []
    full, seeds = reference.accumulate(scene, "path", 96, seed=4, spp_per_pass=32,
                                       on_pass=lambda i, part, total: seen.append(
                                           (i, part.count, total.count)))
    assert seen == [(0, 32, 32), (1, 32, 64), (2, 32, 96)]
    half, _ = reference.accumulate(scene, "path", 64, seed=4, spp_per_pass=32)
    resumed, seeds2 = reference.accumulate(scene, "path", 96, seed=4, spp_per_pass=32,
                                           start=half)
    assert seeds == seeds2
    np.testing.assert_allclose(resumed.sum, full.sum, rtol=1e-12)
    np.testing.assert_allclose(resumed.sum_sq, full.sum_sq, rtol=1e-12)


def test_reference_needs_box_filter_and_resolution_override(clean):
    import mitsuba as mi

    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective",
                   "film": {"type": "hdrfilm", "width": 8, "height": 6,
                            "rfilter": {"type": "gaussian"}}},
        "floor": {"type": "rectangle"},
    })
    with pytest.raises(SceneError, match="rfilter to be 'box'"):
        reference.render_reference(scene, spp=4)
    del scene
    img = reference.render(STOCK_SCENE, integrator="path", spp=4, resolution=(20, 10))
    assert img.mean.shape == (10, 20, 3) and img.variance is None
    assert img.metadata["resolution"] == "20x10"


def test_scene_errors_are_one_line(tmp_path, clean):
    bad = tmp_path / "bad.xml"
    bad.write_text(open(STOCK_SCENE).read().replace('type="diffuse"', 'type="nosuchbsdf"'))
    with pytest.raises(SceneError, match='nosuchbsdf') as info:
        reference.load_scene(bad)
    assert "\n" not in str(info.value) and "parser.cpp" not in str(info.value)
    with pytest.raises(SceneError, match="no such file"):
        reference.load_scene(tmp_path / "none.xml")
    with pytest.raises(SceneError, match="nosuchintegrator"):
        reference.make_integrator("nosuchintegrator")
