"""Calibration of the R-form's short rules (``small_light.REST_TIERS``, docs/design.md §10.5).

R = sigma int (k cos lambda)^(n+1) / D dlambda over a piece [lambda1, lambda1 + dlambda] of an
edge, D = sigma^2 + k^2 sin^2 lambda. The integrand g decreases in lambda; its log-variation over
the piece, a = log(g(lambda1) / g(lambda1 + dlambda)), decides how many Gauss-Legendre points one
panel needs. In Float64 (numpy; the rule's error, not Float32 rounding), over random pieces of
the R-form's domain ((k cos lambda1)^(n+1) <= 1/2; n = 0 ... 1e4 log-uniform, sigma = 1e-4 ... 1,
lambda1 = 0 in 30 %, piece lengths from 1e-5 of the rest of the quarter arc to all of it), this
prints the largest relative error of a one-panel G-point rule on the pieces with a <= X, for a
grid of G and X, beside the two-panel 16-point rule on [lambda1, lambda_t] (the cut at e^-30)
that every piece took before, all against a 120-point rule cut at e^-45.

Run: ``python benchmarks/rest_calibration.py [--pieces N]`` (numpy only, ~10 s).
"""
import argparse
import math

import numpy as np


def pieces(count, seed):
    rng = np.random.default_rng(seed)
    n1 = 1 + np.exp(rng.uniform(0, math.log(1e4), count))
    sigma = np.exp(rng.uniform(math.log(1e-4), 0, count))
    lam1 = np.where(rng.random(count) < 0.3, 0.0,
                    rng.uniform(0, math.pi / 2, count) * rng.random(count) ** 2)
    k = np.sqrt(1 - sigma ** 2)
    keep = n1 * np.log(np.maximum(k * np.cos(lam1), 1e-300)) <= math.log(0.5)
    n1, sigma, lam1 = n1[keep], sigma[keep], lam1[keep]
    frac = np.where(rng.random(len(n1)) < 0.3, 1.0,
                    np.exp(rng.uniform(math.log(1e-5), 0, len(n1))))
    return n1, sigma, lam1, (math.pi / 2 - lam1) * frac


def integrand(lam, n1, sigma):
    D = np.clip(sigma ** 2 + (1 - sigma ** 2) * np.sin(lam) ** 2, 1e-300, 1 - 1e-16)
    return np.exp(0.5 * n1 * np.log1p(-D)) / D


def rule(panels, G):
    t, w = np.polynomial.legendre.leggauss(G)
    return [(a0 + (a1 - a0) * ti, (a1 - a0) * wi)
            for a0, a1 in panels for ti, wi in zip(0.5 * (t + 1), 0.5 * w)]


def integrate(nodes, n1, sigma, lam1, h):
    return sigma * h * sum(w * integrand(lam1 + h * t, n1, sigma) for t, w in nodes)


def cut(n1, lam1, dlam, Q):
    lam_t = np.arccos(np.minimum(np.cos(lam1) * np.exp(-Q / n1), 1.0))
    return np.maximum(np.minimum(dlam, lam_t - lam1), 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pieces", type=int, default=1500000)
    ap.add_argument("--seed", type=int, default=2)
    args = ap.parse_args()
    n1, sigma, lam1, dlam = pieces(args.pieces, args.seed)
    ref = integrate(rule([(0, .02), (.02, .08), (.08, .2), (.2, .45), (.45, 1)], 24),
                    n1, sigma, lam1, cut(n1, lam1, dlam, 45.0))
    ok = ref > 1e-200
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = np.log(integrand(lam1, n1, sigma) / integrand(lam1 + dlam, n1, sigma))
    a = np.where(np.isfinite(a), a, np.inf)
    rel = lambda v: np.abs(v / np.where(ok, ref, 1) - 1)
    full = rel(integrate(rule(((0, .25), (.25, 1)), 8), n1, sigma, lam1, cut(n1, lam1, dlam, 30.0)))
    print(f"{np.count_nonzero(ok)} pieces; the two-panel 16-point rule up to the cut: "
          f"largest relative error {full[ok].max():.2e}")
    X = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 4.5, 5.0, 6.0)
    print("one panel, G points, on pieces with a <= X: largest relative error (share of pieces)")
    print("G  " + "".join(f"{x:>18}" for x in X))
    for G in (4, 5, 6, 8):
        e = rel(integrate(rule(((0, 1),), G), n1, sigma, lam1, dlam))
        cells = []
        for x in X:
            s = ok & (a <= x)
            cells.append(f"{e[s].max():.1e} ({100 * s.mean():4.1f} %)")
        print(f"{G}  " + "".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    main()
