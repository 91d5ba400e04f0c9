"""Run independent closed-loop runs side by side, then serve them to the sequential code.

A lockstep run of the node graph is latency-bound (each period waits on a chain of DDS hops)
and pays a few seconds of process start and discovery, so independent runs overlap well even
on two cores. :class:`PrefetchRunner` has the runner signature: the experiment code calls it
as usual, and a run that :meth:`prefetch` already computed is returned from the cache. Each
concurrent graph gets its own ROS_DOMAIN_ID.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import sys
import threading
from typing import Callable

from piezo_controllers.closed_loop import RunResult

Job = tuple  # (stage_params, trajectory, controller, duration): frozen, hashable


class PrefetchRunner:
    """Cache of runs keyed by their inputs, filled ``workers`` at a time.

    Parameters
    ----------
    runner : the engine, ``runner(stage_params, trajectory, controller, duration, **kw)``
    workers : concurrent runs
    domain_ids : callable giving the keyword arguments of the i-th concurrent slot (for the
        ros engine: ``lambda i: {'domain_id': base + i}``); None passes nothing
    """

    def __init__(self, runner: Callable[..., RunResult], workers: int = 2,
                 slot_kwargs: Callable[[int], dict] | None = None) -> None:
        self.runner = runner
        self.workers = max(1, int(workers))
        self.slot_kwargs = slot_kwargs or (lambda i: {})
        self.cache: dict[Job, RunResult] = {}
        self._lock = threading.Lock()
        self._free = list(range(self.workers))
        self.attempts = 2
        self.failures: list[str] = []
        """Each failed attempt's first line (reported in the main job's report)."""

    def _run(self, job: Job) -> RunResult:
        with self._lock:
            slot = self._free.pop()
        try:
            for attempt in range(1, self.attempts + 1):
                try:
                    return self.runner(*job, **self.slot_kwargs(slot))
                except RuntimeError as exc:  # GraphFailed: a stalled or incomplete graph run
                    self.failures.append(str(exc).splitlines()[0])
                    print(f'piezo-lab: graph run failed (attempt {attempt} of '
                          f'{self.attempts}): {self.failures[-1]}', file=sys.stderr)
                    if attempt == self.attempts:
                        raise
        finally:
            with self._lock:
                self._free.append(slot)

    def prefetch(self, jobs, progress: Callable[[str], None] | None = None) -> None:
        """Compute every job not cached yet, ``workers`` at a time (duplicates once)."""
        todo = list(dict.fromkeys(j for j in jobs if j not in self.cache))
        if not todo:
            return
        done = 0
        with ThreadPoolExecutor(self.workers) as pool:
            for job, result in zip(todo, pool.map(self._run, todo)):
                self.cache[job] = result
                done += 1
                if progress:
                    progress(f'graph runs {done}/{len(todo)} done')

    def __call__(self, stage_params, trajectory, controller, duration) -> RunResult:
        """The runner interface: a cached run, or a new one now."""
        job = (stage_params, trajectory, controller, duration)
        if job not in self.cache:
            self.cache[job] = self._run(job)
        return self.cache[job]


def dry_jobs(fn: Callable[[Callable[..., RunResult]], object],
             cache: dict | None = None) -> list[Job]:
    """The runs ``fn(runner)`` asks for, found by calling it with a runner that returns the
    cached result where there is one (so choices made from earlier runs, like the best
    dither amplitude, are the real ones) and all-zero results otherwise (metrics of zeros
    are computed and thrown away)."""
    import numpy as np
    jobs: list[Job] = []
    cache = {} if cache is None else cache

    def fake(stage_params, trajectory, controller, duration) -> RunResult:
        job = (stage_params, trajectory, controller, duration)
        if job in cache:
            return cache[job]
        jobs.append(job)
        n = int(round(duration / stage_params.command_period))
        z = np.zeros((n, 2))
        return RunResult(t=np.arange(n) * stage_params.command_period, r=z, rd=z, y=z, x=z,
                         v=z, f_h=z, u=z, a=z, a_eff=z, e_t=z, counters={})
    fn(fake)
    return jobs
