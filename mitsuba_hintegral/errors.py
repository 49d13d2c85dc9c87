"""The package's exceptions: one base, :class:`HIntegralError`, for every error a user can cause.

``str()`` of each is one line that names the file, parameter or object and what is wrong. The
command line prints that line and exits with status 2 for these (and for ``OSError`` on the
user's files); any other exception is a bug and keeps its traceback.

Errors raised inside a Python plugin reach the caller through Mitsuba: a constructor's error as a
``RuntimeError`` whose text embeds the plugin's traceback, an error inside ``mi.render`` as
Dr.Jit's wrapper "drjit.custom(...): ... (see above)" whose cause is ours. :func:`root_cause` and
:func:`mitsuba_message` recover the one line from both (docs/design.md §5).
"""
import re

__all__ = [
    "HIntegralError", "ParameterError", "SceneError", "UsageError", "ExrError",
    "CheckpointError", "JobError", "DistributedError", "root_cause", "mitsuba_message",
]


class HIntegralError(Exception):
    """Base of every error a user of the package can cause; ``str()`` is one line."""


class ParameterError(HIntegralError, ValueError):
    """A parameter outside its allowed range or of the wrong kind (plugin properties such as
    ``tol`` or ``exponent``, spp, seeds, image shapes). Also a ``ValueError``."""


class SceneError(HIntegralError):
    """A scene, integrator or render setting that cannot be used: a missing or malformed scene
    file, an unknown plugin, a light or BSDF the analytic integrator cannot integrate, a film or
    sampler a reference cannot use."""


class UsageError(HIntegralError):
    """What was asked on the command line cannot be done (an unwritable output, ``compare
    --check`` without the reference's variance)."""


class ExrError(HIntegralError):
    """A file that cannot be used as an image: missing, not an EXR, truncated, wrong channels."""


class CheckpointError(HIntegralError):
    """A checkpoint that cannot be used (another run's, corrupt, unwritable)."""


class JobError(HIntegralError):
    """A reference run that cannot go on; says what is kept."""


class DistributedError(HIntegralError):
    """The cluster could not be used (unreachable, tasks lost too often)."""


def root_cause(exc):
    """The innermost exception of ``exc``'s cause chain when ``exc`` only wraps it.

    ``mi.render`` re-raises any error from inside the render (e.g. the analytic integrator's
    :class:`SceneError` naming an unsupported emitter) as "drjit.custom(...): error while
    performing a custom differentiable operation. (see above)"; the useful message is its cause.
    """
    seen = set()
    while "(see above)" in str(exc) and id(exc) not in seen:
        seen.add(id(exc))
        inner = exc.__cause__ or exc.__context__
        if inner is None:
            break
        exc = inner
    return exc


def mitsuba_message(exc):
    """One line from a Mitsuba exception: source-location tags and Python tracebacks that Mitsuba
    embeds for errors raised in Python plugins removed, whitespace collapsed."""
    exc = root_cause(exc)
    text = re.sub(r"\[[A-Za-z0-9_]+\.(?:cpp|h|py):\d+\]\s*", "", str(exc))
    text = re.sub(r"Traceback \(most recent call last\):.*?\b(?:[A-Z]\w*(?:Error|Exception)): ", "",
                  text, flags=re.S)
    return " ".join(text.split()) or type(exc).__name__
