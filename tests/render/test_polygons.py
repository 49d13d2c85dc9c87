"""Boundary loops of light meshes (host-side merging of coplanar faces)."""
import os

import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral.render import polygons

from helpers.paths import SCENES


def loop_area(V, normal):
    """Signed area of a planar loop about ``normal`` (independent: shoelace via cross products)."""
    c = np.zeros(3)
    for i in range(len(V)):
        c += np.cross(V[i], V[(i + 1) % len(V)])
    return 0.5 * np.dot(c, normal)


def test_rectangle_is_four_edges(clean):
    shape = mi.load_dict({"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([2, 3, 1])})
    P, F, Nv = polygons.mesh_arrays(shape)
    groups = polygons.boundary_polygons(P, F, Nv)
    assert len(groups) == 1
    normal, loops = groups[0]
    assert len(loops) == 1 and len(loops[0]) == 4
    np.testing.assert_allclose(normal, [0, 0, 1], atol=1e-7)
    # counter-clockwise about the front normal, area 4 * 6
    assert loop_area(loops[0], normal) == pytest.approx(24.0, rel=1e-6)


def test_star_is_one_ten_edge_loop(clean):
    shape = mi.load_dict({"type": "ply", "filename": os.path.join(SCENES, "meshes", "star.ply"),
                          "face_normals": True})
    groups = polygons.boundary_polygons(*polygons.mesh_arrays(shape))
    assert len(groups) == 1 and len(groups[0][1]) == 1
    assert len(groups[0][1][0]) == 10
    # area of the 5-point star with r_out = 1, r_in = 0.4: 10 triangles (0, r_out, r_in, 36 deg)
    expected = 10 * 0.5 * 1.0 * 0.4 * np.sin(np.pi / 5)
    assert loop_area(groups[0][1][0], groups[0][0]) == pytest.approx(expected, rel=1e-6)


def test_lshape_merges_to_six_corners():
    V = np.array([(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1), (0, 2), (1, 2)], float)
    P = np.c_[V, np.zeros(len(V))]
    F = np.array([(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6)])
    groups = polygons.boundary_polygons(P, F)
    assert len(groups) == 1
    (normal, loops), = groups
    assert len(loops) == 1 and len(loops[0]) == 6  # collinear midpoints dropped
    assert loop_area(loops[0], normal) == pytest.approx(3.0)


def test_non_coplanar_faces_stay_separate():
    # two triangles of a folded quad (90 degree fold)
    P = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 0, 1)], float)
    F = np.array([(0, 1, 2), (0, 3, 1)])
    groups = polygons.boundary_polygons(P, F)
    assert len(groups) == 2
    assert all(len(loops) == 1 and len(loops[0]) == 3 for _, loops in groups)


def test_hole_is_clockwise():
    # a square annulus: outer 3x3, inner 1x1 hole, as 8 quads -> 16 triangles
    xs = [0, 1, 2, 3]
    idx = {}
    P = []
    for y in xs:
        for x in xs:
            idx[x, y] = len(P)
            P.append((x, y, 0))
    F = []
    for y in range(3):
        for x in range(3):
            if (x, y) == (1, 1):
                continue
            a, b, c, d = idx[x, y], idx[x + 1, y], idx[x + 1, y + 1], idx[x, y + 1]
            F += [(a, b, c), (a, c, d)]
    groups = polygons.boundary_polygons(np.array(P, float), np.array(F))
    assert len(groups) == 1
    normal, loops = groups[0]
    areas = sorted(loop_area(V, normal) for V in loops)
    assert areas == pytest.approx([-1.0, 9.0])


def test_zero_area_faces_dropped():
    P = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (2, 0, 0)], float)
    F = np.array([(0, 1, 2), (0, 1, 3)])  # the second is degenerate (collinear)
    groups = polygons.boundary_polygons(P, F)
    assert len(groups) == 1 and len(groups[0][1][0]) == 3


def test_edge_buffer_marks_group_ends():
    groups = [(np.array([0, 0, 1.0]), [np.eye(3)], [1, 2, 3]),
              (np.array([0, 1.0, 0]), [np.eye(3), np.eye(3) * 2], [4, 5, 6])]
    buf = polygons.edge_buffer(groups)
    assert buf["a"].shape == (9, 3)
    assert buf["last"].tolist() == [False, False, True] + [False] * 5 + [True]
    np.testing.assert_array_equal(buf["radiance"][-1], [4, 5, 6])


def test_cache_returns_same_groups_and_tracks_geometry():
    P = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], float)
    F = np.array([(0, 1, 2), (0, 2, 3)])
    a = polygons.boundary_polygons_cached(P, F)
    assert polygons.boundary_polygons_cached(P.copy(), F.copy()) is a
    moved = polygons.boundary_polygons_cached(P + [0, 0, 1], F)
    assert moved is not a and moved[0][1][0][0][2] == 1


def test_front_follows_vertex_normals_under_mirroring(clean):
    """A mirroring to_world flips the winding but not Mitsuba's (vertex-normal) emitting side."""
    for scale, front_z in (([1, 1, 1], 1.0), ([1, -1, 1], 1.0), ([1, 1, -1], -1.0)):
        shape = mi.load_dict({"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(scale)})
        (normal, loops), = polygons.boundary_polygons(*polygons.mesh_arrays(shape))
        assert normal[2] == pytest.approx(front_z)
        assert loop_area(loops[0], normal) == pytest.approx(4.0)  # still counter-clockwise about it
