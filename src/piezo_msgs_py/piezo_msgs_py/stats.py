"""Counters the nodes report in /diagnostics: event rates and duration histograms."""
from __future__ import annotations

from collections.abc import Sequence
import time

import numpy as np


class RateMeter:
    """Counts events and reports the rate over the last report interval [1/s]."""

    def __init__(self) -> None:
        self.count = 0
        self._last_count = 0
        self._last_time = time.monotonic()

    def tick(self, n: int = 1) -> None:
        """Count ``n`` events (default one)."""
        self.count += n

    def rate(self) -> float:
        """Events per second since the previous call."""
        now = time.monotonic()
        dt = now - self._last_time
        r = (self.count - self._last_count) / dt if dt > 0 else 0.0
        self._last_count, self._last_time = self.count, now
        return r


class Histogram:
    """Durations in bins of ``resolution`` [s] up to ``limit`` [s] (beyond: one overflow
    bin), O(1) per sample: percentiles of a whole run without keeping the samples (the
    plant's period jitter and command lead, reported in /diagnostics at 1 Hz). One thread
    may :meth:`add` while another reads the percentiles (each from one pass over the bins)."""

    def __init__(self, limit: float = 0.05, resolution: float = 1e-6) -> None:
        self.resolution_us = resolution * 1e6
        self.bins = np.zeros(int(limit / resolution) + 1, dtype=np.int64)
        self._top = len(self.bins) - 1
        self.count = 0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        """Count one duration [s]."""
        us = seconds * 1e6
        i = int(us / self.resolution_us)
        self.bins[i if 0 <= i < self._top else (0 if i < 0 else self._top)] += 1
        self.count += 1
        if us > self.max:
            self.max = us

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """The q-th percentiles [us] (bin centres; nan if empty), one pass over the bins."""
        c = np.cumsum(self.bins)
        total = int(c[-1])  # not self.count: another thread may add while this sums the bins
        if total == 0:
            return [float('nan')] * len(qs)
        return [float((np.searchsorted(c, q / 100.0 * total) + 0.5) * self.resolution_us)
                for q in qs]

    def percentile(self, q: float) -> float:
        """The q-th percentile [us] (bin centre; nan if empty)."""
        return self.percentiles([q])[0]

    def summary(self, prefix: str) -> dict[str, str]:
        """``<prefix>_p50_us``, ``_p99_us``, ``_max_us`` and ``_samples`` as strings."""
        if self.count == 0:
            return {}
        p50, p99 = self.percentiles([50, 99])
        return {f'{prefix}_p50_us': f'{p50:.1f}', f'{prefix}_p99_us': f'{p99:.1f}',
                f'{prefix}_max_us': f'{self.max:.1f}', f'{prefix}_samples': str(self.count)}
