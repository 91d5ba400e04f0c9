"""CDR (XCDR1, little endian) of the graph's two message types, by hand.

The nodes publish and take ``sensor_msgs/JointState`` and ``trajectory_msgs/JointTrajectory``
(the reference, and the sample blocks of the per-period topics: :func:`sample_block_bytes`,
:func:`samples_of`) as serialized bytes (rclpy raw publish / ``raw=True`` subscriptions):
rclpy's conversion between its Python message classes and C costs about 30 us per message
taken and 15 us per message published on this machine, several times what these few fields
need with ``struct``.
The bytes are exactly what ``rclpy.serialization.serialize_message`` produces (tested), so
every other participant (recorder, tools, tests) sees ordinary messages.

Parsed messages are light views with the attributes the nodes and
``piezo_msgs_py.validation`` read (``header.stamp.sec``, ``name``, ``position`` ...; lists of
Python floats); a big-endian or otherwise unexpected buffer is deserialized by rclpy instead.
"""
from __future__ import annotations

import struct
from typing import Any

_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
_HEAD = b'\x00\x01\x00\x00'  # CDR_LE encapsulation, options 0


class Stamp:
    """builtin_interfaces/Time (or Duration) fields."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec = sec
        self.nanosec = nanosec


class Header:
    """std_msgs/Header fields."""

    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp: Stamp, frame_id: str) -> None:
        self.stamp = stamp
        self.frame_id = frame_id


class JointStateView:
    """sensor_msgs/JointState fields (lists)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')


class PointView:
    """trajectory_msgs/JointTrajectoryPoint fields (lists; time_from_start a Stamp)."""

    __slots__ = ('positions', 'velocities', 'accelerations', 'effort', 'time_from_start')


class TrajectoryView:
    """trajectory_msgs/JointTrajectory fields."""

    __slots__ = ('header', 'joint_names', 'points')


# writing -----------------------------------------------------------------------------------

class _Writer:
    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(_HEAD)

    def _align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += _U32.pack(v)

    def time(self, sec: int, nanosec: int) -> None:
        self._align(4)
        self.buf += _TIME.pack(sec, nanosec)

    def string(self, s: str) -> None:
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b'\x00'

    def strings(self, items) -> None:
        self.u32(len(items))
        for s in items:
            self.string(s)

    def doubles(self, values) -> None:
        n = len(values)
        self.u32(n)
        if n:
            self._align(8)
            self.buf += struct.pack(f'<{n}d', *values)


def joint_state_bytes(sec: int, nanosec: int, names, position=(), velocity=(),
                      effort=()) -> bytes:
    """Serialized sensor_msgs/JointState (empty frame_id)."""
    w = _Writer()
    w.time(sec, nanosec)
    w.string('')
    w.strings(names)
    w.doubles(position)
    w.doubles(velocity)
    w.doubles(effort)
    return bytes(w.buf)


def trajectory_bytes(sec: int, nanosec: int, names, points) -> bytes:
    """Serialized trajectory_msgs/JointTrajectory; ``points``: (positions, velocities,
    accelerations, (sec, nanosec) time_from_start) per point (effort empty)."""
    w = _Writer()
    w.time(sec, nanosec)
    w.string('')
    w.strings(names)
    w.u32(len(points))
    for pos, vel, acc, (ds, dns) in points:
        w.doubles(pos)
        w.doubles(vel)
        w.doubles(acc)
        w.doubles(())
        w.time(ds, dns)
    return bytes(w.buf)


def sample_block_bytes(names, rows) -> bytes:
    """Serialized trajectory_msgs/JointTrajectory of a sample block: ``rows`` is one
    (sec, nanosec, position, velocity, effort) per sample, in time order; header.stamp is the
    first sample's stamp, and each point's time_from_start its stamp minus that (exact in ns;
    accelerations empty)."""
    w = _Writer()
    sec0, nsec0 = (rows[0][0], rows[0][1]) if rows else (0, 0)
    w.time(sec0, nsec0)
    w.string('')
    w.strings(names)
    w.u32(len(rows))
    for sec, nsec, pos, vel, eff in rows:
        d = (sec - sec0) * 1_000_000_000 + nsec - nsec0
        w.doubles(pos)
        w.doubles(vel)
        w.doubles(())
        w.doubles(eff)
        w.time(d // 1_000_000_000, d % 1_000_000_000)
    return bytes(w.buf)


# reading -----------------------------------------------------------------------------------

class _Reader:
    __slots__ = ('buf', 'pos')

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.pos = 4

    def _align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def u32(self) -> int:
        self._align(4)
        v = _U32.unpack_from(self.buf, self.pos)[0]
        self.pos += 4
        return v

    def time(self) -> Stamp:
        self._align(4)
        sec, nsec = _TIME.unpack_from(self.buf, self.pos)
        self.pos += 8
        return Stamp(sec, nsec)

    def string(self) -> str:
        n = self.u32()
        s = bytes(self.buf[self.pos:self.pos + n - 1]).decode(errors='replace')
        self.pos += n
        return s

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.u32())]

    def doubles(self) -> list[float]:
        n = self.u32()
        if not n:
            return []
        self._align(8)
        v = list(struct.unpack_from(f'<{n}d', self.buf, self.pos))
        self.pos += 8 * n
        return v


def _fallback(buf: bytes, type_name: str) -> Any:
    from rclpy.serialization import deserialize_message

    from .ros_util import message_class
    return deserialize_message(bytes(buf), message_class(type_name))


def parse_joint_state(buf: bytes) -> Any:
    """A JointStateView of serialized JointState bytes (rclpy's message if not CDR_LE)."""
    if bytes(buf[:2]) != b'\x00\x01':
        return _fallback(buf, 'sensor_msgs/msg/JointState')
    r = _Reader(buf)
    m = JointStateView()
    stamp = r.time()
    m.header = Header(stamp, r.string())
    m.name = r.strings()
    m.position = r.doubles()
    m.velocity = r.doubles()
    m.effort = r.doubles()
    return m


def raw_point_count(buf: bytes) -> int | None:
    """``points`` size of serialized JointTrajectory bytes, read without parsing the points
    (None unless CDR little endian and well formed up to there)."""
    if bytes(buf[:2]) != b'\x00\x01':
        return None
    try:
        r = _Reader(buf)
        r.time()
        r.string()
        for _ in range(r.u32()):
            r.string()
        return r.u32()
    except struct.error:
        return None


def parse_trajectory(buf: bytes) -> Any:
    """A TrajectoryView of serialized JointTrajectory bytes (rclpy's message if not CDR_LE)."""
    if bytes(buf[:2]) != b'\x00\x01':
        return _fallback(buf, 'trajectory_msgs/msg/JointTrajectory')
    r = _Reader(buf)
    m = TrajectoryView()
    stamp = r.time()
    m.header = Header(stamp, r.string())
    m.joint_names = r.strings()
    m.points = []
    for _ in range(r.u32()):
        p = PointView()
        p.positions = r.doubles()
        p.velocities = r.doubles()
        p.accelerations = r.doubles()
        p.effort = r.doubles()
        p.time_from_start = r.time()
        m.points.append(p)
    return m


def samples_of(traj: Any) -> list[JointStateView]:
    """The samples of a sample block (a JointTrajectory: this module's view or rclpy's
    message), one JointStateView per point: header.stamp + the point's time_from_start,
    name = joint_names, position / velocity / effort = the point's positions / velocities /
    effort (lists)."""
    h = traj.header.stamp
    base = h.sec * 1_000_000_000 + h.nanosec
    frame = traj.header.frame_id
    names = list(traj.joint_names)
    out = []
    for p in traj.points:
        d = p.time_from_start
        ns = base + d.sec * 1_000_000_000 + d.nanosec
        m = JointStateView()
        m.header = Header(Stamp(ns // 1_000_000_000, ns % 1_000_000_000), frame)
        m.name = names
        m.position = list(p.positions)
        m.velocity = list(p.velocities)
        m.effort = list(p.effort)
        out.append(m)
    return out
