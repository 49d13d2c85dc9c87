"""The per-edge forms of the edge loop: one edge's (diffuse T_e, specular T_e, specular Phi_e)
on a lane by the form its group takes (:func:`_edge_form`): the plain clipped edge form, apart
where the edge lies wholly above the horizon (:func:`_split_edge`, :func:`_above_edge`), or for
small lights and the lobe's frame the fan rule, the telescoped n = 1 sum and the lobe-frame
terms (:func:`_small_light_edge`, :func:`_specular`, :func:`_lobe_edge`; docs/design.md §10).
Each takes the edge as an :class:`.lanes.Edge`, the lanes that form its specular term and the
loop's :class:`.lanes.LoopConfig` (tol, method). Uses :mod:`.arcs` (the edge terms),
:mod:`.small_light`, :mod:`.group` (the form constants), :mod:`.lanes` and :mod:`.jit`.
"""
import dataclasses

import drjit as dr
import mitsuba as mi

from . import small_light
from .arcs import clipped_edge_terms, edge_lambert, edge_term, horizon_center
from .group import _FRAME, FAN, LOBE_R, _is_lobe, _small_forms
from .jit import _if
from .lanes import without

def _edge_form(e, has_spec, cfg):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge, by the small-light forms for
    rho < RHO_MAX or the LOBE form (:func:`.group._small_forms`), else by the plain edge form (one
    branch per edge); c0, the horizon point of
    the light's side ``d`` (arcs.horizon_center), is formed only where a form needs it."""
    return _if(
        _small_forms(e.rho, e.small_s), (e,),
        lambda e: _small_light_edge(_at_horizon(e), has_spec, cfg),
        lambda e: _split_edge(e, has_spec, cfg),
        label="hintegral_edge_form")


def _at_horizon(e):
    """``e`` with its side d replaced by the horizon point c0 of that side (arcs.horizon_center)."""
    return dataclasses.replace(e, side=horizon_center(e.N, e.side))


def _split_edge(e, has_spec, cfg):
    """The plain edge form, with the common case of an edge wholly above N's horizon (both ends,
    N.pa >= 0 and N.pb >= 0, the clipped form's own test) apart: nothing to clip there, so the
    terms are the unclipped ones (the clipped form's body plus a horizon term that is exactly 0),
    the same numbers without the horizon arc's and the cut point's work."""
    above = (dr.dot(e.N, e.pa) >= 0) & (dr.dot(e.N, e.pb) >= 0)
    return _if(
        above, (e,),
        lambda e: _above_edge(e, has_spec, cfg),
        lambda e: _plain_edge(_at_horizon(e), has_spec, cfg),
        label="hintegral_edge_above")


def _above_edge(e, has_spec, cfg):
    """:func:`_plain_edge` for an edge wholly above N's horizon."""
    td = edge_lambert(e.N, e.pa, e.pb)
    ts, ps = _if(
        e.front & has_spec, (e.R, e.pa, e.pb, e.n1),
        lambda R, pa, pb, n1: edge_term(R, pa, pb, n1, cfg.tol, True, cfg.method),
        lambda R, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_above")
    return td, ts, ps


def _plain_edge(e, has_spec, cfg):
    """(diffuse T_e, specular T_e, specular Phi_e) of one edge by the edge form, clipped to N
    (``e.side``: the horizon point c0)."""
    td = clipped_edge_terms(e.N, e.N, e.side, e.pa, e.pb, None, cfg.tol, e.front, lambert=True)
    # specular term only where a lane needs it (packets of diffuse-only or back-facing lanes
    # skip it)
    ts, ps = _if(
        e.front & has_spec, (e.R, e.N, e.side, e.pa, e.pb, e.n1),
        lambda R, N, c0, pa, pb, n1: clipped_edge_terms(
            R, N, c0, pa, pb, n1, cfg.tol, True, method=cfg.method),
        lambda R, N, c0, pa, pb, n1: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular")
    return td, ts, ps


def _small_light_edge(e, has_spec, cfg):
    """The same for a light with rho < RHO_MAX or the LOBE specular form (``e.side``: the horizon
    point c0): the fan rule where its bound holds (flags from the group's first edge), else the
    telescoped n = 1 sum or the clipped edge form; the specular term by the group's form
    (:func:`_specular`). (Each conditional is passed the edge without the fields its branches
    do not read.)"""
    p_hat = e.p / e.pn
    wa, wb = e.oa / e.pn, e.ob / e.pn
    td = _if(
        e.small_d, (without(e, "R", "n1", "small_d", "small_s"), p_hat, wa, wb),
        lambda e, p_hat, wa, wb: 2 * small_light.triangle(
            e.N, mi.Float(2), p_hat, dr.cross(e.N, p_hat), wa, wb, diffuse=True),
        lambda e, p_hat, wa, wb: _diffuse_edge(e, cfg),
        label="hintegral_diffuse")
    ts, ps = _if(
        e.front & has_spec, (without(e, "rho", "small_d", "front"), wa, wb),
        lambda e, wa, wb: _specular(e, wa, wb, cfg),
        lambda e, wa, wb: (mi.Float(0), mi.Float(0)),
        label="hintegral_specular_small")
    return td, ts, ps


def _diffuse_edge(e, cfg):
    """T_e of the diffuse (n = 1) term by the edge form: for a small light wholly above the
    horizon with its cancelling part summed exactly (small_light.lambert_telescoped), else
    clipped to the horizon."""
    tele = (e.front & (e.rho < small_light.RHO_MAX)
            & (dr.dot(e.N, e.p) > (e.rho * 1.001 + 1e-6) * e.pn))
    return _if(
        tele, (without(e, "pn", "rho"),),
        lambda e: small_light.lambert_telescoped(e.N, e.p, e.oa, e.ob),
        lambda e: clipped_edge_terms(e.N, e.N, e.side, e.pa, e.pb, None, cfg.tol, e.front,
                                     lambert=True),
        label="hintegral_diffuse_form")


def _specular(e, wa, wb, cfg):
    """(T_e, Phi_e) of the specular term of one edge by the group's form ``e.small_s``: fan rule,
    the lobe's frame ((T_e, R_e): :func:`_lobe_edge`) or clipped edge form."""
    return _if(
        e.small_s == FAN, (e, wa, wb),
        lambda e, wa, wb: (
            e.n1 * small_light.triangle(e.R, e.n1, e.p / e.pn,
                                        small_light.cross_accurate(e.R, e.p) / e.pn, wa, wb),
            mi.Float(0)),
        lambda e, wa, wb: _or_lobe(without(e, "pn"), cfg, lambda e: clipped_edge_terms(
            e.R, e.N, e.side, e.pa, e.pb, e.n1, cfg.tol, True, method=cfg.method)),
        label="hintegral_specular_form")


def _or_lobe(e, cfg, other):
    """:func:`_lobe_edge` where the group's specular form ``e.small_s`` is LOBE, else ``other(e)``;
    outside :func:`.group.lobe_frame` just ``other(e)`` (nothing of the lobe's frame traced)."""
    if not _FRAME.on:
        return other(e)
    return _if(_is_lobe(e.small_s), (e,), lambda e: _lobe_edge(e, cfg), other,
               label="hintegral_specular_lobe")


def _lobe_edge(e, cfg):
    """(T_e, R_e) of the specular term of one edge in the lobe's frame (:func:`small_light.edge_rest`):
    the LOBE form's loop sums these in place of (T_e, Phi_e), :func:`.group._with_winding` closes them;
    for the LOBE_R form (0, R_e) by :func:`small_light.edge_rest_only`."""
    Axp = small_light.cross_accurate(e.R, e.p)
    return _if(e.small_s == LOBE_R, (e.R, Axp, e.n1, e.p, e.oa, e.ob),
               lambda R, Axp, n1, p, oa, ob: (mi.Float(0),
                                              small_light.edge_rest_only(R, Axp, p, oa, ob, n1)),
               lambda R, Axp, n1, p, oa, ob: small_light.edge_rest(R, Axp, p, oa, ob, n1, cfg.tol,
                                                                   cfg.method),
               label="hintegral_specular_lobe_r")


def _no_edge(*args):
    """The edge terms of a lane behind the light or culled: 0 (what the masked forms give)."""
    return mi.Float(0), mi.Float(0), mi.Float(0)
