"""``shadows="exact"`` on every shipped occluded scene against its ``path`` reference, by the
package's acceptance rule (tests/render/test_regression.py: the z-test and the bias test with
both images' noise). 64 stratified samples per pixel at the reference's resolution (the exact
image carries pixel-footprint noise, and shadow noise only where two layers overlap or a shape
is no mesh)."""
import os

import pytest

from mitsuba_hintegral.analysis import compare
from mitsuba_hintegral.io import exrio
from helpers.paths import ROOT
from test_regression import OCCLUDED, REFS, analytic


@pytest.mark.parametrize("name", sorted(OCCLUDED))
def test_exact_matches_reference(clean, name):
    path = os.path.join(ROOT, "scenes", name + ".xml")
    ref_mean, ref_var = exrio.image_arrays(exrio.read_exr(os.path.join(REFS, name + ".exr"))[0])
    h, w = ref_mean.shape[:2]
    img = analytic(path, (w, h), shadows="exact", spp=64)
    stats = compare.compare(img.mean, ref_mean, var_a=img.variance, var_b=ref_var)
    assert stats.ok, "\n".join(stats.lines())
