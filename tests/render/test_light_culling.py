"""The edge loop's light culling (docs/design.md §4.4) changes no value.

A lane skips a light group where it cannot reach it: the lane is behind the (one-sided) light,
or the light's bounding sphere lies below the lane's horizon with a margin above float32
rounding. There the group's value is exactly 0, so the culled render must equal the render that
visits every edge (``edge_topology.CULL_LIGHTS = False``, the loop as it was), pixel for pixel, up
to float32 rounding (the two loops compile to different kernels). Scenes: the many-light room of
``tests/helpers/light_rooms.py`` (every light is behind some surfaces and below the horizon of
others; with and without shadows, so the shadow reservoir must see the same lights) and a
small-light scene (the fan-rule forms). Negative control: a cull test that also drops lights
straddling the horizon changes the image. The cull test itself is checked on hand-placed points
against the brute-force lobe integral (tests/helpers/bruteforce.py): where it culls, the light
is invisible from the point.
"""
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitsuba_hintegral import reference
from mitsuba_hintegral.render import edge_topology, group_bounds, reads
from mitsuba_hintegral.render.scene_support import light_shapes
from helpers import bruteforce, light_rooms
from helpers.paths import ROOT

RES = 40


def _pair(scene, seed=5):
    """(culled, unculled) images of ``scene`` (numpy), without the specular cull (§4.4.3, which
    changes values within its budget: tests/render/test_specular_cull.py), so that the exactness
    of the light cull alone is what is compared."""
    out = []
    try:
        edge_topology.CULL_SPECULAR = False
        for cull in (True, False):
            edge_topology.CULL_LIGHTS = cull
            out.append(np.array(mi.render(scene, seed=seed, spp=1)))
    finally:
        edge_topology.CULL_LIGHTS = True
        edge_topology.CULL_SPECULAR = True
    return out


def _rounding(a, b):
    """Float32 rounding allowance of one pixel value: a few ulp of its largest light sum."""
    return 8 * np.finfo(np.float32).eps * np.maximum(np.abs(a), np.abs(b)) + 1e-30


@pytest.mark.parametrize("shadows", ["none", "residual"])
def test_room_culled_equals_visiting_every_edge(clean, shadows):
    scene = mi.load_dict(light_rooms.room(mi, 16, res=RES, shadows=shadows))
    a, b = _pair(scene)
    assert np.mean(b) > 0.05                     # a lit image
    assert np.all(np.abs(a - b) <= _rounding(a, b)), np.max(np.abs(a - b))


def test_small_lights_culled_equal_visiting_every_edge(clean):
    scene = reference.load_scene(os.path.join(ROOT, "scenes", "small_light.xml"), resolution=(RES, RES))
    a, b = _pair(scene)
    assert np.mean(b) > 0
    assert np.all(np.abs(a - b) <= _rounding(a, b)), np.max(np.abs(a - b))


def test_negative_control_culling_straddling_lights_changes_the_image(clean, monkeypatch):
    """Culling also where only the light's centre is below the horizon (a light that straddles it
    still lights the point): the comparison above must fail."""
    real = group_bounds._culled

    def wrong(reads, shade, N, p, pn):
        return real(reads, shade, N, p, pn) | (dr.dot(N, p) < 0)
    monkeypatch.setattr(group_bounds, "_culled", wrong)
    scene = mi.load_dict(light_rooms.room(mi, 16, res=RES, shadows="none"))
    a, b = _pair(scene)
    assert np.mean(np.abs(a - b) > _rounding(a, b)) > 0.01


def _lights_edges(n):
    scene = mi.load_dict(light_rooms.room(mi, n, res=8))
    return scene, edge_topology.gather_edges(light_shapes(scene))


def test_cull_test_against_bruteforce(clean):
    """Random shading points and normals in the room: where _culled says a light cannot reach a
    point, the point is behind the light's plane or the light's brute-force cosine integral
    clipped to the point's hemisphere is 0; the test culls a fair share of the (point, light)
    pairs (it is not one that never fires)."""
    scene, edges = _lights_edges(16)
    rng = np.random.default_rng(4)
    K = 400
    X = rng.uniform([-1.9, 0.05, -1.9], [1.9, 2.9, 1.9], size=(K, 3))
    Nn = rng.normal(size=(K, 3))
    Nn /= np.linalg.norm(Nn, axis=1, keepdims=True)
    A = np.array(edges["a"]).reshape(3, -1).T
    normals = np.array(edges["normal"]).reshape(3, -1).T
    starts = np.flatnonzero(np.r_[True, edges["last_host"][:-1]])
    ends = np.flatnonzero(edges["last_host"]) + 1
    culled, checked = 0, 0
    x = mi.Point3f(*(X[:, k] for k in range(3)))
    N = mi.Vector3f(*(Nn[:, k] for k in range(3)))
    for s, e in zip(starts, ends):
        i = mi.UInt32(np.full(K, s, np.uint32))
        p = dr.gather(mi.Vector3f, edges["center"], i) - x + dr.gather(mi.Vector3f, edges["center_lo"], i)
        nf = dr.gather(mi.Vector3f, edges["normal"], i)
        c = np.array(group_bounds._culled(reads._group_reads(edges, i)._replace(normal=nf), mi.Bool(True), N, p, dr.norm(p)))
        for k in np.flatnonzero(c)[:25]:      # a sample of the culled pairs, by brute force
            V = A[s:e] - X[k]
            behind = np.dot(-V[0], normals[s]) <= 0
            assert behind or bruteforce.lobe_reference(V, Nn[k], 1)[0] == 0.0, (s, k)
            checked += 1
        culled += int(c.sum())
    assert checked > 100
    assert 0.1 < culled / (K * len(starts)) < 0.9


def test_jump_table_points_past_each_group(clean):
    """edges["next"][i]: one past the last edge of i's group (the next group's first edge)."""
    _, edges = _lights_edges(8)
    last = edges["last_host"]
    nxt = np.array(edges["next"])
    assert len(nxt) == len(last) == edges["E"]
    for i, j in enumerate(nxt):
        assert i < j <= len(last) and last[j - 1] and not last[i:j - 1].any()


def test_packed_reads_equal_the_edge_arrays(clean):
    """The culled loop's packet reads (edges["edge_pack"], edges["group_pack"]) give every edge's
    oa, ob, last and every group datum bit for bit as the separate arrays do, on every edge of
    lights of different sizes and orientations (a wrong row offset or column order fails)."""
    _, edges = _lights_edges(8)
    i = dr.arange(mi.UInt32, edges["E"])
    sep = reads._edge_reads(edges, i, False) + reads._group_reads(edges, i, False)
    packed = reads._edge_reads(edges, i, True) + reads._group_reads(edges, i, True)
    assert len(sep) == len(packed) == 10
    for k, (a, b) in enumerate(zip(sep, packed)):
        a, b = np.array(a), np.array(b)
        assert a.shape == b.shape and a.dtype == b.dtype, k
        assert np.array_equal(a, b), k
    # the columns differ from one another (a pack that repeated one column would not pass above)
    assert len({np.array(v).tobytes() for v in sep}) == len(sep)
