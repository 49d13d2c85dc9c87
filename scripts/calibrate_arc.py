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

The dual form (docs/design.md §2.12). A lane that starts at the foot (lambda1 = 0) and reaches the
cut (lambda2 > lambda_c or the horizon) has L = L_h - phi-span(lambda2, pi/2), with the whole
horizon value

    L_h = C_m sigma int_0^1 (1 - sigma^2 w^2)^(m-1) dw,    C_m = sqrt(pi) Gamma(m + 1/2) / Gamma(m),

whose integrand has the length scale 1/(sigma sqrt(m)) instead of 1/sqrt(m): small sigma sqrt(n+1)
needs one or two nodes. A lane that starts at a small lambda1 (``SPLIT_X1``, at most half of
lambda_c) takes L = L_h - L(0, lambda1) - phi-span(lambda2, pi/2), L(0, lambda1) by the symmetric
rule. ``DUAL_CUT[i]`` (foot lanes) and ``DUAL_SPLIT[i]`` are thresholds on y = sigma sqrt(n+1) for
the symmetric rule on [0, 1], ``SYMMETRIC_SPLIT[i]`` thresholds on x1 = lambda1 sqrt(n+1); the
errors are measured relative to the smallest value a lane of the case can have (lambda2 at the
cut, lambda1 at its bound): GAUSS_SHARE*tol for foot lanes, half of it for each part of a split
lane. ``DUAL_Y_MAX[i]`` (``SPLIT_Y_MAX[i]``) bounds y where both the cancellation
L_h / L <= ``DUAL_AMPLIFICATION`` and the neglected part of the phi-span beyond the cut
<= ``DUAL_DELTA_SHARE`` * delta hold; sigma <= ``DUAL_SIGMA_MAX`` (the integrand's singularity at
w = 1/sigma stays away from [0, 1]). Integer and fractional n are calibrated together (the dual
integrand is analytic on [0, 1] for any m).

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
DUAL_SIGMA_MAX = 0.6
DUAL_AMPLIFICATION = 2.0
DUAL_DELTA_SHARE = 0.5
SPLIT_X1 = 0.5
YS = np.geomspace(1e-4, 6.0, 200)
X1S = np.geomspace(1e-3, SPLIT_X1, 40)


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

    def err(M):
        t, w = rule(M, symmetric)
        lam = a[:, None] + h[:, None] * t
        q = h * np.sum(w * integrand(m[:, None], s2[:, None], k2[:, None], lam), axis=1)
        return np.abs(q / ref - 1)
    return _rows(err, x, XS, GAUSS_SHARE * tol), float(x.max())


def _composite(f, a, b, panels=64, order=24):
    """int_a^b f(x) dx per case (a, b arrays) by a composite Gauss rule in float64."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, panels + 1)
    t = (edges[:-1, None] + (edges[1:, None] - edges[:-1, None]) * (x[None, :] + 1) / 2).ravel()
    wt = np.tile(w / 2 / panels, panels)
    h = b - a
    return h * np.sum(wt * f(a[:, None] + h[:, None] * t), axis=1)


def dual_integrand(m, s2, w):
    """(1 - sigma^2 w^2)^(m-1), the dual form's integrand."""
    return np.exp((m - 1) * np.log1p(-s2 * w * w))


def gamma_ratio_c(m):
    """C_m = sqrt(pi) Gamma(m + 1/2) / Gamma(m) in float64 (log-gamma by math.lgamma)."""
    import math
    return np.array([math.sqrt(math.pi) * math.exp(math.lgamma(v + 0.5) - math.lgamma(v)) for v in m])


def dual_cases(delta, split):
    """Cases (n, y) of the dual form and, per case, the smallest value a lane can have (lambda2 at
    the cut; for split lanes lambda1 at its bound) and the pieces needed to bound the errors."""
    ns = np.array(NS + NS_FRACTIONAL, float)
    n, y = (v.ravel() for v in np.meshgrid(ns, YS, indexing="ij"))
    s = y / np.sqrt(n + 1)
    s2 = s * s
    with np.errstate(invalid="ignore", divide="ignore"):
        lc = lambda_cut(n, np.minimum(s2, 0.999), delta)
    ok = (s <= DUAL_SIGMA_MAX) & (lc > 0)
    n, y, s, s2, lc = (v[ok] for v in (n, y, s, s2, lc))
    m, k2 = (n + 1) / 2, 1 - s2
    Q = _composite(lambda w: dual_integrand(m[:, None], s2[:, None], w), np.zeros_like(s), np.ones_like(s))
    Lh = gamma_ratio_c(m) * s * Q
    span = np.arctan2(s * np.cos(lc), np.sin(lc))          # phi-span from lambda_c to pi/2
    lam1 = np.minimum(SPLIT_X1 / np.sqrt(n + 1), lc / 2) if split else np.zeros_like(s)
    # [0, lambda1] is at most half a length scale 1/sqrt(n+1) long: one 32-point panel is exact
    L01 = s * reference(m, s2, k2, np.zeros_like(s), lam1, panels=1, order=32) if split else 0.0
    Lmin = Lh - L01 - span
    # the part of the phi-span beyond the cut that the form neglects: sigma int (k cos)^(n+1) / D
    # (k cos)^(n+1) <= delta exp(-(n+1) tan(lambda_c) (lambda - lambda_c)) (log cos is concave):
    # beyond 40 such lengths it is below delta e^-40, which the integral can ignore
    end = np.minimum(np.pi / 2, lc + 40 / ((n + 1) * np.tan(lc)))
    neglected = s * _composite(lambda lam: (np.sqrt(k2)[:, None] * np.cos(lam)) ** (n[:, None] + 1)
                               / (s2[:, None] + k2[:, None] * np.sin(lam) ** 2), lc, end, panels=64)
    return dict(n=n, y=y, s=s, s2=s2, m=m, k2=k2, lc=lc, Q=Q, Lh=Lh, Lmin=Lmin,
                bad=(Lh > DUAL_AMPLIFICATION * Lmin) | (neglected > DUAL_DELTA_SHARE * delta * Lmin))


def _rows(err, x, grid, limit):
    """Threshold row: for M = 1, 2, ..., the largest grid value below the smallest x of a case
    whose M-point error err(M) (one per case) exceeds ``limit``; inf where every case passes,
    which ends the row."""
    out = []
    for M in range(1, MMAX + 1):
        bad = x[err(M) > limit]
        X = bad.min() if bad.size else np.inf
        X = grid[grid < X].max() if np.any(grid < X) else 0.0
        out.append(float(X))
        if X >= x.max():
            out[-1] = float("inf")
            break
    return out


def calibrate_dual(tol, split):
    """(thresholds on y, y_max) of the dual form for foot lanes (split=False) or split lanes."""
    delta = DELTA_SHARE * tol
    c = dual_cases(delta, split)
    bad = c["y"][c["bad"]]
    ymax = YS[YS < bad.min()].max() if bad.size else YS.max()
    keep = c["y"] <= ymax
    c = {k: v[keep] for k, v in c.items()}
    C = gamma_ratio_c(c["m"])

    def err(M):
        t, w = rule(M, True)
        q = np.sum(w * dual_integrand(c["m"][:, None], c["s2"][:, None], t), axis=1)
        return C * c["s"] * np.abs(q - c["Q"]) / c["Lmin"]
    share = GAUSS_SHARE * (0.5 if split else 1.0)
    return _rows(err, c["y"], YS, share * tol), float(ymax)


def calibrate_symmetric_split(tol, ymax):
    """Thresholds on x1 = lambda1 sqrt(n+1) for L(0, lambda1) of a split lane, its error relative
    to the lane's smallest value L(lambda1, lambda_c) bounded by GAUSS_SHARE*tol/2."""
    delta = DELTA_SHARE * tol
    c = dual_cases(delta, False)
    keep = c["y"] <= ymax
    c = {k: v[keep] for k, v in c.items()}
    i, x1 = (v.ravel() for v in np.meshgrid(np.arange(c["y"].size), X1S, indexing="ij"))
    c = {k: v[i] for k, v in c.items()}
    lam1 = x1 / np.sqrt(c["n"] + 1)
    ok = lam1 <= c["lc"] / 2
    c, x1, lam1 = {k: v[ok] for k, v in c.items()}, x1[ok], lam1[ok]
    span = np.arctan2(c["s"] * np.cos(c["lc"]), np.sin(c["lc"]))
    ref01 = reference(c["m"], c["s2"], c["k2"], np.zeros_like(lam1), lam1, panels=1, order=32)
    L = c["Lh"] - c["s"] * ref01 - span
    def err(M):
        t, w = rule(M, True)
        lam = lam1[:, None] * t
        q = lam1 * np.sum(w * integrand(c["m"][:, None], c["s2"][:, None], c["k2"][:, None], lam), axis=1)
        return c["s"] * np.abs(q - ref01) / L
    return _rows(err, x1, X1S, GAUSS_SHARE * 0.5 * tol)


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
        dc, dy = calibrate_dual(tol, False)
        ds, sy = calibrate_dual(tol, True)
        ss = calibrate_symmetric_split(tol, sy)
        out[tol] = (g, s, gf, sf, dc, dy, ds, sy, ss)
        print(f"tol={tol:.0e}  general M<= {len(g)} {['%.3g' % v for v in g]}  (x<={gx:.2f})")
        print(f"            symmetric M<= {len(s)} {['%.3g' % v for v in s]}  (x<={sx:.2f})")
        print(f"  fractional general M<= {len(gf)} {['%.3g' % v for v in gf]}")
        print(f"  fractional symmetric M<= {len(sf)} {['%.3g' % v for v in sf]}")
        print(f"  dual (foot, y<={dy:.3g}) {['%.3g' % v for v in dc]}  split (y<={sy:.3g}) "
              f"{['%.3g' % v for v in ds]} + {['%.3g' % v for v in ss]}", flush=True)
    path = os.path.join(os.path.dirname(__file__), "..", "mitsuba_hintegral", "kernel", "arc_rule.py")
    lines = [
        '"""Gauss-order rule of the arc-length kernel. GENERATED by scripts/calibrate_arc.py: do not edit.',
        "",
        "LEVELS[i] is a tolerance; DELTA[i] the cut/trivial threshold; GENERAL[i][M-1] (SYMMETRIC[i][M-1])",
        "the largest x = h*sqrt(n+1) for which the M-point rule (the positive half of the 2M-point rule on",
        "[-h, h]) reaches GAUSS_SHARE*tol. inf marks the last order needed. *_FRACTIONAL: the same for",
        "non-integer n. DUAL_CUT / DUAL_SPLIT: thresholds on y = sigma*sqrt(n+1) of the dual form (symmetric",
        "rule on [0, 1]) for foot lanes / split lanes, valid for y <= DUAL_Y_MAX / SPLIT_Y_MAX and",
        "sigma <= DUAL_SIGMA_MAX; SYMMETRIC_SPLIT: thresholds on x1 = lambda1*sqrt(n+1) <= SPLIT_X1 for",
        "L(0, lambda1) of a split lane (docs/design.md §2.12).",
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
        f"DUAL_SIGMA_MAX = {DUAL_SIGMA_MAX!r}",
        f"SPLIT_X1 = {SPLIT_X1!r}",
        f"DUAL_Y_MAX = {[out[t][5] for t in LEVELS]!r}",
        f"SPLIT_Y_MAX = {[out[t][7] for t in LEVELS]!r}",
        "DUAL_CUT = [",
        *[f"    {out[t][4]!r}," for t in LEVELS],
        "]",
        "DUAL_SPLIT = [",
        *[f"    {out[t][6]!r}," for t in LEVELS],
        "]",
        "SYMMETRIC_SPLIT = [",
        *[f"    {out[t][8]!r}," for t in LEVELS],
        "]",
        "",
    ]
    with open(path + ".tmp", "w") as fh:
        fh.write("\n".join(lines).replace("inf,", "inf,").replace("'inf'", "inf"))
    os.replace(path + ".tmp", path)
    print("wrote", os.path.normpath(path))


if __name__ == "__main__":
    main()
