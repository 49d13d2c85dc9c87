"""The per-edge forms of the edge loop: one edge's (diffuse T_e, specular T_e, specular Phi_e)
on a lane by the form its group takes (:func:`_edge_form`): the plain clipped edge form, apart
where the edge lies wholly above the horizon (:func:`_split_edge`, :func:`_above_edge`), or for
small lights and the lobe's frame the fan rule, the telescoped n = 1 sum and the lobe-frame
terms (:func:`_small_light_edge`, :func:`_specular`, :func:`_lobe_edge`; docs/design.md §10).
Uses :mod:`.arcs` (the edge terms), :mod:`.small_light`, :mod:`.group` (the form constants) and
:mod:`.jit`.
"""
import drjit as dr
import mitsuba as mi

from . import small_light
from .arcs import clipped_edge_terms, edge_lambert, edge_term, horizon_center
from .group import _FRAME, FAN, LOBE_R, _is_lobe, _small_forms
from .jit import _if

def _plain_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                tol, method):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge by the edge form, clipped to N."""
    td = clipped_edge_terms(N, N, c0, pa, pb, None, tol, front, lambert=True)
    # specular term only where a lane needs it (packets of diffuse-only or back-facing lanes
    # skip it)
    ts, ps = _if(
        front & has_spec, (R, N, c0, pa, pb, n1),
        lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
            R, N, c0, pa, pb, n1, tol, True, method=method),
        lambda R, N, c0, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular")
    return td, ts, ps


def _lobe_edge(R, n1, p, oa, ob, tol, method, ss):
    """(T_e, R_e) of the specular term of one edge in the lobe's frame (:func:`small_light.edge_rest`):
    the LOBE form's loop sums these in place of (T_e, Phi_e), :func:`.group._with_winding` closes them;
    for the LOBE_R form (0, R_e) by :func:`small_light.edge_rest_only`."""
    Axp = small_light.cross_accurate(R, p)
    return _if(ss == LOBE_R, (R, Axp, n1, p, oa, ob),
               lambda R, Axp, n1, p, oa, ob: (mi.Float(0),
                                              small_light.edge_rest_only(R, Axp, p, oa, ob, n1)),
               lambda R, Axp, n1, p, oa, ob: small_light.edge_rest(R, Axp, p, oa, ob, n1, tol,
                                                                   method),
               label="hintegral_specular_lobe_r")


def _or_lobe(ss, R, n1, p, oa, ob, tol, method, other, args):
    """:func:`_lobe_edge` where the group's specular form ``ss`` is LOBE, else ``other(*args)``;
    outside :func:`.group.lobe_frame` just ``other(*args)`` (nothing of the lobe's frame traced)."""
    if not _FRAME.on:
        return other(*args)
    return _if(_is_lobe(ss), (R, n1, p, oa, ob, ss) + tuple(args),
               lambda R, n1, p, oa, ob, ss, *a: _lobe_edge(R, n1, p, oa, ob, tol, method, ss),
               lambda R, n1, p, oa, ob, ss, *a: other(*a), label="hintegral_specular_lobe")


def _small_light_edge(R, N, c0, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec,
                      tol, method):
    """The same for a light with rho < RHO_MAX or the LOBE specular form: the fan rule where its
    bound holds (flags from the group's first edge), else the telescoped n = 1 sum or the clipped
    edge form; the specular term by the group's form (:func:`_specular`)."""
    p_hat = p / pn
    wa, wb = oa / pn, ob / pn
    td = _if(
        small_d, (N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front),
        lambda N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front: 2 * small_light.triangle(
            N, mi.Float(2), p_hat, dr.cross(N, p_hat), wa, wb, diffuse=True),
        lambda N, c0, pa, pb, p, pn, rho, oa, ob, p_hat, wa, wb, front: _diffuse_edge(
            N, c0, pa, pb, p, pn, rho, oa, ob, tol, front),
        label="hintegral_diffuse")
    ts, ps = _if(
        front & has_spec, (R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s: _specular(
            R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s, tol, method),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_small")
    return td, ts, ps


def _diffuse_edge(N, c0, pa, pb, p, pn, rho, oa, ob, tol, front):
    """T_e of the diffuse (n = 1) term by the edge form: for a small light wholly above the
    horizon with its cancelling part summed exactly (small_light.lambert_telescoped), else
    clipped to the horizon."""
    tele = front & (rho < small_light.RHO_MAX) & (dr.dot(N, p) > (rho * 1.001 + 1e-6) * pn)
    return _if(
        tele, (N, c0, pa, pb, p, oa, ob, front),
        lambda N, c0, pa, pb, p, oa, ob, front: small_light.lambert_telescoped(N, p, oa, ob),
        lambda N, c0, pa, pb, p, oa, ob, front: clipped_edge_terms(
            N, N, c0, pa, pb, None, tol, front, lambert=True),
        label="hintegral_diffuse_form")


def _specular(R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s, tol, method):
    """(T_e, Phi_e) of the specular term of one edge by the group's form ``small_s``: fan rule,
    the lobe's frame ((T_e, R_e): :func:`_lobe_edge`) or clipped edge form."""
    return _if(
        small_s == FAN, (R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, small_s),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, ss: (
            n1 * small_light.triangle(R, n1, p / pn, small_light.cross_accurate(R, p) / pn, wa, wb),
            mi.Float(0)),
        lambda R, N, c0, pa, pb, n1, p, pn, wa, wb, oa, ob, ss: _or_lobe(
            ss, R, n1, p, oa, ob, tol, method,
            lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
                R, N, c0, pa, pb, n1, tol, True, method=method), (R, N, c0, pa, pb, n1)),
        label="hintegral_specular_form")


def _edge_form(R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec, tol,
               method):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge, by the small-light forms for
    rho < RHO_MAX or the LOBE form (:func:`.group._small_forms`), else by the plain edge form (one
    branch per edge); c0, the horizon point of
    the light's side ``d`` (arcs.horizon_center), is formed only where a form needs it."""
    return _if(
        _small_forms(rho, small_s),
        (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front),
        lambda R, N, d, *a: _small_light_edge(R, N, horizon_center(N, d), *a, has_spec, tol, method),
        lambda *a: _split_edge(*a, has_spec, tol, method),
        label="hintegral_edge_form")


def _split_edge(R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front, has_spec, tol,
                method):
    """The plain edge form, with the common case of an edge wholly above N's horizon (both ends,
    N.pa >= 0 and N.pb >= 0, the clipped form's own test) apart: nothing to clip there, so the
    terms are the unclipped ones (the clipped form's body plus a horizon term that is exactly 0),
    the same numbers without the horizon arc's and the cut point's work."""
    above = (dr.dot(N, pa) >= 0) & (dr.dot(N, pb) >= 0)
    return _if(
        above, (R, N, d, pa, pb, n1, p, pn, rho, oa, ob, small_d, small_s, front),
        lambda R, N, d, pa, pb, n1, p, pn, rho, oa, ob, sd, ss, front: _above_edge(
            R, N, pa, pb, n1, front, has_spec, tol, method),
        lambda R, N, d, *a: _plain_edge(R, N, horizon_center(N, d), *a, has_spec, tol, method),
        label="hintegral_edge_above")


def _above_edge(R, N, pa, pb, n1, front, has_spec, tol, method):
    """:func:`_plain_edge` for an edge wholly above N's horizon."""
    td = edge_lambert(N, pa, pb)
    ts, ps = _if(
        front & has_spec, (R, pa, pb, n1),
        lambda R, pa, pb, n1: edge_term(R, pa, pb, n1, tol, True, method),
        lambda R, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_above")
    return td, ts, ps


def _no_edge(*args):
    """The edge terms of a lane behind the light or culled: 0 (what the masked forms give)."""
    return mi.Float(0), mi.Float(0), mi.Float(0)
