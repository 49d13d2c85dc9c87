"""Tests of the ``ttphong`` BSDF (docs/design.md §6, "BSDF").

- chi^2 goodness of fit of ``sample()`` against ``pdf()`` (mitsuba.chi2), on Mitsuba's
  (phi, cos theta) sphere and, for narrow lobes, on a sphere parameterisation centred on the
  mirror direction R that magnifies the neighbourhood of R;
- the sample weight equals eval/pdf, and the pdf of a sample equals ``pdf()`` and ``eval_pdf()``;
- the white furnace: the albedo int eval dw equals kd + ks * (fraction of the lobe above the
  horizon, from an independent 1-D quadrature) and is <= 1 for kd + ks <= 1;
- ``eval``/``pdf`` against the formula written independently in numpy, component selection;
- parameter validation, traversal (no recompilation when the exponent changes);
- the attributes read per lane through ``si.bsdf()`` (a ``mi.BSDFPtr``), as an integrator does.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

# --------------------------------------------------------------------------------------------
#  Helpers
# --------------------------------------------------------------------------------------------


def ttphong(kd=0.5, ks=0.2, n=30.0):
    """A ``ttphong`` dict; ``kd``/``ks`` may be floats, RGB lists or texture dicts."""
    def refl(v):
        if isinstance(v, (list, tuple)):
            return {"type": "rgb", "value": list(v)}
        return v
    return {"type": "ttphong", "diffuse_reflectance": refl(kd),
            "specular_reflectance": refl(ks), "exponent": float(n)}


def wi_deg(theta):
    t = np.radians(theta)
    return [float(np.sin(t)), 0.0, float(np.cos(t))]


def to_vec(a):
    a = np.asarray(a, dtype=np.float32)
    return mi.Vector3f(mi.Float(a[:, 0]), mi.Float(a[:, 1]), mi.Float(a[:, 2]))


def surface_interaction(wi, uv=None):
    """A SurfaceInteraction3f with the given local wi (N x 3) and optional uv (N x 2)."""
    wi = np.asarray(wi, dtype=np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
    si.wi = to_vec(wi)
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float32)
        si.uv = mi.Point2f(mi.Float(uv[:, 0]), mi.Float(uv[:, 1]))
    return si


def random_directions(rng, count):
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def random_samples(count, seed=0):
    rng = mi.PCG32(size=count, initstate=seed)
    s1 = rng.next_float32()
    s2 = mi.Point2f(rng.next_float32(), rng.next_float32())
    return s1, s2


def bitmap(data, filter_type="nearest"):
    return {"type": "bitmap", "data": mi.TensorXf(np.asarray(data, dtype=np.float32)),
            "filter_type": filter_type}


def eval_numpy(kd, ks, n, wi, wo, diffuse=True, glossy=True):
    """f cos(theta_o) of the Tanaka-Takahashi BSDF, written out in numpy (float64).

    kd, ks: (3,) or (N, 3); wi, wo: (N, 3) local directions. Returns (N, 3).
    """
    kd = np.broadcast_to(np.asarray(kd, dtype=np.float64), (len(wi), 3))
    ks = np.broadcast_to(np.asarray(ks, dtype=np.float64), (len(wi), 3))
    refl = wi * np.array([-1.0, -1.0, 1.0])
    cos_r = np.maximum(np.sum(refl * wo, axis=1), 0.0)
    value = np.zeros((len(wi), 3))
    if diffuse:
        value += kd / np.pi * wo[:, 2:3]
    if glossy:
        value += ks * ((n + 1) / (2 * np.pi) * cos_r ** n)[:, None]
    valid = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    return np.where(valid[:, None], value, 0.0)


def pdf_numpy(kd, ks, n, wi, wo):
    """The documented mixture pdf: p_d cos/pi + (1 - p_d) (n+1)/(2pi) max(0, R.wo)^n."""
    md = np.mean(np.broadcast_to(kd, (len(wi), 3)), axis=1)
    ms = np.mean(np.broadcast_to(ks, (len(wi), 3)), axis=1)
    p_d = np.where(md + ms > 0, md / np.where(md + ms > 0, md + ms, 1), 1.0)
    refl = wi * np.array([-1.0, -1.0, 1.0])
    cos_r = np.maximum(np.sum(refl * wo, axis=1), 0.0)
    pdf = p_d * wo[:, 2] / np.pi + (1 - p_d) * (n + 1) / (2 * np.pi) * cos_r ** n
    return np.where((wi[:, 2] > 0) & (wo[:, 2] > 0), pdf, 0.0)


def lobe_fraction(theta, n, m=400_000):
    """Fraction of the normalised cos^n lobe about R (at angle theta from N) above the horizon.

    In R's frame, w = c R + s (cos phi e1 + sin phi e2) with N = cos(theta) R + sin(theta) e1,
    so N.w > 0 iff cos(phi) > -c cos(theta) / (s sin(theta)); substituting u = c^(n+1),
    F = (1/pi) int_0^1 acos(clip(-c cos(theta) / (s sin(theta)), -1, 1)) du (midpoint rule).
    For n = 1 this is (1 + cos(theta)) / 2.
    """
    u = (np.arange(m) + 0.5) / m
    c = u ** (1.0 / (n + 1))
    s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
    ct, st = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(s * st > 0, -c * ct / (s * st), -np.inf)
    return float(np.mean(np.arccos(np.clip(x, -1.0, 1.0))) / np.pi)


# --------------------------------------------------------------------------------------------
#  chi^2
# --------------------------------------------------------------------------------------------

class ZoomedSphericalDomain:
    """The sphere parameterised about an axis A (the mirror direction R) with the polar
    coordinate stretched near A: y in [-1, 1], u = (y + 1)/2, sin(theta_A / 2) = u^(k/2).

    With k = 4 the rows near A are ~1/u times finer than on Mitsuba's (phi, cos theta) sphere,
    so a cos^n lobe with n = 10^3..10^4 spans dozens of rows (on SphericalDomain at normal
    incidence it falls into the single top row). The map is not area preserving: the density
    in parameter space is pdf(w) * |dw / dphi dy| = pdf(w) * k u^(k-1) (``jacobian``), which the
    test multiplies into the pdf it hands to ChiSquareTest.
    """

    def __init__(self, axis, k=4):
        self.axis = mi.ScalarVector3f(axis)
        self.k = k

    def bounds(self):
        return mi.ScalarBoundingBox2f([-dr.pi, -1], [dr.pi, 1])

    def aspect(self):
        return 2

    def _frame(self):
        return mi.Frame3f(mi.Vector3f(self.axis))

    def _u(self, w):
        # sin(theta_A/2) = |w - A| / 2, accurate close to A
        h = dr.minimum(dr.norm(w - mi.Vector3f(self.axis)) * 0.5, 1.0)
        return dr.power(h, 2.0 / self.k)

    def map_forward(self, p):
        h = dr.power((p.y + 1) * 0.5, self.k * 0.5)
        cos_t = 1 - 2 * h * h
        sin_t = 2 * h * dr.safe_sqrt(1 - h * h)
        sin_p, cos_p = dr.sincos(p.x)
        return self._frame().to_world(mi.Vector3f(cos_p * sin_t, sin_p * sin_t, cos_t))

    def map_backward(self, w):
        local = self._frame().to_local(w)
        return mi.Vector2f(dr.atan2(local.y, local.x), 2 * self._u(w) - 1)

    def jacobian(self, w):
        return self.k * dr.power(self._u(w), self.k - 1)


MIXED, GLOSSY = (0.5, 0.5), (0.0, 0.8)

# Mitsuba's sphere, 202 x 101 cells, ires = 16 (the default ires = 4 integrates the pdf of the
# n >= 100 lobes too coarsely and rejects correct sampling). n = 1000 at normal incidence is
# left to the zoomed domain: its whole lobe lies in the top row (1 - cos theta < 0.02) where the
# pdf falls by e^-20 across the cell, beyond any ires we can afford.
STD_CASES = [(n, th, kd, ks) for n in (1, 10, 100, 1000) for th in (0, 30, 60, 85)
             for kd, ks in (MIXED, GLOSSY) if not (n == 1000 and th == 0)]
STD_CASES += [(30, 45, [0.6, 0.2, 0.1], [0.1, 0.3, 0.2]),  # colored: p_d from channel means
              (1, 45, 0.9, 0.0),                          # diffuse only
              (5, 89, 0.3, 0.7)]                          # grazing, lobe half below horizon
# The zoomed sphere about R for the narrow lobes (10^4 included: it would fail with the naive
# cos(theta) = u^(1/(n+1)), sin(theta) = sqrt(1 - cos^2) sampler in float32).
ZOOM_CASES = [(n, th, kd, ks) for n in (100, 1000, 10000) for th in (0, 30, 60)
              for kd, ks in (MIXED, GLOSSY)]
# Component selection: (BSDFContext type mask, component)
_ALL = int(mi.BSDFFlags.All)
CTX_CASES = [(int(mi.BSDFFlags.DiffuseReflection), None),
             (int(mi.BSDFFlags.GlossyReflection), None),
             (_ALL, 0), (_ALL, 1)]
CHI2_TESTS = len(STD_CASES) + len(ZOOM_CASES) + len(CTX_CASES)  # for the Sidak correction


def _run_chi2(chi2):
    ok = chi2.run(significance_level=0.01, test_count=CHI2_TESTS, quiet=True)
    assert ok, chi2.messages


@pytest.mark.parametrize("n,theta,kd,ks", STD_CASES)
def test_chi2_sphere(n, theta, kd, ks):
    sample, pdf = BSDFAdapter("ttphong", ttphong(kd, ks, n), wi=wi_deg(theta))
    _run_chi2(ChiSquareTest(SphericalDomain(), sample, pdf, sample_dim=3, res=101, ires=16,
                            sample_count=1_000_000))


@pytest.mark.parametrize("n,theta,kd,ks", ZOOM_CASES)
def test_chi2_zoomed_about_mirror_direction(n, theta, kd, ks):
    wi = wi_deg(theta)
    domain = ZoomedSphericalDomain([-wi[0], -wi[1], wi[2]])
    sample, pdf = BSDFAdapter("ttphong", ttphong(kd, ks, n), wi=wi)
    _run_chi2(ChiSquareTest(domain, sample, lambda w: pdf(w) * domain.jacobian(w),
                            sample_dim=3, res=101, ires=16, sample_count=1_000_000))


@pytest.mark.parametrize("type_mask,component", CTX_CASES)
def test_chi2_component_selection(type_mask, component):
    if component is None:
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, type_mask)
    else:
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, type_mask, component)
    sample, pdf = BSDFAdapter("ttphong", ttphong(0.5, 0.5, 20), wi=wi_deg(40), ctx=ctx)
    _run_chi2(ChiSquareTest(SphericalDomain(), sample, pdf, sample_dim=3, res=101, ires=16,
                            sample_count=1_000_000))


def test_zoomed_domain_detects_a_wrong_exponent():
    """The zoomed chi^2 has teeth: sampling n = 1000 against the pdf of n = 1050 fails."""
    wi = wi_deg(30)
    domain = ZoomedSphericalDomain([-wi[0], -wi[1], wi[2]])
    sample, _ = BSDFAdapter("ttphong", ttphong(0.2, 0.8, 1000), wi=wi)
    _, pdf = BSDFAdapter("ttphong", ttphong(0.2, 0.8, 1050), wi=wi)
    chi2 = ChiSquareTest(domain, sample, lambda w: pdf(w) * domain.jacobian(w), sample_dim=3,
                         res=101, ires=16, sample_count=1_000_000)
    assert not chi2.run(significance_level=0.01, quiet=True)


# --------------------------------------------------------------------------------------------
#  sample() / eval() / pdf() consistency
# --------------------------------------------------------------------------------------------

KD_BITMAP = [[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]],
             [[0.05, 0.15, 0.25], [0.0, 0.0, 0.0]]]


@pytest.mark.parametrize("n", [1.0, 7.5, 100.0, 1000.0])
def test_sample_weight_is_eval_over_pdf(n):
    count = 100_000
    rng = np.random.default_rng(int(n))
    # wi over the whole sphere (the lower half must give zeros), per-lane uv on a bitmap kd
    # (a texel with kd = 0 exercises p_d = 0), a colored ks
    wi = random_directions(rng, count)
    uv = rng.random((count, 2))
    ks = [0.3, 0.35, 0.4]
    bsdf = mi.load_dict(ttphong(bitmap(KD_BITMAP), ks, n))
    si = surface_interaction(wi, uv)
    ctx = mi.BSDFContext()
    s1, s2 = random_samples(count, seed=int(n))
    bs, weight = bsdf.sample(ctx, si, s1, s2)

    value = bsdf.eval(ctx, si, bs.wo)
    pdf = bsdf.pdf(ctx, si, bs.wo)
    value2, pdf2 = bsdf.eval_pdf(ctx, si, bs.wo)

    weight, value, value2 = (np.array(x).T for x in (weight, value, value2))
    bs_pdf, pdf, pdf2 = (np.array(x) for x in (bs.pdf, pdf, pdf2))
    wo = np.array(bs.wo).T

    np.testing.assert_allclose(np.linalg.norm(wo, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(bs_pdf, pdf, rtol=1e-5, atol=0)
    np.testing.assert_allclose(pdf2, pdf, rtol=1e-6, atol=0)
    np.testing.assert_allclose(value2, value, rtol=1e-6, atol=0)

    ok = bs_pdf > 0
    assert ok.mean() > 0.4  # roughly half of wi are below the surface
    np.testing.assert_allclose(weight[ok] * bs_pdf[ok, None], value[ok], rtol=2e-5, atol=1e-7)
    assert np.all(weight[~ok] == 0)
    # failed samples: wi below the surface, or a lobe sample that went below it
    assert np.all((wi[~ok, 2] <= 0) | (wo[~ok, 2] <= 0))
    assert np.all(np.isfinite(weight))

    # sampled_component / sampled_type are consistent, and both strategies were used
    comp = np.array(bs.sampled_component)[ok]
    typ = np.array(bs.sampled_type)[ok]
    assert set(np.unique(comp)) == {0, 1}
    assert np.all(typ[comp == 0] == int(mi.BSDFFlags.DiffuseReflection))
    assert np.all(typ[comp == 1] == int(mi.BSDFFlags.GlossyReflection))
    assert np.all(np.array(bs.eta) == 1)


def test_gray_sample_weight_is_constant():
    """With gray reflectances p_d = kd/(kd+ks) makes every successful weight exactly kd + ks."""
    count = 50_000
    rng = np.random.default_rng(3)
    wi = random_directions(rng, count)
    wi[:, 2] = np.abs(wi[:, 2])
    bsdf = mi.load_dict(ttphong(0.25, 0.6, 40))
    bs, weight = bsdf.sample(mi.BSDFContext(), surface_interaction(wi), *random_samples(count))
    weight = np.array(weight).T
    ok = np.array(bs.pdf) > 0
    np.testing.assert_allclose(weight[ok], 0.85, rtol=2e-5)


# --------------------------------------------------------------------------------------------
#  White furnace
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 10, 100, 1000])
@pytest.mark.parametrize("theta", [0, 30, 60, 80, 89])
def test_white_furnace(theta, n):
    """Albedo = kd + ks F(theta, n) <= 1, estimated with the BSDF's own sampler (mean weight)
    and, for n <= 100, with uniform hemisphere sampling of eval (independent of sample/pdf)."""
    kd, ks = 0.3, 0.7  # kd + ks = 1: the worst case for energy conservation
    count = 1 << 20
    bsdf = mi.load_dict(ttphong(kd, ks, n))
    si = dr.zeros(mi.SurfaceInteraction3f, count)
    si.wi = mi.Vector3f(wi_deg(theta))
    ctx = mi.BSDFContext()
    s1, s2 = random_samples(count, seed=theta * 7919 + n)

    expected = kd + ks * lobe_fraction(np.radians(theta), n)
    if theta == 0:
        assert abs(expected - (kd + ks)) < 1e-6  # lobe fully above the horizon

    _, weight = bsdf.sample(ctx, si, s1, s2)
    w = np.array(weight, dtype=np.float64)  # (3, count)
    estimate = w.mean(axis=1)
    tol = 5 * w.std(axis=1) / np.sqrt(count) + 2e-4
    np.testing.assert_allclose(estimate, expected, atol=tol.max(), rtol=0)
    assert np.all(estimate <= 1 + tol)

    if n <= 100:
        wo = mi.warp.square_to_uniform_hemisphere(s2)
        f = np.array(bsdf.eval(ctx, si, wo), dtype=np.float64) * (2 * np.pi)
        estimate = f.mean(axis=1)
        tol = 5 * f.std(axis=1) / np.sqrt(count) + 2e-4
        np.testing.assert_allclose(estimate, expected, atol=tol.max(), rtol=0)


def test_lobe_fraction_oracle():
    for theta in (0.3, 1.0, 1.5):
        assert abs(lobe_fraction(theta, 1) - (1 + np.cos(theta)) / 2) < 1e-5
    assert lobe_fraction(np.pi / 2, 1000) == pytest.approx(0.5, abs=2e-3)


# --------------------------------------------------------------------------------------------
#  eval / pdf against numpy
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1.0, 3.7, 30.0, 1000.0])
def test_eval_and_pdf_match_numpy(n):
    count = 20_000
    rng = np.random.default_rng(11 + int(n))
    wi = random_directions(rng, count)
    wo = random_directions(rng, count)
    # half of the wo near the mirror direction, where the lobe is large
    refl = wi * np.array([-1.0, -1.0, 1.0])
    near = refl + rng.normal(scale=1.5 / np.sqrt(n + 1), size=(count, 3))
    wo[::2] = (near / np.linalg.norm(near, axis=1)[:, None])[::2]
    wi32, wo32 = wi.astype(np.float32).astype(np.float64), wo.astype(np.float32).astype(np.float64)

    kd, ks = np.array([0.5, 0.3, 0.1]), np.array([0.2, 0.4, 0.6])
    bsdf = mi.load_dict(ttphong(list(kd), list(ks), n))
    si = surface_interaction(wi32)
    ctx = mi.BSDFContext()
    wo_mi = to_vec(wo32)

    value = np.array(bsdf.eval(ctx, si, wo_mi)).T
    ref = eval_numpy(kd, ks, n, wi32, wo32)
    assert np.count_nonzero(ref[:, 2]) > count / 8
    np.testing.assert_allclose(value, ref, rtol=2e-4 * max(1.0, n / 100), atol=1e-6)

    pdf = np.array(bsdf.pdf(ctx, si, wo_mi))
    np.testing.assert_allclose(pdf, pdf_numpy(kd, ks, n, wi32, wo32),
                               rtol=2e-4 * max(1.0, n / 100), atol=1e-6)

    # component selection: by index and by type
    for ctx, diffuse, glossy in [
            (mi.BSDFContext(mi.TransportMode.Radiance, _ALL, 0), True, False),
            (mi.BSDFContext(mi.TransportMode.Radiance, _ALL, 1), False, True),
            (mi.BSDFContext(mi.TransportMode.Radiance,
                            int(mi.BSDFFlags.DiffuseReflection)), True, False),
            (mi.BSDFContext(mi.TransportMode.Radiance,
                            int(mi.BSDFFlags.GlossyReflection)), False, True),
            (mi.BSDFContext(mi.TransportMode.Radiance,
                            int(mi.BSDFFlags.DeltaReflection)), False, False)]:
        value = np.array(bsdf.eval(ctx, si, wo_mi)).T
        ref = eval_numpy(kd, ks, n, wi32, wo32, diffuse=diffuse, glossy=glossy)
        np.testing.assert_allclose(value, ref, rtol=2e-4 * max(1.0, n / 100), atol=1e-6)
        pdf = np.array(bsdf.pdf(ctx, si, wo_mi))
        valid = (wi32[:, 2] > 0) & (wo32[:, 2] > 0)
        cos_r = np.maximum(np.sum(refl.astype(np.float32) * wo32, axis=1), 0)
        ref_pdf = np.zeros(count)
        if diffuse:
            ref_pdf = wo32[:, 2] / np.pi
        elif glossy:
            ref_pdf = (n + 1) / (2 * np.pi) * cos_r ** n
        np.testing.assert_allclose(pdf, np.where(valid, ref_pdf, 0),
                                   rtol=2e-4 * max(1.0, n / 100), atol=1e-6)


def test_flags_and_diffuse_reflectance():
    bsdf = mi.load_dict(ttphong([0.4, 0.3, 0.2], 0.3, 50))
    assert bsdf.component_count() == 2
    assert mi.has_flag(bsdf.flags(0), mi.BSDFFlags.DiffuseReflection)
    assert mi.has_flag(bsdf.flags(1), mi.BSDFFlags.GlossyReflection)
    assert mi.has_flag(bsdf.flags(), mi.BSDFFlags.FrontSide)
    assert not mi.has_flag(bsdf.flags(), mi.BSDFFlags.BackSide)
    assert not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Delta)
    si = surface_interaction([[0, 0, 1]])
    np.testing.assert_allclose(np.array(bsdf.eval_diffuse_reflectance(si)).ravel(),
                               [0.4, 0.3, 0.2], rtol=1e-6)
    s = str(bsdf)
    assert s.startswith("TTPhongBSDF[") and "exponent = 50" in s
    assert ".. pluginparameters::" in type(bsdf).__doc__


def test_exponent_gradient_is_finite():
    """d eval / d n is finite everywhere, including where the lobe is exactly zero."""
    bsdf = mi.load_dict(ttphong(0.3, 0.5, 20))
    params = mi.traverse(bsdf)
    dr.enable_grad(params["exponent"])
    params.update()
    si = surface_interaction([[0.3, 0, 0.95]] * 3)
    wo = to_vec([[-0.3, 0, 0.95], [0.9, 0, 0.43], [-0.5, 0.1, 0.86]])
    value = bsdf.eval(mi.BSDFContext(), si, wo)
    dr.backward(dr.sum(value, axis=None))
    grad = np.array(dr.grad(params["exponent"]))
    assert np.all(np.isfinite(grad)) and grad[0] != 0


# --------------------------------------------------------------------------------------------
#  Parameters: validation, traversal, XML
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("params,match", [
    (dict(kd=0.7, ks=0.4), r"diffuse_reflectance \+ specular_reflectance <= 1.*1\.1"),
    (dict(kd=[0.5, 0.9, 0.1], ks=0.2), r"<= 1 in every channel.*channel 1"),
    (dict(kd=0.5, ks=[0.1, 0.2, 0.6]), r"diffuse_reflectance \+ specular_reflectance"),
    (dict(n=0.5), r"'exponent' must be a finite float >= 1, got 0.5"),
    (dict(n=float("nan")), r"'exponent' must be a finite float >= 1"),
    (dict(kd=-0.1), r"'diffuse_reflectance' must lie in \[0, 1\]"),
    (dict(ks=1.5, kd=0.0), r"'specular_reflectance' must lie in \[0, 1\]"),
    (dict(kd=bitmap([[[0.9, 0.1, 0.1]]] * 2), ks=0.2), r"energy conservation"),
    (dict(kd=bitmap([[[0.5, -0.1, 0.1]]] * 2)), r"'diffuse_reflectance' must lie in \[0, 1\]"),
])
def test_bad_parameters_raise(params, match):
    kw = dict(kd=0.5, ks=0.2, n=30.0)
    kw.update(params)
    with pytest.raises(RuntimeError, match=match):
        mi.load_dict(ttphong(**kw))


def test_bad_exponent_type_and_xml_error():
    d = ttphong()
    d["exponent"] = {"type": "uniform", "value": 3.0}
    with pytest.raises(RuntimeError, match="'exponent' must be a float >= 1"):
        mi.load_dict(d)
    xml = ('<bsdf version="3.0.0" type="ttphong"><float name="diffuse_reflectance" '
           'value="0.9"/><float name="specular_reflectance" value="0.3"/></bsdf>')
    with pytest.raises(RuntimeError, match="energy conservation"):
        mi.load_string(xml)


def test_valid_edge_cases_load():
    mi.load_dict(ttphong(0.7, 0.3, 1.0))             # kd + ks = 1 exactly, n = 1
    mi.load_dict(ttphong(0.0, 0.0, 1e4))
    mi.load_dict(ttphong([1.0, 0.0, 0.5], [0.0, 1.0, 0.5]))
    # two textures whose maxima add up to more than 1 (pointwise sum 1): a warning, no error
    mi.load_dict(ttphong(bitmap([[[0.8] * 3, [0.2] * 3]]), bitmap([[[0.2] * 3, [0.8] * 3]])))
    b = mi.load_dict({"type": "ttphong"})            # defaults
    assert "exponent = 30" in str(b)


def test_xml_loading():
    xml = """<bsdf version="3.0.0" type="ttphong">
        <rgb name="diffuse_reflectance" value="0.4, 0.3, 0.2"/>
        <spectrum name="specular_reflectance" value="0.3"/>
        <float name="exponent" value="50"/>
    </bsdf>"""
    bsdf = mi.load_string(xml)
    si = surface_interaction([[0, 0, 1]])
    kd = bsdf.eval_attribute_3("diffuse_reflectance", si)
    ks = bsdf.eval_attribute_3("specular_reflectance", si)
    n = bsdf.eval_attribute_1("exponent", si)
    np.testing.assert_allclose(np.array(kd).ravel(), [0.4, 0.3, 0.2], rtol=1e-6)
    np.testing.assert_allclose(np.array(ks).ravel(), [0.3] * 3, rtol=1e-6)
    np.testing.assert_allclose(np.array(n), [50.0])


def test_traverse_and_update_without_recompilation():
    bsdf = mi.load_dict(ttphong([0.4, 0.3, 0.2], 0.3, 20))
    params = mi.traverse(bsdf)
    assert {"diffuse_reflectance.value", "specular_reflectance.value",
            "exponent"} <= set(params.keys())
    assert mi.ParamFlags(params.flags("exponent")) == mi.ParamFlags.Differentiable

    wi = np.array([[0.3, 0.1, 0.95]])
    wo = np.array([[-0.28, -0.12, 0.95]])
    wi /= np.linalg.norm(wi)
    wo /= np.linalg.norm(wo)
    si, wo_mi = surface_interaction(wi), to_vec(wo)

    def evaluate():
        v = bsdf.eval(mi.BSDFContext(), si, wo_mi)
        dr.eval(v)
        return np.array(v).T

    evaluate()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for i, n in enumerate([35.0, 80.0, 300.0]):
            params["exponent"] = n
            params["diffuse_reflectance.value"] = mi.Color3f(0.1 * i, 0.2, 0.3)
            params.update()
            if i == 1:
                dr.kernel_history()  # forget the kernels of the first update
            value = evaluate()
            np.testing.assert_allclose(
                value, eval_numpy([0.1 * i, 0.2, 0.3], 0.3, n, wi, wo), rtol=1e-4)
        history = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert history and all(k["cache_hit"] for k in history)

    params["exponent"] = 0.5
    with pytest.raises(ValueError, match="'exponent' must be a finite float >= 1"):
        params.update()
    params["exponent"] = 10.0
    params["diffuse_reflectance.value"] = mi.Color3f(0.9, 0.2, 0.3)
    with pytest.raises(ValueError, match="energy conservation"):
        params.update()


# --------------------------------------------------------------------------------------------
#  Attributes through si.bsdf() (BSDFPtr), as an integrator reads them
# --------------------------------------------------------------------------------------------

def _attribute_scene():
    """Three unit squares at x = 0, 3, 6: ttphong (bitmap kd, n = 10), ttphong (RGB kd,
    n = 200), stock diffuse; rays at x = 0.5, 3.1, 6.3 and one miss at x = 10."""
    def rect(x, bsdf):
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([x, 0, 0]),
                "bsdf": bsdf}
    scene = mi.load_dict({
        "type": "scene",
        "a": rect(0, ttphong(bitmap(KD_BITMAP), 0.25, 10)),
        "b": rect(3, ttphong([0.4, 0.3, 0.2], [0.1, 0.2, 0.3], 200)),
        "c": rect(6, {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}),
    })
    ray = mi.Ray3f(mi.Point3f([0.5, 3.1, 6.3, 10.0], [-0.5, 0.2, 0.1, 0.0], [1, 1, 1, 1]),
                   mi.Vector3f(0, 0, -1))
    si = scene.ray_intersect(ray)
    return scene, si


def test_attributes_through_bsdf_ptr(clean):
    scene, si = _attribute_scene()
    bsdf = si.bsdf()
    assert isinstance(bsdf, mi.BSDFPtr)
    assert np.array(si.is_valid()).tolist() == [True, True, True, False]

    kd_a = mi.load_dict(bitmap(KD_BITMAP)).eval_3(si)  # the texture itself, for lane 0
    kd_a = np.array(kd_a)[:, 0]

    np.testing.assert_array_equal(np.array(bsdf.has_attribute("exponent")),
                                  [True, True, False, False])
    np.testing.assert_array_equal(np.array(bsdf.has_attribute("specular_reflectance")),
                                  [True, True, False, False])
    np.testing.assert_array_equal(np.array(bsdf.has_attribute("reflectance")),
                                  [False, False, True, False])
    # per-lane exponent (0 on lanes without the attribute: stock diffuse and misses)
    np.testing.assert_allclose(np.array(bsdf.eval_attribute_1("exponent", si)),
                               [10, 200, 0, 0])
    np.testing.assert_allclose(np.array(bsdf.eval_attribute("exponent", si))[:, :2],
                               [[10, 200]] * 3)
    ks = np.array(bsdf.eval_attribute_3("specular_reflectance", si))
    np.testing.assert_allclose(ks[:, :2].T, [[0.25] * 3, [0.1, 0.2, 0.3]], rtol=1e-6)
    ks1 = np.array(bsdf.eval_attribute_1("specular_reflectance", si))
    np.testing.assert_allclose(ks1[:2], [0.25, 0.2], rtol=1e-6)
    kd = np.array(bsdf.eval_attribute_3("diffuse_reflectance", si))
    np.testing.assert_allclose(kd[:, 0], kd_a, rtol=1e-6)
    np.testing.assert_allclose(kd[:, 1], [0.4, 0.3, 0.2], rtol=1e-6)
    # eval_diffuse_reflectance works for both BSDFs: the portable way to read kd
    kd = np.array(bsdf.eval_diffuse_reflectance(si))
    np.testing.assert_allclose(kd[:, :3].T, [kd_a, [0.4, 0.3, 0.2], [0.7, 0.6, 0.5]],
                               rtol=1e-6)
    np.testing.assert_allclose(kd[:, 3], 0)
    del scene, si, bsdf


@dr.syntax
def _read_in_symbolic_loop(scene, ray, steps):
    """Integrator-style kernel: a symbolic loop reading kd, ks, n per lane each iteration."""
    si = scene.ray_intersect(ray)
    bsdf = si.bsdf()
    acc = mi.Color3f(0.0)
    i = mi.UInt32(0)
    while i < steps:
        has = bsdf.has_attribute("exponent")
        n = bsdf.eval_attribute_1("exponent", si, has)
        ks = bsdf.eval_attribute_3("specular_reflectance", si, has)
        kd = bsdf.eval_diffuse_reflectance(si, si.is_valid())
        acc += kd + dr.select(has, ks * n, 0.0)
        i += 1
    return acc


def test_attributes_in_symbolic_loop(clean):
    scene, _ = _attribute_scene()
    ray = mi.Ray3f(mi.Point3f([3.1, 6.3, 10.0], [0.2, 0.1, 0.0], [1, 1, 1]),
                   mi.Vector3f(0, 0, -1))
    acc = np.array(_read_in_symbolic_loop(scene, ray, mi.UInt32(3))).T
    ref = 3 * np.array([[0.4 + 0.1 * 200, 0.3 + 0.2 * 200, 0.2 + 0.3 * 200],
                        [0.7, 0.6, 0.5], [0, 0, 0]])
    np.testing.assert_allclose(acc, ref, rtol=1e-5)
    del scene


# --------------------------------------------------------------------------------------------
#  Light transport: importance mode, Mitsuba's integrators
# --------------------------------------------------------------------------------------------

def test_importance_mode_is_the_adjoint():
    """TransportMode.Importance evaluates f*(wi, wo) cos(theta_o) = f(wo, wi) cos(theta_o)."""
    count = 10_000
    rng = np.random.default_rng(5)
    a, b = random_directions(rng, count), random_directions(rng, count)
    a[:, 2], b[:, 2] = np.abs(a[:, 2]) + 1e-3, np.abs(b[:, 2]) + 1e-3
    a, b = (x / np.linalg.norm(x, axis=1)[:, None] for x in (a, b))
    bsdf = mi.load_dict(ttphong([0.3, 0.2, 0.1], [0.5, 0.6, 0.7], 8.0))
    radiance = mi.BSDFContext(mi.TransportMode.Radiance)
    importance = mi.BSDFContext(mi.TransportMode.Importance)
    f_imp = np.array(bsdf.eval(importance, surface_interaction(a), to_vec(b))).T / b[:, 2:3]
    f_rad = np.array(bsdf.eval(radiance, surface_interaction(b), to_vec(a))).T / a[:, 2:3]
    np.testing.assert_allclose(f_imp, f_rad, rtol=2e-4, atol=1e-6)
    # and the sample weight is still eval/pdf
    si = surface_interaction(a)
    bs, weight = bsdf.sample(importance, si, *random_samples(count))
    ok = np.array(bs.pdf) > 0
    value = np.array(bsdf.eval(importance, si, bs.wo)).T
    np.testing.assert_allclose((np.array(weight).T * np.array(bs.pdf)[:, None])[ok], value[ok],
                               rtol=2e-5, atol=1e-7)


@pytest.mark.parametrize("integrator", ["path", "direct"])
@pytest.mark.parametrize("theta,n", [(0, 30), (60, 10), (80, 1000)])
def test_render_furnace(clean, integrator, theta, n):
    """A plane seen head-on by an orthographic camera under a constant unit environment: every
    pixel is the albedo kd + ks F(theta, n), through Mitsuba's own integrators (MIS of BSDF and
    emitter sampling, i.e. sample(), eval() and pdf() together)."""
    kd, ks = 0.3, 0.7
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator} if integrator == "direct"
        else {"type": integrator, "max_depth": 2},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1024}},
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "plane": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().rotate([0, 1, 0], theta).scale(10),
                  "bsdf": ttphong(kd, ks, n)},
    })
    img = np.array(mi.render(scene), dtype=np.float64)
    expected = kd + ks * lobe_fraction(np.radians(theta), n)
    tol = 5 * img.std() / np.sqrt(img[..., 0].size) + 1e-3
    assert abs(img.mean() - expected) < tol
    del scene


def test_path_and_light_tracing_agree(clean):
    """path (radiance) and ptracer (importance) render the same image of a glossy plane lit by
    a small area light; this needs the adjoint evaluation in importance mode."""
    def render(integrator, spp):
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": integrator, "max_depth": 2, "hide_emitters": True},
            "sensor": {"type": "perspective", "fov": 30,
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, -3, 3],
                                                                  target=[0, 0, 0], up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                "pixel_format": "rgb", "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": spp}},
            "light": {"type": "rectangle",
                      "to_world": mi.ScalarTransform4f().translate([0, 1.5, 1.5])
                      .rotate([1, 0, 0], 135).scale(0.5),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 10.0}}},
            "plane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(3),
                      "bsdf": ttphong(0.2, 0.7, 20)},
        })
        img = np.array(mi.render(scene), dtype=np.float64)[..., 0]
        del scene
        return img

    path, light = render("path", 2048), render("ptracer", 16384)
    # 4 x 4 blocks of 4 x 4 pixels
    blocks = [x.reshape(4, 4, 4, 4).mean(axis=(1, 3)) for x in (path, light)]
    np.testing.assert_allclose(blocks[1], blocks[0], rtol=0.04, atol=0.01)
    assert abs(light.mean() / path.mean() - 1) < 0.01
