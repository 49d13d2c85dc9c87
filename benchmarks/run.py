"""Entry point of ``make bench``: the kernel and render benchmarks, and results/SUMMARY.md.

    python benchmarks/run.py [--quick] [--only kernel|render|shadow|sampler|lights|exact]

Writes ``benchmarks/results/{kernel,render,shadow,sampler,lights,exact}.json``, ``kernel_error.png``, ``render_rmse.png`` and
``SUMMARY.md`` (a Markdown section for the README, built from whichever JSON files exist, so
``--only`` refreshes one half and keeps the other). See the docstrings of ``kernel_bench.py`` and
``render_bench.py`` / ``shadow_bench.py`` / ``exact_bench.py`` for what is measured and how.
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _util  # noqa: E402


def summary(kernel, render, command, seconds, shadow=None, sampler=None, lights=None, exact=None):
    """SUMMARY.md from the result dicts (any may be None)."""
    import exact_bench
    import kernel_bench
    import lights_bench
    import render_bench
    import sampler_bench
    import shadow_bench
    m = (kernel or render or shadow or sampler or lights or exact)["machine"]
    lines = ["## Benchmarks", "",
             f"Machine: {m['cpu']}, {m['cores']} cores (Dr.Jit {m['drjit']} LLVM backend, "
             f"{m['drjit_threads']} threads), Mitsuba {m['mitsuba']}, variant `{m['variant']}`, numpy "
             f"{m['numpy']}. Date: {m['date']}. Command: `{command}` ({seconds:.0f} s). The machine was "
             f"shared with other jobs (load average {m['load_avg_at_start']:.1f} at start): kernel times "
             "are the minimum over repetitions, and comparisons are between rows of one run.", ""]
    runs = [("kernel", kernel), ("render", render), ("sampler", sampler), ("shadow", shadow),
            ("lights", lights), ("exact", exact)]
    lines += ["| part | date | load average at start | CPU, cores, Dr.Jit threads |", "|---|---|---:|---|"]
    for name, r in runs:
        if r:
            mm = r["machine"]
            lines.append(f"| {name} | {mm['date']} | {mm['load_avg_at_start']:.1f} | {mm['cpu']}, "
                         f"{mm['cores']}, {mm['drjit_threads']} |")
    lines.append("")
    if kernel:
        lines += [kernel_bench.markdown(kernel), ""]
    import kernel_variants
    for name in ("kernel_variants.json", "kernel_variants_1thread.json"):
        kv = _util.read_json(os.path.join(_util.RESULTS, name))
        if kv:
            lines += ["### Kernel speed, step by step (`benchmarks/kernel_variants.py`)", "",
                      kernel_variants.markdown(kv), ""]
    if render:
        lines += [render_bench.markdown(render), ""]
    if sampler:
        lines += [sampler_bench.markdown(sampler), ""]
    if shadow:
        lines += [shadow_bench.markdown(shadow), ""]
    if lights:
        lines += [lights_bench.markdown(lights), ""]
    if exact:
        lines += [exact_bench.markdown(exact), ""]
    steps = _util.read_json(os.path.join(_util.RESULTS, "steps.json"))
    if steps:   # (written by make bench-steps)
        import steps_bench
        lines += [steps_bench.markdown(steps), ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (fewer lanes, spp, repetitions)")
    ap.add_argument("--only", choices=("kernel", "render", "shadow", "sampler", "lights", "exact"),
                    help="run one benchmark only")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    kernel = render = shadow = sampler = lights = exact = None
    if args.only in (None, "kernel"):
        import kernel_bench
        kernel = kernel_bench.run(quick=args.quick)
        print(f"kernel benchmark: {kernel['seconds']:.0f} s", flush=True)
        import kernel_variants
        for threads in (0, 1):
            kernel_variants.run_and_save(1 << (20 if args.quick else 22), 5 if args.quick else 15, threads)
    if args.only in (None, "render"):
        import render_bench
        render = render_bench.run(quick=args.quick)
        print(f"render benchmark: {render['seconds']:.0f} s", flush=True)
    if args.only in (None, "sampler"):
        import sampler_bench
        sampler = sampler_bench.run(quick=args.quick)
        print(f"sampler benchmark: {sampler['seconds']:.0f} s", flush=True)
    if args.only in (None, "shadow"):
        import shadow_bench
        shadow = shadow_bench.run(quick=args.quick)
        print(f"shadow benchmark: {shadow['seconds']:.0f} s", flush=True)
    if args.only in (None, "lights"):
        import lights_bench
        lights = lights_bench.run(quick=args.quick)
        print(f"lights benchmark: {lights['seconds']:.0f} s", flush=True)
    if args.only in (None, "exact"):
        import exact_bench
        exact = exact_bench.run(quick=args.quick)
        print(f"exact-shadow benchmark: {exact['seconds']:.0f} s", flush=True)
    kernel = kernel or _util.read_json(os.path.join(_util.RESULTS, "kernel.json"))
    render = render or _util.read_json(os.path.join(_util.RESULTS, "render.json"))
    command = "python benchmarks/run.py" + "".join(
        f" {a}" for a in (["--quick"] if args.quick else []) + (["--only", args.only] if args.only else []))
    shadow = shadow or _util.read_json(os.path.join(_util.RESULTS, "shadow.json"))
    sampler = sampler or _util.read_json(os.path.join(_util.RESULTS, "sampler.json"))
    lights = lights or _util.read_json(os.path.join(_util.RESULTS, "lights.json"))
    exact = exact or _util.read_json(os.path.join(_util.RESULTS, "exact.json"))
    text = summary(kernel, render, command, time.perf_counter() - t0, shadow, sampler, lights,
                   exact)
    _util.write_text(os.path.join(_util.RESULTS, "SUMMARY.md"), text)
    print(text)


if __name__ == "__main__":
    main()
