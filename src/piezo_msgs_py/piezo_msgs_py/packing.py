"""Messages of the topic contract built from plain values: rclpy message objects
(:func:`joint_state`, :func:`trajectory_msg`, :func:`sample_block`) or their CDR bytes,
published raw (:func:`joint_state_bytes`, :func:`trajectory_bytes`, :class:`SampleBlock`,
packed by :mod:`piezo_msgs_py.cdr`)."""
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
    r, rd, rdd = np.asarray(r).tolist(), np.asarray(rd).tolist(), np.asarray(rdd).tolist()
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


def _floats(values) -> list:
    """A copy of ``values`` as a list (of an array: its Python floats, in one call)."""
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


class SampleBlock:
    """Samples of a per-period topic (``Topic.samples``) gathered into one message:
    :meth:`add` one period's sample, :meth:`take` the serialized block of all added so far
    (None if none), to publish raw."""

    __slots__ = ('rows',)

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def __len__(self) -> int:
        return len(self.rows)

    def add(self, stamp, position: Sequence[float] = (), velocity: Sequence[float] = (),
            effort: Sequence[float] = ()) -> None:
        """One sample, stamped ``stamp`` (a builtin_interfaces/Time or anything with
        ``sec`` and ``nanosec``); the values are copied now (an array the caller reuses
        may change before the block is taken)."""
        self.rows.append((stamp.sec, stamp.nanosec, _floats(position), _floats(velocity),
                          _floats(effort)))

    def take(self) -> bytes | None:
        """The serialized block of the samples added since the last take, and clear."""
        if not self.rows:
            return None
        from .cdr import sample_block_bytes
        rows, self.rows = self.rows, []
        return sample_block_bytes(tp.AXES, rows)


def publish_blocks(pairs) -> None:
    """Publish the block of each (:class:`SampleBlock`, publisher) pair that has samples."""
    for block, pub in pairs:
        raw = block.take()
        if raw is not None:
            pub.publish(raw)


def sample_block_bytes(stamp, position: Sequence[float] = (), velocity: Sequence[float] = (),
                       effort: Sequence[float] = ()) -> bytes:
    """A block of one sample, serialized (:class:`SampleBlock`)."""
    block = SampleBlock()
    block.add(stamp, position, velocity, effort)
    return block.take()


def sample_block(samples) -> object:
    """Return a trajectory_msgs/JointTrajectory sample block (``Topic.samples``) of
    ``samples``: sensor_msgs/JointState messages (or anything with their fields), one point
    each, in order; joint_names and frame_id from the first."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    samples = list(samples)
    msg = JointTrajectory()
    if not samples:
        msg.joint_names = list(tp.AXES)
        return msg
    first = samples[0]
    msg.header.stamp.sec = first.header.stamp.sec
    msg.header.stamp.nanosec = first.header.stamp.nanosec
    msg.header.frame_id = first.header.frame_id
    msg.joint_names = list(first.name)
    base = first.header.stamp.sec * 1_000_000_000 + first.header.stamp.nanosec
    for m in samples:
        d = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec - base
        p = JointTrajectoryPoint()
        p.positions = [float(v) for v in m.position]
        p.velocities = [float(v) for v in m.velocity]
        p.effort = [float(v) for v in m.effort]
        p.time_from_start = Duration(sec=d // 1_000_000_000, nanosec=d % 1_000_000_000)
        msg.points.append(p)
    return msg
