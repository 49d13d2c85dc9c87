"""Solid-angle sampling of spherical triangles (Arvo 1995) and of the Phong lobe, against their
densities: a Pearson chi-square histogram test over the light's solid angle, the density's
integral against brute-force quadrature, and where the samples land."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy.stats import chi2

from mitsuba_hintegral.render.spherical_sampling import (cosine_power_pdf, sample_cosine_power,
                                                  sample_spherical_triangle, solid_angle)

TRI = np.array([[-0.8, -0.5, 1.0], [0.9, -0.3, 1.0], [0.1, 0.9, 1.0]])  # about 1.1 sr, in z = 1


def _vec(v):
    return mi.Vector3f(*map(float, v))


def _omega_np(a, b, c):
    """Van Oosterom-Strackee in float64 numpy, rows of points."""
    A, B, C = (x / np.linalg.norm(x, axis=-1, keepdims=True) for x in (a, b, c))
    num = np.abs(np.einsum("...i,...i", A, np.cross(B, C)))
    den = 1 + np.einsum("...i,...i", A, B) + np.einsum("...i,...i", B, C) + np.einsum("...i,...i", C, A)
    return 2 * np.arctan2(num, den)


def _arvo(tri, n, seed=0):
    u = np.random.default_rng(seed).random((2, n)).astype(np.float32)
    w, om = sample_spherical_triangle(_vec(tri[0]), _vec(tri[1]), _vec(tri[2]),
                                      mi.Point2f(u[0], u[1]))
    return np.array(w, dtype=np.float64).T, float(om[0]) if dr.width(om) == 1 else float(np.array(om)[0])


def _plane_hits(w, z):
    return w[:, :2] * (z / w[:, 2:3])


def _barycentric(p, tri):
    a, b, c = tri[0, :2], tri[1, :2], tri[2, :2]
    T = np.array([b - a, c - a]).T
    l = np.linalg.solve(T, (p - a).T).T
    return np.stack([1 - l[:, 0] - l[:, 1], l[:, 0], l[:, 1]], axis=1)


def _chi2_pvalue(points, tri, res=40):
    """Pearson chi-square of plane hit points (z = tri's plane) against the uniform solid-angle
    density of ``tri``. Bins: the cells of a res x res grid over the triangle's bounding box that
    lie wholly inside it (exact expected counts: each cell's solid angle, two V-S triangles,
    over the triangle's), plus one bin for everything else."""
    z = tri[0, 2]
    lo, hi = tri[:, :2].min(axis=0), tri[:, :2].max(axis=0)
    xs = np.linspace(lo[0], hi[0], res + 1)
    ys = np.linspace(lo[1], hi[1], res + 1)
    X0, Y0 = np.meshgrid(xs[:-1], ys[:-1], indexing="ij")
    X1, Y1 = np.meshgrid(xs[1:], ys[1:], indexing="ij")
    corners = [np.stack([X, Y, np.full_like(X, z)], -1) for X, Y in ((X0, Y0), (X1, Y0), (X1, Y1), (X0, Y1))]
    inside = np.ones(X0.shape, dtype=bool)
    for c in corners:
        inside &= (_barycentric(c.reshape(-1, 3)[:, :2], tri).min(axis=1) >= 0).reshape(X0.shape)
    om_cell = _omega_np(corners[0], corners[1], corners[2]) + _omega_np(corners[0], corners[2], corners[3])
    p_cell = np.where(inside, om_cell, 0) / _omega_np(tri[0], tri[1], tri[2])
    ix = np.clip(np.searchsorted(xs, points[:, 0]) - 1, 0, res - 1)
    iy = np.clip(np.searchsorted(ys, points[:, 1]) - 1, 0, res - 1)
    ok = (points[:, 0] >= lo[0]) & (points[:, 0] < hi[0]) & (points[:, 1] >= lo[1]) & (points[:, 1] < hi[1])
    counts = np.zeros(X0.shape)
    np.add.at(counts, (ix[ok], iy[ok]), 1)
    n = len(points)
    obs = np.append(counts[inside], n - counts[inside].sum())
    exp = np.append(n * p_cell[inside], n * (1 - p_cell[inside].sum()))
    assert exp.min() > 5 and inside.sum() > 200
    stat = float(((obs - exp) ** 2 / exp).sum())
    return chi2.sf(stat, len(obs) - 1)


def test_arvo_density_is_uniform_in_solid_angle():
    w, _ = _arvo(TRI, 1 << 21)
    assert _chi2_pvalue(_plane_hits(w, 1.0), TRI) > 0.01


def test_chi2_rejects_a_wrong_density():
    """Negative control: uniform sampling of the triangle's *area* (not its solid angle)."""
    u = np.random.default_rng(3).random((2, 1 << 21))
    s = np.sqrt(u[0])
    p = (1 - s)[:, None] * TRI[0] + (s * (1 - u[1]))[:, None] * TRI[1] + (s * u[1])[:, None] * TRI[2]
    assert _chi2_pvalue(p[:, :2], TRI) < 1e-6


@pytest.mark.parametrize("dist", [1.0, 30.0])
def test_arvo_samples_land_inside_the_triangle(dist):
    """Every sample direction meets the triangle (barycentrics >= -1e-4), down to a triangle
    of about 1e-3 sr (float32)."""
    tri = TRI * np.array([1, 1, dist])
    w, _ = _arvo(tri, 1 << 18, seed=1)
    assert np.isfinite(w).all()
    b = _barycentric(_plane_hits(w, dist), tri)
    assert b.min() >= -1e-4, (b.min(), (b.min(axis=1) < -1e-4).mean())


def test_arvo_float32_limit_for_tiny_triangles():
    """The measured float32 limit (docs/design.md section 8): at about 1e-5 sr (distance 300)
    Arvo's map loses digits (q -> 1); measured 0.16 % of samples outside by at most 0.36 % of
    the triangle's size. This pins that it does not get worse (bounds 0.5 %, 1 %)."""
    tri = TRI * np.array([1, 1, 300.0])
    w, _ = _arvo(tri, 1 << 18, seed=1)
    assert np.isfinite(w).all()
    b = _barycentric(_plane_hits(w, 300.0), tri)
    assert (b.min(axis=1) < -1e-4).mean() < 5e-3 and b.min() > -1e-2


@pytest.mark.parametrize("dist", [1.0, 30.0])
def test_density_integrates_to_one(dist):
    """The density 1/Omega integrated over the triangle by brute-force quadrature over its plane
    (dOmega = z / r^3 dA, midpoint rule on a fine sub-triangulation) is 1, i.e. the sampler's
    Omega (V-S, float32) equals the quadrature's."""
    tri = TRI * np.array([1, 1, dist])
    _, om = _arvo(tri, 1)
    k = 600
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    m = i + j < k
    a, b, c = tri
    # upright sub-triangles' centroids and the inverted ones' centroids (each area |T| / k^2)
    up = a + ((i[m] + 1 / 3)[:, None] * (b - a) + (j[m] + 1 / 3)[:, None] * (c - a)) / k
    m2 = i + j < k - 1
    dn = a + ((i[m2] + 2 / 3)[:, None] * (b - a) + (j[m2] + 2 / 3)[:, None] * (c - a)) / k
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a)) / k ** 2
    P = np.concatenate([up, dn])
    quad = float(np.sum(dist / np.linalg.norm(P, axis=1) ** 3) * area)
    assert abs(quad / om - 1) < 1e-5, (quad, om)


@pytest.mark.parametrize("n, zoom", [(1.0, False), (20.0, False), (500.0, True), (1e4, True)])
def test_cosine_power_lobe_chi2(n, zoom):
    """The Phong-lobe sampler against its density, with Mitsuba's chi-square harness (ires = 16,
    and for narrow lobes the sphere zoomed about the axis of tests/test_bsdf.py)."""
    from mitsuba.chi2 import ChiSquareTest, SphericalDomain
    from test_bsdf import ZoomedSphericalDomain
    a = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    axis = _vec(a)
    domain = ZoomedSphericalDomain(list(map(float, a))) if zoom else SphericalDomain()
    jac = domain.jacobian if zoom else (lambda w: 1)

    def sample(s):
        return sample_cosine_power(axis, mi.Float(n), mi.Point2f(s))

    def pdf(w):
        return cosine_power_pdf(axis, mi.Float(n), w) * jac(w)

    test = ChiSquareTest(domain=domain, sample_func=sample, pdf_func=pdf, sample_dim=2,
                         sample_count=1000000, res=101, ires=16)
    assert test.run(significance_level=0.01, test_count=4, quiet=True), test.messages
