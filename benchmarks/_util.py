"""Shared helpers of the benchmarks: Mitsuba setup, kernel timing, atomic output, machine facts.

Timing follows docs/design.md §5: ``mi.render`` and the kernel return unevaluated arrays, so a
timed call is ``dr.eval`` + ``dr.sync_thread``, and the time reported is the sum of the
``execution_time`` of every kernel Dr.Jit launched for it (``dr.kernel_history()``, milliseconds),
which excludes tracing and compilation. Every measurement is preceded by a warm-up call (which
compiles); the machine is shared, so we repeat and report the minimum and the median.
"""
import datetime
import json
import os
import platform
import statistics
import tempfile
import time

os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
RESULTS = os.path.join(HERE, "results")
VARIANT = "llvm_ad_rgb"


def setup():
    """Set the Mitsuba variant, register the plugins; returns (dr, mi, mitsuba_hintegral)."""
    import sys
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(VARIANT)
    import mitsuba_hintegral as mh
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    return dr, mi, mh


def kernel_seconds(fn):
    """Run ``fn()`` (returning Dr.Jit values), evaluate it; (kernel seconds, wall seconds, result)."""
    import drjit as dr
    dr.sync_thread()
    dr.kernel_history()  # clears the history
    t0 = time.perf_counter()
    out = fn()
    dr.eval(out)
    dr.sync_thread()
    wall = time.perf_counter() - t0
    hist = dr.kernel_history()
    return sum(k["execution_time"] for k in hist) / 1e3, wall, out


def time_kernel(fn, reps):
    """Warm up once, then time ``reps`` calls of ``fn``. Returns (stats dict, last result)."""
    kernel_seconds(fn)
    ks, ws = [], []
    out = None
    for _ in range(reps):
        k, w, out = kernel_seconds(fn)
        ks.append(k)
        ws.append(w)
    return {"kernel_s_min": min(ks), "kernel_s_median": statistics.median(ks),
            "wall_s_min": min(ws), "reps": reps}, out


def time_group(fns, reps):
    """Time several kernels side by side: each warmed up, then ``reps`` rounds, round-robin.

    Interleaving makes a change of machine load hit all of them alike. ``fns`` maps names to
    callables; returns ({name: stats}, {name: last result}).
    """
    for fn in fns.values():
        kernel_seconds(fn)
    ks = {name: [] for name in fns}
    walls = {name: [] for name in fns}
    outs = {}
    for _ in range(reps):
        for name, fn in fns.items():
            k, w, outs[name] = kernel_seconds(fn)
            ks[name].append(k)
            walls[name].append(w)
    stats = {name: {"kernel_s_min": min(v), "kernel_s_median": statistics.median(v),
                    "wall_s_min": min(walls[name]), "reps": reps} for name, v in ks.items()}
    return stats, outs


def time_wall(fn, reps):
    """Wall-clock time of a plain Python/numpy callable: warm-up, then min/median over ``reps``."""
    fn()
    ts = []
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return {"wall_s_min": min(ts), "wall_s_median": statistics.median(ts), "reps": reps}, out


def _atomic(path, write, suffix=""):
    """Write through ``write(tmp_path)`` into a temp file beside ``path``, then os.replace."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text(path, text):
    """Atomically write a text file."""
    def w(tmp):
        with open(tmp, "w") as f:
            f.write(text)
    _atomic(path, w)


def write_json(path, obj):
    """Atomically write ``obj`` as indented JSON."""
    write_text(path, json.dumps(obj, indent=1, default=float) + "\n")


def save_figure(fig, path):
    """Atomically save a matplotlib figure (the format follows ``path``'s extension)."""
    ext = os.path.splitext(path)[1]
    _atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight",
                                          format=ext.lstrip(".")), suffix=ext)


def read_json(path):
    """The JSON at ``path`` or None."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def machine():
    """CPU model, core counts, versions and the date, for the summary."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    return {"cpu": model, "cores": os.cpu_count(), "drjit_threads": dr.thread_count(),
            "mitsuba": mi.__version__, "drjit": dr.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "variant": VARIANT,
            "date": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "load_avg_at_start": os.getloadavg()[0]}
