"""Progress of the long jobs (a run's frames, a replay's frames, a suite's or a sweep's
runs) on stderr, with rate and ETA: a tqdm bar on a terminal, plain lines where
stderr is not one (a CI log, a file, a pipe), which a bar's carriage returns would
turn into one unreadable line.
"""

from __future__ import annotations

import sys
import time

#: a job shorter than this shows no progress at all, s
MIN_S = 2.0
#: plain lines (not a terminal): one every this many seconds, s
PLAIN_EVERY_S = 10.0


def eta(elapsed_s: float, done: int, total: int) -> str:
    """The time left at the mean rate so far, as H:MM:SS or M:SS ('?' before any)."""
    if done <= 0 or elapsed_s <= 0:
        return "?"
    left = max(0.0, elapsed_s / done * (total - done))
    m, s = divmod(int(round(left)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """``update(k)`` with the count done so far (absolute), ``close()`` at the end.

    On a terminal, a tqdm bar (count, rate, elapsed and ETA); elsewhere, a plain line
    every ``every_s`` seconds (``label: k/total unit (p %), r unit/s, ETA m:ss``) and
    one at the end if any was written. Nothing for jobs shorter than ``min_s``, nothing
    at all with ``quiet``."""

    def __init__(self, total: int, label: str, quiet: bool = False, unit: str = "frames",
                 stream=None, min_s: float = MIN_S, every_s: float = PLAIN_EVERY_S):
        self.total, self.label, self.quiet, self.unit = int(total), label, quiet, unit
        self.stream = sys.stderr if stream is None else stream
        self.min_s, self.every_s = min_s, every_s
        self.t0 = time.perf_counter()
        self.last = -float("inf")
        self.k = 0
        self.bar = None
        self.lines = 0
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):   # a closed or odd stream: no terminal
            self.tty = False

    def _bar(self):
        from tqdm import tqdm

        return tqdm(total=self.total, desc=self.label, unit=f" {self.unit}", file=self.stream,
                    leave=True, dynamic_ncols=True, initial=self.k,
                    bar_format="{desc} {bar} {n_fmt}/{total_fmt}{unit} "
                               "[{elapsed}, ETA {remaining}, {rate_fmt}]")

    def update(self, k: int) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        elapsed = now - self.t0
        if elapsed < self.min_s:
            self.k = k
            return
        if self.tty:
            if self.bar is None:
                self.bar = self._bar()
            self.bar.update(k - self.bar.n)
        elif now - self.last >= self.every_s:
            self.last = now
            self._line(k, elapsed)
        self.k = k

    def _line(self, k: int, elapsed: float) -> None:
        pct = 100.0 * k / max(self.total, 1)
        self.stream.write(f"{self.label}: {k}/{self.total} {self.unit} ({pct:.0f} %), "
                          f"{k / elapsed:.0f} {self.unit}/s, ETA "
                          f"{eta(elapsed, k, self.total)}\n")
        self.stream.flush()
        self.lines += 1

    def close(self) -> None:
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.close()
        elif self.lines:
            elapsed = time.perf_counter() - self.t0
            self.stream.write(f"{self.label}: {self.k}/{self.total} {self.unit} in "
                              f"{elapsed:.1f} s\n")
            self.stream.flush()
