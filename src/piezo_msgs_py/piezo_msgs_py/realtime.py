"""Real-time timing of a fast loop: absolute deadlines, scheduling, and the lateness floor.

No ROS here. The stage node's fast loop (plant or device plus servo, one step per command
period) keeps time with a :class:`DeadlineClock`: period k is due at ``t0 + k Ts`` on the
monotonic clock (absolute deadlines: a late period does not shift the ones after it). The
spin loop (``runner.spin``) sleeps in the executor until ``spin_tail`` before the
deadline, then busy-waits the tail, so the step starts within a few microseconds of its
deadline when the process is scheduled. A step that starts more than half a period late is
a late period; when the loop falls more than ``max_lag`` behind (the process did not run for
that long), the periods in between are skipped and counted, and the clock re-anchors: the
stage time then lags the wall clock, which the real-time factor shows.

:func:`realtime_setup` freezes the garbage collector (everything allocated during start-up
is moved out of the collector's generations, so a collection in the loop has little to
scan), and asks for SCHED_FIFO and a CPU affinity for the calling thread where the process
may (one line saying what was applied or why not).

:func:`lateness_floor` is the same-run floor the benchmarks compare with: a bare Python loop
sleeping to absolute deadlines, no ROS.

:class:`StealMeter`: on a virtual machine the host can run other guests on our CPUs ("steal":
the guest is runnable but does not run), in bursts of tens of ms that no scheduling setting
inside the guest avoids. The benchmarks and the timing tests report the steal of their run,
so a deadline missed because the machine was not there is told apart from one the code
missed.
"""
from __future__ import annotations

from dataclasses import dataclass
import gc
import os
import time

import numpy as np

SPIN_TAIL_S = 1e-5
"""Busy-wait this long before each deadline [s] (the sleep before it is coarser). A
SCHED_FIFO thread sleeps without timer slack, so the tail is spent spinning: 0.1 ms of it
cost the stage's loop 70-80 us of CPU per 1 ms period, 30 us of it 17 % of the loop's
samples; at 10 us the period jitter p99 stayed 85-120 us (measurements, 2026-12-17)."""
MAX_LAG_PERIODS = 200
"""Behind by more than this many periods, the loop skips them instead of catching up."""


@dataclass
class LoopCounters:
    """What a :class:`DeadlineClock` counted since the start."""

    steps: int = 0
    late: int = 0
    skipped: int = 0
    max_late_s: float = 0.0


class DeadlineClock:
    """Absolute deadlines ``t0 + k period`` on ``time.monotonic``.

    Parameters
    ----------
    period : command period Ts [s]
    spin_tail : busy-wait before each deadline [s]
    max_lag : periods behind after which the clock skips ahead (re-anchors)
    """

    def __init__(self, period: float, spin_tail: float = SPIN_TAIL_S,
                 max_lag: int = MAX_LAG_PERIODS) -> None:
        if not period > 0.0:
            raise ValueError('period must be > 0')
        self.period = float(period)
        self.spin_tail = float(spin_tail)
        self.max_lag = int(max_lag)
        self.t0: float | None = None
        self.k = 0  # index of the next period due (clock periods, skipped ones included)
        self.counters = LoopCounters()
        self._wall0 = 0.0

    def start(self, t0: float | None = None) -> None:
        """Period 0 is due at ``t0`` (default now)."""
        self.t0 = time.monotonic() if t0 is None else t0
        self._wall0 = self.t0
        self.k = 0

    @property
    def running(self) -> bool:
        """True once started."""
        return self.t0 is not None

    def due(self, periods: int = 1) -> float | None:
        """Monotonic time the next ``periods`` periods are due: the deadline of the last of
        them (None before start)."""
        if self.t0 is None:
            return None
        return self.t0 + (self.k + periods - 1) * self.period

    def take(self, now: float | None = None, periods: int = 1) -> int:
        """The next ``periods`` periods (a block, stepped in one wake) start now: count
        them, all late if the wake is more than Ts/2 after the block's deadline (its last
        period's); returns how many clock periods were skipped before them (0 normally)."""
        now = time.monotonic() if now is None else now
        late = now - self.due(periods)
        skipped = 0
        if late > self.max_lag * self.period:  # did not run for long: skip, do not race
            skipped = int(late / self.period)
            self.k += skipped
            self.counters.skipped += skipped
            late = now - self.due(periods)
        c = self.counters
        c.steps += periods
        if late > 0.5 * self.period:
            c.late += periods
        c.max_late_s = max(c.max_late_s, late)
        self.k += periods
        return skipped

    def wall_periods(self, now: float | None = None) -> float:
        """Periods of wall time since the start."""
        if self.t0 is None:
            return 0.0
        now = time.monotonic() if now is None else now
        return (now - self._wall0) / self.period

    def wait(self) -> None:
        """Sleep, then busy-wait, until the next deadline (for loops without an executor)."""
        while not wait_until(self.due(), self.spin_tail):
            pass


def wait_until(due: float, spin_tail: float, max_sleep: float = 1.0) -> bool:
    """Wait for monotonic time ``due``: sleep until ``spin_tail`` before it (at most
    ``max_sleep`` at a time), then busy-wait the tail. False if it returned after a capped
    sleep, before ``due`` (the caller checks whether to stop, then waits again)."""
    rest = due - time.monotonic() - spin_tail
    if rest > max_sleep:
        time.sleep(max_sleep)
        return False
    if rest > 0:
        time.sleep(rest)
    while time.monotonic() < due:
        pass
    return True


def fifo_priority(priority: int) -> str:
    """Put the calling thread on SCHED_FIFO at ``priority`` (1..99); return what was done in
    a few words (a process that may not is said, not raised)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return f'SCHED_FIFO priority {priority}'
    except (OSError, AttributeError, ValueError) as exc:
        return f'SCHED_FIFO refused ({exc}), normal scheduling'


def executor_setup(loop_priority: int) -> str:
    """Put the calling thread (the executor serving a fast loop's inputs, in the loop's
    process) on SCHED_FIFO one priority below the loop; return what was done in a few words.

    The loop and the executor take the GIL in turn. On normal scheduling, another process
    preempts the executor while it holds the GIL, and the loop, though on SCHED_FIFO, waits
    for it: priority inversion through the GIL. One below the loop: the loop wins the CPU it
    is pinned to whenever both are ready. ``loop_priority`` <= 0: nothing done."""
    if loop_priority <= 0:
        return 'executor thread normal scheduling'
    return 'executor thread ' + fifo_priority(max(int(loop_priority) - 1, 1))


def realtime_setup(priority: int, cpu: int) -> str:
    """Prepare the calling thread for its fast loop; return one line saying what was done.

    Freezes the garbage collector (``gc.freeze``: start-up objects leave the collected
    generations). ``priority`` > 0: SCHED_FIFO at that priority (1..99); ``cpu`` >= 0: pin
    the thread to that CPU, -2: to the last CPU the process may use, -1: no pinning. Each
    that the process may not do is said, not raised.
    """
    freeze_startup()
    done = ['gc frozen']
    if priority > 0:
        done.append(fifo_priority(priority))
    if cpu == -2:
        try:
            cpu = max(os.sched_getaffinity(0))
        except (OSError, AttributeError):
            cpu = -1
    if cpu >= 0:
        try:
            if cpu >= (os.cpu_count() or 1):
                raise ValueError(f'no CPU {cpu} (this machine has {os.cpu_count()})')
            os.sched_setaffinity(0, {int(cpu)})
            done.append(f'pinned to CPU {cpu}')
        except (OSError, AttributeError, ValueError) as exc:
            done.append(f'affinity refused ({exc})')
    return ', '.join(done)


class GcPauses:
    """How long the garbage collector held this process: each collection timed through
    ``gc.callbacks`` (one per process, :func:`gc_pauses`). A full collection traverses every
    object the process holds; a node that loaded rclpy, numba's kernels and the model holds
    some 10^5 of them, and a collection of those held the GIL for 20 ms and more (see
    :func:`freeze_startup`)."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]  # per generation
        self.max_s = 0.0
        self.frozen = 0  # objects frozen by freeze_startup (counted once: a count walks them)
        self._t0 = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._t0 = time.perf_counter()
            return
        dt = time.perf_counter() - self._t0
        self.collections[min(int(info.get('generation', 0)), 2)] += 1
        if dt > self.max_s:
            self.max_s = dt

    def reset(self) -> None:
        """Forget the pauses so far (start-up's, :func:`freeze_startup`'s own collection)."""
        self.max_s = 0.0

    def values(self) -> dict[str, str]:
        """The diagnostics values: collections per generation, the longest pause [ms], the
        objects frozen at start-up (:func:`freeze_startup`)."""
        return {'gc_collections': '/'.join(str(n) for n in self.collections),
                'gc_pause_max_ms': f'{1e3 * self.max_s:.2f}',
                'gc_frozen_objects': str(self.frozen)}


_GC_PAUSES: GcPauses | None = None


def gc_pauses() -> GcPauses:
    """This process's :class:`GcPauses` (made on first call)."""
    global _GC_PAUSES
    if _GC_PAUSES is None:
        _GC_PAUSES = GcPauses()
    return _GC_PAUSES


def freeze_startup() -> None:
    """After a process built its nodes: collect once, then move every object alive into
    the permanent generation (``gc.freeze``). What start-up loaded (rclpy, numba's kernels,
    the model) is never traversed again, so a full collection walks only what was allocated
    since: the pauses of :class:`GcPauses` fall from tens of ms to well under one."""
    gc.collect()
    gc.freeze()
    pauses = gc_pauses()
    pauses.reset()  # the pauses of the running node, not of its start
    # counted here, once: gc.get_freeze_count() walks the permanent generation (0.35 ms per
    # 23500 objects), which held the GIL in every diagnostics report
    pauses.frozen = gc.get_freeze_count()


class StealMeter:
    """CPU time the hypervisor took from this machine since :meth:`start` (``/proc/stat``'s
    steal column, every CPU): :meth:`fraction` of the CPU time that passed. Where the
    kernel does not report it (not Linux), the fraction is NaN. Steal comes in bursts: with
    :meth:`sample` called now and then, ``max_burst_s`` is the largest between two calls."""

    def __init__(self) -> None:
        self.start()

    @staticmethod
    def read(path: str = '/proc/stat') -> float | None:
        """Steal of all CPUs since boot [s] (the 8th number of the ``cpu`` line, in clock
        ticks), or None."""
        try:
            with open(path) as f:
                fields = f.readline().split()
            return int(fields[8]) / os.sysconf('SC_CLK_TCK')
        except (OSError, IndexError, ValueError):
            return None

    def start(self) -> None:
        """Count from now."""
        self._t0, self._s0 = time.monotonic(), self.read()
        self._last = self._s0
        self.max_burst_s = 0.0

    def sample(self) -> None:
        """Note the steal since the last sample (or :meth:`start`): ``max_burst_s`` is the
        most CPU time [s, all CPUs] taken between two samples. Called every ~50 ms, it tells
        one burst that stalled the machine (the fraction spreads it over the run)."""
        now = self.read()
        if now is None or self._last is None:
            return
        self.max_burst_s = max(self.max_burst_s, now - self._last)
        self._last = now

    def fraction(self) -> float:
        """Steal since :meth:`start` over the CPU time of all CPUs meanwhile (0..1)."""
        s1, elapsed = self.read(), time.monotonic() - self._t0
        if s1 is None or self._s0 is None or elapsed <= 0.0:
            return float('nan')
        return (s1 - self._s0) / (elapsed * (os.cpu_count() or 1))


def lateness_floor(period: float = 1e-3, seconds: float = 5.0,
                   spin_tail: float = SPIN_TAIL_S) -> dict[str, float]:
    """A bare Python loop waking at absolute deadlines (sleep, then the spin tail), no ROS:
    how late each wake-up is. The floor this machine sets for any Python loop at ``period``.

    Returns ``lateness_p50_us``, ``lateness_p99_us``, ``lateness_p999_us``,
    ``late_half_period_fraction`` (late by more than Ts/2), ``cpu_steal_fraction`` (see
    :class:`StealMeter`) and ``samples``.
    """
    clock = DeadlineClock(period, spin_tail, max_lag=10**9)
    steal = StealMeter()
    n = int(seconds / period)
    late = np.empty(n)
    clock.start(time.monotonic() + period)
    for i in range(n):
        clock.wait()
        now = time.monotonic()
        late[i] = now - clock.due()
        clock.take(now)
    us = late * 1e6
    return dict(lateness_p50_us=float(np.percentile(us, 50)),
                lateness_p99_us=float(np.percentile(us, 99)),
                lateness_p999_us=float(np.percentile(us, 99.9)),
                late_half_period_fraction=float(np.mean(late > 0.5 * period)),
                cpu_steal_fraction=steal.fraction(), samples=n)
