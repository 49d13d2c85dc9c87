"""``lobe_integral`` against brute-force 2-D quadrature over the light's plane (tests/helpers/bruteforce.py).

What is checked, per case family, for n in NS (integers 1 ... 1000 and n = 7.5, passed per lane
as a float array), Float64 (``Array3f64``) and Float32 (``mi.Vector3f``), each polygon given three
times: as built, in the reverse vertex order, and scaled by 10 (all must match the reference):

    |got - ref| <= 3 tol |ref| + eps * sum_e |T_e| / (n + 1)  [+ 4 u * sum_e arc_e in Float32]

* The relative part: each H-integral L is good to tol relative (docs/design.md §2: the 1e-5
  rule measures 5e-6); 3 tol leaves room for the sum of a few such errors.
* The absolute floor: the edge terms T_e cancel down to the polygon's value, so any edge-sum
  implementation has an absolute error ~ eps * sum_e |T_e| / (n + 1) (docs/design.md §2,
  "Polygon level"). sum_e |T_e| is computed independently (``bruteforce.edge_abs_sum``, 1-D
  quadrature of (1 - max(0, A.w)^(n+1)) |dphi| along each edge; with a clip normal, over the
  clipped edges and the horizon arcs the method adds). It is a rigorous bound for the kernel's
  own error when every L meets tol: |sum_e err_e| <= tol * sum_e |L_e| <= tol * sum_e |T_e|.
  eps = tol in Float64. In Float32, each term also carries rounding of a few dozen operations on
  float32 data (cross products, norms, atan2, log1p), ~16 u with u = 2^-24: eps = tol + 1e-6.
* Float32 only: a unit vector (the axis, an edge's great-circle normal m_e) is known to ~u, and
  tilting an edge's great circle by delta changes the integral by at most delta * arc_e (a strip
  of width delta along the edge, integrand <= 1); rotating the axis by delta is the same as
  rotating every edge. Hence 4 u * sum_e arc_e (arc_e the edge's angle, over the same arcs as
  sum_e |T_e|). It is what limits tiny, far and edge-on polygons, whose value is ~ their width.
* The vertices (and axes) are rounded to 20 significant bits, so that they, their reversal and
  their 10x scaling are exact in Float32 too: the reference is then the same for every lane and
  input rounding is no error source. (Rounding makes the corners non-planar at the 1e-6 level; the
  reference is exact for that, see bruteforce.py.)

The brute force (per-piece target 1e-12 relative) has a conservative error bound <= 1e-11
relative (asserted for every reference, or 1e-13 S/(n+1) absolute where the value is negligible);
it agrees with the n = 1 closed form to ~1e-15 and with an independent signed-fan decomposition to
~1e-14, except for edge-on polygons (distance/size ~ 1e-4), where rounding of the plane's distance
limits both to ~1e-12 relative. Either way it is >= 1e6 times tighter than the tolerances above.
"""
import math
from dataclasses import dataclass

import numpy as np
import pytest

import drjit as dr
import mitsuba as mi
from drjit.llvm.ad import Array3f64

from helpers import bruteforce as bf  # noqa: E402

import mitsuba_hintegral  # noqa: E402

TOL = 1e-5
NS = (1.0, 2.0, 3.0, 7.5, 10.0, 100.0, 1000.0)
EPS = {"f64": TOL, "f32": TOL + 1e-6}
U32 = 2.0 ** -24
REF_RTOL = 1e-12          # brute-force target (relative, per piece)
VARIANTS = ("base", "reversed", "x10")


# ------------------------------------------------------------------------------------------------
# Case construction
# ------------------------------------------------------------------------------------------------
@dataclass
class Case:
    family: str
    V: np.ndarray             # (K, 3) corners
    A: np.ndarray             # lobe axis (not necessarily unit)
    N: np.ndarray = None      # clip normal or None
    zero: bool = False        # the exact value is 0


def r20(x):
    """Round to 20 significant bits (exact in float32, and so are x[::-1] and 10 x)."""
    m, e = np.frexp(np.asarray(x, dtype=np.float64))
    return np.ldexp(np.round(m * 2.0 ** 20), e - 20)


def unit(x):
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x)


def frame(d):
    d = unit(d)
    e1 = unit(np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0]))
    return e1, np.cross(d, e1)


def rand_dir(rng):
    return unit(rng.normal(size=3))


def place(xy, C, nrm, rot=0.0):
    """Planar polygon with 2-D coordinates xy (K, 2) in the plane through C with normal nrm."""
    e1, e2 = frame(nrm)
    c, s = math.cos(rot), math.sin(rot)
    xy = np.asarray(xy, dtype=np.float64) @ np.array([[c, s], [-s, c]])
    return C[None, :] + xy[:, :1] * e1[None, :] + xy[:, 1:] * e2[None, :]


def ellipse_quad(rng, a, b):
    t = np.arange(4) * (math.pi / 2) + rng.uniform(-0.5, 0.5, 4)
    return np.stack([a * np.cos(t), b * np.sin(t)], 1)


def interior_point(rng, V, tris=None):
    """A random point inside the polygon (inside one triangle of its ear-clipping)."""
    tris = tris or bf.ear_clip(V)
    t = tris[rng.integers(len(tris))]
    w = rng.dirichlet([2.0, 2.0, 2.0])
    return w @ V[list(t)]


def horizon_axis(rng, X, tilt=0.25):
    """An axis whose horizon passes near the direction X (so it cuts the polygon around X)."""
    Xh = unit(X)
    A = unit(np.cross(Xh, rand_dir(rng)))
    return unit(A + rng.uniform(-tilt, tilt) * Xh)


def random_plane_quad(rng, dist=(1.5, 4.0), size=(0.3, 1.2)):
    C = rand_dir(rng) * rng.uniform(*dist)
    nrm = unit(-unit(C) + 0.6 * rng.normal(size=3))
    return place(ellipse_quad(rng, *rng.uniform(*size, 2)), C, nrm, rng.uniform(0, 2 * math.pi))


DART = np.array([[0.0, 1.0], [-0.8, -0.7], [0.0, -0.1], [0.8, -0.7]])
LHEX = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.8], [0.8, 0.8], [0.8, 2.0], [0.0, 2.0]]) - 0.7


def lhex10():
    """The L-hexagon with a collinear midpoint on four of its edges (10 corners)."""
    out = []
    for i in range(6):
        a, b = LHEX[i], LHEX[(i + 1) % 6]
        out.append(a)
        if i in (0, 1, 4, 5):
            out.append(0.5 * (a + b))
    return np.array(out)


def star10(R=1.0, r=0.4):
    t = np.arange(10) * (math.pi / 5) + math.pi / 2
    rad = np.where(np.arange(10) % 2 == 0, R, r)
    return np.stack([rad * np.cos(t), rad * np.sin(t)], 1)


def shape_cases(rng, family, xy, count, clip=False):
    """Non-convex shapes at random placements with assorted axes (and clip normals)."""
    out = []
    for i in range(count):
        C = rand_dir(rng) * rng.uniform(1.5, 3.0)
        nrm = unit(-unit(C) + 0.5 * rng.normal(size=3))
        V = place(xy * rng.uniform(0.4, 0.9), C, nrm, rng.uniform(0, 2 * math.pi))
        X = interior_point(rng, V)
        kind = i % 4
        if kind == 0:
            A = unit(X)                                        # through the polygon
        elif kind == 1:
            A = horizon_axis(rng, X)                           # horizon cuts it
        elif kind == 2:
            A = unit(C + 0.8 * rng.normal(size=3))             # near, often outside
        else:
            A = unit(V[rng.integers(len(V))])                  # through a corner (a tip)
        N = None
        if clip:
            N = horizon_axis(rng, interior_point(rng, V), tilt=0.2)
            A = unit(unit(C) + 0.4 * rng.normal(size=3))
        out.append(Case(family, V, A, N))
    return out


def build_cases():
    rng = np.random.default_rng(20240613)
    quads, quads_clip, tens, tens_clip = [], [], [], []

    for i in range(12):                                        # random convex quads
        V = random_plane_quad(rng)
        A = rand_dir(rng) if i % 2 else unit(V.mean(0) + 0.7 * rng.normal(size=3))
        quads.append(Case("convex", V, A))
    for i in range(8):                                         # axis horizon through the quad
        V = random_plane_quad(rng)
        quads.append(Case("horizon", V, horizon_axis(rng, interior_point(rng, V))))
    for i in range(6):                                         # axis through the quad
        V = random_plane_quad(rng, dist=(1.0, 2.0), size=(0.8, 2.5)) if i < 3 else random_plane_quad(rng)
        quads.append(Case("around", V, unit(interior_point(rng, V))))
    for i in range(4):                                         # entirely below: -axis inside, 0
        V = random_plane_quad(rng)
        A = -unit(interior_point(rng, V))
        assert np.all(V @ A < 0)
        quads.append(Case("below", V, A, zero=True))
    for ang in (35.0, 50.0, 65.0):                             # -axis inside, part above horizon
        d = rand_dir(rng)
        V = place(ellipse_quad(rng, 30.0, 25.0), 0.5 * d, d, rng.uniform(0, 2 * math.pi))
        e1, _ = frame(d)
        mA = unit(math.cos(math.radians(ang)) * d + math.sin(math.radians(ang)) * e1)
        quads.append(Case("big_below", V, -mA))
    for i in range(4):                                         # non-convex quad (arrowhead)
        V = shape_cases(rng, "dart", DART, 1)[0].V
        X = interior_point(rng, V)
        A = [unit(X), horizon_axis(rng, X), unit(V.mean(0)), unit(V[0])][i]
        quads.append(Case("dart", V, A))
    for i in range(3):                                         # tiny, near
        C = rand_dir(rng) * rng.uniform(1.0, 2.0)
        V = place(ellipse_quad(rng, 1e-3, 7e-4), C, unit(-C + 0.3 * rng.normal(size=3)), 0.3)
        quads.append(Case("tiny", V, unit(C + [0.0, 5e-3, 1e-2][i] * rand_dir(rng))))
    for i in range(3):                                         # unit size, far
        C = rand_dir(rng) * 1e3
        V = place(ellipse_quad(rng, 1.0, 0.7), C, unit(-C / 1e3 + 0.3 * rng.normal(size=3)), 1.1)
        quads.append(Case("far", V, unit(C + [0.0, 4.0, 20.0][i] * rand_dir(rng))))
    for h in (1e-2, 1e-3, 1e-4, 1e-3):                         # nearly edge-on
        d = rand_dir(rng)
        e1, e2 = frame(d)
        V = place(ellipse_quad(rng, 0.6, 0.4), h * d + 1.8 * e1, d, rng.uniform(0, 6.3))
        A = unit(V.mean(0) + (0.2 * rng.normal(size=3) if h == 1e-3 else 0))
        quads.append(Case("edge_on", V, A))

    for i in range(10):                                        # N's horizon cuts the quad
        V = random_plane_quad(rng)
        N = horizon_axis(rng, interior_point(rng, V), tilt=0.2)
        A = unit(V.mean(0) + 0.6 * rng.normal(size=3)) if i % 3 else horizon_axis(rng, interior_point(rng, V))
        quads_clip.append(Case("clip_horizon", V, A, N))
    for i in range(2):                                         # quad entirely above N: no clip
        V = random_plane_quad(rng)
        quads_clip.append(Case("clip_above", V, unit(V.mean(0) + 0.5 * rng.normal(size=3)),
                               unit(V.mean(0))))
    for i in range(2):                                         # quad entirely below N: 0
        V = random_plane_quad(rng)
        N = -unit(V.mean(0))
        assert np.all(V @ N < 0)
        quads_clip.append(Case("clip_below", V, unit(V.mean(0)), N, zero=True))
    quads_clip += shape_cases(rng, "clip_dart", DART, 4, clip=True)

    tens += shape_cases(rng, "star", star10(), 4)
    tens += shape_cases(rng, "lhex", lhex10(), 4)
    tens_clip += shape_cases(rng, "clip_star", star10(), 3, clip=True)
    tens_clip += shape_cases(rng, "clip_lhex", lhex10(), 3, clip=True)

    for c in quads + quads_clip + tens + tens_clip:
        c.V, c.A = r20(c.V), r20(c.A)
        c.N = None if c.N is None else r20(c.N)
    return {"quad": quads, "quad_clip": quads_clip, "ten": tens, "ten_clip": tens_clip}


CASES = build_cases()
FAMILIES = sorted({(g, c.family) for g, cs in CASES.items() for c in cs})


# ------------------------------------------------------------------------------------------------
# Reference and implementation, one batch per group
# ------------------------------------------------------------------------------------------------
_REF = {}


def reference(group):
    """(ref, err_bound, S, P): brute force, its error bound and sum_e |T_e| (cases, NS), and the
    angular length sum_e arc_e of the same arcs (cases, 1)."""
    if group not in _REF:
        cs = CASES[group]
        ref, err, S = (np.zeros((len(cs), len(NS))) for _ in range(3))
        for i, c in enumerate(cs):
            for j, n in enumerate(NS):
                ref[i, j], err[i, j] = bf.lobe_reference(c.V, c.A, n, c.N, rtol=REF_RTOL)
                S[i, j] = bf.edge_abs_sum(c.V, c.A, n, c.N)
        P = np.array([[bf.arc_length_sum(c.V, c.N)] for c in cs])
        _REF[group] = ref, err, S, P
    return _REF[group]


def lanes(group):
    """Per-lane corners (K, 3, L), axes, normals (3, L) and n (L), lanes ordered (case, n, variant)."""
    cs = CASES[group]
    Vs, As, Ns, ns = [], [], [], []
    for c in cs:
        for n in NS:
            for var in VARIANTS:
                V = c.V[::-1] if var == "reversed" else (10 * c.V if var == "x10" else c.V)
                Vs.append(V)
                As.append(c.A)
                Ns.append(c.N if c.N is not None else c.A)
                ns.append(n)
    return np.stack(Vs, -1), np.array(As).T, np.array(Ns).T, np.array(ns)


_IMPL = {}


def implementation(group, prec):
    key = (group, prec)
    if key not in _IMPL:
        Vec = Array3f64 if prec == "f64" else mi.Vector3f
        Flt = dr.value_t(Vec)
        V, A, N, n = lanes(group)
        verts = [Vec(*V[k]) for k in range(V.shape[0])]
        clip = Vec(*N) if group.endswith("_clip") else None
        got = mitsuba_hintegral.lobe_integral(Vec(*A), Flt(n), verts, tol=TOL, clip_normal=clip)
        _IMPL[key] = np.array(got, dtype=np.float64).reshape(len(CASES[group]), len(NS), len(VARIANTS))
    return _IMPL[key]


def check(group, family, prec, got=None):
    """Compare the lanes of one family; returns the worst relative error (0/0 counted exact)."""
    ref, bound, S, P = reference(group)
    got = implementation(group, prec) if got is None else got
    idx = [i for i, c in enumerate(CASES[group]) if c.family == family]
    nn = np.array(NS)[None, :]
    r, Sf = ref[idx], S[idx]
    g = got[idx]
    # brute force: 1e-11 relative, or 1e-13 * S / (n + 1) (1e-8 of the Float64 floor) absolute
    assert np.all(bound[idx] <= 1e-11 * r + 1e-13 * Sf / (nn + 1)), "brute force did not converge"
    for i in idx:
        if CASES[group][i].zero:
            assert np.all(ref[i] == 0)
    allowed = 3 * TOL * r + EPS[prec] * Sf / (nn + 1) + (4 * U32 * P[idx] if prec == "f32" else 0)
    err = np.abs(g - r[..., None])
    bad = np.argwhere(err > allowed[..., None])
    msgs = [f"case {idx[i]} ({family}) n={NS[j]} {VARIANTS[v]}: got {g[i, j, v]!r}, ref {r[i, j]!r}, "
            f"allowed {allowed[i, j]:.3g}" for i, j, v in bad[:10]]
    assert not msgs, f"{len(bad)} lanes out of tolerance:\n" + "\n".join(msgs)
    assert np.all(np.isfinite(g))
    rel = np.where(r[..., None] > 0, err / np.where(r > 0, r, 1)[..., None], 0)
    return float(rel.max()), float((err / np.where(allowed > 0, allowed, 1)[..., None]).max())


# ------------------------------------------------------------------------------------------------
# Tests
# ------------------------------------------------------------------------------------------------
# Float32 with a clip normal is covered by the quads; the 10-corner clipped kernel is the largest
# (~50k ops, ~10-20 s of LLVM build per precision, and Dr.Jit's disk cache misses between runs).
PARAMS = [(g, f, p) for g, f in FAMILIES for p in ("f64", "f32") if not (g == "ten_clip" and p == "f32")]


@pytest.mark.parametrize("group,family,prec", PARAMS, ids=[f"{f}-{p}" for _, f, p in PARAMS])
def test_against_bruteforce(group, family, prec):
    check(group, family, prec)


def test_scalar_n():
    """A Python-number n gives the same as the per-lane array (and is checked against the reference)."""
    group = "quad"
    V, A, N, n = lanes(group)
    base = np.arange(len(n)) % len(VARIANTS) == 0
    got = np.zeros((len(CASES[group]), len(NS), len(VARIANTS)))
    verts = [Array3f64(*V[k][:, base]) for k in range(V.shape[0])]
    arr = implementation(group, "f64")
    for j, nv in enumerate(NS):
        sel = n[base] == nv
        out = np.array(mitsuba_hintegral.lobe_integral(Array3f64(*A[:, base]), nv, verts, tol=TOL))
        got[:, j, :] = out[sel][:, None]
        np.testing.assert_allclose(out[sel], arr[:, j, 0], rtol=1e-12, atol=0)
    for fam in sorted({c.family for c in CASES[group]}):
        check(group, fam, "f64", got)


def test_too_few_vertices():
    v = Array3f64(0, 0, 1)
    with pytest.raises(ValueError):
        mitsuba_hintegral.lobe_integral(Array3f64(0, 0, 1), 1, [v, v])


# ---- the reference itself ----------------------------------------------------------------------
def _lambert(V, A):
    """n = 1, polygon above the horizon: the classical (1/2) |sum_e angle_e (A.m_e)|, and the
    angular perimeter sum_e angle_e (its rounding floor: A.m_e is only known to ~1e-16 absolute,
    which matters when it is small, e.g. for an edge-on polygon)."""
    s, s_abs = 0.0, 0.0
    for i in range(len(V)):
        a, b = V[i], V[(i + 1) % len(V)]
        c = np.cross(a, b - a)
        t = np.dot(A, c) / np.linalg.norm(c) * math.atan2(np.linalg.norm(c), np.dot(a, b))
        s, s_abs = s + t, s_abs + math.atan2(np.linalg.norm(c), np.dot(a, b))
    return abs(s) / 2, s_abs


def test_bruteforce_lambert():
    """n = 1 for polygons entirely above the axis' horizon: brute force = closed form to 1e-13."""
    checked = 0
    for c in CASES["quad"] + CASES["ten"]:
        A = unit(c.A)
        if np.all(c.V @ A > 0):
            ref, _ = bf.lobe_reference(c.V, A, 1.0)
            exact, floor = _lambert(c.V, A)
            assert abs(ref - exact) <= 1e-13 * exact + 1e-15 * floor, c.family   # ~ 8 ulp
            checked += 1
    assert checked >= 10


def test_bruteforce_ear_vs_fan():
    """Two independent decompositions (ear clipping, signed fan) agree, clipped or not, any n."""
    for group in ("quad", "quad_clip", "ten", "ten_clip"):
        for c in CASES[group][::3]:
            for n in (2.0, 100.0, 7.5):
                ear, _ = bf.lobe_reference(c.V, c.A, n, c.N)
                fan, _ = bf.lobe_reference(c.V, c.A, n, c.N, method="fan")
                S = bf.edge_abs_sum(c.V, c.A, n, c.N)
                P = bf.arc_length_sum(c.V, c.N)
                # |det(P0, P1, P2)| (the plane's distance) rounds to ~1e-16 r^3: for edge-on
                # triangles that is ~1e-16 * perimeter absolute, hence the last term
                assert abs(ear - fan) <= 1e-12 * ear + 1e-14 * S / (n + 1) + 1e-15 * P, (c.family, n)
