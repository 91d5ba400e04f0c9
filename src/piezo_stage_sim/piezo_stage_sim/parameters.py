"""ROS parameters of the ``dahl_plant`` node: specs, defaults per profile, and the builder.

The node declares :func:`plant_specs` (defaults from :func:`stage_profile` of the read-only
``profile`` parameter) and validates every change through
:class:`piezo_msgs_py.params.ParameterSet` with :func:`build_plant_config`, which builds the
core's ``StageParams`` (ValueError with a reason on any invalid combination).

The plant's physics and timing are read-only while it runs (a simulated plant does not
change its mass mid-run; change them with ``--params-file`` or ``-p`` at start-up). Live:
``lockstep_timeout``, the position servo (``servo.*``), the command guard (``safety.u_min``,
``safety.u_max``, ``safety.max_slew``: their ranges are the profile's hardware limits, so a
live change can narrow them, never widen them) and the watchdog (``watchdog.*``).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from piezo_msgs_py.params import ParamSpec, Value

from .model import (
    AxisParams,
    DacParams,
    DAHL_FORMS,
    Disturbance,
    PROFILES,
    SensorParams,
    stage_profile,
    StageParams,
)
from .safety import GuardLimits, hardware_limits
from .servo import gains_for_rate, PidGains

MODES = ('realtime', 'lockstep')
WATCHDOG_ACTIONS = ('hold', 'ramp')
START_COUNTS = (
    ('reference', 3, 'subscriptions to reference (the plant, adaptive_dither_pid, '
     'feedforward)'),
    ('dither_amplitude', 1, 'subscriptions to dither_amplitude (feedforward)'),
    ('applied_command', 0, 'subscriptions to applied_command'),
    ('command', 1, 'publishers of command (feedforward) matched to the plant'),
    ('reference_publishers', 1, "publishers of reference matched to the plant's own reader "
     "(its servo's setpoints)"),
)
OWN_INPUTS = ('command', 'reference_publishers')
"""Start counts taken from the plant's own readers (matched publishers), not the graph."""
BIG = 1e12
BLOCK_S = 0.01
"""Realtime: the wall time the fast loop steps per wake by default [s]."""
MAX_BLOCK_PERIODS = 100

AXIS_DOC = dict(
    M=('equivalent mass [kg]', 1e-6, 1e3),
    D=('damping [N s/m]', 0.0, 1e9),
    K=('stiffness [N/m]', 1e-3, 1e12),
    T=('piezoelectric coefficient, force per volt, non-zero [N/V]', -1e3, 1e3),
    a1=('Dahl oscillator coefficient a1 (path domain) [1/m]', 0.0, BIG),
    a2=('Dahl oscillator coefficient a2 (path domain) [1/m^2]', 1e-6, 1e18),
    b1=('Dahl output gain b1 [N per unit q1]', -BIG, BIG),
    b0=('Dahl output gain b0 [N per unit q2]', -BIG, BIG),
    u_p=('Dahl input constant u_p [dimensionless]', -BIG, BIG),
)


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant node needs: the stage, the mode and its timing.

    Attributes
    ----------
    stage : the validated StageParams
    mode : 'realtime' (wall-clock timer) or 'lockstep' (advance on each command, /clock)
    lockstep_timeout : wall time to wait for a period's command before holding [s]
    start_subscribers : matched ``state`` subscriptions needed before period 0
    start_counts : topic -> subscriptions (graph count) needed before period 0; those of
        ``OWN_INPUTS`` count the publishers matched to the plant's own readers
    start_delay : extra wall time after that, for the rest of discovery [s]
    max_steps : stop after this many periods (0: run until stopped)
    start_lead : realtime: longest wait from period 0's state for its inputs [s]
    servo, servo_enabled : the position servo's gains and limits, and whether it runs
    rt_priority : realtime: SCHED_FIFO priority of the fast loop, 0 = normal scheduling
    rt_cpu : realtime: CPU the fast loop is pinned to, -1 = any, -2 = the last one
    rt_block : realtime: periods stepped per wake of the fast loop (:func:`block_periods`)
    """

    stage: StageParams
    mode: str = 'realtime'
    lockstep_timeout: float = 1.0
    start_subscribers: int = 2
    start_counts: tuple[tuple[str, int], ...] = ()
    start_delay: float = 0.5
    max_steps: int = 0
    start_lead: float = 2.0
    servo: PidGains = PidGains()
    servo_enabled: bool = False
    rt_priority: int = 0
    rt_cpu: int = -1
    rt_block: int = 10
    guard: GuardLimits = GuardLimits()
    watchdog_periods: float = 5.0
    watchdog_action: str = 'ramp'
    watchdog_ramp_slew: float = 200.0


def _axis_specs(axis: str, p: AxisParams) -> list[ParamSpec]:
    return [ParamSpec(f'{axis}.{name}', float(getattr(p, name)),
                      f'{axis} axis plant {doc}', lo, hi, read_only=True)
            for name, (doc, lo, hi) in AXIS_DOC.items()]


def plant_specs(profile: str = 'paper') -> tuple[ParamSpec, ...]:
    """Return the plant node's parameters with the defaults of ``profile``."""
    sp = stage_profile(profile)
    dac = sp.dac or DacParams()
    sensor = sp.sensor or SensorParams()
    dist = sp.disturbance or Disturbance()
    ro = True
    return tuple([
        ParamSpec('profile', profile, 'plant profile whose defaults the other parameters '
                  'take (paper: ideal; lab: mismatched plant, DAC, sensor, coupling, step '
                  'disturbance)', read_only=ro, choices=PROFILES),
        *_axis_specs('x', sp.x), *_axis_specs('y', sp.y),
        ParamSpec('dahl_form', sp.dahl_form, "Dahl form: 'path' (Bliman-Sorine) or 'literal' "
                  "(the seed's printed equation)", read_only=ro, choices=DAHL_FORMS),
        ParamSpec('e_xy', sp.e_xy, 'cross-coupling of y into measured x [dimensionless]',
                  -0.99, 0.99, read_only=ro),
        ParamSpec('e_yx', sp.e_yx, 'cross-coupling of x into measured y [dimensionless]',
                  -0.99, 0.99, read_only=ro),
        ParamSpec('dac.enabled', sp.dac is not None, 'DAC quantisation and clip of the '
                  'command on/off [bool]', read_only=ro),
        ParamSpec('dac.bits', int(dac.bits), 'DAC resolution, 0 = clip only [bits]', 0, 32,
                  read_only=ro),
        ParamSpec('dac.u_min', float(dac.u_min), 'DAC lower limit [V]', -1e4, 1e4,
                  read_only=ro, constraint='dac.u_min < dac.u_max'),
        ParamSpec('dac.u_max', float(dac.u_max), 'DAC upper limit [V]', -1e4, 1e4,
                  read_only=ro, constraint='dac.u_min < dac.u_max'),
        ParamSpec('sensor.enabled', sp.sensor is not None, 'sensor noise and ADC on/off '
                  '[bool]', read_only=ro),
        ParamSpec('sensor.noise_std', float(sensor.noise_std), 'sensor white noise standard '
                  'deviation [m]', 0.0, 1e-3, read_only=ro),
        ParamSpec('sensor.bits', int(sensor.bits), 'ADC resolution, 0 = none [bits]', 0, 32,
                  read_only=ro),
        ParamSpec('sensor.range_m', float(sensor.range_m), 'ADC range +- [m]', 1e-9, 1.0,
                  read_only=ro),
        ParamSpec('sensor.seed', int(sensor.seed), 'sensor noise seed [integer]', 0,
                  2**31 - 1, read_only=ro),
        ParamSpec('disturbance.force', float(dist.force), 'step disturbance force F_d, 0 = '
                  'none [N]', -1e3, 1e3, read_only=ro),
        ParamSpec('disturbance.t_on', float(dist.t_on), 'step disturbance start time [s]',
                  0.0, 1e9, read_only=ro),
        ParamSpec('disturbance.axis', int(dist.axis), 'axis of the disturbance, 0 = x, '
                  '1 = y', 0, 1, read_only=ro),
        ParamSpec('command_rate_hz', 1.0 / sp.command_period, 'command rate 1/Ts [Hz]', 1.0,
                  1e5, read_only=ro),
        ParamSpec('max_substep', float(sp.max_substep), 'largest RK4 sub-step [s]', 1e-9,
                  1.9e-4, read_only=ro),
        ParamSpec('mode', 'realtime', "'realtime': wall-clock timer at the command rate, "
                  "holds the latest command; 'lockstep': publishes /clock and advances one "
                  'period per command', read_only=ro, choices=MODES),
        ParamSpec('lockstep_timeout', 1.0, "lockstep: wall time to wait for a period's "
                  'command before a counted fault holds the last one [s]', 1e-3, 3600.0),
        ParamSpec('start_subscribers', 2, 'matched state subscriptions needed before period '
                  '0 is published [count]', 0, 100, read_only=ro),
        *[ParamSpec(f'start.{topic}', count, f'{what} needed before period 0 is published '
                    + ('' if topic in OWN_INPUTS else '(graph count, so every node hears '
                       't_0) ') + '[count]', 0, 100, read_only=ro)
          for topic, count, what in START_COUNTS],
        ParamSpec('start_delay', 0.5, 'wall time to wait after start_subscribers matched, '
                  "for the rest of the graph's discovery [s]", 0.0, 60.0, read_only=ro),
        ParamSpec('max_steps', 0, 'stop after this many periods, 0 = never [count]', 0,
                  2**31 - 1, read_only=ro),
        ParamSpec('start_lead', 2.0, "realtime: period 0 is stepped once its inputs and 10 "
                  "periods of commands are queued, or this long after period 0's state at "
                  'the latest [s]', 0.0, 60.0, read_only=ro),
        ParamSpec('realtime.priority', 10, 'realtime: SCHED_FIFO priority of the fast loop '
                  '(used where the process may), 0 = normal scheduling [1-99]', 0, 99,
                  read_only=ro),
        ParamSpec('realtime.cpu', -2, 'realtime: CPU the fast loop is pinned to (used where '
                  'the process may), -1 = any, -2 = the last one [index]', -2, 1023,
                  read_only=ro),
        ParamSpec('realtime.block_periods', 0, 'realtime: periods the fast loop steps per '
                  "wake, at the last one's deadline (a period's inputs count only if they "
                  'came before its own deadline); 0 = those of BLOCK_S = 10 ms, at least 1 '
                  '(10 at 1 kHz) [periods]', 0, MAX_BLOCK_PERIODS, read_only=ro),
        *servo_specs(profile, 1.0 / sp.command_period),
        *guard_specs(hardware_limits(sp)),
    ])


SERVO_DOC = dict(
    k_p=('proportional gain [V/m]', 0.0, 1e15),
    k_i=('integral gain [V/(m s)]', 0.0, 1e15),
    k_d=('derivative gain (on the measurement) [V s/m]', 0.0, 1e15),
    tau_d=('derivative filter time constant [s]', 0.0, 10.0),
    u_min=('output lower limit [V]', -1e4, 1e4),
    u_max=('output upper limit [V]', -1e4, 1e4),
)


def servo_specs(profile: str, rate_hz: float) -> list[ParamSpec]:
    """The position servo's parameters (spec section 5), live; on by default on ``lab``
    with the gains designed for its rate (:func:`servo.gains_for_rate`)."""
    gains = gains_for_rate(rate_hz)
    return [ParamSpec('servo.enabled', profile == 'lab', 'run the position servo in the '
                      "stage's period step: u = u_ff + PID(r - x_m) [bool]"),
            *[ParamSpec(f'servo.{name}', float(getattr(gains, name)),
                        f'position servo {doc}', lo, hi,
                        constraint=('servo.u_min <= servo.u_max'
                                    if name in ('u_min', 'u_max') else ''))
              for name, (doc, lo, hi) in SERVO_DOC.items()]]


def guard_specs(hw: GuardLimits) -> list[ParamSpec]:
    """Command guard and watchdog parameters; the guard's ranges are the hardware limits."""
    return [
        ParamSpec('safety.u_min', float(hw.u_min), 'command guard lower voltage limit, never '
                  'below the hardware range [V]', hw.u_min, hw.u_max,
                  constraint='safety.u_min < safety.u_max'),
        ParamSpec('safety.u_max', float(hw.u_max), 'command guard upper voltage limit, never '
                  'above the hardware range [V]', hw.u_min, hw.u_max,
                  constraint='safety.u_min < safety.u_max'),
        ParamSpec('safety.max_slew', float(hw.max_slew), 'command guard slew-rate limit, '
                  'never above the hardware limit [V/s]', 1e-3, hw.max_slew),
        ParamSpec('watchdog.timeout_periods', 5.0, 'realtime: consecutive periods without their '
                  'command (held meanwhile) before the plant goes to its safe state [periods]',
                  1.0, 1e6),
        ParamSpec('watchdog.action', 'ramp', "safe state: 'hold' the last command or 'ramp' "
                  'it to 0 V at watchdog.ramp_slew', choices=WATCHDOG_ACTIONS),
        ParamSpec('watchdog.ramp_slew', 200.0, 'safe-state ramp to 0 V [V/s]', 1e-3,
                  hw.max_slew),
    ]


def stage_params_from(values: dict[str, Value]) -> StageParams:
    """Build StageParams from parameter values (ValueError with a reason if invalid)."""
    axes = {a: AxisParams(**{f.name: values[f'{a}.{f.name}'] for f in fields(AxisParams)})
            for a in ('x', 'y')}
    dac = (DacParams(int(values['dac.bits']), values['dac.u_min'], values['dac.u_max'])
           if values['dac.enabled'] else None)
    sensor = (SensorParams(values['sensor.noise_std'], int(values['sensor.bits']),
                           values['sensor.range_m'], int(values['sensor.seed']))
              if values['sensor.enabled'] else None)
    dist = (Disturbance(values['disturbance.force'], values['disturbance.t_on'],
                        int(values['disturbance.axis']))
            if values['disturbance.force'] != 0.0 else None)
    return StageParams(x=axes['x'], y=axes['y'], dahl_form=values['dahl_form'],
                       e_xy=values['e_xy'], e_yx=values['e_yx'], dac=dac, sensor=sensor,
                       disturbance=dist, command_period=1.0 / values['command_rate_hz'],
                       max_substep=values['max_substep'])


def block_periods(value: int, period: float) -> int:
    """Periods per wake of the realtime fast loop: ``value``, or for 0 those of
    :data:`BLOCK_S` at ``period`` [s] (at least 1, at most :data:`MAX_BLOCK_PERIODS`). A
    wake's lateness counts for each of its periods, so a block of fixed wall time keeps a
    late wake worth the same share of a window at any command rate."""
    if value:
        return value
    return max(1, min(MAX_BLOCK_PERIODS, int(round(BLOCK_S / period))))


def build_plant_config(values: dict[str, Value]) -> PlantConfig:
    """The plant node's one validation: build its PlantConfig (ValueError if invalid)."""
    if values['mode'] not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {values["mode"]!r}')
    if values['watchdog.action'] not in WATCHDOG_ACTIONS:
        raise ValueError(f'watchdog.action must be one of {WATCHDOG_ACTIONS}')
    stage = stage_params_from(values)
    guard = GuardLimits(values['safety.u_min'], values['safety.u_max'],
                        values['safety.max_slew'])
    servo = PidGains(**{name: float(values[f'servo.{name}']) for name in SERVO_DOC})
    return PlantConfig(stage=stage, mode=values['mode'], guard=guard,
                       watchdog_periods=float(values['watchdog.timeout_periods']),
                       watchdog_action=values['watchdog.action'],
                       watchdog_ramp_slew=float(values['watchdog.ramp_slew']),
                       lockstep_timeout=values['lockstep_timeout'],
                       start_subscribers=values['start_subscribers'],
                       start_counts=tuple((t, values[f'start.{t}']) for t, _, _ in START_COUNTS),
                       start_delay=values['start_delay'], max_steps=values['max_steps'],
                       start_lead=float(values['start_lead']), servo=servo,
                       servo_enabled=bool(values['servo.enabled']),
                       rt_priority=int(values['realtime.priority']),
                       rt_cpu=int(values['realtime.cpu']),
                       rt_block=block_periods(int(values['realtime.block_periods']),
                                              stage.command_period))


def plant_values(stage: StageParams, profile: str = 'paper') -> dict[str, Value]:
    """Return the parameter values that make the node's plant equal ``stage``.

    Used by the ROS engine and the YAML files; round-trips through :func:`stage_params_from`
    (checked in the tests).
    """
    values: dict[str, Value] = {'profile': profile}
    for a in ('x', 'y'):
        p = getattr(stage, a)
        values.update({f'{a}.{f.name}': float(getattr(p, f.name)) for f in fields(AxisParams)})
    dac = stage.dac or DacParams()
    sensor = stage.sensor or SensorParams()
    dist = stage.disturbance or Disturbance()
    values.update({
        'dahl_form': stage.dahl_form, 'e_xy': float(stage.e_xy), 'e_yx': float(stage.e_yx),
        'dac.enabled': stage.dac is not None, 'dac.bits': int(dac.bits),
        'dac.u_min': float(dac.u_min), 'dac.u_max': float(dac.u_max),
        'sensor.enabled': stage.sensor is not None,
        'sensor.noise_std': float(sensor.noise_std), 'sensor.bits': int(sensor.bits),
        'sensor.range_m': float(sensor.range_m), 'sensor.seed': int(sensor.seed),
        'disturbance.force': float(dist.force), 'disturbance.t_on': float(dist.t_on),
        'disturbance.axis': int(dist.axis),
        'command_rate_hz': 1.0 / stage.command_period,
        'max_substep': float(stage.max_substep)})
    return values
