"""Progress of a reference render, over samples per pixel.

Three modes (:func:`make_progress`):

* ``bar``   -- a tqdm bar on a terminal: spp done / total, samples per second (pixels x spp),
  elapsed and ETA; messages are written above it (``tqdm.write``);
* ``lines`` -- plain lines when the stream is not a terminal (logs, CI, batch systems), at most
  one every ``interval`` seconds plus the first and the last pass::

      reference: 4096/16384 spp (25.0%), 1.2e+07 samples/s, ETA 30 s

* ``quiet`` -- nothing.

``auto`` picks ``bar`` when the stream is a TTY, else ``lines``. Rates and ETAs count only the
samples rendered in this session (a resumed run starts its clock at the checkpoint's spp).
"""
import sys
import time

from ..errors import ParameterError

__all__ = ["Progress", "make_progress", "format_seconds"]


def format_seconds(seconds):
    """``42 s``, ``3 min 05 s``, ``2 h 07 min``."""
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {(seconds % 3600) // 60:02d} min"


class Progress:
    """Progress over ``total`` spp of which ``initial`` are already done; ``pixels`` per spp."""

    def __init__(self, total, initial=0, pixels=1, mode="auto", stream=None, interval=10.0,
                 label="reference", clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        if mode not in ("bar", "lines", "quiet"):
            raise ParameterError(f"progress mode must be auto, bar, lines or quiet, got {mode!r}")
        self.mode, self.total, self.initial, self.done = mode, int(total), int(initial), int(initial)
        self.pixels, self.interval, self.label, self.clock = int(pixels), float(interval), label, clock
        self.start = clock()
        self.last_line = None
        self.bar = None
        if mode == "bar":
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.initial, unit="spp", desc=label,
                            file=self.stream, dynamic_ncols=True, smoothing=0.3,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                                       "spp [{elapsed}<{remaining}{postfix}]")

    # -- numbers ----------------------------------------------------------------------------

    def rate(self):
        """Samples (pixel samples) per second in this session, or ``None`` before any."""
        elapsed = self.clock() - self.start
        new = self.done - self.initial
        return new * self.pixels / elapsed if new > 0 and elapsed > 0 else None

    def eta(self):
        rate = self.rate()
        if rate is None:
            return None
        return (self.total - self.done) * self.pixels / rate

    def line(self):
        pct = 100.0 * self.done / self.total if self.total else 100.0
        rate = self.rate()
        rate_text = f"{rate:.2g} samples/s" if rate is not None else "? samples/s"
        return (f"{self.label}: {self.done}/{self.total} spp ({pct:.1f}%), {rate_text}, "
                f"ETA {format_seconds(self.eta())}")

    # -- events -----------------------------------------------------------------------------

    def update(self, spp):
        """``spp`` more samples per pixel are done."""
        self.done += int(spp)
        if self.mode == "bar":
            rate = self.rate()
            if rate is not None:
                self.bar.set_postfix_str(f"{rate:.2g} samples/s", refresh=False)
            self.bar.update(int(spp))
        elif self.mode == "lines":
            now = self.clock()
            if (self.last_line is None or now - self.last_line >= self.interval
                    or self.done >= self.total):
                self.last_line = now
                print(self.line(), file=self.stream, flush=True)

    def note(self, message):
        """A message that does not break the bar (nothing in quiet mode)."""
        if self.mode == "quiet":
            return
        if self.bar is not None:
            self.bar.write(message, file=self.stream)
        else:
            print(message, file=self.stream, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def make_progress(total, initial=0, pixels=1, quiet=False, mode="auto", **kwargs):
    """A :class:`Progress`; ``quiet=True`` forces ``quiet`` mode."""
    return Progress(total, initial, pixels, "quiet" if quiet else mode, **kwargs)
