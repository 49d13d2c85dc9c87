"""References for ``shadows="exact"`` (tests only; numpy in Float64, shares no code with the
package): the covered integral I_cov = int_P g D by exact polygon clipping, the shadowed value
int_P g V by a midpoint rule over the light, and the renderer's value at chosen points.

* :func:`counted_triangles`: a mesh's triangles that count in D seen from p (closed: those facing
  p; open: all), each wound like the light seen from p, welded by position.
* :func:`covered_reference`: sum over the light's triangles L and the counted triangles T (cut by
  the light's plane) of the lobe integrals (:func:`helpers.bruteforce.lobe_reference`) of the
  polygon T clipped to the cone of L: exact up to the quadrature's 1e-12.
* :func:`visible_reference`: int_P g V with V from every triangle (Moller-Trumbore), a midpoint
  rule on an M x M grid of each light triangle (error ~ 1/M at shadow boundaries).
* :func:`renderer_values`: ``integrator.sample`` at points of a surface, seen along its normal.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from helpers.bruteforce import clip_halfspace, lobe_reference


def weld(P, F):
    """(positions, faces) merged by position (to 1e-9 of the extent)."""
    scale = max(float(np.ptp(P, axis=0).max()), 1e-30)
    key = np.round((P - P.min(0)) / (1e-9 * scale)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return P[first], inv.reshape(-1)[F]


def is_closed(F):
    """Every undirected edge in exactly two faces, once each way."""
    from collections import Counter
    directed = Counter()
    for f in F:
        for i in range(3):
            directed[(int(f[i]), int(f[(i + 1) % 3]))] += 1
    for (a, b), c in directed.items():
        if c != 1 or directed.get((b, a), 0) != 1:
            return False
    return True


def counted_triangles(P, F, closed, p, eps=1e-9):
    """(k, 3, 3) corners of the triangles counted in D from p, wound like the light seen from p
    (counter-clockwise seen from p)."""
    out = []
    for f in F:
        a, b, c = P[f]
        side = np.dot(np.cross(b - a, c - a), p - a)
        scale = np.linalg.norm(np.cross(b - a, c - a)) * (1 + np.linalg.norm(p - a))
        if abs(side) <= eps * scale or (closed and side < 0):
            continue
        out.append([a, b, c] if side > 0 else [a, c, b])
    return np.array(out).reshape(-1, 3, 3)


def _clip_affine(poly, n, off):
    """Part of the polygon with n.x >= off (Sutherland-Hodgman)."""
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        fa, fb = np.dot(n, a) - off, np.dot(n, b) - off
        if fa >= 0:
            out.append(a)
        if (fa >= 0) != (fb >= 0):
            out.append(a + (fa / (fa - fb)) * (b - a))
    return out


def _value(poly, N, R, n, kd, ks, rad):
    """rad [kd/pi int cos + ks (n+1)/(2 pi) int (R.w)^n [N.w >= 0]] over the polygon (relative
    to p), an RGB array."""
    if len(poly) < 3:
        return np.zeros(3)
    V = np.array(poly)
    d, _ = lobe_reference(V, N, 1)
    s = 0.0
    if np.any(ks > 0):
        s, _ = lobe_reference(V, R, n, N)
    return rad * (kd * d / math.pi + ks * s * (n + 1) / (2 * math.pi))


def covered_reference(p, N, R, n, kd, ks, rad, light_tris, counted, light_normal):
    """int_P g D (RGB) at p: every counted triangle cut by the light's plane (the part on p's
    side) and clipped to the cone of each light triangle, integrated exactly."""
    total = np.zeros(3)
    C = light_tris[0][0]
    for L in light_tris:
        Lr = [np.asarray(v, float) - p for v in L]
        planes = []
        ctr = sum(Lr) / 3
        for i in range(3):
            g = np.cross(Lr[i], Lr[(i + 1) % 3])
            planes.append(g if np.dot(g, ctr) > 0 else -g)
        nl = np.asarray(light_normal, float)
        h = np.dot(nl, p - C)
        nl_side = nl if h > 0 else -nl
        off = np.dot(nl_side, C - p)
        for T in counted:
            poly = _clip_affine([np.asarray(v, float) - p for v in T], nl_side, off)
            for g in planes:
                if len(poly) < 3:
                    break
                poly = clip_halfspace(poly, g)
            total += _value(poly, N, R, n, kd, ks, rad)
    return total


def unshadowed_reference(p, N, R, n, kd, ks, rad, light_tris):
    return sum(_value([np.asarray(v, float) - p for v in L], N, R, n, kd, ks, rad) for L in light_tris)


def _hits(o, dirs, tmax, tris):
    """Per direction: whether the segment o + t d, 0 < t < tmax, meets one of ``tris``."""
    hit = np.zeros(len(dirs), dtype=bool)
    for a, b, c in tris:
        e1, e2 = b - a, c - a
        pv = np.cross(dirs, e2)
        det = pv @ e1
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        tv = o - a
        u = (pv @ tv) * inv
        qv = np.cross(tv, e1)
        v = (dirs @ qv) * inv
        t = (qv @ e2) * inv
        hit |= ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < tmax * (1 - 1e-9))
    return hit


def _sphere_hits(o, dirs, spheres):
    """Per direction: whether the segment o + t d, 0 < t < 1, meets one of the (centre, radius)
    ``spheres``."""
    hit = np.zeros(len(dirs), dtype=bool)
    for c, r in spheres:
        oc = o - np.asarray(c, float)
        a = np.einsum("ij,ij->i", dirs, dirs)
        b = dirs @ oc
        disc = b * b - a * (oc @ oc - r * r)
        ok = disc > 0
        sq = np.sqrt(np.where(ok, disc, 0))
        t0, t1 = (-b - sq) / a, (-b + sq) / a
        hit |= ok & (t1 > 0) & (t0 < 1)
    return hit


def _disk_hits(o, dirs, disks):
    """Per direction: whether the segment o + t d, 0 < t < 1, meets one of the ``disks`` (4x4
    to-world matrices of the unit disk in z = 0: its local point (u, v, 0), u^2 + v^2 <= 1)."""
    hit = np.zeros(len(dirs), dtype=bool)
    for M in disks:
        Minv = np.linalg.inv(np.asarray(M, float))
        ol = Minv[:3, :3] @ o + Minv[:3, 3]
        dl = dirs @ Minv[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -ol[2] / dl[:, 2]
        q = ol[:2] + t[:, None] * dl[:, :2]
        hit |= np.isfinite(t) & (t > 0) & (t < 1) & (np.einsum("ij,ij->i", q, q) <= 1)
    return hit


def visible_reference(p, N, R, n, kd, ks, rad, light_tris, occluder_tris, M=400, spheres=(),
                      disks=()):
    """int_P g V (RGB) at p by an M x M midpoint rule on each light triangle; V from the
    triangles ``occluder_tris``, the (centre, radius) ``spheres`` and the ``disks`` (to-world
    matrices of Mitsuba's unit disk)."""
    total = np.zeros(3)
    g1, g2 = np.meshgrid((np.arange(M) + 0.5) / M, (np.arange(M) + 0.5) / M)
    u, v = g1.ravel(), g2.ravel()
    for L in light_tris:
        A, B, C = (np.asarray(x, float) for x in L)
        # the square [0,1]^2 folded onto the triangle (a uniform map, area-preserving)
        fold = u + v > 1
        uu, vv = np.where(fold, 1 - u, u), np.where(fold, 1 - v, v)
        pts = A + uu[:, None] * (B - A) + vv[:, None] * (C - A)
        nl = np.cross(B - A, C - A)
        area = 0.5 * np.linalg.norm(nl)
        nl /= np.linalg.norm(nl)
        d = pts - p
        r = np.linalg.norm(d, axis=1)
        w = d / r[:, None]
        dw = np.abs(w @ nl) / r ** 2 * area / len(u)
        cn = w @ N
        gd = np.maximum(cn, 0) / math.pi
        gs = np.where(cn >= 0, (n + 1) / (2 * math.pi) * np.maximum(w @ R, 0) ** n, 0)
        vis = ~(_hits(p, d, 1.0, occluder_tris) | _sphere_hits(p, d, spheres) | _disk_hits(p, d, disks))
        total += rad * (kd * np.sum(gd * vis * dw) + ks * np.sum(gs * vis * dw))
    return total


def renderer_values(scene, points, normals, seed=0, integrator=None):
    """``integrator.sample`` (default: the scene's) at the surface points ``points`` (k x 3),
    each seen along its normal from just above (so R = N): an RGB array (k x 3)."""
    integ = integrator or scene.integrator()
    P = np.asarray(points, float)
    Nn = np.asarray(normals, float)
    o = P + 1e-3 * Nn
    ray = mi.Ray3f(mi.Point3f(*[o[:, i] for i in range(3)]), mi.Vector3f(*[-Nn[:, i] for i in range(3)]))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, len(P))
    L, valid, _ = integ.sample(scene, sampler, ray)
    dr.eval(L)
    return np.array(mi.Color3f(L)).T if np.array(mi.Color3f(L)).shape[0] == 3 else np.array(L)
