"""ROS parameters of the controller nodes: specs, builders and the maps from the core configs.

One builder per node turns the full parameter mapping into the core's validated objects
(``AdaptiveDitherParams``, ``PidGains``, ``AxisParams``, ``DitherParams``, a trajectory); a
``ValueError`` from them is the refusal reason (``piezo_msgs_py.params.ParameterSet`` is the
one place that calls them). The inverse maps (:func:`trajectory_values`,
:func:`controller_values`) give the parameters that make the graph compute what
``closed_loop.run_closed_loop`` computes for a (trajectory, ControllerConfig); the YAML files
in ``config/`` are :func:`profile_yaml` of each profile.

Live (take effect on the next command period): every gain, limit, dither amplitude, waveform,
frequency and seed, the controller's model (the hats), the trajectory's shape and numbers,
``enabled``, ``adaptive_amplitude`` (the position servo's gains are the stage's
``servo.*``, :func:`servo_values`). Read-only: ``command_rate_hz``,
``lookahead``, ``mode``, ``dahl_form`` and ``evaluation`` (structure of the inverse model).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
import math

from piezo_msgs_py.params import ParamSpec, Value
from piezo_msgs_py.topics import burst_periods, MAX_SAMPLE_POINTS
from piezo_msgs_py.validation import DITHER_MAX_M, TRAVEL_M
from piezo_stage_sim.model import AxisParams, DAHL_FORMS
from piezo_stage_sim.parameters import AXIS_DOC, MODES
from piezo_stage_sim.servo import PidGains

from .adaptive_dither import AdaptiveDitherParams
from .closed_loop import ControllerConfig
from .dither import DitherParams, WAVEFORMS
from .excitation import Excitation
from .feedforward import EVALUATIONS
from .trajectories import make_trajectory, MultiSine, SHAPES, Sine

BIG = 1e15
RATE_RULE = 'below half the command rate, command_rate_hz / 2'
PEAK_SHAPES = ('sine', 'step')
"""Shapes whose peak is abs(amplitude) + abs(offset) (the others ignore the offset)."""
PEAK_RULE = (f'{", ".join(PEAK_SHAPES)}: abs(amplitude) + abs(offset) <= {TRAVEL_M:g} m (the '
             'travel: the other nodes refuse references beyond it)')


def below_half_rate(high: float = math.inf):
    """``ParamSpec.derive`` of a frequency that must stay below half ``command_rate_hz`` (read
    only, so the bound is known at declaration) and at most ``high``: the range ends at
    min(rate / 2 (open), ``high``), the default is the written one but at most a quarter of
    the rate (valid at every rate ``command_rate_hz`` allows)."""
    def derive(spec: ParamSpec, values) -> ParamSpec:
        half = float(values['command_rate_hz']) / 2
        bound = dict(high=half, high_open=True) if half <= high else dict(high=high,
                                                                         high_open=False)
        return replace(spec, default=min(spec.default, half / 2), **bound)
    return derive


PRODUCER_PRIORITY = 5
"""The controllers' default ``realtime.priority``: below the stage's loop (10) and executor
(9), above every normal process (the recorder, tools, other sessions)."""

COMMON = (
    ParamSpec('command_rate_hz', 1000.0, "command rate 1/Ts, equal to the plant's [Hz]", 1.0,
              1e5, read_only=True),
    ParamSpec('mode', 'realtime', "'realtime' or 'lockstep', as the plant (lockstep: "
              "periods only from the plant's stamps)", read_only=True,
              choices=MODES),
    ParamSpec('realtime.priority', PRODUCER_PRIORITY, "realtime: SCHED_FIFO priority of the "
              "node's polling thread, below the stage's fast loop and its executor (used where "
              'the process may; a node that waits for the CPU sends its inputs late), 0 = normal '
              'scheduling [0-98]', 0, 98, read_only=True),
)

TRAJECTORY_SPECS = COMMON + (
    ParamSpec('shape', 'sine', 'reference shape (trajectories.SHAPES)', choices=SHAPES),
    ParamSpec('amplitude', 110e-6, 'peak (sine, triangle, excitation), radius (circle), half '
              'width (raster) or height (step) [m]', -TRAVEL_M, TRAVEL_M, constraint=PEAK_RULE),
    ParamSpec('frequency', 1.0, 'reference frequency, below half the command rate (default '
              '1 Hz, at most a quarter of the rate) [Hz]', 1e-6, 500.0, high_open=True,
              constraint=RATE_RULE, derive=below_half_rate(1e3)),
    ParamSpec('phase', 0.0, 'sine phase [rad]', -1e3, 1e3),
    ParamSpec('offset', 0.0, 'offset (sine, step) [m]', -TRAVEL_M, TRAVEL_M,
              constraint=PEAK_RULE),
    ParamSpec('enabled', True, 'true: the reference moves; false: it holds its last '
              'position (zero rate) and the trajectory time stops [bool]'),
    ParamSpec('lookahead', 120, "periods the reference is published ahead of the plant's "
              'state (in bursts of a quarter of it, at most those of 20 ms; the '
              'feedforward and the stage get it about that far ahead of its deadline, less a '
              'burst per hop) [count]', 1, 1000, read_only=True),
)

ADAPTIVE_DOC = dict(
    c=('target tracking error c, eq. (8) [m]', -1.0, 1.0),
    a1=('initial dither level A1, eq. (10) [dimensionless]', -1e6, 1e6),
    k_p=('adaptive law proportional gain K_p, eq. (9) [1/m]', -BIG, BIG),
    k_i=('adaptive law integral gain K_i, eq. (9) [1/(m s)]', -BIG, BIG),
    k_d=('adaptive law derivative gain K_d, eq. (9) [s/m]', -BIG, BIG),
    k_s=('scale K_s from the PID output to A, eq. (9) [dimensionless]', -BIG, BIG),
    a_min=('lower limit A_min of A, eq. (10) [dimensionless]', 0.0, 1e6),
    a_max=('upper limit A_max of A, eq. (10) [dimensionless]', 0.0, 1e6),
    dither_unit=('metres per unit of A, A_eff = A dither_unit [m]', 0.0, 1e-3),
    window=('sliding RMS window of the tracking error e_t [s]', 1e-6, 1e3),
)
AMPLITUDE_RULE = (f'a_max * dither_unit <= {DITHER_MAX_M:g} m (the feedforward refuses '
                  'larger dither amplitudes)')
CROSS_RULES = {'a_min': 'a_min <= a_max', 'a_max': f'a_min <= a_max; {AMPLITUDE_RULE}',
               'dither_unit': AMPLITUDE_RULE}
"""Rules between two live parameters (ValueError of the core or the builder), shown in their
descriptors. A = clip(., a_min, a_max) >= 0 (a_min's range) and A_eff = A dither_unit must stay
what the feedforward takes (validation.DITHER_MAX_M)."""


def _dataclass_specs(prefix: str, default, doc: dict) -> tuple[ParamSpec, ...]:
    return tuple(ParamSpec(prefix + f.name, float(getattr(default, f.name)), d, lo, hi,
                           constraint=CROSS_RULES.get(prefix + f.name, ''))
                 for f in fields(default) for d, lo, hi in [doc[f.name]])


LOCKSTEP_AMPLITUDE_BURST = 5
"""Lockstep: ``publish_burst`` 0 means this many periods. With the adaptive law the
feedforward waits for the amplitude of period k - amplitude_delay (10) before it computes
period k, and lockstep steps no period before its command: a burst longer than the delay
holds the graph until the node's stale-burst flush (20 ms), and the bench's lockstep graph
ran at 500 periods per second with bursts of 20 instead of about 3000."""

ADAPTIVE_SPECS = COMMON + _dataclass_specs('', AdaptiveDitherParams(), ADAPTIVE_DOC) + (
    ParamSpec('publish_burst', 0, 'state is taken, and dither_amplitude published, in '
              'blocks of this many periods; 0 = realtime: those of 20 ms (20 at 1 kHz), '
              f'lockstep: {LOCKSTEP_AMPLITUDE_BURST} [count]', 0, MAX_SAMPLE_POINTS,
              read_only=True),)


def _model_specs(axis: str) -> tuple[ParamSpec, ...]:
    p = AxisParams()
    return tuple(ParamSpec(f'model.{axis}.{name}', float(getattr(p, name)),
                           f'controller model (hat) of the {axis} axis: {doc}', lo, hi)
                 for name, (doc, lo, hi) in AXIS_DOC.items())


FEEDFORWARD_SPECS = COMMON + _model_specs('x') + _model_specs('y') + (
    ParamSpec('dahl_form', 'path', 'Dahl form of the inverse model', read_only=True,
              choices=DAHL_FORMS),
    ParamSpec('evaluation', 'mean', "eq. (4) averaged over the coming period ('mean', "
              "Simpson) or sampled at its start ('start')", read_only=True,
              choices=EVALUATIONS),
    ParamSpec('dither.waveform', 'sine', 'dither waveform', choices=WAVEFORMS),
    ParamSpec('dither.frequency', 100.0, 'dither frequency f_d, below half the command rate '
              '(default 100 Hz, at most a quarter of the rate) [Hz]', 1e-6, 500.0,
              high_open=True, constraint=RATE_RULE, derive=below_half_rate()),
    ParamSpec('dither.seed', 7, 'noise dither seed [integer]', 0, 2**31 - 1),
    ParamSpec('dither_amplitude', 0.0, 'constant dither amplitude A_eff, used when '
              'adaptive_amplitude is false [m]', 0.0, 1e-3),
    ParamSpec('adaptive_amplitude', False, 'take A_eff of each period k from dither_amplitude '
              '(adaptive_dither_pid, eqs (8)-(10)): lockstep waits for that of period k - '
              'amplitude_delay; realtime takes the newest received at or before it [bool]'),
    ParamSpec('amplitude_delay', 10, 'periods d between the adaptive amplitude and the '
              'feedforward that uses it (off the critical path, in bursts) [count]', 1, 1000,
              read_only=True),
)


@dataclass(frozen=True)
class TrajectoryConfig:
    """The trajectory node's configuration: the reference object and the switches."""

    trajectory: object
    period: float
    mode: str
    enabled: bool
    lookahead: int = 120


@dataclass(frozen=True)
class AdaptiveConfig:
    """The adaptive_dither_pid node's configuration."""

    controller: ControllerConfig
    period: float
    mode: str
    publish_burst: int  # periods per state block taken and amplitude burst published


@dataclass(frozen=True)
class FeedforwardConfig:
    """The inverse_dahl_feedforward node's configuration."""

    controller: ControllerConfig
    period: float
    mode: str
    adaptive_amplitude: bool


def _period(values: dict) -> float:
    return 1.0 / values['command_rate_hz']


def build_trajectory_config(values: dict[str, Value]) -> TrajectoryConfig:
    """Builder of the trajectory node (ValueError if invalid)."""
    traj = make_trajectory(values['shape'], values['amplitude'], values['frequency'],
                           values['phase'], values['offset'])
    if values['frequency'] >= values['command_rate_hz'] / 2:
        raise ValueError('frequency must be below half the command rate')
    if values['shape'] in PEAK_SHAPES:
        peak = abs(values['amplitude']) + abs(values['offset'])
        if peak > TRAVEL_M:
            raise ValueError(f'abs(amplitude) + abs(offset) must be <= {TRAVEL_M:g} m for shape '
                             f"{values['shape']!r} (the travel), got {peak:g}")
    return TrajectoryConfig(traj, _period(values), values['mode'], values['enabled'],
                            int(values['lookahead']))


def build_adaptive_config(values: dict[str, Value]) -> AdaptiveConfig:
    """Builder of the adaptive_dither_pid node (ValueError if invalid)."""
    adaptive = AdaptiveDitherParams(**{f.name: values[f.name]
                                       for f in fields(AdaptiveDitherParams)})
    if adaptive.a_max * adaptive.dither_unit > DITHER_MAX_M:
        raise ValueError(f'a_max * dither_unit must be <= {DITHER_MAX_M:g} m (the largest '
                         'dither amplitude the feedforward takes), got '
                         f'{adaptive.a_max * adaptive.dither_unit:g}')
    # this node runs no dither waveform; a valid one keeps ControlStack's check quiet
    dither = DitherParams(frequency=values['command_rate_hz'] / 4)
    controller = ControllerConfig(name='adaptive', adaptive=adaptive, dither=dither)
    period = _period(values)
    burst = int(values['publish_burst']) or (burst_periods(period) if values['mode'] == 'realtime'
                                             else LOCKSTEP_AMPLITUDE_BURST)
    return AdaptiveConfig(controller, period, values['mode'], burst)


def build_feedforward_config(values: dict[str, Value]) -> FeedforwardConfig:
    """Builder of the inverse_dahl_feedforward node (ValueError if invalid)."""
    models = {a: AxisParams(**{f.name: values[f'model.{a}.{f.name}']
                               for f in fields(AxisParams)}) for a in ('x', 'y')}
    dither = DitherParams(values['dither.waveform'], values['dither.frequency'],
                          int(values['dither.seed']))
    dither.validate(values['command_rate_hz'])
    if values['evaluation'] not in EVALUATIONS:
        raise ValueError(f'evaluation must be one of {EVALUATIONS}')
    controller = ControllerConfig(name='dither', dither_amplitude=values['dither_amplitude'],
                                  dither=dither, model_x=models['x'], model_y=models['y'],
                                  dahl_form=values['dahl_form'],
                                  evaluation=values['evaluation'],
                                  amplitude_delay=int(values['amplitude_delay']))
    return FeedforwardConfig(controller, _period(values), values['mode'],
                             values['adaptive_amplitude'])


# inverse maps: what the graph must be told to compute a batch run --------------------------

def trajectory_values(trajectory) -> dict[str, Value]:
    """Return trajectory-node parameters that reproduce ``trajectory`` exactly.

    Raises ValueError for a trajectory the node's parameters cannot express.
    """
    candidates = []
    if isinstance(trajectory, Sine):
        x = trajectory.x
        candidates.append(dict(shape='sine', amplitude=x.amplitude, frequency=x.frequency,
                               phase=x.phase, offset=x.offset))
        candidates.append(dict(shape='circle', amplitude=x.amplitude, frequency=x.frequency,
                               phase=0.0, offset=0.0))
    elif isinstance(trajectory, Excitation):
        candidates.append(dict(shape='excitation', amplitude=trajectory.amplitude,
                               frequency=trajectory.frequency, phase=0.0, offset=0.0))
    elif isinstance(trajectory, MultiSine):
        candidates.append(dict(shape='multi', amplitude=110e-6, frequency=1.0, phase=0.0,
                               offset=0.0))
    for c in candidates:
        if make_trajectory(c['shape'], c['amplitude'], c['frequency'], c['phase'],
                           c['offset']) == trajectory:
            return {k: (float(v) if not isinstance(v, str) else v) for k, v in c.items()}
    raise ValueError(f'the trajectory_generator node cannot express {trajectory!r} '
                     '(shapes: sine on x, circle, default multi, excitation)')


def _axis_values(prefix: str, p: AxisParams) -> dict[str, float]:
    return {f'{prefix}.{f.name}': float(getattr(p, f.name)) for f in fields(AxisParams)}


def servo_values(config: ControllerConfig) -> dict[str, Value]:
    """The stage's ``servo.*`` parameters for a ControllerConfig (on for 'feedback')."""
    values: dict[str, Value] = {'servo.' + f.name: float(getattr(config.pid, f.name))
                                for f in fields(PidGains)}
    values['servo.enabled'] = config.feedback_on
    return values


def controller_values(config: ControllerConfig) -> tuple[dict, dict]:
    """Return (adaptive node, feedforward node) parameters for a ControllerConfig (the
    servo's are :func:`servo_values`, on the stage)."""
    adaptive = {f.name: float(getattr(config.adaptive, f.name))
                for f in fields(AdaptiveDitherParams)}
    ff = dict(_axis_values('model.x', config.model_x))
    ff.update(_axis_values('model.y', config.model_y))
    ff.update({'dahl_form': config.dahl_form, 'evaluation': config.evaluation,
               'dither.waveform': config.dither.waveform,
               'dither.frequency': float(config.dither.frequency),
               'dither.seed': int(config.dither.seed),
               'dither_amplitude': float(config.constant_amplitude()),
               'adaptive_amplitude': config.adaptive_on,
               'amplitude_delay': int(config.amplitude_delay)})
    return adaptive, ff


def profile_controller(profile: str, command_period: float = 1e-3) -> ControllerConfig:
    """The controller a profile runs by default: feedforward only (paper), with the position
    PID (lab), spec sections 5 and 6; below 1 kHz the PID's gains follow the rate
    (:func:`pid.gains_for_rate`)."""
    from piezo_stage_sim.servo import gains_for_rate
    if profile == 'lab':
        return ControllerConfig(name='feedback', pid=gains_for_rate(1.0 / command_period))
    return ControllerConfig(name='pfc')


def graph_values(profile: str, mode: str = 'realtime', trajectory=None,
                 controller: ControllerConfig | None = None, stage=None) -> dict[str, dict]:
    """Return node name -> parameters of the whole graph for a profile (the YAML content)."""
    from piezo_stage_sim.model import stage_profile
    from piezo_stage_sim.parameters import plant_values
    stage = stage or stage_profile(profile)
    rate = 1.0 / stage.command_period
    common = {'command_rate_hz': rate, 'mode': mode}
    controller = controller or profile_controller(profile, stage.command_period)
    adaptive, ff = controller_values(controller)
    traj = trajectory_values(trajectory if trajectory is not None else Sine())
    plant = plant_values(stage, profile)
    plant['mode'] = mode
    plant.update(servo_values(controller))
    return {'dahl_plant': plant,
            'trajectory_generator': {**common, **traj, 'enabled': True},
            'adaptive_dither_pid': {**common, **adaptive},
            'inverse_dahl_feedforward': {**common, **ff}}


def profile_yaml(profile: str, package: str) -> str:
    """The shipped ``config/<profile>.yaml`` of ``package`` (plant or controllers)."""
    from piezo_msgs_py.params import params_yaml
    nodes = graph_values(profile)
    keep = (['dahl_plant'] if package == 'piezo_stage_sim' else
            ['trajectory_generator', 'adaptive_dither_pid', 'inverse_dahl_feedforward'])
    head = (f'# Parameters of profile {profile!r} (spec section 6) for '
            f'--ros-args --params-file.\n# Generated by piezo_controllers.parameters.'
            f"profile_yaml; SI units (see each parameter's description).\n")
    return head + params_yaml({n: nodes[n] for n in keep})


def graph_yaml(values: dict[str, dict], sim_time: bool = False) -> str:
    """One ``--params-file`` for the whole graph. ``sim_time``: lockstep nodes other than the
    plant (the clock source) get ``use_sim_time: true``. Off by default: no node computes with
    its ROS clock (periods come from the plant's stamps), and every /clock subscription costs a
    message conversion and a callback per period in each node (the graph's CPU budget); the
    plant still publishes /clock for tools and recorders."""
    from piezo_msgs_py.params import params_yaml
    nodes = {}
    for name, v in values.items():
        v = dict(v)
        if sim_time and v.get('mode') == 'lockstep' and name != 'dahl_plant':
            v['use_sim_time'] = True
        nodes[name] = v
    return params_yaml(nodes)
