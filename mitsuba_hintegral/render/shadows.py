"""Shadows for the analytic integrator: a Monte Carlo visibility term on top of the analytic value.

For one shading point, light j contributes U_j = int_{light j} g_j(w) dw without visibility,
where g_j = Le_j [kd/pi max(N.w, 0) + ks (n+1)/(2 pi) max(R.w, 0)^n [N.w >= 0]] is the very
integrand whose edge sums the analytic loop evaluates (docs/design.md §1). With the
visibility V(w) of the light point seen in direction w, the shaded value is

    L = sum_j int g_j V dw = U - sum_j int g_j (1 - V) dw,        U = sum_j U_j.

Estimators (docs/design.md §8), one light j chosen per ``sample()`` call with probability
P_j = w_j / W (w_j the channel mean of U_j, W their sum; chosen by a one-uniform weighted
reservoir while the edge loop produces the U_j, :func:`reservoir_step`), then K directions w_k
from a density p_j that covers light j (:func:`sample_light`):

* ``residual`` (control variate, unbiased):  L = U - (1/P_j) (1/K) sum_k g_j (1 - V) / p_j.
  The correction is exactly 0 wherever all of light j's samples are visible.
* ``ratio`` (Heitz, Hill & McGuire 2018, per light):
  L = U - (U_j / P_j) * sum_k g_j (1 - V)/p_j / sum_k g_j / p_j, i.e. U_j times the estimated
  visible fraction in expectation over j. Exact where V is constant over the chosen light,
  consistent in K, biased for small K (the bias is set by K, not by the spp).

Sampling within the light (:func:`sample_light`): a one-sample mixture of

* uniform solid-angle sampling of the light's triangles (a triangle chosen by its solid angle,
  then Arvo's map, :func:`mitsuba_hintegral.spherical_sampling.sample_spherical_triangle`),
  density 1/Omega on the light, and
* the normalised Phong lobe about R restricted to the light: lobe directions are drawn until one
  meets the light above the surface's horizon, at most M = ``LOBE_TRIES`` times. The analytic
  loop gives the lobe's mass on the light for free, q = (n+1)/(2 pi) int_{light, N.w >= 0,
  R.w >= 0} (R.w)^n dw = I_s / (2 pi), so a try succeeds with probability q, all M fail with
  probability 1 - P_s = (1 - q)^M, and given success the density is the lobe's density / q: the
  specular integrand up to a constant. When all tries fail, the technique falls back to a
  solid-angle sample with fresh random numbers (so no sample is wasted); its density is
  P_s * lobe_pdf(w) / q + (1 - P_s) / Omega.

With c the lobe technique's share (the light's analytic specular share, at most 1 -
``MIN_SOLID_ANGLE_SHARE``) the mixture density is

    p(w) = (1 - c P_s) / Omega + c P_s lobe_pdf(w) / q     (w on the light, N.w >= 0),

and a sample's weight is g / p (the balance heuristic of the one-sample model), so any share
keeps the estimate unbiased.
"""
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from ..errors import ParameterError
from .edge_topology import NO_GROUP, _per_light
from .lanes import ShadingPoint  # noqa: F401  (what these functions' ``sp`` is)
from .spherical_sampling import (cosine_power_pdf, ray_triangle, sample_cosine_power,
                                 sample_spherical_triangle, solid_angle)

MODES = ("residual", "ratio", "none", "exact")
INV_PI = 1 / math.pi
# at least this share of samples goes to solid-angle sampling where a light has a specular part
# (the lobe alone misses a light much smaller than the lobe)
MIN_SOLID_ANGLE_SHARE = 0.1
# lobe directions tried per lobe sample until one meets the light
LOBE_TRIES = 8


@dataclass(frozen=True)
class ShadowConfig:
    """What one render's shadow term reads that no lane changes: ``mode``, the estimator
    ('residual' or 'ratio'); ``scene``, the occluders; ``sb``, the shadow buffers
    (:func:`shadow_buffers`); ``K``, the light samples per ``sample()`` call (a Python int)."""
    mode: str
    scene: object
    sb: dict
    K: int


@dataclass
class LightChoice:
    """The light group that the shadow samples go to (the reservoir's choice, :func:`reservoir_init`):
    ``g``, its index; ``c_lobe``, the lobe technique's share; ``q``, the Phong lobe's mass on it."""
    g: object
    c_lobe: object
    q: object


@dataclass
class Offer:
    """A light group's value as offered to the reservoir (:func:`reservoir_step`): ``U``, its
    analytic value (a Color3f), made of ``diffuse`` + ``specular``; ``q``, the Phong lobe's mass
    on it; ``dropped`` (a mask, for a reservoir made with ``spec_flag``; None: nowhere): where the
    specular cull left the group's specular part out of ``U`` (then ``specular`` and ``q`` are 0)."""
    U: object
    diffuse: object
    specular: object
    q: object
    dropped: object = None


def check_params(mode, samples):
    """Validated ``(shadows, shadow_samples)``; a clear error otherwise."""
    mode = str(mode)
    if mode not in MODES:
        raise ParameterError(f"hintegral: 'shadows' must be one of {', '.join(MODES)}, got {mode!r}")
    try:
        k = int(samples)
    except (TypeError, ValueError):
        raise ParameterError(f"hintegral: 'shadow_samples' must be an integer >= 1, got {samples!r}") from None
    if k != samples or k < 1:
        raise ParameterError(f"hintegral: 'shadow_samples' must be an integer >= 1, got {samples!r}")
    return mode, k


def shadow_buffers(plan, edges):
    """Kernel-side arrays for :func:`shadow_correction`: the triangles of all groups (flat,
    gathered from the lights' current vertex buffers, detached), each group's first triangle,
    count and radiance, and each edge's group. ``plan`` is the integrator's
    :class:`~mitsuba_hintegral.render.edge_topology.LightPlan` (made with triangles), ``edges``
    its edge buffer (each group's radiance is gathered from it, so it stays differentiable)."""
    sd = plan.device["shadow"]
    with dr.suspend_grad():
        verts = [dr.unravel(mi.Vector3f, s.vertex_positions_buffer()) for s in plan.lights]
        at = lambda idx: _per_light(plan.lights, sd["tlight"],
                                    lambda j, s, m: dr.gather(mi.Vector3f, verts[j], idx, m),
                                    mi.Vector3f)
        p0, p1, p2 = at(sd["t0"]), at(sd["t1"]), at(sd["t2"])
        dr.eval(p0, p1, p2)
    return dict(p0=p0, p1=p1, p2=p2, first=sd["first"], count=sd["count"],
                radiance=edges["group_radiance"], gid=sd["gid"], max_count=plan.max_count,
                face_offset=sd["face_offset"], face_group=sd["face_group"],
                group_first=sd["group_first"], group_end=sd["group_end"], groups=plan.G)


def hit_group(pi, sb, active):
    """The light group whose face the preliminary intersection ``pi`` hit (UInt32), or
    ``NO_GROUP`` where it hit no light face (or nothing)."""
    valid = active & pi.is_valid()
    sid = dr.reinterpret_array(mi.UInt32, pi.shape)
    valid &= sid < dr.width(sb["face_offset"])      # shapes registered after the lights: no light
    start = dr.gather(mi.UInt32, sb["face_offset"], sid, valid)
    on_light = valid & (start != NO_GROUP)
    return dr.select(on_light, dr.gather(mi.UInt32, sb["face_group"], start + pi.prim_index, on_light),
                     NO_GROUP)


def occluded(scene, si, target, g, sb, active):
    """Whether the segment from ``si`` to ``target`` (a point on light group ``g``) is blocked.
    The nearest hit counts unless it is a face of group ``g`` itself: a flat group cannot occlude
    itself, and ``spawn_ray_to``'s shortened segment still reaches the light where it is seen
    nearly edge-on (Embree's hit distance is then uncertain by more than the shortening; found on
    ``scenes/grazing_n2000.xml``, docs/design.md §8)."""
    pi = scene.ray_intersect_preliminary(si.spawn_ray_to(target), active=active)
    return active & pi.is_valid() & (hit_group(pi, sb, active) != g)


# ----------------------------------------------------------------------------------------------
#  Kernel side
# ----------------------------------------------------------------------------------------------

def reservoir_init(u, spec_flag=False):
    """Reservoir state ``(u, W, g, U, c_lobe, q)`` before the first light: the uniform ``u``, the
    running weight sum, the chosen group, its analytic value, its lobe-sampling share and the
    lobe's mass on it. With ``spec_flag`` (the edge loop's specular cull,
    ``edge_topology.CULL_SPECULAR``) a seventh entry: 1 (Float) where the chosen group's specular
    term was dropped from its analytic value U, else 0."""
    res = (mi.Float(u), mi.Float(0), mi.UInt32(0), mi.Color3f(0), mi.Float(0), mi.Float(0))
    return res + (mi.Float(0),) if spec_flag else res


def reservoir_step(res, take, g, offer):
    """Offer light group ``g`` (its :class:`Offer`: analytic value ``U``, a Color3f, made of
    ``diffuse`` + ``specular``; ``q`` the Phong lobe's mass on it) to the reservoir on lanes
    ``take``; keeps it with probability w / (W + w), w = mean(U), and rescales the uniform so
    that one uniform serves every light (streaming inverse CDF). ``offer.dropped`` (a mask, for a
    reservoir made with ``spec_flag``): where the specular cull left the group's specular part
    out of ``U`` (then ``specular`` and ``q`` are 0)."""
    U, diffuse, specular, q, dropped = offer.U, offer.diffuse, offer.specular, offer.q, offer.dropped
    if len(res) == 7:
        u, W, g_sel, U_sel, c_sel, q_sel, s_sel = res
    else:
        u, W, g_sel, U_sel, c_sel, q_sel = res
    w = dr.select(take, dr.mean(U), 0)
    w = dr.maximum(w, 0)
    W1 = W + w
    p = w / dr.select(W1 > 0, W1, 1)
    keep = (w > 0) & (u < p)
    u = dr.select(keep, u / dr.select(p > 0, p, 1), (u - p) / dr.select(p < 1, 1 - p, 1))
    u = dr.clip(u, 0, 0.99999994)
    sd, ss = dr.maximum(dr.mean(diffuse), 0), dr.maximum(dr.mean(specular), 0)
    c = ss / dr.select(sd + ss > 0, sd + ss, 1)
    c = dr.select(ss > 0, dr.minimum(c, 1 - MIN_SOLID_ANGLE_SHARE), 0)
    q = dr.clip(q, 0, 1)
    out = (u, W1, dr.select(keep, g, g_sel), dr.select(keep, U, U_sel), dr.select(keep, c, c_sel),
           dr.select(keep, q, q_sel))
    if len(res) == 7:
        s = mi.Float(0) if dropped is None else dr.select(dropped, mi.Float(1), mi.Float(0))
        out += (dr.select(keep, s, s_sel),)
    return out


@dr.syntax
def hit_light(x, w, N, g, sb, active):
    """Distance from ``x`` along ``w`` to light group ``g`` (its nearest triangle), inf where the
    ray misses it or ``w`` is below the horizon of ``N``."""
    i = dr.gather(mi.UInt32, sb["first"], g, active)          # current triangle
    end = i + dr.gather(mi.UInt32, sb["count"], g, active)
    t = mi.Float(dr.inf)                                      # nearest hit so far
    # (an upper bound on the trip count, which reverse-mode AD needs to replay the loop)
    max_tris = sb["max_count"]
    while dr.hint(active & (i < end), label="hintegral_light_hit", max_iterations=max_tris, exclude=[sb]):
        t = dr.minimum(t, ray_triangle(x, w, dr.gather(mi.Vector3f, sb["p0"], i),
                                       dr.gather(mi.Vector3f, sb["p1"], i),
                                       dr.gather(mi.Vector3f, sb["p2"], i)))
        i += 1
    return dr.select(dr.dot(N, w) >= 0, t, dr.inf)


@dr.syntax
def sample_light(sp, light, sb, rng, active, uv=None):
    """One direction towards light group ``g`` from ``x`` (surface normal ``N``) by the mixture of
    solid-angle sampling (share 1 - c_lobe) and the Phong lobe about ``R`` of exponent ``n``
    restricted to the light (share c_lobe; ``q`` the lobe's mass on the light), see the module
    docstring: ``x``, ``N``, ``R``, ``n`` are the shading point ``sp``'s
    (:class:`.lanes.ShadingPoint`; its other fields unread), ``g``, ``c_lobe``, ``q`` the
    :class:`LightChoice` ``light``'s. ``uv`` is the sample's primary pair, drawn from ``rng`` (an ``mi.PCG32``) where not
    given: its first number picks the technique (lobe below c_lobe) and, rescaled, the triangle
    (by solid angle), then it serves the lobe's first direction or Arvo's map, so that a
    stratified set of pairs gives each technique a stratified set and stays stratified over the
    whole light. The lobe technique's further tries and its fallback draw from ``rng``
    (independent of ``uv``).

    Returns ``(w, t, pdf, hit)``: direction, distance to the light point, mixture density (solid
    angle measure) and whether a direction was found (false only where the light has no solid
    angle or the sampled point is not in front of ``x``).
    """
    x, N, R, n = sp.x, sp.N, sp.R, sp.n
    g, c_lobe, q = light.g, light.c_lobe, light.q
    if uv is None:
        uv = mi.Point2f(rng.next_float32(active), rng.next_float32(active))
    lobe = active & (uv.x < c_lobe)
    ux = dr.select(lobe, uv.x / dr.select(c_lobe > 0, c_lobe, 1),
                   (uv.x - c_lobe) / dr.select(c_lobe < 1, 1 - c_lobe, 1))
    uv = mi.Point2f(dr.clip(ux, 0, 0.99999994), uv.y)   # uniform given the technique
    # the solid-angle sample's numbers: uv, or fresh ones as the lobe technique's fallback
    fresh = mi.Point2f(rng.next_float32(lobe), rng.next_float32(lobe))
    uv_sa = dr.select(lobe, fresh, uv)
    # its first number picks the triangle (streaming inverse CDF by solid angle, rescaled at every
    # triangle so that it stays uniform given the choice), then serves Arvo's map: a stratified
    # pair stays stratified over the whole light
    u = dr.clip(uv_sa.x, 0, 0.99999994)
    i = dr.gather(mi.UInt32, sb["first"], g, active)          # current triangle
    end = i + dr.gather(mi.UInt32, sb["count"], g, active)
    omega = mi.Float(0)          # solid angle of the triangles seen so far
    a = mi.Vector3f(0)           # corners of the chosen triangle, relative to x
    b = mi.Vector3f(0)
    c = mi.Vector3f(0)
    max_tris = sb["max_count"]   # trip-count bound for reverse-mode AD's replay
    while dr.hint(active & (i < end), label="hintegral_light_triangles",
                  max_iterations=max_tris, exclude=[sb]):
        p0 = dr.gather(mi.Vector3f, sb["p0"], i) - x
        p1 = dr.gather(mi.Vector3f, sb["p1"], i) - x
        p2 = dr.gather(mi.Vector3f, sb["p2"], i) - x
        om = solid_angle(p0, p1, p2)
        omega1 = omega + om
        p = om / dr.select(omega1 > 0, omega1, 1)
        keep = (om > 0) & (u < p)
        u = dr.select(keep, u / dr.select(p > 0, p, 1), (u - p) / dr.select(p < 1, 1 - p, 1))
        u = dr.clip(u, 0, 0.99999994)
        a = dr.select(keep, p0, a)
        b = dr.select(keep, p1, b)
        c = dr.select(keep, p2, c)
        omega = omega1
        i += 1

    # --- lobe technique: lobe directions until one meets the light ---------------------------
    w_lobe = sample_cosine_power(R, n, uv)          # the current lobe direction
    t_lobe = hit_light(x, w_lobe, N, g, sb, lobe)   # its distance to the light (inf: a miss)
    tries = mi.UInt32(1)                            # lobe directions drawn
    while dr.hint(lobe & (t_lobe == dr.inf) & (tries < LOBE_TRIES), label="hintegral_lobe_tries",
                  max_iterations=LOBE_TRIES, exclude=[sb]):
        w_lobe = sample_cosine_power(R, n, mi.Point2f(rng.next_float32(), rng.next_float32()))
        t_lobe = hit_light(x, w_lobe, N, g, sb, True)
        tries += 1
    use_lobe = lobe & (t_lobe < dr.inf)

    # --- solid-angle technique (also the lobe's fallback, with fresh numbers) -----------------
    w_sa, _ = sample_spherical_triangle(a, b, c, mi.Point2f(u, uv_sa.y))
    nt = dr.cross(b - a, c - a)
    cos_p = dr.dot(w_sa, nt)
    t_sa = dr.dot(a, nt) / dr.select(cos_p != 0, cos_p, 1)
    t_sa = dr.select((cos_p != 0) & (t_sa > 0), t_sa, dr.inf)

    w = dr.select(use_lobe, w_lobe, w_sa)
    t = dr.select(use_lobe, t_lobe, t_sa)
    hit = active & (omega > 0) & (t < dr.inf)
    # P_s and P_s / q = (1 - (1 - q)^M) / q (its limit M for q -> 0)
    M = LOBE_TRIES
    ps = 1 - dr.power(1 - q, M)
    ps_q = dr.select(q > 1e-4, ps / dr.select(q > 1e-4, q, 1), M - 0.5 * M * (M - 1) * q)
    ps = dr.select(q > 1e-4, ps, q * ps_q)
    pdf = (1 - c_lobe * ps) / dr.select(omega > 0, omega, 1)
    pdf += dr.select((c_lobe > 0) & (dr.dot(N, w) >= 0), c_lobe * ps_q * cosine_power_pdf(R, n, w), 0)
    return w, t, pdf, hit


# the golden ratio's fractional part: the second coordinate of the per-call lattice
PHI = (math.sqrt(5) - 1) / 2


def _frac(u):
    """u modulo 1, kept below 1 in float32."""
    return dr.minimum(u - dr.floor(u), 0.99999994)


def integrand(w, sp, rad):
    """g(w) = Le [kd/pi max(N.w,0) + ks (n+1)/(2 pi) max(R.w,0)^n [N.w >= 0]] (a Color3f), with
    N, R, n, kd, ks the shading point ``sp``'s (:class:`.lanes.ShadingPoint`) and Le = ``rad``."""
    N, R, n, kd, ks = sp.N, sp.R, sp.n, sp.kd, sp.ks
    cn = dr.dot(N, w)
    spec = dr.select(cn >= 0, cosine_power_pdf(R, n, w), 0)
    return rad * (kd * (INV_PI * dr.maximum(cn, 0)) + ks * spec)


@dr.syntax
def shadow_sums(cfg, sampler, si, sp, res, active):
    """Sums over K = ``cfg.K`` light samples (:class:`ShadowConfig`) of the chosen light seen
    from ``si`` (N, R, n, kd, ks: the shading point ``sp``'s), split by the terms of g (module docstring)
    so that the caller can attach the derivatives with respect to kd, ks, n and the radiance:
    ``(num, den)``, each a tuple ``(sum G_d X/p, sum G_s X/p, sum G_s log(R.w) X/p)`` with
    G_d = max(N.w, 0)/pi, G_s = (n+1)/(2 pi) max(R.w, 0)^n [N.w >= 0] and X = 1 - V for ``num``,
    X = 1 for ``den``. Runs detached (the sampling density is not differentiated).

    The lobe's further tries and fallback come from a PCG32 stream per lane (seeded from the
    primary pair's bits, hashed by TEA, so no sampler dimension is spent on it; before, from two
    sampler dimensions; the K samples came from it too): inside a
    symbolic loop a Mitsuba sampler hands every iteration the same dimension, which for the
    stratified and low-discrepancy samplers makes the K samples and the lobe technique's tries
    nearly equal (the tries then no longer succeed with probability 1 - (1 - q)^M: measured
    -0.17 % bias on star_slot.xml with the stratified sampler).

    Each sample's primary pair uv (:func:`sample_light`: technique, triangle and direction) is
    instead taken from the pixel sampler once, before the loop (straight-line code: one 2-D
    dimension, stratified over the pixel's samples by ``multijitter``/``stratified``/
    ``ldsampler``), and sample k uses it shifted by a rank-1 lattice point modulo 1
    (Cranley-Patterson rotation), uv_k = {uv + (k/K, k phi)}, phi = (sqrt 5 - 1)/2: every uv_k is
    uniform on its own, so each sample has the density of the module docstring and the sum is
    unbiased, while the K samples of one call spread over the light. The lobe's further tries
    and fallback draw from the PCG32 stream (independent of uv_k, so the tries still succeed
    with probability q each)."""
    scene, sb, K = cfg.scene, cfg.sb, cfg.K
    N, R, n, kd, ks = sp.N, sp.R, sp.n, sp.kd, sp.ks
    _, W, g, U, c_lobe, q = res[:6]
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], g, active))
    x = si.p
    uv_pix = sampler.next_2d(active)
    inv_K = dr.opaque(mi.Float, 1.0 / K)
    # the PCG32 stream's seed: the pair's bits through TEA (no further sampler dimension, so the
    # Monte Carlo fallback after the shadow term keeps its dimensions)
    h0, h1 = mi.sample_tea_32(dr.reinterpret_array(mi.UInt32, uv_pix.x),
                              dr.reinterpret_array(mi.UInt32, uv_pix.y), 8)
    state = (mi.UInt64(h0) << 32) | mi.UInt64(h1)
    rng = mi.PCG32(dr.width(x), state)
    nd, ns, nl = mi.Float(0), mi.Float(0), mi.Float(0)   # shadowed part: G_d, G_s, G_s log(R.w)
    dd, ds, dl = mi.Float(0), mi.Float(0), mi.Float(0)   # whole light: the same
    k = mi.UInt32(0)                                      # light samples taken
    pt = ShadingPoint(x, N, R, None, None, None, None, None, n)   # what sample_light reads
    light = LightChoice(g, c_lobe, q)
    while dr.hint(active & (k < K), label="hintegral_shadow_samples", max_iterations=K,
                  exclude=[sb, scene]):
        kf = mi.Float(k)
        uv = mi.Point2f(_frac(uv_pix.x + kf * inv_K), _frac(uv_pix.y + kf * PHI))
        w, t, pdf, hit = sample_light(pt, light, sb, rng, active, uv)
        cn = dr.dot(N, w)
        Gd = INV_PI * dr.maximum(cn, 0)
        Gs = dr.select(cn >= 0, cosine_power_pdf(R, n, w), 0)
        f = rad * (kd * Gd + ks * Gs)
        hit &= (pdf > 0) & (dr.max(f) > 0)
        inv_p = dr.select(hit, 1 / dr.select(hit, pdf, 1), 0)
        Gd, Gs = Gd * inv_p, Gs * inv_p
        Gl = Gs * dr.log(dr.maximum(dr.dot(R, w), 1e-30))
        blocked = occluded(scene, si, x + t * w, g, sb, hit)
        nd += dr.select(blocked, Gd, 0)
        ns += dr.select(blocked, Gs, 0)
        nl += dr.select(blocked, Gl, 0)
        dd += Gd
        ds += Gs
        dl += Gl
        k += 1
    return (nd, ns, nl), (dd, ds, dl)


def _combine(sums, n, kd, ks, rad):
    """rad (kd S_d + ks S_s) with the derivatives of the detached sums ``sums`` (see
    :func:`shadow_sums`) attached: d/dn of G_s is G_s (1/(n+1) + log(R.w)), so
    S_s(n) = s_s + (n - detach(n)) (s_s/(n+1) + s_l) (exact to first order)."""
    Sd, Ss, Sl = sums
    nd = dr.detach(n)
    Ss = Ss + (n - nd) * (Ss / (nd + 1) + Sl)
    return rad * (kd * Sd + ks * Ss)


def shadow_correction(cfg, sampler, si, sp, res):
    """The amount to add to the analytic value U (<= 0 in expectation) at the lanes ``sp.shade``:
    see the module docstring. ``cfg``: the :class:`ShadowConfig` (mode, scene, shadow buffers,
    K); ``si``, ``sampler``: Mitsuba's, at the shading points ``sp`` (:class:`.lanes.ShadingPoint`:
    N, R, n, kd, ks read); ``res``: the reservoir after the edge loop (:func:`reservoir_step`).

    Differentiable with respect to the shading parameters (kd, ks, n) and the chosen light's
    radiance through the integrand g; the sampling (directions, densities, light choice) and the
    ratio estimator's factor U_j are held fixed (docs/design.md §9).

    Where the specular cull dropped the chosen group's specular term from U_j (the reservoir's
    seventh entry, :func:`reservoir_init`), k_s is taken as 0 for it here too: the estimate is
    then of the occluded part of the diffuse integrand alone, unbiased for the value U_j that
    the analytic sum actually used (docs/design.md §4.4.3)."""
    mode, sb, K = cfg.mode, cfg.sb, cfg.K
    N, R, n, kd, ks, active = sp.N, sp.R, sp.n, sp.kd, sp.ks, sp.shade
    _, W, g, U, _, _ = res[:6]
    if len(res) == 7:
        ks = dr.select(res[6] > 0, 0, ks)
    w = dr.mean(U)
    active = active & (W > 0) & (w > 0)
    with dr.suspend_grad():
        num, den = shadow_sums(cfg, sampler, si,
                               ShadingPoint(None, dr.detach(N), dr.detach(R), None, dr.detach(kd),
                                            dr.detach(ks), None, None, dr.detach(n)),
                               res, active)
    rad = mi.Color3f(dr.gather(mi.Vector3f, sb["radiance"], g, active))
    num = _combine(num, n, kd, ks, rad)
    den = _combine(den, n, kd, ks, rad)
    inv_pmf = W / dr.select(active, w, 1)
    if mode == "residual":
        corr = -num * (inv_pmf / mi.Float(K))
    else:
        frac = dr.select(den > 0, num / dr.select(den > 0, den, 1), 0)
        corr = -U * inv_pmf * frac
    return dr.select(active, corr, 0)
