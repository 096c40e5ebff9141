"""Progress of a long command on stderr: a bar on a terminal, parseable lines on a render farm.

On a terminal one line is redrawn in place (``\\r``)::

    [############------------------]  40% window 2/5 frames 96-191 3.2s ETA 10s

Elsewhere (a farm log, a pipe) every update is a plain timestamped line followed by a
``Progress: NN%`` line, the form Deadline and OpenCue style managers parse, and an
``openjd_progress: NN`` line, the form of Open Job Description (AWS Deadline Cloud, ``openjd run``)::

    2026-12-13T10:00:00 window 2/5 frames 96-191 3.2s ETA 10s
    Progress: 40%
    openjd_progress: 40

The ETA extrapolates the time since the start over the work left, until all is done.

``quiet`` silences everything.
"""

from __future__ import annotations

import sys
import time
from datetime import datetime

__all__ = ["Progress"]


class Progress:
    """Report the progress of ``total`` units of work (e.g. frames) on a stream.

    Parameters
    ----------
    total : int or float
        Units of work in all (>= 0), e.g. the number of frames to clean.
    stream : text stream, optional
        Where to write; ``sys.stderr`` when omitted.
    quiet : bool, optional
        Write nothing.
    tty : bool, optional
        Draw a bar (True) or write lines (False); default ``stream.isatty()``.
    width : int, optional
        Characters of the bar.
    clock : callable, optional
        Monotonic seconds, for durations (``time.monotonic``).
    now : callable, optional
        Wall-clock ``datetime`` for the time stamps (``datetime.now``).

    Examples
    --------
    >>> with Progress(n_frames) as progress:                      # doctest: +SKIP
    ...     for w in windows:
    ...         clean(w)
    ...         progress.advance(w.emit[1] - w.emit[0], f"window {w.index + 1}/{len(windows)} frames {a}-{b}")
    """

    def __init__(self, total, *, stream=None, quiet=False, tty=None, width=30, clock=time.monotonic, now=datetime.now):
        if not total >= 0:
            raise ValueError(f"total must be >= 0, got {total}")
        self.total = total
        self.done = 0
        self._stream = sys.stderr if stream is None else stream
        self._quiet = bool(quiet)
        self._tty = bool(self._stream.isatty()) if tty is None else bool(tty)
        self._width = int(width)
        self._clock = clock
        self._now = now
        self._start = self._last = clock()
        self._bar = ""

    @property
    def percent(self) -> int:
        """Whole percent done, rounded down (100 only when all is done)."""
        if self.total == 0:
            return 100
        return min(100, int(100 * self.done // self.total))

    def advance(self, amount, message, *, seconds=None):
        """Record ``amount`` more units done and show ``message`` with how long they took.

        Parameters
        ----------
        amount : int or float
            Units just completed (>= 0).
        message : str
            What was done, e.g. ``"window 2/5 frames 96-191"``.
        seconds : float, optional
            Duration to show; the time since the previous update when omitted (pass it when
            work ran in parallel workers).
        """
        if amount < 0:
            raise ValueError(f"amount must be >= 0, got {amount}")
        current = self._clock()
        seconds = current - self._last if seconds is None else seconds
        self._last = current
        self.done += amount
        if self._quiet:
            return
        text = f"{message} {seconds:.1f}s"
        if 0 < self.done < self.total:
            text += f" ETA {(current - self._start) / self.done * (self.total - self.done):.0f}s"
        if self._tty:
            filled = self._width * self.percent // 100
            self._draw(f"[{'#' * filled}{'-' * (self._width - filled)}] {self.percent:3d}% {text}")
        else:
            self._write(f"{self._stamp()} {text}\nProgress: {self.percent}%\nopenjd_progress: {self.percent}\n")

    def log(self, message):
        """Show a one-off message (a phase, a warning) on its own line, time-stamped off a terminal."""
        if self._quiet:
            return
        if self._tty:
            bar = self._bar
            self._draw("")
            self._write(f"\r{message}\n")
            if bar:
                self._draw(bar)
        else:
            self._write(f"{self._stamp()} {message}\n")

    def close(self):
        """End the bar's line on a terminal; lines need no ending."""
        if self._tty and self._bar and not self._quiet:
            self._write("\n")
        self._bar = ""

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    def _draw(self, line):
        # Pad with spaces so a shorter line fully covers the previous one.
        self._write("\r" + line.ljust(len(self._bar)))
        self._bar = line

    def _stamp(self):
        return self._now().isoformat(timespec="seconds")

    def _write(self, text):
        self._stream.write(text)
        self._stream.flush()
