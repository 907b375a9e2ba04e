"""Progress on stderr: a one-line bar (count, rate, ETA) on a terminal, plain lines off one.

Hand-written rather than ``tqdm``: the bar is these few lines, and the fallback a log
wants (a plain line at each tenth, no carriage returns) is what ``tqdm`` does not do
off a terminal without a wrapper of the same size; no dependency for it.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """``update(done)`` redraws ``label  done/total  pct |####----|  rate/s  ETA``.

    Silent unless ``enabled`` (the caller decides: no ``--json``, no ``-q``). On a
    terminal it redraws at most ten times a second; off one (a log, a pipe) it writes a
    plain line ``label done/total (pct %), rate/s`` at each tenth of the total and at the
    end, without carriage returns; nothing at 0 (a run refused at its first point leaves
    its one error line alone), the count already done when a run resumes.
    """

    def __init__(self, total: int, label: str = "samples", *, enabled: bool = True,
                 stream=None, width: int = 28):
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.width = width
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty()) if callable(isatty) else False
        self._tenth = 0
        self.t0 = time.perf_counter()
        self.start = 0
        self._last = 0.0
        self.done = 0

    def begin(self, already: int) -> None:
        """Samples already done before this run (resumed): shown, not counted in the rate."""
        self.start = self.done = int(already)
        self.t0 = time.perf_counter()
        self._draw(force=True)

    def update(self, done: int) -> None:
        self.done = int(done)
        self._draw()

    def line(self) -> str:
        el = max(time.perf_counter() - self.t0, 1e-9)
        new = self.done - self.start
        rate = new / el
        frac = self.done / self.total
        fill = int(round(frac * self.width))
        left = self.total - self.done
        eta = f"{left / rate:.1f} s" if rate > 0 and left > 0 else ("0 s" if left == 0 else "?")
        return (f"{self.label} {self.done}/{self.total} {100 * frac:5.1f}% "
                f"|{'#' * fill}{'-' * (self.width - fill)}| {rate:8.1f}/s  ETA {eta}")

    def plain(self) -> str:
        el = max(time.perf_counter() - self.t0, 1e-9)
        rate = (self.done - self.start) / el
        return (f"{self.label} {self.done}/{self.total} ({100 * self.done / self.total:.0f} %), "
                f"{rate:.1f}/s")

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        if not self.tty:
            tenth = int(10 * self.done / self.total)
            if tenth > self._tenth or (force and self.done > 0):
                self._tenth = tenth
                self.stream.write(self.plain() + "\n")
                self.stream.flush()
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1 and self.done < self.total:
            return
        self._last = now
        self.stream.write("\r" + self.line())
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
        elif self.enabled:
            self._draw()
