"""The ``ttphong`` BSDF: Lambertian diffuse + normalised Phong lobe (Tanaka-Takahashi model).

This is the BSDF whose Mitsuba ``eval()`` (cosine foreshortening included) is exactly the
brightness of the Tanaka-Takahashi Phong model (docs/design.md §1)::

    f(wi, wo) cos(theta_o) = kd/pi * cos(theta_o) + ks * (n+1)/(2 pi) * max(0, R.wo)^n,

with R = 2 (N.wi) N - wi the mirror direction of wi (in local coordinates R = (-wi.x, -wi.y, wi.z)),
and zero unless cos(theta_i) > 0 and cos(theta_o) > 0. Note that the specular term carries *no*
cos(theta_o) factor: that is the model of the paper, and it is what the analytic integrator
computes with the H-integral. Rendered by any Mitsuba integrator, a scene with this BSDF therefore
converges to the analytic image.

Normalisation: (n+1)/(2 pi) * int_{R.w >= 0} (R.w)^n dw = 1, so ``ks`` is the albedo of the
specular lobe while the lobe lies entirely above the horizon (at normal incidence); at oblique
incidence part of the lobe is cut off by the horizon and the albedo is smaller. With
kd + ks <= 1 the BSDF never reflects more than it receives.

Sampling (one-sample mixture, see ``TTPhongBSDF``): with probability p_d a cosine-weighted
direction, otherwise a direction from the normalised cos^n lobe about R over R's whole
hemisphere; a lobe sample below the surface is a failed sample (weight 0, pdf 0).

The class is built per variant by :func:`define` (see ``mitsuba_hintegral.render.plugins``).
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import ParameterError

PLUGIN_NAME = "ttphong"

# Tolerance of the load-time check kd + ks <= 1 (float32 rounding, e.g. 0.7 + 0.3).
_ENERGY_TOL = 1e-6


# --------------------------------------------------------------------------------------------
#  Parameter parsing and validation (host side, no kernels involved)
# --------------------------------------------------------------------------------------------

def _as_texture(props, name, default):
    """The reflectance ``name`` as a ``mi.Texture``: textures pass through, numbers become
    ``uniform``, colors become ``srgb`` (range-checked first, so the error names ``name``)."""
    if name not in props:
        value = default
    else:
        value = props[name]
    if isinstance(value, mi.Texture):
        return value
    if isinstance(value, (bool, str)):
        raise ParameterError(f"{PLUGIN_NAME}: '{name}' must be a float, an RGB color or a texture, "
                         f"got {value!r}")
    if isinstance(value, (int, float)):
        _check_unit_range(name, np.array([float(value)]))
        return mi.load_dict({"type": "uniform", "value": float(value)})
    # Properties.Spectrum, from <spectrum name=".." value="0.4"/>
    if hasattr(value, "is_uniform") and hasattr(value, "values"):
        if value.is_uniform():
            v = float(list(value.values)[0])
            _check_unit_range(name, np.array([v]))
            return mi.load_dict({"type": "uniform", "value": v})
        raise ParameterError(f"{PLUGIN_NAME}: '{name}': a non-uniform <spectrum> is not supported, "
                         f"use an <rgb> color or a texture")
    try:  # ScalarColor3d (from <rgb>, {'type': 'rgb', ...}), Array3f64 (a Python list), ...
        rgb = np.array([float(value[i]) for i in range(3)])
    except Exception as e:  # noqa: BLE001
        raise ParameterError(f"{PLUGIN_NAME}: '{name}' must be a float, an RGB color or a texture, "
                         f"got {value!r}") from e
    _check_unit_range(name, rgb)
    return mi.load_dict({"type": "srgb", "color": mi.ScalarColor3f(*rgb)})


def _check_unit_range(name, values):
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)) or np.any(values < 0) or np.any(values > 1):
        raise ParameterError(f"{PLUGIN_NAME}: '{name}' must lie in [0, 1] in every channel, "
                         f"got {_fmt(values)}")


def _fmt(values):
    values = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if values.size == 1:
        return f"{values[0]:.6g}"
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def _texture_bounds(tex):
    """Bounds ``(lo, hi, kind)`` of a reflectance texture's values, or None if unknown.

    ``kind`` says how good they are:

    - ``"constant"``: not spatially varying; lo = hi = the value per channel;
    - ``"texels"``: a texel tensor among its parameters (``bitmap``): per-channel min/max of the
      texels, which nearest and bilinear filtering never leave (bicubic may overshoot);
    - ``"max"``: only ``Texture.max()`` (a scalar over all channels; lo = None).
    """
    if not tex.is_spatially_varying():
        si = dr.zeros(mi.SurfaceInteraction3f, 1)
        v = np.array(tex.eval(si), dtype=np.float64).reshape(-1)
        return v, v, "constant"
    try:
        params = mi.traverse(tex)
        for key in params.keys():
            value = params[key]
            if isinstance(value, mi.TensorXf):
                arr = np.array(value, dtype=np.float64)
                arr = arr.reshape(-1, arr.shape[-1]) if arr.ndim >= 2 else arr.reshape(-1, 1)
                return arr.min(axis=0), arr.max(axis=0), "texels"
    except Exception:  # noqa: BLE001 -- best effort, fall back to Texture.max()
        pass
    try:
        return None, np.array([float(tex.max())]), "max"
    except Exception:  # noqa: BLE001 -- "Texture::max(): not implemented!"
        return None


def _check_exponent(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{PLUGIN_NAME}: 'exponent' must be a float >= 1 (a constant, not a "
                         f"texture), got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 1:
        raise ParameterError(f"{PLUGIN_NAME}: 'exponent' must be a finite float >= 1, got {value:g}")
    return value


def _check_reflectances(kd, ks):
    """Raise ParameterError unless both reflectances lie in [0, 1] and kd + ks <= 1 per channel.

    The sum check is exact when one reflectance is constant and the other is constant or a
    bitmap (the bound is attained). Otherwise (two spatially varying reflectances, or a texture
    known only through ``Texture.max()``) only an upper bound of the sum is known, which may
    exceed 1 although the pointwise sum does not: then a warning is logged instead.
    """
    bounds = {}
    for name, tex in (("diffuse_reflectance", kd), ("specular_reflectance", ks)):
        b = _texture_bounds(tex)
        if b is None:
            mi.Log(mi.LogLevel.Warn, f"{PLUGIN_NAME}: cannot determine the range of texture "
                   f"'{name}'; its range and kd + ks <= 1 are not checked")
            continue
        bounds[name] = b
        lo, hi, _ = b
        if lo is not None and (not np.all(np.isfinite(lo)) or np.any(lo < 0)):
            raise ParameterError(f"{PLUGIN_NAME}: '{name}' must lie in [0, 1] in every channel, "
                             f"got a minimum of {_fmt(lo)}")
        if not np.all(np.isfinite(hi)) or np.any(hi > 1 + _ENERGY_TOL):
            raise ParameterError(f"{PLUGIN_NAME}: '{name}' must lie in [0, 1] in every channel, "
                             f"got a maximum of {_fmt(hi)}")
    if len(bounds) < 2:
        return
    (_, hd, kind_d), (_, hs, kind_s) = bounds["diffuse_reflectance"], bounds["specular_reflectance"]
    if hd.size != hs.size and min(hd.size, hs.size) != 1:
        return  # channel layouts differ; nothing sensible to compare
    total = hd + hs
    if np.any(total > 1 + _ENERGY_TOL):
        c = int(np.argmax(total))
        what = (f"{hd.flat[min(c, hd.size - 1)]:.6g} + {hs.flat[min(c, hs.size - 1)]:.6g} = "
                f"{total.flat[c]:.6g}" + (f" in channel {c}" if total.size > 1 else ""))
        kinds = {kind_d, kind_s}
        if "constant" in kinds and "max" not in kinds:  # the bound is attained
            raise ParameterError(f"{PLUGIN_NAME}: energy conservation requires "
                             f"diffuse_reflectance + specular_reflectance <= 1 in every "
                             f"channel, got {what}")
        mi.Log(mi.LogLevel.Warn, f"{PLUGIN_NAME}: max(diffuse_reflectance) + "
               f"max(specular_reflectance) = {what} > 1; make sure that the pointwise sum "
               f"is <= 1")


def _indent(s, prefix="  "):
    return s.replace("\n", "\n" + prefix)


# --------------------------------------------------------------------------------------------
#  The plugin class (built for the active variant)
# --------------------------------------------------------------------------------------------

def define():
    """Build and return the ``ttphong`` BSDF class for the current Mitsuba variant."""

    class TTPhongBSDF(mi.BSDF):
        r"""
        .. _bsdf-ttphong:

        Tanaka-Takahashi Phong (:monosp:`ttphong`)
        ------------------------------------------

        .. pluginparameters::

         * - diffuse_reflectance
           - |spectrum| or |texture|
           - Diffuse albedo :math:`k_d` (Default: 0.5)
           - |exposed|, |differentiable|

         * - specular_reflectance
           - |spectrum| or |texture|
           - Albedo :math:`k_s` of the normalised Phong lobe (Default: 0.2)
           - |exposed|, |differentiable|

         * - exponent
           - |float|
           - Phong exponent :math:`n \ge 1`; a constant, not a texture (Default: 30)
           - |exposed|, |differentiable|

        A one-sided BSDF made of a Lambertian term and a normalised Phong lobe about the mirror
        direction :math:`R = 2(N\cdot\omega_i)N - \omega_i`. Its ``eval()``, which includes the
        cosine foreshortening, returns

        .. math::

            f(\omega_i, \omega_o)\cos\theta_o = \frac{k_d}{\pi}\cos\theta_o
                + k_s\,\frac{n+1}{2\pi}\,\max(0, R\cdot\omega_o)^n

        for :math:`\cos\theta_i > 0` and :math:`\cos\theta_o > 0`, and zero otherwise. This is
        exactly the brightness of the Tanaka-Takahashi model for polygonal Lambertian lights,
        which the ``hintegral`` integrator evaluates in closed form; the specular term has no
        :math:`\cos\theta_o` factor, so the BSDF is not reciprocal (by design, as in the
        paper); in ``TransportMode.Importance`` (light tracing: ``ptracer``) ``eval`` returns the
        adjoint :math:`f(\omega_o, \omega_i)\cos\theta_o`, i.e. the lobe term times
        :math:`\cos\theta_o / \cos\theta_i`, so that light and path tracing agree. :math:`k_s` is the lobe's albedo while the lobe is entirely above the horizon
        (normal incidence); at oblique incidence the horizon cuts part of it off. The plugin
        requires :math:`k_d + k_s \le 1` per channel, :math:`0 \le k_d, k_s` and :math:`n \ge 1`,
        and raises an error naming the offending parameter otherwise. (With two spatially
        varying reflectances only :math:`\max k_d + \max k_s` is known at load time; if that
        exceeds 1 a warning is logged.)

        Component 0 is the diffuse term (``DiffuseReflection``), component 1 the lobe
        (``GlossyReflection``); a ``BSDFContext`` that disables one of them removes it from
        ``eval``, ``pdf`` and ``sample``.

        *Sampling.* A one-sample mixture: with probability
        :math:`p_d = \bar k_d / (\bar k_d + \bar k_s)` (channel means, per lane; 1 if both are
        zero) a cosine-weighted direction, otherwise a direction from the density
        :math:`\frac{n+1}{2\pi}(R\cdot\omega)^n` on the hemisphere about :math:`R`; a lobe sample
        below the surface is a failed sample (zero weight and pdf). The pdf is the mixture
        density, zero below the surface. For gray reflectances this rule makes the sample weight
        exactly :math:`k_d + k_s` for every successful sample, whatever the directions, and for
        colored ones it keeps the weight below :math:`3(k_d + k_s)`; there is therefore no
        clamping of :math:`p_d` (a zero reflectance gets zero samples).

        *Attributes.* ``has_attribute``, ``eval_attribute``, ``eval_attribute_1`` and
        ``eval_attribute_3`` know ``diffuse_reflectance``, ``specular_reflectance`` and
        ``exponent``: ``eval_attribute_1`` returns the channel mean of a reflectance and
        :math:`n` for ``exponent``; ``eval_attribute`` / ``eval_attribute_3`` return the
        color (:math:`n` in every channel for ``exponent``). They are reachable per lane through
        ``si.bsdf()`` (a ``mi.BSDFPtr``) in kernel code, which is how the analytic integrator
        reads :math:`k_d, k_s, n`. ``eval_diffuse_reflectance`` returns :math:`k_d`.

        The exponent is stored as an opaque ``mi.Float``, so changing it (``mi.traverse`` /
        ``params.update()``) never recompiles a kernel.

        .. tabs::

            .. code-tab:: xml
                :name: ttphong-bsdf

                <bsdf type="ttphong">
                    <rgb name="diffuse_reflectance" value="0.4, 0.3, 0.2"/>
                    <float name="specular_reflectance" value="0.3"/>
                    <float name="exponent" value="50"/>
                </bsdf>

            .. code-tab:: python

                'type': 'ttphong',
                'diffuse_reflectance': {
                    'type': 'rgb',
                    'value': [0.4, 0.3, 0.2]
                },
                'specular_reflectance': 0.3,
                'exponent': 50.0
        """

        def __init__(self, props):
            super().__init__(props)
            self.m_kd = _as_texture(props, "diffuse_reflectance", 0.5)
            self.m_ks = _as_texture(props, "specular_reflectance", 0.2)
            n = _check_exponent(props.get("exponent", 30.0))
            _check_reflectances(self.m_kd, self.m_ks)
            self.m_exponent = dr.opaque(mi.Float, n, 1)

            diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [diffuse, glossy]
            self.m_flags = diffuse | glossy

        # ---------------------------------------------------------------- helpers

        def _enabled(self, ctx):
            return (ctx.is_enabled(mi.BSDFFlags.DiffuseReflection, 0),
                    ctx.is_enabled(mi.BSDFFlags.GlossyReflection, 1))

        def _lobe(self, wi, wo):
            """(n+1)/(2 pi) max(0, R.wo)^n: the lobe's eval term and its sampling density."""
            n = self.m_exponent
            c = dr.dot(mi.reflect(wi), wo)
            pos = c > 0
            # pow of a safe base: no NaN (forward or adjoint) where the lobe is zero
            p = dr.power(dr.select(pos, c, 1.0), n)
            return dr.select(pos, p * (n + 1) * dr.inv_two_pi, 0.0)

        def _diffuse_prob(self, si, active, has_d, has_s):
            """Mixture weight p_d of the cosine-hemisphere strategy, per lane."""
            if not has_s:
                return mi.Float(1.0)
            if not has_d:
                return mi.Float(0.0)
            md = dr.mean(self.m_kd.eval(si, active))
            ms = dr.mean(self.m_ks.eval(si, active))
            total = md + ms
            return dr.select(total > 0, md / dr.select(total > 0, total, 1.0), 1.0)

        def _eval_pdf(self, ctx, si, wo, active):
            has_d, has_s = self._enabled(ctx)
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0) & (cos_o > 0)
            if not (has_d or has_s):
                width = dr.width((si.wi, wo, active))
                return dr.zeros(mi.Spectrum, width), dr.zeros(mi.Float, width)

            value = dr.zeros(mi.Spectrum)
            lobe = self._lobe(si.wi, wo) if has_s else mi.Float(0.0)
            if has_d:
                value += self.m_kd.eval(si, active) * (cos_o * dr.inv_pi)
            if has_s:
                spec = self.m_ks.eval(si, active) * lobe
                if ctx.mode == mi.TransportMode.Importance:
                    # adjoint BSDF f*(wi, wo) = f(wo, wi): the lobe is not reciprocal (its f
                    # carries 1/cos(theta_o)), so light tracing gets cos(theta_o)/cos(theta_i)
                    spec *= cos_o / dr.select(cos_i > 0, cos_i, 1.0)
                value += spec

            p_d = self._diffuse_prob(si, active, has_d, has_s)
            pdf = p_d * (cos_o * dr.inv_pi) + (1.0 - p_d) * lobe
            return (dr.select(active, value, 0.0),
                    dr.select(active, pdf, 0.0))

        # ---------------------------------------------------------------- BSDF interface

        def eval(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)[0]

        def pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            has_d, has_s = self._enabled(ctx)
            width = dr.width((si.wi, sample1, sample2, active))
            bs = dr.zeros(mi.BSDFSample3f, width)
            if not (has_d or has_s):
                return bs, dr.zeros(mi.Spectrum, width)
            active = active & (mi.Frame3f.cos_theta(si.wi) > 0)

            # --------------------- Choose a strategy ---------------------
            p_d = self._diffuse_prob(si, active, has_d, has_s)
            if has_d and has_s:
                choose_d = sample1 < p_d
            else:
                choose_d = mi.Bool(has_d)

            # --------------------- Cosine hemisphere ---------------------
            wo_d = mi.warp.square_to_cosine_hemisphere(sample2)

            # --------------------- cos^n lobe about R --------------------
            # density (n+1)/(2 pi) cos^n(theta) on R's hemisphere: cos(theta) = u^(1/(n+1)).
            # 1 - cos(theta) = -expm1(log(u)/(n+1)) is formed without cancellation (a series
            # for small arguments), so sin(theta) keeps full float32 precision near R even for
            # very large n.
            n = self.m_exponent
            t = dr.log(sample2.x) / (n + 1.0)
            one_minus_cos = dr.select(
                t > -1e-2,
                -t * (1.0 + t * (1.0 / 2.0 + t * (1.0 / 6.0 + t * (1.0 / 24.0)))),
                1.0 - dr.exp(t))
            cos_t = 1.0 - one_minus_cos
            sin_t = dr.safe_sqrt(one_minus_cos * (2.0 - one_minus_cos))
            sin_p, cos_p = dr.sincos(dr.two_pi * sample2.y)
            local = mi.Vector3f(sin_t * cos_p, sin_t * sin_p, cos_t)
            wo_s = mi.Frame3f(mi.reflect(si.wi)).to_world(local)

            bs.wo = dr.select(choose_d, wo_d, wo_s)
            bs.eta = 1.0
            bs.sampled_component = dr.select(choose_d, mi.UInt32(0), mi.UInt32(1))
            bs.sampled_type = dr.select(choose_d,
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
                                        mi.UInt32(+mi.BSDFFlags.GlossyReflection))

            # --------------------- Weight = eval / pdf -------------------
            # (a lobe sample below the surface gets pdf 0 and weight 0)
            value, pdf = self._eval_pdf(ctx, si, bs.wo, active)
            ok = active & (pdf > 0)
            bs.pdf = dr.select(ok, pdf, 0.0)
            weight = dr.select(ok, value / dr.select(ok, pdf, 1.0), 0.0)
            return bs, weight

        def eval_diffuse_reflectance(self, si, active=True):
            return self.m_kd.eval(si, active)

        # ---------------------------------------------------------------- attributes

        _ATTRIBUTES = ("diffuse_reflectance", "specular_reflectance", "exponent")

        def _texture(self, name):
            if name == "diffuse_reflectance":
                return self.m_kd
            if name == "specular_reflectance":
                return self.m_ks
            raise ParameterError(f"{PLUGIN_NAME}: unknown attribute {name!r} (known: "
                             f"{', '.join(self._ATTRIBUTES)})")

        def has_attribute(self, name, active=True):
            return mi.Bool(name in self._ATTRIBUTES)

        def eval_attribute(self, name, si, active=True):
            if name == "exponent":
                return dr.select(active, mi.UnpolarizedSpectrum(self.m_exponent), 0.0)
            return self._texture(name).eval(si, active)

        def eval_attribute_1(self, name, si, active=True):
            if name == "exponent":
                return dr.select(active, mi.Float(self.m_exponent), 0.0)
            return dr.mean(self._texture(name).eval(si, active))

        def eval_attribute_3(self, name, si, active=True):
            if name == "exponent":
                return dr.select(active, mi.Color3f(self.m_exponent), 0.0)
            return self._texture(name).eval_3(si, active)

        # ---------------------------------------------------------------- parameters

        def traverse(self, callback):
            callback.put("diffuse_reflectance", self.m_kd, mi.ParamFlags.Differentiable)
            callback.put("specular_reflectance", self.m_ks, mi.ParamFlags.Differentiable)
            callback.put("exponent", self.m_exponent, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys=[]):  # noqa: B006 (Mitsuba's signature)
            n = np.array(dr.detach(self.m_exponent), dtype=np.float64).reshape(-1)
            if n.size != 1:
                raise ParameterError(f"{PLUGIN_NAME}: 'exponent' must be a single value, got "
                                 f"{n.size} values")
            _check_exponent(float(n[0]))
            _check_reflectances(self.m_kd, self.m_ks)
            dr.make_opaque(self.m_exponent)

        def to_string(self):
            n = float(np.array(dr.detach(self.m_exponent)).reshape(-1)[0])
            return ("TTPhongBSDF[\n"
                    f"  diffuse_reflectance = {_indent(str(self.m_kd))},\n"
                    f"  specular_reflectance = {_indent(str(self.m_ks))},\n"
                    f"  exponent = {n:g}\n"
                    "]")

    return TTPhongBSDF
