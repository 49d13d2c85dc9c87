"""The occluders of ``shadows="exact"``, host side (numpy): every triangle mesh of the scene as
edge records with their faces' planes, whether each mesh is closed, a bounding-volume tree over
the edges, and which lights an occluder touches (docs/design.md §8.6).

* **Welding.** A mesh's vertices are merged by position before its edges are paired (Mitsuba
  3.9.1's ``cube`` has a copy of each corner per face: by index it would look open, and counting
  both of its sides would double every shadow). Faces of zero area after welding are dropped.
* **Closed or open.** A mesh is *closed* when every welded edge has exactly two faces that run
  along it in opposite directions (watertight and consistently oriented); then only the faces
  that face the shading point count in D (the entries). Otherwise it is *open* and every face
  counts. Non-manifold edges (three or more faces) make a mesh open; they are paired into
  records of at most two faces, which is exact since every term is additive over faces.
* **Edge records.** Per undirected edge: its ends a, b and up to two faces with their
  orientation o = +1 where the face runs a -> b, -1 where b -> a (0: no face). Its multiplicity
  seen from a point p is m = sum_f o_f [s_f > 0] (closed) or sum_f o_f s_f (open), s_f the side
  of face f's plane p is on: the counted faces' edges, each oriented so that its face winds like
  the light seen from p, with shared edges cancelled (docs/design.md §8.6).
* **Tree.** Edges are split at the median of their midpoints along the longest axis down to
  :data:`LEAF` edges; each node stores a bounding sphere, the cone of its edges' face normals,
  whether all its records are consistent pairs (then a node whose faces all face p, or all face
  away, has m = 0 on every edge), its faces' common plane where they are coplanar, and the
  index past its subtree (a stackless traversal, :mod:`.exact_shadows`).
* **Touching the light.** A face that reaches a light's plane from the shading side inside the
  light's outline (it touches or pierces the light) would need its cut by that plane as edges:
  that light is marked, and ``exact`` falls back to Monte Carlo for it (the residual estimator).

Uses :mod:`.polygons` (mesh arrays), :mod:`.edge_topology` (registry ids, ``NO_GROUP``) and
:mod:`.jit`.
"""
import hashlib

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import SceneError
from . import polygons
from .edge_topology import NO_GROUP, _registry_id
from .jit import _owned

#: Edges per leaf of the tree.
LEAF = 16

#: No face (an edge record's missing second face).
NO_FACE = 0xFFFFFFFF


#: Floats per packed edge record (:meth:`OccluderPlan._packed_records`).
REC_ROW = 20


def weld(P, F, rel=1e-7):
    """(positions, faces) with the vertices of ``P`` merged where they coincide to ``rel`` times
    the mesh's extent, faces of zero area (after merging) dropped; also the kept faces' indices
    into ``F``."""
    P = np.asarray(P, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return P[:0], F[:0], np.zeros(0, dtype=np.int64)
    scale = max(float(np.ptp(P, axis=0).max()), 1e-30)
    key = np.round((P - P.min(axis=0)) / (rel * scale)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    Pw, Fw = P[first], inv[F]
    c = np.cross(Pw[Fw[:, 1]] - Pw[Fw[:, 0]], Pw[Fw[:, 2]] - Pw[Fw[:, 0]])
    ok = ((Fw[:, 0] != Fw[:, 1]) & (Fw[:, 1] != Fw[:, 2]) & (Fw[:, 0] != Fw[:, 2])
          & (np.linalg.norm(c, axis=1) > 1e-14 * scale * scale))
    keep = np.flatnonzero(ok)
    return Pw, Fw[keep], keep


def edge_records(F):
    """The undirected edges of faces ``F`` (welded, k x 3) as records of at most two faces:
    (ia, ib, f1, o1, f2, o2) arrays (f: row of ``F``, NO_FACE for none; o: +1 where the face runs
    ia -> ib, -1 where ib -> ia, 0 for none), and whether the faces are closed (every edge has
    exactly two faces of opposite orientation)."""
    k = len(F)
    if k == 0:
        z = np.zeros(0, dtype=np.int64)
        return (z, z, z, z, z, z), False
    a = F.reshape(-1)
    b = np.roll(F, -1, axis=1).reshape(-1)
    face = np.repeat(np.arange(k), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    o = np.where(a == lo, 1, -1)
    order = np.lexsort((face, hi, lo))
    lo, hi, o, face = lo[order], hi[order], o[order], face[order]
    new = np.ones(len(lo), dtype=bool)
    new[1:] = (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])
    start = np.flatnonzero(new)
    count = np.diff(np.append(start, len(lo)))
    # closed: every edge twice, once each way
    pair_sum = np.add.reduceat(o, start)
    closed = bool(np.all(count == 2) and np.all(pair_sum == 0))
    rank = np.arange(len(lo)) - np.repeat(start, count)      # position within its edge
    first = rank % 2 == 0                                      # a record starts at even ranks
    idx = np.flatnonzero(first)
    has2 = np.zeros(len(idx), dtype=bool)
    nxt = idx + 1
    ok = nxt < len(lo)
    has2[ok] = ~new[nxt[ok]]
    f2 = np.full(len(idx), NO_FACE, dtype=np.int64)
    o2 = np.zeros(len(idx), dtype=np.int64)
    f2[has2] = face[idx[has2] + 1]
    o2[has2] = o[idx[has2] + 1]
    return (lo[idx], hi[idx], face[idx], o[idx], f2, o2), closed


def vertex_copies(Fk, Fw, ia, ib, f1, f2):
    """Per record (ends ``ia``, ``ib`` of welded faces ``Fw``; faces ``f1``, ``f2`` rows of
    ``Fw``, NO_FACE for none): the indices (a1, b1, a2, b2), k x 4, of the vertices that face 1
    and face 2 take the ends from in the unwelded faces ``Fk`` (the kept rows of the mesh's own
    faces, so indices into its vertex buffer): a copy of a corner per face, as Mitsuba's
    ``cube`` has, gets the derivative of its own face's share (exact_shadow_grad). A missing
    face 2 repeats face 1's (its share is 0)."""
    def ends(f, w):
        fs = np.where(f == NO_FACE, f1, f)
        j = np.argmax(Fw[fs] == w[:, None], axis=1)
        return Fk[fs, j]
    if len(ia) == 0:
        return np.zeros((0, 4), dtype=np.int64)
    return np.stack([ends(f1, ia), ends(f1, ib), ends(f2, ia), ends(f2, ib)], axis=1)


def _normal_cone(normals):
    """(axis, cos of the half angle) of a cone holding the unit vectors ``normals``; half angle
    pi (cos -1) where their mean is too short to bound them usefully."""
    m = normals.mean(axis=0)
    nm = np.linalg.norm(m)
    if nm < 1e-6:
        return np.array([0.0, 0.0, 1.0]), -1.0
    axis = m / nm
    c = float(np.clip((normals @ axis).min(), -1, 1))
    return axis, c


def build_tree(A, B, face_n, face_d, rec_faces, consistent, leaf=LEAF, face_p=None, mesh=None):
    """A bounding-volume tree over edges with ends ``A``, ``B`` (m x 3), in depth-first order.
    With ``mesh`` (per record, its mesh's index) the top of the tree separates the meshes (a
    node holds edges of one mesh or whole meshes: a large floor's edges never share a node with a
    small ball's, whose bounding sphere would become the floor's).

    ``face_n``, ``face_d``: every face's unit normal and plane offset (n_f . p for its points p);
    ``rec_faces``: per record
    its faces (m x 2, NO_FACE for none); ``consistent``: per record, whether it is a pair of
    opposite orientation. Returns (order of the records, node arrays dict): ``center``,
    ``radius``, ``axis``, ``cos_cone``, ``e_min``, ``e_max`` (the range of n_f . (c - p_f) over
    its faces: their sides s_f(x) = n_f . (x - c) + that), ``skip_ok`` (all records consistent), ``flat`` with
    ``plane_n``, ``plane_d`` (all its faces in one plane), ``escape`` (the node after its
    subtree), ``start``, ``count`` (its records in the new order; count 0 for inner nodes)."""
    mid = 0.5 * (A + B)
    nodes = []
    order = []

    def node(ids):
        pts = np.concatenate([A[ids], B[ids]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c = 0.5 * (lo + hi)
        r = float(np.sqrt(((pts - c) ** 2).sum(axis=1).max())) * (1 + 1e-5) + 1e-7
        fs = rec_faces[ids].reshape(-1)
        fs = np.unique(fs[fs != NO_FACE])
        ns = face_n[fs]
        axis, cc = _normal_cone(ns)
        flat = bool(cc > 1 - 1e-9 and np.ptp(face_d[fs]) <= 1e-7 * max(1.0, float(np.abs(face_d[fs]).max())))
        # the faces' plane offsets from the centre, n_f . (c - p_f): s_f(x) = n_f . (x - c) + that
        e = (face_n[fs] @ c - face_d[fs]) if len(fs) else np.zeros(1)
        me = len(nodes)
        nodes.append(dict(center=c, radius=r, axis=axis, cos_cone=cc,
                          e_min=float(e.min()) - 1e-6 * r, e_max=float(e.max()) + 1e-6 * r,
                          skip_ok=bool(consistent[ids].all()), flat=flat,
                          plane_n=axis if flat else np.zeros(3), plane_d=float(face_d[fs].mean()) if flat else 0.0,
                          start=0, count=0, escape=0))
        meshes = np.unique(mesh[ids]) if mesh is not None else ()
        if len(meshes) > 1:
            # whole meshes to each side, the cut nearest half the records
            srt = ids[np.argsort(mesh[ids], kind="stable")]
            cuts = np.flatnonzero(np.diff(mesh[srt])) + 1
            h = int(cuts[np.argmin(np.abs(cuts - len(srt) / 2))])
            node(srt[:h])
            node(srt[h:])
        elif len(ids) <= leaf:
            nodes[me]["start"], nodes[me]["count"] = len(order), len(ids)
            order.extend(ids.tolist())
        else:
            ext = np.ptp(mid[ids], axis=0)
            ax = int(np.argmax(ext))
            srt = ids[np.argsort(mid[ids, ax], kind="stable")]
            h = len(srt) // 2
            node(srt[:h])
            node(srt[h:])
        nodes[me]["escape"] = len(nodes)

    import sys
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 10000))
    try:
        node(np.arange(len(A)))
    finally:
        sys.setrecursionlimit(old)
    arr = {k: np.array([n[k] for n in nodes]) for k in nodes[0]}
    return np.asarray(order, dtype=np.int64), arr


def _node_ranges(nodes):
    """(lo, hi) per node of :func:`build_tree`'s arrays: the records of its subtree, a
    contiguous range (depth-first order, leaves' records appended in order)."""
    count, start, escape = (np.asarray(nodes[k], dtype=np.int64) for k in ("count", "start", "escape"))
    leaves = np.flatnonzero(count > 0)
    i = np.arange(len(count))
    first = np.searchsorted(leaves, i)                   # the first leaf at or after node i
    last = np.searchsorted(leaves, escape) - 1           # the last leaf before its escape
    lo = start[leaves[np.minimum(first, len(leaves) - 1)]]
    hi = start[leaves[last]] + count[leaves[last]]
    return lo, np.maximum(hi, lo)


def _point_in_loops(q, loops2):
    """Whether the 2-D point ``q`` lies inside the region of the 2-D ``loops2`` (crossing
    number; holes wind the other way)."""
    w = 0
    for L in loops2:
        a, b = L, np.roll(L, -1, axis=0)
        up = (a[:, 1] <= q[1]) & (b[:, 1] > q[1])
        dn = (a[:, 1] > q[1]) & (b[:, 1] <= q[1])
        t = (q[1] - a[:, 1]) / np.where(b[:, 1] != a[:, 1], b[:, 1] - a[:, 1], 1)
        x = a[:, 0] + t * (b[:, 0] - a[:, 0])
        w += int(np.sum(up & (x > q[0]))) - int(np.sum(dn & (x > q[0])))
    return w != 0


def _segments_cross(p, q, loops2):
    """Whether the 2-D segment p -> q crosses an edge of ``loops2``."""
    for L in loops2:
        a, b = L, np.roll(L, -1, axis=0)
        d1 = np.cross(q - p, a - p)
        d2 = np.cross(q - p, b - p)
        d3 = np.cross(b - a, p - a)
        d4 = np.cross(b - a, q - a)
        if np.any((d1 * d2 <= 0) & (d3 * d4 <= 0)):
            return True
    return False


def touches_light(normal, loops, tris, rel=1e-6):
    """Whether any triangle of ``tris`` (k x 3 x 3) reaches the plane of a light group (its front
    ``normal``, boundary ``loops``) from the front inside the light's outline: touches or pierces
    it (module docstring)."""
    if len(tris) == 0:
        return False
    o = loops[0][0]
    scale = max(float(np.ptp(np.concatenate(loops), axis=0).max()), 1e-30)
    d = (tris - o) @ normal                                  # k x 3 signed distances
    eps = rel * max(scale, float(np.abs(tris - o).max()))
    near = (d.max(axis=1) > eps) & (d.min(axis=1) <= eps)    # reaches the plane from the front
    coplanar = np.abs(d).max(axis=1) <= eps
    cand = np.flatnonzero(near | coplanar)
    if len(cand) == 0:
        return False
    t1 = loops[0][1] - o
    t1 = t1 - (t1 @ normal) * normal
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    to2 = lambda X: np.stack([(X - o) @ t1, (X - o) @ t2], axis=-1)
    loops2 = [to2(L) for L in loops]
    lo = np.concatenate(loops2).min(axis=0) - eps
    hi = np.concatenate(loops2).max(axis=0) + eps
    for k in cand:
        T, dk = tris[k], d[k]
        # the triangle's part on the plane (up to eps): its vertices there and its edges' cuts
        pts = [T[i] for i in range(3) if abs(dk[i]) <= eps]
        for i in range(3):
            j = (i + 1) % 3
            if (dk[i] - eps) * (dk[j] - eps) < 0:
                t = (dk[i] - eps) / (dk[i] - dk[j])
                pts.append(T[i] + t * (T[j] - T[i]))
        if coplanar[k]:
            pts = list(T)
        if not pts:
            continue
        P2 = to2(np.array(pts))
        if np.any(P2.max(axis=0) < lo) or np.any(P2.min(axis=0) > hi):
            continue
        if any(_point_in_loops(q, loops2) for q in P2):
            return True
        for i in range(len(P2)):
            for j in range(i + 1, len(P2)):
                if _segments_cross(P2[i], P2[j], loops2):
                    return True
        if coplanar[k]:
            # a light corner inside the coplanar triangle
            c = np.concatenate(loops2)[0]
            a, b, cc = P2
            s = [np.cross(b - a, c - a), np.cross(cc - b, c - b), np.cross(a - cc, c - cc)]
            if all(x >= 0 for x in s) or all(x <= 0 for x in s):
                return True
    return False


def mesh_key(shape):
    """A digest of a mesh's vertex positions and faces (host read)."""
    P, F, _ = polygons.mesh_arrays(shape)
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(P).tobytes())
    h.update(np.ascontiguousarray(F).tobytes())
    return h.digest()


def _matrix(shape):
    return np.array(mi.traverse(shape)["to_world"].matrix, dtype=np.float64).reshape(4, 4)


def proxy_of(shape):
    """A row of 20 floats describing a shape that ``exact`` counts through a polygon (its
    :class:`.exact_shadows.Proxy`), or None: a ``sphere`` whose transform scales uniformly
    ((c, r), kind 0: the polygon is made per lane from its silhouette) or a ``disk`` under any
    non-degenerate affine transform ((c, r = its bounding radius), kind 1, its axes e1, e2 and
    their dual basis f1, f2 in its plane: the polygon is fixed). Rows: (c, r), (e1, kind), (e2,
    0), (f1, 0), (f2, 0)."""
    if shape.is_mesh():
        return None
    kind = shape.shape_type()
    if kind == int(mi.ShapeType.Sphere):
        M = _matrix(shape)
        L = M[:3, :3]
        G = L.T @ L
        r2 = float(np.trace(G) / 3)
        if r2 <= 0 or np.abs(G - r2 * np.eye(3)).max() > 1e-6 * r2:
            return None
        return np.concatenate([M[:3, 3], [np.sqrt(r2)], np.zeros(16)])
    if kind == int(mi.ShapeType.Disk):
        M = _matrix(shape)
        e1, e2 = M[:3, 0], M[:3, 1]
        G = np.array([[e1 @ e1, e1 @ e2], [e2 @ e1, e2 @ e2]])
        if np.linalg.det(G) <= 1e-12 * np.trace(G) ** 2:
            return None
        f = np.linalg.solve(G, np.stack([e1, e2]))
        r = float(np.sqrt(max(e1 @ e1, e2 @ e2)) * (1 + 1e-6))
        return np.concatenate([M[:3, 3], [r], e1, [1.0], e2, [0.0], f[0], [0.0], f[1], [0.0]])
    return None


def scene_key(scene):
    """What an :class:`OccluderPlan` is made from: every shape's identity and, for meshes, its
    geometry, for spheres and disks their proxy rows."""
    def key(s):
        if s.is_mesh():
            return mesh_key(s)
        row = proxy_of(s)
        return s.class_name() if row is None else tuple(row.tolist())
    return tuple((id(s), key(s)) for s in scene.shapes())


class OccluderPlan:
    """The occluders of ``scene`` for the light plan ``lights`` (an
    :class:`.edge_topology.LightPlan` made with triangles): module docstring.

    Host attributes: ``meshes`` (per mesh: shape, closed, faces, records, first_vertex, vertices
    and whether it is a light), ``n_vertices`` (theirs together), ``proxies`` (the rows
    of :func:`proxy_of` of every uniformly scaled ``sphere`` and every ``disk``: counted through
    an inscribed polygon, :mod:`.exact_shadows`), ``uncounted`` (the other shapes that are no
    mesh: they occlude, but only Monte Carlo sees them), ``touching`` (per
    light group: whether an occluder touches or pierces it), ``nodes``, ``records``. ``device``:
    Dr.Jit arrays, per record ``a``, ``b``, ``f1``, ``f2``, ``o1``, ``o2``, ``closed``; per face
    ``fp`` (a point), ``fn`` (unit normal), ``fgroup`` (its light group or NO_GROUP), ``fclosed``;
    per node ``center``, ``radius``, ``axis``, ``cos_cone``, ``skip``, ``flat``, ``plane_n``,
    ``plane_d``, ``escape``, ``start``, ``count``; ``face_offset`` by shape registry id (the
    start of its faces, NO_GROUP for shapes that are no counted mesh); per light group
    ``exact_ok`` (1: not touched); ``rec`` and ``node``, the records and nodes as packed rows;
    ``proxy``, the proxies' rows (one zero row for none); ``vi``, per record 4 vertex indices
    (:func:`vertex_copies`, into the meshes' vertex buffers laid end to end: each mesh's
    ``first_vertex`` in ``meshes``); and ``n_nodes``."""

    def __init__(self, scene, light_plan, key=None):
        self.key = key
        lights = list(light_plan.lights)
        light_of = {id(s): j for j, s in enumerate(lights)}
        face_groups = light_plan.face_group_host
        fp, fn, fd, fgroup, fclosed, fverts, fkept = [], [], [], [], [], [], []
        recs = []                       # (a, b, f1, o1, f2, o2, closed, consistent, mesh)
        ids, offsets = [], []
        self.meshes, self.uncounted, self.proxies = [], [], []
        nface = nvert = 0
        for shape in scene.shapes():
            if not shape.is_mesh():
                row = proxy_of(shape)
                (self.uncounted if row is None else self.proxies).append(shape if row is None else row)
                continue
            P, F, _ = polygons.mesh_arrays(shape)
            Pw, Fw, keep = weld(P, F)
            (ia, ib, f1, o1, f2, o2), closed = edge_records(Fw)
            # faces in the shape's own order (a ray hit's prim_index), dropped ones with n = 0
            nrm = np.zeros((len(F), 3))
            c = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
            ln = np.linalg.norm(c, axis=1)
            nrm[keep] = c[keep] / ln[keep, None]
            j = light_of.get(id(shape))
            grp = (np.asarray(face_groups[j], dtype=np.int64) if j is not None
                   else np.full(len(F), NO_GROUP, dtype=np.int64))
            fp.append(P[F[:, 0]])
            fn.append(nrm)
            fd.append(np.einsum("ij,ij->i", nrm, P[F[:, 0]]))
            fgroup.append(grp)
            fclosed.append(np.full(len(F), closed))
            fverts.append(F + nvert)
            kept = np.zeros(len(F), dtype=bool)
            kept[keep] = True
            fkept.append(kept)
            g1 = nface + keep[f1] if len(f1) else f1
            g2 = np.where(f2 == NO_FACE, NO_FACE, nface + keep[np.where(f2 == NO_FACE, 0, f2)]) if len(f2) else f2
            cons = (f2 != NO_FACE) & (o1 + o2 == 0)
            vi = vertex_copies(F[keep], Fw, ia, ib, f1, f2) + nvert
            recs.append((Pw[ia], Pw[ib], g1, o1, g2, o2, np.full(len(ia), closed), cons,
                         np.full(len(ia), len(recs)), vi))
            ids.append(_registry_id(shape))
            offsets.append(nface)
            nface += len(F)
            self.meshes.append(dict(shape=shape, closed=closed, faces=len(Fw), records=len(ia),
                                    first_vertex=nvert, vertices=len(P), light=j is not None))
            nvert += len(P)
        self.records = sum(len(r[0]) for r in recs)
        self.n_vertices = nvert
        self.touching = []
        self.device = None
        if self.records == 0:
            return
        A, B, F1, O1, F2, O2, CL, CO, MI, VI = (np.concatenate([r[k] for r in recs]) for k in range(10))
        FP, FN, FD = np.concatenate(fp), np.concatenate(fn), np.concatenate(fd)
        FG, FC = np.concatenate(fgroup), np.concatenate(fclosed)
        order, nodes = build_tree(A, B, FN, FD, np.stack([F1, F2], 1), CO, mesh=MI)
        A, B, F1, O1, F2, O2, CL, VI = (x[order] for x in (A, B, F1, O1, F2, O2, CL, VI))
        # which light groups an occluder touches (every face, the group's own excepted)
        tris = self._triangles(scene)
        for g, (normal, loops) in enumerate(light_plan.group_outlines):
            mine = FG == g
            self.touching.append(touches_light(normal, loops, tris[~mine]) if len(tris) else False)
        U = lambda x: _owned(mi.UInt32, np.asarray(x, dtype=np.uint32))
        Fl = lambda x: _owned(mi.Float, np.asarray(x, dtype=np.float64))
        V = lambda X: mi.Vector3f(Fl(X[:, 0]), Fl(X[:, 1]), Fl(X[:, 2]))
        offset = np.full(max(max(_registry_id(s) for s in scene.shapes()) + 1, 2), NO_GROUP, dtype=np.int64)
        offset[ids] = offsets
        d = dict(a=V(A), b=V(B), f1=U(F1), f2=U(F2), o1=Fl(O1), o2=Fl(O2), closed=_owned(mi.Bool, CL),
                 rec=Fl(self._packed_records(A, B, F1, O1, F2, O2, CL, FN, FD, FG)),
                 node=Fl(self._packed_nodes(nodes)),
                 fp=V(FP), fn=V(FN), fgroup=U(FG), fclosed=_owned(mi.Bool, FC),
                 center=V(nodes["center"]), radius=Fl(nodes["radius"]), axis=V(nodes["axis"]),
                 cos_cone=Fl(nodes["cos_cone"]), skip=_owned(mi.Bool, nodes["skip_ok"]),
                 e_min=Fl(nodes["e_min"]), e_max=Fl(nodes["e_max"]),
                 flat=_owned(mi.Bool, nodes["flat"]), plane_n=V(nodes["plane_n"]),
                 plane_d=Fl(nodes["plane_d"]), escape=U(nodes["escape"]), start=U(nodes["start"]),
                 count=U(nodes["count"]), face_offset=U(offset),
                 exact_ok=Fl([0.0 if t else 1.0 for t in self.touching]),
                 vi=U(VI.ravel()),
                 proxy=Fl(np.array(self.proxies or [np.zeros(20)]).ravel()))
        d.update(self._light_indices(light_plan))
        rows = self._packed_records(A, B, F1, O1, F2, O2, CL, FN, FD, FG).reshape(-1, REC_ROW)
        FV = np.concatenate(fverts)
        lo, hi = _node_ranges(nodes)
        pn = np.repeat(np.arange(len(lo)), hi - lo)
        pr = np.arange(len(pn)) - np.repeat(np.cumsum(hi - lo) - (hi - lo), hi - lo) + np.repeat(lo, hi - lo)
        d["refit"] = dict(fv=U(FV.ravel()), fkept=_owned(mi.Bool, np.concatenate(fkept)),
                          ra=U(VI[:, 0]), rb=U(VI[:, 1]), rf1=U(F1), rf2=U(F2),
                          roc=Fl(rows[:, 8:12].ravel()), pn=U(pn), pr=U(pr),
                          ntopo=Fl(np.column_stack([nodes["skip_ok"], nodes["count"], nodes["start"],
                                                    nodes["escape"]]).astype(np.float64).ravel()),
                          n_pairs=len(pn))
        dr.eval(d)
        self.n_nodes = len(nodes["count"])
        self.n_faces = nface
        self.device = d

    def _light_indices(self, light_plan):
        """The lights' vertices in the flat vertex numbering of :attr:`meshes` (device rows for
        :mod:`.exact_shadow_grad`): ``lvi``, per light edge its ends (2 per edge); ``gref``, per
        light group its reference triangle (3 per group, :class:`.edge_topology.LightPlan`)."""
        first = {id(m["shape"]): m["first_vertex"] for m in self.meshes}
        h = light_plan.index_host
        base = np.array([first[id(s)] for s in light_plan.lights], dtype=np.int64)[h["lid"]]
        g0 = np.unique(h["gstart"])              # each group's first edge, in group order
        U = lambda x: _owned(mi.UInt32, np.asarray(x, dtype=np.uint32).ravel())
        return dict(lvi=U(np.column_stack([h["ia"] + base, h["ib"] + base])),
                    gref=U(h["ref"][g0] + base[g0, None]))

    @staticmethod
    def _packed_records(A, B, F1, O1, F2, O2, CL, FN, FD, FG):
        """The records as rows of 20 floats, read by 4-float packet gathers (:data:`REC_ROW`):
        face 1's plane (n, d = n . p), face 2's, (o1 c, o2 c, g1, g2) with c = 2 for a closed
        mesh's record and 1 for an open one's, g the face's light group (-1 for none), then the
        edge's ends a, b (zeros pad the row). A missing face has n = 0, d = 0 (it counts nowhere)."""
        def plane(F):
            has = F != NO_FACE
            k = np.where(has, F, 0)
            n = np.where(has[:, None], FN[k], 0.0)
            dd = np.where(has, FD[k], 0.0)
            g = np.where(has & (FG[k] != NO_GROUP), FG[k], -1).astype(np.float64)
            return n, dd, g
        n1, d1, g1 = plane(F1)
        n2, d2, g2 = plane(F2)
        c = np.where(CL, 2.0, 1.0)
        z = np.zeros(len(A))
        rows = np.column_stack([n1, d1, n2, d2, O1 * c, O2 * c, g1, g2, A, B, z, z])
        assert rows.shape[1] == REC_ROW
        return rows.ravel()

    @staticmethod
    def _packed_nodes(nodes):
        """The tree's nodes as rows of 20 floats, read by 4-float packet gathers: (center,
        radius), (normal-cone axis, its cosine), (flat plane n, d), (e_min, e_max, flags,
        record count), (first record, escape, 0, 0); flags = skip_ok + 2 flat. Indices are
        exact in a Float below 2^24 (checked)."""
        k = len(nodes["count"])
        top = max(int(np.max(nodes["start"] + nodes["count"])), int(np.max(nodes["escape"])), k)
        if top >= 1 << 24:
            raise SceneError(f"hintegral: shadows='exact' takes at most 2^24 occluder edges "
                             f"(this scene has {top})")
        flags = np.asarray(nodes["skip_ok"], np.float64) + 2.0 * np.asarray(nodes["flat"], np.float64)
        z = np.zeros(k)
        rows = np.column_stack([nodes["center"], nodes["radius"], nodes["axis"], nodes["cos_cone"],
                                nodes["plane_n"], nodes["plane_d"], nodes["e_min"], nodes["e_max"],
                                flags, nodes["count"], nodes["start"], nodes["escape"], z, z])
        assert rows.shape[1] == 20
        return rows.ravel()

    @staticmethod
    def _triangles(scene):
        out = []
        for shape in scene.shapes():
            if shape.is_mesh():
                P, F, _ = polygons.mesh_arrays(shape)
                out.append(P[F])
        return np.concatenate(out) if out else np.zeros((0, 3, 3))
