"""What every node of the graph shares: period stamps, message packing, diagnostics, main.

Period stamps: every message of one command period k carries the stamp t_k = k Ts as an
exact integer number of nanoseconds (``k * period_ns``), in both modes (it is plant time,
not wall time). A consumer turns a stamp back into k with :meth:`Periods.index` and takes
t_k = k * Ts in float64 from k, never from the stamp, so every node computes with the same
t_k as the batch loop (``numpy.arange(n) * Ts``).

Diagnostics: :class:`GraphNode` publishes one ``diagnostic_msgs/DiagnosticStatus`` named
``piezo/<node>`` on /diagnostics every ``diagnostics_period`` seconds of wall time (steady
clock, so it keeps reporting when sim time stalls), with the node's counters.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
import faulthandler
import signal
import struct
import time
from typing import Any

import numpy as np

from . import topics as tp


class Periods:
    """Conversion between period index k, stamps and t_k for period ``period`` [s]."""

    def __init__(self, period: float) -> None:
        if not period > 0.0:
            raise ValueError('period must be > 0')
        self.period = float(period)
        self.period_ns = int(round(period * 1e9))
        if self.period_ns <= 0:
            raise ValueError('period must be at least 1 ns')

    def t(self, k: int) -> float:
        """Return t_k = k Ts [s] (float64, as the batch loop computes it)."""
        return float(np.float64(k) * self.period)

    def stamp(self, k: int):
        """Return the builtin_interfaces/Time of period k."""
        from builtin_interfaces.msg import Time
        ns = int(k) * self.period_ns
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def index(self, stamp) -> int:
        """Return the period index k of a stamp (nearest period)."""
        return self.index_ns(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))

    def index_ns(self, ns: int) -> int:
        """Return the period index k of a time in nanoseconds (nearest period)."""
        return (ns + self.period_ns // 2) // self.period_ns


_CDR_STAMP = struct.Struct('<iI')  # header.stamp (sec, nanosec) after the 4-byte CDR_LE header


def raw_stamp_ns(buf: bytes) -> int | None:
    """header.stamp [ns] of serialized JointState/JointTrajectory bytes, without parsing the
    rest (None unless CDR little endian and long enough)."""
    if len(buf) < 12 or bytes(buf[:2]) != b'\x00\x01':
        return None
    sec, nsec = _CDR_STAMP.unpack_from(buf, 4)
    return sec * 1_000_000_000 + nsec


def joint_state(stamp, position: Sequence[float] = (), velocity: Sequence[float] = (),
                effort: Sequence[float] = ()):
    """Return a sensor_msgs/JointState for the axes ``topics.AXES`` (float64 unchanged)."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(tp.AXES)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def joint_state_bytes(stamp, position: Sequence[float] = (), velocity: Sequence[float] = (),
                      effort: Sequence[float] = ()) -> bytes:
    """:func:`joint_state` serialized (:mod:`piezo_msgs_py.cdr`; publish it as raw bytes)."""
    from .cdr import joint_state_bytes as pack
    return pack(stamp.sec, stamp.nanosec, tp.AXES, position, velocity, effort)


def trajectory_bytes(stamp, times: Sequence[float], r: np.ndarray, rd: np.ndarray,
                     rdd: np.ndarray) -> bytes:
    """:func:`trajectory_msg` serialized (:mod:`piezo_msgs_py.cdr`)."""
    from .cdr import trajectory_bytes as pack
    points = []
    for j, dt in enumerate(times):
        ns = int(round(dt * 1e9))
        points.append((r[j], rd[j], rdd[j], (ns // 1_000_000_000, ns % 1_000_000_000)))
    return pack(stamp.sec, stamp.nanosec, tp.AXES, points)


def _parsers() -> dict:
    from .cdr import parse_joint_state, parse_trajectory
    return {'sensor_msgs/msg/JointState': parse_joint_state,
            'trajectory_msgs/msg/JointTrajectory': parse_trajectory}


_PARSERS = _parsers()


def axis_values(msg, name: str) -> np.ndarray | None:
    """Return ``msg.<name>`` as a (2,) float64 array, or None if it is not two finite values."""
    v = np.asarray(getattr(msg, name), dtype=np.float64)
    if v.shape != (len(tp.AXES),) or not np.all(np.isfinite(v)):
        return None
    return v


def trajectory_msg(stamp, times: Sequence[float], r: np.ndarray, rd: np.ndarray,
                   rdd: np.ndarray):
    """Return a trajectory_msgs/JointTrajectory with one point per row of r, rd, rdd (3, 2)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory()
    msg.header.stamp = stamp
    msg.joint_names = list(tp.AXES)
    for j, dt in enumerate(times):
        ns = int(round(dt * 1e9))
        p = JointTrajectoryPoint()
        p.positions = [float(v) for v in r[j]]
        p.velocities = [float(v) for v in rd[j]]
        p.accelerations = [float(v) for v in rdd[j]]
        p.time_from_start = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        msg.points.append(p)
    return msg


def trajectory_arrays(msg) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Return (r, rd, rdd), each (3, 2), of a reference message, or None if malformed."""
    if list(msg.joint_names) != list(tp.AXES) or len(msg.points) != 3:
        return None
    try:
        out = tuple(np.array([list(getattr(p, f)) for p in msg.points], dtype=np.float64)
                    for f in ('positions', 'velocities', 'accelerations'))
    except ValueError:
        return None
    if any(a.shape != (3, 2) or not np.all(np.isfinite(a)) for a in out):
        return None
    return out


class RateMeter:
    """Counts events and reports the rate over the last report interval [1/s]."""

    def __init__(self) -> None:
        self.count = 0
        self._last_count = 0
        self._last_time = time.monotonic()

    def tick(self) -> None:
        """Count one event."""
        self.count += 1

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
    plant's period jitter and command lead, reported in /diagnostics at 1 Hz)."""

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
        if self.count == 0:
            return [float('nan')] * len(qs)
        c = np.cumsum(self.bins)
        return [float((np.searchsorted(c, q / 100.0 * self.count) + 0.5) * self.resolution_us)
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


def _node_base():
    from rclpy.node import Node
    return Node


class GraphNode(_node_base()):
    """rclpy Node with the suite's diagnostics and common counters.

    Subclasses fill ``self.counters`` (name -> int) and may override :meth:`health` to add
    values or raise the level. ``self.params`` (a :class:`piezo_msgs_py.params.ParameterSet`)
    contributes ``parameter_refusals``.
    """

    def __init__(self, name: str, diagnostics_period: float = 1.0, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        from rclpy.clock import Clock, ClockType
        self.counters: dict[str, int] = {'refused_inputs': 0, 'deadline_misses': 0,
                                         'clipped_commands': 0}
        self.periods_done = RateMeter()
        self.params = None
        self.refused_by_topic: dict[str, int] = {}
        self.last_refused_input = ''
        self._reader = None  # hidden node of the polled subscriptions, made on first use
        self.max_input_age_ns: int | None = None  # see expire_inputs
        self._diag_pub = self.create_publisher(tp.message_type(tp.DIAGNOSTICS),
                                               tp.DIAGNOSTICS.name,
                                               tp.qos_profile(tp.DIAGNOSTICS))
        self._diag_timer = self.create_timer(diagnostics_period, self.publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def refuse(self, topic: str, reason: str) -> None:
        """Count a refused input message (``piezo_msgs_py.validation``); it is dropped."""
        self.counters['refused_inputs'] += 1
        self.refused_by_topic[topic] = self.refused_by_topic.get(topic, 0) + 1
        self.last_refused_input = f'{topic}: {reason}'
        self.get_logger().warning(f'refused {topic}: {reason}', throttle_duration_sec=1.0)

    def log_time_line(self, k: int) -> None:
        """Log that the node follows a new time line from period ``k``
        (``StampWindow.check`` returned resync)."""
        self.get_logger().warning(f'new time line at period {k} (a restarted plant, or '
                                  'inputs back after an outage)')

    def health(self) -> tuple[int, str, dict[str, Any]]:
        """Return (level 0 OK / 1 WARN / 2 ERROR, message, extra key -> value)."""
        return 0, 'ok', {}

    def diagnostic_status(self):
        """Return this node's DiagnosticStatus now (also resets the rate window)."""
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
        level, message, extra = self.health()
        values = {'rate_hz': f'{self.periods_done.rate():.1f}',
                  'periods': str(self.periods_done.count)}
        values.update({k: str(v) for k, v in self.counters.items()})
        if self.params is not None:
            values['parameter_refusals'] = str(self.params.refusals)
            if self.params.last_refusal:
                values['last_parameter_refusal'] = self.params.last_refusal
        values.update({f'refused.{t}': str(n) for t, n in self.refused_by_topic.items()})
        if self.last_refused_input:
            values['last_refused_input'] = self.last_refused_input
        values.update({k: str(v) for k, v in extra.items()})
        if level == 0 and any(int(values[k]) for k in ('deadline_misses', 'refused_inputs')):
            level, message = 1, 'late or refused inputs (see values)'
        st = DiagnosticStatus(level=bytes([level]), name=f'piezo/{self.get_name()}',
                              message=message, hardware_id='piezo_stage')
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return st

    def publish_diagnostics(self) -> None:
        """Publish the DiagnosticArray (timer callback)."""
        from diagnostic_msgs.msg import DiagnosticArray
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._diag_pub.publish(msg)

    def expire_inputs(self, on: bool, max_age: float | None = None) -> None:
        """Drop polled inputs (:meth:`polled_sub`) older than ``max_age`` seconds (default
        ``validation.MAX_INPUT_AGE_S``) when taken, before anything is parsed, counted in
        ``expired_inputs``; age = now - the publisher's source timestamp (one system clock).
        Executor-driven subscriptions (:meth:`topic_sub`) get no message info from the
        EventsExecutor; their stale backlog is refused by :class:`StampWindow` instead.

        For realtime nodes: a node that starts (or restarts) while the graph runs finds a
        backlog in its readers, made while it built itself, and its inputs would start on a
        stale time line (whose periods the plant has long applied). Not for lockstep, where
        the plant's clock, not the wall clock, says what is current."""
        from .validation import MAX_INPUT_AGE_S
        self.counters.setdefault('expired_inputs', 0)
        age = MAX_INPUT_AGE_S if max_age is None else max_age
        self.max_input_age_ns = int(age * 1e9) if on else None

    def topic_pub(self, topic: tp.Topic):
        """Create the publisher of a contract topic."""
        return self.create_publisher(tp.message_type(topic), topic.name, tp.qos_profile(topic))

    def topic_sub(self, topic: tp.Topic, callback: Callable, depth: int | None = None,
                  skip: Callable[[int, int], bool] | None = None):
        """Create a subscription to a contract topic (``depth``: default the contract's, 1000
        for control topics: a node that falls behind in a burst loses nothing below that).

        JointState and JointTrajectory topics are taken as serialized bytes and parsed by
        :mod:`piezo_msgs_py.cdr` (the callback gets a light view with the same fields).
        ``skip(stamp_ns, periods)``, if given, sees the stamp and how many periods the message
        spans (1; B for a JointTrajectory of 2B + 1 points) before anything is parsed; when it
        returns True the message is dropped there and counted in ``stale_inputs`` (a flood of
        stale duplicates then costs little more than the middleware's delivery)."""
        parse = _PARSERS.get(topic.type)
        if parse is None:
            return self.create_subscription(tp.message_type(topic), topic.name, callback,
                                            tp.qos_profile(topic, depth))
        on_raw = self._raw_handler(parse, callback, skip)
        # one argument: the EventsExecutor cannot pass the message info (SystemError)
        return self.create_subscription(tp.message_type(topic), topic.name,
                                        lambda buf: on_raw(buf, None),
                                        tp.qos_profile(topic, depth), raw=True)

    def polled_sub(self, topic: tp.Topic, callback: Callable, period: float | None = None,
                   skip: Callable[[int, int], bool] | None = None,
                   receive_time: bool = False) -> 'PolledSubscription':
        """A subscription to a JointState/JointTrajectory contract topic that no executor
        wakes for: :meth:`PolledSubscription.poll` takes every waiting message and calls
        ``callback`` on each as :meth:`topic_sub` does (``receive_time``: also the
        middleware's receive time [ns, system clock]). ``period`` [s]: a steady timer polls it;
        None: the node polls it itself (the plant, at its period boundary).

        The subscription lives on a hidden reader node (``_<name>_reader``, no global
        arguments) under the topic name this node resolves, remappings included. One wake-up
        per poll instead of one per message: per message, rclpy's executor costs more than
        everything the node does with it."""
        from rclpy.clock import Clock, ClockType
        parse = _PARSERS[topic.type]
        if self._reader is None:
            import rclpy
            self._reader = rclpy.create_node(
                f'_{self.get_name()}_reader', namespace=self.get_namespace(),
                context=self.context, use_global_arguments=False,
                start_parameter_services=False, enable_rosout=False)
        sub = self._reader.create_subscription(
            tp.message_type(topic), self.resolve_topic_name(topic.name), _never_called,
            tp.qos_profile(topic), raw=True)
        polled = PolledSubscription(sub, self._raw_handler(parse, callback, skip, receive_time))
        if period is not None:
            self.create_timer(period, polled.poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        return polled

    def _raw_handler(self, parse: Callable, callback: Callable,
                     skip: Callable[[int, int], bool] | None, receive_time: bool = False):
        if skip is not None:
            self.counters.setdefault('stale_inputs', 0)
        from .cdr import parse_trajectory, raw_point_count
        from .validation import reference_periods
        trajectory = parse is parse_trajectory

        def on_raw(buf: bytes, info: dict | None) -> bool:
            """Handle one message; False if it was dropped unparsed."""
            if self.max_input_age_ns is not None and info:
                src = info.get('source_timestamp', 0)
                if src and time.time_ns() - src > self.max_input_age_ns:
                    self.counters['expired_inputs'] += 1
                    return False
            if skip is not None:
                ns = raw_stamp_ns(buf)
                n = 1
                if trajectory:
                    points = raw_point_count(buf)
                    n = reference_periods(points) if points else 1
                if ns is not None and skip(ns, n):
                    self.counters['stale_inputs'] += 1
                    return False
            if receive_time:
                out = callback(parse(buf), (info or {}).get('received_timestamp',
                                                             time.time_ns()))
            else:
                out = callback(parse(buf))
            return out is not False  # a callback returns False for a message it dropped
        return on_raw

    def destroy_node(self) -> None:
        """Destroy the hidden reader node too."""
        if self._reader is not None:
            self._reader.destroy_node()
            self._reader = None
        super().destroy_node()


def _never_called(*_args: Any) -> None:
    """Callback of the polled subscriptions (their node is never spun)."""


class PolledSubscription:
    """A subscription taken from by :meth:`poll` (see :meth:`GraphNode.polled_sub`)."""

    def __init__(self, sub, on_raw: Callable) -> None:
        self.sub = sub
        self.on_raw = on_raw

    def poll(self, limit: int = 1000) -> int:
        """Take waiting messages in order and handle each, until ``limit`` were handled (a
        message dropped, unparsed as stale or expired or by the callback returning False,
        does not count: a flood of those is taken in full) or none is left; returns how many
        were taken."""
        from rclpy.exceptions import InvalidHandle
        taken = handled = 0
        while handled < limit:
            try:
                with self.sub.handle:
                    t = self.sub.handle.take_message(self.sub.msg_type, True)
            except InvalidHandle:
                return taken  # destroyed while shutting down
            if t is None:
                break
            taken += 1
            handled += bool(self.on_raw(*t))
        return taken

    def get_publisher_count(self) -> int:
        """Publishers matched to this subscription."""
        return self.sub.get_publisher_count()


def interrupt_on_signals() -> None:
    """Until the node spins: SIGINT and SIGTERM raise KeyboardInterrupt (caught in main).

    The nodes call ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``:
    rclpy's own handlers shut the context down from inside the signal, so a callback running
    at that moment (a timer publishing) fails with "publisher's context is invalid" and the
    node exits with a traceback.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.default_int_handler)


STOP_DUMP_S = 4.0
"""A node still stopping after this many seconds dumps its threads' stacks to stderr."""
TEARDOWN_HANG_MARK = 'in bounded_teardown'
"""Text of a stack dump (stderr) whose main thread hung in the middleware's teardown."""
TEARDOWN_LIMIT_S = 5.0
"""Longest wait for the middleware's teardown (``destroy_node``, ``rclpy.shutdown``) once a
node's own work has stopped (see :func:`bounded_teardown`)."""


def bounded_teardown(teardown: Callable[[], None], limit: float, who: str) -> None:
    """Call ``teardown``; if it has not returned after ``limit`` seconds, say so on stderr
    and end the process with status 0; if even that cannot run (the teardown holds the GIL),
    faulthandler dumps every thread's stack and ends it with status 1 half a second later.

    For the last step of a stop, after every ``on_exit`` (the recorder has closed its bag):
    rarely (about 1 stop in 100 to 300 here) ``Node.destroy_node`` never returned, inside
    rclpy's C++ with the GIL held (a Python timer could not run), and a node that ignores
    Ctrl-C is worse than one whose middleware is left to the kernel to clean up. A stack dump
    whose main thread is in ``bounded_teardown`` is how :class:`Graph` tells such a hang from
    a crash (``TEARDOWN_HANG_MARK``)."""
    import os
    import sys
    import threading

    def _give_up() -> None:
        print(f'{who}: the middleware did not finish tearing down within {limit:g} s after '
              'the node stopped; exiting without it', file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)

    faulthandler.dump_traceback_later(limit + 0.5, exit=True)  # needs no GIL
    timer = threading.Timer(limit, _give_up)
    timer.daemon = True
    timer.start()
    try:
        teardown()
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()

EXECUTOR_ENV = 'PIEZO_EXECUTOR'
"""Environment variable choosing the nodes' executor: 'events' (default) or 'single'."""


def make_executor(context=None):
    """The executor the graph's nodes spin: rclpy's EventsExecutor (C++ event queue: no wait
    set rebuilt over every entity per callback; half the per-hop cost of the
    SingleThreadedExecutor measured here), or the SingleThreadedExecutor when
    ``$PIEZO_EXECUTOR=single``. The EventsExecutor of Jazzy refuses guard conditions, so the
    nodes stop through :func:`spin`'s flag."""
    import os
    if os.environ.get(EXECUTOR_ENV, 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin(nodes, poll: float = 0.1, executor: Callable[[Any], Any] | None = None) -> None:
    """Spin ``nodes`` (one node or a list of nodes of one context) on one
    ``executor(context=...)`` (default :func:`make_executor`) until SIGINT or SIGTERM (or
    shutdown).

    The signal handler only sets a flag; the loop checks it between ``spin_once`` calls
    (at most ``poll`` seconds apart when idle), so a callback is never interrupted and never
    runs on a context shut down under it (rclpy's own handlers do that: a timer then fails
    with "context is invalid"). No busy wait: ``spin_once`` sleeps in the executor until an
    event or the timeout.
    """
    import rclpy
    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    context = nodes[0].context
    stop: list[int] = []

    def _on_signal(signum: int, frame: Any) -> None:
        ignore_signals()
        stop.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    exe = (executor or make_executor)(context=context)
    for node in nodes:
        exe.add_node(node)
    # a node that owns a fast loop (the stage) keeps its pace on absolute deadlines: alone in
    # its process, on a thread of its own (:func:`run_fast_loop`; the executor serves the
    # rest); composed with other nodes, between their callbacks on this thread (they hold
    # the GIL for whole callbacks: a second thread would wait for it)
    loops = [n.fast_loop for n in nodes if getattr(n, 'fast_loop', None) is not None]
    loop = loops[0] if loops and len(nodes) > 1 else None
    fast = None
    if loops and loop is None:
        import sys
        import threading
        sys.setswitchinterval(FAST_SWITCH_INTERVAL_S)
        fast = threading.Thread(target=run_fast_loop, args=(loops[0], stop),
                                name='fast_loop', daemon=True)
        fast.start()
    if loop is not None:
        loop.prepare()
    try:
        while not stop and rclpy.ok(context=context):
            due = loop.due() if loop is not None else None
            if due is None:
                exe.spin_once(timeout_sec=poll)
                if fast is not None and not fast.is_alive():
                    break  # the fast loop failed: its traceback is on stderr
                continue
            rest = due - time.monotonic() - loop.spin_tail
            if rest > 0:
                exe.spin_once(timeout_sec=min(rest, poll))
                continue
            while time.monotonic() < due:
                pass
            loop.step()
    finally:
        stop.append(0)
        if fast is not None:
            fast.join(1.0)
        ignore_signals()
        # a stop that takes longer than STOP_DUMP_S prints every thread's stack to stderr
        # (the node's log), so a hang on the way out can be found
        faulthandler.dump_traceback_later(STOP_DUMP_S, exit=False)
        for node in nodes:
            exe.remove_node(node)
        exe.shutdown()


FAST_SWITCH_INTERVAL_S = 2e-4
"""Python's thread switch interval in a process with a fast loop (default 5 ms): a thread
running a long callback yields the GIL to the waiting loop within this long."""


def run_fast_loop(loop: Any, stop: list) -> None:
    """The stage's fast loop, on its own thread until ``stop`` is non-empty: ``loop.due()``
    is the monotonic time its next period is due (None: not started, or finished),
    ``loop.prepare()`` runs once on this thread first (scheduling, see
    ``realtime.realtime_setup``), ``loop.step()`` runs each period. It sleeps until
    ``loop.spin_tail`` before each deadline, then busy-waits to it."""
    loop.prepare()
    while not stop:
        due = loop.due()
        if due is None:
            time.sleep(0.001)
            continue
        rest = due - time.monotonic() - loop.spin_tail
        if rest > 0:
            time.sleep(min(rest, 0.05))
            continue
        while time.monotonic() < due:
            pass
        loop.step()


def ignore_signals() -> None:
    """Ignore further SIGINT/SIGTERM (while shutting down: no second traceback)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def startup_error(node_name: str, exc: Exception) -> int:
    """Print a one-line start-up error (invalid parameters) and return exit status 2."""
    import sys
    print(f'{node_name}: error: {exc}', file=sys.stderr, flush=True)
    return 2


def run_node(node_name: str, make_node: Callable[[], Any], args=None,
             executor: Callable[[Any], Any] | None = None,
             on_exit: Callable[[Any], None] | None = None) -> int:
    """The ``main`` of every node executable: :func:`run_nodes` with one node."""
    return run_nodes([(node_name, make_node, on_exit)], args, executor)


def run_nodes(nodes: Sequence[tuple[str, Callable[[], Any], Callable[[Any], None] | None]],
              args=None, executor: Callable[[Any], Any] | None = None) -> int:
    """Run one or more nodes in this process: init rclpy (without its signal handlers),
    build each node (``(name, make_node, on_exit or None)``, in order), spin them all on one
    executor (:func:`spin`; ``executor`` as there) until Ctrl-C or SIGTERM, call each
    ``on_exit(node)``, shut down cleanly (status 0).

    Invalid start-up parameters (``ValueError`` from a ``make_node``) print one line naming
    the node and return status 2 (the nodes already built are destroyed).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    interrupt_on_signals()
    built: list[tuple[Any, Callable[[Any], None] | None]] = []
    try:
        for name, make_node, on_exit in nodes:
            try:
                built.append((make_node(), on_exit))
            except ValueError as exc:
                return startup_error(name, exc)
        spin([node for node, _ in built], executor=executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_signals()
        try:
            for node, on_exit in built:  # the nodes' own last work (the recorder's bag)
                if on_exit is not None:
                    on_exit(node)
        finally:
            def teardown() -> None:
                for node, _ in built:
                    node.destroy_node()
                rclpy.try_shutdown()
            bounded_teardown(teardown, TEARDOWN_LIMIT_S, ','.join(n for n, _, _ in nodes))
    return 0
