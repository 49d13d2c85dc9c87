"""Step-by-step speed variants of the arc kernel against a bare 8-node arc-length Gauss rule.

    python benchmarks/kernel_variants.py [--lanes N] [--reps R]

Every variant computes L from the arc-length inputs of ``L_arc`` (n, sigma, lambda1, lambda2) on
mix (b) ``render`` of ``kernel_bench.py`` (Float32). The rows are timed interleaved in one run
(``_util.time_group``: warm-up, then R rounds round-robin); the table reports the median and min
kernel time, the ratio to the bare rule timed in the same run, the max relative error against
the Float64 tol-1e-8 reference on the same lanes, and the load average before and after.

Variants (cumulative; each is ``_variant`` with one more option switched on):

* ``shipped L_arc``: ``kernel.arc.arc_core`` as it is in the package (through ``L_arc``).
* ``shipped with every node in the loop``: the same with ``kernel.arc.STRAIGHT = False`` while it
  is traced (no straight-line first nodes: the kernel before them, docs/design.md §2.10, fifth
  pass; the same values bit for bit).
* ``… and with the 2-vector packet gather``: also ``kernel.gauss.WORD_GATHER = False`` (node and
  weight read by Dr.Jit's packet gather of an Array2f, as before the 64-bit gather;
  the same values bit for bit).
* ``… and without the dual form``: also ``kernel.arc.DUAL_FORM = False`` (the kernel before the
  dual form, docs/design.md §2.12; its values bit for bit).
* ``bare G8``: ``kernel_bench.bare_g8``: 8-point Gauss-Legendre on [lambda1, lambda2] of
  sigma S_m(D), nodes as literals, no trivial test, no cut, no tail (not accurate), with the
  integrand as the yardstick was first timed (``arc.S``, ``dr.sin``).
* ``bare G8, fast integrand``: the same with the Float32 polynomial integrand of the shipped node
  loop (``arc.S_fast``, ``_jit.sin_arc``): the stricter yardstick.
* ``v0``: the kernel body before issue 10, copied here (the reference point of the steps).
* ``+onelog``: trivial test as lambda1 >= lambda_c (one log, of k, instead of two).
* ``+cc``: cos/sin of lambda_c from ell (expm1 already computed), no sincos(lambda_c).
* ``+order``: Gauss order from per-lane selected thresholds (one compare per threshold).
* ``+onetail``: one exact phi-span serves the tail (from lambda_c) and the trivial lanes' value
  (from lambda1); no separate phi_span for dphi (clip to [0, pi/2] when dphi is not given).
* ``+packed``: node and weight interleaved, one 2-vector gather per node (the kernel of the
  previous round).
* ``+fastS``: S_m(D) by ``_jit.log1p_fast`` (no division) and ``_jit.expm1_fast`` (one
  polynomial, no exp), also for the cut point's expm1.
* ``+sinpoly``: sin(lambda) at the nodes by one odd polynomial on [0, pi/2] (``_jit.sin_arc``).
* ``+atanq``: the exact span's atan2 by one polynomial for the first quadrant (``_jit.atan2_q1``)
  instead of Dr.Jit's atan2 and its Newton step (a sincos and a division) (= ``shipped``).
* ``not shipped: span from sincos(lambda_s), sincos(d)``: the span with cos/sin of lambda2 expanded
  in lambda_s and d = lambda2 - lambda_s (all terms positive; no sincos(lambda2), no sin(d)
  separately): measured no faster in two runs, not shipped.
* ``rejected: ...`` / ``not shipped: ...``: tried; slower, or within the noise (kept as rows).
* ``L shipped`` / ``not shipped: L with sin/cos(lambda) from beta``: the beta entry point, with
  sincos(lambda) inside arc_core against sin/cos of lambda as (sigma sin beta, cos beta) / r.
* ``L with Dr.Jit's sincos of alpha, beta``: ``L`` with ``kernel.api.POLY_ARGS = False`` while it
  is traced (Dr.Jit's sincos of alpha, beta1, beta2 instead of the Float32 polynomial; the kernel
  before that step, docs/design.md §2.10, "The first node before the loop").
* ``probe nogauss`` / ``probe notail``: the shipped steps without the node loop / without the tail
  (wrong values; they show where the time goes).

``--threads 1`` times with one Dr.Jit thread (less sensitive to a loaded 2-core machine).
"""
import argparse
import math
import os
import statistics
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402
import kernel_bench as kb  # noqa: E402
from kernel_bench import arc_inputs, bare_g8  # noqa: E402,F401


OPTIONS = ("onelog", "cc", "order", "onetail", "packed", "fastS", "sinpoly", "atanq")
PROBES = ("nogauss", "notail")


def _variant(dr, T, n1, sigma, k, lam1, dlam, horizon, tol, opts):
    """The arc kernel body with the options ``opts`` (a set of OPTIONS) switched on."""
    from mitsuba_hintegral.kernel import arc_rule, gauss
    from mitsuba_hintegral.kernel.arc import _order, _thresholds, atan2, level, phi_span
    from mitsuba_hintegral.kernel._jit import expm1, expm1_fast, opaque, sin_arc
    from mitsuba_hintegral.kernel.arc import S, S_fast
    if "fastS" in opts:
        S, expm1 = S_fast, expm1_fast
    sin = sin_arc if "sinpoly" in opts else dr.sin
    UInt = dr.uint32_array_t(T)
    lvl = level(tol)
    log_delta = opaque(T, math.log(arc_rule.DELTA[lvl]))
    Xg = _thresholds(T, arc_rule.GENERAL, lvl)
    Xs = _thresholds(T, arc_rule.SYMMETRIC, lvl)
    Xgf = _thresholds(T, arc_rule.GENERAL_FRACTIONAL, lvl)
    Xsf = _thresholds(T, arc_rule.SYMMETRIC_FRACTIONAL, lvl)
    from mitsuba_hintegral.kernel._jit import atan2_q1
    if "atanq" in opts:
        atan2 = atan2_q1
    m = n1 * 0.5
    lam2 = lam1 + dlam
    if "span2" not in opts:
        s1, c1 = dr.sincos(lam1)
        s2, c2 = dr.sincos(lam2)
        c2 = dr.select(horizon, 0, c2)
        s2 = dr.select(horizon, 1, s2)
        c1 = dr.maximum(c1, 0)
    if "onetail" not in opts:
        dphi = phi_span(sigma, c1, s1, c2, s2, dr.sin(dlam))
    exact1 = n1 == 2
    logk = dr.log(k)
    ell = log_delta / n1 - logk
    em = expm1(dr.minimum(ell, 0))
    lamc = dr.select(ell < 0, 2 * dr.asin(dr.sqrt(dr.maximum(-em * 0.5, 0))), 0)
    if "onelog" in opts:
        trivial = (lam1 >= lamc) & ~exact1
    else:
        trivial = (n1 * (logk + dr.log(c1)) <= log_delta) & ~exact1
    cut = (lam2 > lamc) & (dlam > lamc * 0.25) & ~trivial
    h = dr.select(cut, dr.maximum(lamc - lam1, 0), dlam)
    symmetric = lam1 == 0
    if "xsq" in opts:
        x = h * h * n1
        sq = lambda X: [v * v for v in X]
        Xs, Xsf, Xg, Xgf = (_sq_thresholds(T, r, lvl) for r in (arc_rule.SYMMETRIC, arc_rule.SYMMETRIC_FRACTIONAL, arc_rule.GENERAL, arc_rule.GENERAL_FRACTIONAL))
    else:
        x = h * dr.sqrt(n1)
    integer_n = dr.floor(n1) == n1
    if "order" in opts:
        M = UInt(1)
        for a, b, c, d in zip(Xs, Xsf, Xg, Xgf):
            X = dr.select(symmetric, dr.select(integer_n, a, b), dr.select(integer_n, c, d))
            M += dr.select(x > X, UInt(1), UInt(0))
    else:
        M = dr.select(symmetric, dr.select(integer_n, _order(x, Xs), _order(x, Xsf)),
                      dr.select(integer_n, _order(x, Xg), _order(x, Xgf)))
    active = ~trivial & ~exact1 & (sigma > 0) & (h > 0)
    M = dr.select(active, M, 0)
    if "nogauss" in opts:
        M = UInt(0)
    base = gauss.offset(M, symmetric)
    nodes, weights = gauss.tables(T)
    sig2, k2 = sigma * sigma, k * k
    if "pair" in opts:
        acc = _loop_variant(dr, T, M, symmetric, m, sig2, k2, lam1, h, True, True)
    elif "packed" in opts:
        acc = _packed_loop(dr, T, M, base, m, sig2, k2, lam1, h, S, sin)
    else:
        acc = None

    def body(i, acc):
        t = dr.gather(T, nodes, base + i)
        w = dr.gather(T, weights, base + i)
        sl = dr.sin(lam1 + h * t)
        return i + 1, dr.fma(w, S(m, dr.fma(k2, sl * sl, sig2)), acc)

    if acc is None:
        _, acc = dr.while_loop(state=(UInt(0), T(0)), cond=lambda i, acc: i < M, body=body,
                               labels=("i", "acc"), label="variant_gauss")
    if "cc" in opts:
        cc = 1 + em
        sc = dr.sqrt(dr.maximum(-em * (2 + em), 0))
        cc = dr.select(ell < 0, cc, 1)
        sc = dr.select(ell < 0, sc, 0)
    else:
        sc, cc = dr.sincos(lamc)
    if "span2" in opts:
        # the span from lambda_s and d = lambda2 - lambda_s: cos/sin of lambda2 expanded, all
        # terms >= 0: x = cos d (sigma^2 cos^2 ls + sin^2 ls) + k^2 cos ls sin ls sin d
        ls = dr.select(trivial, lam1, lamc)
        ss, cs = dr.sincos(ls)
        cs = dr.maximum(cs, 0)
        sd, cd = dr.sincos(dr.maximum(dr.select(trivial, dlam, dlam - (lamc - lam1)), 0))
        cd = dr.maximum(cd, 0)
        tl = atan2(sigma * sd, dr.fma(cd, dr.fma(sigma * sigma, cs * cs, ss * ss), k * k * cs * ss * sd))
        dphi = dr.select(trivial, tl, math.pi / 2)
        tail = dr.select(cut, tl, 0)
    elif "onetail" in opts:
        # one exact phi-span from lambda_s = lambda_c (cut) or lambda1 (trivial) to lambda2
        cs = dr.select(trivial, c1, cc)
        ss = dr.select(trivial, s1, sc)
        y = sigma * dr.sin(dr.select(trivial, dlam, dlam - (lamc - lam1)))
        xx = sigma * sigma * cs * c2 + ss * s2
        tl = _atan2_if(dr, T, y, xx, tol) if "newton_if" in opts else atan2(y, xx)
        dphi = dr.select(trivial, tl, math.pi / 2)
        tail = dr.select(cut, tl, 0)
    else:
        y = sigma * dr.sin(dlam - (lamc - lam1))
        xx = sigma * sigma * cc * c2 + sc * s2
        tl = atan2(y, xx)
        tail = dr.select(cut, tl, 0)
    if "notail" in opts:
        tail = T(0)
    L = sigma * h * acc + tail
    L = dr.select(exact1, sigma * dlam, L)
    L = dr.select(trivial, dphi, L)
    return dr.clip(L, 0, dphi)


def _packed_loop(dr, T, M, base, m, sig2, k2, lam1, h, S, sin):
    """The node loop of ``kernel.arc._gauss_sum`` (one packet gather per node) with the integrand's
    S and sin passed in (the round-1 S / dr.sin, or the Float32 polynomial versions)."""
    from mitsuba_hintegral.kernel import gauss
    from mitsuba_hintegral.kernel._jit import array2_t
    table, pair = gauss.pairs(T), array2_t(T)

    def body(i, acc):
        t, w = dr.gather(pair, table, base + i)
        sl = sin(dr.fma(h, t, lam1))
        return i + 1, dr.fma(w, S(m, dr.fma(k2, sl * sl, sig2)), acc)
    _, acc = dr.while_loop(state=(dr.zeros(dr.uint32_array_t(T), dr.width(M)), dr.zeros(T, dr.width(M))),
                           cond=lambda i, acc: i < M, body=body, labels=("i", "acc"),
                           label="variant_packed")
    return acc


_PAD = {}


def _padded(T, dr):
    """Tables with order M of each layout at (M - 1) * 32 (+ 1024 symmetric), padded w = 0, t = 0.5;
    and the same interleaved (t, w) for packet gathers."""
    if T not in _PAD:
        from mitsuba_hintegral.kernel import gauss
        t = np.full(2048, 0.5)
        w = np.zeros(2048)
        for s in (0, 1):
            for M in range(1, 33):
                tt, ww = gauss.rule(M, bool(s))
                o = s * 1024 + (M - 1) * 32
                t[o:o + M], w[o:o + M] = tt, ww
        inter = np.stack([t, w], 1).ravel()
        _PAD[T] = (T(t), T(w), T(inter))
    return _PAD[T]


def _loop_variant(dr, T, M, symmetric, m, sig2, k2, lam1, h, pair, packed):
    from mitsuba_hintegral.kernel.arc import S
    UInt = dr.uint32_array_t(T)
    tn, tw, ti = _padded(T, dr)
    base = dr.select(symmetric, UInt(1024), UInt(0)) + (dr.maximum(M, 1) - 1) * 32

    def node(j):
        if packed:
            v = dr.gather(dr.llvm.ad.Array2f, ti, j)
            return v[0], v[1]
        return dr.gather(T, tn, j), dr.gather(T, tw, j)

    def ev(t, w, acc):
        sl = dr.sin(dr.fma(h, t, lam1))
        return dr.fma(w, S(m, dr.fma(k2, sl * sl, sig2)), acc)

    def body(i, acc):
        t, w = node(base + i)
        acc = ev(t, w, acc)
        if pair:
            t, w = node(base + i + 1)
            acc = ev(t, w, acc)
            return i + 2, acc
        return i + 1, acc

    _, acc = dr.while_loop(state=(UInt(0), T(0)), cond=lambda i, acc: i < M, body=body,
                           labels=("i", "acc"), label="variant_gauss2")
    return acc


def _L_unit(dr, mh, n, alpha, beta1, beta2, tol):
    """``L``'s arc path with sin/cos of lambda as (sigma sin beta, cos beta) / r (rsqrt instead of
    two sincos; measured no faster, not shipped)."""
    from mitsuba_hintegral.kernel import api
    from mitsuba_hintegral.kernel.arc import arc_core_sc
    T = type(alpha)
    sigma, k, lam1, dlam, dbeta, horizon = api._arc_args(T, alpha, beta1, beta2)
    # the same sines and cosines _arc_args forms (Dr.Jit merges the identical operations)
    sb1, cb1 = dr.sincos(beta1)
    cb1 = dr.maximum(cb1, 0)
    sb2, cb2 = dr.sincos(beta2)
    cb2 = dr.select(horizon, 0, dr.maximum(cb2, 0))
    sb2 = dr.select(horizon, 1, sb2)

    def unit(y, x):
        r2 = dr.fma(y, y, x * x)
        ok = r2 > 0
        inv = dr.rsqrt(dr.select(ok, r2, 1))
        return dr.select(ok, y * inv, 1), dr.select(ok, x * inv, 0)
    sl1, cl1 = unit(sigma * sb1, cb1)
    sl2, cl2 = unit(sigma * sb2, cb2)
    return arc_core_sc(n + 1, sigma, k, lam1, dlam, sl1, cl1, sl2, cl2, dbeta, tol,
                       horizon)


def _sq_thresholds(T, rows, lvl):
    from mitsuba_hintegral.kernel.arc import _NX
    from mitsuba_hintegral.kernel._jit import opaque
    row = list(rows[lvl]) + [math.inf] * (_NX - len(rows[lvl]))
    return [opaque(T, min(v, 1e18) ** 2) for v in row]


def _atan2_if(dr, T, y, x, tol):
    from mitsuba_hintegral.kernel._jit import opaque
    UInt = dr.uint32_array_t(T)
    on = (opaque(UInt, int(tol < 1e-5)) + dr.zeros(UInt, dr.width(y))) > 0
    t = dr.atan2(y, x)

    def newton(t, y, x):
        s, c = dr.sincos(t)
        den = dr.fma(x, c, y * s)
        return dr.select(den > 0, t + dr.fma(y, c, -x * s) / dr.select(den > 0, den, 1), t)
    return dr.if_stmt((t, y, x), on, newton, lambda t, y, x: t)


def run(lanes, reps, tol=1e-5):
    dr, mi, mh = _util.setup()
    from mitsuba_hintegral.kernel import api
    from mitsuba_hintegral.kernel.api import _half_pi_correction
    T = mi.Float
    load0 = os.getloadavg()
    mix = kb.make_mix("render", lanes)
    n, sigma, lam1, lam2 = arc_inputs(mix)
    F32_HP = float(np.float32(math.pi / 2))
    f32 = lambda v: np.ascontiguousarray(v, dtype=np.float32)
    sigma, lam1 = f32(sigma), f32(lam1)
    lam2 = np.maximum(f32(np.minimum(lam2, np.nextafter(np.float32(F32_HP), np.float32(0)))), lam1)
    hor_np = mix["horizon"]
    # reference: Float64 L_arc at tol 1e-8 on the same float32 inputs (horizon = pi/2 exactly)
    F64 = mi.Float64
    ref = np.array(mh.L_arc(F64(n), F64(sigma.astype(np.float64)), F64(lam1.astype(np.float64)),
                            F64(np.where(hor_np, math.pi / 2, lam2.astype(np.float64))), tol=1e-8),
                   dtype=np.float64)
    lam2_32 = np.where(hor_np, np.float32(F32_HP), lam2).astype(np.float32)
    nn, ss, l1, l2 = (T(f32(v)) for v in (n, sigma, lam1, lam2_32))
    dr.eval(nn, ss, l1, l2)
    n1 = nn + 1
    k = dr.sqrt(dr.maximum((1 - ss) * (1 + ss), 0))
    hor = l2 >= T(math.pi / 2)
    dlam = dr.maximum(l2 - l1 + dr.select(hor, _half_pi_correction(T), 0), 0)
    dr.eval(n1, k, hor, dlam)
    shipped = lambda: mh.L_arc(nn, ss, l1, l2, tol=tol)
    loop = lambda: kb.without_straight(shipped)
    packet = lambda: kb.without_word_gather(loop)
    fns = {"shipped L_arc": shipped,
           "shipped with every node in the loop": loop,
           "… and with the 2-vector packet gather": packet,
           "… and without the dual form": lambda: kb.without_dual(packet),
           "bare G8": lambda: bare_g8(dr, T, n1, ss, l1, l1 + dlam),
           "bare G8, fast integrand": lambda: bare_g8(dr, T, n1, ss, l1, l1 + dlam, fast=True)}
    opts = set()
    fns["v0"] = lambda o=frozenset(opts): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    for o in OPTIONS:
        opts.add(o)
        fns["+" + o] = lambda o=frozenset(opts): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    fns["rejected: 2 nodes per trip (padded table)"] = lambda o=frozenset(opts | {"pair"}): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    fns["not shipped: span from sincos(lambda_s), sincos(d)"] = lambda o=frozenset(opts | {"span2"}): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    fns["not shipped: x^2 vs X^2 (no sqrt)"] = lambda o=frozenset(opts | {"xsq"}): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    # the beta entry point L(n, alpha, beta1, beta2)
    na, a, b1, b2 = kb.to_jit(mi, mix)
    fns["L shipped"] = lambda: mh.L(na, a, b1, b2, method="arc", tol=tol)
    fns["L with Dr.Jit's sincos of alpha, beta (before the polynomial)"] = lambda: kb.traced_without(
        api, "POLY_ARGS", lambda: mh.L(na, a, b1, b2, method="arc", tol=tol))
    fns["not shipped: L with sin/cos(lambda) from beta"] = lambda: _L_unit(dr, mh, na, a, b1, b2, tol)
    for o in PROBES:
        fns["probe " + o] = lambda o=frozenset(opts | {o}): _variant(dr, T, n1, ss, k, l1, dlam, hor, tol, o)
    stats, outs = _util.time_group(fns, reps)
    load1 = os.getloadavg()
    rows = []
    bare = stats["bare G8"]["kernel_s_min"]
    ref_beta = kb.fine_reference(mi, mh, mix)
    for name, st in stats.items():
        y = np.array(outs[name], dtype=np.float64)
        rf = ref_beta if name.startswith(("L ", "not shipped: L ")) else ref
        rows.append({"label": name, **st, "L_per_s": lanes / st["kernel_s_median"], "L_per_s_min_time": lanes / st["kernel_s_min"],
                     "ratio_to_bare_median": st["kernel_s_median"] / stats["bare G8"]["kernel_s_median"],
                     **kb.err_stats(y, rf)})
    return {"lanes": lanes, "reps": reps, "tol": tol, "load_before": load0, "load_after": load1,
            "machine": _util.machine(), "rows": rows}


def markdown(res):
    lines = [f"Kernel variants, mix (b), {res['lanes']} Float32 lanes, tol {res['tol']:g}, "
             f"{res['machine']['drjit_threads']} Dr.Jit thread(s), "
             f"{res['reps']} interleaved rounds; load average {res['load_before'][0]:.1f} before, "
             f"{res['load_after'][0]:.1f} after.", "",
             "| variant | kernel ms median / min | M L/s (median) | time ÷ bare G8 (median / min) | max rel. err |",
             "|---|---:|---:|---:|---:|"]
    bare = next(r for r in res["rows"] if r["label"] == "bare G8")
    for r in res["rows"]:
        lines.append(f"| {r['label']} | {r['kernel_s_median'] * 1e3:.1f} / {r['kernel_s_min'] * 1e3:.1f} | "
                     f"{r['L_per_s'] / 1e6:.1f} | {r['ratio_to_bare_median']:.2f} / "
                     f"{r['kernel_s_min'] / bare['kernel_s_min']:.2f} | {r['max_rel_err']:.1e} |")
    return "\n".join(lines)


def run_and_save(lanes, reps, threads=0):
    """Run (with ``threads`` Dr.Jit threads, 0 = default), write the JSON, restore the threads."""
    import drjit
    old = drjit.thread_count()
    if threads:
        drjit.set_thread_count(threads)
    try:
        res = run(lanes, reps)
    finally:
        drjit.set_thread_count(old)
    name = "kernel_variants.json" if not threads else f"kernel_variants_{threads}thread.json"
    _util.write_json(os.path.join(_util.RESULTS, name), res)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=1 << 22)
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=0, help="Dr.Jit threads (0: default)")
    a = ap.parse_args()
    if a.threads:
        import drjit
        drjit.set_thread_count(a.threads)
    res = run(a.lanes, a.reps)
    res["drjit_threads"] = res["machine"]["drjit_threads"]
    name = "kernel_variants.json" if not a.threads else f"kernel_variants_{a.threads}thread.json"
    _util.write_json(os.path.join(_util.RESULTS, name), res)
    print(markdown(res))
