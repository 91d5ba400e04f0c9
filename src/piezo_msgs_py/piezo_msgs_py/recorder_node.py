"""``bag_recorder``: record graph topics into a rosbag2 MCAP bag (see :mod:`.bag`).

Parameters
----------
output : bag directory (read-only); default ``bags/<YYYYmmdd-HHMMSS>`` under the cwd
topics : topics to record (read-only); empty = every topic of the graph, found every
    ``discovery_period_s`` (hidden ``_...`` topics excluded), /parameter_events and
    /diagnostics included
flush_period_s : the bag is flushed and its metadata.yaml rewritten at least this often [s]
poll_period_s : how often the single-publisher topics are taken from the middleware [s]
    (read-only)
discovery_period_s : graph discovery period [s] (read-only)
diagnostics_period_s : /diagnostics period [s] (read-only)
queue_limit : messages waiting for the writer thread before new ones are counted as dropped
    (read-only)

Every message is written as the exact CDR bytes rclpy received from a raw subscription, with
log_time = receive time and publish_time = source time of the sample. Each topic's QoS
follows its publishers (reliable unless a publisher is best effort, transient local only if
all publishers are and none offers a finite lifespan: :func:`replays_history`), depth
``SUBSCRIPTION_DEPTH``. Each wake-up of a subscription takes
every message waiting on it (up to ``DRAIN_MAX``), not one per executor cycle: measured with
``piezo-lab bench``, no drop up to 30000 msg/s where one message per cycle dropped from
about 6000-10000 msg/s.
Drops are counted, never silent: writer-queue overflow; gaps in the publication sequence
numbers of topics with a single publisher (exact: a reader that falls behind loses samples
from the publisher's KEEP_LAST history without any event); the middleware's "message lost"
events on topics with several publishers; in metadata custom_data ``piezo.dropped_messages``
(per topic: ``piezo.dropped_by_topic``, ``topic=n,...``) and on /diagnostics
(``messages_dropped``, ``dropped.<topic>``). Gaps on topics with several publishers
(/rosout, /parameter_events, ...) cannot be told apart from interleaving and are not counted.

Gap markers: per recorded data stream (every topic but /rosout, /parameter_events and
/diagnostics), a silence much longer than its usual message interval (at least 0.1 s and 20
times the running mean interval) is written to the bag, kind 'publisher restarted' if the
publication sequence numbers started again across it (a node killed and started again),
else 'gap', as a ``diagnostic_msgs/msg/DiagnosticStatus`` on ``/bag_recorder/gaps``
(name = the topic, message = 'gap' or 'publisher restarted', values from_ns/to_ns/silence_s),
logged, counted (``gaps_marked`` in /diagnostics, custom_data ``piezo.gaps_marked``); read
them with ``bag_reader.read_gap_markers``.

Parameter snapshots: when a node first appears, its ``list_parameters`` / ``get_parameters``
services are called and the result is written as a ``rcl_interfaces/msg/ParameterEvent`` on
``/parameter_events`` with ``new_parameters`` filled, ``node`` = the node's full name and
``stamp`` = the time the values were read.
"""
from __future__ import annotations

from collections import deque
from datetime import datetime
from pathlib import Path
import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    Parameter,
    ParameterDescriptor,
    ParameterEvent,
    ParameterType,
    ParameterValue,
)
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.duration import Infinite
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from .bag import BagWriter
from .cdr import raw_point_count
from .params import ParameterSet, ParamSpec
from .ros_util import message_class, qos_to_dict
from .runner import run_node
from .topics import DIAGNOSTICS, GAPS_TOPIC, qos_profile

PARAMETER_EVENTS = '/parameter_events'
RECORDER_SPECS = (
    ParamSpec('output', '', 'bag directory to create; empty = bags/<timestamp> under the cwd',
              read_only=True),
    ParamSpec('flush_period_s', 0.5, 'flush data and rewrite metadata.yaml at least this '
              'often [s]', 1e-3, 3600.0),
    ParamSpec('diagnostics_period_s', 1.0, '/diagnostics period [s]', 1e-3, 3600.0,
              read_only=True),
    ParamSpec('discovery_period_s', 0.5, 'graph discovery period [s]', 1e-3, 3600.0,
              read_only=True),
    ParamSpec('poll_period_s', 0.02, 'single-publisher topics are taken from the middleware '
              'this often [s] (every waiting message at once; the reader history holds 1000 '
              'per topic)', 1e-4, 10.0, read_only=True),
    ParamSpec('queue_limit', 200000, 'messages queued for the writer thread before new ones '
              'count as dropped', 1, 2**31 - 1, read_only=True),
)
"""``bag_recorder``'s parameters but ``topics`` (a string array, declared by the node)."""
GAP_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'
TRAJECTORY_TYPE = 'trajectory_msgs/msg/JointTrajectory'
"""Its points are counted per topic (``points.<topic>`` in /diagnostics): for a sample block
(``topics.Topic.samples``), the periods it carries."""
EVENT_TOPICS = frozenset({'/rosout', PARAMETER_EVENTS, '/diagnostics'})
"""Topics of events, not streams: no gap markers there."""
PARAMETER_EVENT_TYPE = 'rcl_interfaces/msg/ParameterEvent'
SUBSCRIPTION_DEPTH = 10000
"""Each recorded topic's reader keeps this many samples the recorder has not taken yet (its
Python side stalled: the middleware still receives): 5 s of a lockstep graph at 2000
periods/s. With 1000, a composed lockstep run lost 2000 periods to a 1.4 s stall here."""
DRAIN_MAX = 500
"""At most this many further messages are taken per wake-up of one subscription (then the
executor serves the other topics, timers and services)."""


def _never_called(*_args: Any) -> None:
    """Callback of the polled subscriptions (their node is not spun)."""


def default_output() -> str:
    """Return ``bags/<YYYYmmdd-HHMMSS>`` under the current directory."""
    return str(Path.cwd() / 'bags' / datetime.now().strftime('%Y%m%d-%H%M%S'))


def _exact_cdr(raw: bytes, msgtype: str, typestore: Any) -> bytes:
    """Cut rmw_serialize's size-estimate slack off ``raw`` (keep 4-byte alignment)."""
    msgdef = typestore.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    _, pos = func(raw[4:], 0, msgdef.cls, typestore)
    end = 4 + pos + (-pos) % 4
    return raw[:end] if end <= len(raw) else raw


class GapDetector:
    """Finds the gaps of one topic from its receive times and sequence numbers.

    A gap is a silence longer than ``max(min_gap_s, factor * typical interval)`` (the
    typical interval is a running mean of the ordinary intervals, so a 1 kHz topic is marked
    after 0.1 s, a 1 Hz stream only after 20 s). Its kind is ``publisher restarted`` when the
    publication sequence number went back across it (a new publisher: a node killed and
    started again; the dead one may still be in the graph, so this does not need a single
    publisher), else ``gap``. Sequence numbers going back without a silence (two live
    publishers interleaving) mark nothing. ``mark(kind, start_ns, end_ns, detail)`` is called
    at the first message after the gap.
    """

    def __init__(self, mark, min_gap_s: float = 0.1, factor: float = 20.0) -> None:
        self.mark = mark
        self.min_gap_ns = int(min_gap_s * 1e9)
        self.factor = factor
        self.last_ns: int | None = None
        self.last_seq: int | None = None
        self.mean_ns = 0.0
        self.n = 0

    def sample(self, t_ns: int, seq: int | None) -> None:
        """One message received at ``t_ns`` (``seq``: its publication sequence number, None
        if the topic has several publishers)."""
        if self.last_ns is not None:
            dt = t_ns - self.last_ns
            restarted = seq is not None and self.last_seq is not None and seq < self.last_seq
            silent = self.n >= 10 and dt > max(self.min_gap_ns, self.factor * self.mean_ns)
            if silent:
                self.mark('publisher restarted' if restarted else 'gap', self.last_ns, t_ns,
                          dict(last_sequence=self.last_seq, sequence=seq))
            else:  # the typical interval learns from ordinary intervals only
                self.n += 1
                self.mean_ns += (max(dt, 0) - self.mean_ns) / min(self.n, 1000)
        self.last_ns, self.last_seq = t_ns, seq


def _topic_gap_marker(recorder: 'BagRecorder', topic: str):
    def mark(kind: str, start_ns: int, end_ns: int, detail: dict) -> None:
        recorder.mark_gap(topic, kind, start_ns, end_ns, detail)
    return mark


class _Snapshot:
    """Parameter snapshot state of one node."""

    def __init__(self, node: Node, fqn: str, group: Any) -> None:
        self.fqn = fqn
        self.list = node.create_client(ListParameters, f'{fqn}/list_parameters',
                                       callback_group=group)
        self.get = node.create_client(GetParameters, f'{fqn}/get_parameters',
                                      callback_group=group)
        self.state = 'waiting'
        self.first_seen = time.monotonic()


def replays_history(infos: list[Any]) -> bool:
    """Whether the recorder takes a topic's history on joining (transient local): only if
    every publisher (``TopicEndpointInfo``) keeps one and offers no finite lifespan. Else
    (/rosout: rcl's writers keep 10 s) it records from its start: Fast DDS reports a replayed
    sample that expires before delivery as lost, a loss of a sample published before the
    recorder existed (docs/measurements.md, 2026-12-20)."""
    return all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
               and i.qos_profile.lifespan == Infinite for i in infos)


class BagRecorder(Node):
    """Record topics into a rosbag2 MCAP bag; publish recording statistics on /diagnostics."""

    def __init__(self) -> None:
        super().__init__('bag_recorder')
        # a value, not just the type: an uninitialised parameter makes get_parameters fail
        # for the whole node (``ros2 param dump /bag_recorder`` printed nothing)
        self.declare_parameter('topics', [''], ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True, description=(
                "topics to record; [''] or empty names = all topics of the graph "
                '(discovered periodically)')))
        # validated in one place (piezo_msgs_py.params), like every node's: ranges in the
        # descriptors, a numeric string accepted for a double (ros2 param set ... 5e-1)
        self.params = ParameterSet(self, RECORDER_SPECS, dict, self._apply_parameters)

        output = self.get_parameter('output').value or default_output()
        wanted = [t for t in self.get_parameter('topics').value if t]  # none: everything
        flush = float(self.params.values['flush_period_s'])
        self._queue_limit = int(self.get_parameter('queue_limit').value)
        self._wanted = {expand_topic_name(t, self.get_name(), self.get_namespace())
                        for t in wanted}
        self.bag_path = Path(output).resolve()
        self._writer = BagWriter(self.bag_path, flush_period_s=flush)
        self._writer.open()
        self._lock = threading.Lock()
        self._queue: deque[tuple[str, bytes, int, int]] = deque()
        self._received = 0  # messages from the graph (subscriptions)
        self._received_by: dict[str, int] = {}  # the same, per topic
        self._points_by: dict[str, int] = {}  # JointTrajectory points received, per topic
        self._generated = 0  # written by the recorder itself: parameter snapshots, gap markers
        self._queue_dropped = 0
        self._lost = 0
        self._gaps = 0
        self._gaps_marked = 0
        self._dropped_by: dict[str, int] = {}  # topic -> messages lost (all three causes)
        self._last_seq: dict[str, int] = {}
        self._single_publisher: dict[str, bool] = {}
        self._subs: dict[str, Any] = {}
        self._pending: dict[str, str] = {}
        self._unknown_types: set[str] = set()
        self._snapshots: dict[str, _Snapshot] = {}
        self._typestore: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._write_loop, name='bag_writer', daemon=True)
        self._thread.start()
        self._t_start = time.monotonic()

        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS))
        self._service_group = MutuallyExclusiveCallbackGroup()
        # single-publisher topics are subscribed on a hidden reader node that no executor
        # spins: a timer takes every waiting message at once (one wake-up per poll period
        # instead of one per message: the per-message executor cost was the recorder's
        # largest CPU item in the 1 kHz graph)
        import rclpy
        self._reader = rclpy.create_node(f'_{self.get_name()}_reader',
                                         namespace=self.get_namespace(), context=self.context,
                                         start_parameter_services=False, enable_rosout=False)
        self._polled: list[tuple[Any, Any, Any]] = []  # (subscription, class, on_message)
        poll = float(self.params.values['poll_period_s'])
        self.create_timer(poll, self._poll)
        period = float(self.params.values['discovery_period_s'])
        self._discover()
        self.create_timer(period, self._discover)
        diag = float(self.params.values['diagnostics_period_s'])
        self.create_timer(diag, self._publish_diagnostics)
        print(f'bag_recorder: recording to {self.bag_path}', flush=True)
        self.get_logger().info(
            f'recording {"all topics" if not self._wanted else sorted(self._wanted)} '
            f'to {self.bag_path}')

    # -- parameters

    def _apply_parameters(self, values: dict, changed: set[str]) -> None:
        """An accepted live change (flush_period_s; the others are read-only)."""
        if 'flush_period_s' in changed:
            with self._lock:
                self._writer.flush_period_s = float(values['flush_period_s'])

    # -- discovery and subscriptions

    def _discover(self) -> None:
        if not self.context.ok():
            return  # shutting down (SIGINT/SIGTERM): no graph queries on a dead context
        for name, sub in self._subs.items():
            self._single_publisher[name] = sub.get_publisher_count() == 1
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or not types:
                continue
            if self._wanted and name not in self._wanted:
                continue
            if not self._wanted and any(part.startswith('_') for part in name.split('/')):
                continue
            self._subscribe(name, types[0])
        self._discover_nodes()

    def _subscribe(self, name: str, type_name: str) -> None:
        infos = self.get_publishers_info_by_topic(name)
        if not infos:
            return  # QoS is chosen from the publishers: wait for one
        try:
            cls = message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            if type_name not in self._unknown_types:
                self._unknown_types.add(type_name)
                self.get_logger().warning(f'cannot record {name}: type {type_name} not found')
            return
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for i in infos)
        latched = replays_history(infos)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
            reliability=(ReliabilityPolicy.BEST_EFFORT if best_effort
                         else ReliabilityPolicy.RELIABLE),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                        else DurabilityPolicy.VOLATILE))
        offered = [qos_to_dict(i.qos_profile) for i in infos]
        with self._lock:
            if not self._writer.has_topic(name):
                self._writer.add_topic(name, type_name, offered)
        queue = self._queue
        received_by = self._received_by
        limit = self._queue_limit
        last_seq = self._last_seq
        single = self._single_publisher
        single[name] = len(infos) == 1
        points_by = self._points_by if type_name == TRAJECTORY_TYPE else None

        # gap markers on data streams, not on the event topics (/rosout, /parameter_events,
        # /diagnostics: bursts from many publishers, silences are normal there)
        gaps = None if name in EVENT_TOPICS else GapDetector(_topic_gap_marker(self, name))

        def on_message(data: bytes, info: dict[str, int], _topic: str = name) -> None:
            self._received += 1
            received_by[_topic] = received_by.get(_topic, 0) + 1
            if points_by is not None:  # a sample block's samples (periods), unparsed
                points_by[_topic] = points_by.get(_topic, 0) + (raw_point_count(data) or 0)
            seq = info.get('publication_sequence_number', 0)
            last = last_seq.get(_topic, 0)
            if seq > last + 1 and last and single[_topic]:
                self._gaps += seq - last - 1  # samples the middleware never delivered
                self._count_drop(_topic, seq - last - 1)
            last_seq[_topic] = seq
            if gaps is not None:
                gaps.sample(info['received_timestamp'], seq)
            if len(queue) >= limit:
                self._queue_dropped += 1
                self._count_drop(_topic, 1)
                return
            queue.append((_topic, data, info['received_timestamp'], info['source_timestamp']))

        def on_lost(status: Any, _topic: str = name) -> None:
            if not single[_topic]:  # one publisher: its sequence gaps count these exactly
                self._lost += int(status.total_count_change)
                self._count_drop(_topic, int(status.total_count_change))
            self.get_logger().warning(
                f'{_topic}: middleware lost {status.total_count_change} messages')

        if len(infos) == 1:  # polled (see __init__); sequence gaps count its drops
            sub = self._reader.create_subscription(cls, name, _never_called, qos, raw=True)
            self._subs[name] = sub
            self._polled.append((sub, cls, on_message))
            self.get_logger().info(
                f'recording {name} [{type_name}] '
                f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}')
            return
        holder: list[Any] = []

        def on_wake(data: bytes, info: dict[str, int]) -> None:
            # The executor took one message; take what else is waiting on this subscription
            # here, without a wait set per message (the stock executor's per-message cost
            # limited the recorder to a few thousand messages per second).
            on_message(data, info)
            handle = holder[0].handle
            with handle:
                for _ in range(DRAIN_MAX):
                    taken = handle.take_message(cls, True)
                    if taken is None:
                        break
                    on_message(*taken)

        self._subs[name] = sub = self.create_subscription(
            cls, name, on_wake, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(message_lost=on_lost))
        holder.append(sub)
        self.get_logger().info(
            f'recording {name} [{type_name}] '
            f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}')

    # -- parameter snapshots

    def _discover_nodes(self) -> None:
        for node_name, namespace in self.get_node_names_and_namespaces():
            if node_name.startswith('_'):
                continue  # hidden nodes (our own reader among them)
            fqn = namespace.rstrip('/') + '/' + node_name
            if fqn not in self._snapshots:
                self._snapshots[fqn] = _Snapshot(self, fqn, self._service_group)
        for snap in self._snapshots.values():
            if snap.state != 'waiting':
                continue
            if snap.list.service_is_ready() and snap.get.service_is_ready():
                snap.state = 'listing'
                future = snap.list.call_async(ListParameters.Request(depth=0))
                future.add_done_callback(lambda f, s=snap: self._on_list(s, f))
            elif time.monotonic() - snap.first_seen > 10.0:
                snap.state = 'no services'

    def _on_list(self, snap: _Snapshot, future: Any) -> None:
        result = future.result()
        if result is None:
            snap.state = 'failed'
            return
        names = list(result.result.names)
        snap.state = 'getting'
        future = snap.get.call_async(GetParameters.Request(names=names))
        future.add_done_callback(lambda f: self._on_get(snap, names, f))

    def _on_get(self, snap: _Snapshot, names: list[str], future: Any) -> None:
        result = future.result()
        if result is None:
            snap.state = 'failed'
            return
        if len(result.values) == len(names):
            self._write_snapshot(snap, dict(zip(names, result.values)))
            return
        # rclpy answers nothing at all if one name is declared but not set: ask one by one
        values: dict[str, ParameterValue] = {}

        def on_one(f: Any, name: str) -> None:
            r = f.result()
            values[name] = r.values[0] if r is not None and r.values else ParameterValue()
            if len(values) == len(names):
                self._write_snapshot(snap, {n: values[n] for n in names})

        for name in names:
            f = snap.get.call_async(GetParameters.Request(names=[name]))
            f.add_done_callback(lambda f, n=name: on_one(f, n))

    def _write_snapshot(self, snap: _Snapshot, values: dict[str, ParameterValue]) -> None:
        stamp = self.get_clock().now()
        event = ParameterEvent(node=snap.fqn)
        event.stamp = stamp.to_msg()
        event.new_parameters = [Parameter(name=n, value=v) for n, v in values.items()]
        raw = self._cdr(serialize_message(event), PARAMETER_EVENT_TYPE)
        with self._lock:
            if not self._writer.has_topic(PARAMETER_EVENTS):
                self._writer.add_topic(PARAMETER_EVENTS, PARAMETER_EVENT_TYPE,
                                       [qos_to_dict(qos_profile_events())])
        self._generated += 1
        t = stamp.nanoseconds
        self._queue.append((PARAMETER_EVENTS, raw, t, t))
        snap.state = 'done'
        self.destroy_client(snap.list)
        self.destroy_client(snap.get)

    def mark_gap(self, topic: str, kind: str, start_ns: int, end_ns: int,
                 detail: dict[str, Any]) -> None:
        """Write a gap marker: a ``diagnostic_msgs/msg/DiagnosticStatus`` on ``GAPS_TOPIC``
        (name = the topic, message = the kind, values: from/to receive times [ns], silence
        [s], detail), log time = the end of the gap."""
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN, name=topic, message=kind, hardware_id='',
            values=[KeyValue(key=k, value=str(v)) for k, v in dict(
                from_ns=start_ns, to_ns=end_ns, silence_s=f'{(end_ns - start_ns) * 1e-9:.6f}',
                **detail).items()])
        raw = self._cdr(serialize_message(status), GAP_TYPE)
        with self._lock:
            if not self._writer.has_topic(GAPS_TOPIC):
                self._writer.add_topic(GAPS_TOPIC, GAP_TYPE,
                                       [qos_to_dict(qos_profile(DIAGNOSTICS))])
            self._gaps_marked += 1
            self._writer.set_custom_data('piezo.gaps_marked', str(self._gaps_marked))
        self._generated += 1
        self._queue.append((GAPS_TOPIC, raw, end_ns, end_ns))
        self.get_logger().warning(
            f'{topic}: {kind}, {(end_ns - start_ns) * 1e-9:.3f} s without messages')

    def _cdr(self, raw: bytes, msgtype: str) -> bytes:
        if self._typestore is None:
            from rosbags.typesys import get_typestore, Stores
            self._typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            return _exact_cdr(raw, msgtype, self._typestore)
        except Exception:  # noqa: BLE001 - keep rmw's bytes if rosbags cannot parse them
            return raw

    # -- writer thread

    def _count_drop(self, topic: str, n: int) -> None:
        """Count ``n`` messages of ``topic`` lost (reported per topic: ``dropped.<topic>``
        in /diagnostics, ``piezo.dropped_by_topic`` in the bag)."""
        self._dropped_by[topic] = self._dropped_by.get(topic, 0) + n

    @property
    def dropped(self) -> int:
        """Messages lost: writer queue full + middleware loss events + sequence gaps."""
        return self._queue_dropped + self._lost + self._gaps

    def _write_loop(self) -> None:
        queue = self._queue
        writer = self._writer
        while True:
            stopping = self._stop.is_set()
            n = 0
            with self._lock:
                while queue and n < 2000:
                    topic, data, recv, sent = queue.popleft()
                    writer.write(topic, data, recv, sent)
                    n += 1
                dropped = self.dropped
                if dropped != writer.dropped:
                    writer.add_dropped(dropped - writer.dropped)
                    writer.set_custom_data('piezo.dropped_by_topic', ','.join(
                        f'{t}={n}' for t, n in sorted(self._dropped_by.items())))
                writer.maybe_flush()
            if stopping and not queue:
                return
            if n == 0:
                time.sleep(0.01)  # batches; fewer wake-ups and GIL hand-overs than 2 ms

    def _poll(self) -> None:
        """Take every message waiting on the polled subscriptions."""
        for sub, cls, on_message in self._polled:
            try:
                with sub.handle:
                    for _ in range(SUBSCRIPTION_DEPTH):
                        taken = sub.handle.take_message(cls, True)
                        if taken is None:
                            break
                        on_message(*taken)
            except InvalidHandle:
                pass  # destroyed while shutting down

    def close(self) -> None:
        """Take what is still waiting, stop the writer thread, write everything queued and
        finish the bag."""
        if self.context.ok():
            self._poll()
        self._polled = []
        self._reader.destroy_node()
        self._stop.set()
        self._thread.join(timeout=30.0)
        with self._lock:
            self._writer.finish()
        # the context may be shut down already: no ROS logging here
        print(f'bag_recorder: bag closed: {self._writer.message_count} messages written, '
              f'{self._writer.dropped} dropped, {self.bag_path}', file=sys.stderr, flush=True)

    # -- diagnostics

    def stats(self) -> dict[str, Any]:
        """Return received/written/dropped counts, queue depth, topics and bag path."""
        return {
            'messages_received': self._received,
            'messages_generated': self._generated,
            'messages_written': self._writer.message_count,
            'messages_dropped': self.dropped,
            'dropped_queue_full': self._queue_dropped,
            'dropped_middleware': self._lost + self._gaps,
            'queue_depth': len(self._queue),
            'topics_recorded': len(self._writer.topics),
            'topics': ','.join(sorted(self._writer.topics)),
            'bag_path': str(self.bag_path),
            'flushes': self._writer.flushes,
            'gaps_marked': self._gaps_marked,
            **{f'received.{t}': n for t, n in sorted(self._received_by.items())},
            **{f'points.{t}': n for t, n in sorted(self._points_by.items())},
            **{f'dropped.{t}': n for t, n in sorted(self._dropped_by.items())},
        }

    def _publish_diagnostics(self) -> None:
        s = self.stats()
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if s['messages_dropped'] == 0 else DiagnosticStatus.WARN,
            name=f'{self.get_name()}: recording',
            message=f'{s["messages_written"]} written, {s["messages_dropped"]} dropped',
            hardware_id='',
            values=[KeyValue(key=k, value=str(v)) for k, v in s.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)


def qos_profile_events() -> QoSProfile:
    """Return the QoS of rclpy's /parameter_events publishers (reliable, volatile, 1000)."""
    from rclpy.qos import qos_profile_parameter_events
    return qos_profile_parameter_events


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; the bag is finished on the way out."""
    from rclpy.executors import SingleThreadedExecutor
    # the stock executor: Jazzy's EventsExecutor fails on raw (serialized) subscriptions
    # ("SystemError: null argument to internal routine")
    return run_node('bag_recorder', BagRecorder, args, executor=SingleThreadedExecutor,
                    on_exit=lambda node: node.close())


if __name__ == '__main__':
    raise SystemExit(main())
