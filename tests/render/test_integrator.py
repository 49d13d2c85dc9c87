"""The hintegral integrator: closed-form checks, error messages, robustness, no recompilation."""
import math
import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from helpers import paths

T = mi.ScalarTransform4f


def cam(res=16, origin=(0, -4, 3), target=(0, 0, 0), fov=45):
    return {"type": "perspective", "fov": fov,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 0, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 4}}


def light(to_world, radiance=(4.0, 4.0, 4.0), kind="ttarea"):
    return {"type": "rectangle", "to_world": to_world,
            "emitter": {"type": kind, "radiance": {"type": "rgb", "value": list(radiance)}}}


def floor(bsdf=None):
    return {"type": "rectangle", "to_world": T().scale(3),
            "bsdf": bsdf or {"type": "ttphong", "diffuse_reflectance": 0.4,
                             "specular_reflectance": 0.4, "exponent": 40.0}}


def render(scene_d, integrator=None, spp=4):
    scene = mi.load_dict(scene_d)
    integ = mi.load_dict(integrator or {"type": "hintegral"})
    img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=1))
    del scene, integ
    return img


def parallel_rect_factor(a, b, h):
    """Form factor from a point to a parallel a x b rectangle above one of its corners (textbook)."""
    A, B = a / h, b / h
    sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
    return (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb)) / (2 * math.pi)


@pytest.mark.parametrize("kind", ["ttarea", "area"])
def test_lambert_point_under_square(clean, kind):
    """Diffuse radiance below the centre of a square light = kd * Le * form factor (closed form)."""
    h, half, Le, kd = 1.3, 0.7, 5.0, 0.6
    sensor = {"type": "perspective", "fov": 0.01, "to_world": T().look_at(origin=[0, 0, 0.5], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}}}
    d = {"type": "scene", "sensor": sensor,
         "floor": floor({"type": "diffuse", "reflectance": kd}),
         "light": light(T().translate([0, 0, h]).rotate([1, 0, 0], 180).scale(half), (Le, Le, Le), kind)}
    img = render(d, spp=1)
    expected = kd * Le * 4 * parallel_rect_factor(half, half, h)
    assert img[0, 0, 0] == pytest.approx(expected, rel=2e-5)


def test_hide_emitters(clean):
    d = {"type": "scene", "sensor": cam(origin=(0, -3, 0.5), target=(0, 0, 1.5)),
         "floor": floor(),
         "light": light(T().translate([0, 0, 1.5]).rotate([1, 0, 0], 90))}
    seen = render(d)
    hidden = render(d, {"type": "hintegral", "hide_emitters": True})
    assert seen.max() >= 4.0 - 1e-6 and hidden.max() < 1.0


@pytest.mark.parametrize("what,d,match", [
    ("point light", {"p": {"type": "point", "position": [0, 0, 2]}}, "cannot be integrated"),
    ("environment", {"e": {"type": "constant"}}, "cannot be integrated"),
    ("textured area", {"l": {"type": "rectangle", "to_world": T().translate([0, 0, 2]).rotate([1, 0, 0], 180),
                             "emitter": {"type": "area", "radiance": {"type": "checkerboard"}}}}, "textured"),
    ("sphere light", {"l": {"type": "sphere", "center": [0, 0, 2], "radius": 0.3,
                            "emitter": {"type": "area", "radiance": 1.0}}}, "not a triangle mesh"),
])
def test_unsupported_is_a_clear_error(clean, what, d, match):
    """The SceneError reaches the user as the cause of mi.render's wrapper exception."""
    from mitsuba_hintegral.errors import SceneError
    scene_d = {"type": "scene", "sensor": cam(), "floor": floor(), **d}
    with pytest.raises(Exception) as info:
        render(scene_d)
    chain, e = [], info.value
    while e is not None:
        chain.append(e)
        e = e.__cause__ or e.__context__
    errors = [c for c in chain if isinstance(c, SceneError)]
    assert errors, chain
    msg = str(errors[0])
    assert msg.startswith("hintegral: ") and "\n" not in msg
    assert re.search(match, msg), msg


@pytest.mark.parametrize("props,match", [({"tol": 1e-12}, "tol"), ({"method": "foo"}, "method")])
def test_bad_integrator_parameters(clean, props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "hintegral", **props})


def test_no_nan_in_degenerate_configurations(clean, tmp_path):
    """Shading points on/behind a light's plane, lights below the horizon, zero-area faces."""
    ply = tmp_path / "degenerate.ply"
    pts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)]
    faces = [(0, 1, 2), (0, 2, 3), (0, 1, 4), (1, 1, 1)]  # the last two have zero area
    ply.write_text("\n".join(["ply", "format ascii 1.0", f"element vertex {len(pts)}",
                              "property float x", "property float y", "property float z",
                              f"element face {len(faces)}", "property list uchar int vertex_indices",
                              "end_header"] + [" ".join(map(str, p)) for p in pts]
                             + ["3 " + " ".join(map(str, f)) for f in faces]) + "\n")
    d = {"type": "scene", "sensor": cam(res=24, origin=(0, -4, 2.5)),
         "floor": floor(),
         # in the floor's plane, facing up: floor points lie on its plane
         "inplane": light(T().translate([1.5, 1.5, 0]).scale(0.5), (1, 2, 3)),
         # below the floor, facing up: below every floor point's horizon
         "below": light(T().translate([0, 0, -1]).scale(0.5), (2, 3, 4)),
         # straddling the floor plane, tilted
         "straddle": light(T().translate([-1.5, 1, 0]).rotate([1, 0, 0], 70).scale(0.5), (3, 4, 5)),
         # facing away from the floor (floor points are behind it)
         "away": light(T().translate([1, -1, 1])),
         "deg": {"type": "ply", "filename": str(ply), "face_normals": True,
                 "to_world": T().translate([-0.5, -0.5, 1.5]).rotate([1, 0, 0], 180),
                 "emitter": {"type": "ttarea", "radiance": 2.0}}}
    img = render(d)
    assert np.all(np.isfinite(img))
    assert img.max() > 0


def test_paper_method_close_to_arc(clean):
    d = {"type": "scene", "sensor": cam(res=24), "floor": floor(),
         "light": light(T().translate([0, 0.5, 1.5]).rotate([1, 0, 0], 160).scale(0.5))}
    a = render(d, {"type": "hintegral", "method": "arc", "tol": 1e-6})
    p = render(d, {"type": "hintegral", "method": "paper"})
    assert np.all(np.isfinite(p))
    lit = a > 1e-3 * a.max()
    assert np.max(np.abs(p[lit] / a[lit] - 1)) < 2e-3


def test_parameter_changes_do_not_recompile(clean):
    d = {"type": "scene", "sensor": cam(res=16), "floor": floor(),
         "light": light(T().translate([0, 0.5, 1.5]).rotate([1, 0, 0], 160).scale(0.5))}
    scene = mi.load_dict(d)
    integ = mi.load_dict({"type": "hintegral"})
    params = mi.traverse(scene)
    first = np.array(mi.render(scene, integrator=integ, spp=2, seed=0))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        changes = [("floor.bsdf.exponent", 200.0), ("light.emitter.radiance", mi.Color3f(1, 2, 3))]
        kd_key = [k for k in params.keys() if k.startswith("floor.bsdf.diffuse_reflectance")][0]
        changes.append((kd_key, type(params[kd_key])(0.2)))
        images = []
        for key, value in changes:
            params[key] = value
            params.update()
            images.append(np.array(mi.render(scene, integrator=integ, spp=2, seed=0)))
        hist = dr.kernel_history((dr.KernelType.JIT,))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(hist) >= len(changes)
    assert all(k.get("cache_hit", False) for k in hist), [(k.get("cache_hit"), k.get("hash"), k.get("size")) for k in hist if not k.get("cache_hit")]
    # and the changes took effect
    assert not np.allclose(images[0], first) and not np.allclose(images[1], images[0])
    del params, scene, integ


def test_monochrome_variant_matches_path(clean):
    """The same plugins in llvm_ad_mono: the analytic image agrees with Mitsuba's path tracer."""
    from mitsuba_hintegral import reference
    from mitsuba_hintegral.analysis import compare
    scene = paths.scene("plane_rect")
    try:
        traced = reference.render_reference(scene, spp=2048, seed=5, resolution=(32, 32),
                                            variant="llvm_ad_mono", params={"sampler": "independent"})
        analytic = reference.render(scene, integrator="hintegral", spp=64, variance=True,
                                    resolution=(32, 32), variant="llvm_ad_mono",
                                    params={"sampler": "stratified"})
        assert mi.variant() == "llvm_ad_mono"
    finally:
        mi.set_variant("llvm_ad_rgb")
    stats = compare.compare(analytic.mean, traced.mean, var_a=analytic.variance, var_b=traced.variance)
    assert stats.z_pass_fraction >= 0.9975, "\n".join(stats.lines())
    assert abs(stats.rel_bias) <= 4 * stats.rel_bias_se + 1e-3, "\n".join(stats.lines())


@pytest.mark.parametrize("scale", [[0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.5, 0.5, -0.5], [-0.5, 0.5, 0.5]])
def test_mirrored_light_emits_where_mitsuba_does(clean, scale):
    """Negative scales flip the face winding; the emitting side is the vertex normals' (as path)."""
    d = {"type": "scene", "sensor": cam(res=16), "floor": floor({"type": "diffuse"}),
         "light": light(T().translate([0, 0, 1.5]).rotate([1, 0, 0], 180).scale(scale), (3, 3, 3))}
    a = render(d, {"type": "hintegral", "hide_emitters": True}, spp=64).mean()
    p = render(d, {"type": "path", "max_depth": 2, "hide_emitters": True}, spp=1024).mean()
    assert (a > 0) == (p > 0)
    assert a == pytest.approx(p, rel=0.03)


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("shape", ["rectangle", "star"])
def test_flip_normals_emits_where_mitsuba_does(clean, flip, shape):
    import os
    tw = T().translate([0, 0, 1.5]).rotate([1, 0, 0], 180).scale(0.5)
    if shape == "rectangle":
        lt = {"type": "rectangle", "to_world": tw}
    else:
        lt = {"type": "ply", "filename": os.path.join(paths.SCENES, "meshes", "star.ply"),
              "face_normals": True, "to_world": tw}
    lt.update({"flip_normals": flip, "emitter": {"type": "ttarea", "radiance": 3.0}})
    d = {"type": "scene", "sensor": cam(res=16), "floor": floor({"type": "diffuse"}), "light": lt}
    a = render(d, {"type": "hintegral", "hide_emitters": True}, spp=64).mean()
    p = render(d, {"type": "path", "max_depth": 2, "hide_emitters": True}, spp=1024).mean()
    assert (a > 0) == (p > 0) and (p > 0) == (not flip)
    assert a == pytest.approx(p, rel=0.03)


@pytest.mark.parametrize("inner", [
    {"type": "diffuse", "reflectance": 0.6},
    {"type": "ttphong", "diffuse_reflectance": 0.3, "specular_reflectance": 0.5, "exponent": 40.0},
])
def test_twosided_matches_path_from_both_sides(clean, inner):
    """A 'twosided' plane lit from below and seen from below shades like path; one-sided: black."""
    lt = light(T().translate([0.2, 0.3, -1.2]).scale(0.5), (4, 4, 4))  # below, facing up
    base = {"type": "scene", "sensor": cam(res=16, origin=(0, -3, -2.5)), "light": lt}
    two = dict(base, floor=floor({"type": "twosided", "b": inner}))
    # (256 spp for the analytic image too: at 4 spp its pixel-footprint sampling alone moves the
    # mean of this 16 x 16 image by ~1 %)
    a = render(two, {"type": "hintegral", "hide_emitters": True}, spp=256)
    p = render(two, {"type": "path", "max_depth": 2, "hide_emitters": True}, spp=4096)
    assert p.mean() > 1e-3
    assert a.mean() == pytest.approx(p.mean(), rel=0.01)
    one = dict(base, floor=floor(inner))
    assert render(one, {"type": "hintegral", "hide_emitters": True}, spp=4).max() == 0


def test_twosided_of_a_non_analytic_bsdf_is_not_analytic(clean):
    """A twosided wrapper is analytic only if what it wraps is (else: the Monte Carlo fallback,
    tests/render/test_fallback.py)."""
    from mitsuba_hintegral.render.scene_support import check_bsdfs
    scene = mi.load_dict({"type": "scene",
                          "s": {"type": "rectangle", "bsdf": {"type": "twosided", "b": {"type": "conductor"}}},
                          "t": {"type": "rectangle", "bsdf": {"type": "twosided", "b": {"type": "diffuse"}}}})
    other = check_bsdfs(scene)
    assert [b.class_name() for b in other] == ["TwoSidedBRDF"] and "Conductor" in str(other[0])
    del scene, other
