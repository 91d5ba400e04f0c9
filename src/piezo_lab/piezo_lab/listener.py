"""Listening to the node graph from a tool's own process: contract-topic subscriptions, the
nodes' /diagnostics as key-value dicts, and per-period stores.

:class:`GraphListener` is the one listener behind the ros engine's ``Collector``, the fault
injector and ``piezo-lab up``'s status: a :class:`piezo_msgs_py.ros_util.BackgroundNode`
(rclpy in a context of its own, spun by a daemon thread) that keeps the last /diagnostics
values of every node (``diag[node]``) and turns a message's stamp into its period index.
"""
from __future__ import annotations

import time
from typing import Callable

from piezo_msgs_py import topics as tp
from piezo_msgs_py.ros_util import BackgroundNode


def status_node(status_name: str) -> str:
    """The node a DiagnosticStatus name is about: ``'piezo/<node>'`` -> ``<node>``,
    ``'<recorder>: recording'`` -> ``<recorder>``."""
    return status_name.split('/')[-1].split(':')[0]


class PeriodStore(dict):
    """period k -> value, keeping its newest period (``top``) and, with ``keep``, only the
    last ``keep`` periods: per-message bookkeeping stays O(1) however long the run (a max()
    over every period so far made the fault injector lag by a second under load)."""

    def __init__(self, keep: int | None = None) -> None:
        super().__init__()
        self.keep = keep
        self.top: int | None = None

    def __setitem__(self, k: int, value) -> None:
        super().__setitem__(k, value)
        if self.top is None or k > self.top:
            self.top = k
        if self.keep is not None and len(self) > 2 * self.keep:
            for old in [j for j in self if j < self.top - self.keep]:
                del self[old]

    def clear(self) -> None:
        super().clear()
        self.top = None


class GraphListener(BackgroundNode):
    """Subscriptions of a tool's process to the graph, spun in a background thread.

    Parameters
    ----------
    name : node name of the listener
    domain_id : ROS_DOMAIN_ID (None: $ROS_DOMAIN_ID)
    period : command period [s] of the graph, for :meth:`k` (None: no period index)
    diagnostics_depth : history depth of the /diagnostics subscription (None: the
        contract's)

    ``diag[node]`` holds the last /diagnostics values of each node (see :func:`status_node`),
    under ``lock``; subclasses see every status in :meth:`on_status`.
    """

    def __init__(self, name: str, domain_id: int | None = None, period: float | None = None,
                 diagnostics_depth: int | None = 1000) -> None:
        from piezo_msgs_py.periods import Periods
        super().__init__(name, domain_id)
        self.periods = None if period is None else Periods(period)
        self.diag: dict[str, dict[str, str]] = {}
        self.listen(tp.DIAGNOSTICS, self._on_diagnostics, diagnostics_depth)

    def listen(self, topic: tp.Topic, callback: Callable, depth: int | None = 1000,
               on_info: Callable[[dict], None] | None = None):
        """Subscribe to a contract topic (its QoS, history ``depth``); a sample-block topic's
        callback gets each sample of a block in turn (``cdr.samples_of``: JointState
        fields). ``on_info``: called after each message with its rmw message info
        (``source_timestamp``: when the publisher wrote it [ns, system clock])."""
        if topic.samples:
            from piezo_msgs_py.cdr import samples_of
            each_sample = callback

            def callback(msg) -> None:
                for m in samples_of(msg):
                    each_sample(m)
        if on_info is not None:
            message_only = callback

            def callback(msg, info) -> None:  # two arguments: rclpy passes the info
                message_only(msg)
                on_info(info)
        return self.node.create_subscription(tp.message_type(topic), topic.name, callback,
                                             tp.qos_profile(topic, depth=depth))

    def k(self, msg) -> int:
        """The period index of a message's header stamp."""
        return self.periods.index(msg.header.stamp)

    def _on_diagnostics(self, msg) -> None:
        for st in msg.status:
            name = status_node(st.name)
            values = {kv.key: kv.value for kv in st.values}
            with self.lock:
                self.diag[name] = values
            self.on_status(name, values)

    def on_status(self, node: str, values: dict[str, str]) -> None:
        """Called with each DiagnosticStatus received (after ``diag`` is updated)."""

    def status(self, node: str) -> dict[str, str] | None:
        """The last /diagnostics values of ``node`` (None before its first report)."""
        with self.lock:
            return self.diag.get(node)

    def value(self, node: str, key: str, default: float = 0.0) -> float:
        """A /diagnostics value of ``node`` as a float (``default`` if absent or not a
        number)."""
        with self.lock:
            try:
                return float(self.diag.get(node, {}).get(key, default))
            except ValueError:
                return default

    def fresh_diag(self, nodes, timeout: float = 3.0) -> None:
        """Wait until every node in ``nodes`` has published diagnostics again."""
        with self.lock:
            for n in nodes:
                self.diag.pop(n, None)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if all(n in self.diag for n in nodes):
                    return
            time.sleep(0.05)
