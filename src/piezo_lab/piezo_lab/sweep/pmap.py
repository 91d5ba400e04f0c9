"""Where independent calls run: this process, a local Dask cluster, or a given Dask cluster.

:func:`point_map` returns a :class:`PointMap`, a map-like callable ``pmap(fn, iterable) ->
list`` (results in input order, as :func:`map`), plus :meth:`PointMap.completed` that yields
results as they finish. It is the one way the suite spreads work over processes: the sweeps
(:func:`piezo_lab.sweep.run_points`), the ``sr-sweep`` and, as ``workers=``, a global search
such as ``scipy.optimize.differential_evolution`` (scipy calls ``workers(func, iterable)``).

On Dask the scheduler reruns the tasks of a worker that died on another worker (a task that
has killed ``distributed.scheduler.allowed-failures`` workers, 3 by default, fails with
KilledWorker); the local cluster's nannies restart dead workers.
"""
from __future__ import annotations

from itertools import count
import logging
import os
from typing import Callable, Iterable, Iterator

Done = tuple  # (index, result or None, exception or None)


LOCAL_CLUSTER_CONFIG = {
    'distributed.worker.profile.enabled': False,
    'distributed.admin.tick.interval': '1s',
    'distributed.admin.system-monitor.interval': '5s',
    'distributed.worker.memory.monitor-interval': '1s',
}
"""Dask settings of the local clusters this module starts. They have no dashboard, so nobody
reads the workers' statistical profiler (it samples the task's stack every 10 ms) nor the
system monitor's series (every 0.5 s); the event loop's blocked-loop check (every 20 ms) and
the memory monitor (every 0.1 s) run less often. Each of those wakes the worker's event loop,
which takes the GIL from the point being computed: a point cost 1.30-1.40x its serial time in
one of 2 workers with Dask's defaults, 1.20-1.23x with these (docs/measurements.md). A cluster
given by address keeps its own settings."""


class PointMap:
    """Map ``fn`` over items in this process (``kind == 'serial'``) or on Dask workers.

    Use :func:`point_map` to make one; close it (or use it as a context manager) to stop a
    local cluster it started. ``fn`` and the items must pickle for Dask (a module-level
    function, ``functools.partial`` of one, or a picklable callable object).
    """

    def __init__(self, client=None, workers: int | None = None,
                 scheduler: str | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f'workers must be >= 1, got {workers!r}')
        self._client = client
        self._own: list = []  # what close() stops (a LocalCluster, a Client we made)
        self.scheduler = scheduler
        self.workers = workers or os.cpu_count() or 1
        self.kind = 'dask' if (client is not None or scheduler or self.workers > 1) else 'serial'
        self._keys = count()

    @property
    def client(self):
        """The Dask client (started on first use: a LocalCluster of ``workers`` processes
        with one thread each, or a connection to ``scheduler``)."""
        if self._client is None and self.kind == 'dask':
            from distributed import Client, LocalCluster
            if self.scheduler:
                self._client = Client(self.scheduler, timeout='10s')
            else:
                import dask
                with dask.config.set(LOCAL_CLUSTER_CONFIG):
                    cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           silence_logs=logging.ERROR)
                self._own.append(cluster)
                self._client = Client(cluster)
            self._own.insert(0, self._client)
        return self._client

    def n_workers(self) -> int:
        """Worker processes now serving this map (1 for serial)."""
        if self.kind == 'serial':
            return 1
        return len(self.client.scheduler_info(n_workers=-1)['workers'])

    def __call__(self, fn: Callable, iterable: Iterable) -> list:
        """``list(map(fn, iterable))``, computed where this map runs; the first exception
        raised by a call is raised here."""
        items = list(iterable)
        if self.kind == 'serial':
            return [fn(x) for x in items]
        tag = next(self._keys)
        futures = [self.client.submit(fn, x, key=f'pmap-{os.getpid()}-{tag}-{i}', pure=False)
                   for i, x in enumerate(items)]
        return self.client.gather(futures)

    def completed(self, fn: Callable, items: list, keys: list[str] | None = None
                  ) -> Iterator[Done]:
        """Yield ``(index, result, None)`` or ``(index, None, exception)`` for every item,
        as each finishes. ``keys`` (unique per item) name the Dask tasks, so the same point
        submitted twice to one cluster is computed once."""
        if self.kind == 'serial':
            for i, x in enumerate(items):
                try:
                    yield i, fn(x), None
                except Exception as exc:  # reported with its point
                    yield i, None, exc
            return
        from distributed import as_completed
        tag = next(self._keys)
        keys = keys or [f'pmap-{os.getpid()}-{tag}-{i}' for i in range(len(items))]
        futures = [self.client.submit(fn, x, key=k, pure=False) for x, k in zip(items, keys)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                yield i, fut.result(), None
            except Exception as exc:  # reported with its point
                yield i, None, exc
            fut.release()

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> process id (empty for serial)."""
        if self.kind == 'serial':
            return {}
        return self.client.run(os.getpid)

    def close(self) -> None:
        """Close the client and stop the local cluster this map started."""
        for thing in self._own:
            thing.close()
        self._own.clear()
        self._client = None

    def __enter__(self) -> 'PointMap':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> str:
        """One line: where the points run."""
        if self.kind == 'serial':
            return 'in this process'
        if self.scheduler:
            return f'on the Dask cluster at {self.scheduler}'
        if self._client is not None and not self._own:
            return 'on the given Dask client'
        return f'on a local Dask cluster of {self.workers} worker processes'


def point_map(client=None, workers: int | None = None, scheduler: str | None = None
              ) -> PointMap:
    """A map-like callable over processes: ``pmap(fn, iterable) -> list``.

    Parameters
    ----------
    client : a ``distributed.Client``: use its cluster (not closed by ``close()``)
    workers : with no client or scheduler, 1 runs every call in this process, N > 1 starts a
        local Dask cluster of N worker processes (one thread each) on first use; None: one
        per CPU
    scheduler : address of a running Dask scheduler (``tcp://host:8786``) to connect to

    The result is usable as ``scipy.optimize.differential_evolution(..., workers=pmap,
    updating='deferred')``: scipy calls ``pmap(func, iterable)`` and reads the results in
    order. The function and its arguments must pickle. Close it when done (``with
    point_map(workers=2) as pmap: ...``).
    """
    return PointMap(client=client, workers=workers, scheduler=scheduler)
