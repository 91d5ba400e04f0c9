"""What the live view sends, without ROS: its sampling, the tracking error, the JSON messages.

The graph runs at the command rate (1 kHz); a browser plots a few dozen points per second per
series smoothly, and every JSON message costs the viewer's process and the browser alike. The
live view therefore *samples* the graph at :data:`LIVE_RATE_HZ` (50 Hz): at each tick it takes
the newest period of each per-period topic (its readers keep only the newest sample, so the
middleware hands the Python side one message per topic per tick instead of twenty at 1 kHz)
and sends that period's values; about every :func:`decimation`-th period (20 at 1 kHz) is
shown, at the pace of the wall clock. A sample's values are the graph's own values of that
period, not averages, so a plot of the live view lies on the plot of a recorded bag; what
happens between two samples (a 100 Hz dither, a one-period spike) is not shown live (the bag
has every period).

The tracking error of period k is ``e_k = r_k - y_k``: the reference at the period start
(point 2m of the ``reference`` message carrying k; every reference message is kept, they come
ten periods at a time ahead) minus the measured position of ``state`` stamped t_k, the same
pairing by stamp as the adaptive node and the ros engine's ``Collector``
(``validation.reference_rows``). :class:`PeriodJoin` holds the references until then.

Messages are dicts shaped like the ROS messages of the same topics (``header.stamp``, ``name``,
``position``, ...; ``/reference`` as a JointTrajectory with one point, the period's start), so
one Foxglove message path (``/state.position[0]``, ``/reference.points[0].positions[0]``)
reads a live view and a recorded bag alike. Stamps are ``{sec, nsec}``, Foxglove's time shape.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

LIVE_RATE_HZ = 50.0
"""Default rate of the live view's samples [Hz]: smooth in a browser plot, a 50th of the
messages of a 1 kHz graph (seven channels: 350 JSON messages/s instead of 7000)."""


def decimation(command_rate_hz: float, live_rate_hz: float) -> int:
    """Periods per sample, nominally: ``round(command_rate_hz / live_rate_hz)``, at least 1."""
    if not (command_rate_hz > 0 and live_rate_hz > 0):
        raise ValueError('rates must be > 0')
    return max(1, int(round(command_rate_hz / live_rate_hz)))


def stamp(k: int, period_ns: int) -> dict[str, int]:
    """``{sec, nsec}`` of period k (t_k = k Ts as an exact number of ns)."""
    ns = int(k) * int(period_ns)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


@dataclass(frozen=True)
class ErrorSample:
    """The tracking error of one period.

    Attributes
    ----------
    k : period index
    reference : r_k per axis [m] (reference at the period start)
    position : y_k per axis [m] (measured position)
    """

    k: int
    reference: tuple[float, ...]
    position: tuple[float, ...]

    @property
    def error(self) -> tuple[float, ...]:
        """e_k = r_k - y_k per axis [m]."""
        return tuple(r - y for r, y in zip(self.reference, self.position))


class PeriodJoin:
    """Values by period index, until the ``state`` of their period is taken.

    The references of period k arrive ahead of its state (lookahead); they are kept
    (:meth:`stash`) until a state of k is in (:meth:`take`), which also forgets the older
    ones (no later sample is of an earlier period). Memory stays bounded: past ``2 keep``
    entries (no state came for long), those more than ``keep`` periods older than the newest
    are dropped, counted in ``dropped``.
    """

    def __init__(self, keep: int = 4000) -> None:
        self.keep = int(keep)
        self.store: dict[str, dict[int, Any]] = {}
        self.dropped = 0

    def stash(self, name: str, k: int, value: Any) -> None:
        """Keep ``value`` of period ``k`` under ``name``."""
        values = self.store.setdefault(name, {})
        values[k] = value
        if len(values) > 2 * self.keep:
            old = [j for j in values if j < k - self.keep]
            for j in old:
                del values[j]
            self.dropped += len(old)

    def take(self, name: str, k: int) -> Any:
        """The value of period ``k`` under ``name`` (None if it has not come), removed with
        every older one."""
        values = self.store.get(name)
        if not values:
            return None
        value = values.pop(k, None)
        for j in [j for j in values if j < k]:
            del values[j]
        return value


# JSON messages -------------------------------------------------------------------------------

def _finite(values) -> list[float | None]:
    """Floats for JSON (NaN and inf are not JSON: None)."""
    return [float(v) if math.isfinite(v) else None for v in values]


def sample_point(k: int, period_ns: int, names, position=(), velocity=(), effort=()) -> dict:
    """A sample block (``trajectory_msgs/JointTrajectory``-shaped, as the graph's per-period
    topics are) of one point: period k's sample."""
    return {'header': {'stamp': stamp(k, period_ns), 'frame_id': ''},
            'joint_names': list(names),
            'points': [{'positions': _finite(position), 'velocities': _finite(velocity),
                        'accelerations': [], 'effort': _finite(effort),
                        'time_from_start': {'sec': 0, 'nsec': 0}}]}


def reference_point(k: int, period_ns: int, names, r, rd, rdd) -> dict:
    """A ``trajectory_msgs/JointTrajectory``-shaped message of period k with one point, the
    period start (as the batch engine's bags write it)."""
    return {'header': {'stamp': stamp(k, period_ns), 'frame_id': ''},
            'joint_names': list(names),
            'points': [{'positions': _finite(r), 'velocities': _finite(rd),
                        'accelerations': _finite(rdd), 'effort': [],
                        'time_from_start': {'sec': 0, 'nsec': 0}}]}


def tracking_error(sample: ErrorSample, period_ns: int, names) -> dict:
    """The live view's error message of one period: per axis ``e = r - y`` [m] and [nm], its
    norm, and the reference and position it came from."""
    e = sample.error
    msg = {'header': {'stamp': stamp(sample.k, period_ns), 'frame_id': ''},
           'period': int(sample.k), 'reference': _finite(sample.reference),
           'position': _finite(sample.position), 'error': _finite(e),
           'norm_nm': _finite([1e9 * math.hypot(*e)])[0]}
    for name, v in zip(names, e):
        msg[name] = _finite([v])[0]
        msg[f'{name}_nm'] = _finite([1e9 * v])[0]
    return msg


def diagnostic_array(stamp_ns: int, statuses) -> dict:
    """A ``diagnostic_msgs/DiagnosticArray``-shaped message; ``statuses``: (level, name,
    message, hardware_id, {key: value}) each."""
    return {'header': {'stamp': {'sec': stamp_ns // 1_000_000_000,
                                 'nsec': stamp_ns % 1_000_000_000}, 'frame_id': ''},
            'status': [{'level': int(level), 'name': name, 'message': message,
                        'hardware_id': hw, 'values': [{'key': k, 'value': str(v)}
                                                      for k, v in values.items()]}
                       for level, name, message, hw, values in statuses]}


STAGE_TIMING_KEYS = ('periods', 'realtime_factor', 'realtime_factor_run', 'deadline_misses',
                     'input_misses', 'late_periods', 'skipped_periods', 'watchdog_trips',
                     'period_jitter_p50_us', 'period_jitter_p99_us', 'command_lead_p50_us',
                     'clipped_commands', 'refused_inputs')
"""The stage's /diagnostics values the live view also sends as numbers (a plot cannot plot
the strings of a DiagnosticStatus)."""


def stage_timing(node: str, values: dict[str, str]) -> dict:
    """The stage's timing figures of one /diagnostics report as numbers (absent or not a
    number: left out), with the node that reported them (``dahl_plant`` or ``gcs_bridge``)."""
    out: dict[str, Any] = {'node': node}
    for key in STAGE_TIMING_KEYS:
        try:
            v = float(values[key])
        except (KeyError, ValueError):
            continue
        if math.isfinite(v):
            out[key] = v
    return out


# JSON schemas --------------------------------------------------------------------------------

_NUMBERS = {'type': 'array', 'items': {'type': ['number', 'null']}}
_TIME = {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                          'nsec': {'type': 'integer'}}}
_HEADER = {'type': 'object', 'properties': {'stamp': _TIME, 'frame_id': {'type': 'string'}}}

TRAJECTORY_SCHEMA = {
    'title': 'trajectory_msgs/msg/JointTrajectory', 'type': 'object',
    'properties': {'header': _HEADER,
                   'joint_names': {'type': 'array', 'items': {'type': 'string'}},
                   'points': {'type': 'array', 'items': {'type': 'object', 'properties': {
                       'positions': _NUMBERS, 'velocities': _NUMBERS,
                       'accelerations': _NUMBERS, 'effort': _NUMBERS,
                       'time_from_start': _TIME}}}}}
"""The schema of ``reference`` and of the per-period topics' sample blocks."""
ERROR_SCHEMA = {
    'title': 'piezo/TrackingError', 'type': 'object',
    'description': 'tracking error e = r - y of one period (r at the period start, y the '
                   'measured position stamped t_k) [m]; x_nm, y_nm, norm_nm in nm',
    'properties': {'header': _HEADER, 'period': {'type': 'integer'}, 'reference': _NUMBERS,
                   'position': _NUMBERS, 'error': _NUMBERS, 'norm_nm': {'type': 'number'},
                   **{k: {'type': ['number', 'null']}
                      for a in ('x', 'y') for k in (a, f'{a}_nm')}}}
DIAGNOSTICS_SCHEMA = {
    'title': 'diagnostic_msgs/msg/DiagnosticArray', 'type': 'object',
    'properties': {'header': _HEADER, 'status': {'type': 'array', 'items': {
        'type': 'object', 'properties': {
            'level': {'type': 'integer'}, 'name': {'type': 'string'},
            'message': {'type': 'string'}, 'hardware_id': {'type': 'string'},
            'values': {'type': 'array', 'items': {'type': 'object', 'properties': {
                'key': {'type': 'string'}, 'value': {'type': 'string'}}}}}}}}}
STAGE_TIMING_SCHEMA = {
    'title': 'piezo/StageTiming', 'type': 'object',
    'description': "the stage's /diagnostics timing values as numbers",
    'properties': {'node': {'type': 'string'},
                   **{k: {'type': 'number'} for k in STAGE_TIMING_KEYS}}}

ERROR_TOPIC = 'live_view/tracking_error'
"""The live view's own channel of the tracking error (not a ROS topic: not in bags)."""
STAGE_TIMING_TOPIC = 'live_view/stage_timing'
"""The live view's own channel of the stage's timing figures (not in bags)."""
CHANNELS = (('state', TRAJECTORY_SCHEMA), ('reference', TRAJECTORY_SCHEMA),
            ('command', TRAJECTORY_SCHEMA), ('applied_command', TRAJECTORY_SCHEMA),
            ('feedback_command', TRAJECTORY_SCHEMA), ('dither_amplitude', TRAJECTORY_SCHEMA),
            ('/diagnostics', DIAGNOSTICS_SCHEMA), (ERROR_TOPIC, ERROR_SCHEMA),
            (STAGE_TIMING_TOPIC, STAGE_TIMING_SCHEMA))
"""Channel name (relative, as the contract's topics; the node resolves it) and JSON schema of
every channel the live view serves; the first six and /diagnostics are the graph's topics of
the same names, the last two exist only live."""


# the node's parameters -----------------------------------------------------------------------

def _specs():
    from piezo_msgs_py.params import ParamSpec
    return (
        ParamSpec('command_rate_hz', 1000.0, "the graph's command rate 1/Ts, equal to the "
                  "plant's [Hz]", 1.0, 100000.0, read_only=True),
        ParamSpec('rate_hz', LIVE_RATE_HZ, 'samples per second sent to the Foxglove app: at '
                  'each tick the newest period of every topic (about every '
                  'command_rate_hz / rate_hz-th period) [Hz]', 0.1, 1000.0, read_only=True),
        ParamSpec('host', '127.0.0.1', 'address the WebSocket server listens on (0.0.0.0: '
                  'every interface)', read_only=True),
        ParamSpec('port', 8765, 'TCP port of the WebSocket server (the Foxglove app\'s '
                  'default) [port]', 1, 65535, read_only=True),
    )


LIVE_VIEW_SPECS = _specs()


@dataclass(frozen=True)
class LiveViewConfig:
    """The live view's settings (see :data:`LIVE_VIEW_SPECS`)."""

    command_rate_hz: float
    rate_hz: float
    host: str
    port: int

    @property
    def every(self) -> int:
        """Periods per sample, nominally."""
        return decimation(self.command_rate_hz, self.rate_hz)

    @property
    def period(self) -> float:
        """Command period Ts [s]."""
        return 1.0 / self.command_rate_hz


def build_live_view_config(values: dict) -> LiveViewConfig:
    """Builder of the live_view node (ValueError if invalid)."""
    if not str(values['host']).strip():
        raise ValueError('host must not be empty')
    return LiveViewConfig(float(values['command_rate_hz']), float(values['rate_hz']),
                          str(values['host']), int(values['port']))
