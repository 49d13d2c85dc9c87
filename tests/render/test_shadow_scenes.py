"""Shadows at image level (docs/design.md section 8).

The occluded scenes' regression against ``path`` references is tests/test_regression.py (same
rule as every scene). Here: scenes without occluders render exactly as without shadows (the
residual's Monte Carlo term is 0 where a light is visible: same image, same per-pixel variance),
and the negative control, that ignoring occluders fails the regression rule on every occluded
scene."""
import os

import numpy as np
import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio
from helpers.paths import ROOT
from test_regression import OCCLUDED, REFS, analytic, names

UNOCCLUDED = [os.path.join(ROOT, "scenes", n + ".xml") for n in names() if n not in OCCLUDED] + \
    [os.path.join(ROOT, "tests", "scenes", "coloured_lights_coplanar.xml")]


def _render(path, shadows, res=32):
    scene = reference.load_scene(path, resolution=(res, res), params={"sampler": "stratified"})
    img = reference.render(scene, integrator={"type": "hintegral", "shadows": shadows}, spp=16,
                           variance=True)
    del scene
    return img


def test_every_scene_is_classified():
    assert len(UNOCCLUDED) == 9 and len(OCCLUDED) == 10
    assert set(OCCLUDED) <= set(names())


@pytest.mark.parametrize("path", UNOCCLUDED, ids=[os.path.basename(p) for p in UNOCCLUDED])
def test_unoccluded_variance_equals_none(clean, path):
    """Default (residual), ratio and exact renders against shadows="none": per-pixel variance within
    10 % (here in fact equal, since no sample is ever occluded), and the same image up to float32
    rounding (the modes compile to different kernels, whose fused multiply-adds may differ by an
    ulp: measured differences ~3e-8 relative, flaky between runs)."""
    none = _render(path, "none")
    for mode in ("residual", "ratio", "exact"):
        img = _render(path, mode)
        assert np.all(np.abs(img.variance - none.variance) <= 0.1 * none.variance + 1e-12), mode
        np.testing.assert_allclose(img.mean, none.mean, rtol=1e-6, atol=0, err_msg=mode)


@pytest.mark.parametrize("name", sorted(OCCLUDED))
def test_ignoring_occluders_fails(clean, name):
    """Negative control: shadows="none" on an occluded scene fails the regression rule."""
    path = os.path.join(ROOT, "scenes", name + ".xml")
    ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(os.path.join(REFS, name + ".exr"))[0])
    h, w = ref_mean.shape[:2]
    img = analytic(path, (w, h), shadows="none")
    stats = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
    assert not stats.ok, "\n".join(stats.lines())
