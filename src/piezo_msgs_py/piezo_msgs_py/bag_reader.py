"""Read rosbag2 bags (MCAP storage) into numpy arrays, with ``rosbags`` and its Jazzy typestore.

Entry points: :func:`bag_info`, :func:`read_joint_states`, :func:`read_trajectory_points`,
:func:`read_parameter_events`, and :func:`open_bag` for anything else. ``bag`` is a bag
directory (with ``metadata.yaml``) or a bare ``.mcap`` file. Every failure is a
:class:`BagError` with a one-line message naming the file and the problem.

Truncated bags: a bag whose MCAP file lost its summary/footer (the recorder was killed while
rewriting it, or the file was cut) cannot be opened by ``rosbags``. The reader then scans the
file record by record with the ``mcap`` library's stream reader up to the first incomplete
record, decodes what it got, and sets ``truncated=True`` in every result instead of failing.

Decoding: ``rclpy.serialization.serialize_message`` (rmw_fastrtps ``rmw_serialize``) returns a
buffer of the *estimated* size, up to several bytes longer than the CDR data (alignment of
empty sequences). ``rosbags`` refuses more than 3 trailing bytes; :func:`decode` accepts them.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
import math
from pathlib import Path
import struct
from typing import Any, NamedTuple

import numpy as np

from .topics import AXES, GAPS_TOPIC

Progress = Callable[[int, int], None]
"""Progress callback: ``progress(messages_done, messages_total)``."""


class BagError(Exception):
    """A bag is missing, lacks a needed topic, or is corrupt (one-line message)."""


def _jazzy():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def decode(typestore: Any, raw: bytes | memoryview, msgtype: str) -> Any:
    """Deserialise CDR ``raw`` as ``msgtype``, tolerating trailing bytes after the message.

    Raises
    ------
    BagError : the bytes are not a valid ``msgtype``
    """
    from rosbags.serde import SerdeError
    try:
        return typestore.deserialize_cdr(raw, msgtype)
    except SerdeError as err:
        if 'size mismatch' not in str(err):
            raise BagError(f'cannot decode {msgtype}: {err}') from None
    msgdef = typestore.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        msg, pos = func(raw[4:], 0, msgdef.cls, typestore)
    except (struct.error, UnicodeDecodeError, ValueError) as err:
        raise BagError(f'cannot decode {msgtype}: {err}') from None
    if pos + 4 > len(raw):  # pragma: no cover - struct.error first
        raise BagError(f'cannot decode {msgtype}: message longer than its data')
    return msg


class _Channel(NamedTuple):
    topic: str
    msgtype: str


@dataclass
class Bag:
    """An opened bag: topic table and a raw message iterator (see :func:`open_bag`).

    Attributes
    ----------
    path : the bag directory or .mcap file
    topics : topic -> message type
    counts : topic -> message count (of what can be read)
    truncated : True if the MCAP file had no valid summary and was read by scanning
    custom_data : metadata.yaml custom_data (empty for a bare .mcap)
    """

    path: Path
    topics: dict[str, str]
    counts: dict[str, int]
    truncated: bool
    custom_data: dict[str, str] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    _reader: Any = None
    _scanned: list[tuple[str, int, int, bytes]] | None = None
    _typestore: Any = None

    @property
    def duration(self) -> float:
        """Time from the first to the last message's receive time [s]."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def message_count(self) -> int:
        """Total number of readable messages."""
        return sum(self.counts.values())

    def close(self) -> None:
        """Close the underlying reader."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def require(self, topic: str) -> str:
        """Return the absolute name of ``topic``; raise BagError if the bag lacks it."""
        name = topic if topic.startswith('/') else '/' + topic
        if name not in self.topics:
            have = ', '.join(sorted(self.topics)) or 'none'
            raise BagError(f'bag {self.path} has no topic {name} (topics: {have})')
        return name

    def messages(self, topics: Iterable[str],
                 progress: Progress | None = None) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, log_time_ns, message)`` of ``topics``, decoded with rosbags."""
        names = {self.require(t) for t in topics}
        total = sum(self.counts.get(n, 0) for n in names)
        done = 0
        for topic, log_time, msgtype, raw in self._raw(names):
            yield topic, log_time, decode(self._typestore, raw, msgtype)
            done += 1
            if progress is not None and (done % 1000 == 0 or done == total):
                progress(done, total)

    def _raw(self, names: set[str]) -> Iterator[tuple[str, int, str, bytes]]:
        if self._scanned is not None:
            for topic, log_time, _, raw in self._scanned:
                if topic in names:
                    yield topic, log_time, self.topics[topic], raw
            return
        from rosbags.highlevel import AnyReaderError
        conns = [c for c in self._reader.connections if c.topic in names]
        try:
            for conn, log_time, raw in self._reader.messages(connections=conns):
                yield conn.topic, log_time, conn.msgtype, raw
        except AnyReaderError as err:  # pragma: no cover - wrapped below in practice
            raise BagError(f'bag {self.path} is corrupt: {err}') from None
        except Exception as err:
            if type(err).__name__ in ('ReaderError', 'AnyReaderError'):
                raise BagError(f'bag {self.path} is corrupt: {err}') from None
            raise


def _metadata(path: Path) -> dict[str, Any] | None:
    """Return the rosbag2_bagfile_information of a bag directory (None for a file)."""
    meta = path / 'metadata.yaml'
    if not path.is_dir() or not meta.is_file():
        return None
    import yaml
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        info['relative_file_paths'] = list(info['relative_file_paths'])
        return info
    except Exception as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise BagError(f'bag {path}: unreadable metadata.yaml: {msg}') from None


def _mcap_files(path: Path, info: dict[str, Any] | None) -> list[Path]:
    if path.is_file():
        return [path]
    if info is not None:
        return [path / Path(p).name for p in info['relative_file_paths']]
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path} is not a rosbag2 bag: no metadata.yaml and no .mcap file')
    return files


def _scan(files: list[Path], typestore: Any) -> tuple[list[tuple[str, int, int, bytes]],
                                                      dict[str, str], bool]:
    """Read MCAP files record by record; return messages, topics and a truncated flag."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Header, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.typesys import get_types_from_msg

    out: list[tuple[str, int, int, bytes]] = []
    topics: dict[str, str] = {}
    truncated = False
    for file in files:
        if not file.is_file():
            raise BagError(f'bag file {file} is missing')
        schemas: dict[int, Schema] = {}
        channels: dict[int, _Channel] = {}
        seen_header = False
        complete = False
        with open(file, 'rb') as f:
            reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
            try:
                for rec in reader.records:
                    if isinstance(rec, Header):
                        seen_header = True
                        if rec.profile != 'ros2':
                            raise BagError(f'{file}: MCAP profile {rec.profile!r} is not ros2')
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec
                        if rec.encoding == 'ros2msg' and rec.name not in typestore.fielddefs:
                            try:
                                typestore.register(
                                    get_types_from_msg(rec.data.decode(), rec.name))
                            except Exception:  # noqa: S110 - type known under another def
                                pass
                    elif isinstance(rec, Channel):
                        schema = schemas.get(rec.schema_id)
                        channels[rec.id] = _Channel(rec.topic, schema.name if schema else '')
                        topics.setdefault(rec.topic, channels[rec.id].msgtype)
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is not None:
                            out.append((ch.topic, rec.log_time, rec.publish_time, rec.data))
                    elif isinstance(rec, Footer):
                        complete = True
            except BagError:
                raise
            except (McapError, struct.error, EOFError, ValueError, OSError) as err:
                if not seen_header:
                    raise BagError(f'{file} is not an MCAP file: {err}') from None
            except Exception as err:  # zstd/lz4 errors on a cut chunk
                if not seen_header:
                    raise BagError(f'{file} is not an MCAP file: {err}') from None
        if not seen_header:
            raise BagError(f'{file} is not an MCAP file (no header)')
        truncated = truncated or not complete
    out.sort(key=lambda m: m[1])
    return out, topics, truncated


def open_bag(bag: str | Path) -> Bag:
    """Open ``bag`` (directory or .mcap); fall back to a scan for a truncated file.

    Raises
    ------
    BagError : missing path, not a bag, or a corrupt (not merely truncated) file
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    path = Path(bag)
    if not path.exists():
        raise BagError(f'bag {path} does not exist')
    info = _metadata(path)
    files = _mcap_files(path, info)
    for file in files:
        if not file.is_file():
            raise BagError(f'bag {path}: file {file.name} listed in metadata.yaml is missing')
        if file.stat().st_size == 0:
            raise BagError(f'bag {path}: file {file.name} is empty')
    custom = {str(k): str(v) for k, v in ((info or {}).get('custom_data') or {}).items()}
    try:
        reader = AnyReader([path], default_typestore=_jazzy())
        reader.open()
    except (AnyReaderError, FileNotFoundError) as err:
        reason = (' '.join(str(a) for a in err.args) or type(err).__name__).splitlines()[0]
        messages, topics, truncated = _scan(files, ts := _jazzy())
        if not truncated:
            raise BagError(f'bag {path} is corrupt: {reason}') from None
        counts = {t: 0 for t in topics}
        for m in messages:
            counts[m[0]] += 1
        times = [m[1] for m in messages]
        return Bag(path, topics, counts, True, custom, min(times, default=0),
                   max(times, default=0), None, messages, ts)
    topics = {}
    counts = {}
    for conn in reader.connections:
        topics[conn.topic] = conn.msgtype
        counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
    count = reader.message_count
    return Bag(path, topics, counts, False, custom, reader.start_time if count else 0,
               reader.end_time - 1 if count else 0, reader, None, reader.typestore)


# ---------------------------------------------------------------------------- results


def bag_info(bag: str | Path) -> dict[str, Any]:
    """Return ``dict(path, topics={name: dict(type, count)}, message_count, duration,
    start, end, truncated, custom_data)``; times in s since the epoch, duration in s."""
    with open_bag(bag) as b:
        return {
            'path': str(b.path),
            'topics': {t: {'type': b.topics[t], 'count': b.counts.get(t, 0)}
                       for t in sorted(b.topics)},
            'message_count': b.message_count,
            'duration': b.duration,
            'start': b.start_ns * 1e-9,
            'end': b.end_ns * 1e-9,
            'truncated': b.truncated,
            'custom_data': dict(b.custom_data),
        }


def dropped_by_topic(bag: str | Path) -> dict[str, int]:
    """topic -> messages ``bag_recorder`` lost while recording ``bag`` (its custom_data
    ``piezo.dropped_by_topic``; empty when it lost none). Adds up to
    ``piezo.dropped_messages``."""
    text = bag_info(bag)['custom_data'].get('piezo.dropped_by_topic', '')
    return {t: int(n) for t, n in (item.rsplit('=', 1) for item in text.split(',') if item)}


def _stamp(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _by_axis(names: list[str], values: Any, axes: tuple[str, ...]) -> list[float]:
    values = list(values)
    if not values:
        return [math.nan] * len(axes)
    if not names:
        names = list(axes[:len(values)])
    index = {n: i for i, n in enumerate(names)}
    return [float(values[index[a]]) if a in index and index[a] < len(values) else math.nan
            for a in axes]


def _check_type(b: Bag, name: str, msgtype: str) -> None:
    if b.topics[name] != msgtype:
        raise BagError(f'bag {b.path}: topic {name} is {b.topics[name]}, not {msgtype}')


def read_joint_states(bag: str | Path, topic: str, axes: tuple[str, ...] = AXES,
                      progress: Progress | None = None) -> dict[str, Any]:
    """Read a per-period topic, one row per sample: sample blocks
    (``trajectory_msgs/msg/JointTrajectory``, ``topics.Topic.samples``: a row per point,
    stamped ``header.stamp + time_from_start``, fields ``positions``, ``velocities``,
    ``effort``) or ``sensor_msgs/msg/JointState`` (a row per message: bags recorded before
    the sample blocks, and other tools' joint states).

    Returns
    -------
    dict with ``t`` (receive time of the row's message [s since the epoch], (n,)), ``t_ns``
    (int64 ns), ``stamp`` (the sample's stamp [s], (n,)), ``position``, ``velocity``,
    ``effort`` ((n, len(axes)), columns in ``axes`` order by joint name, NaN where a sample
    has no value) and ``truncated`` (bool). Units are those of the topic contract.
    """
    with open_bag(bag) as b:
        name = b.require(topic)
        blocks = b.topics[name] == 'trajectory_msgs/msg/JointTrajectory'
        if not blocks:
            _check_type(b, name, 'sensor_msgs/msg/JointState')
        t_ns, stamp, pos, vel, eff = [], [], [], [], []
        for _, log_time, msg in b.messages([name], progress):
            if blocks:
                names = list(msg.joint_names)
                h = msg.header.stamp
                base = h.sec * 1_000_000_000 + h.nanosec
                for p in msg.points:
                    d = p.time_from_start
                    t_ns.append(log_time)
                    stamp.append((base + d.sec * 1_000_000_000 + d.nanosec) * 1e-9)
                    pos.append(_by_axis(names, p.positions, axes))
                    vel.append(_by_axis(names, p.velocities, axes))
                    eff.append(_by_axis(names, p.effort, axes))
                continue
            names = list(msg.name)
            t_ns.append(log_time)
            stamp.append(_stamp(msg.header))
            pos.append(_by_axis(names, msg.position, axes))
            vel.append(_by_axis(names, msg.velocity, axes))
            eff.append(_by_axis(names, msg.effort, axes))
        k = len(axes)
        t_arr = np.asarray(t_ns, dtype=np.int64)
        return {
            't': t_arr * 1e-9,
            't_ns': t_arr,
            'stamp': np.asarray(stamp, dtype=float),
            'position': np.asarray(pos, dtype=float).reshape(-1, k),
            'velocity': np.asarray(vel, dtype=float).reshape(-1, k),
            'effort': np.asarray(eff, dtype=float).reshape(-1, k),
            'truncated': b.truncated,
        }


def read_trajectory_points(bag: str | Path, topic: str, axes: tuple[str, ...] = AXES,
                           progress: Progress | None = None) -> dict[str, Any]:
    """Read a ``trajectory_msgs/msg/JointTrajectory`` topic, one row per command period.

    A message of 2B + 1 points (the graph's ``reference``: start, middle and end of each of B
    periods) gives B rows, period m from point 2m, stamped ``stamp + time_from_start`` of
    that point; any other message (1 point, an even count) gives one row from its first point.

    Returns
    -------
    dict with ``t``, ``t_ns`` (receive time of the message), ``stamp`` as
    :func:`read_joint_states`, ``time_from_start`` [s] of the row's point, ``positions``,
    ``velocities``, ``accelerations`` ((n, len(axes)), NaN if absent), ``n_points`` (points
    of the row's message) and ``truncated``.
    """
    with open_bag(bag) as b:
        name = b.require(topic)
        _check_type(b, name, 'trajectory_msgs/msg/JointTrajectory')
        t_ns, stamp, tfs, npts, pos, vel, acc = [], [], [], [], [], [], []
        nan = [math.nan] * len(axes)
        for _, log_time, msg in b.messages([name], progress):
            names = list(msg.joint_names)
            n = len(msg.points)
            rows = range(0, n - 1, 2) if n >= 3 and n % 2 else range(min(n, 1))
            s0 = _stamp(msg.header)
            for i in rows:
                p = msg.points[i]
                dt = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                t_ns.append(log_time)
                npts.append(n)
                stamp.append(s0 + (dt if i else 0.0))
                tfs.append(dt)
                pos.append(_by_axis(names, p.positions, axes))
                vel.append(_by_axis(names, p.velocities, axes))
                acc.append(_by_axis(names, p.accelerations, axes))
            if not n:
                t_ns.append(log_time)
                npts.append(0)
                stamp.append(s0)
                tfs.append(math.nan)
                pos.append(nan)
                vel.append(nan)
                acc.append(nan)
        k = len(axes)
        t_arr = np.asarray(t_ns, dtype=np.int64)
        return {
            't': t_arr * 1e-9,
            't_ns': t_arr,
            'stamp': np.asarray(stamp, dtype=float),
            'time_from_start': np.asarray(tfs, dtype=float),
            'n_points': np.asarray(npts, dtype=int),
            'positions': np.asarray(pos, dtype=float).reshape(-1, k),
            'velocities': np.asarray(vel, dtype=float).reshape(-1, k),
            'accelerations': np.asarray(acc, dtype=float).reshape(-1, k),
            'truncated': b.truncated,
        }


def read_gap_markers(bag: str | Path, topic: str = GAPS_TOPIC) -> list[dict[str, Any]]:
    """The recorder's gap markers, in order: ``topic`` (the topic with the gap), ``kind``
    ('gap' or 'publisher restarted'), ``from_s`` / ``to_s`` (receive times [s since the
    epoch]), ``silence_s``. An empty list if the bag has no markers."""
    out = []
    with open_bag(bag) as b:
        name = topic if topic.startswith('/') else '/' + topic
        if name not in b.topics:
            return out
        _check_type(b, name, 'diagnostic_msgs/msg/DiagnosticStatus')
        for _, _, msg in b.messages([name]):
            v = {kv.key: kv.value for kv in msg.values}
            out.append(dict(topic=msg.name, kind=msg.message,
                            from_s=int(v.get('from_ns', 0)) * 1e-9,
                            to_s=int(v.get('to_ns', 0)) * 1e-9,
                            silence_s=float(v.get('silence_s', 'nan'))))
    return out


class ParameterRecord(NamedTuple):
    """One parameter of a ``rcl_interfaces/msg/ParameterEvent``.

    Attributes
    ----------
    t : event stamp [s since the epoch] (the time the recorder read a snapshot)
    node : fully qualified node name
    name : parameter name
    value : Python value (None for a deleted or unset parameter)
    kind : 'new', 'changed' or 'deleted'
    """

    t: float
    node: str
    name: str
    value: Any
    kind: str


def parameter_value(value: Any) -> Any:
    """Return the Python value of a ``rcl_interfaces/msg/ParameterValue``."""
    fields = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
              5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
              8: 'double_array_value', 9: 'string_array_value'}
    attr = fields.get(int(value.type))
    if attr is None:
        return None
    out = getattr(value, attr)
    if isinstance(out, np.ndarray):
        return out.tolist()
    if isinstance(out, (list, tuple)):
        return list(out)
    return out


def read_parameter_events(bag: str | Path, topic: str = '/parameter_events',
                          progress: Progress | None = None) -> list[ParameterRecord]:
    """Read every parameter of every ``ParameterEvent`` (snapshots and live changes)."""
    with open_bag(bag) as b:
        name = b.require(topic)
        _check_type(b, name, 'rcl_interfaces/msg/ParameterEvent')
        out: list[ParameterRecord] = []
        for _, _, msg in b.messages([name], progress):
            t = msg.stamp.sec + msg.stamp.nanosec * 1e-9
            for kind, params in (('new', msg.new_parameters), ('changed', msg.changed_parameters),
                                 ('deleted', msg.deleted_parameters)):
                for p in params:
                    value = None if kind == 'deleted' else parameter_value(p.value)
                    out.append(ParameterRecord(t, msg.node, p.name, value, kind))
        return out
