"""Derivatives of ``shadows="exact"`` with respect to a light's geometry
(mitsuba_hintegral/render/exact_shadow_grad.py) against central differences of exact renders
(tests/helpers/exact_grad.py): a rectangle light translated and rotated above a cube, the plate
with a hole and a sphere, one corner of a star-shaped light moved in its plane. The shadow moves
with the light: the covered part's derivative with respect to the light's corners is what is
tested, beside the unshadowed part's. Negative controls: the covered part held fixed, the light
corners' terms left out.
"""
import pytest

from helpers import exact_scenes
from helpers.exact_grad import check_smooth, control, derivatives, exact_control  # noqa: F401


SPHERE = {"occ": {"type": "sphere", "center": [0.1, 0.0, 0.9], "radius": 0.3, "bsdf": {"type": "diffuse"}}}

# (occluder, motion of the light, modes)
LIGHT_CASES = [("cube", "light-translate", ("forward", "reverse")), ("plate", "light-rotate", ("reverse",)),
               ("sphere", "light-translate", ("reverse",)), ("cube", "star-vertex", ("reverse",))]


@pytest.mark.parametrize("name,kind,modes", LIGHT_CASES, ids=[f"{a}-{b}" for a, b, _ in LIGHT_CASES])
def test_light_derivative_vs_central_differences(clean, exact_control, name, kind, modes):
    """A light moving above an occluder moves its shadow: the covered part's derivative with
    respect to the light's vertices (its edges' ends at the crossings and corners, its plane in
    the clipping) plus the unshadowed part's, against central differences within 1e-3 (measured:
    3e-5 to 5e-4). A sphere counts as a polygon inscribed in its silhouette and leaves its sliver
    to R, whose derivative with respect to the lights is not taken (0.09 % of this one): its case
    is run with R left out (the image is then U - I_cov, exactly what is differentiated)."""
    occ = SPHERE if name == "sphere" else exact_scenes.OCCLUDERS[name]
    exact_control["no_residual"] = name == "sphere"
    ad, fd, fd2, p1, p2, mask = derivatives(occ, kind, modes, star=kind == "star-vertex")
    check_smooth(p1, p2, mask)
    assert mask.sum() > 0.6 * mask.size
    assert abs(fd) > 0.1, fd
    for mode, g in ad.items():
        assert abs(g - fd) <= 1e-3 * abs(fd), (mode, g, fd, fd2)


@pytest.mark.parametrize("hook", ["hold_lights", "drop_corners"])
def test_light_negative_controls_fail(clean, control, hook):
    """With the covered part held fixed where the light moves (what ``residual``-style shadow
    derivatives give), or without the light corners' terms D(a) E(a, b), the derivative is off by
    far more than the bound above."""
    control[hook] = True
    ad, fd, _, _, _, _ = derivatives(exact_scenes.OCCLUDERS["cube"], "light-translate", ("reverse",))
    assert abs(ad["reverse"] - fd) > 0.01 * abs(fd), (ad, fd)
