"""A one-line progress bar on stderr: points done, rate and time left."""
from __future__ import annotations

import sys
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f'{s // 3600}h{s // 60 % 60:02d}m' if s >= 3600 else f'{s // 60}m{s % 60:02d}s'


class ProgressBar:
    """``[#####.....] 120/400 points, 3.2 points/s, 1m28s left``.

    ``done`` counts the points already in the store at the start; the rate is of the points
    computed by this run. On a terminal the line is redrawn in place; otherwise a line is
    written at most every ``every`` seconds and at the end.
    """

    def __init__(self, total: int, done: int = 0, label: str = 'sweep',
                 stream: TextIO | None = None, every: float = 5.0, width: int = 30) -> None:
        self.total, self.start_done, self.done = total, done, done
        self.label, self.every, self.width = label, every, width
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.t0 = time.monotonic()
        self._last = -1e9

    def line(self) -> str:
        """The bar as text."""
        frac = self.done / self.total if self.total else 1.0
        n = int(round(frac * self.width))
        bar = '#' * n + '.' * (self.width - n)
        elapsed = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 and new else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float('nan')
        tail = f', {_clock(left)} left' if rate > 0 and self.done < self.total else ''
        if self.done >= self.total:
            tail = f', {_clock(elapsed)}'
        return (f'{self.label} [{bar}] {self.done}/{self.total} points, {rate:.2f} points/s'
                + tail)

    def update(self, done: int | None = None) -> None:
        """Advance by one point (or to ``done``) and redraw when due."""
        self.done = self.done + 1 if done is None else done
        now = time.monotonic()
        final = self.done >= self.total
        if self.tty:
            self.stream.write('\r' + self.line() + ('\n' if final else ''))
            self.stream.flush()
        elif final or now - self._last >= self.every:
            self._last = now
            self.stream.write(self.line() + '\n')
            self.stream.flush()
