"""Figures: the comparison figure, the gallery grid and the error-versus-spp plot (matplotlib).

All figures use matplotlib's object API with the Agg canvas (no pyplot, no display needed) and
are written atomically (:func:`mitsuba_hintegral.io.atomic.atomic_output`). matplotlib and Pillow
are optional dependencies: they are imported inside the functions that draw, not with the module.

Display of linear RGB images: divided by a *white point* shared by the images of one figure
(the 99.5th percentile of the reference's brightest channel, so a few highlights do not darken
everything), clipped to [0, 1] and encoded with the sRGB transfer curve. Their colour bar is the
grey ramp of that mapping, labelled in linear radiance.
"""
import math

import numpy as np

from ..errors import UsageError
from ..io.atomic import atomic_output
from .rule import Z_THRESHOLD

__all__ = ["srgb", "white_point", "display", "write_comparison_figure", "write_gallery",
           "write_rmse_plot", "fit_inverse_sqrt", "write_heatmap", "write_side_by_side"]


def srgb(x):
    """The sRGB transfer curve of linear values in [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def white_point(image, percentile=99.5):
    """Linear value shown as white: a high percentile of the brightest channel (> 0)."""
    values = np.max(np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=0.0), axis=-1)
    white = float(np.percentile(values, percentile)) if values.size else 1.0
    if not white > 0:
        white = float(values.max()) if values.size and values.max() > 0 else 1.0
    return white


def display(image, white):
    """An H x W x 3 image in [0, 1] for ``imshow``: ``srgb(image / white)``."""
    return srgb(np.nan_to_num(np.asarray(image, np.float64), nan=0.0) / white)


def _figure(width, height, dpi):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise UsageError("figures need matplotlib, which is not installed: pip install "
                         "'mitsuba-hintegral[plots]' (or matplotlib)") from None

    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")


def _grey_colorbar(fig, ax, white):
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    ramp = srgb(np.linspace(0, 1, 256))
    cmap = ListedColormap(np.stack([ramp, ramp, ramp], axis=-1))
    bar = fig.colorbar(ScalarMappable(Normalize(0, white), cmap), ax=ax, shrink=0.85)
    bar.set_label("linear radiance", fontsize=7)
    bar.ax.tick_params(labelsize=7)


def _summary(stats):
    parts = [f"rel. RMSE {stats.rel_rmse:.3g}",
             f"bias {stats.rel_bias:+.2e}" + (f" ± {stats.rel_bias_se:.1e}"
                                               if stats.rel_bias_se is not None else "")]
    if stats.has_variance:
        parts.append(f"z-test {100 * stats.z_pass_fraction:.2f} % pass "
                     f"({'PASS' if stats.ok else 'FAIL'}), max |z| {stats.z_max_abs:.3g}")
    else:
        parts.append("no variance in B: no z-test")
    return ",  ".join(parts)


def _difference_panel(fig, ax, a, b):
    """The signed difference A − B (mean over R, G, B): diverging map (red: A brighter),
    symmetric limits at the 99.5th percentile of ``|A − B|`` so a few outliers do not wash out
    the rest, colour bar."""
    diff = np.mean(a - b, axis=-1)
    finite = np.abs(diff[np.isfinite(diff)])
    limit = float(np.percentile(finite, 99.5)) if finite.size else 0.0
    if not limit > 0:
        limit = float(finite.max()) if finite.size and finite.max() > 0 else 1e-6
    im = ax.imshow(diff, cmap="RdBu_r", vmin=-limit, vmax=limit, interpolation="nearest")
    ax.set_title("A − B (mean of R, G, B)", fontsize=9)
    bar = fig.colorbar(im, ax=ax, shrink=0.85)
    bar.ax.tick_params(labelsize=7)


def _z_panel(fig, ax, z, z_threshold):
    """Per pixel the z-score of the channel with the largest ``|z|``, clipped to
    ``±(z_threshold + 2)``, titled with the count of pixels over the threshold."""
    clip = z_threshold + 2
    z = np.asarray(z, np.float64)
    worst_idx = np.argmax(np.where(np.isfinite(z), np.abs(z), np.inf), axis=-1)
    worst = np.take_along_axis(z, worst_idx[..., None], axis=-1)[..., 0]
    failed = int(np.count_nonzero(~np.all(np.abs(z) <= z_threshold, axis=-1)))
    im = ax.imshow(np.clip(np.nan_to_num(worst, nan=clip), -clip, clip),
                   cmap="RdBu_r", vmin=-clip, vmax=clip, interpolation="nearest")
    ax.set_title(f"z (worst channel); |z| > {z_threshold:g}: {failed} px", fontsize=9)
    bar = fig.colorbar(im, ax=ax, shrink=0.85)
    bar.ax.tick_params(labelsize=7)


def write_comparison_figure(path, a, b, stats, z=None, label_a="analytic",
                            label_b="Monte Carlo", title=None, z_threshold=4.0, dpi=110):
    """Four panels -- A | B | A − B | z -- each with a colour bar, the summary numbers of
    ``stats`` (:class:`mitsuba_hintegral.analysis.compare.Stats`) in the title.

    A and B share one white point (from B). The difference is the mean over R, G, B with
    symmetric limits at its 99.5th percentile (diverging map, red: A brighter); the z-map shows
    per pixel the z-score of the channel with the largest ``|z|``, clipped to
    ``±(z_threshold + 2)``, with the count of pixels over the threshold (``z`` from
    :func:`mitsuba_hintegral.analysis.compare.z_scores`; ``None`` when B has no variance).
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    h, w = b.shape[:2]
    panel_w = 3.4
    fig = _figure(4 * panel_w, panel_w * h / w + 1.1, dpi)
    axes = fig.subplots(1, 4)
    white = white_point(b)
    for ax, img, name in ((axes[0], a, label_a), (axes[1], b, label_b)):
        ax.imshow(display(img, white), interpolation="nearest")
        ax.set_title(name, fontsize=9)
        _grey_colorbar(fig, ax, white)

    _difference_panel(fig, axes[2], a, b)
    if z is not None:
        _z_panel(fig, axes[3], z, z_threshold)
    else:
        axes[3].text(0.5, 0.5, "no var.* channels in B:\nno z-map", ha="center",
                     va="center", fontsize=9, transform=axes[3].transAxes)
        axes[3].set_title("z", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    head = f"{title}\n" if title else ""
    fig.suptitle(head + _summary(stats), fontsize=9)
    _save(fig, path)


def write_gallery(path, rows, columns, white_from=1, dpi=100, cell=2.4):
    """A grid of images: ``rows`` is ``[(row label, [H x W x 3 image per column], [caption per
    column])]``, ``columns`` the column titles. Each row shares the white point of its image
    number ``white_from``."""
    n_rows, n_cols = len(rows), len(columns)
    fig = _figure(cell * n_cols + 0.6, cell * n_rows + 0.4, dpi)
    axes = np.atleast_2d(fig.subplots(n_rows, n_cols, squeeze=False))
    for r, (label, images, captions) in enumerate(rows):
        white = white_point(images[white_from])
        for c, img in enumerate(images):
            ax = axes[r, c]
            ax.imshow(display(img, white), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(columns[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(label, fontsize=8)
            if captions and captions[c]:
                ax.set_xlabel(captions[c], fontsize=7)
    _save(fig, path)


def fit_inverse_sqrt(spp, error):
    """The constant ``c`` of ``error ≈ c / sqrt(spp)`` (least squares in log space, slope fixed
    at −1/2): ``exp(mean(log error + log(spp)/2))``."""
    spp = np.asarray(spp, np.float64)
    error = np.asarray(error, np.float64)
    ok = (spp > 0) & (error > 0) & np.isfinite(error)
    if not ok.any():
        return math.nan
    return float(np.exp(np.mean(np.log(error[ok]) + 0.5 * np.log(spp[ok]))))


def write_rmse_plot(path, curves, columns=4, dpi=100):
    """Per-scene log–log plots of relative RMSE against spp.

    ``curves``: ``[{'name', 'spp': [...], 'rel_rmse': [...], 'c': fit constant,
    'target': analytic error level or None, 'spp_equal': spp where the fit meets it or None,
    'ratio': equal-error time ratio or None}]``. Each panel shows the measured points, the
    ``c / sqrt(spp)`` line, and, where given, the analytic image's own error level and the spp
    where path tracing reaches it.
    """
    n = len(curves)
    cols = min(columns, n)
    rows = int(math.ceil(n / cols))
    fig = _figure(3.1 * cols, 2.7 * rows, dpi)
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
    for k, curve in enumerate(curves):
        ax = axes[k // cols, k % cols]
        spp = np.asarray(curve["spp"], np.float64)
        err = np.asarray(curve["rel_rmse"], np.float64)
        ax.loglog(spp, err, "o", ms=3.5, color="C0", label="path vs analytic")
        c = curve.get("c")
        hi = max(spp.max(), curve.get("spp_equal") or 0)
        xs = np.geomspace(spp.min(), hi * 1.3, 50)
        if c and math.isfinite(c):
            ax.loglog(xs, c / np.sqrt(xs), "-", lw=1, color="C1", label=r"$c/\sqrt{spp}$")
        target = curve.get("target")
        if target:
            ax.axhline(target, color="C2", lw=0.8, ls="--", label="analytic's own error")
        if curve.get("spp_equal"):
            ax.axvline(curve["spp_equal"], color="C3", lw=0.8, ls=":")
        ratio = curve.get("ratio")
        extra = f"\nequal error: {curve['spp_equal']:.3g} spp, time ×{ratio:.3g}" if ratio else ""
        ax.set_title(curve["name"] + extra, fontsize=8)
        ax.set_xlabel("spp (path)", fontsize=7)
        ax.set_ylabel("relative RMSE", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        if k == 0:
            ax.legend(fontsize=6)
    for k in range(n, rows * cols):
        axes[k // cols, k % cols].set_axis_off()
    _save(fig, path)


def write_heatmap(path, a, b, z=None, z_threshold=Z_THRESHOLD, title=None, dpi=100):
    """A PNG heat map of the signed difference A − B (:func:`_difference_panel`) and, with ``z``
    (:func:`~mitsuba_hintegral.analysis.compare.z_scores`), the z-map beside it
    (:func:`_z_panel`); written atomically."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    panels = 1 if z is None else 2
    h, w = b.shape[:2]
    fig = _figure(4.2 * panels, 3.6 * h / w + 0.8, dpi)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    _difference_panel(fig, axes[0], a, b)
    if z is not None:
        _z_panel(fig, axes[1], z, z_threshold)
    for ax in axes:
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=8)
    _save(fig, path)


def write_side_by_side(path, analytic, traced, gain=8):
    """``analytic | traced | gain·|difference|`` as one PNG with a white gap between the panels
    (the demo's picture), all three shown with :func:`display` and the white point of
    ``traced``; written atomically."""
    from PIL import Image

    analytic, traced = np.asarray(analytic, np.float64), np.asarray(traced, np.float64)
    white = white_point(traced)
    panels = [analytic, traced, gain * np.abs(analytic - traced)]
    gap = np.ones((analytic.shape[0], 4, 3))
    row = np.concatenate([x for p in panels for x in (display(p, white), gap)][:-1], axis=1)
    with atomic_output(path, ".png") as tmp:
        Image.fromarray((row * 255 + 0.5).astype(np.uint8)).save(tmp, format="PNG")
