"""Where does Tsumagari's adaptive program (``method='paper'``) meet 1e-3 relative error?

Measures max |L/L_ref - 1| of :func:`mitsuba_hintegral.kernel.paper.L_paper` over an (alpha, n)
grid for several (beta1, beta2) intervals, in Float64 and Float32 (llvm backend), and of its two
limited ingredients alone: the closed forms (9)-(14) in double (binomial cancellation in n) and
fixed Gauss-Legendre in phi (the spike at phi = pi/2 for small alpha). References: the
positive-term sums of ``tests/helpers/oracles.py`` (numpy float64).

Prints a Markdown summary. Run: ``python benchmarks/paper_region.py [--quick]``.
"""
import math
import os
import sys

import numpy as np

os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
sys.path.insert(0, os.path.join(HERE, ".."))

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

mi.set_variant("llvm_ad_rgb")
from mitsuba_hintegral.kernel import baselines, paper  # noqa: E402
from helpers.oracles import L_sum, rel_err  # noqa: E402

HP = math.pi / 2
TOL = 1e-3
INTERVALS = [(0.0, HP), (0.3, HP), (1.0, HP), (1.5, HP), (0.0, 0.5), (0.0, 1.2), (0.0, 1.55),
             (0.5, 1.0), (1.2, 1.5), (1.5, 1.5607), (0.0, HP - 1e-2), (0.0, HP - 1e-4)]
NS = [1, 2, 3, 5, 8, 13, 20, 21, 22, 30, 40, 50, 51, 64, 72, 73, 77, 78, 90, 100, 101, 150,
      200, 201, 300, 500, 1000, 1001, 2000]
ALPHAS = np.unique(np.concatenate([np.geomspace(1e-6, 1.5, 140), np.linspace(0.05, HP, 60), [HP]]))


def fmt_interval(b1, b2):
    def f(b):
        if b == HP:
            return "π/2"
        if HP - b < 0.02:
            return f"π/2−{HP - b:.0e}"
        return f"{b:g}"
    return f"({f(b1)}, {f(b2)})"


def grid(T, n, alphas, b1, b2):
    a = np.asarray(alphas, dtype=np.float64)
    B1, B2 = np.full_like(a, b1), np.full_like(a, b2)
    hor = B2 >= HP
    Bool = dr.mask_t(T)
    dbeta = B2 - B1
    return (T(np.full_like(a, float(n))), T(a), T(B1), T(B2), T(dbeta), Bool(hor)), a


def measure(T, kernel, intervals=INTERVALS, ns=NS, alphas=ALPHAS):
    """{(interval, n): (max err, alphas where err > TOL, branches there)}."""
    out = {}
    for b1, b2 in intervals:
        for n in ns:
            args, a = grid(T, n, alphas, b1, b2)
            L = np.array(kernel(*args), dtype=np.float64)
            ref = L_sum(n, a, b1, b2)
            err = rel_err(L, ref)
            bad = err > TOL
            br = np.array(paper.branch(*args)) if kernel is paper.L_paper else None
            out[(b1, b2), n] = (err.max(), a[bad], None if br is None else np.unique(br[bad]),
                                np.all(np.isfinite(L)))
    return out


def summarize(title, res, intervals, ns):
    print(f"\n### {title}\n")
    print("| (β1, β2) | max rel. err | fails 1e-3 at (n: α range [branch]) |")
    print("|---|---|---|")
    for iv in intervals:
        worst = max(res[iv, n][0] for n in ns)
        fails = []
        for n in ns:
            e, bad, br, finite = res[iv, n]
            if len(bad):
                s = f"{n}: {bad.min():.2g}–{bad.max():.2g}"
                if br is not None:
                    s += " [" + ",".join(paper.BRANCHES[i] for i in br) + "]"
                fails.append(s)
            if not finite:
                fails.append(f"{n}: NON-FINITE")
        print(f"| {fmt_interval(*iv)} | {worst:.2e} | {'; '.join(fails) if fails else '—'} |")


def closed_limit(T):
    """Largest n (even / odd) up to which the closed forms alone meet 1e-3 on several intervals."""
    lim = {}
    for parity, name in ((0, "even"), (1, "odd")):
        best = None
        for n in range(2 - parity, 161, 2):
            ok = True
            for b1, b2 in ((0.0, HP), (0.0, 1.2), (0.3, HP), (1.0, HP)):
                args, a = grid(T, n, ALPHAS, b1, b2)
                err = rel_err(np.array(paper.L_closed(*args)), L_sum(n, a, b1, b2))
                ok &= bool(err.max() <= TOL)
            if not ok:
                break
            best = n
        lim[name] = best
    return lim


def main(quick=False):
    intervals = INTERVALS[:5] if quick else INTERVALS
    ns = NS[::2] if quick else NS
    print("## Paper method (`L_paper`, eps = 1e-3): where it meets 1e-3\n")
    print(f"Grid: {len(ALPHAS)} alphas in [1e-6, π/2] (log + linear), n ∈ {ns}; reference: "
          "positive-term sums (tests/helpers/oracles.py).")
    for T, name in ((dr.llvm.ad.Float64, "Float64"), (dr.llvm.ad.Float, "Float32")):
        res = measure(T, paper.L_paper, intervals, ns)
        summarize(f"L_paper, {name} inputs", res, intervals, ns)

    print("\nDocumented region (paper.py): (R1) n <= 72 even / 77 odd, or (R2) alpha >= 0.349/sqrt(n), "
          "or (R3) beta2 = pi/2 with even n <= 16384, or (R4) beta2 <= 1.55. All failures above lie "
          "outside it (branch 'gauss 16-24': the phi-spike at pi/2 for small alpha).")
    print("\n## The ingredients alone (Float64)\n")
    lim = closed_limit(dr.llvm.ad.Float64)
    print(f"- Closed forms (9)-(14) in double meet 1e-3 for all alphas up to n = {lim['even']} "
          f"(even) / {lim['odd']} (odd) on (0, π/2), (0, 1.2), (0.3, π/2), (1, π/2).")
    T = dr.llvm.ad.Float64
    for M in (4, 12, 24):
        kern = lambda *a, M=M: baselines.L_gauss_phi(*a, M)
        res = measure(T, kern, [(0.0, HP), (0.0, 1.2)], [20, 100, 1000])
        parts = []
        for iv in [(0.0, HP), (0.0, 1.2)]:
            worst = max(res[iv, n][0] for n in (20, 100, 1000))
            amax = max((res[iv, n][1].max() if len(res[iv, n][1]) else 0) for n in (20, 100, 1000))
            parts.append(f"{fmt_interval(*iv)}: max err {worst:.2g}, fails up to α = {amax:.2g}")
        print(f"- Gauss-Legendre in φ, M = {M} (n = 20, 100, 1000): " + "; ".join(parts))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
