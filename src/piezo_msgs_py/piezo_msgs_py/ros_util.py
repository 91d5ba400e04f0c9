"""Small rclpy helpers shared by the suite's nodes: message classes by name, QoS to dict."""
from __future__ import annotations

import importlib
from typing import Any

from rclpy.qos import QoSProfile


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
