"""Generate ``tests/data/grad_reference.npz``: mpmath partial derivatives of the H-integral.

For L(n, alpha, beta1, beta2) = (beta2 - beta1) - int_{beta1}^{beta2} f dphi,
f = (cos^2 phi / (tan^2 alpha + cos^2 phi))^((n+1)/2), every row stores (at ``DPS`` digits, rounded
to float64):

* ``dalpha``: the phi-form int f m 2 tan(alpha) sec^2(alpha) / (tan^2 alpha + cos^2 phi) dphi (the
  derivative of eq. 2 under the integral sign) by ``mp.quad``, positive and relative-accurate even
  where it is tiny;
* ``dn``: the phi-form -1/2 int f log(cos^2 phi / (tan^2 alpha + cos^2 phi)) dphi by ``mp.quad``
  with breakpoints around the spike at phi = pi/2 (n enters the kernel as a float, so its
  derivative is defined for every real n >= 1);
* ``dbeta1 = f(beta1) - 1``, ``dbeta2 = 1 - f(beta2)`` (the fundamental theorem of calculus).

Independent cross-checks on a sample (the script fails if they disagree by more than 1e-12
relative, 1e-30 absolute): ``dn`` against ``mp.diff`` in n of the arc-length quadrature (the
lambda-form), ``dalpha`` and ``dbeta1`` against ``mp.diff`` of the exact positive-term finite sum
``L_sum`` of ``scripts/make_kernel_reference.py``.

A second table (``arc_*``) holds partials of L_arc(n, sigma, lambda1, lambda2) = sigma int S_m(D)
dlambda at fixed lambda, by ``mp.diff`` of the tanh-sinh quadrature of the arc-length integrand, for
integer and non-integer n.

Grid (kept small): n in {1, 2, 3, 5, 10, 25, 100, 1000, 10000}; alpha from 1e-4 to pi/2 - 1e-4;
beta pairs: (0, pi/2), intervals ending at the horizon, tiny intervals (1e-6), beta1 near pi/2,
generic. Inputs float32-representable, as in the kernel reference.

Run: ``python scripts/make_grad_reference.py [--procs 2] [--out tests/data/grad_reference.npz]``.
"""
import argparse
import multiprocessing as mp_proc
import os
import sys
import tempfile
import time

import mpmath
import numpy as np
from mpmath import mp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_kernel_reference import L_sum, _setup, f32  # noqa: E402

DPS = 34
HALF_PI = np.pi / 2
NS = [1, 2, 3, 5, 10, 25, 100, 1000, 10000]


def grid():
    al = sorted({f32(a) for a in [1e-4, 1e-3, 1e-2, 0.05, 0.2, 0.5, 0.9, 1.2, 1.5, HALF_PI - 1e-2,
                                  HALF_PI - 1e-4]})
    hp = HALF_PI
    pairs = [(0.0, None), (0.2, None), (1.0, None), (1.56, None), (hp - 1e-4, None),
             (0.5, 0.5 + 1e-6), (0.0, 1e-6), (1.4, 1.4 + 1e-6), (0.0, 0.4), (0.3, 1.2),
             (1.0, 1.5), (hp - 1e-2, hp - 1e-3)]
    rows = []
    for n in NS:
        for a in al:
            for b1, b2 in pairs:
                b1 = f32(b1)
                if b2 is None:
                    rows.append((n, a, b1, HALF_PI, True))
                else:
                    rows.append((n, a, b1, f32(b2), False))
    return rows


def _f(n, a, phi):
    c2 = mp.cos(phi) ** 2
    return (c2 / (mp.tan(a) ** 2 + c2)) ** (mp.mpf(n + 1) / 2)


def _phi_pts(n, a, b1, b2):
    w = mp.tan(a) * mp.sqrt(mp.mpf(n + 1) / 2)
    c = [mp.pi / 2 - w * mp.mpf(2) ** j for j in range(-6, 7)]
    c += [mp.pi / 2 - mp.tan(a) * mp.mpf(2) ** j for j in range(-4, 5)]
    # f decays from beta1 on the scale 1 / (2 m tan(beta1) + sqrt(2 m)) (steep for large n)
    m = mp.mpf(n + 1) / 2
    sc = 1 / (2 * m * mp.tan(b1) + mp.sqrt(2 * m)) if b1 < mp.pi / 2 else 0
    c += [b1 + sc * mp.mpf(2) ** j for j in range(-4, 12)]
    return [b1] + sorted(x for x in c if b1 < x < b2) + [b2]


def dn_phi(n, alpha, beta1, beta2, horizon):
    a, s, k, b1, b2, _, _ = _setup(alpha, beta1, beta2, horizon)
    t2 = mp.tan(a) ** 2

    def g(phi):
        c2 = mp.cos(phi) ** 2
        r = c2 / (t2 + c2)
        return r ** (mp.mpf(n + 1) / 2) * mp.log(r) if r > 0 else mp.mpf(0)

    return -mp.quad(g, _phi_pts(n, a, b1, b2)) / 2


def dalpha_phi(n, alpha, beta1, beta2, horizon):
    a, s, k, b1, b2, _, _ = _setup(alpha, beta1, beta2, horizon)
    m = mp.mpf(n + 1) / 2
    t, t2 = mp.tan(a), mp.tan(a) ** 2
    return mp.quad(lambda p: _f(n, a, p) * m * 2 * t / mp.cos(a) ** 2 / (t2 + mp.cos(p) ** 2),
                   _phi_pts(n, a, b1, b2))


def dalpha_sum(n, alpha, beta1, beta2, horizon):
    return mp.diff(lambda x: L_sum(n, x, beta1, beta2, horizon), mp.mpf(alpha))


def row_values(r):
    n, alpha, beta1, beta2, hz = r
    mp.dps = DPS
    a, s, k, b1, b2, _, _ = _setup(alpha, beta1, beta2, hz)
    f1 = _f(n, a, b1)
    f2 = mp.mpf(0) if hz else _f(n, a, b2)
    return [dn_phi(*r), dalpha_phi(*r), f1 - 1, 1 - f2]


def L_arc_quad(n, sigma, lam1, lam2):
    m = mp.mpf(n + 1) / 2
    k2 = 1 - sigma * sigma

    def S(lam):
        D = 1 - k2 * mp.cos(lam) ** 2
        return -mp.expm1(m * mp.log1p(-D)) / D

    sc = 1 / mp.sqrt(n + 1)
    pts = [lam1] + [sc * mp.mpf(2) ** j for j in range(-3, 8) if lam1 < sc * mp.mpf(2) ** j < lam2]
    return sigma * mp.quad(S, pts + [lam2])


def arc_grid(seed=5):
    rng = np.random.default_rng(seed)
    rows = []
    for n in [1, 1.5, 2, 4.5, 10, 37.25, 100, 1000, 10000]:
        for sg in [1e-4, 1e-2, 0.1, 0.5, 0.9, 0.999]:
            for l1, l2 in [(0.0, HALF_PI), (0.0, 0.3), (0.4, 1.1), (1.2, HALF_PI), (0.7, 0.7 + 1e-6),
                           tuple(np.sort(rng.uniform(0, HALF_PI, 2)))]:
                rows.append((n, f32(sg), f32(l1), HALF_PI if l2 == HALF_PI else f32(l2)))
    return rows


def arc_values(r):
    n, sg, l1, l2 = r
    mp.dps = DPS
    n, sg, l1 = mp.mpf(n), mp.mpf(sg), mp.mpf(l1)
    l2 = +mp.pi / 2 if l2 == HALF_PI else mp.mpf(l2)
    d_n = mp.diff(lambda x: L_arc_quad(x, sg, l1, l2), n)
    d_s = mp.diff(lambda x: L_arc_quad(n, x, l1, l2), sg) if sg < 1 else None
    d_1 = mp.diff(lambda x: L_arc_quad(n, sg, x, l2), l1)
    k2 = 1 - sg * sg
    S2 = -mp.expm1((n + 1) / 2 * mp.log1p(-(1 - k2 * mp.cos(l2) ** 2))) / (1 - k2 * mp.cos(l2) ** 2)
    return [d_n, d_s, d_1, sg * S2]


def _work(chunk):
    fn, rows = chunk
    mp.dps = DPS
    out = [(row_values if fn == "L" else arc_values if fn == "arc" else _check)(r) for r in rows]
    return [[float(v) for v in o] for o in out]


def _check(r):
    """Independent forms of dn, dalpha, dbeta1 on one row (as floats, for comparison)."""
    n, alpha, beta1, beta2, hz = r
    mp.dps = DPS
    lam_form = mp.diff(lambda x: _L_lambda(x, alpha, beta1, beta2, hz), mp.mpf(n))
    db1 = mp.diff(lambda x: L_sum(n, alpha, x, beta2, hz), mp.mpf(beta1)) if beta1 > 0 else None
    return [lam_form, dalpha_sum(*r), db1 if db1 is not None else mp.nan]


def _L_lambda(n, alpha, beta1, beta2, hz):
    a, s, k, b1, b2, lam1, lam2 = _setup(alpha, beta1, beta2, hz)
    return L_arc_quad(n, s, lam1, lam2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--checks", type=int, default=60)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "tests", "data",
                                                  "grad_reference.npz"))
    args = ap.parse_args()
    t0 = time.time()
    rows, arows = grid(), arc_grid()
    nch = 8 * args.procs
    order = np.argsort([-r[0] for r in rows], kind="stable")
    chunks = [order[j::nch] for j in range(nch)]
    with mp_proc.Pool(args.procs) as pool:
        res = pool.map(_work, [("L", [rows[i] for i in c]) for c in chunks])
        G = np.empty((len(rows), 4))
        for c, r in zip(chunks, res):
            G[c] = r
        print(f"L partials: {len(rows)} rows, {time.time() - t0:.1f} s", flush=True)
        achunks = [list(range(j, len(arows), nch)) for j in range(nch)]
        res = pool.map(_work, [("arc", [arows[i] for i in c]) for c in achunks])
        A = np.empty((len(arows), 4))
        for c, r in zip(achunks, res):
            A[c] = [[np.nan if v is None else v for v in x] for x in r]
        print(f"L_arc partials: {len(arows)} rows, {time.time() - t0:.1f} s", flush=True)
        rng = np.random.default_rng(11)
        idx = rng.choice([i for i, r in enumerate(rows) if r[0] <= 1000], args.checks, replace=False)
        parts = [idx[j::nch] for j in range(nch)]
        res = pool.map(_work, [("check", [rows[i] for i in p]) for p in parts])
    worst = np.zeros(3)
    for p, vals in zip(parts, res):
        for i, v in zip(p, vals):
            ref = [G[i, 0], G[i, 1], G[i, 2]]
            for j in range(3):
                if np.isfinite(v[j]):
                    # mp.diff of an O(1) function: absolute accuracy ~1e-30
                    worst[j] = max(worst[j], abs(v[j] - ref[j]) / (abs(ref[j]) + 1e-18))
    print(f"cross-checks ({args.checks} rows): dn {worst[0]:.1e}, dalpha {worst[1]:.1e}, "
          f"dbeta1 {worst[2]:.1e}; total {time.time() - t0:.1f} s")
    if not np.all(worst < 1e-12):
        sys.exit(f"cross-check FAILED: {worst}")
    assert np.all(np.isfinite(G)) and np.all(G[:, 0] >= 0) and np.all(G[:, 1] >= 0)

    R = np.array(rows, dtype=object)
    AR = np.array(arows, dtype=np.float64)
    out = os.path.abspath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=os.path.dirname(out))
    os.close(fd)
    np.savez_compressed(tmp, n=R[:, 0].astype(np.float64), alpha=R[:, 1].astype(np.float64),
                        beta1=R[:, 2].astype(np.float64), beta2=R[:, 3].astype(np.float64),
                        horizon=R[:, 4].astype(bool), dn=G[:, 0], dalpha=G[:, 1], dbeta1=G[:, 2],
                        dbeta2=G[:, 3], arc_n=AR[:, 0], arc_sigma=AR[:, 1], arc_lambda1=AR[:, 2],
                        arc_lambda2=AR[:, 3], arc_dn=A[:, 0], arc_dsigma=A[:, 1],
                        arc_dlambda1=A[:, 2], arc_dlambda2=A[:, 3], dps=np.int64(DPS),
                        mpmath_version=np.str_(mpmath.__version__))
    os.replace(tmp, out)
    print(f"wrote {os.path.normpath(args.out)}: {len(rows)} + {len(arows)} rows, "
          f"{os.path.getsize(out) / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
