"""The emulated GCS 2.0 controller as plain Python (no sockets, no ROS): see docs/gcs.md.

:class:`EmulatedController` is a digital piezo controller around the project's stage model:
per servo cycle (``cycle_hz``) and axis the output is::

    u = clip(base + u_ff, VMI, VMA)     base = servo(target - position)  (servo on)
                                         base = wave point or SVA value    (servo off)

then the :class:`~piezo_stage_sim.stage.DahlStage` (``command_period = 1 / cycle_hz``) takes
it through its own command guard and DAC, holds it over the cycle, and its ``measure()`` is
the sensor sampled at the start of the next cycle. Wave generators 1/2 drive the base of
axes 1/2 (targets [um] with the servo on, voltages [V] with it off), 3/4 add a feedforward
voltage [V]. The data recorder samples every ``RTR`` cycles into a ring.

Host side: :meth:`EmulatedController.handle` takes one command line and returns the reply
text (queries) or None (commands, and refused queries: the controller answers nothing and
the host asks ``ERR?``, as a PI controller does). :meth:`run_cycles` advances the servo
cycles; a caller that runs it in real time (``piezo_gcs.emulator``) makes it a controller.
Both take the device's own lock, so one instance serves several threads.

Units at the protocol boundary are GCS's (um, V, s; servo gains in V/um, V/(um s),
V s/um); inside, SI (m, V, s), as the stage model and ``PidGains``.
"""
from __future__ import annotations

from array import array
from dataclasses import replace
import math
from operator import itemgetter
import re
import threading

import numpy as np

from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.servo import gains_for_rate, PidGains
from piezo_stage_sim.stage import DahlStage

from .protocol import AXES, format_array, format_reply, GcsError, split_command

IDN = 'piezo_gcs, gcs_emulator (GCS 2.0 subset after E-727), 0, 0.1.0'
N_GENERATORS = 4
"""Wave generators 1, 2 (base of axes 1, 2) and 3, 4 (feedforward of axes 1, 2)."""
N_WAVE_TABLES = 8
MAX_TABLE_POINTS = 262144
"""Largest wave table [points]; a longer write is error 17."""
N_RECORD_TABLES = 8
MAX_LINE = 65536
"""Longest command line [characters] (error 3 beyond; the server drops the line)."""
MAX_FAULT_DELAY = 60.0
"""Longest ``XFI DELAY`` [s]."""
SLOW_REPLY_S = 1e-3
"""A reply sent later than this after its line was read is slow (``XCN?`` ``slow_replies``)."""
ON_TARGET_UM = 0.02
"""``ONT?`` window [um]."""
DEFAULT_TRAVEL_UM = 150.0
"""Travel +- [um] when the profile models no sensor (``paper``); else the sensor's range."""

# SPA parameter identifiers (PI's on E-727) -> (PidGains field, GCS per SI factor)
SERVO_PARAMS = {
    0x07000300: ('k_p', 1e-6),     # P term [V/um]
    0x07000301: ('k_i', 1e-6),     # I term [V/(um s)]
    0x07000302: ('k_d', 1e-6),     # D term [V s/um]
    0x07000303: ('tau_d', 1.0),    # derivative filter time constant [s]
    0x07000304: ('u_min', 1.0),    # servo output low limit [V]
    0x07000305: ('u_max', 1.0),    # servo output high limit [V]
}

CYCLE_TIME_PARAM = 0x0E000200
"""Read-only ``SPA?`` parameter: the servo cycle time [s] (PI's "servo update time")."""

# data-recorder options -> (slot in the per-axis signal block, name)
RECORD_OPTIONS = {
    0: (None, 'nothing'),
    1: (0, 'target position [um]'),
    2: (1, 'current position [um]'),
    3: (2, 'position error [um]'),
    7: (3, 'output voltage [V]'),
    8: (4, 'feedforward voltage [V]'),
    9: (5, 'servo output [V]'),
}
_SIGNALS_PER_AXIS = 6
_ZERO_SIGNAL = 2 * _SIGNALS_PER_AXIS
DEFAULT_RECORD_TABLES = ((1, 1), (1, 2), (2, 1), (2, 2), (1, 7), (2, 7), (1, 8), (2, 8))
"""(axis, option) of record tables 1..8 at power-on."""

WGO_STOP, WGO_START, WGO_STREAM = 0, 0x1, 0x1001
_INT = re.compile(r'[+-]?(?:0[xX][0-9a-fA-F]+|[0-9]+)\Z')
_GARBLE = str.maketrans('0123456789=.-', 'oIZEhSbTBq?,~')


def parse_int(text: str) -> int:
    """A GCS integer argument (decimal or ``0x`` hex); GcsError(1) otherwise."""
    if not _INT.match(text):
        raise GcsError(1, f'{text!r} is not an integer')
    return int(text, 0) if 'x' in text.lower() else int(text, 10)


def parse_float(text: str) -> float:
    """A finite GCS real argument; GcsError(1) otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise GcsError(1, f'{text!r} is not a number') from None
    if not math.isfinite(v) or '_' in text:
        raise GcsError(1, f'{text!r} is not a finite number')
    return v


def _groups(args: list[str], size: int) -> list[list[str]]:
    if not args or len(args) % size:
        raise GcsError(1, f'expected groups of {size} arguments')
    return [args[i:i + size] for i in range(0, len(args), size)]


def _axis(text: str) -> int:
    try:
        return AXES.index(text)
    except ValueError:
        raise GcsError(15, f'axis {text!r}') from None


def _axes(args: list[str]) -> list[int]:
    return [_axis(a) for a in args] if args else list(range(len(AXES)))


def _ids(args: list[str], count: int, code: int) -> list[int]:
    """1-based identifiers (generators, tables) in 1..count; all of them when none given."""
    if not args:
        return list(range(1, count + 1))
    out = []
    for a in args:
        i = parse_int(a)
        if not 1 <= i <= count:
            raise GcsError(code, f'identifier {a!r}')
        out.append(i)
    return out


def _num(v: float) -> str:
    return f'{v:.9g}'


class AxisServo:
    """The position PID of one axis: the law of :class:`piezo_stage_sim.servo.PositionPid`
    (parallel form, filtered derivative on the measurement, output limits, conditional
    integration) on plain floats, so each axis has its own gains (``SPA``) and a cycle costs
    about a microsecond instead of a vectorised call's fifteen. SI: error [m], output [V].
    """

    __slots__ = ('gains', 'k_p', 'k_i', 'k_d', 'tau_d', 'u_min', 'u_max', 'integral',
                 'd_term', 'y_last', 'output')

    def __init__(self, gains: PidGains) -> None:
        self.set_gains(gains)
        self.reset()

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next cycle on (the integral is clipped to the limits)."""
        self.gains = gains
        self.k_p, self.k_i, self.k_d = gains.k_p, gains.k_i, gains.k_d
        self.tau_d, self.u_min, self.u_max = gains.tau_d, gains.u_min, gains.u_max
        if hasattr(self, 'integral'):
            self.integral = min(max(self.integral, self.u_min), self.u_max)

    def reset(self, integral: float = 0.0) -> None:
        """Clear the derivative state; start the integral at ``integral`` [V] (bumpless
        switch-on: the voltage the axis had)."""
        self.integral = min(max(integral, self.u_min), self.u_max)
        self.d_term = 0.0
        self.y_last = None
        self.output = self.integral

    def step(self, reference: float, measured: float, dt: float) -> float:
        """The PID voltage [V] for ``reference - measured`` [m] over ``dt`` [s] (> 0)."""
        e = reference - measured
        if self.y_last is not None and self.k_d > 0.0:
            tau = self.tau_d
            self.d_term = (tau / (tau + dt) * self.d_term
                           - self.k_d * (measured - self.y_last) / (tau + dt))
        self.y_last = measured
        candidate = self.integral + self.k_i * e * dt
        unsat = self.k_p * e + candidate + self.d_term
        u_min, u_max = self.u_min, self.u_max
        out = u_max if unsat > u_max else (u_min if unsat < u_min else unsat)
        if not ((unsat > u_max and e > 0.0) or (unsat < u_min and e < 0.0)):
            self.integral = candidate
        self.output = out
        return out


class WaveTable:
    """Points of one wave table and, per point, the absolute output index its last write is
    for (stream mode) and whether its value was checked against the voltage limits."""

    __slots__ = ('tid', 'values', 'written_for', 'checked')

    def __init__(self, tid: int) -> None:
        self.tid = tid
        self.clear(0)

    def clear(self, length: int) -> None:
        """Empty the table, then ``length`` zero points, none written for any output."""
        self.values = array('d', bytes(8 * length))
        self.written_for = array('q', [-1]) * length
        self.checked = array('b', bytes(length))

    def extend(self, length: int) -> None:
        """Grow to ``length`` points (zeros, unwritten)."""
        n = length - len(self.values)
        if n > 0:
            self.values.extend(array('d', bytes(8 * n)))
            self.written_for.extend(array('q', [-1]) * n)
            self.checked.extend(array('b', bytes(n)))

    def unwrite(self) -> None:
        """Forget for which output each point was written (a stream run ended)."""
        self.written_for = array('q', [-1]) * len(self.values)


class WaveGenerator:
    """One wave generator: its table (``WSL``), rate (``WTR``), and run state.

    ``index`` is the absolute point being output (-1: started, no cycle run yet); ``left``
    the cycles the current point still has; ``value`` the value in effect (the last point,
    held over an underrun); ``underrun_since`` the cycle the current underrun began (-1:
    none).
    """

    __slots__ = ('gid', 'table', 'rate', 'mode', 'running', 'stream', 'index', 'left',
                 'value', 'underrun_since', 'voltage', 'interp', 'start', 'slope')

    def __init__(self, gid: int) -> None:
        self.gid = gid
        self.table = gid
        self.rate = 1
        self.mode = 0
        self.running = False
        self.stream = False
        self.index = -1
        self.left = 0
        self.value = 0.0
        self.underrun_since = -1
        self.voltage = True
        self.interp = 0  # WTR interpolation: 0 hold, 1 straight line to the next point
        self.start = 0.0  # interpolation 1: the point's value and its change per cycle
        self.slope = 0.0


class EmulatedController:
    """A GCS 2.0 piezo controller around the project's two-axis stage model (docs/gcs.md).

    Parameters
    ----------
    profile : 'paper' or 'lab' (``stage_profile``), the plant, DAC and sensor
    cycle_hz : servo and output cycle [Hz]
    host_timeout : underrun time after which the device goes to its safe state [s]
    ramp_slew : safe-state ramp of the outputs to 0 V [V/s]
    recorder_points : points each record table keeps (a ring)
    seed : sensor-noise seed
    """

    def __init__(self, profile: str = 'lab', cycle_hz: float = 5000.0,
                 host_timeout: float = 0.1, ramp_slew: float = 200.0,
                 recorder_points: int = 100000, seed: int = 1) -> None:
        if not (math.isfinite(cycle_hz) and 100.0 <= cycle_hz <= 50000.0):
            raise ValueError(f'cycle_hz must be in [100, 50000] Hz, got {cycle_hz!r}')
        if not (math.isfinite(host_timeout) and host_timeout >= 0.0):
            raise ValueError(f'host_timeout must be finite and >= 0 s, got {host_timeout!r}')
        if not (math.isfinite(ramp_slew) and ramp_slew > 0.0):
            raise ValueError(f'ramp_slew must be finite and > 0 V/s, got {ramp_slew!r}')
        if not 1 <= int(recorder_points) <= 10_000_000:
            raise ValueError(f'recorder_points must be in 1..1e7, got {recorder_points!r}')
        self.profile = profile
        self.cycle_hz = float(cycle_hz)
        self.dt = 1.0 / self.cycle_hz
        self.host_timeout = float(host_timeout)
        self.ramp_slew = float(ramp_slew)
        self._timeout_cycles = max(1, round(self.host_timeout * self.cycle_hz))
        self._ramp_step = self.ramp_slew * self.dt
        params = stage_profile(profile, command_period=self.dt, seed=seed)
        self.stage = DahlStage(params)
        # the step disturbance waits for the first generator start (_arm_disturbance)
        self._disturbance_t_on = params.disturbance.t_on if params.disturbance else None
        self._disturbance_armed = False
        if params.disturbance is not None:
            self.stage.params = replace(params, disturbance=replace(
                params.disturbance, t_on=math.inf))
        hw = self.stage.guard.hardware
        self.v_min, self.v_max = float(hw.u_min), float(hw.u_max)
        travel = params.sensor.range_m if params.sensor else DEFAULT_TRAVEL_UM * 1e-6
        self.t_min, self.t_max = -travel, travel                      # [m]
        self.default_gains = gains_for_rate(self.cycle_hz, PidGains())
        self._lock = threading.Lock()
        self.counters = dict(out_of_limit_voltages=0, underrun_points=0, safe_states=0,
                             clients=0, commands=0, late_cycles=0, late_blocks=0,
                             slipped_cycles=0, cycles=0, connections=0, internal_errors=0,
                             slow_replies=0, max_reply_us=0)
        self.error = 0
        self._fault: tuple[str, int, float, object] | None = None
        # axes
        self.servo_on = [False, False]
        self.servo = [AxisServo(self.default_gains), AxisServo(self.default_gains)]
        self.target = [0.0, 0.0]          # closed-loop target [m]
        self.sva = [0.0, 0.0]             # open-loop base voltage [V]
        self.ff = [0.0, 0.0]              # held feedforward voltage [V]
        self.position = [0.0, 0.0]        # last sensor sample [m]
        self.output = [0.0, 0.0]          # voltage output in the last cycle (after DAC) [V]
        self.servo_out = [0.0, 0.0]       # servo output of the last cycle [V]
        self.ramping = False
        self._u = np.zeros(2)
        self.k = 0                        # cycles run
        # wave generators and tables
        self.tables = [WaveTable(t) for t in range(1, N_WAVE_TABLES + 1)]
        self.generators = [WaveGenerator(g) for g in range(1, N_GENERATORS + 1)]
        self._running: list[WaveGenerator] = []
        self._drive: list[WaveGenerator | None] = [None] * N_GENERATORS
        # data recorder
        self.record_config = list(DEFAULT_RECORD_TABLES)
        self._ring = np.zeros((int(recorder_points), N_RECORD_TABLES))
        self.rtr = 1
        self.recorded = 0
        self._rec_left = 1
        self._update_record_getter()
        self._commands = {
            '*IDN?': self._q_idn, 'ERR?': self._q_err,
            'SVO': self._c_svo, 'SVO?': self._q_svo, 'SVA': self._c_sva, 'SVA?': self._q_sva,
            'VOL?': self._q_vol, 'VMI?': self._q_vmi, 'VMA?': self._q_vma,
            'TMN?': self._q_tmn, 'TMX?': self._q_tmx,
            'MOV': self._c_mov, 'MOV?': self._q_mov, 'POS?': self._q_pos, 'ONT?': self._q_ont,
            'SPA': self._c_spa, 'SPA?': self._q_spa, 'STP': self._c_stp,
            'WAV': self._c_wav, 'WSL': self._c_wsl, 'WSL?': self._q_wsl,
            'WTR': self._c_wtr, 'WTR?': self._q_wtr, 'WGO': self._c_wgo, 'WGO?': self._q_wgo,
            'WGI?': self._q_wgi,
            'DRC': self._c_drc, 'DRC?': self._q_drc, 'RTR': self._c_rtr, 'RTR?': self._q_rtr,
            'DRL?': self._q_drl, 'DRR?': self._q_drr,
            'XCN?': self._q_xcn, 'XFI': self._c_xfi,
        }

    # ---------------------------------------------------------------- host side

    def handle(self, line: str, client_id: object = None) -> str | None:
        """The reply to one command line (without its LF), or None (a command, a refused
        query or a blank line). Refusals set the error code ``ERR?`` returns; no line
        raises. Faults injected with ``XFI`` apply (a ``DELAY`` is not waited here: see
        :meth:`respond`)."""
        return self.respond(line, client_id)[0]

    def respond(self, line: str, client_id: object = None) -> tuple[str | None, float]:
        """(reply or None, seconds the reply is to be delayed by an injected fault)."""
        if not line.strip():
            return None, 0.0
        try:
            with self._lock:
                self.counters['commands'] += 1
                reply = self._dispatch(line, client_id)
            if callable(reply):          # formatted outside the lock (large DRR? arrays)
                reply = reply()
        except GcsError as exc:
            with self._lock:
                self.error = exc.code
            return None, 0.0
        except Exception:  # noqa: BLE001 - a line must never take the controller down
            with self._lock:
                self.counters['internal_errors'] += 1
                self.error = 1
            return None, 0.0
        if reply is None:
            return None, 0.0
        with self._lock:
            return self._apply_fault(reply, client_id)

    def stop(self, client_id: object = None) -> None:
        """The stop byte 24 (``#24``): like ``STP``."""
        with self._lock:
            self.counters['commands'] += 1
            self._stop_all()

    def refuse(self, code: int) -> None:
        """Set the error code as a refused command does (e.g. 3 for a line the server
        dropped as too long)."""
        with self._lock:
            self.counters['commands'] += 1
            self.error = int(code)

    def connect(self, client_id: object) -> None:
        """A host connected (``XCN?`` clients, connections)."""
        with self._lock:
            self.counters['clients'] += 1
            self.counters['connections'] += 1

    def disconnect(self, client_id: object) -> None:
        """A host disconnected; nothing of the device's state changes (a fault it armed
        with ``XFI`` stays armed for the other clients)."""
        with self._lock:
            self.counters['clients'] -= 1

    def note_reply(self, seconds: float) -> None:
        """A reply went out ``seconds`` after its line was read (``XCN?`` ``max_reply_us``;
        ``slow_replies``: over :data:`SLOW_REPLY_S`); an injected delay not included."""
        with self._lock:
            self.counters['max_reply_us'] = max(self.counters['max_reply_us'],
                                                int(seconds * 1e6))
            self.counters['slow_replies'] += int(seconds > SLOW_REPLY_S)

    def note_timing(self, late_cycles: int = 0, late_blocks: int = 0,
                    slipped_cycles: int = 0) -> None:
        """Cycles the real-time loop ran late (or dropped to stay in real time)."""
        with self._lock:
            self.counters['late_cycles'] += late_cycles
            self.counters['late_blocks'] += late_blocks
            self.counters['slipped_cycles'] += slipped_cycles

    def _dispatch(self, line: str, client_id: object):
        if len(line) > MAX_LINE:
            raise GcsError(3)
        mnemonic, args = split_command(line)
        fn = self._commands.get(mnemonic)
        if fn is None:
            raise GcsError(2, mnemonic)
        if mnemonic == 'XFI':
            return fn(args, client_id)
        return fn(args)

    def _apply_fault(self, reply: str, client_id: object) -> tuple[str, float]:
        fault = self._fault
        if fault is None or fault[3] == client_id:
            return reply, 0.0
        kind, n, seconds, owner = fault
        self._fault = (kind, n - 1, seconds, owner) if n > 1 else None
        if kind == 'GARBLE':
            return reply.translate(_GARBLE), 0.0
        if kind == 'TRUNCATE':
            return reply[:max(1, len(reply) // 2)].rstrip('\n') or reply[0], 0.0
        return reply, seconds

    # ---------------------------------------------------------------- queries

    def _q_idn(self, args):
        return f'{IDN}, profile {self.profile}\n'

    def _q_err(self, args):
        code, self.error = self.error, 0
        return f'{code}\n'

    def _per_axis(self, args, value) -> str:
        return format_reply((AXES[a], value(a)) for a in _axes(args))

    def _q_svo(self, args):
        return self._per_axis(args, lambda a: int(self.servo_on[a]))

    def _q_sva(self, args):
        return self._per_axis(args, lambda a: _num(self.sva[a]))

    def _q_vol(self, args):
        return self._per_axis(args, lambda a: _num(self.output[a]))

    def _q_vmi(self, args):
        return self._per_axis(args, lambda a: _num(self.v_min))

    def _q_vma(self, args):
        return self._per_axis(args, lambda a: _num(self.v_max))

    def _q_tmn(self, args):
        return self._per_axis(args, lambda a: _num(self.t_min * 1e6))

    def _q_tmx(self, args):
        return self._per_axis(args, lambda a: _num(self.t_max * 1e6))

    def _q_mov(self, args):
        return self._per_axis(args, lambda a: _num(self.target[a] * 1e6))

    def _q_pos(self, args):
        return self._per_axis(args, lambda a: _num(self.position[a] * 1e6))

    def _q_ont(self, args):
        return self._per_axis(args, lambda a: int(
            self.servo_on[a] and abs(self.target[a] - self.position[a]) <= ON_TARGET_UM * 1e-6))

    def _q_spa(self, args):
        if args:
            pairs = [(_axis(a), parse_int(p)) for a, p in _groups(args, 2)]
        else:
            pairs = [(a, p) for a in range(len(AXES))
                     for p in (*SERVO_PARAMS, CYCLE_TIME_PARAM)]
        items = []
        for a, p in pairs:
            if p == CYCLE_TIME_PARAM:
                items.append((f'{AXES[a]} 0x{p:08X}', _num(self.dt)))
                continue
            if p not in SERVO_PARAMS:
                raise GcsError(54, f'parameter {p:#x}')
            name, scale = SERVO_PARAMS[p]
            items.append((f'{AXES[a]} 0x{p:08X}',
                          _num(getattr(self.servo[a].gains, name) * scale)))
        return format_reply(items)

    def _q_wsl(self, args):
        return format_reply((str(g), self.generators[g - 1].table)
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wtr(self, args):
        return format_reply((str(g), f'{self.generators[g - 1].rate} '
                                     f'{self.generators[g - 1].interp}')
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wgo(self, args):
        return format_reply((str(g), self.generators[g - 1].mode if
                             self.generators[g - 1].running else 0)
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wgi(self, args):
        return format_reply((str(g), max(self.generators[g - 1].index, 0))
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_drc(self, args):
        return format_reply((str(t), '%d %d' % self.record_config[t - 1])
                            for t in _ids(args, N_RECORD_TABLES, 17))

    def _q_rtr(self, args):
        if args:
            raise GcsError(1)
        return f'{self.rtr}\n'

    def _q_drl(self, args):
        return format_reply((str(t), self.recorded) for t in _ids(args, N_RECORD_TABLES, 17))

    def _q_drr(self, args):
        if len(args) < 2:
            raise GcsError(1, 'DRR? start n [rt ...]')
        start, n = parse_int(args[0]), parse_int(args[1])
        tables = _ids(args[2:], N_RECORD_TABLES, 17)
        if start < 1 or n < 0:
            raise GcsError(17, 'start >= 1, n >= 0')
        first = max(1, self.recorded - len(self._ring) + 1)
        if n and (start < first or start + n - 1 > self.recorded):
            raise GcsError(211, f'points {start}..{start + n - 1}; {first}..{self.recorded} '
                                'are available')
        rows = (np.arange(n) + (start - 1) % len(self._ring)) % len(self._ring)
        data = self._ring[np.ix_(rows, [t - 1 for t in tables])]   # a copy
        header = {'TYPE': 1, 'SEPARATOR': 32, 'DIM': len(tables),
                  'SAMPLE_TIME': _num(self.rtr * self.dt), 'NDATA': n}
        for i, t in enumerate(tables):
            axis, option = self.record_config[t - 1]
            header[f'NAME{i}'] = f'{RECORD_OPTIONS[option][1]} of axis {axis}'
        return lambda: format_array(header, data.tolist())

    def _q_xcn(self, args):
        return format_reply(self.counters.items())

    # ---------------------------------------------------------------- commands

    def _c_svo(self, args):
        pairs = [(_axis(a), parse_int(v)) for a, v in _groups(args, 2)]
        for a, v in pairs:
            if v not in (0, 1):
                raise GcsError(17, 'SVO state is 0 or 1')
            if self._drive[a] is not None and bool(v) != self.servo_on[a]:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            if v and not self.servo_on[a]:
                self.ramping = False
                self.target[a] = self.position[a]
                self.servo[a].reset(self.sva[a])
            elif not v and self.servo_on[a]:
                self.sva[a] = min(max(self.servo_out[a], self.v_min), self.v_max)
            self.servo_on[a] = bool(v)

    def _c_sva(self, args):
        pairs = [(_axis(a), parse_float(v)) for a, v in _groups(args, 2)]
        beyond = [v for a, v in pairs if not self.v_min <= v <= self.v_max]
        if beyond:
            self.counters['out_of_limit_voltages'] += len(beyond)
            raise GcsError(17, f'{beyond[0]} V beyond [{self.v_min}, {self.v_max}] V')
        for a, _ in pairs:
            if self.servo_on[a]:
                raise GcsError(79, 'SVA with the servo on')
            if self._drive[a] is not None:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            self.sva[a] = v
            self.ramping = False

    def _c_mov(self, args):
        pairs = [(_axis(a), parse_float(v) * 1e-6) for a, v in _groups(args, 2)]
        for a, v in pairs:
            if not self.servo_on[a]:
                raise GcsError(5, f'servo of axis {AXES[a]} is off')
            if not self.t_min <= v <= self.t_max:
                raise GcsError(7, f'{v * 1e6} um beyond the travel')
            if self._drive[a] is not None:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            self.target[a] = v

    def _c_spa(self, args):
        new = [servo.gains for servo in self.servo]
        for a, p, v in _groups(args, 3):
            a, p, v = _axis(a), parse_int(p), parse_float(v)
            if p == CYCLE_TIME_PARAM:
                raise GcsError(17, 'the servo cycle time is read-only')
            if p not in SERVO_PARAMS:
                raise GcsError(54, f'parameter {p:#x}')
            name, scale = SERVO_PARAMS[p]
            try:
                new[a] = replace(new[a], **{name: v / scale})
            except ValueError as exc:
                raise GcsError(17, str(exc)) from None
        for g in new:
            if not self.v_min <= g.u_min < g.u_max <= self.v_max:
                raise GcsError(17, 'servo output limits must satisfy VMI <= low < high <= VMA')
        for servo, g in zip(self.servo, new):
            servo.set_gains(g)

    def _c_stp(self, args):
        if args:
            raise GcsError(1)
        self._stop_all()

    def _c_wav(self, args):
        if len(args) < 5 or args[2].upper() != 'PNT' or args[1] not in ('X', '&'):
            raise GcsError(1, 'WAV t X|& PNT start n v1 ... vn')
        table = self._table(args[0])
        start, n = parse_int(args[3]), parse_int(args[4])
        if len(args) != 5 + n:
            raise GcsError(1, f'{n} points announced, {len(args) - 5} given')
        if start < 1 or n < 1 or start - 1 + n > MAX_TABLE_POINTS:
            raise GcsError(17, f'points {start}..{start - 1 + n} (1..{MAX_TABLE_POINTS})')
        values = [parse_float(v) for v in args[5:]]
        runner = self._runner(table)
        end = start - 1 + n
        if args[1] == 'X':
            if runner is not None:
                raise GcsError(17, f'wave table {table.tid} is being output')
            table.clear(end)
        else:
            length = len(table.values)
            if start - 1 > length:
                raise GcsError(17, f'start {start} leaves a gap after point {length}')
            if end > length:
                if runner is not None:
                    raise GcsError(17, f'wave table {table.tid} is being output: its length '
                                       f'{length} is fixed')
                table.extend(end)
        table.values[start - 1:end] = array('d', values)
        checked, written = table.checked, table.written_for
        length = len(table.values)
        nxt = runner.index + 1 if runner is not None else 0
        for s in range(start - 1, end):
            checked[s] = 0
            written[s] = nxt + (s - nxt) % length    # the next time point s is output

    def _c_wsl(self, args):
        pairs = [(self._generator(g), self._table(t, allow_none=True))
                 for g, t in _groups(args, 2)]
        for g, _ in pairs:
            if g.running:
                raise GcsError(17, f'wave generator {g.gid} is running')
        for g, t in pairs:
            g.table = t.tid if t is not None else 0

    def _c_wtr(self, args):
        triples = []
        for g, rate, interp in _groups(args, 3):
            g, rate, interp = self._generator(g), parse_int(rate), parse_int(interp)
            if not 1 <= rate <= 1_000_000 or interp not in (0, 1):
                raise GcsError(17, 'rate in 1..1e6 cycles, interpolation 0 or 1')
            triples.append((g, rate, interp))
        for g, rate, interp in triples:
            g.rate, g.interp = rate, interp

    def _c_wgo(self, args):
        pairs = [(self._generator(g), parse_int(m)) for g, m in _groups(args, 2)]
        for g, mode in pairs:
            if mode not in (WGO_STOP, WGO_START, WGO_STREAM):
                raise GcsError(17, f'WGO mode {mode:#x}: 0, 0x1 or 0x1001')
            if mode and (g.table == 0 or not len(self.tables[g.table - 1].values)):
                raise GcsError(212, f'wave generator {g.gid} has no wave table with points')
        started = False
        for g, mode in pairs:
            if mode == WGO_STOP:
                self._stop_generator(g, hold=True)
            else:
                self._start_generator(g, mode)
                started = True
        if started:
            self.ramping = False
            self._restart_recording()
            self._arm_disturbance()

    def _arm_disturbance(self) -> None:
        """The profile's step disturbance (lab: 0.02 N at 2 s) counts from the first
        wave-generator start, as it counts from period 0 on the simulated stage: an
        experiment through the emulator meets it at the same time as on ``dahl_plant``."""
        d = self.stage.params.disturbance
        if self._disturbance_armed or d is None:
            return
        self._disturbance_armed = True
        self.stage.params = replace(self.stage.params, disturbance=replace(
            d, t_on=self.stage.time + self._disturbance_t_on))

    def _c_drc(self, args):
        triples = []
        for t, a, option in _groups(args, 3):
            t, a, option = parse_int(t), _axis(a), parse_int(option)
            if not 1 <= t <= N_RECORD_TABLES or option not in RECORD_OPTIONS:
                raise GcsError(17, f'record table 1..{N_RECORD_TABLES}, option in '
                                   f'{sorted(RECORD_OPTIONS)}')
            triples.append((t, a, option))
        for t, a, option in triples:
            self.record_config[t - 1] = (a + 1, option)
        self._update_record_getter()

    def _c_rtr(self, args):
        if len(args) != 1:
            raise GcsError(1, 'RTR rate')
        rate = parse_int(args[0])
        if not 1 <= rate <= 1_000_000:
            raise GcsError(17, 'RTR rate in 1..1e6 cycles')
        self.rtr = rate
        self._restart_recording()

    def _c_xfi(self, args, client_id):
        if not args:
            raise GcsError(1, 'XFI GARBLE|TRUNCATE n, XFI DELAY n s, XFI ERROR code')
        kind = args[0].upper()
        if kind == 'ERROR' and len(args) == 2:
            code = parse_int(args[1])
            if code < 0:
                raise GcsError(17)
            self.error = code
            return None
        if kind in ('GARBLE', 'TRUNCATE') and len(args) == 2:
            n, seconds = parse_int(args[1]), 0.0
        elif kind == 'DELAY' and len(args) == 3:
            n, seconds = parse_int(args[1]), parse_float(args[2])
        else:
            raise GcsError(1, 'XFI GARBLE|TRUNCATE n, XFI DELAY n s, XFI ERROR code')
        if n < 0 or not 0.0 <= seconds <= MAX_FAULT_DELAY:
            raise GcsError(17, f'n >= 0, 0 <= s <= {MAX_FAULT_DELAY}')
        self._fault = (kind, n, seconds, client_id) if n else None
        return None

    # ---------------------------------------------------------------- helpers

    def _generator(self, text: str) -> WaveGenerator:
        g = parse_int(text)
        if not 1 <= g <= N_GENERATORS:
            raise GcsError(212, f'wave generator {text!r}')
        return self.generators[g - 1]

    def _table(self, text: str, allow_none: bool = False) -> WaveTable | None:
        t = parse_int(text)
        if allow_none and t == 0:
            return None
        if not 1 <= t <= N_WAVE_TABLES:
            raise GcsError(212, f'wave table {text!r}')
        return self.tables[t - 1]

    def _runner(self, table: WaveTable) -> WaveGenerator | None:
        """The first running generator that outputs ``table``."""
        for g in self._running:
            if g.table == table.tid:
                return g
        return None

    def _start_generator(self, g: WaveGenerator, mode: int) -> None:
        if g.running:
            self._stop_generator(g, hold=False)
        a = (g.gid - 1) % 2
        g.voltage = g.gid > 2 or not self.servo_on[a]
        if g.gid > 2:
            g.value = self.ff[a]
        else:
            g.value = self.sva[a] if g.voltage else self.target[a] * 1e6
        g.mode, g.running, g.stream = mode, True, mode == WGO_STREAM
        g.index, g.left, g.underrun_since = -1, 0, -1
        self._running.append(g)
        self._drive[g.gid - 1] = g

    def _stop_generator(self, g: WaveGenerator, hold: bool) -> None:
        """Stop ``g``; ``hold``: its last value stays in effect (target, SVA value or
        feedforward), so the output does not jump."""
        if not g.running:
            return
        g.running = False
        self._running.remove(g)
        self._drive[g.gid - 1] = None
        if g.stream:
            self.tables[g.table - 1].unwrite()
        if hold:
            a = (g.gid - 1) % 2
            if g.gid > 2:
                self.ff[a] = g.value
            elif g.voltage:
                self.sva[a] = min(max(g.value, self.v_min), self.v_max)
            else:
                self.target[a] = min(max(g.value * 1e-6, self.t_min), self.t_max)

    def _stop_all(self) -> None:
        """STP / #24: generators stop, targets := positions, outputs hold; error 10."""
        for g in list(self._running):
            self._stop_generator(g, hold=True)
        for a in range(len(AXES)):
            if self.servo_on[a]:
                self.target[a] = self.position[a]
        self.error = 10

    def _safe_state(self) -> None:
        """The host went silent: generators stop, servo off, outputs ramp to 0 V (73)."""
        for g in list(self._running):
            self._stop_generator(g, hold=False)
        for a in range(len(AXES)):
            self.servo_on[a] = False
            self.sva[a] = self.output[a]
            self.ff[a] = 0.0
        self.ramping = True
        self.counters['safe_states'] += 1
        self.error = 73

    def _restart_recording(self) -> None:
        self.recorded = 0
        self._rec_left = 1

    def _update_record_getter(self) -> None:
        idx = []
        for axis, option in self.record_config:
            slot = RECORD_OPTIONS[option][0]
            idx.append(_ZERO_SIGNAL if slot is None else (axis - 1) * _SIGNALS_PER_AXIS + slot)
        self._record_getter = itemgetter(*idx)

    # ---------------------------------------------------------------- the servo cycle

    def run_cycles(self, n: int) -> None:
        """Advance ``n`` servo cycles (each 1 / cycle_hz of plant time)."""
        with self._lock:
            for _ in range(int(n)):
                self._cycle()
            self.counters['cycles'] = self.k

    def _tick(self, g: WaveGenerator) -> None:
        """Advance generator ``g`` by one cycle: at a point boundary take the next point."""
        if g.underrun_since >= 0 and self.k - g.underrun_since >= self._timeout_cycles:
            self._safe_state()
            return
        if g.left > 1:
            g.left -= 1
            if g.interp:
                g.value = g.start + g.slope * (g.rate - g.left)
            return
        g.left = g.rate
        n = g.index = g.index + 1
        table = self.tables[g.table - 1]
        s = n % len(table.values)
        if g.stream:
            if table.written_for[s] != n:       # not rewritten since its last output
                self.counters['underrun_points'] += 1
                self.error = 210
                if g.underrun_since < 0:
                    g.underrun_since = self.k
                return
            g.underrun_since = -1
        v = table.values[s]
        if g.voltage and not table.checked[s]:
            table.checked[s] = 1
            if v < self.v_min or v > self.v_max:
                self.counters['out_of_limit_voltages'] += 1
        g.value = v
        if g.interp:  # a straight line to the next point (held if that is not written yet)
            s1 = (n + 1) % len(table.values)
            nxt = table.values[s1] if not g.stream or table.written_for[s1] == n + 1 else v
            g.start, g.slope = v, (nxt - v) / g.rate

    def _cycle(self) -> None:
        stage = self.stage
        y0, y1 = stage.measure().tolist()
        self.position[0], self.position[1] = y0, y1
        if self._running:
            for g in tuple(self._running):
                if g.running:
                    self._tick(g)
        drive, target, servo_out, ff = self._drive, self.target, self.servo_out, self.ff
        lo, hi, u = self.v_min, self.v_max, self._u
        if self.ramping:
            step = self._ramp_step
            for a in (0, 1):
                v = self.sva[a]
                self.sva[a] = 0.0 if abs(v) <= step else (v - step if v > 0.0 else v + step)
        for a, y in ((0, y0), (1, y1)):
            g = drive[a]
            if self.servo_on[a]:
                if g is not None:
                    t = g.value * 1e-6
                    target[a] = self.t_min if t < self.t_min else (
                        self.t_max if t > self.t_max else t)
                base = servo_out[a] = self.servo[a].step(target[a], y, self.dt)
            else:
                servo_out[a] = 0.0
                base = g.value if g is not None else self.sva[a]
            gf = drive[a + 2]
            f = ff[a] = gf.value if gf is not None else ff[a]
            v = base + f
            u[a] = lo if v < lo else (hi if v > hi else v)
        a0, a1 = stage.step(u).tolist()
        self.output[0], self.output[1] = a0, a1
        self.k += 1
        if self._rec_left > 1:
            self._rec_left -= 1
            return
        self._rec_left = self.rtr
        t0, t1 = target
        self._ring[self.recorded % len(self._ring)] = self._record_getter((
            t0 * 1e6, y0 * 1e6, (t0 - y0) * 1e6, a0, ff[0], servo_out[0],
            t1 * 1e6, y1 * 1e6, (t1 - y1) * 1e6, a1, ff[1], servo_out[1], 0.0))
        self.recorded += 1
