"""Comparison statistics and the acceptance rule (mitsuba_hintegral.analysis.compare), the heat
map (analysis.figures), on synthetic images."""
import os

import numpy as np
import pytest

from mitsuba_hintegral.analysis import compare, figures

from helpers.images import noisy_pair


def test_compare_known_bias_and_noise():
    rng = np.random.default_rng(6)
    b, var_b = noisy_pair(rng)
    stats = compare.compare(b * 1.01, b, None, var_b)
    assert stats.rel_bias == pytest.approx(0.01, rel=1e-9)
    assert all(c == pytest.approx(0.01, rel=1e-9) for c in stats.rel_bias_channels)
    assert stats.rel_rmse == pytest.approx(np.sqrt(np.mean((0.01 * b) ** 2)) / np.mean(b))
    se = np.sqrt(var_b.sum()) / b.size / b.mean()
    assert stats.rel_bias_se == pytest.approx(se) and not stats.bias_ok  # 1e-2 >> SE + 1e-3

    # An unbiased image whose noise matches the variance passes both checks.
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    stats = compare.compare(a, b, None, var_b)
    assert stats.z_pass_fraction >= 0.999 and stats.z_ok and stats.bias_ok and stats.ok
    assert stats.rmse / stats.noise_rmse == pytest.approx(1.0, abs=0.05)

    # The same image shifted by 6 sigma fails the z-test everywhere.
    stats = compare.compare(a + 6 * np.sqrt(var_b), b, None, var_b)
    assert stats.z_pass_fraction < 0.01 and not stats.z_ok and not stats.ok
    # ... and A's own variance enters the denominator.
    stats = compare.compare(b + 6 * np.sqrt(var_b), b, 3 * var_b, var_b)
    assert stats.z_ok and stats.rel_bias_se > stats.rel_bias_se_ref


def test_variance_floor_is_relative_to_the_pixel():
    b = np.full((10, 10, 3), 0.5)
    b[:5] = 0.0  # black half: shadow, var = 0
    zero = np.zeros_like(b)
    mean_b = b.mean()  # 0.25
    # Noise-free pixels: 0.2 % off passes (floor sigma = 0.1 % of B), 1 % off fails.
    a = b.copy()
    a[5:] *= 1.002
    assert compare.compare(a, b, None, zero).z_pass_fraction == 1.0
    a[5:] = b[5:] * 1.01
    assert compare.compare(a, b, None, zero).z_pass_fraction == 0.5
    # Black pixels accept only 4e-3 of the image mean, not Mitsuba's absolute 0.04.
    a = b.copy()
    a[:5] = 2e-3 * mean_b
    assert compare.compare(a, b, None, zero).z_pass_fraction == 1.0
    a[:5] = 1e-2 * mean_b
    assert compare.compare(a, b, None, zero).z_pass_fraction == 0.5
    np.testing.assert_allclose(compare.variance_floor(b)[9, 9],
                               (1e-3 * 0.5) ** 2 + (1e-3 * mean_b) ** 2)


def test_compare_non_finite_and_shape_errors():
    b = np.ones((4, 4, 3))
    a = b.copy()
    a[0, 0, 1] = np.nan
    stats = compare.compare(a, b, None, np.full_like(b, 1e-4))
    assert stats.nonfinite_pixels == 1 and stats.z_failed_pixels == 1
    with pytest.raises(ValueError, match="differ in size"):
        compare.compare(np.ones((4, 5, 3)), b)
    stats = compare.compare(b, b)
    assert not stats.has_variance and stats.ok is None and stats.rmse == 0.0


def test_heatmap_png_written_atomically(tmp_path):
    rng = np.random.default_rng(7)
    b, var_b = noisy_pair(rng, 24, 32)
    a = b + rng.normal(size=b.shape) * np.sqrt(var_b)
    a[3:6, 3:6] += 0.3
    z = compare.z_scores(a, b, var_b)
    png = tmp_path / "diff.png"
    figures.write_heatmap(png, a, b, z=z)
    figures.write_heatmap(png, a, b)  # overwrite
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path)) == ["diff.png"]
