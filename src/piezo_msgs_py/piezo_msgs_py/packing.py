"""Messages of the topic contract built from plain values: rclpy message objects
(:func:`joint_state`, :func:`trajectory_msg`) or their CDR bytes, published raw
(:func:`joint_state_bytes`, :func:`trajectory_bytes`, packed by :mod:`piezo_msgs_py.cdr`)."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import topics as tp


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
