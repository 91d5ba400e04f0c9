"""Small rclpy helpers shared by the suite's nodes: clean-shutdown main, QoS to dict."""
from __future__ import annotations

from collections.abc import Callable
import importlib
import signal
import sys
from typing import Any

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import get_current_signal_handlers_options, SignalHandlerOptions


def message_class(type_name: str) -> Any:
    """Return the Python class of ``pkg/msg/Type`` (raises ImportError/AttributeError)."""
    pkg, ns, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{ns}'), cls)


def _duration(d: Any) -> dict[str, int]:
    ns = int(d.nanoseconds)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """Return ``qos`` as rosbag2 writes an offered QoS profile (metadata version 9)."""
    from .bag import qos_profile_dict
    return qos_profile_dict(
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        history=qos.history.name.lower(),
        depth=qos.depth,
        liveliness=qos.liveliness.name.lower(),
        deadline=_duration(qos.deadline),
        lifespan=_duration(qos.lifespan),
        liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def run_node(make_node: Callable[[], Node], args: list[str] | None = None,
             executor: Callable[[], Executor] | None = None,
             on_exit: Callable[[Node], None] | None = None) -> int:
    """Init rclpy, spin the node from ``make_node`` until SIGINT/SIGTERM, shut down cleanly.

    The Jazzy pattern: rclpy.init; node; try spin / except (KeyboardInterrupt,
    ExternalShutdownException) / finally ``on_exit``, destroy_node, try_shutdown. rclpy's own
    handlers (installed by ``rclpy.init`` for SIGINT and SIGTERM) shut the context down, which
    ends ``spin`` with ExternalShutdownException; if rclpy did not take SIGTERM, a Python
    handler raising KeyboardInterrupt takes the same path. Returns the exit code (0).
    """
    rclpy.init(args=args)
    handled = (SignalHandlerOptions.ALL, SignalHandlerOptions.SIGTERM)
    if get_current_signal_handlers_options() not in handled:
        def _on_sigterm(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt
        signal.signal(signal.SIGTERM, _on_sigterm)
    node = None
    try:
        node = make_node()
        if executor is None:
            rclpy.spin(node)
        else:
            exe = executor()
            exe.add_node(node)
            try:
                exe.spin()
            finally:
                exe.shutdown(timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                if on_exit is not None:
                    on_exit(node)
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    sys.stdout.flush()
    return 0
