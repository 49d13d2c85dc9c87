"""Float32 accuracy of small and distant lights (issue 11, docs/design.md §10).

* The sweep: random lights with size/distance s in 2e-1 ... 2e-6, the shading point 1 ... 1e4
  from the world origin, n in {1, 10, 100, 1e3, 1e4}, the whole light >= 1 deg above the clip
  horizon, axes: the normal (the diffuse term), near the light, about a lobe width off it, and
  uniformly random. Float32 against Float64 **on the same float32 inputs** (the integrator's:
  the reference point relative to the shading point, rounded in float32, and the corners' float32
  offsets from it), the error measured relative to I + (2/(n+1)) I_1 (I_1: n = 1 about the
  light's own direction). Target 2e-5.
  - Asserted for every s in 2e-1 ... 2e-6 and n in 1 ... 1e4, and for the diffuse term (n = 1
    about the normal) at every s. Larger lights seen by narrow lobes need the edge terms formed
    in the lobe's frame and the R-form (docs/design.md §10.5).
  - Negative control: the old edge sum alone on the old inputs fails the target by >= 10x there.
* The fan rule against the independent brute force (tests/helpers/bruteforce.py) in Float64, convex and
  non-convex lights: within its proven bound (0.1 tol (2/(n+1)) I_1) -- the bound is honest.
* The R-form (the edge sum as winding - sum R_e, docs/design.md §10.5) in Float64 against the brute
  force, forced everywhere and as chosen, and a negative control (R cut too early fails).
* Small lights straddling a horizon (edge form) against the brute force, with the tolerance of
  tests/render/test_geometry.py: as good as before.
* The edge buffer's reference point: corners = centre + centre_lo + offsets, per group.
"""
import functools
import math

import numpy as np
import pytest

import drjit as dr
import mitsuba as mi
from drjit.llvm.ad import Array3f64

from helpers import bruteforce as bf
from helpers import small_lights as sl
from helpers.small_lights import unit
from mitsuba_hintegral.render import geometry, polygons, small_light

TARGET = 2e-5
TOL = 1e-5
NS = (1.0, 10.0, 100.0, 1e3, 1e4)
LANES = 60


def cells(sizes, ns, seed):
    return sl.cells(np.random.default_rng(seed), sizes, ns, LANES)


def errors(cases, old=False):
    return sl.errors(cases, TOL, old)


def worst(e, labels):
    i = int(np.argmax(e))
    return f"max {e[i]:.3g} at (s, D, n, axis) = {labels[i]}"


@pytest.mark.parametrize("s", [2e-4, 2e-5, 2e-6])
def test_sweep_small_lights_meet_target(s):
    cases, labels = cells([s], NS, seed=int(-math.log10(s) * 7))
    e = errors(cases)
    assert e.max() <= TARGET, worst(e, labels)


def test_sweep_diffuse_term_meets_target_at_every_size():
    """n = 1 about the normal (the integrator's diffuse term), s = 2e-1 ... 2e-6."""
    cases, labels = cells([2e-1, 2e-2, 2e-3, 2e-4, 2e-5, 2e-6], (1.0,), seed=13)
    e = errors(cases)
    assert e.max() <= TARGET, worst(e, labels)


def test_sweep_2e3_meets_target_up_to_n_1000():
    cases, labels = cells([2e-3], NS[:-1], seed=3)
    e = errors(cases)
    assert e.max() <= TARGET, worst(e, labels)


@pytest.mark.parametrize("s,ns", [(2e-3, (1e4,)), (2e-2, NS), (2e-1, NS)])
def test_sweep_larger_lights_target(s, ns):
    """The edge-sum regime (narrow lobes over lights the fan rule cannot take): the edge terms in
    the lobe's frame and, off the light's edges, the R-form (docs/design.md §10.5)."""
    cases, labels = cells([s], ns, seed=5)
    e = errors(cases)
    assert e.max() <= TARGET, worst(e, labels)


def test_negative_control_old_edge_sum_fails():
    """The edge sum alone, on the corners the integrator used to form (a - x), misses the target
    by far for small lights (so the sweep above can fail)."""
    cases, labels = cells([2e-4], (1.0, 100.0), seed=9)
    e = errors(cases, old=True)
    near = np.array([lab[1] == 1.0 for lab in labels])    # inputs not yet destroyed by a - x
    assert np.max(e[near]) > 10 * TARGET
    assert np.max(e) > 1e3 * TARGET


# ---- the fan rule against the brute force --------------------------------------------------
DART = np.array([[0.0, 1.0], [-0.8, -0.7], [0.0, -0.1], [0.8, -0.7]])
STAR = np.stack([np.where(np.arange(10) % 2 == 0, 1.0, 0.4) * np.cos(np.arange(10) * math.pi / 5),
                 np.where(np.arange(10) % 2 == 0, 1.0, 0.4) * np.sin(np.arange(10) * math.pi / 5)], 1)


def _v3(v):
    """A Float64 vector of opaque components: a literal would trace one kernel per case."""
    return Array3f64(*[dr.opaque(dr.llvm.ad.Float64, float(t)) for t in v])


def _place(xy, C, nrm, scale):
    e1 = unit(np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0]))
    e2 = np.cross(nrm, e1)
    return C + scale * (xy[:, :1] * e1 + xy[:, 1:] * e2)


def fan_cases():
    rng = np.random.default_rng(77)
    out = []
    for i in range(18):
        shape = (DART, STAR, DART[[0, 1, 3]])[i % 3]
        C = unit(rng.normal(size=3)) * rng.uniform(1, 3)
        nrm = unit(-unit(C) + 0.4 * unit(rng.normal(size=3)))
        s = (1e-2, 2e-3, 3e-4)[i % 3 if i < 9 else (i // 3) % 3]
        V = _place(shape, C, nrm, s * np.linalg.norm(C))
        n = (1.0, 10.0, 100.0, 1000.0, 7.5, 1e4)[i % 6]
        A = unit(unit(C) + rng.uniform(0, 2) / math.sqrt(n + 1) * unit(rng.normal(size=3)))
        N = unit(unit(C) + 0.8 * unit(rng.normal(size=3)))
        out.append((V, A, N, n))
    return out


def test_fan_rule_within_its_bound_against_bruteforce():
    """Float64: where the fan rule is used, |value - brute force| <= 0.1 tol (2/(n+1)) I_1."""
    cs = fan_cases()
    used = 0
    for V, A, N, n in cs:
        Vec = Array3f64
        verts = [_v3(v) for v in V]
        c = sum(verts[1:], verts[0]) * (1 / len(verts))
        use, _ = geometry._small_light(geometry._Lobe(dr.normalize(_v3(A)), dr.normalize(_v3(N)), dr.opaque(dr.llvm.ad.Float64, n + 1)),
                                       c, [v - c for v in verts], TOL)
        got = float(geometry.lobe_integral(_v3(A), n, verts, tol=TOL, clip_normal=_v3(N))[0])
        ref, rerr = bf.lobe_reference(V, A, n, N, rtol=1e-12)
        I1, _ = bf.lobe_reference(V, unit(V.mean(0)), 1.0, rtol=1e-12)
        if bool(use[0]):
            used += 1
            assert abs(got - ref) <= 0.1 * TOL * 2 / (n + 1) * I1 + rerr, (n, got, ref)
    assert used >= 12


# ---- the R-form against the brute force (docs/design.md §10.5) ------------------------------
@functools.lru_cache(maxsize=1)
def rest_cases():
    """Float64 lights of the sweep's kinds where the edge sum is used (s = 2e-1 ... 2e-3; narrow
    lobes near, about a lobe width off, and far from the light), with their brute-force values:
    (p, offsets, A, N, n, reference, its error bound, I_1)."""
    rng = np.random.default_rng(21)
    out = []
    for s, n, kind in ((2e-1, 10.0, "random"), (2e-1, 1e3, "lobe"), (2e-2, 1e3, "lobe"),
                       (2e-2, 1e4, "near"), (2e-3, 1e4, "lobe"), (2e-3, 1e4, "near")):
        c = sl.make_cases(rng, 1, s, 1.0, n, kind)
        p, O, A, N = (c[k][0].astype(np.float64) for k in ("p", "off", "A", "N"))
        ref, rerr = bf.lobe_reference(p + O, A, n, N, rtol=1e-8)
        I1, _ = bf.lobe_reference(p + O, unit(p), 1.0, rtol=1e-8)
        out.append((p, O, A, N, n, ref, rerr, I1))
    return out


def _rest_values(monkeypatch, rest_c=None, rest_q=None):
    """lobe_integral (Float64) of rest_cases(), with REST_C / REST_Q patched if given."""
    if rest_c is not None:
        monkeypatch.setattr(small_light, "REST_C", rest_c)
    if rest_q is not None:
        monkeypatch.setattr(small_light, "REST_Q", rest_q)
    return [float(geometry.lobe_integral(_v3(A), n, [_v3(o) for o in O], tol=TOL,
                                         clip_normal=_v3(N), center=_v3(p))[0])
            for p, O, A, N, n, *_ in rest_cases()]


def _worst(values):
    """max of |value - brute force| / (I + 2/(n+1) I_1), the brute force's own bound subtracted."""
    return max((abs(v - ref) - rerr) / (ref + 2 / (n + 1) * I1)
               for v, (*_, n, ref, rerr, I1) in zip(values, rest_cases()))


def test_rest_form_against_bruteforce(monkeypatch):
    """Float64, the default choice of forms (R-form where cos^(n+1) <= 1/2 on the boundary, else
    the L-form in the lobe's frame or the fan rule) against the brute force: within a tenth of
    the sweep's target (where the L-form is chosen its kernel tolerance tol = 1e-5 shows: up to
    ~1e-6). The R-form is taken in at least a third of the cases (its value differs from the
    L-form's)."""
    got = _rest_values(monkeypatch)
    assert _worst(got) <= 0.1 * TARGET
    never = _rest_values(monkeypatch, rest_c=-1.0)
    used = [g != v for g, v in zip(got, never)]
    assert sum(used) >= len(used) // 3
    # where it is taken, the R-form is far closer than the kernel tolerance
    assert _worst([g if u else ref for g, u, (*_, ref, _e, _i) in zip(got, used, rest_cases())]) <= 1e-7


def test_rest_form_negative_control(monkeypatch):
    """R's integrand cut at e^-2 of its start instead of e^-30: the test above fails by far."""
    assert _worst(_rest_values(monkeypatch, rest_q=2.0)) > 1e-4


def _rest_pieces(count=120000, seed=3):
    """Pieces (n + 1, sigma, lambda1, dlambda) of the R-form's domain ((k cos lambda1)^(n+1) <= 1/2),
    as float32 values: n = 0 ... 1e4 (log-uniform), sigma = 1e-4 ... 1, lambda1 = 0 in 30 %, piece
    lengths from 1e-5 of the rest of the quarter arc to all of it (the renderer's short edges and
    the long ones)."""
    rng = np.random.default_rng(seed)
    n1 = 1 + np.exp(rng.uniform(0, math.log(1e4), count))
    sigma = np.exp(rng.uniform(math.log(1e-4), 0, count))
    lam1 = np.where(rng.random(count) < 0.3, 0.0, rng.uniform(0, math.pi / 2, count) * rng.random(count) ** 2)
    n1, sigma, lam1 = (a.astype(np.float32).astype(np.float64) for a in (n1, sigma, lam1))
    k = np.sqrt(1 - sigma ** 2)
    keep = n1 * np.log(np.maximum(k * np.cos(lam1), 1e-300)) <= math.log(0.5)
    n1, sigma, lam1 = n1[keep], sigma[keep], lam1[keep]
    frac = np.where(rng.random(len(n1)) < 0.3, 1.0, np.exp(rng.uniform(math.log(1e-5), 0, len(n1))))
    dlam = ((math.pi / 2 - lam1) * frac).astype(np.float32).astype(np.float64)
    dlam = np.minimum(dlam, np.float32(math.pi / 2) - lam1)
    return n1, sigma, lam1, dlam


def _rest_reference(n1, sigma, lam1, dlam):
    """R of the pieces in Float64 by a composite Gauss-Legendre rule of its own (5 graded panels
    x 24 points) on [lambda1, lambda_t] with the integrand cut at e^-45 of its start (the cut-off
    part is below 1e-19 of it)."""
    k = np.sqrt(1 - sigma ** 2)
    c1 = np.cos(lam1)
    lam_t = np.arccos(np.minimum(c1 * np.exp(-45.0 / n1), 1.0))
    h = np.maximum(np.minimum(dlam, lam_t - lam1), 0)
    t, w = np.polynomial.legendre.leggauss(24)
    acc = 0.0
    for a0, a1 in ((0, .02), (.02, .08), (.08, .2), (.2, .45), (.45, 1)):
        for ti, wi in zip(0.5 * (t + 1), 0.5 * w):
            lam = lam1 + h * (a0 + (a1 - a0) * ti)
            D = sigma ** 2 + k ** 2 * np.sin(lam) ** 2
            acc = acc + (a1 - a0) * wi * np.exp(0.5 * n1 * np.log1p(-D)) / D
    return sigma * h * acc


def _rest_tiered(n1, sigma, lam1, dlam):
    """small_light.rest as the renderer calls it (no derivatives: the one-panel rules of
    REST_TIERS where the integrand varies little over the piece), in Float64, so that what is
    measured is the rules' error and not Float32 rounding (the renderer's Float32 values are
    checked against lobe_integral by the tests below)."""
    F = dr.llvm.ad.Float64
    sig = F(sigma)
    return np.array(small_light.rest(F(n1), sig, dr.sqrt(dr.fma(-sig, sig, 1)), F(lam1), F(dlam)))


def _tier_of(n1, sigma, lam1, dlam):
    """The rule the Float64 log-variation a = log(g(lambda1) / g(lambda1 + dlambda)) selects."""
    k2 = 1 - sigma ** 2
    D = lambda lam: sigma ** 2 + k2 * np.sin(lam) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        a = n1 * np.log(np.cos(lam1) / np.cos(lam1 + dlam)) + np.log(D(lam1 + dlam) / D(lam1))
    (a_lo, _), (a_hi, _) = small_light.REST_TIERS
    return np.where(a <= a_lo, 0, np.where(a <= a_hi, 1, 2))


def test_rest_tiers_against_reference():
    """R by the renderer's rules (the one-panel 5- and 8-point rules where the log-variation a of
    the integrand over the piece is <= 1.5 and <= 4.5, else the two-panel 16-point rule up to the
    cut; docs/design.md §10.5) against a rule of the test's own: relative error <= 1e-6 (the
    16-point rule's own is ~3.4e-7), with every rule taken by many pieces."""
    pieces = _rest_pieces()
    ref, got = _rest_reference(*pieces), _rest_tiered(*pieces)
    tier = _tier_of(*pieces)
    assert all(np.count_nonzero(tier == t) >= 2000 for t in (0, 1, 2)), np.bincount(tier)
    ok = ref > 1e-200
    assert np.count_nonzero(ok) >= 0.8 * len(ref)
    rel = np.abs(got[ok] / ref[ok] - 1)
    assert rel.max() <= 1e-6, rel.max()


def test_rest_tiers_negative_control(monkeypatch):
    """The 5-point rule taken wherever a <= 4.5 (in place of the 8-point rule between 1.5 and
    4.5): the test above fails by more than 3x (measured 4.9e-6)."""
    monkeypatch.setattr(small_light, "REST_TIERS", ((4.5, 5), (4.5, 8)))
    pieces = _rest_pieces()
    ref, got = _rest_reference(*pieces), _rest_tiered(*pieces)
    ok = ref > 1e-200
    assert np.abs(got[ok] / ref[ok] - 1).max() > 3e-6


def test_horizon_straddling_small_lights_as_before():
    """Small lights cut by N's horizon use the edge form; same tolerance as test_geometry.py."""
    rng = np.random.default_rng(5)
    for i in range(8):
        C = unit(rng.normal(size=3)) * 2.0
        nrm = unit(-unit(C) + 0.3 * unit(rng.normal(size=3)))
        V = _place(DART if i % 2 else STAR, C, nrm, 2e-3 * 2.0)
        X = V.mean(0)
        N = unit(np.cross(unit(X), unit(rng.normal(size=3))))      # horizon through the light
        assert np.min(V @ N) < 0 < np.max(V @ N)
        n = (1.0, 100.0)[i % 2]
        A = N if n == 1.0 else unit(unit(X) + 0.05 * unit(rng.normal(size=3)))
        ref, _ = bf.lobe_reference(V, A, n, N)
        S = bf.edge_abs_sum(V, A, n, N)
        got = float(geometry.lobe_integral(_v3(A), n, [_v3(v) for v in V], tol=TOL,
                                           clip_normal=_v3(N))[0])
        assert abs(got - ref) <= 3 * TOL * ref + TOL * S / (n + 1), (i, got, ref)


def test_edge_buffer_reference_point():
    """Per group: centre (float32) + centre_lo + offsets = the corners; radius and fan ratio."""
    sq = np.array([[1e4, 0, 5], [1e4 + 0.02, 0, 5], [1e4 + 0.02, 0.02, 5], [1e4, 0.02, 5]])
    Lshape = np.array([[0, 0, 1], [2, 0, 1], [2, 1, 1], [1, 1, 1], [1, 2, 1], [0, 2, 1]], float)
    hole = np.array([[0.2, 0.2, 1], [0.2, 0.6, 1], [0.6, 0.6, 1], [0.6, 0.2, 1]])
    buf = polygons.edge_buffer([(np.array([0, 0, 1.0]), [sq], (1, 1, 1)),
                                (np.array([0, 0, 1.0]), [Lshape, hole], (1, 1, 1))])
    c = buf["center"]
    assert np.array_equal(c, c.astype(np.float32).astype(np.float64))
    corners = c + buf["center_lo"] + buf["oa"]
    np.testing.assert_allclose(corners, buf["a"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c[0] + buf["center_lo"][0], [1e4 + 0.01, 0.01, 5], rtol=0, atol=1e-9)
    assert np.all(np.abs(buf["oa"][:4]) <= 0.0101)              # small: relative to the light
    np.testing.assert_allclose(buf["radius"][0], math.sqrt(2) * 0.01, rtol=1e-5)
    assert buf["fan"][0] == pytest.approx(1.0)
    assert buf["fan"][4] > 1.0                                    # L minus a hole: not star-shaped
    assert len(set(buf["fan"][4:])) == 1 and len(set(buf["radius"][4:])) == 1


def test_bound_is_infinite_without_a_disc():
    """No disc of analyticity (light on the axis' horizon): the bound is +inf, the rule unused."""
    T = dr.llvm.ad.Float64
    lb = small_light.log_bound(T(101.0), T(0.0), T(1.0), T(1e-3), T(1.0))
    assert math.isinf(float(lb[0]))


# ---- the renderer's specular term: the lobe's frame and the R-form (docs/design.md §10.4) -------
def _render_lanes(rng, s, n, kind, lanes):
    """Shading points, normals and lobe axes (Float64 numpy) around the 1 x 0.7 light of
    :func:`_light_scene` at size/distance s, as the sweep's cells (tests/helpers/small_lights.py):
    the light faces the point (<= ~50 deg off its normal) and lies >= 1 deg above the clip
    horizon; axes ``near`` (within ~3 s of the light), ``lobe`` (0.3 ... 3 lobe widths off it),
    ``random``."""
    u = unit(np.array([0.0, 0.0, 1.0]) + 0.6 * unit(rng.normal(size=(lanes, 3))))
    u = np.where(u[:, 2:3] > 0.6, u, unit(u * [1, 1, 0] + [0, 0, 1.0]))   # x -> light, up
    x = -u / s                                       # the light's centre at the origin
    e1 = unit(np.cross(u, rng.normal(size=(lanes, 3))))   # a unit vector normal to u
    el = np.radians(rng.uniform(1.0, 89.0, lanes)) + 0.7 * s
    N = np.sin(el)[:, None] * u + np.cos(el)[:, None] * e1   # u at elevation el above N's plane
    if kind == "near":
        A = unit(u + s * rng.uniform(0, 3, lanes)[:, None] * unit(rng.normal(size=(lanes, 3))))
    elif kind == "lobe":
        A = unit(u + rng.uniform(0.3, 3, lanes)[:, None] / math.sqrt(n) * unit(rng.normal(size=(lanes, 3))))
    else:
        A = unit(rng.normal(size=(lanes, 3)))
    return x, N, A


def _light_scene():
    return mi.load_dict({
        "type": "scene",
        "light": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], 180).scale([0.5, 0.35, 1]),
                  "emitter": {"type": "ttarea", "radiance": {"type": "rgb", "value": 1.0}}}})


def _renderer_values(edges, xv, Nv, Av, n1):
    """I = 2 pi acc / (n+1) of the integrator's loop (k_d = 0, k_s = 1, radiance 1) per lane."""
    from mitsuba_hintegral.render import edge_loop, lanes
    L = dr.width(n1)
    sp = lanes.ShadingPoint(xv, Nv, Av, n1, mi.Color3f(0), mi.Color3f(1), dr.full(mi.Bool, True, L),
                            dr.full(mi.Bool, True, L))
    acc, _ = edge_loop._edge_sums(edges, None, None, sp, TOL, "arc")
    return np.array(acc.x, np.float64) * 2 * math.pi / np.asarray(n1, np.float64)


def _renderer_errors(cases):
    """|renderer (Float32) - lobe_integral (Float64) on the same inputs| / (I + 2/(n+1) I_1) per
    lane: the integrator's loop (``edge_loop._edge_sums``, k_d = 0, k_s = 1, radiance 1, so
    its value is (n+1) I / (2 pi)) against ``lobe_integral`` in Float64 on the reference point
    and the corner offsets the loop forms (float32)."""
    from mitsuba_hintegral.render import edge_topology, integrator
    from mitsuba_hintegral.render.scene_support import light_shapes
    scene = _light_scene()
    edges = edge_topology.gather_edges(light_shapes(scene))
    edges["log_budget"] = dr.opaque(mi.Float, math.log(0.1 * TOL))
    x, N, A, n = cases
    f32 = lambda a: mi.Vector3f(*np.asarray(a, np.float32).T)
    xv, Nv, Av = mi.Point3f(f32(x)), dr.normalize(f32(N)), dr.normalize(f32(A))
    n1 = mi.Float(np.asarray(n, np.float32)) + 1
    L = len(n)
    got = _renderer_values(edges, xv, Nv, Av, n1)
    # the loop's own float32 inputs: p = (center - x) + center_lo, offsets oa (edges of group 0)
    i0 = mi.UInt32(np.zeros(L, np.uint32))
    p = np.array(dr.gather(mi.Vector3f, edges["center"], i0) - xv
                 + dr.gather(mi.Vector3f, edges["center_lo"], i0), np.float64).T
    K = edges["E"]
    O = np.array(edges["oa"], np.float64).T[:K]
    A64, N64 = np.array(Av, np.float64).T, np.array(Nv, np.float64).T
    V = lambda a: Array3f64(*np.asarray(a, np.float64).T)
    offs = [V(np.broadcast_to(O[k], (L, 3))) for k in range(K)]
    ref = np.array(geometry.lobe_integral(V(A64), dr.llvm.ad.Float64(np.asarray(n, np.float64)), offs,
                                          tol=TOL, clip_normal=V(N64), center=V(p)), np.float64)
    I1 = np.array(geometry.lobe_integral(V(unit(p)), 1.0, offs, center=V(p)), np.float64)
    return np.abs(got - ref) / (ref + 2 / (np.asarray(n) + 1) * I1)


@functools.lru_cache(maxsize=1)
def renderer_cases():
    """Mid-size lights (s = 2e-3, 2e-2, 2e-1) under narrow lobes (n = 100, 1e3, 1e4), the sweep's
    axis kinds, 24 lanes each: (x, N, A, n) and labels."""
    rng = np.random.default_rng(31)
    parts, labels = [], []
    for s in (2e-3, 2e-2, 2e-1):
        for n in (100.0, 1e3, 1e4):
            for kind in ("near", "lobe", "random"):
                x, N, A = _render_lanes(rng, s, n, kind, 24)
                parts.append((x, N, A, np.full(24, n)))
                labels += [(s, n, kind)] * 24
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4)), labels


def test_renderer_specular_term_meets_target(clean):
    """The integrator's edge loop in Float32 (primal: the lobe's frame and the R-form) against
    lobe_integral in Float64 on the same inputs: within the sweep's target 2e-5."""
    cases, labels = renderer_cases()
    e = _renderer_errors(cases)
    assert e.max() <= TARGET, _worst_lane(e, labels)


def _lobe_r_inputs(cases):
    """The loop's inputs on the sweep's lanes: (edge buffer, x, N, A, n + 1) and the group's
    reference offset p, |p|, rho (float32, as the loop forms them)."""
    from mitsuba_hintegral.render import edge_topology
    from mitsuba_hintegral.render.scene_support import light_shapes
    edges = edge_topology.gather_edges(light_shapes(_light_scene()))
    edges["log_budget"] = dr.opaque(mi.Float, math.log(0.1 * TOL))
    x, N, A, n = cases
    f32 = lambda a: mi.Vector3f(*np.asarray(a, np.float32).T)
    xv, Nv, Av = mi.Point3f(f32(x)), dr.normalize(f32(N)), dr.normalize(f32(A))
    n1 = mi.Float(np.asarray(n, np.float32)) + 1
    i0 = mi.UInt32(np.zeros(len(n), np.uint32))
    p = dr.gather(mi.Vector3f, edges["center"], i0) - xv + dr.gather(mi.Vector3f, edges["center_lo"], i0)
    pn = dr.norm(p)
    return (edges, xv, Nv, Av, n1), (p, pn, dr.gather(mi.Float, edges["radius"], i0) / pn)


def test_lobe_r_form_gives_the_lobe_forms_values(clean, monkeypatch):
    """The LOBE_R form (group_bounds._rest_certain: -sum R_e without spans, docs/design.md §10.4)
    takes a fair share of the sweep's lanes (not all: the axes near the light must not) and gives
    the values the LOBE form gives there (the same R_e; w = 0 is what the spans would give)."""
    from mitsuba_hintegral.render import group_bounds
    cases, labels = renderer_cases()
    args, (p, pn, rho) = _lobe_r_inputs(cases)
    certain = np.array(group_bounds._rest_certain(args[3], args[4], p, pn, rho))
    near = np.array([lab[2] == "near" for lab in labels])
    assert 0.2 < certain.mean() < 0.9, certain.mean()
    assert certain[near].mean() < certain[~near].mean()
    on = _renderer_values(*args)
    monkeypatch.setattr(group_bounds, "_rest_certain", lambda R, n1, p, pn, rho: rho > 1)
    off = _renderer_values(*args)
    np.testing.assert_allclose(on[certain], off[certain], rtol=1e-6, atol=0)
    assert np.array_equal(on[~certain], off[~certain])


def test_lobe_r_form_negative_control(clean, monkeypatch):
    """The LOBE_R form on every LOBE group, the axis inside the light included (where the winding
    is 1, not 0): misses the renderer's target."""
    from mitsuba_hintegral.render import group_bounds
    monkeypatch.setattr(group_bounds, "_rest_certain", lambda R, n1, p, pn, rho: rho < 1)
    cases, labels = renderer_cases()
    e = _renderer_errors(cases)
    assert e.max() > 3 * TARGET, _worst_lane(e, labels)


def _worst_lane(e, labels):
    i = int(np.argmax(e))
    return f"max {e[i]:.3g} at (s, n, axis) = {labels[i]}"


def test_renderer_specular_term_negative_control(clean, monkeypatch):
    """The same loop with the lobe's frame switched off (the clipped edge form, as before
    docs/design.md §10.4): misses the target there."""
    from mitsuba_hintegral.render import group
    monkeypatch.setattr(group, "RHO_FRAME", 0.0)
    cases, labels = renderer_cases()
    e = _renderer_errors(cases)
    assert e.max() > 3 * TARGET, _worst_lane(e, labels)
