"""``live_view``: the running graph served to the Foxglove app over its WebSocket protocol.

Every ``1 / rate_hz`` seconds (a steady timer) it polls its subscriptions
(:meth:`GraphNode.polled_sub`: no executor wake-up per message). The per-period topics
(``state``, ``command``, ``applied_command``, ``feedback_command``, ``dither_amplitude``) are
read best effort with a history of one: the middleware keeps only the newest sample block, so
each tick takes one message per topic, whatever the command rate, and of it only the newest
sample; the graph's reliable writers keep no repair traffic for the viewer. ``reference``
(ten periods a message, a lookahead ahead) is read whole, so the newest state's period finds
its reference. Each tick sends ``/state`` (a sample block of one sample) and, paired by
stamp, that period's ``/reference`` and tracking error ``/live_view/tracking_error``
(r_k - y_k), stamped with the middleware's receive time of the state; the newest
``/command``, ``/applied_command``, ``/feedback_command`` and ``/dither_amplitude`` at
their own receive times; ``/diagnostics`` (every node's) as it comes, with the stage's
timing values (``dahl_plant`` or ``gcs_bridge``) also as numbers on
``/live_view/stage_timing``. Nothing is encoded for a channel no client subscribed to
(:mod:`piezo_lab.live_feed`: the sampling, the error, the messages).

A port already in use is one error line and exit status 2.
"""
from __future__ import annotations

import time

from piezo_msgs_py import topics as tp
from piezo_msgs_py.graph_node import GraphNode
from piezo_msgs_py.params import ParameterSet
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.runner import run_node
from piezo_msgs_py.validation import check_reference, reference_rows

from . import live_feed as lf
from .live_server import LiveServer

STAGE_NODES = ('dahl_plant', 'gcs_bridge')
"""The nodes that own the stage's fast loop (the simulated stage, or the GCS bridge)."""
KEEP_PERIODS = 4000
"""Reference periods kept waiting for their state (beyond: a stage that stopped)."""


def _viewer_qos(depth: int):
    """Best effort, keep last ``depth``, volatile: a viewer that misses a sample skips a
    point, and holds up no writer."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


class LiveViewNode(GraphNode):
    """The graph's topics in, sampled, out to Foxglove WebSocket clients."""

    def __init__(self, **kwargs) -> None:
        super().__init__('live_view', **kwargs)
        self.params = ParameterSet(self, lf.LIVE_VIEW_SPECS, lf.build_live_view_config)
        self.cfg: lf.LiveViewConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.every = self.cfg.every
        self.join = lf.PeriodJoin(KEEP_PERIODS)
        self.counters.update(samples=0, unpaired_periods=0)
        names = {ch: self.resolve_topic_name(ch) for ch, _ in lf.CHANNELS}
        self.server = LiveServer(self.cfg.host, self.cfg.port, names)  # PortInUse: exit 2
        newest = _viewer_qos(1)

        def sub(topic, callback, qos=newest):
            return self.polled_sub(topic, callback, receive_time=True, qos=qos,
                                   last_sample=True)
        # the references first (they come ahead), then the state that is paired with them
        self._subs = [sub(tp.REFERENCE, self._on_reference, _viewer_qos(1000)),
                      sub(tp.STATE, self._on_state),
                      *(sub(t, self._forward(t)) for t in (
                          tp.COMMAND, tp.APPLIED_COMMAND, tp.FEEDBACK_COMMAND,
                          tp.DITHER_AMPLITUDE))]
        self.create_subscription(tp.message_type(tp.DIAGNOSTICS), tp.DIAGNOSTICS.name,
                                 self._on_diagnostics, tp.qos_profile(tp.DIAGNOSTICS, 100))
        from rclpy.clock import Clock, ClockType
        self.create_timer(1.0 / self.cfg.rate_hz, self._poll,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'serving {self.server.url()} (Foxglove app: Open connection, Foxglove WebSocket); '
            f'{self.cfg.rate_hz:g} samples/s, about every {self.every}th period of '
            f'{self.cfg.command_rate_hz:g} Hz')

    def _poll(self) -> None:
        for s in self._subs:
            s.poll()

    def _on_reference(self, msg, _recv_ns: int) -> None:
        arrays, reason = check_reference(msg)
        if reason:
            self.refuse('reference', reason)
            return
        k = self.periods.index(msg.header.stamp)
        for m, (r, rd, rdd) in reference_rows(arrays):
            self.join.stash('reference', k + m, (r[0], rd[0], rdd[0]))

    def _on_state(self, msg, recv_ns: int) -> None:
        k = self.periods.index(msg.header.stamp)
        pn = self.periods.period_ns
        srv = self.server
        srv.log('state', lf.sample_point(k, pn, tp.AXES, msg.position, msg.velocity,
                                        msg.effort), recv_ns)
        ref = self.join.take('reference', k)
        if ref is None or len(msg.position) != len(tp.AXES):
            self.counters['unpaired_periods'] += 1
        else:
            r, rd, rdd = ref
            srv.log('reference', lf.reference_point(k, pn, tp.AXES, r, rd, rdd), recv_ns)
            sample = lf.ErrorSample(k, tuple(float(v) for v in r),
                                    tuple(float(v) for v in msg.position))
            srv.log(lf.ERROR_TOPIC, lf.tracking_error(sample, pn, tp.AXES), recv_ns)
        self.counters['samples'] += 1
        self.periods_done.tick()

    def _forward(self, topic: tp.Topic):
        def on_msg(msg, recv_ns: int) -> None:
            self.server.log(topic.name, lf.sample_point(
                self.periods.index(msg.header.stamp), self.periods.period_ns, tp.AXES,
                msg.position, msg.velocity, msg.effort), recv_ns)
        return on_msg

    def _on_diagnostics(self, msg) -> None:
        now = time.time_ns()
        statuses = []
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            statuses.append((level, st.name, st.message, st.hardware_id, values))
            node = st.name.split('/')[-1]
            if node in STAGE_NODES:
                self.server.log(lf.STAGE_TIMING_TOPIC, lf.stage_timing(node, values), now)
        self.server.log('/diagnostics', lf.diagnostic_array(now, statuses), now)

    def health(self):
        """Where it serves, how often, how many subscriptions, what it sent."""
        with self.server.lock:
            subs = self.server.subscriptions
        return 0, f'serving {self.server.url()}', dict(
            url=self.server.url(), samples_per_s=f'{self.cfg.rate_hz:g}', subscriptions=subs,
            messages_sent=self.server.sent, dropped_waiting=self.join.dropped)

    def destroy_node(self) -> None:
        """Stop the server too."""
        self.server.stop()
        super().destroy_node()


def main(args=None) -> int:
    """Run the ``live_view`` node until Ctrl-C or SIGTERM (exit 0; port in use: exit 2)."""
    return run_node('live_view', LiveViewNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
