"""Uniform solid-angle sampling of spherical triangles (Arvo 1995) and a cosine-power lobe.

Arvo, J. "Stratified Sampling of Spherical Triangles", SIGGRAPH 1995. A spherical triangle ABC
(unit vectors) with vertex angles alpha, beta, gamma has area Omega = alpha + beta + gamma - pi.
Arvo's map (u1, u2) -> P, uniform in solid angle:

1. choose the sub-triangle A B C' of area  Omega' = u1 * Omega, C' on the arc AC; by the
   spherical law of cosines its vertex C' is at  cos(arc AC') = q  with  (paper, section 3)

       s = sin(Omega' - alpha),  t = cos(Omega' - alpha),
       u = t - cos(alpha),       v = s + sin(alpha) cos(c)        (c = arc AB)
       q = ((v t - u s) cos(alpha) - v) / ((v s + u t) sin(alpha))

   and C' = q A + sqrt(1 - q^2) * normalize(C - (C.A) A);
2. choose P on the arc B C' with  cos(arc BP) = 1 - u2 (1 - C'.B), i.e. uniform in the
   sub-triangle's area as the arc sweeps from B.

All of this is in the working float precision of the variant. The area itself is taken from
Van Oosterom & Strackee's formula, tan(Omega/2) = |A.(B x C)| / (1 + A.B + B.C + C.A), which does
not cancel for small triangles; the vertex angle alpha is the angle between the planes (A, B) and
(A, C), computed with atan2.

The math here knows nothing of scenes: callers pass the triangle's corners relative to the
shading point (any length).
"""
import math

import drjit as dr

INV_TWO_PI = 0.5 / math.pi


def _vtypes(v):
    V = type(v)
    return V, dr.value_t(V)


def solid_angle(a, b, c):
    """Solid angle (>= 0) of the triangle with corners ``a``, ``b``, ``c`` (relative to the
    viewpoint, any length), by Van Oosterom & Strackee (1983)."""
    A, B, C = dr.normalize(a), dr.normalize(b), dr.normalize(c)
    num = dr.abs(dr.dot(A, dr.cross(B, C)))
    den = 1 + dr.dot(A, B) + dr.dot(B, C) + dr.dot(C, A)
    return 2 * dr.atan2(num, den)


def _vertex_angle(A, B, C):
    """Angle at vertex A of the spherical triangle ABC: between the planes (A, B) and (A, C)."""
    nb = dr.cross(A, B)
    nc = dr.cross(A, C)
    return dr.atan2(dr.norm(dr.cross(nb, nc)), dr.dot(nb, nc))


def _orthonormal_part(v, axis):
    """normalize(v - (v.axis) axis), 0 where it vanishes."""
    w = v - dr.dot(v, axis) * axis
    ln = dr.norm(w)
    return w / dr.select(ln > 0, ln, 1)


def sample_spherical_triangle(a, b, c, sample):
    """Arvo's uniform solid-angle sample of triangle ``a b c`` (corners relative to the viewpoint).

    ``sample`` is a Point2f/Vector2f in [0, 1)^2. Returns ``(w, Omega)``: the unit direction and
    the triangle's solid angle (the density is ``1 / Omega``). A degenerate triangle (Omega = 0)
    returns Omega = 0 and a direction the caller must ignore.
    """
    V, T = _vtypes(a)
    A, B, C = dr.normalize(a), dr.normalize(b), dr.normalize(c)
    area = solid_angle(A, B, C)
    alpha = _vertex_angle(A, B, C)
    # step 1: the sub-triangle of area u1 * Omega ends at C' on the arc AC
    area_s = sample[0] * area
    s, t = dr.sincos(area_s - alpha)
    sin_a, cos_a = dr.sincos(alpha)
    cos_c = dr.dot(A, B)
    u = t - cos_a
    v = s + sin_a * cos_c
    den = (v * s + u * t) * sin_a
    q = ((v * t - u * s) * cos_a - v) / dr.select(den != 0, den, 1)
    q = dr.clip(dr.select(den != 0, q, 1), -1, 1)
    C1 = q * A + dr.safe_sqrt(1 - q * q) * _orthonormal_part(C, A)
    # step 2: along the arc from B towards C'
    z = 1 - sample[1] * (1 - dr.dot(C1, B))
    z = dr.clip(z, -1, 1)
    w = z * B + dr.safe_sqrt(1 - z * z) * _orthonormal_part(C1, B)
    return dr.normalize(w), area


def _frame(axis):
    """Two unit vectors completing ``axis`` to an orthonormal basis (Duff et al. 2017)."""
    V, T = _vtypes(axis)
    sign = dr.select(axis.z >= 0, T(1), T(-1))
    aa = -1 / (sign + axis.z)
    bb = axis.x * axis.y * aa
    s = V(1 + sign * axis.x * axis.x * aa, sign * bb, -sign * axis.x)
    t = V(bb, sign + axis.y * axis.y * aa, -axis.y)
    return s, t


def sample_cosine_power(axis, n, sample):
    """A direction with density (n+1)/(2 pi) * max(axis.w, 0)^n (the normalised Phong lobe about
    ``axis``): cos(theta) = u1^(1/(n+1)), phi = 2 pi u2."""
    V, T = _vtypes(axis)
    # 1 - cos(theta) = -expm1(log(u1)/(n+1)), by its Taylor series where the argument is small,
    # so that sin(theta) keeps its float32 precision close to the axis for large n
    e = dr.log(T(sample[0])) / (n + 1)
    omc = dr.select(e > -1e-2, -e * (1 + e * (1 / 2 + e * (1 / 6 + e * (1 / 24)))), 1 - dr.exp(e))
    cos_t = 1 - omc
    sin_t = dr.safe_sqrt(omc * (2 - omc))
    sp, cp = dr.sincos(2 * math.pi * sample[1])
    s, t = _frame(axis)
    return dr.normalize(s * (sin_t * cp) + t * (sin_t * sp) + axis * cos_t)


def cosine_power_pdf(axis, n, w):
    """Density of :func:`sample_cosine_power`: (n+1)/(2 pi) * max(axis.w, 0)^n."""
    return (n + 1) * INV_TWO_PI * dr.power(dr.maximum(dr.dot(axis, w), 0), n)


def ray_triangle(o, d, p0, p1, p2):
    """Distance along the ray (o, d) to the triangle p0 p1 p2 (Moeller & Trumbore 1997), or inf
    where it misses (either side counts)."""
    V, T = _vtypes(d)
    e1, e2 = p1 - p0, p2 - p0
    pv = dr.cross(d, e2)
    det = dr.dot(e1, pv)
    ok = det != 0
    inv = 1 / dr.select(ok, det, 1)
    tv = o - p0
    u = dr.dot(tv, pv) * inv
    qv = dr.cross(tv, e1)
    v = dr.dot(d, qv) * inv
    t = dr.dot(e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return dr.select(hit, t, dr.inf)
