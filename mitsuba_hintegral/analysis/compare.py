"""Statistics of an image A against a reference B, and the one acceptance rule.

Images are H x W x 3 arrays (RGB); variances are per-pixel variances of the pixel *mean* (what
the ``var.*`` channels of :mod:`mitsuba_hintegral.io.exrio` files hold), for B and optionally A.

**z-test.** For every pixel and channel c::

    z = (A − B) / sqrt(var_B + var_A + floor),   floor = (r·|B|)² + (a·mean|B|)²

and a pixel *passes* when ``|z| <= 4`` in all three channels (non-finite values fail). The test
passes when at least 99.75 % of the pixels pass, the acceptance rule of Mitsuba's own rendering
tests.

**Variance floor.** Mitsuba's render tests clamp the variance at an absolute 1e-4 (σ >= 0.01),
which is 10 % of a pixel of value 0.1 and lets any dark pixel pass trivially. Here the floor is
relative to the pixel: ``r = 1e-3`` (σ >= 0.1 % of the reference value, so a pass needs
``|A − B| <= 0.4 %`` of B where the reference has no noise, e.g. a directly visible emitter;
this covers half-float storage, relative rounding <= 2.4e-4 per file, and the analytic kernel's
~5e-4 tolerance), plus a tiny absolute term ``a = 1e-3`` times the reference's mean value so
that black reference pixels (shadows, background, where var_B = 0) accept only a deviation of
0.4 % of the image's mean brightness.

**Relative bias** of the image mean: ``mean(A) / mean(B) − 1`` over all pixels and channels,
with the standard error of ``mean(B)`` (``sqrt(Σ var_B) / N / mean(B)``, pixels independent)
and the combined one including var_A when A has variance. The bias check passes when
``|bias| <= k·SE + tol`` with ``k = 1``, ``tol = 1e-3`` (the regression-test rule).

**RMSE** over all values; relative RMSE = RMSE / mean|B|; ``noise_rmse`` = sqrt(mean(var_A +
var_B)), the RMSE that noise alone would give.
"""
import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ParameterError
from ..io.exrio import image_arrays, read_exr
from .figures import write_comparison_figure, write_heatmap
from .rule import ABS_FLOOR, BIAS_K, BIAS_TOL, MIN_PASS_FRACTION, REL_FLOOR, Z_THRESHOLD

__all__ = [
    "Z_THRESHOLD", "REL_FLOOR", "ABS_FLOOR", "MIN_PASS_FRACTION", "BIAS_K", "BIAS_TOL",
    "Stats", "variance_floor", "z_scores", "compare", "compare_files",
]



@dataclass
class Stats:
    """Comparison statistics (:func:`compare`); fields that need B's variance are ``None``
    without it."""

    width: int
    height: int
    mean_a: float
    mean_b: float
    rmse: float
    rel_rmse: float
    max_abs_diff: float
    rel_bias: float
    rel_bias_channels: tuple
    nonfinite_pixels: int
    a_has_variance: bool = False
    noise_rmse: float = None
    rel_bias_se_ref: float = None
    rel_bias_se: float = None
    bias_ok: bool = None
    z_pass_fraction: float = None
    z_failed_pixels: int = None
    z_max_abs: float = None
    z_ok: bool = None
    z_threshold: float = Z_THRESHOLD
    rel_floor: float = REL_FLOOR
    abs_floor: float = ABS_FLOOR
    min_pass_fraction: float = MIN_PASS_FRACTION
    bias_k: float = BIAS_K
    bias_tol: float = BIAS_TOL

    @property
    def has_variance(self):
        """Whether the reference had variance (z-test and bias check available)."""
        return self.z_pass_fraction is not None

    @property
    def ok(self):
        """The acceptance rule: every value finite, the z-test and the bias check passed
        (``None`` when the reference has no variance). The one rule of the package, used by
        ``hintegral compare --check``, the regression tests and ``scripts/device_check.py``."""
        if not self.has_variance:
            return None
        return bool(self.nonfinite_pixels == 0 and self.z_ok and self.bias_ok)

    def as_dict(self):
        """The fields as a plain dict."""
        return asdict(self)

    def lines(self):
        """Human-readable report, one statistic per line."""
        out = [
            f"size               {self.width}x{self.height}",
            f"mean A / mean B    {self.mean_a:.6g} / {self.mean_b:.6g}",
            f"RMSE               {self.rmse:.4g}",
            f"relative RMSE      {self.rel_rmse:.4g}   (RMSE / mean|B|)",
            f"max |A - B|        {self.max_abs_diff:.4g}",
            "relative bias      {:+.3e}   (R {:+.2e}, G {:+.2e}, B {:+.2e})".format(
                self.rel_bias, *self.rel_bias_channels),
        ]
        if self.nonfinite_pixels:
            out.append(f"non-finite pixels  {self.nonfinite_pixels}")
        if self.has_variance:
            out += [
                f"noise RMSE         {self.noise_rmse:.4g}   (expected from the variances)",
                f"bias std. error    {self.rel_bias_se:.3e}   (reference alone "
                f"{self.rel_bias_se_ref:.3e})",
                f"bias check         {'PASS' if self.bias_ok else 'FAIL'}   "
                f"(|bias| <= {self.bias_k:g}*SE + {self.bias_tol:g})",
                f"z-test pass        {100 * self.z_pass_fraction:.3f} %   "
                f"({self.z_failed_pixels} pixels with |z| > {self.z_threshold:g}; "
                f"max |z| {self.z_max_abs:.3g})",
                f"z-test check       {'PASS' if self.z_ok else 'FAIL'}   "
                f"(>= {100 * self.min_pass_fraction:g} % of pixels; variance floor "
                f"({self.rel_floor:g}*|B|)^2 + ({self.abs_floor:g}*mean|B|)^2)",
            ]
        else:
            out.append("z-test             n/a (B has no variance channels)")
        return out


def _image(x, name):
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ParameterError(f"{name} must be H x W x 3, got shape {arr.shape}")
    return arr


def variance_floor(b, rel_floor=REL_FLOOR, abs_floor=ABS_FLOOR):
    """Per-value variance floor ``(rel_floor·|B|)² + (abs_floor·mean|B|)²`` (module doc)."""
    b = np.asarray(b, dtype=np.float64)
    scale = float(np.mean(np.abs(b[np.isfinite(b)]))) if np.isfinite(b).any() else 0.0
    return (rel_floor * np.abs(b)) ** 2 + (abs_floor * scale) ** 2


def z_scores(a, b, var_b, var_a=None, rel_floor=REL_FLOOR, abs_floor=ABS_FLOOR):
    """Per-value z-scores ``(A − B) / sqrt(var_B + var_A + floor)`` (module doc)."""
    a, b, var_b = _image(a, "A"), _image(b, "B"), _image(var_b, "var B")
    var = var_b + variance_floor(b, rel_floor, abs_floor)
    if var_a is not None:
        var = var + _image(var_a, "var A")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (a - b) / np.sqrt(var)
    # 0/0 (A = B = 0 with a zero floor) is a perfect match, not a failure.
    z[(a == b) & (var == 0)] = 0.0
    return z


def compare(a, b, var_a=None, var_b=None, z_threshold=Z_THRESHOLD, rel_floor=REL_FLOOR,
            abs_floor=ABS_FLOOR, min_pass_fraction=MIN_PASS_FRACTION, bias_k=BIAS_K,
            bias_tol=BIAS_TOL):
    """Statistics of image ``a`` against reference ``b`` (H x W x 3); returns :class:`Stats`.

    ``var_a``/``var_b`` are variances of the pixel means (``None`` when unknown). Raises
    ``ValueError`` when the shapes differ.
    """
    a, b = _image(a, "A"), _image(b, "B")
    if a.shape != b.shape:
        raise ParameterError(f"images differ in size: A is {a.shape[1]}x{a.shape[0]}, "
                         f"B is {b.shape[1]}x{b.shape[0]}")
    h, w, _ = a.shape
    diff = a - b
    finite = np.isfinite(diff)
    mean_a, mean_b = float(np.mean(a)), float(np.mean(b))
    mean_abs_b = float(np.mean(np.abs(b)))
    rmse = float(np.sqrt(np.mean(diff ** 2)))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_bias = mean_a / mean_b - 1.0 if mean_b else math.nan
        channels = tuple(float(x) for x in np.mean(a, axis=(0, 1)) / np.mean(b, axis=(0, 1)) - 1)
    stats = Stats(
        width=w, height=h, mean_a=mean_a, mean_b=mean_b, rmse=rmse,
        rel_rmse=rmse / mean_abs_b if mean_abs_b else math.nan,
        max_abs_diff=float(np.max(np.abs(diff))) if finite.all() else math.nan,
        rel_bias=rel_bias, rel_bias_channels=channels,
        nonfinite_pixels=int(np.count_nonzero(~finite.all(axis=-1))),
        z_threshold=z_threshold, rel_floor=rel_floor, abs_floor=abs_floor,
        min_pass_fraction=min_pass_fraction, bias_k=bias_k, bias_tol=bias_tol,
        a_has_variance=var_a is not None,
    )
    if var_b is None:
        return stats

    var_b = _image(var_b, "var B")
    if var_b.shape != b.shape:
        raise ParameterError(f"variance of B has shape {var_b.shape}, B has {b.shape}")
    if var_a is not None:
        var_a = _image(var_a, "var A")
        if var_a.shape != a.shape:
            raise ParameterError(f"variance of A has shape {var_a.shape}, A has {a.shape}")
    n = b.size
    var_sum = var_b + (var_a if var_a is not None else 0.0)
    stats.noise_rmse = float(np.sqrt(np.mean(var_sum)))
    stats.rel_bias_se_ref = float(np.sqrt(np.sum(var_b)) / n / abs(mean_b)) if mean_b else math.nan
    stats.rel_bias_se = float(np.sqrt(np.sum(var_sum)) / n / abs(mean_b)) if mean_b else math.nan
    stats.bias_ok = bool(abs(rel_bias) <= bias_k * stats.rel_bias_se + bias_tol)

    z = z_scores(a, b, var_b, var_a, rel_floor, abs_floor)
    pixel_ok = np.all(np.abs(z) <= z_threshold, axis=-1)  # NaN compares False: fails
    stats.z_pass_fraction = float(np.mean(pixel_ok))
    stats.z_failed_pixels = int(np.count_nonzero(~pixel_ok))
    finite_z = np.abs(z[np.isfinite(z)])
    stats.z_max_abs = float(finite_z.max()) if finite_z.size else math.nan
    stats.z_ok = bool(stats.z_pass_fraction >= min_pass_fraction)
    return stats


def compare_files(path_a, path_b, png=None, figure=None, **options):
    """:func:`compare` two EXR files (:func:`~mitsuba_hintegral.io.exrio.read_exr`); optionally write the heat map
    (``png``) and the four-panel figure A | B | A − B | z (``figure``,
    :func:`mitsuba_hintegral.analysis.figures.write_comparison_figure`).

    Returns ``(stats, metadata_a, metadata_b)``. Raises :class:`~mitsuba_hintegral.errors.ExrError` for unusable
    files and :class:`~mitsuba_hintegral.errors.ParameterError` for mismatched sizes.
    """
    ch_a, meta_a = read_exr(path_a)
    ch_b, meta_b = read_exr(path_b)
    a, var_a = image_arrays(ch_a)
    b, var_b = image_arrays(ch_b)
    stats = compare(a, b, var_a, var_b, **options)
    if png is not None or figure is not None:
        zkeys = ("rel_floor", "abs_floor")
        z = (z_scores(a, b, var_b, var_a, **{k: options[k] for k in zkeys if k in options})
             if var_b is not None else None)
        threshold = options.get("z_threshold", Z_THRESHOLD)
    if png is not None:
        write_heatmap(png, a, b, z=z, z_threshold=threshold, title=f"{path_a}  vs  {path_b}")
    if figure is not None:
        names = [meta.get("integrator") or "" for meta in (meta_a, meta_b)]
        write_comparison_figure(
            figure, a, b, stats, z=z, z_threshold=threshold,
            label_a=f"A: {names[0] or 'analytic'}", label_b=f"B: {names[1] or 'Monte Carlo'}",
            title=f"{path_a}  vs  {path_b}")
    return stats, meta_a, meta_b
