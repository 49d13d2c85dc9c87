"""Generate ``tests/data/kernel_reference.npz``: mpmath reference values of the H-integral.

    L(n, alpha, beta1, beta2) = (beta2 - beta1) - int_{beta1}^{beta2} f(n, alpha; phi) dphi,
    f = (cos^2 phi / (tan^2 alpha + cos^2 phi))^((n+1)/2).

Primary formula (exact, positive terms, evaluated with mpmath at ``DPS`` digits)
------------------------------------------------------------------------------
With sigma = sin(alpha), k = cos(alpha), tan(lambda) = sigma tan(phi) (docs/design.md §1),

    L = sigma int_{lambda1}^{lambda2} (1 - y^(n+1)) / (1 - y^2) dlambda,   y = k cos(lambda).

For integer n the integrand is a finite geometric sum:

* n odd (m = (n+1)/2 an integer): (1 - y^(2m)) / (1 - y^2) = sum_{j<m} y^(2j), so
  L = sigma sum_{j<m} k^(2j) I_{2j};
* n even: (1 - y^(n+1)) / (1 - y^2) = 1/(1+y) + sum_{j<n/2} y^(2j+1), and
  sigma int dlambda / (1 + k cos lambda) = 2 atan(tan(alpha/2) tan(lambda/2)), so
  L = 2 [atan(t tan(lambda/2))]_{lambda1}^{lambda2} + sigma sum_{j<n/2} k^(2j+1) I_{2j+1},
  t = tan(alpha/2);

where I_p = int_{lambda1}^{lambda2} cos^p(lambda) dlambda > 0 follows the standard recurrence
I_p = [cos^(p-1) sin]/p + (p-1)/p I_{p-2}, I_0 = lambda2 - lambda1, I_1 = [sin]. Every term is
positive, so the sum has no cancellation; the recurrence damps errors (factor (p-1)/p < 1).
The sum stops early once the remaining terms (each smaller than the last) cannot reach
10^-(DPS-5) of the total.

Independent cross-checks (run on a sample after generation; the script fails if they disagree)
-----------------------------------------------------------------------------------------------
* the arc-length integral sigma int S_m(D) dlambda, S_m(D) = -expm1(m log1p(-D))/D, by
  ``mp.quad`` (tanh-sinh) with breakpoints at multiples of 1/sqrt(n+1);
* the paper's phi-form by ``mp.quad`` with breakpoints around the spike at phi = pi/2 (width
  ~ tan(alpha) sqrt(m));
* for (beta1, beta2) = (0, pi/2): (pi/2) I_{sin^2 alpha}(1/2, (n+1)/2) (``mp.betainc``), on
  every such row.

Grid
----
n in {1..200, 500, 1000, 5000, 10000}; alpha log-spaced over [1e-4, 1] and pi/2 - logspace
(near pi/2, up to the largest float32 below pi/2); (beta1, beta2) pairs: (0, pi/2), tiny
intervals (width 1e-6) at several places, intervals ending at the horizon, beta1 near pi/2,
beta2 just below pi/2, generic pairs. Each (alpha, beta) combination gets a fixed set of n
(1..10, a few up to 200, 500, 1000, 5000, 10000) plus 8 more from 1..200 drawn so that every n in
1..200 appears in the file.

All inputs are float32-representable (stored as float64) so the same file serves the Float32 and
Float64 tests. ``horizon`` marks rows whose beta2 is exactly pi/2 (stored as float64(pi/2); the
reference is computed at exact pi/2; a float32 test passes float32(pi/2), which the kernel reads
as the horizon).

Run: ``python scripts/make_kernel_reference.py [--procs 2] [--out tests/data/kernel_reference.npz]``.
"""
import argparse
import multiprocessing as mp_proc
import os
import sys
import time

import mpmath
import numpy as np
from mpmath import mp

DPS = 40
HALF_PI = np.pi / 2
F32_BELOW_HALF_PI = float(np.nextafter(np.float32(HALF_PI), np.float32(0)))  # largest f32 < pi/2
H = None  # marks beta2 = pi/2 exactly (the horizon)

N_LARGE = [500, 1000, 5000, 10000]
N_FIXED = list(range(1, 11)) + [16, 25, 50, 100, 150, 200]
N_EXTRA = 8  # per combination, drawn from 1..200 so that all appear


def f32(x):
    return float(np.float32(x))


def alphas():
    lo = np.geomspace(1e-4, 1.0, 30)
    hi = HALF_PI - np.geomspace(1e-4, 0.4, 12)
    a = sorted({f32(v) for v in np.concatenate([lo, hi])} | {F32_BELOW_HALF_PI})
    assert all(0 < v < HALF_PI for v in a)
    return a


def beta_pairs(rng):
    hp = HALF_PI
    p = [(0.0, H)]
    # tiny intervals (width 1e-6)
    for b in [0.0, 1e-4, 1e-2, 0.1, 0.5, 1.0, 1.4, 1.55, hp - 1e-4, hp - 1e-5]:
        p.append((b, b + 1e-6))
    p.append((hp - 1e-6, H))
    # intervals ending at the horizon
    for b in [1e-6, 1e-3, 0.05, 0.2, 0.5, 0.9, 1.2, 1.45, 1.56, hp - 1e-3, hp - 1e-4, hp - 1e-5]:
        p.append((b, H))
    # beta1 near pi/2; beta2 just below pi/2
    p += [(hp - 1e-2, hp - 1e-3), (hp - 1e-3, hp - 1e-4), (hp - 1e-4, hp - 1e-5),
          (hp - 1e-2, F32_BELOW_HALF_PI), (1.0, F32_BELOW_HALF_PI), (0.0, F32_BELOW_HALF_PI)]
    # generic
    p += [(0.0, b) for b in [1e-3, 0.1, 0.4, 0.8, 1.2, 1.5]]
    for _ in range(8):
        b1, b2 = np.sort(rng.uniform(0, hp, 2))
        p.append((b1, b2))
    out = []
    for b1, b2 in p:
        b1 = f32(b1)
        if b2 is H:
            out.append((b1, HALF_PI, True))
        else:
            b2 = f32(b2)
            assert 0 <= b1 < b2 < HALF_PI, (b1, b2)
            out.append((b1, b2, False))
    return out


def build_grid(seed=20240611):
    rng = np.random.default_rng(seed)
    A, P = alphas(), beta_pairs(rng)
    perm = rng.permutation(200) + 1
    rows, c = [], 0
    for a in A:
        for b1, b2, hz in P:
            extra = [int(perm[(c * N_EXTRA + i) % 200]) for i in range(N_EXTRA)]
            c += 1
            for n in sorted(set(N_FIXED + N_LARGE + extra)):
                rows.append((n, a, b1, b2, hz))
    n = np.array([r[0] for r in rows], dtype=np.int64)
    cols = [np.array([r[i] for r in rows], dtype=np.float64) for i in (1, 2, 3)]
    hz = np.array([r[4] for r in rows], dtype=bool)
    assert set(range(1, 201)) <= set(n.tolist())
    return n, cols[0], cols[1], cols[2], hz


# ---------------------------------------------------------------------------------------------
# mpmath formulas
# ---------------------------------------------------------------------------------------------

def _setup(alpha, beta1, beta2, horizon):
    a = mp.mpf(alpha)
    s, k = mp.sin(a), mp.cos(a)
    b1 = mp.mpf(beta1)
    lam1 = mp.atan2(s * mp.sin(b1), mp.cos(b1))
    if horizon:
        lam2, b2 = +mp.pi / 2, +mp.pi / 2
    else:
        b2 = mp.mpf(beta2)
        lam2 = mp.atan2(s * mp.sin(b2), mp.cos(b2))
    return a, s, k, b1, b2, lam1, lam2


def L_sum(n, alpha, beta1, beta2, horizon):
    """The exact positive-term finite sum (module docstring)."""
    n = int(n)
    a, s, k, b1, b2, lam1, lam2 = _setup(alpha, beta1, beta2, horizon)
    s1, c1 = mp.sin(lam1), mp.cos(lam1)
    if horizon:
        s2, c2 = mp.mpf(1), mp.mpf(0)
    else:
        s2, c2 = mp.sin(lam2), mp.cos(lam2)
    eps = mp.mpf(10) ** (-(DPS - 5))
    if n % 2:  # even powers p = 0, 2, ..., n-1
        I = lam2 - lam1
        total = I
        kp = mp.mpf(1)
        p_last = n - 1
        p = 0
        # boundary terms cos^(p-1) sin at both ends, for p = 2: cos^1 sin
        g1, g2 = c1 * s1, c2 * s2
        while p < p_last:
            p += 2
            I = (g2 - g1) / p + I * (p - 1) / p
            g1 *= c1 * c1
            g2 *= c2 * c2
            kp *= k * k
            term = kp * I
            total += term
            if term * (p_last - p) < eps * total:
                break
        return s * total
    # n even: odd powers p = 1, 3, ..., n-1
    t = mp.tan(a / 2)
    head = 2 * (mp.atan(t * (1 if horizon else mp.tan(lam2 / 2))) - mp.atan(t * mp.tan(lam1 / 2)))
    I = s2 - s1
    kp = k
    total = kp * I
    p, p_last = 1, n - 1
    g1, g2 = c1 * c1 * s1, c2 * c2 * s2  # cos^(p-1) sin for p = 3
    while p < p_last:
        p += 2
        I = (g2 - g1) / p + I * (p - 1) / p
        g1 *= c1 * c1
        g2 *= c2 * c2
        kp *= k * k
        term = kp * I
        total += term
        if term * (p_last - p) < eps * total:
            break
    return head + s * total


def L_arc_quad(n, alpha, beta1, beta2, horizon):
    """sigma int S_m(D) dlambda by tanh-sinh with breakpoints at multiples of 1/sqrt(n+1)."""
    a, s, k, b1, b2, lam1, lam2 = _setup(alpha, beta1, beta2, horizon)
    m = mp.mpf(n + 1) / 2

    def S(lam):
        y = k * mp.cos(lam)
        D = 1 - y * y
        return -mp.expm1(m * mp.log1p(-D)) / D

    sc = 1 / mp.sqrt(n + 1)
    pts = [lam1] + [sc * mp.mpf(2) ** j for j in range(-3, 8) if lam1 < sc * mp.mpf(2) ** j < lam2] + [lam2]
    return s * mp.quad(S, pts)


def L_phi_quad(n, alpha, beta1, beta2, horizon):
    """The paper's phi-form, (b2 - b1) - int f dphi, with breakpoints around the spike at pi/2."""
    a, s, k, b1, b2, lam1, lam2 = _setup(alpha, beta1, beta2, horizon)
    m = mp.mpf(n + 1) / 2
    t2 = mp.tan(a) ** 2

    def f(phi):
        c2 = mp.cos(phi) ** 2
        return (c2 / (t2 + c2)) ** m

    w = mp.tan(a) * mp.sqrt(m)
    cands = [mp.pi / 2 - w * mp.mpf(2) ** j for j in range(-6, 7)]
    cands += [mp.pi / 2 - mp.tan(a) * mp.mpf(2) ** j for j in range(-4, 5)]
    pts = [b1] + sorted(c for c in cands if b1 < c < b2) + [b2]
    return (b2 - b1) - mp.quad(f, pts)


def L_betainc(n, alpha):
    """(0, pi/2): (pi/2) I_{sin^2 alpha}(1/2, (n+1)/2)."""
    s = mp.sin(mp.mpf(alpha))
    return mp.pi / 2 * mp.betainc(mp.mpf(1) / 2, mp.mpf(n + 1) / 2, 0, s * s, regularized=True)


def _work(args):
    fn, chunk = args
    mp.dps = DPS if fn == "sum" else 30
    f = {"sum": L_sum, "arc": L_arc_quad, "phi": L_phi_quad}[fn]
    return [float(f(*r)) if fn == "sum" else f(*r) for r in chunk]


def _work_beta(chunk):
    mp.dps = 30
    return [L_betainc(n, a) for n, a in chunk]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "tests", "data",
                                                  "kernel_reference.npz"))
    ap.add_argument("--checks", type=int, default=240, help="rows cross-checked by each quadrature")
    args = ap.parse_args()

    t0 = time.time()
    mp.dps = 30  # results from the workers are unpickled at this precision
    n, alpha, beta1, beta2, horizon = build_grid()
    N = len(n)
    rows = [(int(n[i]), alpha[i], beta1[i], beta2[i], bool(horizon[i])) for i in range(N)]
    print(f"{N} rows: {len(np.unique(alpha))} alphas, "
          f"{len(np.unique(np.stack([beta1, beta2, horizon]), axis=1).T)} beta pairs, "
          f"{len(np.unique(n))} distinct n", flush=True)

    # Large n dominate the cost: interleave so the chunks are balanced.
    order = np.argsort(-n, kind="stable")
    nchunks = 8 * args.procs
    chunks = [order[j::nchunks] for j in range(nchunks)]
    with mp_proc.Pool(args.procs) as pool:
        res = pool.map(_work, [("sum", [rows[i] for i in c]) for c in chunks])
        L = np.empty(N)
        for c, r in zip(chunks, res):
            L[c] = r
        t1 = time.time()
        print(f"primary (finite sums, {DPS} digits): {t1 - t0:.1f} s", flush=True)

        # --- cross-checks ---------------------------------------------------------------------
        rng = np.random.default_rng(7)
        worst = {}
        for name in ("arc", "phi"):
            idx = rng.choice(N, size=min(args.checks, N), replace=False)
            if name == "phi":  # mp.quad in phi is slow for huge n*tan^2: keep it to n <= 1000
                idx = rng.choice(np.flatnonzero(n <= 1000), size=min(args.checks, N), replace=False)
            parts = [idx[j::nchunks] for j in range(nchunks)]
            out = pool.map(_work, [(name, [rows[i] for i in p]) for p in parts])
            err = []
            for p, vals in zip(parts, out):
                for i, v in zip(p, vals):
                    mp.dps = 30
                    err.append(float(abs(mp.mpf(L[i]) / v - 1)))
            worst[name] = max(err)
        zb = np.flatnonzero((beta1 == 0) & horizon)
        parts = [zb[j::nchunks] for j in range(nchunks)]
        out = pool.map(_work_beta, [[(int(n[i]), alpha[i]) for i in p] for p in parts])
        err = []
        for p, vals in zip(parts, out):
            for i, v in zip(p, vals):
                err.append(float(abs(mp.mpf(L[i]) / v - 1)))
        worst["betainc (0, pi/2), all rows"] = max(err)
    n1 = n == 1  # n = 1 is sigma * (lambda2 - lambda1): a check of the lambda set-up
    mp.dps = 30
    e1 = max(float(abs(mp.mpf(L[i]) / (mp.sin(mp.mpf(alpha[i])) * (_setup(alpha[i], beta1[i], beta2[i],
             horizon[i])[6] - _setup(alpha[i], beta1[i], beta2[i], horizon[i])[5])) - 1))
             for i in np.flatnonzero(n1))
    worst["n=1 closed form"] = e1
    t2 = time.time()
    for k_, v in worst.items():
        print(f"cross-check {k_}: max rel. diff {v:.2e}")
    print(f"cross-checks: {t2 - t1:.1f} s")
    # float64 storage limits agreement to ~1.1e-16
    bad = {k_: v for k_, v in worst.items() if not v < 1e-14}
    if bad:
        sys.exit(f"cross-check FAILED: {bad}")
    assert np.all(np.isfinite(L)) and np.all(L > 0) and np.all(L <= beta2 - beta1 + 1e-15)

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    np.savez_compressed(args.out, n=n, alpha=alpha, beta1=beta1, beta2=beta2, horizon=horizon, L=L,
                        dps=np.int64(DPS), mpmath_version=np.str_(mpmath.__version__))
    print(f"wrote {os.path.normpath(args.out)}: {N} rows, {os.path.getsize(args.out) / 1e6:.2f} MB, "
          f"total {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
