"""Atomic output: a file is written under a temporary name in its directory and renamed over
the target, so readers see the old file or the new one, never a partial one, and on any error
the old file is untouched and the temporary file removed."""
import contextlib
import os
import tempfile

import numpy as np

__all__ = ["atomic_output", "write_npz_atomic"]


@contextlib.contextmanager
def atomic_output(path, suffix=".tmp"):
    """Context manager yielding a temporary path next to ``path``; on success it replaces ``path``.

    The temporary file lives in the target's directory (so :func:`os.replace` is an atomic
    rename on the same file system) and is removed if the body raises; ``path`` is then left as
    it was. The caller writes the temporary file by name (``suffix`` lets libraries that infer
    the format from the extension see the right one).
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"{path}: output directory {directory} does not exist")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".",
                               suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file 0600; give the result the usual umask-based mode.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _fsync_dir(directory):
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_npz_atomic(path, arrays):
    """``np.savez`` ``arrays`` to ``path`` atomically (temporary file, fsync, rename).

    On any error (disk full, read-only directory) the previous file is untouched and the
    temporary file removed; the ``OSError`` propagates.
    """
    with atomic_output(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
    _fsync_dir(os.path.dirname(os.path.abspath(path)))
