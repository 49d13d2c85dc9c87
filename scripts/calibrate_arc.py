"""Calibrate the Gauss-order rule of the arc-length kernel (``method='arc'``).

For each tolerance level ``tol`` this finds, for every Gauss-Legendre order M, the largest
scaled interval length x = h*sqrt(n+1) for which the M-point rule on [lambda1, lambda1+h]
(general rule) or the positive half of the symmetric 2M-point rule on [0, h] (lambda1 = 0)
integrates S_m(D) = -expm1(m*log1p(-D))/D, D = sigma^2 + k^2 sin^2(lambda), to a relative error
below ``GAUSS_SHARE * tol`` over a grid of n, sigma and lambda1. The cut parameter is
delta = DELTA_SHARE * tol (see docs/design.md §2; the tail beyond the cut is exact up to delta).

Lanes with non-integer n get a second rule (``*_FRACTIONAL``), calibrated on ``NS_FRACTIONAL``
and never less conservative than the integer rule: for non-integer n, (k cos lambda)^(n+1) is not
analytic at lambda = pi/2 (cos lambda = 0), which for small n (n + 1 < 4) slows the Gauss
convergence on intervals reaching towards the horizon; integer n are analytic there.

The reference for each sub-integral is a 64-panel x 24-point composite Gauss rule in float64
(the integrand is analytic with length scale >= 1/sqrt(n+1), so this is exact to ~1e-15).

Writes ``mitsuba_hintegral/kernel/arc_rule.py``. Run: ``python scripts/calibrate_arc.py``.
"""
import os
import numpy as np

LEVELS = [1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8, 1e-8]
DELTA_SHARE = 0.3
GAUSS_SHARE = 0.3
MMAX = 16
NS = [2, 3, 4, 6, 10, 20, 50, 100, 300, 1e3, 3e3, 1e4, 1e5, 1e6]
NS_FRACTIONAL = [1.001, 1.05, 1.2, 1.5, 1.9, 2.5, 3.5, 5.5, 10.5, 50.5, 300.5, 1e4 + 0.5, 1e6 + 0.5]
SIGMAS = [1e-7, 1e-5, 1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.2, 0.4, 0.7, 0.9, 0.99, 0.9999]
FRACS = [1e-3, 0.03, 0.1, 0.25, 0.5, 0.75, 0.9, 0.97]
XS = np.geomspace(1e-3, 12.0, 160)


def S(m, D):
    D = np.minimum(D, 1.0)
    return np.where(D > 1e-300, -np.expm1(m * np.log1p(-D)) / np.maximum(D, 1e-300), m)


def integrand(m, s2, k2, lam):
    return S(m, s2 + k2 * np.sin(lam) ** 2)


def reference(m, s2, k2, a, h, panels=64, order=24):
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, panels + 1)
    t = (edges[:-1, None] + (edges[1:, None] - edges[:-1, None]) * (x[None, :] + 1) / 2).ravel()
    wt = np.tile(w / 2 / panels, panels)
    lam = a[..., None] + h[..., None] * t
    return h * np.sum(wt * integrand(m[..., None], s2[..., None], k2[..., None], lam), axis=-1)


def rule(M, symmetric):
    if symmetric:
        x, w = np.polynomial.legendre.leggauss(2 * M)
        keep = x > 0
        return x[keep], w[keep]
    x, w = np.polynomial.legendre.leggauss(M)
    return (x + 1) / 2, w / 2


def lambda_cut(n, s2, delta):
    ell = np.log(delta) / (n + 1) - 0.5 * np.log1p(-s2)
    return np.where(ell < 0, 2 * np.arcsin(np.sqrt(np.clip(-np.expm1(ell) / 2, 0, 1))), 0.0)


def cases(delta, symmetric, ns):
    n, s, f, x = np.meshgrid(ns, SIGMAS, [0.0] if symmetric else FRACS, XS, indexing="ij")
    n, s, f, x = (v.ravel() for v in (n, s, f, x))
    s2 = s * s
    lc = lambda_cut(n, s2, delta)
    a = f * lc
    h = x / np.sqrt(n + 1)
    hmax = np.minimum(np.pi / 2 - a, np.maximum(lc - a, lc / 4))
    ok = (lc > 0) & (h <= hmax)
    return n[ok], s2[ok], a[ok], h[ok], x[ok]


def calibrate(tol, symmetric, ns=NS):
    delta = DELTA_SHARE * tol
    n, s2, a, h, x = cases(delta, symmetric, ns)
    m, k2 = (n + 1) / 2, 1 - s2
    ref = reference(m, s2, k2, a, h)
    xmax = x.max()
    thresholds = []
    for M in range(1, MMAX + 1):
        t, w = rule(M, symmetric)
        lam = a[:, None] + h[:, None] * t
        q = h * np.sum(w * integrand(m[:, None], s2[:, None], k2[:, None], lam), axis=1)
        err = np.abs(q / ref - 1)
        bad = x[err > GAUSS_SHARE * tol]
        # largest x below which every case passes
        X = (bad.min() if bad.size else np.inf)
        X = XS[XS < X].max() if np.any(XS < X) else 0.0
        thresholds.append(float(X))
        if X >= xmax:
            thresholds[-1] = float("inf")
            break
    return thresholds, float(xmax)


def _merge(a, b):
    """Element-wise minimum of two threshold rows (the more conservative rule), inf-terminated."""
    m = max(len(a), len(b))
    pad = lambda r: list(r) + [float("inf")] * (m - len(r))
    out = [min(u, v) for u, v in zip(pad(a), pad(b))]
    return out[:out.index(float("inf")) + 1]


def main():
    out = {}
    for tol in LEVELS:
        g, gx = calibrate(tol, False)
        s, sx = calibrate(tol, True)
        gf = _merge(g, calibrate(tol, False, NS_FRACTIONAL)[0])
        sf = _merge(s, calibrate(tol, True, NS_FRACTIONAL)[0])
        out[tol] = (g, s, gf, sf)
        print(f"tol={tol:.0e}  general M<= {len(g)} {['%.3g' % v for v in g]}  (x<={gx:.2f})")
        print(f"            symmetric M<= {len(s)} {['%.3g' % v for v in s]}  (x<={sx:.2f})")
        print(f"  fractional general M<= {len(gf)} {['%.3g' % v for v in gf]}")
        print(f"  fractional symmetric M<= {len(sf)} {['%.3g' % v for v in sf]}", flush=True)
    path = os.path.join(os.path.dirname(__file__), "..", "mitsuba_hintegral", "kernel", "arc_rule.py")
    lines = [
        '"""Gauss-order rule of the arc-length kernel. GENERATED by scripts/calibrate_arc.py: do not edit.',
        "",
        "LEVELS[i] is a tolerance; DELTA[i] the cut/trivial threshold; GENERAL[i][M-1] (SYMMETRIC[i][M-1])",
        "the largest x = h*sqrt(n+1) for which the M-point rule (the positive half of the 2M-point rule on",
        "[-h, h]) reaches GAUSS_SHARE*tol. inf marks the last order needed. *_FRACTIONAL: the same for",
        "non-integer n.",
        '"""',
        'inf = float("inf")',
        f"DELTA_SHARE = {DELTA_SHARE!r}",
        f"GAUSS_SHARE = {GAUSS_SHARE!r}",
        f"LEVELS = {LEVELS!r}",
        f"DELTA = {[DELTA_SHARE * t for t in LEVELS]!r}",
        "GENERAL = [",
        *[f"    {out[t][0]!r}," for t in LEVELS],
        "]",
        "SYMMETRIC = [",
        *[f"    {out[t][1]!r}," for t in LEVELS],
        "]",
        "GENERAL_FRACTIONAL = [",
        *[f"    {out[t][2]!r}," for t in LEVELS],
        "]",
        "SYMMETRIC_FRACTIONAL = [",
        *[f"    {out[t][3]!r}," for t in LEVELS],
        "]",
        "",
    ]
    with open(path + ".tmp", "w") as fh:
        fh.write("\n".join(lines).replace("inf,", "inf,").replace("'inf'", "inf"))
    os.replace(path + ".tmp", path)
    print("wrote", os.path.normpath(path))


if __name__ == "__main__":
    main()
