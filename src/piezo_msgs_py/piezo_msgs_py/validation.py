"""Input checks of every node, in one place (pure Python + numpy, no rclpy).

Each check returns ``(value, reason)``: the parsed arrays and None when the message is
acceptable, else None and a one-line reason. The nodes count a refusal in
``refused_inputs`` (and per reason in /diagnostics: ``last_refused_input``,
``refused.<topic>``), drop the message and keep their last good inputs, so the plant keeps its
last safe command.

What is refused (issue 5):

- joint names other than exactly ``topics.AXES`` (unknown, missing, reordered, duplicated);
- arrays of the wrong length, NaN or inf in any field the message carries;
- references (positions) beyond the stage's travel ``TRAVEL_M``; a feedback voltage or dither
  amplitude outside its physical range;
- stamps from the past or the far future: :class:`StampWindow` accepts period indices within
  ``[latest - behind, latest + ahead]`` of the newest accepted one, and follows a new time line
  only after ``resync_after`` consecutive out-of-window stamps that are consistent with each
  other, and then only forward (inputs back after an outage) or to a time line that starts
  near period 0 again (a restarted plant counts from 0): never back to an old time line, which
  is what a stale backlog looks like. In realtime (a window with a wall clock) "near period 0"
  also covers the time the clock input has been quiet: a plant restarted during that silence
  cannot have run longer, but its first stamps may reach a node late (discovery on a busy
  host, a consumer that itself followed late), well past period 0.

Apart from these refusals, realtime nodes drop (count, do not refuse) messages published more
than ``MAX_INPUT_AGE_S`` before they take them: the backlog a (re)started node finds in its
readers (see ``graph_node.GraphNode.expire_inputs``).

Messages are read by attribute (``msg.name``, ``msg.header.stamp.sec`` ...), so the tests pass
plain objects (``types.SimpleNamespace``) without ROS.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from .topics import AXES, MAX_SAMPLE_POINTS

TRAVEL_M = 150e-6
"""Stage travel +- [m] (the sensor's range; 100 V moves the stage about 180 um statically)."""
STATE_LIMIT_M = 10e-3
"""Largest |measured position| that is physically possible for this stage [m]."""
VOLTAGE_RANGE_V = 100.0
"""Largest |voltage| a controller may send (the amplifier's +-100 V) [V]."""
DITHER_MAX_M = 1e-3
"""Largest dither amplitude A_eff [m] (the feedforward's parameter range)."""
STAMP_AHEAD_S = 1.0
STAMP_BEHIND_S = 1.0
RESYNC_AFTER = 5
MAX_INPUT_AGE_S = 0.5
"""Realtime nodes drop inputs published longer ago than this when they take them
(``GraphNode.expire_inputs``): a backlog, not the graph's present. Half the stamp window, so
whatever is admitted lies well inside it."""

Result = tuple[Any, str | None]


def _names(names, field: str = 'name') -> str | None:
    try:
        names = [str(n) for n in names]
    except TypeError:
        return f'{field} is not a list'
    if names != list(AXES):
        return f'{field} must be {list(AXES)}, got {names[:4]!r}'
    return None


def axis_array(values, field: str, low: float = -math.inf, high: float = math.inf,
               required: bool = True) -> Result:
    """(2,) finite float64 array of ``values`` within [low, high]; empty allowed unless
    ``required`` (then the value is None)."""
    try:  # fast path, pure Python (numpy calls on 2 values cost more than the values)
        vals = list(values)
        if len(vals) == 2:
            x, y = float(vals[0]), float(vals[1])
            if (math.isfinite(x) and math.isfinite(y) and low <= x <= high
                    and low <= y <= high):
                return np.array((x, y)), None
    except (TypeError, ValueError):
        pass  # the general path below gives the reason
    try:
        v = np.asarray(list(values), dtype=np.float64)
    except (TypeError, ValueError):
        return None, f'{field} is not numeric'
    if v.size == 0 and not required:
        return None, None
    if v.shape != (len(AXES),):
        return None, f'{field} must have {len(AXES)} values, got {v.size}'
    if not np.all(np.isfinite(v)):
        return None, f'{field} must be finite, got {v.tolist()!r}'
    if np.any(v < low) or np.any(v > high):
        return None, f'{field} outside [{low:g}, {high:g}]: {v.tolist()!r}'
    return v, None


def check_stamp(stamp) -> str | None:
    """Why a builtin_interfaces/Time is malformed (negative, nanosec >= 1e9), or None."""
    try:
        sec, nsec = int(stamp.sec), int(stamp.nanosec)
    except (AttributeError, TypeError, ValueError):
        return 'stamp is not a Time'
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        return f'stamp invalid: sec={sec}, nanosec={nsec}'
    return None


def check_joint_state(msg, required: str, low: float = -math.inf,
                      high: float = math.inf) -> Result:
    """A JointState of the graph: names ``AXES``, ``required`` field (2 finite values within
    [low, high]); the other arrays empty or 2 finite values. Returns the required array."""
    reason = check_stamp(msg.header.stamp) or _names(msg.name)
    if reason:
        return None, reason
    out = None
    for field in ('position', 'velocity', 'effort'):
        if field == required:
            out, reason = axis_array(getattr(msg, field), field, low, high)
        else:
            _, reason = axis_array(getattr(msg, field), field, required=False)
        if reason:
            return None, reason
    return out, None


SAMPLE_CHECKS = {
    'state': ('position', -STATE_LIMIT_M, STATE_LIMIT_M),
    'command': ('effort', -math.inf, math.inf),
    'feedback_command': ('effort', -VOLTAGE_RANGE_V, VOLTAGE_RANGE_V),
    'dither_amplitude': ('position', 0.0, DITHER_MAX_M),
}
"""Per sample-block topic: the field its samples must carry and its range, the one
definition :func:`check_state`, :func:`check_command`, :func:`check_feedback`,
:func:`check_dither_amplitude` and :func:`sample_rows` judge by."""


def check_state(msg) -> Result:
    """``state``: measured positions, finite and within +-STATE_LIMIT_M (not the travel: a
    stage beyond its travel must still be measured to be brought back)."""
    return check_joint_state(msg, *SAMPLE_CHECKS['state'])


def check_command(msg) -> Result:
    """``command``: voltages, finite (the plant's CommandGuard clips the range, counted)."""
    return check_joint_state(msg, *SAMPLE_CHECKS['command'])


def check_feedback(msg) -> Result:
    """``feedback_command``: PID voltages within +-VOLTAGE_RANGE_V."""
    return check_joint_state(msg, *SAMPLE_CHECKS['feedback_command'])


def check_dither_amplitude(msg) -> Result:
    """``dither_amplitude``: A_eff in [0, DITHER_MAX_M]."""
    return check_joint_state(msg, *SAMPLE_CHECKS['dither_amplitude'])


def _duration_ns(d) -> int | None:
    try:
        sec, nsec = int(d.sec), int(d.nanosec)
    except (AttributeError, TypeError, ValueError):
        return None
    return sec * 1_000_000_000 + nsec if 0 <= nsec < 1_000_000_000 else None


def check_sample_block(msg) -> str | None:
    """Why a sample block (a JointTrajectory of a per-period topic, ``Topic.samples``) is
    refused whole, or None: no points or more than ``MAX_SAMPLE_POINTS``, a time_from_start
    malformed, negative or not strictly increasing, accelerations carried (the field is not
    part of a sample), a header stamp malformed. Each sample is then judged by its topic's
    own check."""
    reason = check_stamp(msg.header.stamp)
    if reason:
        return reason
    a = getattr(msg, 'arrays', None)
    if a is not None and 1 <= a.n <= MAX_SAMPLE_POINTS and not a.sizes[2]:
        # read in one struct call (cdr.PointArrays): the same checks on its numbers
        times = [s * 1_000_000_000 + ns for s, ns in zip(a.sec, a.nanosec)
                 if s >= 0 and ns < 1_000_000_000]
        if len(times) == a.n and all(b > t for t, b in zip(times, times[1:])):
            return None
    n = len(msg.points)
    if not 1 <= n <= MAX_SAMPLE_POINTS:
        return f'sample block of {n} points (1 .. {MAX_SAMPLE_POINTS})'
    last = -1
    for i, p in enumerate(msg.points):
        d = _duration_ns(p.time_from_start)
        if d is None:
            return f'point {i}: time_from_start malformed'
        if d <= last:
            return (f'point {i}: time_from_start {d * 1e-9:.9g} s not after the previous'
                    if i else 'point 0: time_from_start negative')
        last = d
        if len(p.accelerations):
            return f'point {i}: accelerations in a sample block'
    return None


_POINT_FIELD = {'position': 'positions', 'velocity': 'velocities', 'effort': 'effort'}


def sample_rows(block, required: str, low: float = -math.inf,
                high: float = math.inf) -> tuple[list[int], np.ndarray, list[str]]:
    """The samples of a sample block (already passed by :func:`check_sample_block`) that
    :func:`check_joint_state` (``required``, ``low``, ``high``) passes: their stamps [ns],
    their ``required`` values as an (m, 2) array, and the reasons of the others, in order.

    A block read in one struct call (``cdr.PointArrays``) whose samples all pass is judged
    as arrays, in a few numpy calls; any other sample by sample, as before."""
    h = block.header.stamp
    base = int(h.sec) * 1_000_000_000 + int(h.nanosec)
    a = getattr(block, 'arrays', None)
    if a is not None and list(block.joint_names) == list(AXES):
        sizes = dict(zip(('positions', 'velocities', 'accelerations', 'effort'), a.sizes))
        want = _POINT_FIELD[required]
        if (sizes[want] == 2 and not sizes['accelerations']
                and all(n in (0, 2) for n in sizes.values())
                and np.isfinite(a.array).all()):
            v = getattr(a, want)
            if low <= v.min() and v.max() <= high:
                return ([base + sec * 1_000_000_000 + nsec
                         for sec, nsec in zip(a.sec, a.nanosec)], v, [])
    from .cdr import samples_of
    stamps, values, reasons = [], [], []
    for m in samples_of(block):
        v, reason = check_joint_state(m, required, low, high)
        if reason:
            reasons.append(reason)
            continue
        stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
        values.append(v)
    return stamps, np.array(values, dtype=np.float64).reshape(-1, 2), reasons


MAX_REFERENCE_PERIODS = 100
"""Most command periods one ``reference`` message may carry (2 * 100 + 1 points)."""


def reference_periods(n_points: int) -> int:
    """Periods a ``reference`` message of ``n_points`` points carries (2B + 1 points: B)."""
    return max(1, (int(n_points) - 1) // 2)


def check_reference(msg, travel: float = TRAVEL_M, period: float | None = None) -> Result:
    """``reference``: names and 2B + 1 points (B = 1 .. ``MAX_REFERENCE_PERIODS`` periods)
    at time_from_start 0, Ts/2, Ts, 3 Ts/2, ..., B Ts (strictly increasing from 0; each within
    Ts/4 of i Ts/2 when ``period`` Ts is given), each with 2 finite positions within +-travel
    and 2 finite velocities and accelerations.

    Returns (r, rd, rdd), each (2B + 1, 2): the message's period m (t_k + m Ts, k from the
    stamp) uses rows 2m, 2m + 1, 2m + 2 (its start, middle and end; the end of one period is
    the start of the next).
    """
    reason = check_stamp(msg.header.stamp) or _names(msg.joint_names, 'joint_names')
    if reason:
        return None, reason
    arrays = _reference_arrays(getattr(msg, 'arrays', None), travel, period)
    if arrays is not None:
        return arrays, None
    points = list(msg.points)
    n = len(points)
    if n < 3 or n % 2 == 0 or n > 2 * MAX_REFERENCE_PERIODS + 1:
        return None, (f'reference must have 2B+1 points (3, 5, ... {2 * MAX_REFERENCE_PERIODS + 1}'
                      f': B = 1 .. {MAX_REFERENCE_PERIODS} periods), got {n}')
    out = {f: [] for f in ('positions', 'velocities', 'accelerations')}
    times = []
    for i, p in enumerate(points):
        for f in out:
            lim = travel if f == 'positions' else math.inf
            v, reason = axis_array(getattr(p, f), f'points[{i}].{f}', -lim, lim)
            if reason:
                return None, reason
            out[f].append(v)
        d = p.time_from_start
        times.append(int(d.sec) * 1_000_000_000 + int(d.nanosec))
    if times[0] < 0 or any(b <= a for a, b in zip(times, times[1:])):
        return None, f'time_from_start must increase from 0, got {times[:5]} ns'
    if period is not None:
        half = period * 5e8  # Ts/2 [ns]
        for i, t in enumerate(times):
            if abs(t - i * half) > half / 2:
                return None, (f'points[{i}].time_from_start is {t} ns, expected '
                              f'{i} * Ts/2 = {round(i * half)} ns')
    return tuple(np.array(out[f]) for f in out), None


def _reference_arrays(a, travel: float, period: float | None):
    """(r, rd, rdd) of a reference's points read as arrays (``cdr.PointArrays``) when they
    pass every check of :func:`check_reference` at once; None to judge point by point (which
    gives the reason)."""
    if a is None:
        return None
    n = a.n
    if (n < 3 or n % 2 == 0 or n > 2 * MAX_REFERENCE_PERIODS + 1
            or a.positions.shape[1] != 2 or a.velocities.shape[1] != 2
            or a.accelerations.shape[1] != 2):
        return None
    r, rd, rdd = a.positions, a.velocities, a.accelerations
    if not (np.all(np.abs(r) <= travel) and np.all(np.isfinite(rd))
            and np.all(np.isfinite(rdd))):
        return None
    times = np.array(a.sec, dtype=np.int64) * 1_000_000_000 + np.array(a.nanosec,
                                                                        dtype=np.int64)
    if times[0] < 0 or np.any(times[1:] <= times[:-1]):
        return None
    if period is not None:
        half = period * 5e8
        if np.any(np.abs(times - np.arange(n) * half) > half / 2):
            return None
    return np.ascontiguousarray(r), np.ascontiguousarray(rd), np.ascontiguousarray(rdd)


def reference_rows(arrays: tuple[np.ndarray, np.ndarray, np.ndarray]):
    """Yield ``(m, (r, rd, rdd))`` for each period m of a checked reference (each (3, 2):
    start, middle and end of the period t_k + m Ts)."""
    r, rd, rdd = arrays
    for m in range(reference_periods(len(r))):
        rows = slice(2 * m, 2 * m + 3)
        yield m, (r[rows], rd[rows], rdd[rows])


class StampWindow:
    """Accepts period indices near the newest accepted one (see the module docstring).

    Parameters
    ----------
    ahead, behind : accepted window [periods] around the newest accepted index
    resync_after : consecutive mutually consistent out-of-window indices that start a new
        time line (0: never)
    period : the input's period [s]; with ``wall_clock``, lets a new time line in the past
        start as late as the clock input has been quiet (see :meth:`restart_reach`)
    wall_clock : monotonic time [s] (realtime: ``time.monotonic``); None in lockstep, where
        time is the graph's own and a restart's stamps come from period 0 on
    """

    def __init__(self, ahead: int, behind: int, resync_after: int = RESYNC_AFTER,
                 period: float | None = None,
                 wall_clock: Callable[[], float] | None = None) -> None:
        self.ahead = int(ahead)
        self.behind = int(behind)
        self.resync_after = int(resync_after)
        self.period = period
        self.wall_clock = wall_clock if period else None
        self._clock_heard: float | None = None  # wall time of the last in-window clock stamp
        self.latest: int | None = None
        self.resyncs = 0
        self.joined: tuple[tuple[int, Any], ...] = ()
        """(index, payload) of the consistent out-of-window stamps that started the last new
        time line, the one that started it last: refused until then, their messages' payloads
        (``check(payload=...)``) can be used now instead of losing their periods."""
        self._candidates: list[tuple[int, Any]] = []

    @classmethod
    def for_period(cls, period: float, ahead_s: float = STAMP_AHEAD_S,
                   behind_s: float = STAMP_BEHIND_S,
                   realtime: bool = False) -> 'StampWindow':
        """Window of ``ahead_s`` / ``behind_s`` seconds at command period ``period``;
        ``realtime``: on ``time.monotonic``, so a restarted plant's line may start as late as
        the old one went quiet (see the class)."""
        return cls(max(10, math.ceil(ahead_s / period)), max(10, math.ceil(behind_s / period)),
                   period=period, wall_clock=time.monotonic if realtime else None)

    def restart_reach(self) -> int:
        """The latest period a restarted clock input's new time line may start at: ``ahead``
        (it counts from 0; its first stamps may be that far ahead, as references are), plus,
        with a wall clock, the periods of wall time since the clock input's last stamp inside
        the window: the plant cannot have run longer than its old line has been quiet. While
        the old line goes on the reach stays about ``ahead``, so a stale backlog of it never
        starts one; realtime nodes also drop such a backlog by its age (``MAX_INPUT_AGE_S``)."""
        if self.wall_clock is None or self._clock_heard is None:
            return self.ahead
        quiet = max(0.0, self.wall_clock() - self._clock_heard)
        return self.ahead + int(quiet / self.period)

    @property
    def span(self) -> int:
        """Periods the window covers, twice: a node keeps at most this many pending
        periods of any input (see :func:`prune_periods`)."""
        return 2 * (self.ahead + self.behind)

    def already_used(self, k: int, last_used: int, periods: int = 1) -> bool:
        """True if periods ``k`` .. ``k + periods - 1`` are inside the window's past and not
        after ``last_used`` (the node's last computed period): a stale duplicate a node may
        drop without parsing it. Out-of-window stamps are not: they must be refused or start
        a new time line."""
        return (self.latest is not None
                and self.latest - self.behind <= k and k + periods - 1 <= last_used)

    def too_old(self, k: int, clock: bool = True) -> bool:
        """True if :meth:`check` would refuse stamp period ``k`` whatever its message
        carries, as before the window, and ``k`` cannot count toward a new time line
        (``clock``: a past stamp may only if a restart's run of ``resync_after`` stamps,
        each within ``ahead`` of the one before, starting near period 0, can reach it): a
        node may drop it unparsed, as a stale duplicate. A flood of old messages (a
        badly late backlog, a replayed bag) then costs no more than one of duplicates."""
        if self.latest is None or k >= self.latest - self.behind:
            return False
        return (not (clock and self.resync_after)
                or k > self.restart_reach() + (self.resync_after - 1) * self.ahead)

    def stale(self, k: int, last_used: int, periods: int = 1, clock: bool = True) -> bool:
        """A message of periods ``k`` .. ``k + periods - 1`` a node drops unparsed (counted
        as stale): :meth:`already_used` or :meth:`too_old`."""
        return self.already_used(k, last_used, periods) or self.too_old(k, clock)

    def check(self, k: int, clock: bool = True,
              payload: Any = None) -> tuple[bool, str | None, bool]:
        """Judge period index ``k``: (accepted, reason if refused, True if this started a
        new time line). ``payload``: what the message carried, kept while ``k`` counts
        toward a new time line (see ``joined``).

        ``clock``: ``k`` is of the node's clock input (``state``; the feedforward, which has
        no state, follows ``reference``), which alone may start a new time line. Other
        inputs are only judged against the window: after a plant restart, the old time line's
        messages still in flight from nodes that have not followed yet must not pull the
        node back, nor interrupt the clock's run of consistent stamps."""
        if self.latest is None or self.latest - self.behind <= k <= self.latest + self.ahead:
            if clock:
                self._candidates.clear()
                if self.wall_clock is not None:
                    self._clock_heard = self.wall_clock()
            self.latest = k if self.latest is None else max(self.latest, k)
            return True, None, False
        if not clock:
            return False, self._outside(k), False
        c = self._candidates
        if c and not (c[-1][0] < k <= c[-1][0] + self.ahead):
            c.clear()
        c.append((k, payload))
        del c[:-max(1, self.resync_after)]  # only the last few count
        # a new time line ahead (inputs back after an outage), or one that starts again
        # near period 0 (a restarted plant); never back to an old one (a stale backlog)
        if (self.resync_after and len(c) >= self.resync_after
                and (k > self.latest or c[0][0] <= self.restart_reach())):
            self.latest = k
            if self.wall_clock is not None:
                self._clock_heard = self.wall_clock()
            self.resyncs += 1
            self.joined = tuple(c)
            c.clear()
            return True, None, True
        return False, self._outside(k), False

    def _outside(self, k: int) -> str:
        where = 'future' if k > self.latest else 'past'
        return (f'stamp period {k} in the {where} of the newest {self.latest} '
                f'(window -{self.behind}/+{self.ahead})')


def prune_periods(stores, k_min: int) -> int:
    """Delete the periods before ``k_min`` from every dict in ``stores`` (period k ->
    pending input); return how many distinct periods went. A node whose partner input
    stopped (its publisher is down) keeps its memory bounded with this."""
    old = {k for store in stores for k in store if k < k_min}
    for store in stores:
        for k in old:
            store.pop(k, None)
    return len(old)

