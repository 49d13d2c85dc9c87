"""A render with a fixed seed does not depend on the order in which Mitsuba lists the shapes.

Mitsuba 3.9.1 returns ``scene.shapes()`` in a load-dependent order; the shadow term picks its
light by walking the edge buffer, so the buffer's group order must come from the lights
themselves (``scene_support.emitting_shapes``), not from that list.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from mitsuba_hintegral.render.scene_support import emitting_shapes


def _scene(lights_first):
    lights = {
        f"light{i}": {"type": "rectangle",
                      "to_world": mi.ScalarTransform4f().translate([x, 0, 1.2]).scale(0.3)
                      @ mi.ScalarTransform4f().rotate([1, 0, 0], 180),
                      "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": c}}}
        for i, (x, c) in enumerate([(-0.6, [4, 1, 1]), (0.7, [1, 1, 4])])}
    if not lights_first:
        lights = dict(reversed(list(lights.items())))
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "hintegral", "shadows": "residual"},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": mi.ScalarTransform4f().look_at([0, -3, 2.5], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32},
                   "sampler": {"type": "independent", "sample_count": 8}},
        **lights,
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(3),
                  "bsdf": {"type": "ttphong", "exponent": 20, "diffuse_reflectance": 0.4,
                           "specular_reflectance": 0.3}},
        "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.3,
                 "bsdf": {"type": "diffuse"}},
    })


def _light_x(shapes):
    return [round(float(s.bbox().min[0]), 3) for s in shapes if s.emitter() is not None]


def test_shadowed_render_independent_of_shape_order(clean):
    a, b = _scene(True), _scene(False)
    # the precondition that makes this test able to fail: Mitsuba lists the lights differently
    assert _light_x(a.shapes()) != _light_x(b.shapes())
    ia = np.array(mi.render(a, seed=5))
    ib = np.array(mi.render(b, seed=5))
    # equal up to the film's own float32 atomics, whose order between threads differs from run to
    # run (docs/design.md §5.14; bit equality failed once in a loaded suite run): a light picked
    # differently by the shadow term's reservoir changes its pixels by the estimator's noise,
    # percents at 8 spp
    np.testing.assert_allclose(ia, ib, rtol=1e-5, atol=1e-6 * float(np.max(ia)))
    assert _light_x(emitting_shapes(a)) == _light_x(emitting_shapes(b))
