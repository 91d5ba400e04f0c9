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

Layout: the controller's state, the GCS command table (mnemonic -> handler) and the host
side are here, in :class:`EmulatedController`; each of its parts is a module of its own:

- ``piezo_gcs.axis_commands``: ``SVO``, ``SVA``, ``MOV``, ``SPA``, ``STP`` and the per-axis
  queries;
- ``piezo_gcs.wave_generator``: the wave tables and generators (``WAV``, ``WSL``, ``WTR``,
  ``WGO``), their advance per cycle and stream underruns;
- ``piezo_gcs.data_recorder``: ``DRC``, ``RTR``, ``DRL?``, ``DRR?``;
- ``piezo_gcs.fault_injection``: ``XFI``;
- ``piezo_gcs.servo_cycle``: the servo cycle (the axis PID is the stage's,
  ``piezo_stage_sim.servo.AxisPid``) and the safe state;
- ``piezo_gcs.arguments``: command arguments and the error codes they are refused with
  (the codes' meanings: ``piezo_gcs.protocol.ERRORS``).
"""
from __future__ import annotations

from dataclasses import replace
import math
import threading

import numpy as np

from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.servo import AxisPid, gains_for_rate, PidGains
from piezo_stage_sim.stage import DahlStage

from .axis_commands import AxisCommands
from .data_recorder import DataRecorder, DEFAULT_RECORD_TABLES, N_RECORD_TABLES
from .fault_injection import FaultInjection
from .protocol import format_reply, GcsError, split_command
from .servo_cycle import ServoCycle
from .wave_generator import N_GENERATORS, N_WAVE_TABLES, WaveGenerator, WaveGenerators, WaveTable

IDN = 'piezo_gcs, gcs_emulator (GCS 2.0 subset after E-727), 0, 0.1.0'
MAX_LINE = 65536
"""Longest command line [characters] (error 3 beyond; the server drops the line)."""
SLOW_REPLY_S = 1e-3
"""A reply sent later than this after its line was read is slow (``XCN?`` ``slow_replies``)."""
DEFAULT_TRAVEL_UM = 150.0
"""Travel +- [um] when the profile models no sensor (``paper``); else the sensor's range."""


class EmulatedController(AxisCommands, WaveGenerators, DataRecorder, FaultInjection,
                         ServoCycle):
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
        self._refusal: tuple[str, int, int, object] | None = None  # XFI REFUSE
        # axes
        self.servo_on = [False, False]
        self.servo = [AxisPid(self.default_gains), AxisPid(self.default_gains)]
        self.target = [0.0, 0.0]          # closed-loop target [m]
        self.sva = [0.0, 0.0]             # open-loop base voltage [V]
        self.ff = [0.0, 0.0]              # held feedforward voltage [V]
        self.position = [0.0, 0.0]        # last sensor sample [m]
        self.output = [0.0, 0.0]          # voltage output in the last cycle (after DAC) [V]
        self.servo_out = [0.0, 0.0]       # servo output of the last cycle [V]
        self.ramping = False
        self._u = [0.0, 0.0]  # the cycle's command [V], Python floats (DahlStage.step_xy)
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
        self._check_refusal(mnemonic, client_id)
        return fn(args)

    # ---------------------------------------------------------------- controller queries

    def _q_idn(self, args):
        return f'{IDN}, profile {self.profile}\n'

    def _q_err(self, args):
        code, self.error = self.error, 0
        return f'{code}\n'

    def _q_xcn(self, args):
        return format_reply(self.counters.items())
