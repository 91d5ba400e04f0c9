"""The base class of the graph's nodes: diagnostics, contract topics, polled subscriptions.

:class:`GraphNode` publishes one ``diagnostic_msgs/DiagnosticStatus`` named ``piezo/<node>``
on /diagnostics every ``diagnostics_period`` seconds of wall time (steady clock, so it keeps
reporting when sim time stalls), with the node's counters. JointState and JointTrajectory
inputs are taken as CDR bytes and parsed by :mod:`piezo_msgs_py.cdr`; a sample block
(``Topic.samples``) is handed to the callback one sample at a time; a
:class:`PolledSubscription` is one that no executor wakes for; a :class:`PacedCall` (the
polls of a realtime controller) runs on a thread of its own when the node is alone in its
process (``runner.spin``).
"""
from __future__ import annotations

from collections.abc import Callable
import threading
import time
from typing import Any

from . import topics as tp
from .periods import raw_stamp_ns
from .realtime import gc_pauses
from .stats import RateMeter


def _parsers() -> dict:
    from .cdr import parse_joint_state, parse_trajectory
    return {'sensor_msgs/msg/JointState': parse_joint_state,
            'trajectory_msgs/msg/JointTrajectory': parse_trajectory}


_PARSERS = _parsers()


def _parser(topic: tp.Topic) -> Callable | None:
    """The bytes parser of a contract topic (a sample block's: its JointTrajectory's)."""
    return _PARSERS.get(topic.type)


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
        self._gc = gc_pauses()  # the garbage collector's pauses (the process's)
        self.rate_hz = 0.0  # periods per second in the last report window
        self.params = None
        self.refused_by_topic: dict[str, int] = {}
        self.last_refused_input = ''
        self._reader = None  # hidden node of the polled subscriptions, made on first use
        self.executor_priority = 0  # SCHED_FIFO of its thread when alone in a process
        self.executor_setup = ''  # what prepare_executor did
        self.max_input_age_ns: int | None = None  # see expire_inputs
        self._diag_pub = self.create_publisher(tp.message_type(tp.DIAGNOSTICS),
                                               tp.DIAGNOSTICS.name,
                                               tp.qos_profile(tp.DIAGNOSTICS))
        self._diag_timer = self.create_timer(diagnostics_period, self.publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.lock = threading.RLock()
        """Held by every :class:`PacedCall` run on a thread, by the diagnostics report and by
        a parameter change (``params.ParameterSet``): those run one at a time, as on one
        executor."""
        self._paced: list[PacedCall] = []

    def paced(self, period: float, callback: Callable[[], Any]) -> None:
        """Call ``callback`` every ``period`` seconds of steady time: by a steady timer of
        this node's executor, or, in a process without a fast loop (this node alone, or the
        composed controllers), on a thread of the process's own (``runner.spin`` takes them:
        :meth:`take_paced`). A wake-up through rclpy's
        EventsExecutor cost about 130 us of CPU here, one of a sleeping thread about 20."""
        from rclpy.clock import Clock, ClockType
        timer = self.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._paced.append(PacedCall(period, callback, timer))

    def take_paced(self) -> list['PacedCall']:
        """The :meth:`paced` calls, their timers destroyed: the caller runs them
        (``runner.PacedLoop``) under :attr:`lock`."""
        for call in self._paced:
            if call.timer is not None:
                self.destroy_timer(call.timer)
                call.timer = None
        return list(self._paced)

    def prepare_executor(self, thread: str = 'executor') -> None:
        """Runs once on the thread that serves the node's work (``runner.spin``: the
        executor's, or ``thread`` = 'poll' for its :meth:`paced` calls) in a process this
        node has alone: SCHED_FIFO at ``executor_priority`` where the process may (0:
        nothing done), said in the log and in /diagnostics (``realtime_setup``)."""
        if self.executor_priority > 0:
            from .realtime import fifo_priority
            self.executor_setup = f'{thread} thread ' + fifo_priority(self.executor_priority)
            self.get_logger().info(self.executor_setup)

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
        self.rate_hz = self.periods_done.rate()  # this report's window; health() may use it
        level, message, extra = self.health()
        values = {'rate_hz': f'{self.rate_hz:.1f}',
                  'periods': str(self.periods_done.count)}
        values.update({k: str(v) for k, v in self.counters.items()})
        if self.params is not None:
            values['parameter_refusals'] = str(self.params.refusals)
            if self.params.last_refusal:
                values['last_parameter_refusal'] = self.params.last_refusal
        values.update({f'refused.{t}': str(n) for t, n in self.refused_by_topic.items()})
        if self.last_refused_input:
            values['last_refused_input'] = self.last_refused_input
        values.update(self._gc.values())
        if self.executor_setup:
            values['realtime_setup'] = self.executor_setup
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
        with self.lock:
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

    def topic_pub(self, topic: tp.Topic, depth: int | None = None):
        """Create the publisher of a contract topic (``depth``: default the contract's)."""
        return self.create_publisher(tp.message_type(topic), topic.name,
                                     tp.qos_profile(topic, depth=depth))

    def topic_sub(self, topic: tp.Topic, callback: Callable, depth: int | None = None,
                  skip: Callable[[int, int], bool] | None = None, rows: bool = False):
        """Create a subscription to a contract topic (``depth``: default the contract's, 1000
        for control topics: a node that falls behind in a burst loses nothing below that).

        JointState and JointTrajectory topics are taken as serialized bytes and parsed by
        :mod:`piezo_msgs_py.cdr` (the callback gets a light view with the same fields; for a
        sample-block topic, a JointState view per sample, in order: :func:`cdr.samples_of`).
        ``skip(stamp_ns, periods)``, if given, sees the stamp and how many periods the message
        spans (1; B for a reference of 2B + 1 points; for a sample block, its last sample's
        stamp and 1, however its samples are spaced; a block whose points differ in layout
        is never skipped) before anything is parsed; when it returns True the message is
        dropped there and counted in
        ``stale_inputs`` and ``stale.<topic>`` (a flood of stale duplicates then costs
        little more than the middleware's delivery). ``rows`` (a sample-block topic of
        ``validation.SAMPLE_CHECKS``): the callback gets the block's valid samples at once,
        ``callback(stamps_ns, values)`` (their stamps [ns], their checked field as an
        (m, 2) array: ``validation.sample_rows``); the others are refused here."""
        parse = _parser(topic)
        if parse is None:
            return self.create_subscription(tp.message_type(topic), topic.name, callback,
                                            tp.qos_profile(topic, depth))
        on_raw = self._raw_handler(topic, callback, skip, rows=rows)
        # one argument: the EventsExecutor cannot pass the message info (SystemError)
        return self.create_subscription(tp.message_type(topic), topic.name,
                                        lambda buf: on_raw(buf, None),
                                        tp.qos_profile(topic, depth), raw=True)

    def polled_sub(self, topic: tp.Topic, callback: Callable, period: float | None = None,
                   skip: Callable[[int, int], bool] | None = None,
                   receive_time: bool = False, qos=None,
                   last_sample: bool = False, rows: bool = False) -> 'PolledSubscription':
        """A subscription to a JointState/JointTrajectory contract topic that no executor
        wakes for: :meth:`PolledSubscription.poll` takes every waiting message and calls
        ``callback`` on each as :meth:`topic_sub` does (``receive_time``: also the
        middleware's receive time [ns, system clock]). ``period`` [s]: polled every so often
        (:meth:`paced`); None: the node polls it itself (the plant, at its period boundary).
        ``qos``: a QoS profile instead of the contract's (a viewer reads the newest sample,
        best effort). ``last_sample``: of a sample block, only its newest sample (a viewer's
        decimation). ``rows``: as :meth:`topic_sub`.

        The subscription lives on a hidden reader node (``_<name>_reader``, no global
        arguments) under the topic name this node resolves, remappings included. One wake-up
        per poll instead of one per message: per message, rclpy's executor costs more than
        everything the node does with it."""
        if _parser(topic) is None:
            raise ValueError(f'{topic.name}: only JointState / JointTrajectory topics are polled')
        if self._reader is None:
            import rclpy
            self._reader = rclpy.create_node(
                f'_{self.get_name()}_reader', namespace=self.get_namespace(),
                context=self.context, use_global_arguments=False,
                start_parameter_services=False, enable_rosout=False)
        sub = self._reader.create_subscription(
            tp.message_type(topic), self.resolve_topic_name(topic.name), _never_called,
            tp.qos_profile(topic) if qos is None else qos, raw=True)
        polled = PolledSubscription(sub, self._raw_handler(topic, callback, skip,
                                                           receive_time, last_sample, rows))
        if period is not None:
            self.paced(period, polled.poll)
        return polled

    def _raw_handler(self, topic: tp.Topic, callback: Callable,
                     skip: Callable[[int, int], bool] | None, receive_time: bool = False,
                     last_sample: bool = False, rows: bool = False):
        if skip is not None:
            self.counters.setdefault('stale_inputs', 0)
        from .cdr import parse_trajectory, raw_last_offset_ns, raw_point_count, samples_of
        from .validation import check_sample_block, reference_periods, SAMPLE_CHECKS, sample_rows
        check = SAMPLE_CHECKS[topic.name] if rows else None
        parse = _parser(topic)
        trajectory = parse is parse_trajectory
        samples = topic.samples  # a sample block: checked whole, then one sample at a time
        stale_key = f'stale.{topic.name}'

        def on_raw(buf: bytes, info: dict | None) -> bool:
            """Handle one message; False if it was dropped unparsed or nothing was kept."""
            if self.max_input_age_ns is not None and info:
                src = info.get('source_timestamp', 0)
                if src and time.time_ns() - src > self.max_input_age_ns:
                    self.counters['expired_inputs'] += 1
                    return False
            if skip is not None:
                ns = raw_stamp_ns(buf)
                n = 1
                if samples:  # its last sample's stamp, one period: exact however spaced
                    last = raw_last_offset_ns(buf)
                    ns = None if ns is None or last is None else ns + last
                elif trajectory:
                    points = raw_point_count(buf)
                    n = reference_periods(points) if points else 1
                if ns is not None and skip(ns, n):
                    self.counters['stale_inputs'] += 1
                    self.counters[stale_key] = self.counters.get(stale_key, 0) + 1
                    return False
            rx = ((info or {}).get('received_timestamp', time.time_ns()),) \
                if receive_time else ()
            if not samples:
                return callback(parse(buf), *rx) is not False  # False: it dropped it
            block = parse_trajectory(buf)
            reason = check_sample_block(block)
            if reason:
                self.refuse(topic.name, reason)
                return False
            if check is not None:
                stamps, values, reasons = sample_rows(block, *check)
                for why in reasons:
                    self.refuse(topic.name, why)
                if last_sample:
                    stamps, values = stamps[-1:], values[-1:]
                return bool(stamps) and callback(stamps, values, *rx) is not False
            kept = False
            block = samples_of(block)
            for m in block[-1:] if last_sample else block:
                kept |= callback(m, *rx) is not False
            return kept
        return on_raw

    def destroy_node(self) -> None:
        """Destroy the hidden reader node too."""
        if self._reader is not None:
            self._reader.destroy_node()
            self._reader = None
        super().destroy_node()


def _never_called(*_args: Any) -> None:
    """Callback of the polled subscriptions (their node is never spun)."""


class PacedCall:
    """A callback due every ``period`` seconds (:meth:`GraphNode.paced`); ``timer``: the
    executor's timer that calls it, None once a thread runs it."""

    __slots__ = ('period', 'callback', 'timer')

    def __init__(self, period: float, callback: Callable[[], Any], timer) -> None:
        self.period = float(period)
        self.callback = callback
        self.timer = timer


class PolledSubscription:
    """A subscription taken from by :meth:`poll` (see :meth:`GraphNode.polled_sub`)."""

    def __init__(self, sub, on_raw: Callable) -> None:
        from rclpy.exceptions import InvalidHandle
        self.sub = sub
        self.on_raw = on_raw
        self._invalid = InvalidHandle  # imported once: an import per poll was a third of an
        # empty poll's cost (the stage polls twice per period)

    def poll(self, limit: int = 1000) -> int:
        """Take waiting messages in order and handle each, until ``limit`` were handled (a
        message dropped, unparsed as stale or expired or by the callback returning False,
        does not count: a flood of those is taken in full) or none is left; returns how many
        were taken."""
        taken = handled = 0
        while handled < limit:
            try:
                with self.sub.handle:
                    t = self.sub.handle.take_message(self.sub.msg_type, True)
            except self._invalid:
                return taken  # destroyed while shutting down
            if t is None:
                break
            taken += 1
            handled += bool(self.on_raw(*t))
        return taken

    def get_publisher_count(self) -> int:
        """Publishers matched to this subscription."""
        return self.sub.get_publisher_count()
