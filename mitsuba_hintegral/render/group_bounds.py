"""Bounds from a light group's bounding sphere at a lane (docs/design.md §4.4): whether the group
cannot reach the lane at all (:func:`_culled`, the edge loop then jumps over it), the specular
cull's bound on its lobe mass and its yardstick (:func:`specular_log_bound`,
:func:`specular_log_yardstick`, docs/design.md §4.4.3), and where its specular value is certainly
the R-form with winding 0 (:func:`_rest_certain`, the ``LOBE_R`` form, docs/design.md §10.4).
Read by :func:`.group._group_start` through this module's attributes (tests replace them).
Uses :mod:`.small_light`'s ``REST_C``.
"""
import math

import drjit as dr

from . import small_light

# the specular cull's float32 allowance on cos(psi_min) (specular_log_bound): well above the
# rounding of the dot and cross products that form it (a few ulp of 1)
COS_MARGIN = 2e-6


# _rest_certain's allowance on cos(theta_c) against cos(delta) (the same roundings, with room)
CAP_MARGIN = 1e-5


def _rest_certain(R, n1, p, pn, rho):
    """Where a light group's specular value is certainly the R-form with winding 0, -sum_e R_e
    (the ``LOBE_R`` form; docs/design.md §10.4): from its bounding sphere (p, rho = r / |p| < 1,
    every point of the light within delta = asin(rho) of p^), the lobe axis R lies outside the
    cap and its antipode too, delta < theta_c < pi - delta (theta_c = angle(R, p^), tested on
    the cosines with :data:`CAP_MARGIN`), so neither lies inside the polygon and its azimuth
    spans about R sum to 0; and cos^(n+1) <= small_light.REST_C on the whole cap, from
    cos(psi_min) = cos(theta_c - delta) + :data:`COS_MARGIN` (as :func:`specular_log_bound`),
    so that every edge has c_e <= REST_C, where :func:`small_light.edge_rest` would take R_e
    (the same values: only the spans that would give w = 0 and T_e are not formed)."""
    _, c_d, c_t, c_psi = _cap_cosines(R, p, pn, rho)
    outside = (c_t < c_d - CAP_MARGIN) & (c_t > CAP_MARGIN - c_d)
    low = (c_psi <= 0) | (n1 * dr.log(dr.maximum(c_psi, 1e-30)) <= math.log(small_light.REST_C))
    return outside & (rho < 1) & low


def _cap_cosines(R, p, pn, rho):
    """(sin delta, cos delta, cos theta_c, cos psi_min + COS_MARGIN) of a light group's bounding
    cap about the axis R (:func:`specular_log_bound`, :func:`_rest_certain`): delta = asin(rho)
    its angular radius, theta_c = angle(R, p^), psi_min = max(0, theta_c - delta) the least angle
    from R to the cap, its cosine cos theta_c cos delta + sin theta_c sin delta (1 where
    theta_c <= delta) plus the float32 allowance, at most 1."""
    s_d = dr.minimum(rho, 1)                                   # sin delta
    c_d = dr.sqrt(dr.maximum(1 - s_d * s_d, 0))                # cos delta
    inv = 1 / dr.select(pn > 0, pn, 1)
    c_t = dr.dot(R, p) * inv                                   # cos theta_c
    s_t = dr.norm(dr.cross(R, p)) * inv                        # sin theta_c
    c_psi = dr.select(c_t >= c_d, 1, c_t * c_d + s_t * s_d)
    return s_d, c_d, c_t, dr.minimum(c_psi + COS_MARGIN, 1)


def specular_log_bound(R, n1, p, pn, rho):
    """log of an upper bound on the normalised lobe mass of a light group at a lane,

        q = (n + 1)/(2 pi) int_{P, N.w >= 0, R.w >= 0} (R.w)^n dw   (= I_s / (2 pi)),

    the very quantity whose k_s L_e q the group's specular term adds (:func:`.group.group_value_parts`:
    rad k_s I_s / (2 pi)); q <= 1 (the whole normalised lobe). From the group's bounding sphere
    (centre c, p = c - x, |p| = d, radius r, rho = r / d): for d > r every direction w to the light
    is within delta = asin(rho) of p^ = p / d, so by the triangle inequality on the sphere
    angle(R, w) >= psi_min = max(0, theta_c - delta), theta_c = angle(R, p^), and the light's
    solid angle is at most the cap's, 2 pi (1 - cos delta) (a plane region seen from one side
    projects one-to-one into the cap). Hence

        q <= (n + 1)/(2 pi) max(cos psi_min, 0)^n 2 pi (1 - cos delta)
           = (n + 1) max(cos psi_min, 0)^n (1 - cos delta)        (docs/design.md §4.4.3),

    and 0 where psi_min >= pi/2 (the lobe's own horizon). Formed in log space (no underflow for
    large n): log(n + 1) + n log(cos psi_min + COS_MARGIN) + 2 log(rho) - log(1 + cos delta), with
    cos psi_min = cos theta_c cos delta + sin theta_c sin delta (1 where theta_c <= delta) and
    1 - cos delta = rho^2 / (1 + cos delta) (no cancellation for small rho); ``COS_MARGIN`` covers
    the float32 rounding of cos psi_min. +inf (no bound) where d <= r. ``n1`` = n + 1."""
    inside = rho < 1
    s_d, c_d, _, c_psi = _cap_cosines(R, p, pn, rho)
    log_lobe = dr.select(c_psi > 0, (n1 - 1) * dr.log(dr.maximum(c_psi, 1e-30)), -math.inf)
    log_cap = 2 * dr.log(s_d) - dr.log(1 + c_d)                # log(1 - cos delta)
    return dr.select(inside, dr.log(n1) + log_lobe + log_cap, math.inf)


def specular_log_yardstick(rho):
    """log of the specular cull's yardstick Y = min(1, 2 (1 - cos delta)), delta = asin(rho): the
    group is dropped where q <= 0.1 tol Y (:func:`specular_log_bound`), so that the value dropped,
    k_s L_e q, is at most 0.1 tol k_s L_e (the largest a normalised lobe can give) and at most
    0.1 tol k_s L_e Omega_cap / pi, a tenth of tol of what the light would give a cosine lobe of
    albedo k_s if it filled its bounding cap (Omega_cap = 2 pi (1 - cos delta)): relative to the
    light's size, so that a small bright light (L_e large, Omega small) keeps its highlight
    (docs/design.md §4.4.3). 0 (Y = 1) where rho >= 1."""
    s_d = dr.minimum(rho, 1)
    c_d = dr.sqrt(dr.maximum(1 - s_d * s_d, 0))
    return dr.minimum(0, math.log(2) + 2 * dr.log(s_d) - dr.log(1 + c_d))


def _culled(reads, shade, N, p, pn):
    """Lanes that the light group whose data at its first edge are ``reads``
    (:func:`.reads._group_reads`: its normal nf, radius r and last edge's oa) cannot reach, at
    the lanes ``shade`` with normal ``N`` and the group's reference point p (|p| = ``pn``)
    relative to them, where the edge loop's value of the group is exactly 0 (docs/design.md §4.4.1):

    * the shading point is not in front of the light's plane (a one-sided light seen from
      behind): the loop's own test on the group's last edge, ``front`` (the group's value is
      masked by it there), repeated here bit for bit;
    * the light lies entirely below the surface's horizon: its bounding sphere (centre p,
      radius r) below N's plane with a margin, N.p < -(1.001 r + 1e-5 (|p| + r)), that exceeds
      the float32 rounding of every corner's N.(p + o) (a few ulp of |p| + r), so every corner is
      below N's horizon in the loop's own arithmetic as well: every diffuse and specular edge term
      (clipped to N) is then 0, and so are the fan rule's diffuse nodes.
    """
    last_oa, r, nf = reads.last_oa, reads.radius, reads.normal
    facing = shade & (dr.dot(-(p + last_oa), nf) > 0)
    below = dr.dot(N, p) < -(r * 1.001 + 1e-5 * (pn + r))
    return ~facing | below
