"""Brute-force references for polygon lobe integrals (tests only; numpy, shares no code with the package).

    I(A, n, P [, N]) = int_{P & {A.w >= 0} (& {N.w >= 0})} (A.w)^n dw

for a polygon P given by its corners v_i (relative to the shading point; great-circle edges, i.e.
straight edges seen from the origin), computed by 2-D quadrature over planar triangles:

1. Triangulate. The polygon is mapped by the gnomonic projection w -> w / (d.w) onto the plane
   d.w = 1 (d: the polygon's Newell normal, oriented towards it), where every great-circle edge is
   a straight segment, and ear-clipped there (:func:`ear_clip`; valid for any simple polygon,
   convex or not). The triangles are then used with the *original* corners: each is a planar
   triangle in space whose central projection is the matching spherical triangle, so the method is
   exact even when rounding has made the corners slightly non-planar. :func:`fan_signed` is an
   independent second decomposition (signed fan about v_0, exact by the winding-number identity)
   used to cross-check the first.
2. Clip every triangle exactly against the half-spaces A.p >= 0 and N.p >= 0 (planes through the
   origin, i.e. straight lines in the triangle's plane) by Sutherland-Hodgman, and fan the convex
   pieces into triangles: the integrand max(0, A.w)^n [N.w >= 0] is then smooth on every piece.
3. Integrate each piece in its plane, dw = |n_T . p| dA / |p|^3, with a Gauss-Legendre product rule
   on the Duffy map p = P0 + u (P1 - P0) + u v (P2 - P1) (dA = 2 area u du dv, so
   dw = |det(P0, P1, P2)| u du dv / |p|^3), at two orders (8 x 8 and 16 x 16). A piece is accepted
   when the two agree to ``rtol`` relative (the integrand is >= 0, so local relative control is
   global relative control) or to a negligible absolute amount; otherwise it is split into four at
   its edge midpoints. The 16 x 16 value is returned, with the sum of |I16 - I8| over the accepted
   pieces as a (very conservative) error bound: it bounds the error of the 8 x 8 rule.

:func:`edge_abs_sum` gives sum_e |T_e|, the sum of the magnitudes of the per-edge terms of the
edge-sum method (docs/design.md §1), by 1-D quadrature along each edge:
|T_e| = int_e (1 - max(0, A.w)^(n+1)) |dphi|, phi the azimuth about A. The absolute error floor of
any edge-sum implementation is ~ eps * sum_e |T_e| / (n + 1) (docs/design.md §2).
"""
import numpy as np

_GL = {q: np.polynomial.legendre.leggauss(q) for q in (8, 10, 16)}


def _unit(x):
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


# --------------------------------------------------------------------------------------------
# Triangulation
# --------------------------------------------------------------------------------------------
def newell(V):
    """Newell area vector sum_i v_i x v_{i+1} of the corner array V (K, 3)."""
    return np.cross(V, np.roll(V, -1, axis=0)).sum(axis=0)


def _side(V):
    """Unit direction d with d.v > 0 for every corner (Newell normal towards the polygon)."""
    d = _unit(newell(V))
    if np.dot(d, V[0]) < 0:
        d = -d
    if np.min(V @ d) <= 0:
        raise ValueError("polygon plane passes through the origin")
    return d


def ear_clip(V):
    """Triangles (index triples) of the polygon V (K, 3) by ear clipping in its gnomonic image."""
    V = np.asarray(V, dtype=np.float64)
    d = _side(V)
    e1 = _unit(np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0]))
    e2 = np.cross(d, e1)
    G = V / (V @ d)[:, None]
    xy = np.stack([G @ e1, G @ e2], axis=1)
    idx = list(range(len(V)))
    area = 0.5 * sum(xy[i, 0] * xy[(i + 1) % len(V), 1] - xy[(i + 1) % len(V), 0] * xy[i, 1]
                     for i in range(len(V)))
    if area < 0:
        idx.reverse()

    def cross2(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    tris = []
    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 10 * len(V) ** 2:
            raise RuntimeError("ear clipping failed (not a simple polygon?)")
        m = len(idx)
        for j in range(m):
            i0, i1, i2 = idx[j - 1], idx[j], idx[(j + 1) % m]
            a, b, c = xy[i0], xy[i1], xy[i2]
            if cross2(a, b, c) <= 0:
                continue                      # reflex (or degenerate) corner
            inside = False
            for k in idx:
                if k in (i0, i1, i2):
                    continue
                p = xy[k]
                if cross2(a, b, p) >= 0 and cross2(b, c, p) >= 0 and cross2(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                del idx[j]
                break
    tris.append(tuple(idx))
    return tris


def fan_signed(V):
    """(triangles, signs) of the signed fan about v_0; sign = orientation relative to the polygon."""
    V = np.asarray(V, dtype=np.float64)
    s0 = np.sign(np.dot(newell(V), V[0]))
    tris, signs = [], []
    for i in range(1, len(V) - 1):
        det = np.dot(V[0], np.cross(V[i], V[i + 1]))
        if det != 0:
            tris.append((0, i, i + 1))
            signs.append(np.sign(det) * s0)
    return tris, signs


# --------------------------------------------------------------------------------------------
# Exact clipping
# --------------------------------------------------------------------------------------------
def clip_halfspace(poly, g):
    """Sutherland-Hodgman: the part of the convex polygon ``poly`` (list of 3-vectors) with g.p >= 0."""
    out = []
    m = len(poly)
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        fa, fb = np.dot(g, a), np.dot(g, b)
        if fa >= 0:
            out.append(a)
        if (fa >= 0) != (fb >= 0):
            t = fa / (fa - fb)
            out.append(a + t * (b - a))
    return out


def clipped_pieces(tri, A, N=None):
    """Triangles covering tri & {A.p >= 0} (& {N.p >= 0}), as an (m, 3, 3) array."""
    poly = [np.asarray(p, dtype=np.float64) for p in tri]
    for g in (A, N):
        if g is not None and len(poly) >= 3:
            poly = clip_halfspace(poly, g)
    if len(poly) < 3:
        return np.zeros((0, 3, 3))
    return np.array([[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)])


# --------------------------------------------------------------------------------------------
# Adaptive quadrature over triangles
# --------------------------------------------------------------------------------------------
def _rule(P, A, n, q):
    """(lobe integral, solid angle) of each triangle of P (T, 3, 3) by the q x q Duffy-GL rule."""
    x, w = _GL[q]
    x, w = 0.5 * (x + 1), 0.5 * w
    u, v = np.meshgrid(x, x, indexing="ij")
    W = (w[:, None] * w[None, :] * u).ravel()
    u, v = u.ravel(), v.ravel()
    P0, P1, P2 = P[:, 0], P[:, 1], P[:, 2]
    det = np.abs(np.einsum("ij,ij->i", P0, np.cross(P1, P2)))
    p = (P0[:, None, :] + u[None, :, None] * (P1 - P0)[:, None, :]
         + (u * v)[None, :, None] * (P2 - P1)[:, None, :])
    r = np.linalg.norm(p, axis=-1)
    c = np.maximum(p @ A / r, 0.0)
    jac = W[None, :] / r ** 3
    with np.errstate(under="ignore"):
        val = (c ** n * jac).sum(axis=1) * det
    return val, jac.sum(axis=1) * det


def integrate_triangles(P, A, n, rtol=1e-12, max_depth=16):
    """Adaptive integral of (A.w)^n dw over the triangles P (T, 3, 3) (already clipped).

    Returns (value, error_bound, number_of_pieces).
    """
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3, 3)
    A = np.asarray(A, dtype=np.float64)
    if len(P) == 0:
        return 0.0, 0.0, 0
    _, omega = _rule(P, A, 0.0, 16)
    atol = 1e-17 * max(omega.sum(), 1e-300)     # negligible absolute amount (whole polygon)
    total, err, pieces = 0.0, 0.0, 0
    for depth in range(max_depth + 1):
        lo, _ = _rule(P, A, n, 8)
        hi, _ = _rule(P, A, n, 16)
        diff = np.abs(hi - lo)
        ok = (diff <= rtol * np.abs(hi)) | (diff <= atol) | (depth == max_depth)
        total += hi[ok].sum()
        err += diff[ok].sum()
        pieces += int(ok.sum())
        P = P[~ok]
        if len(P) == 0:
            break
        m01, m12, m20 = 0.5 * (P[:, 0] + P[:, 1]), 0.5 * (P[:, 1] + P[:, 2]), 0.5 * (P[:, 2] + P[:, 0])
        P = np.concatenate([np.stack([P[:, 0], m01, m20], 1), np.stack([m01, P[:, 1], m12], 1),
                            np.stack([m20, m12, P[:, 2]], 1), np.stack([m01, m12, m20], 1)])
    return total, err, pieces


def lobe_reference(V, A, n, N=None, rtol=1e-12, method="ear"):
    """Brute-force lobe integral of the polygon V (K, 3) about the axis A, optionally clipped to N.

    ``method``: 'ear' (ear clipping in the gnomonic image; the reference) or 'fan' (signed fan).
    Returns (value, error_bound).
    """
    V = np.asarray(V, dtype=np.float64)
    A = _unit(A)
    N = None if N is None else _unit(N)
    if method == "ear":
        tris, signs = ear_clip(V), None
    else:
        tris, signs = fan_signed(V)
    total, err = 0.0, 0.0
    for j, t in enumerate(tris):
        pieces = clipped_pieces(V[list(t)], A, N)
        val, e, _ = integrate_triangles(pieces, A, n, rtol)
        total += val if signs is None else signs[j] * val
        err += e
    return abs(total), err


# --------------------------------------------------------------------------------------------
# Size of the edge terms (for the absolute error floor)
# --------------------------------------------------------------------------------------------
def _azimuth_span(A, a, b):
    qa, qb = a - np.dot(A, a) * A, b - np.dot(A, b) * A
    return np.arctan2(np.linalg.norm(np.cross(qa, qb)), np.dot(qa, qb))


def edge_abs(A, a, b, n1, panels=24):
    """|T_e| = int_{a->b} (1 - max(0, A.w)^(n+1)) |dphi| (phi: azimuth about the unit axis A).

    The part below A's horizon contributes its exact azimuth span; the part above is a composite
    10-point Gauss-Legendre quadrature in the segment parameter t (p = a + t (b - a)), with
    dphi/dt = A.(p x e) / |q|^2, q = p - (A.p) A, and 1 - c^(n+1) = -expm1((n+1)/2 log1p(-|q|^2/|p|^2))
    (no cancellation; the integrand stays bounded when the edge passes near A).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    fa, fb = np.dot(A, a), np.dot(A, b)
    e = b - a
    t0, t1 = 0.0, 1.0
    below = 0.0
    if fa < 0 and fb < 0:
        return _azimuth_span(A, a, b)
    if fa < 0 <= fb or fb < 0 <= fa:
        ts = fa / (fa - fb)
        X = a + ts * e
        if fa < 0:
            below, t0 = _azimuth_span(A, a, X), ts
        else:
            below, t1 = _azimuth_span(A, X, b), ts
    x, w = _GL[10]
    edges = np.linspace(t0, t1, panels + 1)
    h = np.diff(edges)
    t = (edges[:-1, None] + 0.5 * h[:, None] * (x[None, :] + 1)).ravel()
    wt = (0.5 * h[:, None] * w[None, :]).ravel()
    p = a[None, :] + t[:, None] * e[None, :]
    q = p - (p @ A)[:, None] * A[None, :]
    q2 = np.einsum("ij,ij->i", q, q)
    p2 = np.einsum("ij,ij->i", p, p)
    dphi = np.abs(np.cross(p, e) @ A) / np.where(q2 > 0, q2, 1.0)
    with np.errstate(divide="ignore"):   # q2 = p2 (p on A's horizon): log1p(-1) = -inf, 1 - 0 = 1
        one_minus = -np.expm1(0.5 * n1 * np.log1p(-np.minimum(q2 / p2, 1.0)))
    above = float(np.sum(wt * np.where(q2 > 0, one_minus * dphi, 0.0)))   # q -> 0: p || A, A.(p x e) -> 0
    return below + above


def edge_arcs(V, N=None):
    """The great-circle arcs (a, b) whose edge terms the edge-sum method adds (docs/design.md §1).

    Without ``N``: the polygon's edges. With ``N``: each edge clipped to N.p >= 0, plus, for every
    edge crossing N's horizon at X, the horizon arc from c0 to X that the method adds (c0: the
    point of N's horizon circle nearest the polygon's side d, as documented in geometry.py).
    """
    V = np.asarray(V, dtype=np.float64)
    K = len(V)
    if N is None:
        return [(V[i], V[(i + 1) % K]) for i in range(K)]
    N = _unit(N)
    d = _unit(newell(V))
    if np.dot(d, V[0]) < 0:
        d = -d
    c = d - np.dot(d, N) * N
    c0 = _unit(c) if np.linalg.norm(c) > 1e-7 else None
    arcs = []
    for i in range(K):
        a, b = V[i], V[(i + 1) % K]
        da, db = np.dot(N, a), np.dot(N, b)
        if da < 0 and db < 0:
            continue
        if (da >= 0) != (db >= 0):
            X = a + da / (da - db) * (b - a)
            a, b = (a, X) if da >= 0 else (X, b)
            if c0 is not None and np.linalg.norm(np.cross(c0, _unit(X))) > 0:
                arcs.append((c0, _unit(X)))
        if np.linalg.norm(np.cross(a, b)) > 0:
            arcs.append((a, b))
    return arcs


def edge_abs_sum(V, A, n, N=None):
    """sum_e |T_e| over the arcs of :func:`edge_arcs` (the terms that cancel in the edge sum)."""
    A = _unit(A)
    return sum(edge_abs(A, a, b, float(n) + 1) for a, b in edge_arcs(V, N))


def arc_length_sum(V, N=None):
    """sum_e angle(a, b) over the arcs of :func:`edge_arcs` (the angular perimeter they trace)."""
    return sum(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)) for a, b in edge_arcs(V, N))
