"""A room lit by many rectangle lights, for the light-culling test and ``benchmarks/lights_bench.py``.

A 4 x 3 x 6 room (y up, the lights over its back 4 x 4): a glossy ``ttphong`` floor, ``diffuse``
walls and ceiling, no front wall (the camera stands there, looking at the back wall; every pixel
sees a surface), a glossy ball and a diffuse box on the floor (surfaces of every orientation:
many lights lie below their horizon, many straddle it). Of ``n`` lights, ``n // 4`` are on the
side and back walls, alternately facing into the room (the wall they hang on is behind them) and
facing up (uplights: the floor and the walls below them are behind them); the rest hang just
below the ceiling facing down on a grid (the ceiling is behind them).
"""
import math


def _rect(T, center, half, facing):
    """to_world of a rectangle of half-size ``half`` at ``center`` whose front faces ``facing``
    (one of '+x', '-x', '+y', '-y', '+z', '-z'; Mitsuba's rectangle faces +z)."""
    rot = {"+z": T(), "-z": T().rotate([1, 0, 0], 180), "+y": T().rotate([1, 0, 0], -90),
           "-y": T().rotate([1, 0, 0], 90), "+x": T().rotate([0, 1, 0], 90),
           "-x": T().rotate([0, 1, 0], -90)}[facing]
    return T().translate(center) @ rot @ T().scale([half[0], half[1], 1])


def light_positions(n):
    """[(center, half-size, facing)] of the room's ``n`` lights (see the module docstring)."""
    n_wall = n // 4
    n_ceil = n - n_wall
    out = []
    cols = math.ceil(math.sqrt(n_ceil))
    rows = math.ceil(n_ceil / cols)
    half = min(0.3, 1.2 / cols)
    for k in range(n_ceil):
        r, c = divmod(k, cols)
        x = -1.6 + 3.2 * (c + 0.5) / cols
        z = -1.6 + 3.2 * (r + 0.5) / rows
        out.append(([x, 2.95, z], [half, half], "-y"))
    # (facing, the wall's inward normal, the axis along it); wall lights 0.2 x 0.4 (0.4 along the
    # wall), 5 cm off it; uplights 12 cm off it
    walls = [("+x", [1, 0, 0], 2), ("-x", [-1, 0, 0], 2), ("+z", [0, 0, 1], 0)]
    per = [len(range(w, n_wall, 3)) for w in range(3)]
    for k in range(n_wall):
        w, j = k % 3, k // 3
        facing, inward, along = walls[w]
        t = -1.5 + 3.0 * (j + 0.5) / per[w]
        up = j % 2 == 1
        off = 0.12 if up else 0.05
        center = [-2 * v + off * v for v in inward]
        center[along] = t
        center[1] = 1.8
        if up:   # lying flat, long side along the wall
            half = [0.1, 0.2] if along == 2 else [0.2, 0.1]
        else:
            half = [0.2, 0.1]
        out.append((center, half, "+y" if up else facing))
    return out


def room(mi, n, res=64, spp=1, shadows="none", sampler="independent"):
    """The scene dict of the room with ``n`` lights (any integrator keys can be overridden)."""
    T = mi.ScalarTransform4f
    gray = lambda v: {"type": "diffuse", "reflectance": {"type": "rgb", "value": v}}
    d = {"type": "scene",
         "integrator": {"type": "hintegral", "shadows": shadows},
         "sensor": {"type": "perspective", "fov": 75,
                    "to_world": T().look_at(origin=[0, 1.5, 3.9], target=[0, 1.2, -2], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": sampler, "sample_count": spp}},
         "floor": {"type": "rectangle", "to_world": _rect(T, [0, 0, 1], [2.05, 3.05], "+y"),
                   "bsdf": {"type": "ttphong", "exponent": 30.0, "specular_reflectance": 0.3,
                            "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.45, 0.4]}}},
         "ceiling": {"type": "rectangle", "to_world": _rect(T, [0, 3, 1], [2.05, 3.05], "-y"),
                     "bsdf": gray([0.7] * 3)},
         "back": {"type": "rectangle", "to_world": _rect(T, [0, 1.5, -2], [2.05, 1.55], "+z"),
                  "bsdf": gray([0.6, 0.6, 0.5])},
         "left": {"type": "rectangle", "to_world": _rect(T, [-2, 1.5, 1], [3.05, 1.55], "+x"),
                  "bsdf": gray([0.6, 0.4, 0.4])},
         "right": {"type": "rectangle", "to_world": _rect(T, [2, 1.5, 1], [3.05, 1.55], "-x"),
                   "bsdf": gray([0.4, 0.4, 0.6])}}
    d["ball"] = {"type": "sphere", "center": [0.8, 0.5, -0.6], "radius": 0.5,
                 "bsdf": {"type": "ttphong", "exponent": 20.0, "specular_reflectance": 0.4,
                          "diffuse_reflectance": {"type": "rgb", "value": [0.3, 0.4, 0.6]}}}
    d["box"] = {"type": "cube", "to_world": T().translate([-0.9, 0.35, 0.2]) @ T().rotate([0, 1, 0], 25)
                @ T().scale(0.35), "bsdf": gray([0.5, 0.6, 0.4])}
    for k, (c, half, facing) in enumerate(light_positions(n)):
        d[f"light{k}"] = {"type": "rectangle", "to_world": _rect(T, c, half, facing),
                          "emitter": {"type": "ttarea",
                                      "radiance": {"type": "rgb", "value": [8.0 / math.sqrt(n)] * 3}}}
    return d
