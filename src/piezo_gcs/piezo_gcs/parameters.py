"""ROS parameters of the ``gcs_bridge`` node: specs and the one builder (ROS-free).

The stage contract's parameters are the simulator's own specs (``piezo_stage_sim.parameters``:
``servo.*``, ``safety.*``, ``watchdog.*``, ``start.*``, ``start_subscribers``,
``start_delay``, ``start_lead``, ``max_steps``, ``command_rate_hz``, ``mode``), so a
parameter file of ``dahl_plant`` drives the bridge too (:func:`bridge_values` keeps the keys
the bridge has). Added: the controller's address and axes, and how the stream runs.

The guard's ranges are the voltage range declared in ``device.u_min`` / ``device.u_max``
(read-only; the lab profile's DAC range by default); on connecting, the bridge narrows its
guard further to the controller's own ``VMI?`` / ``VMA?`` if they are narrower (reported).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from piezo_msgs_py.params import ParamSpec, Value
from piezo_stage_sim.model import DacParams
from piezo_stage_sim.parameters import (
    guard_specs,
    SERVO_DOC,
    servo_specs,
    START_COUNTS,
    WATCHDOG_ACTIONS,
)
from piezo_stage_sim.safety import GuardLimits, HARDWARE_MAX_SLEW
from piezo_stage_sim.servo import PidGains

from .protocol import AXES, DEFAULT_PORT
from .stream import StreamConfig


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the bridge node needs (see the parameter descriptions)."""

    host: str
    port: int
    stream: StreamConfig
    block_periods: int
    reply_timeout: float
    retry_min: float
    retry_max: float
    hardware: GuardLimits
    guard: GuardLimits
    servo: PidGains
    servo_enabled: bool
    watchdog_periods: float
    watchdog_action: str
    watchdog_ramp_slew: float
    start_subscribers: int
    start_counts: tuple[tuple[str, int], ...]
    start_delay: float
    start_lead: float
    max_steps: int
    rt_priority: int = 0
    rt_cpu: int = -1

    @property
    def period(self) -> float:
        return self.stream.period


def bridge_specs(u_min: float | None = None, u_max: float | None = None,
                 rate_hz: float = 1000.0) -> tuple[ParamSpec, ...]:
    """The bridge's parameters; the guard's range is [u_min, u_max] (default: the lab
    DAC's)."""
    dac = DacParams()
    hw = GuardLimits(dac.u_min if u_min is None else u_min,
                     dac.u_max if u_max is None else u_max, HARDWARE_MAX_SLEW)
    ro = True
    return (
        ParamSpec('host', '127.0.0.1', "the controller's address (GCS over TCP)",
                  read_only=ro),
        ParamSpec('port', DEFAULT_PORT, "the controller's TCP port (PI's default 50000)",
                  1, 65535, read_only=ro),
        ParamSpec('axis.x', AXES[0], 'GCS axis identifier of x', read_only=ro, choices=AXES),
        ParamSpec('axis.y', AXES[1], 'GCS axis identifier of y', read_only=ro, choices=AXES,
                  constraint='axis.x != axis.y'),
        ParamSpec('command_rate_hz', rate_hz, 'command rate 1/Ts, a whole number of the '
                  "controller's servo cycles per period [Hz]", 1.0, 1e5, read_only=ro),
        ParamSpec('mode', 'realtime', 'realtime only: a controller keeps its own time',
                  read_only=ro, choices=('realtime',)),
        ParamSpec('device.u_min', float(hw.u_min), "output voltage range's lower end the "
                  'guard may use; narrowed to VMI? on connecting [V]', -1e4, 1e4, read_only=ro,
                  constraint='device.u_min < device.u_max'),
        ParamSpec('device.u_max', float(hw.u_max), "output voltage range's upper end the "
                  'guard may use; narrowed to VMA? on connecting [V]', -1e4, 1e4, read_only=ro,
                  constraint='device.u_min < device.u_max'),
        ParamSpec('device.table_points', 2000, 'wave-table ring length [periods]', 100,
                  100000, read_only=ro, constraint='device.write_ahead < table_points / 2'),
        ParamSpec('device.write_ahead', 30, 'a period still without its inputs this many '
                  'periods before its output is written as a miss (the bridge writes each '
                  'period as soon as its inputs are in; below the graph lookahead) '
                  '[periods]', 1, 50000,
                  read_only=ro, constraint='device.write_ahead < table_points / 2'),
        ParamSpec('device.block_periods', 5, 'the bridge writes, reads the recorder and '
                  'publishes once per this many periods [periods]', 1, 1000, read_only=ro),
        ParamSpec('device.reply_timeout', 0.5, 'a reply slower than this is a fault: the '
                  'connection is dropped and opened again [s]', 1e-3, 60.0),
        ParamSpec('device.retry_min', 0.2, 'first wait before connecting again [s]', 1e-3,
                  60.0, constraint='device.retry_min <= device.retry_max'),
        ParamSpec('device.retry_max', 5.0, 'longest wait between connection attempts (the '
                  'wait doubles up to it) [s]', 1e-3, 600.0,
                  constraint='device.retry_min <= device.retry_max'),
        ParamSpec('start_subscribers', 2, 'matched state subscriptions needed before period '
                  '0 is published [count]', 0, 100, read_only=ro),
        *[ParamSpec(f'start.{topic}', count, f'{what} needed before period 0 is published '
                    '[count]', 0, 100, read_only=ro)
          for topic, count, what in START_COUNTS],
        ParamSpec('start_delay', 0.5, 'wall time to wait after the start counts matched [s]',
                  0.0, 60.0, read_only=ro),
        ParamSpec('start_lead', 2.0, "the stream starts once write_ahead periods of inputs "
                  "are queued, or this long after period 0's state at the latest [s]", 0.0,
                  60.0, read_only=ro),
        ParamSpec('max_steps', 0, 'stop after this many periods, 0 = never [count]', 0,
                  2**31 - 1, read_only=ro),
        ParamSpec('realtime.priority', 10, 'SCHED_FIFO priority of the block loop (used where '
                  'the process may), 0 = normal scheduling [1-99]', 0, 99, read_only=ro),
        ParamSpec('realtime.cpu', -2, 'CPU the block loop is pinned to (used where the '
                  'process may), -1 = any, -2 = the last one [index]', -2, 1023, read_only=ro),
        *servo_specs('lab', rate_hz),
        *[replace(spec, derive=_within_device) if spec.name in DEVICE_BOUND else spec
          for spec in guard_specs(hw)],
    )


DEVICE_BOUND = ('safety.u_min', 'safety.u_max')
"""Guard parameters whose range (and default) is the declared ``device.*`` voltage range."""


def _within_device(spec: ParamSpec, values) -> ParamSpec:
    """``safety.u_min`` / ``safety.u_max`` declared over [device.u_min, device.u_max]: the
    range a value can really take (defaults: the ends of it)."""
    lo, hi = float(values['device.u_min']), float(values['device.u_max'])
    if not lo < hi:
        return spec  # refused by the builder (device.u_min < device.u_max)
    return replace(spec, low=lo, high=hi,
                   default=lo if spec.name.endswith('u_min') else hi, derive=None)


def build_bridge_config(values: dict[str, Value]) -> BridgeConfig:
    """The bridge's one validation (ValueError with a reason)."""
    if values['axis.x'] == values['axis.y']:
        raise ValueError(f"axis.x and axis.y must differ, both are {values['axis.x']!r}")
    if values['watchdog.action'] not in WATCHDOG_ACTIONS:
        raise ValueError(f'watchdog.action must be one of {WATCHDOG_ACTIONS}')
    if values['device.retry_min'] > values['device.retry_max']:
        raise ValueError('device.retry_min must be <= device.retry_max')
    hardware = GuardLimits(values['device.u_min'], values['device.u_max'], HARDWARE_MAX_SLEW)
    guard = GuardLimits(values['safety.u_min'], values['safety.u_max'],
                        values['safety.max_slew'])
    reason = guard.within(hardware)
    if reason:
        raise ValueError(f'safety limits: {reason}')
    stream = StreamConfig(period=1.0 / values['command_rate_hz'],
                          table_points=int(values['device.table_points']),
                          write_ahead=int(values['device.write_ahead']),
                          axes=(values['axis.x'], values['axis.y']))
    return BridgeConfig(
        host=values['host'], port=int(values['port']), stream=stream,
        block_periods=int(values['device.block_periods']),
        reply_timeout=float(values['device.reply_timeout']),
        retry_min=float(values['device.retry_min']),
        retry_max=float(values['device.retry_max']),
        hardware=hardware, guard=guard,
        servo=PidGains(**{n: float(values[f'servo.{n}']) for n in SERVO_DOC}),
        servo_enabled=bool(values['servo.enabled']),
        watchdog_periods=float(values['watchdog.timeout_periods']),
        watchdog_action=values['watchdog.action'],
        watchdog_ramp_slew=float(values['watchdog.ramp_slew']),
        start_subscribers=int(values['start_subscribers']),
        start_counts=tuple((t, int(values[f'start.{t}'])) for t, _, _ in START_COUNTS),
        start_delay=float(values['start_delay']), start_lead=float(values['start_lead']),
        max_steps=int(values['max_steps']), rt_priority=int(values['realtime.priority']),
        rt_cpu=int(values['realtime.cpu']))


def bridge_values(plant: dict[str, Value], host: str = '127.0.0.1',
                  port: int = DEFAULT_PORT) -> dict[str, Value]:
    """The bridge's parameter values for a graph whose ``dahl_plant`` would have ``plant``:
    the stage contract's keys as they are (every key the bridge declares too: the rate, mode
    and start, ``servo.*``, ``safety.*``, ``watchdog.*``, ``realtime.*``, not the simulated
    stage's own ``dac.*`` or ``realtime.block_periods``), plus the controller's address."""
    declared = {s.name for s in bridge_specs()}
    keep = {k: v for k, v in plant.items() if k in declared}
    keep['mode'] = 'realtime'
    dac_lo, dac_hi = plant.get('dac.u_min'), plant.get('dac.u_max')
    if plant.get('dac.enabled') and dac_lo is not None:
        keep.update({'device.u_min': float(dac_lo), 'device.u_max': float(dac_hi)})
    return {**keep, 'host': host, 'port': int(port)}


def profile_yaml(profile: str) -> str:
    """The shipped ``config/<profile>.yaml`` of ``gcs_bridge``: the contract parameters of
    the profile's ``dahl_plant`` defaults (``piezo_stage_sim.parameters.plant_specs``)."""
    from piezo_msgs_py.params import params_yaml
    from piezo_stage_sim.parameters import plant_specs
    plant = {s.name: s.default for s in plant_specs(profile)}
    head = (f'# gcs_bridge parameters of profile {profile!r} for --ros-args --params-file.\n'
            '# Generated by piezo_gcs.parameters.profile_yaml; SI units (see each '
            "parameter's description).\n")
    return head + params_yaml({'gcs_bridge': bridge_values(plant)})
