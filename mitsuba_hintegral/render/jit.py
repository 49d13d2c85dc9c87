"""Dr.Jit helpers that the renderer's modules share: arrays in memory Dr.Jit allocated itself
(:func:`_owned`), the AD-aware conditional (:func:`_if`), colours (:func:`_rgb`,
:func:`_spectrum`) and packet gathers of packed buffers (:func:`_packets`). Uses :mod:`.adjoint`
(whether a conditional may stay symbolic while its arguments carry derivatives).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from ..kernel._jit import array4_t
from . import adjoint


def _rgb(x):
    """A colour as ``mi.Color3f`` (a monochrome value is repeated in R, G, B)."""
    return mi.Color3f(x) if dr.size_v(type(x)) == 3 else mi.Color3f(x[0])


def _spectrum(rgb):
    """The integrator's RGB sum as the variant's spectrum (luminance in monochrome variants)."""
    return mi.Spectrum(rgb) if mi.is_rgb else mi.Spectrum(mi.luminance(rgb))


def _owned(T, values):
    """``values`` (numpy) as an array of type ``T`` in memory Dr.Jit allocated itself.

    Dr.Jit specializes a kernel on whether each input pointer is aligned; arrays made from numpy
    buffers may or may not be, which would make renders compile extra kernel variants at random.
    """
    x = T(np.ascontiguousarray(values))
    y = dr.empty(T, dr.width(x))
    dr.scatter(y, x, dr.arange(dr.uint32_array_t(T), dr.width(x)))
    dr.eval(y)
    return y


def _if(cond, args, true_fn, false_fn, label, both=None):
    """``dr.if_stmt`` or, where an argument carries derivatives, both branches and a select.

    Dr.Jit 1.5's forward-mode AD failed on these conditionals inside the edge loop ("evaluate a
    symbolic variable ... not permitted" for light-vertex derivatives), so differentiated renders
    evaluate both branches; primal renders and the reverse-mode adjoint pass
    (:func:`.adjoint.render_backward`, where the symbolic conditional differentiates correctly)
    keep the conditional: packets skip what no lane needs, and evaluating every branch cost the
    adjoint pass 3.6x its time (docs/design.md §9.4). ``both`` overrides the test (for detached
    arguments in a differentiated render).
    """
    if (dr.grad_enabled(args) if both is None else both) and not adjoint.symbolic_branches():
        t, f = true_fn(*args), false_fn(*args)
        if isinstance(t, tuple):
            return tuple(dr.select(cond, a, b) for a, b in zip(t, f))
        return dr.select(cond, t, f)
    return dr.if_stmt(args=args, cond=cond, true_fn=true_fn, false_fn=false_fn, label=label)


def _packets(pack, i, row):
    """The 4-float packets of row ``i`` of a packed buffer whose rows are ``row`` floats long
    (edge_topology._packs), one packet gather each."""
    A4, k = array4_t(mi.Float), row // 4
    return [dr.gather(A4, pack, k * i + j) for j in range(k)]
