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

from functools import lru_cache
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
    """trajectory_msgs/JointTrajectory fields. A message whose points all have the same
    field sizes also carries them as arrays (``arrays``, :class:`PointArrays`; None
    otherwise); its ``points`` are then made from those when first read."""

    __slots__ = ('header', 'joint_names', '_points', 'arrays')

    @property
    def points(self) -> list[PointView]:
        if self._points is None:
            self._points = self.arrays.views()
        return self._points

    @points.setter
    def points(self, value) -> None:
        self._points = value


class PointArrays:
    """The points of a JointTrajectory whose points all have the same field sizes, read in
    one ``struct`` call: ``flat`` holds, per point, each field's size and values, then
    time_from_start's sec and nanosec (``width`` numbers per point). As lists:
    :meth:`field`, ``sec``, ``nanosec``; as (n, size) float64 arrays: ``positions``,
    ``velocities``, ``accelerations``, ``effort`` (made when first read)."""

    __slots__ = ('flat', 'n', 'sizes', 'width', '_array')

    def __init__(self, flat: tuple, n: int, sizes: tuple) -> None:
        self.flat, self.n, self.sizes = flat, n, sizes
        self.width = len(flat) // n if n else 0
        self._array = None

    def field(self, name: str, i: int) -> list[float]:
        """Point i's values of field ``name``."""
        a, b = _spans(self.sizes)[name]
        o = i * self.width
        return list(self.flat[o + a:o + b])

    @property
    def sec(self) -> tuple:
        return self.flat[self.width - 2::self.width]

    @property
    def nanosec(self) -> tuple:
        return self.flat[self.width - 1::self.width]

    @property
    def array(self):
        """``flat`` as an (n, width) float64 array (made when first read)."""
        if self._array is None:
            import numpy as np
            self._array = np.array(self.flat, dtype=np.float64).reshape(self.n, self.width)
        return self._array

    def _values(self, name: str):
        a, b = _spans(self.sizes)[name]
        return self.array[:, a:b]

    positions = property(lambda self: self._values('positions'))
    velocities = property(lambda self: self._values('velocities'))
    accelerations = property(lambda self: self._values('accelerations'))
    effort = property(lambda self: self._values('effort'))

    def views(self) -> list[PointView]:
        """The points as :class:`PointView` (lists of Python floats, as the reader gives)."""
        out = []
        for i, (sec, nsec) in enumerate(zip(self.sec, self.nanosec)):
            p = PointView()
            p.positions, p.velocities, p.accelerations, p.effort = (
                self.field(f, i) for f in _POINT_FIELDS)
            p.time_from_start = Stamp(sec, nsec)
            out.append(p)
        return out


_POINT_FIELDS = ('positions', 'velocities', 'accelerations', 'effort')


@lru_cache(maxsize=64)
def _spans(sizes: tuple) -> dict[str, tuple[int, int]]:
    """Where each field's values lie within one point of :attr:`PointArrays.flat`
    (after its size word), for points of field ``sizes``."""
    out, o = {}, 0
    for name, size in zip(_POINT_FIELDS, sizes):
        out[name] = (o + 1, o + 1 + size)
        o += 1 + size
    return out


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


def _points_bytes(w: _Writer, sizes: tuple, flat: list, n: int) -> None:
    """Append ``n`` points of ``sizes`` in one ``struct`` call: ``flat`` holds per point
    each field's size and values, then time_from_start's sec and nanosec."""
    w.buf += _points_struct((len(w.buf) - 4) % 8, sizes, n).pack(*flat)


def trajectory_bytes(sec: int, nanosec: int, names, points) -> bytes:
    """Serialized trajectory_msgs/JointTrajectory; ``points``: (positions, velocities,
    accelerations, (sec, nanosec) time_from_start) per point (effort empty). Points of one
    layout are written in one ``struct`` call."""
    w = _Writer()
    w.time(sec, nanosec)
    w.string('')
    w.strings(names)
    w.u32(len(points))
    if points:
        pos, vel, acc, _ = points[0]
        sizes = (len(pos), len(vel), len(acc), 0)
        flat: list = []
        for pos, vel, acc, (ds, dns) in points:
            if (len(pos), len(vel), len(acc)) != sizes[:3]:
                break
            flat += (sizes[0], *pos, sizes[1], *vel, sizes[2], *acc, 0, ds, dns)
        else:
            _points_bytes(w, sizes, flat, len(points))
            return bytes(w.buf)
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
    if rows:
        sizes = (len(rows[0][2]), len(rows[0][3]), 0, len(rows[0][4]))
        flat: list = []
        for sec, nsec, pos, vel, eff in rows:
            if (len(pos), len(vel), len(eff)) != (sizes[0], sizes[1], sizes[3]):
                break
            d = (sec - sec0) * 1_000_000_000 + nsec - nsec0
            flat += (sizes[0], *pos, sizes[1], *vel, 0, sizes[3], *eff,
                     d // 1_000_000_000, d % 1_000_000_000)
        else:
            _points_bytes(w, sizes, flat, len(rows))
            return bytes(w.buf)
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


def raw_last_offset_ns(buf: bytes) -> int | None:
    """The last point's time_from_start [ns] of serialized JointTrajectory bytes, read in one
    ``struct`` call without making the points (None unless CDR little endian, well formed,
    with at least one point, every point of the first one's field sizes)."""
    if bytes(buf[:2]) != b'\x00\x01':
        return None
    try:
        r = _Reader(buf)
        r.time()
        r.string()
        for _ in range(r.u32()):
            r.string()
        n = r.u32()
    except struct.error:
        return None
    arrays = _point_arrays(buf, r.pos, n) if n else None
    if arrays is None:
        return None
    return arrays.flat[-2] * 1_000_000_000 + arrays.flat[-1]


def parse_trajectory(buf: bytes) -> Any:
    """A TrajectoryView of serialized JointTrajectory bytes (rclpy's message if not CDR_LE).
    Points of one layout are read as arrays in a few numpy calls (:func:`_point_arrays`),
    any other point by point."""
    if bytes(buf[:2]) != b'\x00\x01':
        return _fallback(buf, 'trajectory_msgs/msg/JointTrajectory')
    r = _Reader(buf)
    m = TrajectoryView()
    stamp = r.time()
    m.header = Header(stamp, r.string())
    m.joint_names = r.strings()
    n = r.u32()
    m.arrays = _point_arrays(buf, r.pos, n) if n else None
    if m.arrays is not None:
        m._points = None
        return m
    m._points = []
    for _ in range(n):
        p = PointView()
        p.positions = r.doubles()
        p.velocities = r.doubles()
        p.accelerations = r.doubles()
        p.effort = r.doubles()
        p.time_from_start = r.time()
        m._points.append(p)
    return m


def _point_sizes(buf: bytes, start: int) -> tuple | None:
    """The field sizes of the point at ``start`` (None if too short)."""
    r = _Reader(buf)
    r.pos = start
    try:
        sizes = []
        for _ in _POINT_FIELDS:
            sizes.append(r.u32())
            if sizes[-1]:
                r._align(8)
            r.pos += 8 * sizes[-1]
    except struct.error:
        return None
    return tuple(sizes)


_POINTS_STRUCTS: dict[tuple, struct.Struct] = {}


def _points_struct(phase: int, sizes: tuple, n: int) -> struct.Struct:
    """One ``struct`` format for ``n`` points of ``sizes`` starting at ``phase`` (offset
    modulo 8 past the encapsulation header): sizes, values and time_from_start of every point,
    with the alignment padding of each; cached."""
    key = (phase, sizes, n)
    st = _POINTS_STRUCTS.get(key)
    if st is None:
        fmt, pos = ['<'], phase
        for _ in range(n):
            for k in sizes:
                pad = -pos % 4
                fmt.append('x' * pad + 'I')
                pos += pad + 4
                if k:
                    pad = -pos % 8
                    fmt.append('x' * pad + 'd' * k)
                    pos += pad + 8 * k
            pad = -pos % 4
            fmt.append('x' * pad + 'iI')
            pos += pad + 8
        if len(_POINTS_STRUCTS) > 256:
            _POINTS_STRUCTS.clear()
        st = _POINTS_STRUCTS[key] = struct.Struct(''.join(fmt))
    return st


def _point_arrays(buf: bytes, start: int, n: int) -> PointArrays | None:
    """The ``n`` points from offset ``start`` in one ``struct`` call, if every point has the
    first one's field sizes; None otherwise (then they are read point by point)."""
    sizes = _point_sizes(buf, start)
    if sizes is None:
        return None
    try:
        flat = _points_struct((start - 4) % 8, sizes, n).unpack_from(buf, start)
    except struct.error:
        return None
    width = len(flat) // n
    col = 0
    for k in sizes:
        if flat[col::width].count(k) != n:
            return None
        col += 1 + k
    return PointArrays(flat, n, sizes)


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
    a = getattr(traj, 'arrays', None)
    if a is not None:  # read in one struct call: slices of it
        for i, (sec, nsec) in enumerate(zip(a.sec, a.nanosec)):
            ns = base + sec * 1_000_000_000 + nsec
            m = JointStateView()
            m.header = Header(Stamp(ns // 1_000_000_000, ns % 1_000_000_000), frame)
            m.name = names
            m.position = a.field('positions', i)
            m.velocity = a.field('velocities', i)
            m.effort = a.field('effort', i)
            out.append(m)
        return out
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
