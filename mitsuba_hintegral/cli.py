"""The ``hintegral`` command line: ``render``, ``reference``, ``compare`` and ``demo``.

::

    hintegral render SCENE.xml -o OUT.exr [--integrator hintegral|path|NAME] [--spp N]
                     [--shadows residual|exact|ratio|none]
                     [--seed S] [--variant V] [--max-depth D] [--resolution WxH]
                     [--variance | --no-variance]
    hintegral reference SCENE.xml -o REF.exr --spp N [--seed S] [--spp-per-pass K]
                     [--resolution WxH] [--variant V] [--max-depth D] [-D NAME=VALUE]
                     [--resume | --restart] [--scheduler tcp://HOST:8786] [--quiet]
                     [--progress-interval S] [--checkpoint PATH] [--discard-checkpoint]
    hintegral compare A.exr B.exr [--png DIFF.png] [--figure FIG.png] [--check] [--json]
                     [--z 4] [--rel-floor 1e-3] [--abs-floor 1e-3] [--min-pass 0.9975]
                     [--bias-k 1] [--bias-tol 1e-3]
    hintegral demo [-o DIR] [--scene NAME|SCENE.xml] [--res N] [--spp N] [--variant V]

``reference`` keeps a checkpoint beside its output (``REF.exr.ckpt.npz``: running float64 sums,
passes and seeds done, scene hash, resolution, variant; written atomically after every pass,
see :mod:`mitsuba_hintegral.reference.checkpoint`); ``--resume`` continues it (a killed run loses at most
the passes in flight; a checkpoint of another scene, resolution, variant, integrator, seed or
pass size is refused), ``--restart`` discards it. ``--scheduler`` renders the passes on a Dask
distributed cluster (:mod:`mitsuba_hintegral.reference.distributed`); the result is bit-identical to an
in-process run with the same seeds. Progress: a tqdm bar on a terminal, plain lines otherwise,
nothing with ``--quiet``.

Also ``python -m mitsuba_hintegral.cli ...``. Exit status: 0 success, 1 ``compare --check``
found a failed check, 2 a usage error or an error the user can cause (a
:class:`~mitsuba_hintegral.errors.HIntegralError`: missing or bad scene, Mitsuba XML/plugin/
parameter errors, bad EXR or checkpoint; or an ``OSError`` on the user's files), reported as one
line ``hintegral: error: ...`` on stderr without a traceback (set ``HINTEGRAL_TRACEBACK=1`` to
get one). Any other exception is a bug: it keeps its traceback and the exit status is 1. Outputs are written atomically (temporary file + rename). The variant is selected before
any scene or plugin is used (``--variant``, default ``llvm_ad_rgb``).
"""
import argparse
import contextlib
import json
import math
import os
import re
import sys

from .errors import UsageError

# Each subcommand imports what it needs (reference, analysis, io, dask, the standard library's
# signal/threading/tempfile) when it runs: startup time for the others and for --help, not an
# import circle.

PROG = "hintegral"
EXIT_OK, EXIT_CHECK_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``hintegral: error: ...``) and exit status 2."""

    def error(self, message):
        hint = f" (see '{self.prog} --help')"
        self.exit(EXIT_USAGE, f"{PROG}: error: {message}{hint}\n")


def _resolution(text):
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 128x128, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _define(text):
    name, sep, value = text.partition("=")
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name.strip()):
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _seed(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed >= 0, got {text!r}") from None
    if not 0 <= value < 2 ** 63:
        raise argparse.ArgumentTypeError(f"expected an integer seed >= 0, got {value}")
    return value


def _nonneg_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _fraction(text):
    value = _nonneg_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}")
    return value


def build_parser():
    """The argument parser (exposed for documentation and tests)."""
    parser = _Parser(prog=PROG, description="Analytic area-light rendering (H-integral) for "
                     "Mitsuba 3: render, make Monte Carlo references, compare images.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def scene_options(p, integrator_default):
        p.add_argument("scene", help="Mitsuba XML scene file")
        p.add_argument("-o", "--output", required=True, help="output EXR file")
        p.add_argument("--integrator", default=integrator_default, metavar="NAME",
                       help=f"integrator plugin: hintegral (analytic), path, ... "
                            f"(default {integrator_default})")
        p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
        p.add_argument("--variant", default=None,
                       help="Mitsuba variant (default llvm_ad_rgb)")
        p.add_argument("--max-depth", type=int, default=2,
                       help="max_depth for path-type integrators (default 2: direct lighting)")
        p.add_argument("--resolution", type=_resolution, default=None, metavar="WxH",
                       help="override the film resolution")
        p.add_argument("--spp-per-pass", type=_positive_int, default=None, metavar="K",
                       help="samples per pixel per pass (bounds memory; default: automatic)")
        p.add_argument("--float32", action="store_true",
                       help="store the image as 32-bit floats (default: half floats)")
        p.add_argument("-D", "--define", action="append", type=_define, default=[],
                       metavar="NAME=VALUE",
                       help="set a $NAME <default> of the scene file (repeatable), e.g. "
                            "-D sampler=stratified")

    p = sub.add_parser("render", help="render one image (default: the analytic integrator)")
    scene_options(p, "hintegral")
    p.add_argument("--spp", type=_positive_int, default=None,
                   help="samples per pixel (default: the scene's sampler)")
    p.add_argument("--shadows", choices=("residual", "exact", "ratio", "none"), default=None,
                   help="the hintegral integrator's shadows parameter (default: the scene's, "
                        "else residual)")
    p.add_argument("--variance", action=argparse.BooleanOptionalAction, default=None,
                   help="store per-pixel variance (renders in passes; needs a box filter). "
                        "Default: on for the analytic integrator where the film has a box "
                        "filter (its pixel-sampling variance, so that compare counts its "
                        "noise), off otherwise")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("reference", help="Monte Carlo reference with per-pixel variance")
    scene_options(p, "path")
    p.add_argument("--spp", type=_positive_int, required=True, help="total samples per pixel")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true",
                      help="continue from the checkpoint REF.exr.ckpt.npz if there is one")
    mode.add_argument("--restart", action="store_true",
                      help="discard an existing checkpoint and start at pass 0")
    p.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="checkpoint file (default: OUTPUT.ckpt.npz)")
    p.add_argument("--discard-checkpoint", action="store_true",
                   help="delete the checkpoint once the EXR is written (default: keep it, so "
                        "the reference can be extended with --resume and a larger --spp)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="render the passes on a Dask distributed cluster (tcp://HOST:8786)")
    p.add_argument("--connect-timeout", type=_nonneg_float, default=30.0, metavar="S",
                   help="seconds to wait for the --scheduler to answer (default 30)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--progress-interval", type=_nonneg_float, default=10.0, metavar="S",
                   help="seconds between progress lines when stderr is not a terminal "
                        "(default 10)")
    p.set_defaults(func=_cmd_reference)

    p = sub.add_parser("compare", help="statistics of image A against reference B")
    p.add_argument("a", metavar="A.exr", help="image to test")
    p.add_argument("b", metavar="B.exr", help="reference (with var.* channels for the z-test)")
    p.add_argument("--png", default=None, metavar="DIFF.png", help="write a difference heat map")
    p.add_argument("--figure", default=None, metavar="FIG.png",
                   help="write a 4-panel figure: A | B | A - B | z, colour bars, numbers")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    p.add_argument("--check", action="store_true",
                   help="exit with status 1 unless the z-test and the bias check pass")
    p.add_argument("--z", type=_nonneg_float, default=None, metavar="K",
                   help="z-test threshold |z| <= K (default 4)")
    p.add_argument("--rel-floor", type=_nonneg_float, default=None,
                   help="relative variance floor r: sigma >= r*|B| (default 1e-3)")
    p.add_argument("--abs-floor", type=_nonneg_float, default=None,
                   help="absolute floor a: sigma >= a*mean|B| (default 1e-3)")
    p.add_argument("--min-pass", type=_fraction, default=None,
                   help="fraction of pixels that must pass (default 0.9975)")
    p.add_argument("--bias-k", type=_nonneg_float, default=None, metavar="K",
                   help="bias check |bias| <= K*SE + TOL: K (default 1)")
    p.add_argument("--bias-tol", type=_nonneg_float, default=None, metavar="TOL",
                   help="bias check tolerance TOL (default 1e-3)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("demo", help="render a shipped scene analytically and with the path "
                                    "tracer, and compare them")
    p.add_argument("-o", "--output", default="demo-out", metavar="DIR",
                   help="output folder (default demo-out)")
    p.add_argument("--scene", default="plane_rect.xml", metavar="NAME|SCENE.xml",
                   help="a shipped scene's name or a scene file (default plane_rect.xml)")
    p.add_argument("--res", type=_positive_int, default=256, metavar="N",
                   help="image size N x N (default 256)")
    p.add_argument("--spp", type=_positive_int, default=256, metavar="N",
                   help="path tracer samples per pixel (default 256)")
    p.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant (default llvm_ad_rgb)")
    p.set_defaults(func=_cmd_demo)
    return parser


# --------------------------------------------------------------------------------------------
# Commands


def _check_output(path):
    """Fail before rendering when the output cannot be written where asked.

    Creates and removes a temporary file in the output's directory: permission bits say nothing
    for root, and a read-only mount or an immutable directory only shows when one writes.
    """
    import tempfile

    if os.path.isdir(path):
        raise UsageError(f"{path}: is a directory")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        what = "is not a directory" if os.path.exists(directory) else "does not exist"
        raise UsageError(f"{path}: directory {directory} {what}")
    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".hintegral-probe-")
    except OSError as e:
        raise UsageError(f"{path}: directory {directory} is not writable "
                        f"({e.strerror or e})") from None
    os.close(fd)
    os.unlink(probe)


def _write(args, image):
    from .io.exrio import write_exr

    write_exr(args.output, image.channels(), image.metadata, half=not args.float32)
    m = image.metadata
    extra = " + variance" if image.variance is not None else ""
    print(f"wrote {args.output} ({m['resolution']}, {m['spp']} spp, {m['integrator']}"
          f"{extra}, {m.get('render_seconds', 0):.2f} s)")


def _cmd_render(args):
    from . import reference

    _check_output(args.output)
    reference.set_variant(args.variant)
    variance = "auto" if args.variance is None else args.variance
    integrator = args.integrator
    if args.shadows is not None:
        if integrator != "hintegral":
            raise UsageError(f"render: --shadows applies to --integrator hintegral, not {integrator!r}")
        integrator = {"type": "hintegral", "shadows": args.shadows}
    image = reference.render(args.scene, integrator=integrator, spp=args.spp,
                             seed=args.seed, max_depth=args.max_depth, variance=variance,
                             spp_per_pass=args.spp_per_pass, resolution=args.resolution,
                             params=dict(args.define) or None)
    _write(args, image)
    if image.metadata.get("variance_skipped"):
        print(f"note: no per-pixel variance: {image.metadata['variance_skipped']}; compare will "
              f"treat this image as exact")
    return EXIT_OK


@contextlib.contextmanager
def _terminate_as_interrupt():
    """While rendering, SIGTERM (batch schedulers, ``kill``) stops a reference like Ctrl-C: the
    note about the checkpoint is printed and the exit status is 130. The checkpoint is safe
    either way (it is replaced atomically); only the passes in flight are lost."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _cmd_reference(args):
    from . import reference
    from .reference import job

    _check_output(args.output)
    if args.checkpoint:
        _check_output(args.checkpoint)
    if args.spp < 2:
        raise UsageError("reference: --spp must be >= 2 to estimate a variance")
    reference.set_variant(args.variant)
    executor = None
    if args.scheduler:
        from .reference.distributed import DaskExecutor

        executor = DaskExecutor(args.scheduler, timeout=args.connect_timeout)
    with _terminate_as_interrupt():
        image, info = job.run_reference(
            args.scene, args.output, spp=args.spp, seed=args.seed,
            spp_per_pass=args.spp_per_pass, integrator=args.integrator,
            max_depth=args.max_depth, resolution=args.resolution,
            params=dict(args.define) or None, resume=args.resume, restart=args.restart,
            executor=executor, quiet=args.quiet, progress_interval=args.progress_interval,
            half=not args.float32, checkpoint=args.checkpoint,
            keep_checkpoint=not args.discard_checkpoint)
    m = image.metadata
    kept = "" if args.discard_checkpoint else f"; checkpoint {info['checkpoint']}"
    print(f"wrote {args.output} ({m['resolution']}, {m['spp']} spp in {m['passes']} passes, "
          f"{m['integrator']} + variance, {m['render_seconds']:.2f} s"
          f"{', resumed at %d spp' % info['resumed_from'] if info['resumed_from'] else ''}"
          f"{kept})")
    return EXIT_OK


def _cmd_compare(args):
    from .analysis import compare

    for out in (args.png, args.figure):
        if out is not None:
            _check_output(out)
    options = {k: v for k, v in (("z_threshold", args.z), ("rel_floor", args.rel_floor),
                                 ("abs_floor", args.abs_floor),
                                 ("min_pass_fraction", args.min_pass),
                                 ("bias_k", args.bias_k), ("bias_tol", args.bias_tol))
               if v is not None}
    stats, _, _ = compare.compare_files(args.a, args.b, png=args.png, figure=args.figure,
                                        **options)
    if args.json:
        record = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                  for k, v in stats.as_dict().items()}
        print(json.dumps(record | {"ok": stats.ok}, indent=2))
    else:
        print(f"A: {args.a}\nB: {args.b}")
        if stats.has_variance and not stats.a_has_variance:
            print("note: A has no variance channels: the z-test treats A as exact (only B's "
                  "noise counts); render it with variance (hintegral render does by default)")
        print("\n".join(stats.lines()))
        for out in (args.png, args.figure):
            if out is not None:
                print(f"wrote {out}")
    if args.check:
        if not stats.has_variance:
            raise UsageError(f"compare --check: {args.b} has no variance channels")
        return EXIT_OK if stats.ok else EXIT_CHECK_FAILED
    return EXIT_OK


def _cmd_demo(args):
    from . import demo

    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise UsageError(f"{args.output}: is not a directory")
    status = demo.run(args.output, scene=args.scene, res=args.res, spp=args.spp,
                      variant=args.variant)
    return EXIT_OK if status == 0 else EXIT_CHECK_FAILED


# --------------------------------------------------------------------------------------------
# Entry point


def _one_line(exc):
    """The message of a user-caused exception as one line."""
    if isinstance(exc, OSError) and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror or exc}"
    else:
        text = str(exc) or type(exc).__name__
    text = " ".join(text.split())
    return text[len(PROG) + 2:] if text.startswith(PROG + ": ") else text


def main(argv=None):
    """Run the command line; returns the exit status (the console script exits with it).

    :class:`~mitsuba_hintegral.errors.HIntegralError` and ``OSError`` are the user's: one line,
    status 2. Everything else propagates with its traceback (a bug; status 1)."""
    args = build_parser().parse_args(argv)
    from .errors import HIntegralError

    user_errors = (HIntegralError, OSError)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except user_errors as e:
        if os.environ.get("HINTEGRAL_TRACEBACK"):
            raise
        print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
