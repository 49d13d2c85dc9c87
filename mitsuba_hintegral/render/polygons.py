"""Light polygons from Mitsuba meshes (host side, numpy): boundary loops of coplanar face groups.

The analytic sum runs over the edges of each light polygon; edges shared by two coplanar faces
cancel exactly, so adjacent coplanar faces are merged and only the boundary loops are kept (a
rectangle is 4 edges, not 6; an L-shaped or star-shaped planar mesh is one loop). Faces that are
not coplanar with a neighbour are polygons of their own. Loops are oriented counter-clockwise
about the group's front normal (the faces' winding, i.e. the side Mitsuba's area lights emit to);
holes come out clockwise, so a group's loops sum to the region with holes removed.

Also which of a mesh's own faces make up each group (:func:`group_triangle_faces`: the shadow
term samples a light by its triangles). Used by :mod:`.edge_topology` (the edge buffer).
"""
import hashlib
from collections import OrderedDict

import numpy as np


def mesh_arrays(mesh):
    """(positions V x 3, faces F x 3, vertex normals V x 3 or None) of a Mitsuba mesh, in world
    space, as numpy arrays."""
    P = np.asarray(mesh.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(mesh.faces_buffer(), dtype=np.int64).reshape(-1, 3)
    Nv = None
    if mesh.has_vertex_normals():
        Nv = np.asarray(mesh.vertex_normals_buffer(), dtype=np.float64).reshape(-1, 3)
    return P, F, Nv


def _face_planes(P, F):
    e1 = P[F[:, 1]] - P[F[:, 0]]
    e2 = P[F[:, 2]] - P[F[:, 0]]
    c = np.cross(e1, e2)
    area2 = np.linalg.norm(c, axis=1)
    n = c / np.where(area2 > 0, area2, 1)[:, None]
    return n, area2


def boundary_polygons(P, F, vertex_normals=None, angle_tol=1e-5, dist_tol=1e-6, drop_collinear=True):
    """Merge coplanar adjacent faces and return their boundary loops.

    ``drop_collinear=False`` keeps corners where the boundary goes straight on (needed when the
    vertices are differentiated: moving such a vertex bends the boundary there).

    Returns a list of groups ``(normal, loops)``: ``normal`` the unit front normal (3,), ``loops``
    a list of (K, 3) arrays of corner positions. Zero-area faces are dropped.

    The front is the side of the faces' winding, unless ``vertex_normals`` are given: Mitsuba's
    area lights emit towards the (interpolated) shading normal, which a mirroring ``to_world``
    (negative scale) puts on the other side of the winding; a group whose vertex normals point
    the other way is turned around.
    """
    P = np.asarray(P, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n, area2 = _face_planes(P, F)
    scale = max(float(np.ptp(P, axis=0).max()) if len(P) else 1.0, 1e-30)
    keep = area2 > 1e-12 * scale * scale
    F, n = F[keep], n[keep]
    nf = len(F)
    # Union-find over faces that share an edge and lie in the same plane with the same normal.
    parent = np.arange(nf)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    edge_face = {}
    for f in range(nf):
        for j in range(3):
            a, b = int(F[f, j]), int(F[f, (j + 1) % 3])
            edge_face.setdefault((min(a, b), max(a, b)), []).append(f)
    for faces in edge_face.values():
        for i in range(len(faces)):
            for j in range(i + 1, len(faces)):
                f, g = faces[i], faces[j]
                if np.dot(n[f], n[g]) > 1 - angle_tol and \
                        abs(np.dot(n[f], P[F[g, 0]] - P[F[f, 0]])) <= dist_tol * scale:
                    parent[find(f)] = find(g)
    groups = {}
    for f in range(nf):
        groups.setdefault(find(f), []).append(f)

    out = []
    for faces in groups.values():
        normal = n[faces].sum(axis=0)
        normal /= np.linalg.norm(normal)
        directed = {}
        for f in faces:
            for j in range(3):
                a, b = int(F[f, j]), int(F[f, (j + 1) % 3])
                directed[(a, b)] = directed.get((a, b), 0) + 1
        boundary = [e for e in directed if (e[1], e[0]) not in directed]
        nxt = {}
        for a, b in boundary:
            nxt.setdefault(a, []).append(b)
        loops = []
        used = set()
        for start_edge in boundary:
            if start_edge in used:
                continue
            loop = [start_edge[0]]
            a, b = start_edge
            used.add(start_edge)
            while b != loop[0]:
                loop.append(b)
                cands = [c for c in nxt.get(b, []) if (b, c) not in used]
                if not cands:
                    break
                a, b = b, cands[0]
                used.add((a, b))
            loop = _drop_collinear(P[np.array(loop)]) if drop_collinear else P[np.array(loop)]
            if len(loop) >= 3:
                loops.append(loop)
        if vertex_normals is not None:
            vn = np.asarray(vertex_normals, dtype=np.float64)[F[faces].ravel()]
            if np.sum(vn @ normal) < 0:
                normal = -normal
                loops = [V[::-1] for V in loops]
        if loops:
            out.append((normal, loops))
    return out


_cache = OrderedDict()
_CACHE_SIZE = 32


def boundary_polygons_cached(P, F, vertex_normals=None, drop_collinear=True):
    """:func:`boundary_polygons`, remembered by the bytes of ``P`` and ``F`` (the integrator calls
    this at every render; re-rendering with changed parameters but the same geometry, as in an
    optimisation loop, then costs one hash per light)."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    Nv = None if vertex_normals is None else np.ascontiguousarray(vertex_normals, dtype=np.float64)
    key = hashlib.blake2b(P.tobytes() + b"|" + F.tobytes() + b"|" + bytes([drop_collinear])
                          + (b"" if Nv is None else Nv.tobytes()), digest_size=16).digest()
    if key in _cache:
        _cache.move_to_end(key)
        return _cache[key]
    groups = boundary_polygons(P, F, Nv, drop_collinear=drop_collinear)
    _cache[key] = groups
    if len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return groups


def _drop_collinear(V, tol=1e-9):
    """Remove corners where the boundary goes straight on (they add edges that cancel nothing)."""
    keep = []
    K = len(V)
    for i in range(K):
        a, b, c = V[i - 1], V[i], V[(i + 1) % K]
        cr = np.linalg.norm(np.cross(b - a, c - b))
        if cr > tol * np.linalg.norm(b - a) * np.linalg.norm(c - b):
            keep.append(i)
    return V[keep]


def edge_buffer(groups):
    """Flatten groups into per-edge arrays for the integrator's symbolic loop.

    ``groups``: list of ``(normal, loops, rgb)``. Returns a dict of numpy float64/bool arrays:
    ``a``, ``b`` (E x 3) edge endpoints, ``normal`` (E x 3) the group's front normal, ``radiance``
    (E x 3), ``last`` (E,) true on the last edge of each group; and, per group (repeated on each
    of its edges), its reference point c, the area centroid, as two float32 parts ``center``
    (c rounded to float32) and ``center_lo`` (c - center, rounded to float32), so that the
    integrator forms p = c - x as (center - x) + center_lo, within float32 rounding of p even
    where |x| is large; the edge's endpoints as offsets from c ``oa``, ``ob`` (E x 3, computed
    in float64: small, so storing them in float32 rounds them relative to the light's size, not
    its position); its radius ``radius`` (E,, max |offset|) and ``fan`` (E,,
    sum |area| / |sum area| of the triangles (centre, edge): 1 for a convex light), see
    :mod:`mitsuba_hintegral.render.small_light` (docs/design.md §10).
    """
    a, b, nrm, rad, last, cen, cen_lo, oa, ob, radius, fan = ([] for _ in range(11))
    for normal, loops, rgb in groups:
        start = len(a)
        c, r, fr = reference_point(normal, loops)
        c32 = c.astype(np.float32).astype(np.float64)
        for V in loops:
            for i in range(len(V)):
                a.append(V[i])
                b.append(V[(i + 1) % len(V)])
                nrm.append(normal)
                rad.append(rgb)
                last.append(False)
                cen.append(c32)
                cen_lo.append(c - c32)
                oa.append(V[i] - c)
                ob.append(V[(i + 1) % len(V)] - c)
                radius.append(r)
                fan.append(fr)
        if len(a) > start:
            last[-1] = True
    f = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, 3)
    return {"a": f(a), "b": f(b), "normal": f(nrm), "radiance": f(rad),
            "last": np.asarray(last, dtype=bool), "center": f(cen), "center_lo": f(cen_lo), "oa": f(oa), "ob": f(ob),
            "radius": np.asarray(radius, dtype=np.float64), "fan": np.asarray(fan, dtype=np.float64)}


def reference_point(normal, loops):
    """(centre, radius, fan ratio) of a light group: its area centroid (float64), the largest distance of a corner from it (rounded up), and sum |A_T| / |sum A_T| over the
    triangles (centre, v_i, v_i+1) of all loops (A_T signed about ``normal``)."""
    normal = np.asarray(normal, dtype=np.float64)
    V0 = np.concatenate([np.asarray(V, dtype=np.float64) for V in loops])
    area, moment = 0.0, np.zeros(3)
    for V in loops:
        V = np.asarray(V, dtype=np.float64)
        for i in range(1, len(V) - 1):
            t = 0.5 * np.dot(np.cross(V[i] - V[0], V[i + 1] - V[0]), normal)
            area += t
            moment += t * (V[0] + V[i] + V[i + 1]) / 3
    c = moment / area if abs(area) > 0 else V0.mean(axis=0)
    signed, absolute = 0.0, 0.0
    for V in loops:
        O = np.asarray(V, dtype=np.float64) - c
        t = 0.5 * np.cross(O, np.roll(O, -1, axis=0)) @ normal
        signed += t.sum()
        absolute += np.abs(t).sum()
    r = float(np.max(np.linalg.norm(V0 - c, axis=1))) * (1 + 1e-6)
    fan = absolute / abs(signed) if abs(signed) > 0 else float("inf")
    return c, r, fan


def _inside_loops(pt, normal, loops):
    """Even-odd test of a point of the group's plane against its boundary loops."""
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    px, py = pt @ u, pt @ v
    inside = False
    for V in loops:
        x, y = V @ u, V @ v
        x2, y2 = np.roll(x, -1), np.roll(y, -1)
        for x0, y0, x1, y1 in zip(x, y, x2, y2):
            if (y0 > py) != (y1 > py):
                xc = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
                if xc > px:
                    inside = not inside
    return inside


def group_triangle_faces(P, F, groups, dist_tol=1e-6):
    """For each group ``(normal, loops)`` of :func:`polygons.boundary_polygons` (P, F), the indices
    of the mesh's own faces that make it up (a face belongs to the group whose plane it lies in
    and whose loops contain its centroid)."""
    P = np.asarray(P, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    tri = P[F]                                   # (F, 3, 3)
    c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(c, axis=1)
    scale = max(float(np.ptp(P, axis=0).max()) if len(P) else 1.0, 1e-30)
    nf = c / np.where(area2 > 0, area2, 1)[:, None]
    used = np.zeros(len(F), dtype=bool)
    used[area2 <= 1e-12 * scale * scale] = True
    cen = tri.mean(axis=1)
    out = []
    for normal, loops in groups:
        off = float(normal @ loops[0][0])
        cand = (~used) & (np.abs(nf @ normal) > 1 - 1e-4) & (np.abs(cen @ normal - off) <= dist_tol * scale)
        mine = [f for f in np.nonzero(cand)[0] if _inside_loops(cen[f], normal, loops)]
        used[mine] = True
        out.append(np.asarray(mine, dtype=np.int64))
    return out


def group_triangles(P, F, groups, dist_tol=1e-6):
    """For each group of :func:`group_triangle_faces`, the (T, 3, 3) array of its triangles."""
    P, F = np.asarray(P, dtype=np.float64), np.asarray(F, dtype=np.int64)
    return [P[F[f]] for f in group_triangle_faces(P, F, groups, dist_tol)]
