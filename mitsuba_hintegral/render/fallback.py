"""Monte Carlo direct lighting where the camera sees a BSDF that hintegral cannot shade analytically.

The analytic value of docs/design.md §1 exists for ``ttphong``, stock ``diffuse`` and ``twosided``
wrappers of them only. Any other Mitsuba BSDF (``roughconductor``, ``conductor``, ``dielectric``,
``plastic``, ``roughplastic``, ``blendbsdf``, ...) is shaded here, lane by lane, with what Mitsuba's
``path`` integrator computes at ``max_depth = 2``: the radiance of the lights reached by exactly one
bounce (docs/design.md §8.5),

    L = E[ f(w_e) Le(w_e) V(w_e) / p_e(w_e) * m_e ] + E[ f(w_b) Le(w_b) / p_b(w_b) * m_b ],

one emitter sample (``scene.sample_emitter_direction`` with its visibility test; density p_e,
solid angle) and one BSDF sample (``bsdf.sample``; a hit on an emitter is weighted by its
``emitter.eval``), combined with the power heuristic m_e = p_e^2 / (p_e^2 + p_b^2),
m_b = p_b^2 / (p_e^2 + p_b^2) (Veach 1997, ch. 9). Delta lobes (smooth conductor, dielectric, the
coating of ``plastic``) are reached by BSDF sampling only (weight 1; an emitter sample cannot hit
them and is skipped for lanes whose BSDF has no smooth component). A BSDF-sampled ray that enters
glass and meets a light behind it is a longer path in ``path``'s terms, and is not counted: it
hits the glass's inside, which emits nothing.

Which lanes: a table indexed by the BSDF's registry id (``dr.reinterpret_array`` of the
``mi.BSDFPtr`` that ``si.bsdf()`` returns), 1 for every BSDF the analytic integrator cannot
shade, built on the host from the scene's shapes (:func:`lanes`). The table is a device array, not
a literal, so a scene change only changes its contents (no new kernel for that). A scene whose
BSDFs are all analytic gets no table and renders exactly as before (no fallback code traced).

Derivatives: nothing is detached here, so what Mitsuba's BSDF and emitter plugins give under AD
flows through (the sampled directions are not reparameterised: no visibility derivatives).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from .scene_support import check_bsdfs

__all__ = ["table", "lanes", "direct", "emitter_term", "bsdf_term", "power_heuristic"]


def _table(ids, flagged):
    """UInt32 array t with t[id] = 1 for the ids in ``flagged``, 0 for the other ids and for 0
    (no BSDF), in memory Dr.Jit allocated itself (see jit._owned) and at least 2 entries
    (a one-entry array would be a literal baked into the kernel)."""
    host = np.zeros(max(max(ids) + 1, 2), dtype=np.uint32)
    host[list(flagged)] = 1
    x = mi.UInt32(host)
    t = dr.empty(mi.UInt32, dr.width(x))
    dr.scatter(t, x, dr.arange(mi.UInt32, dr.width(x)))
    dr.eval(t)
    return t


def _registry_id(b):
    return int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(b))[0])


def table(scene):
    """The host half of :func:`lanes`, made once per scene (outside any frozen function): a
    UInt32 array indexed by BSDF registry id, 1 for the BSDFs shaded by Monte Carlo, or ``None``
    when every BSDF of the scene is analytic."""
    other = check_bsdfs(scene)
    if not other:
        return None
    ids = [_registry_id(s.bsdf()) for s in scene.shapes() if s.bsdf() is not None]
    return _table(ids, {_registry_id(b) for b in other})


def lanes(table, bsdf, active):
    """Mask of the lanes in ``active`` whose BSDF (``bsdf = si.bsdf(ray)``) is shaded by Monte
    Carlo (``table`` from :func:`table`), or ``None`` when ``table`` is (every BSDF of the scene
    analytic: then nothing changes)."""
    if table is None:
        return None
    idx = dr.reinterpret_array(mi.UInt32, bsdf)
    return active & (dr.gather(mi.UInt32, table, idx, active) != 0)


def power_heuristic(pdf_a, pdf_b):
    """Veach's power heuristic (exponent 2) for technique a; 0 where pdf_a is 0, finite for
    infinite or huge pdfs (the ratio is formed before squaring)."""
    r = dr.select(pdf_a > 0, pdf_b / pdf_a, 0)
    w = dr.rcp(1 + r * r)
    return dr.select((pdf_a > 0) & dr.isfinite(w), w, 0)


def emitter_term(scene, sampler, si, bsdf, ctx, active):
    """f Le V / p_e * m_e of one emitter sample (zero where the BSDF is purely delta)."""
    sample = sampler.next_2d(active)
    smooth = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
    ds, em_weight = scene.sample_emitter_direction(si, sample, True, smooth)
    smooth &= ds.pdf > 0
    f, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), smooth)
    m = dr.select(ds.delta, 1, power_heuristic(ds.pdf, bsdf_pdf))
    return dr.select(smooth, em_weight * f * m, 0)


def bsdf_term(scene, sampler, si, bsdf, ctx, active):
    """f Le / p_b * m_b of one BSDF sample that hits an emitter (weight 1 for a delta lobe)."""
    sample1, sample2 = sampler.next_1d(active), sampler.next_2d(active)
    bs, weight = bsdf.sample(ctx, si, sample1, sample2, active)
    ok = active & (bs.pdf > 0)
    ray = si.spawn_ray(si.to_world(bs.wo))
    si2 = scene.ray_intersect(ray, ok)
    em = si2.emitter(scene, ok)
    hit = ok & (em != None)  # noqa: E711 (a per-lane null test of an EmitterPtr)
    delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
    ds = mi.DirectionSample3f(scene, si2, si)
    em_pdf = scene.pdf_emitter_direction(si, ds, hit & ~delta)
    m = dr.select(delta, 1, power_heuristic(bs.pdf, em_pdf))
    return dr.select(hit, weight * em.eval(si2, hit) * m, 0)


def direct(scene, sampler, si, bsdf, active):
    """Direct lighting (one bounce, as ``path`` with ``max_depth = 2``) at the lanes ``active``,
    as the variant's spectrum: one emitter sample plus one BSDF sample with MIS. Draws three
    sampler dimensions after everything the analytic path drew (so analytic lanes see the same
    random numbers as without it)."""
    ctx = mi.BSDFContext()
    return (emitter_term(scene, sampler, si, bsdf, ctx, active)
            + bsdf_term(scene, sampler, si, bsdf, ctx, active))
