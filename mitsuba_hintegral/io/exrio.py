"""EXR files for images with per-pixel variance and string metadata (the OpenEXR package).

Layout of the files this module writes (and what :func:`read_exr` expects):

* ``R``, ``G``, ``B`` -- the per-pixel mean (the image).
* ``var.R``, ``var.G``, ``var.B`` (optional) -- the per-pixel **variance of the mean estimator**,
  i.e. the unbiased sample variance of the pixel's samples divided by the sample count
  (``s² / spp``). Its square root is the standard error of the pixel value, so a z-score is
  simply ``(A - B) / sqrt(var_A + var_B)``.
* Metadata -- one string header attribute per key, named ``hintegral.<key>``. The value is the
  key's JSON text (``128``, ``[1, 2]``, ``3.5``), except that a plain string is stored as itself
  when that cannot be mistaken for JSON (``llvm_ad_rgb``, not ``"llvm_ad_rgb"``), so that
  ``exrheader`` shows readable values and the round trip is exact for JSON-able values.

Precision: ``half=True`` (the default) stores the mean channels as 16-bit floats (relative
rounding error <= 2**-11 ~ 4.9e-4) but always stores ``var.*`` channels as 32-bit floats: the
variance of a 32k-spp pixel mean is ~1e-7, far below half's smallest normal number (6.1e-5),
where half keeps only a few significant bits.

Writes are atomic: the file is written to a temporary file in the same directory and moved onto
the target with :func:`os.replace`, so readers see the old file or the new one, never a partial
one, and on any error the old file is untouched and the temporary file removed
(:func:`mitsuba_hintegral.io.atomic.atomic_output`, also used for PNGs and checkpoints).
"""
import contextlib
import io
import json
import os
import sys
import tempfile
import threading

import numpy as np
import OpenEXR

from ..errors import ExrError, ParameterError
from .atomic import atomic_output

__all__ = [
    "ExrError", "MEAN_CHANNELS", "VAR_CHANNELS", "METADATA_PREFIX",
    "write_exr", "read_exr", "image_arrays", "image_channels",
]

MEAN_CHANNELS = ("R", "G", "B")
VAR_CHANNELS = ("var.R", "var.G", "var.B")
METADATA_PREFIX = "hintegral."

_EXR_MAGIC = b"\x76\x2f\x31\x01"  # first four bytes of every OpenEXR file


# --------------------------------------------------------------------------------------------
# Metadata encoding


def _json_default(value):
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"value of type {type(value).__name__} is not JSON-serialisable")


def _encode_value(key, value):
    """Metadata value -> header string (module docstring)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, str):
        try:
            json.loads(value)
        except ValueError:
            return value  # cannot be mistaken for JSON: store as is
    try:
        return json.dumps(value, default=_json_default, allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ParameterError(f"write_exr: metadata {key!r}: {e}") from None


def _decode_value(text):
    try:
        return json.loads(text)
    except ValueError:
        return text


# --------------------------------------------------------------------------------------------
# Writing


def _check_channels(channels):
    if not channels:
        raise ParameterError("write_exr: no channels given")
    shape = None
    out = {}
    for name, data in channels.items():
        if not isinstance(name, str) or not name:
            raise ParameterError(f"write_exr: bad channel name {name!r}")
        arr = np.asarray(data)
        if arr.ndim != 2 or arr.size == 0:
            raise ParameterError(f"write_exr: channel {name!r} must be a non-empty 2-D array, "
                             f"got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
            raise ParameterError(f"write_exr: channel {name!r} has non-numeric dtype {arr.dtype}")
        if shape is None:
            shape = arr.shape
        elif arr.shape != shape:
            raise ParameterError(f"write_exr: channel {name!r} has shape {arr.shape}, "
                             f"others have {shape}")
        out[name] = arr
    return out


def _encode_file(tmp_path, header, pixels):
    """Write one single-part scanline EXR (separate so tests can simulate a failing write)."""
    OpenEXR.File(header, pixels).write(tmp_path)


def write_exr(path, channels, metadata=None, half=True):
    """Write ``channels`` (name -> H x W array) and ``metadata`` to the EXR file ``path``, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; replaced atomically (see :func:`atomic_output`).
    channels : dict
        Channel name -> 2-D array, all of one shape. Use ``R``/``G``/``B`` for the mean and
        ``var.R``/``var.G``/``var.B`` for the variance of the mean (module docstring).
    metadata : dict, optional
        str -> JSON-serialisable value, stored as string attributes ``hintegral.<key>``.
    half : bool or iterable of str
        ``True``: every channel except ``var.*`` as 16-bit float, ``var.*`` as 32-bit float;
        ``False``: all 32-bit float; an iterable: exactly those channel names as 16-bit float.

    Raises
    ------
    ValueError
        Bad channel names, shapes, dtypes or metadata (nothing is written).
    OSError
        The file cannot be written (the previous file, if any, is left as it was).
    """
    pixels = _check_channels(channels)
    if half is True:
        half_names = {n for n in pixels if not n.startswith("var.")}
    elif half is False:
        half_names = set()
    else:
        half_names = set(half)
        unknown = half_names - set(pixels)
        if unknown:
            raise ParameterError(f"write_exr: half= names unknown channels {sorted(unknown)}")
    pixels = {name: np.ascontiguousarray(arr, dtype=np.float16 if name in half_names
                                         else np.float32)
              for name, arr in pixels.items()}

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not key:
            raise ParameterError(f"write_exr: bad metadata key {key!r}")
        header[METADATA_PREFIX + key] = _encode_value(key, value)

    with atomic_output(path, suffix=".exr") as tmp:
        _encode_file(tmp, header, pixels)


# --------------------------------------------------------------------------------------------
# Reading

_capture_lock = threading.Lock()


@contextlib.contextmanager
def _captured_output(sink):
    """Capture everything printed meanwhile (fds 1 and 2, ``sys.stdout``/``sys.stderr``) into
    ``sink`` (a list; the fd output is appended first, then the Python-level output).

    The OpenEXR C library prints its diagnostics straight to fd 2, and the Python binding prints
    "Warning: Exception raised reading pixel data ..." through Python's ``sys.stdout``;
    capturing both keeps the command line's errors to one line and lets the exception carry the
    library's reason.
    """
    with _capture_lock, tempfile.TemporaryFile(mode="w+b") as tmp:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        python_out = io.StringIO()
        saved = []
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:  # descriptor not open: nothing to capture there
                    continue
                os.dup2(tmp.fileno(), fd)
            with contextlib.redirect_stdout(python_out), contextlib.redirect_stderr(python_out):
                yield
        finally:
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)
            tmp.seek(0)
            sink.append(tmp.read().decode("utf-8", "replace"))
            sink.append(python_out.getvalue())


def _diagnostic(captured, path):
    """The library's first line of complaint, without the file name it starts with."""
    for line in "".join(captured).splitlines():
        line = line.strip()
        if not line:
            continue
        for prefix in (f"{path}:", f"{os.path.basename(path)}:"):
            if line.startswith(prefix):
                line = line[len(prefix):].strip()
        return line
    return ""


def _open(path):
    """OpenEXR.File for a path we already know to start like an EXR file, or ExrError."""
    captured = []
    try:
        with _captured_output(captured):
            exr = OpenEXR.File(path, separate_channels=True)
            parts = len(exr.parts)
            channels = exr.channels() if parts else None
            header = exr.header() if parts else None
    except (RuntimeError, ValueError) as e:
        why = _diagnostic(captured, path) or str(e)
        raise ExrError(f"{path}: corrupt or truncated EXR file: {why}") from None
    if not parts:
        why = _diagnostic(captured, path)
        raise ExrError(f"{path}: corrupt or truncated EXR file"
                       + (f": {why}" if why else " (no readable image part)"))
    return header, channels


def read_exr(path):
    """Read an EXR image: ``(channels, metadata)``.

    Returns
    -------
    channels : dict
        Channel name -> H x W ``float32`` array for every channel of the file's first part;
        ``R``, ``G``, ``B`` are always present, ``var.*`` when the file has them.
    metadata : dict
        The ``hintegral.<key>`` string attributes, prefix removed, values decoded (module
        docstring); empty for EXR files written by other programs.

    Raises
    ------
    ExrError
        The file is missing, unreadable, not an OpenEXR file, truncated or corrupt, lacks an
        ``R``, ``G`` or ``B`` channel, has channels of different sizes, or has some but not
        all ``var.*`` channels. The message is one line naming the file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ExrError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ExrError(f"{path}: is a directory, not an EXR file")
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        raise ExrError(f"{path}: cannot read ({e.strerror or e})") from None
    if len(magic) < 4:
        raise ExrError(f"{path}: not an OpenEXR file (only {len(magic)} bytes)")
    if magic != _EXR_MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file (bad magic number)")

    header, exr_channels = _open(path)
    channels = {}
    for name, ch in exr_channels.items():
        pixels = ch.pixels
        if pixels is None or np.ndim(pixels) != 2:
            raise ExrError(f"{path}: channel {name!r} has no 2-D pixel data")
        channels[name] = np.asarray(pixels, dtype=np.float32)

    missing = [c for c in MEAN_CHANNELS if c not in channels]
    if missing:
        found = ", ".join(sorted(channels)) or "none"
        raise ExrError(f"{path}: missing channel(s) {', '.join(missing)} (found: {found})")
    var_present = [c for c in VAR_CHANNELS if c in channels]
    if var_present and len(var_present) != len(VAR_CHANNELS):
        missing = [c for c in VAR_CHANNELS if c not in channels]
        raise ExrError(f"{path}: incomplete variance channels, missing {', '.join(missing)}")
    shapes = {arr.shape for arr in channels.values()}
    if len(shapes) != 1:
        raise ExrError(f"{path}: channels have different sizes {sorted(shapes)} (subsampled?)")

    metadata = {key[len(METADATA_PREFIX):]: _decode_value(value)
                for key, value in header.items()
                if key.startswith(METADATA_PREFIX) and isinstance(value, str)}
    return channels, metadata


def image_arrays(channels):
    """``(mean, variance)`` as H x W x 3 float32 arrays from :func:`read_exr`'s channels.

    ``variance`` is ``None`` when the file has no ``var.*`` channels.
    """
    mean = np.stack([channels[c] for c in MEAN_CHANNELS], axis=-1)
    if all(c in channels for c in VAR_CHANNELS):
        var = np.stack([channels[c] for c in VAR_CHANNELS], axis=-1)
    else:
        var = None
    return mean, var


def image_channels(mean, variance=None):
    """The inverse of :func:`image_arrays`: H x W x 3 arrays -> channel dict for :func:`write_exr`."""
    mean = np.asarray(mean)
    if mean.ndim != 3 or mean.shape[-1] != 3:
        raise ParameterError(f"image must be H x W x 3, got shape {mean.shape}")
    out = {c: mean[..., i] for i, c in enumerate(MEAN_CHANNELS)}
    if variance is not None:
        variance = np.asarray(variance)
        if variance.shape != mean.shape:
            raise ParameterError(f"variance shape {variance.shape} differs from image {mean.shape}")
        out.update({c: variance[..., i] for i, c in enumerate(VAR_CHANNELS)})
    return out


__all__ += ["image_arrays", "image_channels"]
