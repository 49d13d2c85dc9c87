"""The renderer's speed step by step: one frame of the many-lights room timed for several commits
of this repository, interleaved in one run.

Each commit named is exported with ``git archive`` into a temporary directory; every round runs
one fresh process per commit, one after another (so a change in the machine's load falls on all
of them alike), and each process imports the package of its own export (checked), renders
``tests/helpers/light_rooms.py``'s room with ``--lights`` rectangle lights at ``--res``², 1 spp,
``shadows="none"``, once to compile and ``--reps`` times timed (kernel time: the sum of the
kernels' ``execution_time``, docs/design.md §5.6), and saves its image. Reported per commit: the
minimum over all its repetitions, its ratio to the first commit's (of the minima, and the median
over the rounds of each round's ratio), and the largest pixel
difference from the last commit's image relative to that image's maximum.

Run ``python benchmarks/steps_bench.py --commits A B C [--lights 64] [--res 256] [--rounds 5]``
(``make bench-steps`` runs the steps of issue 10's renderer pass); writes
``results/steps.json``, or ``results/OUT`` with ``--out OUT`` (a check of one change against its
parent, kept beside the step table).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import _util  # noqa: E402


def _row(root, lights, res, reps, image):
    """In a child process: the frame's kernel times with the package under ``root``."""
    sys.path[:0] = [root, os.path.join(root, "tests")]   # (before the checkout's editable install)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(_util.VARIANT)
    import mitsuba_hintegral as mh
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    if not os.path.abspath(mh.__file__).startswith(os.path.abspath(root)):
        raise SystemExit(f"imported {mh.__file__}, not the package under {root}")
    from helpers import light_rooms
    scene = mi.load_dict(light_rooms.room(mi, lights, res=res, spp=1, shadows="none"))
    _util.kernel_seconds(lambda: mi.render(scene, seed=1))            # compiles
    times = []
    for _ in range(reps):
        t, _, img = _util.kernel_seconds(lambda: mi.render(scene, seed=1))
        times.append(t)
    np.save(image, np.array(img, dtype=np.float32))
    return times


def _export(commit, into):
    """``git archive`` of ``commit`` unpacked into the directory ``into``; its full hash."""
    full = subprocess.run(["git", "-C", _util.ROOT, "rev-parse", commit], check=True,
                          capture_output=True, text=True).stdout.strip()
    archive = subprocess.run(["git", "-C", _util.ROOT, "archive", full], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", into], input=archive, check=True)
    return full


def run(commits, lights=64, res=256, rounds=5, reps=3, out="steps.json"):
    """Time the commits interleaved; writes results/``out`` and returns it."""
    machine, out_name = _util.machine(), out
    with tempfile.TemporaryDirectory(prefix="hintegral-steps-") as tmp:
        trees, hashes = [], []
        for j, c in enumerate(commits):
            d = os.path.join(tmp, f"c{j}")
            os.makedirs(d)
            hashes.append(_export(c, d))
            trees.append(d)
        times = [[] for _ in commits]
        loads = []
        for _ in range(rounds):
            loads.append(os.getloadavg()[0])
            for j, d in enumerate(trees):
                cmd = [sys.executable, __file__, "--row", d, "--lights", str(lights),
                       "--res", str(res), "--reps", str(reps),
                       "--image", os.path.join(tmp, f"img{j}.npy")]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode != 0:
                    raise RuntimeError(f"commit {commits[j]} failed:\n{r.stderr[-3000:]}")
                times[j].append(json.loads(r.stdout.strip().splitlines()[-1]))
        imgs = [np.load(os.path.join(tmp, f"img{j}.npy")).astype(np.float64) for j in range(len(trees))]
    last = imgs[-1]
    rows = []
    first = [min(r) for r in times[0]]
    for c, h, t, img in zip(commits, hashes, times, imgs):
        per_round = [min(r) for r in t]
        best = min(per_round)
        rows.append({"commit": c, "hash": h, "subject": _subject(h), "kernel_s_min": best,
                     "kernel_s_rounds": t, "ratio_to_first": best / min(first),
                     "ratio_to_first_median_of_rounds": float(np.median(
                         [a / b for a, b in zip(per_round, first)])),
                     "ms_per_light": 1e3 * best / lights,
                     "max_diff_to_last": float(np.max(np.abs(img - last)) / np.max(last))})
    out = {"machine": machine, "lights": lights, "res": res, "rounds": rounds, "reps": reps,
           "load_avg_rounds": loads, "rows": rows,
           "command": " ".join(["python", "benchmarks/steps_bench.py"] + sys.argv[1:])}
    _util.write_json(os.path.join(_util.RESULTS, out_name), out)
    return out


def _subject(full):
    return subprocess.run(["git", "-C", _util.ROOT, "log", "-1", "--format=%s", full], check=True,
                          capture_output=True, text=True).stdout.strip()


def markdown(r):
    m = r["machine"]
    lines = [f"### Renderer steps (`{r['command']}`)", "",
             f"{m['cpu']}, {m['cores']} cores, {m['date']}, load average "
             f"{min(r['load_avg_rounds']):.1f}–{max(r['load_avg_rounds']):.1f} over the rounds; "
             f"room with {r['lights']} lights at {r['res']}², 1 spp, kernel time, minimum of "
             f"{r['rounds']} interleaved rounds × {r['reps']} frames.", "",
             "| commit | step | kernel time | ms per light | ÷ first (min; median of rounds) "
             "| max pixel diff to last |",
             "|---|---|---:|---:|---:|---:|"]
    for row in r["rows"]:
        subject = row["subject"]
        for sep in (":", " (", ";"):
            subject = subject.split(sep)[0]
        subject = subject if len(subject) <= 70 else subject[:67].rsplit(" ", 1)[0] + " …"
        lines.append(f"| `{row['hash'][:7]}` | {subject} | {row['kernel_s_min'] * 1e3:.1f} ms | "
                     f"{row['ms_per_light']:.2f} | {row['ratio_to_first']:.3f}; "
                     f"{row['ratio_to_first_median_of_rounds']:.3f} | "
                     f"{row['max_diff_to_last']:.1e} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commits", nargs="+", help="commits to compare, oldest first")
    ap.add_argument("--lights", type=int, default=64)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default="steps.json",
                    help="results file under benchmarks/results/ (default: steps.json, the one "
                         "SUMMARY.md shows)")
    ap.add_argument("--row", help=argparse.SUPPRESS)
    ap.add_argument("--image", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.row:
        print(json.dumps(_row(a.row, a.lights, a.res, a.reps, a.image)))
        return
    if not a.commits:
        ap.error("--commits is required")
    r = run(a.commits, a.lights, a.res, a.rounds, a.reps, a.out)
    print(markdown(r))


if __name__ == "__main__":
    main()
