"""Scenes of the exact-shadow tests (tests/render/test_exact_shadows.py,
tests/render/test_exact_shadow_grad.py): a ttphong floor, a rectangle or star light, occluders."""
import os

import mitsuba as mi
import numpy as np

from .paths import ROOT

T = mi.ScalarTransform4f
MESHES = os.path.join(ROOT, "scenes", "meshes")
KD, KS, RAD, EXP = np.full(3, 0.5), np.full(3, 0.3), np.array([5.0, 4.0, 3.0]), 20.0


def floor():
    return {"type": "rectangle", "to_world": T().scale(3),
            "bsdf": {"type": "ttphong", "diffuse_reflectance": {"type": "rgb", "value": KD.tolist()},
                     "specular_reflectance": {"type": "rgb", "value": KS.tolist()}, "exponent": EXP}}


def light(star=False):
    if star:
        return {"type": "ply", "filename": os.path.join(MESHES, "star.ply"), "face_normals": True,
                "to_world": T().translate([0.1, 0.0, 2.0]).rotate([1, 0, 0], 180).scale(0.7),
                "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": RAD.tolist()}}}
    return {"type": "rectangle", "to_world": T().translate([0.2, 0.1, 2.0]).rotate([1, 0, 0], 180).scale(0.6),
            "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": RAD.tolist()}}}


def ttphong():
    return {"type": "ttphong", "diffuse_reflectance": {"type": "rgb", "value": KD.tolist()},
            "specular_reflectance": {"type": "rgb", "value": KS.tolist()}, "exponent": EXP}


OCCLUDERS = {
    "cube": {"occ": {"type": "cube", "to_world": T().translate([0.1, 0.0, 0.9]).rotate([1, 1, 0], 30).scale(0.3),
                     "bsdf": {"type": "diffuse"}}},
    "u_block": {"occ": {"type": "ply", "filename": os.path.join(MESHES, "u_block.ply"), "face_normals": True,
                        "to_world": T().translate([0.0, 0.1, 0.6]).rotate([0, 0, 1], 20).scale(0.35),
                        "bsdf": ttphong()}},
    "plate": {"occ": {"type": "ply", "filename": os.path.join(MESHES, "star_hole_plate.ply"), "face_normals": True,
                      "to_world": T().translate([0.15, 0.05, 1.1]).rotate([1, 0, 0], 15).scale(0.8),
                      "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse"}}}},
    "overlap": {"occ": {"type": "cube", "to_world": T().translate([0.1, 0.0, 0.7]).rotate([1, 1, 0], 30).scale(0.25),
                        "bsdf": {"type": "diffuse"}},
                "occ2": {"type": "rectangle", "to_world": T().translate([0.3, 0.2, 1.4]).rotate([0, 1, 0], 20).scale(0.35),
                         "bsdf": {"type": "diffuse"}}},
    # an occluder and, beyond the light, a ceiling that must not count
    "beyond": {"occ": {"type": "cube", "to_world": T().translate([0.1, 0.0, 0.9]).rotate([1, 1, 0], 30).scale(0.3),
                       "bsdf": {"type": "diffuse"}},
               "ceiling": {"type": "rectangle", "to_world": T().translate([0.0, 0.0, 2.6]).rotate([1, 0, 0], 180).scale(2.0),
                           "bsdf": {"type": "diffuse"}}},
}
