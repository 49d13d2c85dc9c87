"""The ``hintegral`` command in a subprocess (``python -m mitsuba_hintegral.cli``) and the
one-line error contract of the CLI: exit status 2, one line ``hintegral: error: ...``."""
import os
import subprocess
import sys

LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"


def env():
    """The environment for a child process: Dr.Jit's LLVM set, no HINTEGRAL_TRACEBACK."""
    out = dict(os.environ)
    if "DRJIT_LIBLLVM_PATH" not in out and os.path.exists(LLVM):
        out["DRJIT_LIBLLVM_PATH"] = LLVM
    out.pop("HINTEGRAL_TRACEBACK", None)
    return out


def run(*args, timeout=180, cwd=None):
    """``hintegral ARGS...`` as a subprocess; returns the CompletedProcess (text output)."""
    return subprocess.run([sys.executable, "-m", "mitsuba_hintegral.cli", *map(str, args)],
                          capture_output=True, text=True, env=env(), cwd=cwd, timeout=timeout)


def popen(*args, **kwargs):
    """``hintegral ARGS...`` started in the background (stderr piped, text)."""
    return subprocess.Popen([sys.executable, "-m", "mitsuba_hintegral.cli", *map(str, args)],
                            stderr=subprocess.PIPE, text=True, env=env(), **kwargs)


def one_line_error(stderr, fragment):
    """Assert ``stderr`` is one line ``hintegral: error: ...`` containing ``fragment``."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hintegral: error: "), stderr
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in stderr


def assert_user_error(proc, fragment):
    """Assert the process exited with status 2 and printed :func:`one_line_error`."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    one_line_error(proc.stderr, fragment)
