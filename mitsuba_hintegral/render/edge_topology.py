"""The integrator's edge buffer, gathered at render time from the lights' differentiable buffers.

Two halves (docs/design.md §9.7):

* :class:`LightPlan`, the host half, made once per light *topology*: the merged boundary loops of
  each light mesh (:func:`mitsuba_hintegral.polygons.boundary_polygons_cached`) as pairs of vertex
  indices per edge, the ``last`` flag closing each coplanar group, the culling loop's jump table,
  and per group a reference triangle of three corners with the centroid's affine coordinates in
  it, the normal's orientation and the fan ratio (all invariant under an affine motion of the
  light). Its device arrays are made here, outside any frozen function.
* :func:`gather`, the device half, run at every render: endpoints gathered from
  ``shape.vertex_positions_buffer()``, reference point, normal and radius formed from them, the
  radiance read through the emitter's own ``eval``. Nothing is read back to the host, so a
  render can be recorded by ``dr.freeze`` and replayed after the light has moved; gradients with
  respect to a mesh's ``vertex_positions``, a rectangle's ``to_world`` (which Mitsuba 3.9.1
  applies to the rectangle's vertex buffer) and the emitter's radiance reach the analytic sum
  (docs/design.md §9).
"""
import hashlib

import drjit as dr
import mitsuba as mi
import numpy as np

from . import polygons
from .jit import _owned

#: Per-lane light culling in the integrator's edge loop (docs/design.md §4.4): a lane jumps over a
#: light group that cannot reach it. ``False`` restores the loop in which every lane visits every
#: edge (same images; kept for ``tests/render/test_light_culling.py`` and
#: ``benchmarks/lights_bench.py``, which time both in one run).
CULL_LIGHTS = True

#: Error-bounded specular cull in the culled edge loop (docs/design.md §4.4.3): per lane and light
#: group, the specular H-integrals are skipped (the diffuse ones kept) where an upper bound of the
#: group's normalised lobe mass q (``group_bounds.specular_log_bound``) is at most 0.1 tol Y,
#: Y = min(1, 2 (1 - cos delta)) from the group's bounding cap (``specular_log_yardstick``), i.e.
#: the dropped value is at most 0.1 tol k_s L_e Y. ``False`` restores the culled loop's images bit
#: for bit. Only with :data:`CULL_LIGHTS` (the loop that visits every edge never drops anything).
CULL_SPECULAR = True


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


def geometry_key(shape):
    """A digest of a light mesh's vertex positions, faces and vertex normals (host read): the
    integrator remakes its :class:`LightPlan` when it changes, outside frozen functions."""
    P, F, Nv = polygons.mesh_arrays(shape)
    h = hashlib.blake2b(digest_size=16)
    for A in (P, F, Nv):
        h.update(b"|" if A is None else np.ascontiguousarray(A).tobytes())
    return h.digest()


def _front_radiance(emitter):
    """The emitter's radiance as a (differentiable) ``mi.Color3f``, read through its ``eval`` on
    the front side (the value :func:`mitsuba_hintegral.emitter.emitted_radiance` checks)."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0, 0, 1)
    si.uv = mi.Point2f(0.13, 0.71)
    v = emitter.eval(si)
    return mi.Color3f(v) if dr.size_v(type(v)) == 3 else mi.Color3f(v[0])


def _reference_triangle(P, idx_loops, c):
    """Three corner indices (i0, i1, i2) of a group spanning its plane well (i1 farthest from i0,
    i2 farthest from the line i0 i1) and the affine coordinates (u, v) of the point ``c`` in it:
    c = P[i0] + u (P[i1] - P[i0]) + v (P[i2] - P[i0])."""
    corners = np.concatenate(idx_loops)
    i0 = int(corners[0])
    d = np.linalg.norm(P[corners] - P[i0], axis=1)
    i1 = int(corners[int(np.argmax(d))])
    e1 = P[i1] - P[i0]
    h = np.linalg.norm(np.cross(P[corners] - P[i0], e1), axis=1)
    i2 = int(corners[int(np.argmax(h))])
    e2 = P[i2] - P[i0]
    A = np.stack([e1, e2], axis=1)                      # 3 x 2
    u, v = np.linalg.lstsq(A, c - P[i0], rcond=None)[0]
    return (i0, i1, i2), (float(u), float(v)), np.cross(e1, e2)


#: "no group" in the plan's face tables
NO_GROUP = 0xFFFFFFFF


def _registry_id(shape):
    """The shape's Dr.Jit registry id (what a ``ShapePtr`` of it holds; host read)."""
    return int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0])


class LightPlan:
    """The host half of the edge buffer for ``lights`` (a list of validated light shapes), made
    once per topology (module docstring).

    ``E`` (edge count), ``G`` (group count), ``last_host`` (numpy, the groups' last edges),
    ``lights`` (the shapes), ``key`` (the geometry it was made from) and ``device``: a dict of
    Dr.Jit arrays, per edge ``ia``, ``ib`` (vertex indices of the endpoints), ``lid`` (light),
    ``last``, ``next`` (jump table: one past the group's last edge), ``gstart`` (the group's
    first edge), ``r0``, ``r1``, ``r2`` (reference triangle), ``uv`` (centroid in it), ``sign``
    (+-1: the normal's side against cross(P[r1] - P[r0], P[r2] - P[r0])), ``fan`` (fan ratio),
    and per group ``glight``; ``shadow`` (per light triangle of each group, for the shadow term:
    ``t0``, ``t1``, ``t2`` vertex indices, ``tlight``, and per group ``first``, ``count`` (its triangles), ``group_first``, ``group_end`` (its edges), plus
    ``gid`` per edge, and ``face_offset`` (by shape registry id: the start of its faces in
    ``face_group``, :data:`NO_GROUP` for shapes that are no light) and ``face_group`` (each
    light face's group)) when ``with_triangles``.
    """

    def __init__(self, lights, key=None, with_triangles=False):
        self.lights, self.key = list(lights), key
        ia, ib, light, last, gstart, ref, uv, sign, fan, glight, tris = ([] for _ in range(11))
        face_group = []       # per light: the group of each face (NO_GROUP: in none)
        self.group_outlines = []   # per group: (front normal, corner loops), host side
        for j, shape in enumerate(self.lights):
            P, F, Nv = polygons.mesh_arrays(shape)
            face_group.append(np.full(len(F), NO_GROUP, dtype=np.int64))
            topo = light_topology(shape)
            if with_triangles:
                faces = polygons.group_triangle_faces(P, F, [(nrm, loops) for nrm, _, loops in topo])
            for g, (normal, idx_loops, loops) in enumerate(topo):
                c, _, fr = polygons.reference_point(normal, loops)
                (i0, i1, i2), (u, v), cr = _reference_triangle(P, idx_loops, c)
                first = len(ia)
                for idx in idx_loops:                            # in edge_buffer's edge order
                    ia.extend(idx)
                    ib.extend(np.roll(idx, -1))
                n_e = len(ia) - first
                light.extend([j] * n_e)
                last.extend([False] * (n_e - 1) + [True])
                gstart.extend([first] * n_e)
                ref.extend([(i0, i1, i2)] * n_e)
                uv.extend([(u, v)] * n_e)
                sign.extend([1.0 if float(cr @ normal) >= 0 else -1.0] * n_e)
                fan.extend([fr] * n_e)
                glight.append(j)
                self.group_outlines.append((np.asarray(normal, dtype=np.float64), loops))
                if with_triangles:
                    tris.append(F[faces[g]])
                    face_group[j][faces[g]] = len(glight) - 1
        self.E, self.G = len(ia), len(glight)
        self.face_group_host = face_group
        # per edge: its ends' and its group's reference triangle's vertex indices, its light and
        # group start (occluders.OccluderPlan numbers them among all meshes' vertices: the
        # covered part's derivative with respect to the lights' vertices)
        self.index_host = dict(ia=np.asarray(ia, dtype=np.int64), ib=np.asarray(ib, dtype=np.int64),
                               lid=np.asarray(light, dtype=np.int64),
                               ref=np.asarray(ref, dtype=np.int64).reshape(-1, 3),
                               gstart=np.asarray(gstart, dtype=np.int64))
        self.last_host = np.asarray(last, dtype=bool)
        if self.E == 0:
            self.device = None
            return
        U = lambda x: _owned(mi.UInt32, np.asarray(x, dtype=np.uint32))
        Fl = lambda x: _owned(mi.Float, np.asarray(x, dtype=np.float64))
        ends = np.flatnonzero(self.last_host)
        ref, uv = np.asarray(ref), np.asarray(uv)
        d = dict(ia=U(ia), ib=U(ib), lid=U(light), last=_owned(mi.Bool, self.last_host),
                 next=U(ends[np.searchsorted(ends, np.arange(self.E))] + 1), gstart=U(gstart),
                 r0=U(ref[:, 0]), r1=U(ref[:, 1]), r2=U(ref[:, 2]),
                 uv=mi.Vector2f(Fl(uv[:, 0]), Fl(uv[:, 1])), sign=Fl(sign), fan=Fl(fan),
                 glight=U(glight))
        if with_triangles:
            if any(len(t) == 0 for t in tris):
                raise RuntimeError("hintegral: a light group without triangles")
            counts = np.array([len(t) for t in tris], dtype=np.uint32)
            T = np.concatenate(tris, axis=0)
            tl = np.concatenate([[glight[g]] * len(t) for g, t in enumerate(tris)])
            # which group a shadow ray's hit belongs to: the shape's registry id -> its light's
            # offset into the concatenated face -> group tables (docs/design.md §8: a ray that
            # reaches the sampled group itself is not occluded)
            ids = [_registry_id(s) for s in self.lights]
            offset = np.full(max(max(ids) + 1, 2), NO_GROUP, dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum([len(f) for f in face_group])[:-1]])
            offset[ids] = starts
            d["shadow"] = dict(t0=U(T[:, 0]), t1=U(T[:, 1]), t2=U(T[:, 2]), tlight=U(tl),
                               first=U(np.concatenate([[0], np.cumsum(counts)[:-1]])),
                               count=U(counts),
                               gid=U(np.concatenate([[0], np.cumsum(self.last_host)[:-1]])),
                               face_offset=U(offset),
                               face_group=U(np.concatenate(face_group + [[NO_GROUP]])),
                               group_first=U(np.concatenate([[0], ends[:-1] + 1])),
                               group_end=U(ends + 1))
            self.max_count = int(counts.max())
        dr.eval(d)
        self.device = d


def _per_light(lights, lid, fn, T):
    """``fn(j, shape, mask)`` on the lanes of light ``j``, for every light, merged by ``lid``."""
    out = None
    for j, shape in enumerate(lights):
        mine = lid == j
        v = fn(j, shape, mine)
        out = v if out is None else dr.select(mine, v, out)
    return out


@dr.syntax
def _group_radius(oa, gstart, nxt):
    """Per edge: the largest |offset| of a corner of its group from the reference point (every
    corner starts an edge), one loop over the group's edges."""
    k = mi.UInt32(gstart)
    r = mi.Float(0)
    while k < nxt:
        r = dr.maximum(r, dr.norm(dr.gather(mi.Vector3f, oa, k)))
        k += 1
    return r


#: Row lengths (floats) of the packed buffers :func:`_packs` makes.
EDGE_ROW, GROUP_ROW = 8, 16


def _interleave(cols):
    """One Float buffer holding the Float arrays ``cols`` row by row (row e: cols[0][e], ...)."""
    k, E = len(cols), dr.width(cols[0])
    out = dr.zeros(mi.Float, k * E)
    base = dr.arange(mi.UInt32, E) * k
    for j, c in enumerate(cols):
        dr.scatter(out, mi.Float(c), base + j)
    return out


def _packs(edges):
    """The edge loop's per-edge and per-group reads of the edge buffer ``edges`` (:func:`gather`'s
    arrays: ``oa_detached``, ``ob``, ``last``, ``center``, ``center_lo``, ``radius``, ``fan``,
    ``normal``, ``next``) as rows of 4-float packets (detached; primal renders, docs/design.md
    §4.4.2): read with one packet gather per 4 floats (``dr.gather(Array4f, ...)``), against one
    gather per float for the separate arrays.

    * ``edge_pack``, :data:`EDGE_ROW` floats per edge: oa, ``last`` (1 or 0); ob, 0.
    * ``group_pack``, :data:`GROUP_ROW` floats per edge (read on a group's first edge): center,
      radius; center_lo, fan; normal, ``next`` (its bits: :func:`drjit.reinterpret_array`); the
      oa of the group's last edge (the culling test's), 0.
    """
    oa, ob, last, nxt = edges["oa_detached"], dr.detach(edges["ob"]), edges["last"], edges["next"]
    center, center_lo, radius = edges["center"], edges["center_lo"], edges["radius"]
    fan, normal = edges["fan"], edges["normal"]
    with dr.suspend_grad():
        zero = dr.zeros(mi.Float, dr.width(radius))
        lo = dr.gather(mi.Vector3f, oa, nxt - 1)
        edge_pack = _interleave([oa.x, oa.y, oa.z, dr.select(last, 1.0, 0.0),
                                 ob.x, ob.y, ob.z, zero])
        group_pack = _interleave([center.x, center.y, center.z, radius,
                                  center_lo.x, center_lo.y, center_lo.z, fan,
                                  normal.x, normal.y, normal.z, dr.reinterpret_array(mi.Float, nxt),
                                  lo.x, lo.y, lo.z, zero])
    return edge_pack, group_pack


def gather(plan):
    """The edge buffer of ``plan`` (a :class:`LightPlan`) from the lights' current buffers: device
    operations only (module docstring). Returns ``None`` without edges, else a dict of Dr.Jit
    arrays: ``a``, ``b`` (Vector3f, edge endpoints), ``normal`` (Vector3f, detached),
    ``radiance`` (Vector3f), ``last`` (Bool), ``center``, ``center_lo`` (Vector3f, each edge's
    group reference point as two float32 parts: a corner and the offset of the group's area
    centroid from it, detached), ``oa``, ``ob`` (Vector3f, the endpoints as offsets from it;
    ``oa_detached``, a copy without derivatives for the culling test), ``radius``, ``fan``
    (Float, the group's radius and fan ratio), ``count`` (opaque UInt32), ``E`` (the edge count
    as a Python int) and ``last_host`` (the ``last`` flags as a numpy array, for host-side
    buffers built in the same group order), ``group_radiance`` (Vector3f, one per group, in the
    same order), ``next`` (UInt32, per edge: the index of the first edge of the next group, i.e.
    one past its group's last edge: the culling loop's jump table), ``cull``
    (:data:`CULL_LIGHTS` when the buffer was made), ``spec_cull`` (:data:`CULL_SPECULAR` then),
    ``lights`` (the shapes) and, per edge, ``ia``, ``ib``, ``lid`` (the endpoints' vertex indices and
    the light: where the reverse-mode adjoint puts the endpoints' gradients), ``ref`` (its group's
    reference triangle's corners, detached), ``uv`` and ``sign`` (the plan's: the centre and normal
    formed from them).
    """
    d, lights = plan.device, plan.lights
    if d is None:
        return None
    verts = [dr.unravel(mi.Vector3f, s.vertex_positions_buffer()) for s in lights]
    at = lambda idx: _per_light(lights, d["lid"], lambda j, s, m: dr.gather(mi.Vector3f, verts[j], idx, m),
                                mi.Vector3f)
    a, b = at(d["ia"]), at(d["ib"])
    rad = _per_light(lights, d["lid"], lambda j, s, m: mi.Vector3f(_front_radiance(s.emitter())),
                     mi.Vector3f)
    # each group's radiance, evaluated apart from the per-edge copy above (for the shadow term;
    # sharing the per-edge array lost part of the shadow term's reverse-mode gradient, Dr.Jit 1.5)
    group_rad = _per_light(lights, d["glight"],
                           lambda j, s, m: mi.Vector3f(_front_radiance(s.emitter())), mi.Vector3f)
    with dr.suspend_grad():
        # the reference point c as two float32 parts: a corner (center) and the offset of the
        # area centroid from it (center_lo), both small roundings, so that p = c - x keeps float32
        # precision relative to |p| and the offsets a - c relative to the light's size, not its
        # position (docs/design.md §10); the normal from the same reference triangle
        p0, p1, p2 = at(d["r0"]), at(d["r1"]), at(d["r2"])
        e1, e2 = p1 - p0, p2 - p0
        center = mi.Vector3f(p0)
        center_lo = d["uv"].x * e1 + d["uv"].y * e2
        normal = d["sign"] * dr.normalize(dr.cross(e1, e2))
    oa = (a - center) - center_lo
    ob = (b - center) - center_lo
    oa_det = dr.detach(oa)
    dr.eval(oa_det)
    radius = _group_radius(oa_det, d["gstart"], d["next"]) * (1 + 1e-6)
    edges = dict(a=a, b=b, center=center, center_lo=center_lo, oa=oa, ob=ob, radius=radius,
                 edge_pack=None, group_pack=None,
                 fan=d["fan"], oa_detached=oa_det, normal=normal, radiance=rad, last=d["last"],
                 count=dr.opaque(mi.UInt32, plan.E), E=plan.E, last_host=plan.last_host,
                 group_radiance=group_rad, next=d["next"], cull=bool(CULL_LIGHTS),
                 lights=lights, ia=d["ia"], ib=d["ib"], lid=d["lid"],
                 ref=(p0, p1, p2), uv=d["uv"], sign=d["sign"],
                 spec_cull=bool(CULL_SPECULAR))
    edges["edge_pack"], edges["group_pack"] = _packs(edges)
    dr.eval(a, b, oa, ob, rad, normal, center, center_lo, radius, group_rad, edges["edge_pack"],
            edges["group_pack"])
    return edges


def gather_edges(lights):
    """The edge buffer of ``lights`` (a list of validated light shapes): :func:`gather` of a new
    :class:`LightPlan` (what the tests and benchmarks call; the integrator keeps its plan)."""
    return gather(LightPlan(lights))
