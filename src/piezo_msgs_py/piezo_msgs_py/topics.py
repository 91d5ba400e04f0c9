"""The topic contract of the piezo stage graph, defined once.

Every node, the recorder, the analysis and the README table read this module. Names are
relative, so ``--ros-args -r __ns:=/stage1`` moves a whole stage. Only standard messages
(common_interfaces) are used; the units of every field are stated here.

The per-period signals (state, command, applied_command, feedback_command,
dither_amplitude) travel as sample blocks (``Topic.samples``): one JointTrajectory carries
the samples of several periods, one point each, so a topic costs one message per block, not
one per period (a block of one sample per period in lockstep).

Per command period k (time t_k = k * Ts) the data flow is::

    trajectory_generator --reference(t_j .. t_{j+B-1}), j + B - 1 <= k + lookahead-->
                         (several periods per message, published ahead, buffered)
    inverse_dahl_feedforward: reference(t_k) + dither_amplitude(t_{k-d}) --command(t_k)-->
    dahl_plant: state(t_k) out; u_k = command(t_k) + servo(reference(t_k) - y_k), in-process
    dahl_plant --state(t_k) in blocks--> adaptive_dither_pid --dither_amplitude(t_k)-->
                                                               feedforward (for t_{k+d})

The plant holds u_k = u_ff + u_fb over [t_k, t_k + Ts) (zero-order hold); its servo's u_fb
goes out on ``feedback_command`` for the record. Only the plant's own step depends on y_k
within the period: the reference is a function of time and the feedforward uses the dither
amplitude of d periods earlier, so everything that crosses a process boundary is computed
ahead and sent in bursts. Message stamps carry t_k, so a consumer matches the inputs of one
period by stamp.

This module imports no rclpy; message classes are imported lazily by :func:`message_type`.
"""
from __future__ import annotations

from dataclasses import dataclass
import importlib

AXES = ('x', 'y')
"""Joint names, in this order, in every JointState / JointTrajectory of the graph."""


@dataclass(frozen=True)
class Topic:
    """One topic of the contract.

    Attributes
    ----------
    name : relative topic name
    type : ROS interface name, ``pkg/msg/Type``
    qos : 'control' (reliable, keep last 1000, volatile: a recorder that falls behind by up
        to 1 s at 1 kHz still gets every sample) or 'latched' (reliable, keep last 1,
        transient local) or 'sensor' (best effort, keep last 10)
    fields : field -> meaning with SI unit
    publisher : node that publishes it
    samples : a per-period signal sent as sample blocks: a JointTrajectory whose point i is
        the sample of one period, stamped ``header.stamp + points[i].time_from_start``,
        with the fields of a JointState (``positions``, ``velocities``, ``effort`` for
        ``position``, ``velocity``, ``effort``; ``accelerations`` empty), see
        :data:`SAMPLE_BLOCK`
    """

    name: str
    type: str
    qos: str
    fields: tuple[tuple[str, str], ...]
    publisher: str
    samples: bool = False


SAMPLE_BLOCK = (
    ('header.stamp', 'stamp t_k of the first sample [s]'),
    ('joint_names', "['x', 'y']"),
    ('points[i].time_from_start', "sample i's period start minus header.stamp (i = 0 .. "
     'n - 1, increasing; n <= MAX_SAMPLE_POINTS; n = 1 in lockstep) [s]'))
"""The fields every sample-block topic shares (``Topic.samples``)."""
MAX_SAMPLE_POINTS = 200
"""Most samples a sample block may carry (a larger one is refused whole)."""
BURST_S = 0.02
"""Realtime: the wall time of the periods one message carries in steady state on every
per-period topic (the stage's sample blocks, the reference bursts, the feedforward's
commands, the amplitudes), and how often their consumers poll: :func:`burst_periods`.
Each message costs its publisher, every subscriber and the recorder a fixed amount more than
the numbers in it, so the graph's CPU follows its messages per second: from 10 to 20 periods
a message at 1 kHz, about a quarter less CPU per period (docs/measurements.md, session 17).
A fixed wall time keeps that rate, and the live view's 50 updates a second, at any command
rate. The inputs stay ahead: the reference goes out ``lookahead`` (120) periods ahead, so
the wait for a burst (up to one per hop: state to trajectory to feedforward to stage) costs
some of that lead, not a deadline."""


def burst_periods(period: float) -> int:
    """Periods a realtime per-period message carries at command period ``period`` [s]:
    those of :data:`BURST_S` (20 at 1 kHz, 4 at 200 Hz), at least 1, at most
    :data:`MAX_SAMPLE_POINTS`."""
    if not period > 0:
        raise ValueError(f'period must be > 0 s, got {period!r}')
    return max(1, min(MAX_SAMPLE_POINTS, int(round(BURST_S / period))))


STATE = Topic(
    'state', 'trajectory_msgs/msg/JointTrajectory', 'control',
    SAMPLE_BLOCK + (
     ('points[i].positions', 'measured position x_m at t_k (sensor: coupling, noise, ADC) '
      '[m]'),
     ('points[i].velocities', 'plant velocity dx/dt [m/s]'),
     ('points[i].effort', 'hysteresis force F_h (diagnostic) [N]')),
    'dahl_plant', samples=True)
COMMAND = Topic(
    'command', 'trajectory_msgs/msg/JointTrajectory', 'control',
    SAMPLE_BLOCK + (
     ('points[i].effort', 'feedforward voltage u_ff for period t_k (with A_eff of period '
      'k - amplitude_delay; realtime: the newest A_eff come by then), sent ahead; the plant '
      'holds u_ff + u_fb over [t_k, t_k + Ts) [V]'),),
    'inverse_dahl_feedforward', samples=True)
APPLIED_COMMAND = Topic(
    'applied_command', 'trajectory_msgs/msg/JointTrajectory', 'control',
    SAMPLE_BLOCK + (
     ('points[i].effort', 'voltage actually applied over [t_k, t_k + Ts), after limits and '
      'DAC [V]'),),
    'dahl_plant', samples=True)
REFERENCE = Topic(
    'reference', 'trajectory_msgs/msg/JointTrajectory', 'control',
    (('header.stamp', 'start t_k of the first period the message carries [s]'),
     ('joint_names', "['x', 'y']"),
     ('points[i].time_from_start', 'i Ts/2, i = 0 .. 2B: start, middle and end of each of '
      'the B periods t_k .. t_{k+B-1} (period m: points 2m, 2m+1, 2m+2; B <= 100) [s]; '
      'published lookahead periods ahead, one message per burst'),
     ('points[i].positions', 'reference r [m]'),
     ('points[i].velocities', "reference r' [m/s]"),
     ('points[i].accelerations', "reference r'' [m/s^2]")),
    'trajectory_generator')
FEEDBACK_COMMAND = Topic(
    'feedback_command', 'trajectory_msgs/msg/JointTrajectory', 'control',
    SAMPLE_BLOCK + (
     ('points[i].effort', "position servo voltage u_fb the stage added to command in "
      'period t_k (its own servo, in the period step; 0 while servo.enabled is false) [V]'),),
    'dahl_plant', samples=True)
DITHER_AMPLITUDE = Topic(
    'dither_amplitude', 'trajectory_msgs/msg/JointTrajectory', 'control',
    SAMPLE_BLOCK + (
     ('points[i].positions', 'effective dither amplitude A_eff = A * dither_unit of period '
      't_k [m]; the feedforward of t_{k+d} uses it (d = amplitude_delay; realtime: of the '
      'periods it computes until a newer one comes)'),
     ('points[i].velocities', 'tracking error measure e_t (sliding RMS of r - x_m) [m]'),
     ('points[i].effort', 'dimensionless dither level A, in [A_min, A_max]')),
    'adaptive_dither_pid', samples=True)
CLOCK = Topic(
    '/clock', 'rosgraph_msgs/msg/Clock', 'sensor',
    (('clock', 'simulated time t_k, lockstep mode only [s]'),),
    'dahl_plant')
DIAGNOSTICS = Topic(
    '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'control',
    (('status[].values', 'rate_hz, deadline_misses, clipped_commands, refused_inputs, '
      'parameter_refusals, ...'),),
    'every node')
PARAMETER_EVENTS = Topic(
    '/parameter_events', 'rcl_interfaces/msg/ParameterEvent', 'control',
    (('changed_parameters', 'every accepted parameter change'),),
    'every node (rclpy)')

ALL_TOPICS = (STATE, COMMAND, APPLIED_COMMAND, REFERENCE, FEEDBACK_COMMAND, DITHER_AMPLITUDE,
              CLOCK, DIAGNOSTICS, PARAMETER_EVENTS)


def message_type(topic: Topic):
    """Return the Python message class of ``topic`` (imports the message package)."""
    pkg, _, cls = topic.type.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def qos_profile(topic: Topic, depth: int | None = None):
    """Return the rclpy QoSProfile of ``topic`` (imports rclpy)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if topic.qos == 'sensor':
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or 10,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    if topic.qos == 'latched':
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or 1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or 1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def markdown_table() -> str:
    """Return the contract as a Markdown table (the topic table of docs/topics.md; a sample
    block's shared fields, :data:`SAMPLE_BLOCK`, are :func:`sample_block_table`)."""
    rows = ['| topic | type | QoS | publisher | fields (units) |', '|---|---|---|---|---|']
    for t in ALL_TOPICS:
        own = t.fields[len(SAMPLE_BLOCK):] if t.samples else t.fields
        fields = '<br>'.join(['sample block, one period a point:'] * t.samples
                             + [f'`{f}`: {m}' for f, m in own])
        rows.append(f'| `{t.name}` | `{t.type}` | {t.qos} | {t.publisher} | {fields} |')
    return '\n'.join(rows)


def sample_block_table() -> str:
    """The fields every sample-block topic shares, as a Markdown table."""
    rows = ['| field | meaning (units) |', '|---|---|']
    rows += [f'| `{f}` | {m} |' for f, m in SAMPLE_BLOCK]
    return '\n'.join(rows)


GAPS_TOPIC = '/bag_recorder/gaps'
"""Bag-only topic: ``bag_recorder``'s gap markers (``diagnostic_msgs/msg/DiagnosticStatus``;
name = the topic with the gap, message = 'gap' or 'publisher restarted', values from_ns,
to_ns [ns, receive time], silence_s [s]). Nothing publishes it on the graph."""
