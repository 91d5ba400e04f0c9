"""Run a list of points through a :class:`~piezo_lab.sweep.pmap.PointMap`, storing each as it
finishes and computing only what the store lacks."""
from __future__ import annotations

from dataclasses import dataclass, field
import time
from typing import Callable

from .pmap import PointMap
from .point import evaluate, point_hash
from .store import Store

OnPoint = Callable[[int, int, dict], None]
"""``on_point(done, total, record)``: once at the start (record None) and after each point
(None for a failed one); ``done`` counts the stored points too."""


@dataclass
class SweepResult:
    """Records in point order (None for a point that failed), and what happened."""

    records: list
    computed: int = 0
    reused: int = 0
    failures: list = field(default_factory=list)
    """``(point index, one line)`` of every point whose run raised."""
    seconds: float = 0.0

    def raise_failures(self) -> None:
        """Raise RuntimeError naming the first failed point, if any."""
        if self.failures:
            i, line = self.failures[0]
            raise RuntimeError(f'{len(self.failures)} point(s) failed; point {i}: {line}')


def run_points(points: list[dict], fn: Callable[[dict], dict] = evaluate,
               pmap: PointMap | None = None, store: Store | None = None,
               on_point: OnPoint | None = None) -> SweepResult:
    """Evaluate ``fn(point)`` for every point whose hash ``store`` lacks, on ``pmap``
    (default: this process); store each record as it comes in. Points with the same inputs
    run once. The records do not depend on ``pmap``, the number of its workers or the order
    in which they finish: each is a function of its point alone.
    """
    t0 = time.perf_counter()
    pmap = pmap or PointMap(workers=1)
    keys = [point_hash(p) for p in points]
    have = {}
    if store is not None:
        stored = store.keys()
        have = {k: store.get(k) for k in set(keys) & stored}
        have = {k: r for k, r in have.items() if r is not None}
    todo = list(dict.fromkeys(k for k in keys if k not in have))
    first = {k: keys.index(k) for k in todo}
    result = SweepResult(records=[None] * len(points), reused=len(keys) - sum(
        keys.count(k) for k in todo))
    done = len(points) - sum(keys.count(k) for k in todo)
    for i, k in enumerate(keys):
        if k in have:
            result.records[i] = have[k]
    if on_point is not None:
        on_point(done, len(points), None)
    items = [points[first[k]] for k in todo]
    for j, record, exc in pmap.completed(fn, items, keys=[f'point-{k}' for k in todo]):
        k = todo[j]
        where = [i for i, kk in enumerate(keys) if kk == k]
        if exc is not None:
            line = f'{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ""}'
            result.failures.append((where[0], line))
        else:
            if store is not None:
                store.put({n: v for n, v in record.items() if n != 'runs'})
            for i in where:
                result.records[i] = record
            result.computed += 1
        done += len(where)
        if on_point is not None:
            on_point(done, len(points), record if exc is None else None)
    result.seconds = time.perf_counter() - t0
    return result
