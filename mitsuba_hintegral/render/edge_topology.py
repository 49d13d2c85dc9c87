"""The integrator's edge buffer, gathered at render time from the lights' differentiable buffers.

Only the *topology* is computed on the host: the merged boundary loops of each light mesh
(:func:`mitsuba_hintegral.polygons.boundary_polygons_cached`) as pairs of vertex indices per edge,
the ``last`` flag closing each coplanar group, and each group's front normal (used only as a
reference direction and for the front-face mask, so it carries no gradient). The edge endpoints
are gathered from ``shape.vertex_positions_buffer()`` and the radiance is read through the
emitter's own ``eval``, so gradients with respect to a mesh's ``vertex_positions``, a rectangle's
``to_world`` (which Mitsuba 3.9.1 applies to the rectangle's vertex buffer) and the emitter's
radiance reach the analytic sum (docs/design.md §9).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import polygons

#: Per-lane light culling in the integrator's edge loop (docs/design.md §4.4): a lane jumps over a
#: light group that cannot reach it. ``False`` restores the loop in which every lane visits every
#: edge (same images; kept for ``tests/render/test_light_culling.py`` and
#: ``benchmarks/lights_bench.py``, which time both in one run).
CULL_LIGHTS = True


def _indices(P, loop):
    """Vertex indices of a loop's corners (rows of ``P``, matched exactly)."""
    index = {}
    for i in range(len(P) - 1, -1, -1):
        index[P[i].tobytes()] = i
    return np.array([index[np.asarray(v, dtype=np.float64).tobytes()] for v in loop], dtype=np.int64)


def light_topology(shape):
    """[(normal, [index loops], [corner loops])] of a light mesh, oriented to the side it emits
    to: each group's boundary loops as vertex indices and as the current vertex positions."""
    P, F, Nv = polygons.mesh_arrays(shape)
    flip = shape.has_flipped_normals()
    out = []
    # collinear corners are kept: moving one of them bends the boundary there
    for normal, loops in polygons.boundary_polygons_cached(P, F, Nv, drop_collinear=False):
        idx = [_indices(P, V) for V in loops]
        if flip:
            normal, idx = -normal, [i[::-1] for i in idx]
        out.append((normal, idx, [P[i] for i in idx]))
    return out


def _front_radiance(emitter):
    """The emitter's radiance as a (differentiable) ``mi.Color3f``, read through its ``eval`` on
    the front side (the value :func:`mitsuba_hintegral.emitter.emitted_radiance` checks)."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0, 0, 1)
    si.uv = mi.Point2f(0.13, 0.71)
    v = emitter.eval(si)
    return mi.Color3f(v) if dr.size_v(type(v)) == 3 else mi.Color3f(v[0])


def gather_edges(lights):
    """The edge buffer of ``lights``, a list of validated light shapes.

    Returns ``None`` without edges, else a dict of Dr.Jit arrays: ``a``, ``b`` (Vector3f, edge
    endpoints), ``normal`` (Vector3f, detached), ``radiance`` (Vector3f), ``last`` (Bool),
    ``center``, ``center_lo`` (Vector3f, each edge's group reference point as two float32
    parts), ``oa``, ``ob`` (Vector3f, the endpoints as offsets from it; ``oa_detached``, a copy
    without derivatives for the culling test), ``radius``, ``fan``
    (Float, the group's radius and fan ratio), ``count`` (opaque UInt32), ``E`` (the edge count as a Python int) and ``last_host`` (the
    ``last`` flags as a numpy array, for host-side buffers built in the same group order),
    ``group_radiance`` (Vector3f, one per group, in the same order), ``next`` (UInt32, per edge:
    the index of the first edge of the next group, i.e. one past its group's last edge: the
    culling loop's jump table) and ``cull`` (:data:`CULL_LIGHTS` when the buffer was made).
    """
    ia, ib, light, groups = [], [], [], []
    for j, shape in enumerate(lights):
        for normal, idx_loops, loops in light_topology(shape):
            groups.append((normal, loops, (0.0, 0.0, 0.0)))   # radiance: gathered below
            for idx in idx_loops:                            # in edge_buffer's edge order
                ia.extend(idx)
                ib.extend(np.roll(idx, -1))
                light.extend([j] * len(idx))
    E = len(ia)
    if E == 0:
        return None
    # the host part: group ends, normals, reference points, radii, fan ratios
    buf = polygons.edge_buffer(groups)
    last_host = buf["last"]
    UInt = mi.UInt32
    ia, ib, lid = UInt(np.array(ia, np.uint32)), UInt(np.array(ib, np.uint32)), UInt(np.array(light, np.uint32))
    a = dr.zeros(mi.Vector3f, E)
    b = dr.zeros(mi.Vector3f, E)
    rad = dr.zeros(mi.Vector3f, E)
    for j, shape in enumerate(lights):
        mine = lid == j
        P = dr.unravel(mi.Vector3f, shape.vertex_positions_buffer())
        a = dr.select(mine, dr.gather(mi.Vector3f, P, ia, mine), a)
        b = dr.select(mine, dr.gather(mi.Vector3f, P, ib, mine), b)
        rad = dr.select(mine, mi.Vector3f(_front_radiance(shape.emitter())), rad)
    # each group's radiance, evaluated apart from the per-edge copy above (for the shadow term;
    # sharing the per-edge array lost part of the shadow term's reverse-mode gradient, Dr.Jit 1.5)
    group_light = UInt(np.array(light, np.uint32)[last_host])
    group_rad = dr.zeros(mi.Vector3f, int(np.sum(last_host)))
    for j, shape in enumerate(lights):
        group_rad = dr.select(group_light == j, mi.Vector3f(_front_radiance(shape.emitter())), group_rad)
    from .integrator import _owned  # Dr.Jit-allocated copies: no alignment-dependent kernels
    V = lambda A: mi.Vector3f(*(_owned(mi.Float, A[:, k]) for k in range(3)))
    normal = V(buf["normal"])
    # each group's reference point c as two float32 parts (center + center_lo), and the edge
    # endpoints as offsets from it, formed on the device from the (differentiable) endpoints:
    # a - center is one rounding of a small difference, so the offsets keep float32 precision
    # relative to the light's size, not its position (docs/design.md §10)
    center, center_lo = V(buf["center"]), V(buf["center_lo"])
    oa = (a - center) - center_lo
    ob = (b - center) - center_lo
    radius = _owned(mi.Float, buf["radius"])
    fan = _owned(mi.Float, buf["fan"])
    last = _owned(mi.Bool, last_host)
    # jump table: for each edge, one past its group's last edge (host: a reverse cumulative scan)
    ends = np.flatnonzero(last_host)
    nxt = _owned(UInt, (ends[np.searchsorted(ends, np.arange(E))] + 1).astype(np.uint32))
    dr.eval(a, b, oa, ob, rad, normal, last, group_rad, nxt)
    return dict(a=a, b=b, center=center, center_lo=center_lo, oa=oa, ob=ob, radius=radius, fan=fan,
                oa_detached=dr.detach(oa),
                normal=normal, radiance=rad, last=last, count=dr.opaque(UInt, E), E=E,
                last_host=last_host, group_radiance=group_rad, next=nxt, cull=bool(CULL_LIGHTS))
