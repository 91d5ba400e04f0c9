"""rosbag2 (MCAP storage) bag writer, laid out as ``ros2 bag record -s mcap`` does on Jazzy.

A bag is a directory ``<dir>/`` holding ``metadata.yaml`` (rosbag2_bagfile_information,
version 9) and one MCAP file ``<dir>/<dirname>_0.mcap`` (profile ``ros2``; one ``ros2msg``
schema per message type, whose data is the full definition text with all dependencies in
rosbag2's ``====...\\nMSG: pkg/Type`` concatenated form; one ``cdr`` channel per topic with
the ``offered_qos_profiles`` and ``topic_type_hash`` metadata; messages with log_time = receive
time and publish_time = send time, both in ns since the epoch).

The writer needs no ROS: it takes already serialised CDR bytes. Message definitions come from
the ``share/<pkg>/msg/<Type>.msg`` files of an install prefix (and the type hashes from the
``.json`` files beside them), found like ament does through ``AMENT_PREFIX_PATH``, with the
running interpreter's prefix as fallback.

Crash safety
------------
An MCAP file is only readable by ``rosbags`` once it ends in a summary, a footer and the closing
magic: ``rosbags`` seeks to the last 37 bytes first and refuses a file without them
("File end magic is invalid."), and the ``mcap`` writer writes them only in ``finish()``. So
:meth:`BagWriter.flush` (called at least every ``flush_period_s``) keeps the file *finished* on
disk: it seeks back over the previous summary, writes the open chunk there, then lets the
``mcap`` writer write a complete summary (schemas, channels, statistics, chunk index) + footer
again, flushes and fsyncs, and then rewrites ``metadata.yaml`` atomically (temp file + rename).
A process killed at any other moment therefore leaves a bag that ``rosbags`` opens with every
message up to the last flush. Only a kill inside the rewrite itself (a few ms per flush) leaves
a file whose footer is missing or stale; :mod:`piezo_msgs_py.bag_reader` then falls back to a
sequential record scan and flags the result ``truncated``. Chunks are closed only by
:meth:`flush` (``chunk_size`` is large), so no chunk is ever written over the summary between
flushes (a flush is forced when half of ``chunk_size`` is pending).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
import json
import os
from pathlib import Path
import re
import sys
import time
from types import TracebackType
from typing import Any

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
import yaml

ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9
SEPARATOR = '=' * 80 + '\n'
"""Line between the definitions of a rosbag2 ``ros2msg`` schema."""

DROPPED_KEY = 'piezo.dropped_messages'
"""custom_data key of the number of messages the recorder received but could not write."""

_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'))
# rosbag2's LocalMessageDefinitionSource regex: the type at the start of every field line.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}


class BagWriteError(RuntimeError):
    """A bag could not be created or written (path exists, unknown type, closed writer)."""


# ---------------------------------------------------------------------------- definitions


def share_dirs() -> list[Path]:
    """Return the ``share`` directories searched for message definitions, in order."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / 'share'
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


def _split_type(name: str) -> tuple[str, str, str]:
    """Split ``pkg/msg/Type`` or ``pkg/Type`` into (pkg, 'msg', Type)."""
    parts = name.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise BagWriteError(f'message type name {name!r} is not pkg/msg/Type')


class MessageDefinitions:
    """Full ``ros2msg`` definition texts and RIHS01 type hashes, read from ``share/``.

    Parameters
    ----------
    dirs : share directories to search; default :func:`share_dirs`
    """

    def __init__(self, dirs: Iterable[Path | str] | None = None) -> None:
        self._dirs = [Path(d) for d in (share_dirs() if dirs is None else dirs)]
        self._texts: dict[tuple[str, str, str], str] = {}

    def _file(self, pkg: str, ns: str, typ: str, ext: str) -> Path:
        for d in self._dirs:
            path = d / pkg / ns / f'{typ}{ext}'
            if path.is_file():
                return path
        raise BagWriteError(
            f'no definition {pkg}/{ns}/{typ}{ext} in {[str(d) for d in self._dirs]}')

    def _text(self, key: tuple[str, str, str]) -> str:
        if key not in self._texts:
            self._texts[key] = self._file(*key, '.msg').read_text(encoding='utf-8')
        return self._texts[key]

    @staticmethod
    def dependencies(text: str, package: str) -> list[str]:
        """Return the sorted ``pkg/Type`` names of the non-primitive field types of ``text``."""
        deps = set()
        for match in _FIELD_TYPE.finditer(text):
            typ = match.group(1)
            if typ in _PRIMITIVES:
                continue
            deps.add(typ if '/' in typ else f'{package}/{typ}')
        return sorted(deps)

    def full_text(self, msg_type: str) -> str:
        """Return the definition of ``msg_type`` with all dependencies, as rosbag2 writes it.

        The root text comes first; each dependency follows once, depth first in sorted order,
        as ``\\n`` + 80 ``=`` + ``\\nMSG: pkg/Type\\n`` + its text.
        """
        seen: set[str] = set()

        def append(pkg: str, ns: str, typ: str, depth: int) -> str:
            if depth <= 0:
                raise BagWriteError(f'recursion too deep resolving {msg_type}')
            text = self._text((pkg, ns, typ))
            out = text
            for dep in self.dependencies(text, pkg):
                if dep in seen:
                    continue
                seen.add(dep)
                dpkg, dns, dtyp = _split_type(dep)
                out += '\n' + SEPARATOR + f'MSG: {dep}\n' + append(dpkg, dns, dtyp, depth - 1)
            return out

        return append(*_split_type(msg_type), 50)

    def type_hash(self, msg_type: str) -> str:
        """Return the ``RIHS01_...`` hash of ``msg_type`` from its ``.json`` description."""
        pkg, ns, typ = _split_type(msg_type)
        data = json.loads(self._file(pkg, ns, typ, '.json').read_text(encoding='utf-8'))
        full = f'{pkg}/{ns}/{typ}'
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == full:
                return str(entry['hash_string'])
        raise BagWriteError(f'no type hash for {full}')


# ---------------------------------------------------------------------------- QoS


def qos_profile_dict(reliability: str = 'reliable', durability: str = 'volatile',
                     history: str = 'unknown', depth: int = 0,
                     liveliness: str = 'automatic',
                     deadline: Mapping[str, int] | None = None,
                     lifespan: Mapping[str, int] | None = None,
                     liveliness_lease_duration: Mapping[str, int] | None = None,
                     avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """Return one offered QoS profile as rosbag2 (metadata version 9) serialises it.

    Policy values are the lower-case rmw names (``reliable``, ``best_effort``, ``volatile``,
    ``transient_local``, ``keep_last``, ``unknown``, ...); durations are ``{sec, nsec}`` with
    rmw's "infinite" (2**63 - 1 ns) as default. Offered profiles come from the publishers'
    endpoint info, which carries no history: rosbag2 writes ``unknown`` / depth 0 then.
    """
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(deadline or _INFINITE),
        'lifespan': dict(lifespan or _INFINITE),
        'liveliness': liveliness,
        'liveliness_lease_duration': dict(liveliness_lease_duration or _INFINITE),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


class _IndentDumper(yaml.SafeDumper):
    """YAML dumper that indents sequences inside mappings, like yaml-cpp (rosbag2) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_MARK = 1_357_924_680_135_792_000
"""Placeholders of metadata_text's template: 19 digits, as long as the longest number in a
bag's metadata (2^63 - 1, an infinite QoS duration), so none is part of another number."""


def _dump(data: Any) -> str:
    return yaml.dump(data, Dumper=_IndentDumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 16)


def dump_qos_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """Return the YAML string rosbag2 stores as the ``offered_qos_profiles`` channel metadata."""
    if not profiles:
        return '[]'
    return _dump([dict(p) for p in profiles]).rstrip('\n')


# ---------------------------------------------------------------------------- writer


class _Topic:
    __slots__ = ('name', 'type', 'qos', 'type_hash', 'channel_id', 'count')

    def __init__(self, name: str, msg_type: str, qos: list[dict[str, Any]], type_hash: str,
                 channel_id: int) -> None:
        self.name = name
        self.type = msg_type
        self.qos = qos
        self.type_hash = type_hash
        self.channel_id = channel_id
        self.count = 0


class BagWriter:
    """Write a rosbag2 MCAP bag directory from serialised CDR messages.

    Use as a context manager (``finish()`` on exit) or call :meth:`open` / :meth:`finish`.
    Not thread-safe: one thread writes, or the caller holds a lock.

    Parameters
    ----------
    path : bag directory to create; must not exist (an empty directory is accepted)
    flush_period_s : :meth:`write` / :meth:`maybe_flush` flush at least this often [s]
    compression : chunk compression, 'none' (rosbag2's default), 'zstd' or 'lz4'
    chunk_size : a flush is forced once half this many bytes are pending [bytes]
    fsync : fsync the MCAP file and metadata.yaml on every flush (power-loss safety)
    definitions : source of message definitions; default reads ``share/`` directories
    """

    def __init__(self, path: str | os.PathLike[str], *, flush_period_s: float = 0.5,
                 compression: str = 'none', chunk_size: int = 64 * 1024 * 1024,
                 fsync: bool = True, definitions: MessageDefinitions | None = None) -> None:
        self.path = Path(path)
        if flush_period_s <= 0.0:
            raise BagWriteError(f'flush_period_s must be > 0, got {flush_period_s}')
        compressions = {'none': CompressionType.NONE, '': CompressionType.NONE,
                        'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}
        if compression not in compressions:
            raise BagWriteError(f'unknown compression {compression!r}; use none, zstd or lz4')
        self.flush_period_s = float(flush_period_s)
        self._compression = compressions[compression]
        self._chunk_size = int(chunk_size)
        self._fsync = bool(fsync)
        self._defs = definitions or MessageDefinitions()
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self.metadata_path = self.path / 'metadata.yaml'
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._custom: dict[str, str] = {}
        self._meta_template: tuple | None = None  # see metadata_text
        self._stream: Any = None
        self._mcap: McapWriter | None = None
        self._summary_offsets: list[Any] | None = None
        self._data_end = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._count = 0
        self._last_flush = 0.0
        self._pending = 0
        self._dirty = False
        self.dropped = 0
        self.flushes = 0
        self.finished = False

    # -- lifecycle

    def open(self) -> BagWriter:
        """Create the directory and the MCAP file, write a first (empty) finished state."""
        if self._mcap is not None or self.finished:
            raise BagWriteError(f'bag {self.path} already opened')
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagWriteError(f'bag path {self.path} exists already, not overwriting')
        self.path.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.mcap_path, 'w+b')  # noqa: SIM115 - closed in finish()
        self._mcap = McapWriter(self._stream, chunk_size=self._chunk_size,
                                compression=self._compression, index_types=IndexType.ALL,
                                use_chunking=True, use_statistics=True,
                                use_summary_offsets=True)
        # finish() is called once per flush; the mcap writer appends its summary offsets each
        # time, so they are cleared before each call (or left out if the list is not there).
        offsets = getattr(self._mcap, '_Writer__summary_offsets', None)
        if isinstance(offsets, list):
            self._summary_offsets = offsets
        else:  # pragma: no cover - other mcap versions
            self._mcap = McapWriter(self._stream, chunk_size=self._chunk_size,
                                    compression=self._compression, use_summary_offsets=False)
        self._custom.setdefault(DROPPED_KEY, str(self.dropped))
        self._mcap.start(profile='ros2', library='piezo_msgs_py.bag (mcap-python)')
        self._mcap.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})
        self._mcap.flush()
        self._data_end = self._stream.tell()
        self.flush()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.finish()

    def finish(self) -> None:
        """Write the final summary and metadata.yaml, close the file (idempotent)."""
        if self.finished or self._mcap is None:
            self.finished = True
            return
        self.flush()
        self._stream.close()
        self._mcap = None
        self.finished = True

    close = finish

    # -- topics and messages

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> message type of every registered topic."""
        return {t.name: t.type for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return self._count

    def counts(self) -> dict[str, int]:
        """Topic name -> number of messages written."""
        return {t.name: t.count for t in self._topics.values()}

    def has_topic(self, name: str) -> bool:
        """Return True if ``name`` is registered."""
        return name in self._topics

    def add_topic(self, name: str, msg_type: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
                  type_description_hash: str | None = None) -> int:
        """Register a topic (MCAP schema + channel) and return its channel id.

        Parameters
        ----------
        name : absolute topic name
        msg_type : ``pkg/msg/Type``
        offered_qos_profiles : the publishers' QoS, see :func:`qos_profile_dict`
        type_description_hash : RIHS01 hash; default read from the type's ``.json``
        """
        mcap = self._require_open()
        if name in self._topics:
            topic = self._topics[name]
            if topic.type != msg_type:
                raise BagWriteError(
                    f'topic {name} registered as {topic.type}, cannot add as {msg_type}')
            return topic.channel_id
        _split_type(msg_type)
        type_hash = type_description_hash or self._defs.type_hash(msg_type)
        if msg_type not in self._schemas:
            text = self._defs.full_text(msg_type)
            self._schemas[msg_type] = mcap.register_schema(
                name=msg_type, encoding='ros2msg', data=text.encode('utf-8'))
        qos = [dict(p) for p in offered_qos_profiles]
        channel_id = mcap.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[msg_type],
            metadata={'offered_qos_profiles': dump_qos_profiles(qos),
                      'topic_type_hash': type_hash})
        self._topics[name] = _Topic(name, msg_type, qos, type_hash, channel_id)
        self._dirty = True
        return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Write one serialised message on a registered topic.

        Parameters
        ----------
        topic : registered topic name
        data : CDR bytes (with the 4-byte encapsulation header, as rmw delivers them)
        log_time_ns : receive time [ns since the epoch]
        publish_time_ns : send time [ns]; default ``log_time_ns``
        """
        mcap = self._require_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagWriteError(f'topic {topic} is not registered in bag {self.path}')
        log_time_ns = int(log_time_ns)
        mcap.add_message(channel_id=entry.channel_id, log_time=log_time_ns, data=bytes(data),
                         publish_time=log_time_ns if publish_time_ns is None
                         else int(publish_time_ns))
        entry.count += 1
        self._count += 1
        if self._t_min is None or log_time_ns < self._t_min:
            self._t_min = log_time_ns
        if log_time_ns > self._t_max:
            self._t_max = log_time_ns
        self._dirty = True
        self._pending += len(data) + 40
        if self._pending >= self._chunk_size // 2:
            self.flush()  # never let the mcap writer close a chunk over the summary itself
        else:
            self.maybe_flush()

    def set_custom_data(self, key: str, value: str) -> None:
        """Set a metadata.yaml custom_data entry (written at the next flush)."""
        self._custom[str(key)] = str(value)
        self._dirty = True

    def add_dropped(self, n: int = 1) -> None:
        """Count ``n`` messages received but not written (custom_data ``DROPPED_KEY``)."""
        self.dropped += int(n)
        self._custom[DROPPED_KEY] = str(self.dropped)
        self._dirty = True

    # -- flushing

    def maybe_flush(self, now: float | None = None) -> bool:
        """Flush if ``flush_period_s`` has passed since the last flush; return True if done."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= self.flush_period_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Make everything written so far durable and readable (see the module docstring)."""
        mcap = self._require_open()
        self._last_flush = time.monotonic()
        if self.flushes and not self._dirty:
            return
        self._stream.seek(self._data_end)
        mcap.flush()  # the open chunk and its message indexes, over the old summary
        self._data_end = self._stream.tell()
        if self._summary_offsets is not None:
            self._summary_offsets.clear()
        mcap.finish()  # data end, summary, footer, magic; the stream stays open
        self._stream.truncate()
        self._stream.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._write_metadata()
        self._pending = 0
        self._dirty = False
        self.flushes += 1

    def metadata(self) -> dict[str, Any]:
        """Return the ``metadata.yaml`` content for the current state."""
        start = self._t_min if self._t_min is not None else 0
        duration = self._t_max - start if self._t_min is not None else 0
        return self._metadata(start, duration, self._count,
                              [t.count for t in self._topics.values()])

    def metadata_text(self) -> str:
        """``metadata.yaml`` for the current state: what ``_dump(self.metadata())`` gives,
        from a template dumped once per set of topics and custom data (PyYAML took 10-30 ms
        per dump, at every flush), its numbers filled in."""
        key = (len(self._topics), tuple(self._custom.items()))
        if self._meta_template is None or self._meta_template[0] != key:
            n = len(self._topics)
            marks = [_MARK + i for i in range(n + 3)]
            text = _dump(self._metadata(marks[0], marks[1], marks[2], marks[3:]))
            self._meta_template = (key, text, [str(m) for m in marks])
        _, text, marks = self._meta_template
        start = self._t_min if self._t_min is not None else 0
        duration = self._t_max - start if self._t_min is not None else 0
        values = [start, duration, self._count] + [t.count for t in self._topics.values()]
        for mark, v in zip(marks, values):
            text = text.replace(mark, str(int(v)))
        return text

    def _metadata(self, start, duration, count, counts) -> dict[str, Any]:
        name = self.mcap_path.name
        topics = [{
            'topic_metadata': {
                'name': t.name,
                'type': t.type,
                'serialization_format': 'cdr',
                'offered_qos_profiles': [dict(p) for p in t.qos],
                'type_description_hash': t.type_hash,
            },
            'message_count': c,
        } for t, c in zip(self._topics.values(), counts)]
        info = {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [name],
            'files': [{
                'path': name,
                'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': duration},
                'message_count': count,
            }],
            'custom_data': dict(self._custom) or None,
            'ros_distro': ROS_DISTRO,
        }
        return {'rosbag2_bagfile_information': info}

    def _write_metadata(self) -> None:
        tmp = self.metadata_path.with_name('metadata.yaml.tmp')
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(self.metadata_text())
            f.flush()
            if self._fsync:
                os.fsync(f.fileno())
        os.replace(tmp, self.metadata_path)

    def _require_open(self) -> McapWriter:
        if self._mcap is None:
            state = 'finished' if self.finished else 'not opened'
            raise BagWriteError(f'bag {self.path} is {state}')
        return self._mcap
