"""One command period of the control stack, and the in-process (batch) closed loop.

``ControlStack`` is exactly what the node graph computes in one period, split the
same way (the nodes call the same objects in the same order), so a lockstep run of the
graph and a batch run give the same numbers::

    r(t_k + j Ts/2)  reference at the period's three nodes     (trajectory_generator,
                     published ahead, in bursts)
    u_ff,k           inverse-Dahl feedforward of r + A_eff,k-d w (inverse_dahl_feedforward,
                     with an earlier period's amplitude: computed ahead, in bursts)
    y_k              measured position at t_k                  (dahl_plant, topic state)
    u_fb,k           position servo PID(r_k - y_k)             (dahl_plant: the stage's own
                                                                fast loop, same step)
    u_k = u_ff,k + u_fb,k, held over [t_k, t_k + Ts)           (dahl_plant)
    A_k              adaptive dither level, eqs (8)-(10)       (adaptive_dither_pid, from
                                                                state taken in blocks)

The feedforward of period k uses the dither amplitude of period k-d, d =
``amplitude_delay`` (default 10 periods; A_eff of periods before 0 is the constant
``dither_amplitude``, 0 for the adaptive law): a short delay on an amplitude adapted over a
1 s window. Only the stage's own step depends on y_k within the period: everything that
crosses a process boundary is for a later period and travels ahead.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezo_stage_sim.model import AxisParams, StageParams
from piezo_stage_sim.servo import PidGains, PositionPid
from piezo_stage_sim.stage import DahlStage

from .adaptive_dither import AdaptiveDither, AdaptiveDitherParams
from .dither import DitherGenerator, DitherParams
from .excitation import PASS_THROUGH
from .feedforward import InverseDahlFeedforward
from .trajectories import period_sample_times

CONTROLLERS = ('pfc', 'dither', 'adaptive', 'feedback')


@dataclass(frozen=True)
class ControllerConfig:
    """What runs in the controller nodes.

    Attributes
    ----------
    name : 'pfc' (feedforward only), 'dither' (constant dither), 'adaptive' (eqs (8)-(10))
        or 'feedback' (feedforward plus position PID, with ``dither_amplitude`` if > 0)
    dither_amplitude : constant A_eff [m] for 'dither' and 'feedback'
    dither : waveform, frequency, seed
    adaptive : law of eqs (8)-(10) ('adaptive' only)
    pid : position PID gains ('feedback' only)
    model_x, model_y : the controller's model (the hats)
    dahl_form : Dahl form of the inverse model
    evaluation : 'mean' or 'start' (see feedforward)
    amplitude_delay : d >= 1: the feedforward of period k uses A_eff of period k - d
    """

    name: str = 'pfc'
    dither_amplitude: float = 0.0
    dither: DitherParams = field(default_factory=DitherParams)
    adaptive: AdaptiveDitherParams = field(default_factory=AdaptiveDitherParams)
    pid: PidGains = field(default_factory=PidGains)
    model_x: AxisParams = field(default_factory=AxisParams)
    model_y: AxisParams = field(default_factory=AxisParams)
    dahl_form: str = 'path'
    evaluation: str = 'mean'
    amplitude_delay: int = 10

    def __post_init__(self) -> None:
        if not (isinstance(self.amplitude_delay, int) and self.amplitude_delay >= 1):
            raise ValueError('amplitude_delay must be an integer >= 1 [periods]')
        if self.name not in CONTROLLERS:
            raise ValueError(f'unknown controller {self.name!r}; choose one of {CONTROLLERS}')
        if not (np.isfinite(self.dither_amplitude) and self.dither_amplitude >= 0.0):
            raise ValueError('dither_amplitude must be finite and >= 0 [m]')

    @property
    def adaptive_on(self) -> bool:
        """True when eqs (8)-(10) set the dither amplitude."""
        return self.name == 'adaptive'

    @property
    def feedback_on(self) -> bool:
        """True when the position PID adds to the feedforward."""
        return self.name == 'feedback'

    def constant_amplitude(self) -> float:
        """Dither amplitude A_eff [m] when not adaptive."""
        return self.dither_amplitude if self.name in ('dither', 'feedback') else 0.0


class ControlStack:
    """The controllers of one stage: adaptive dither, position PID, feedforward."""

    def __init__(self, config: ControllerConfig, period: float) -> None:
        self.config = config
        self.period = period
        config.dither.validate(1.0 / period)
        self.dither = DitherGenerator(config.dither)
        self.adaptive = [AdaptiveDither(config.adaptive, period) for _ in range(2)]
        self.pid = PositionPid(config.pid)
        self.feedforward = InverseDahlFeedforward(config.model_x, config.model_y,
                                                  config.dahl_form, config.evaluation)
        self.nodes = np.array([0.0, 0.5, 1.0]) * period

    def dither_amplitude(self, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Adaptive node's part: A (dimensionless) and A_eff [m] per axis for this period
        (the batch loop's, once per period; :meth:`dither_amplitudes` steps the same laws
        for a block)."""
        if self.config.adaptive_on:
            a = np.array([law.step(float(e)) for law, e in zip(self.adaptive, error)])
            return a, a * self.config.adaptive.dither_unit
        return np.zeros(2), np.full(2, self.config.constant_amplitude())

    def dither_amplitudes(self, errors: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`dither_amplitude` of consecutive periods: ``errors`` (n, 2) r - y [m] in
        order; returns A, A_eff [m] and the law's e_t [m] after each period, (n, 2) each."""
        n = len(errors)
        if not self.config.adaptive_on:
            e_t = np.tile([law.e_t for law in self.adaptive], (n, 1))
            return (np.zeros((n, 2)), np.full((n, 2), self.config.constant_amplitude()),
                    e_t)
        a, e_t = np.empty((n, 2)), np.empty((n, 2))
        for i, e in enumerate(np.asarray(errors, dtype=float).tolist()):
            for j, law in enumerate(self.adaptive):
                a[i, j] = law.step(e[j])
                e_t[i, j] = law.e_t
        return a, a * self.config.adaptive.dither_unit, e_t

    def feedback(self, r0: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The stage's servo part (``dahl_plant`` runs the same ``PositionPid``): u_fb [V]."""
        if not self.config.feedback_on:
            return np.zeros(2)
        return self.pid.step(r0, y, self.period)

    def initial_amplitude(self) -> np.ndarray:
        """A_eff [m] the feedforward uses while k - amplitude_delay < 0: the constant
        amplitude (0 for the adaptive law)."""
        return np.full(2, self.config.constant_amplitude())

    def command(self, t: float, r, rd, rdd, a_eff: np.ndarray) -> np.ndarray:
        """Feedforward node's part: u_ff = u_ff(r + A_eff w) [V] (A_eff of period
        k - amplitude_delay when adaptive); the plant adds the position PID's u_fb of period k.
        A block of one period of :meth:`commands`."""
        return self.commands(np.array([t]), np.asarray(r)[None], np.asarray(rd)[None],
                             np.asarray(rdd)[None], np.asarray(a_eff)[None])[0]

    def commands(self, t: np.ndarray, r, rd, rdd, a_eff: np.ndarray) -> np.ndarray:
        """:meth:`command` of B consecutive periods in one call: ``t`` (B,) their start
        times [s], ``r``, ``rd``, ``rdd`` (B, 3, 2) their reference rows, ``a_eff`` (B, 2)
        the amplitude each uses; returns u_ff (B, 2) [V]. Each period's numbers are those of
        :meth:`command` (one compiled loop over the periods, in order)."""
        w, wd, wdd = self.dither.evaluate(t[:, None] + self.nodes)  # (B, 3)
        a = a_eff[:, None, :]
        return self.feedforward.steps(r + w[:, :, None] * a, rd + wd[:, :, None] * a,
                                      rdd + wdd[:, :, None] * a)


@dataclass
class RunResult:
    """Time series of one closed-loop run, one row per command period k.

    Attributes
    ----------
    t : (n,) period start times t_k [s]
    r, rd : (n, 2) reference and its rate at t_k [m, m/s]
    y : (n, 2) measured position at t_k [m]
    x : (n, 2) true position at t_k [m] (NaN when read from a bag: not published)
    v : (n, 2) plant velocity at t_k [m/s]
    f_h : (n, 2) hysteresis force at t_k [N]
    u : (n, 2) voltage applied over [t_k, t_k + Ts) [V]
    a : (n, 2) adaptive dither level A (0 when not adaptive)
    a_eff : (n, 2) dither amplitude [m]
    e_t : (n, 2) adaptive law's tracking error measure [m]
    counters : the stage's clip and refusal counts
    bag : the bag the node graph recorded this run into (None for a batch run)
    """

    t: np.ndarray
    r: np.ndarray
    rd: np.ndarray
    y: np.ndarray
    x: np.ndarray
    v: np.ndarray
    f_h: np.ndarray
    u: np.ndarray
    a: np.ndarray
    a_eff: np.ndarray
    e_t: np.ndarray
    counters: dict
    bag: Path | None = None


def open_loop_controller() -> ControllerConfig:
    """Feedforward only, through :data:`~piezo_controllers.excitation.PASS_THROUGH`: the
    stage gets the reference as a voltage, with no model, no dither and no position servo
    (the identification's excitation)."""
    return ControllerConfig(name='pfc', model_x=PASS_THROUGH, model_y=PASS_THROUGH)


def run_closed_loop(stage_params: StageParams, trajectory, controller: ControllerConfig,
                    duration: float) -> RunResult:
    """Run the stack on the simulated stage for ``duration`` seconds in-process."""
    ts = stage_params.command_period
    n = int(round(duration / ts))
    stage = DahlStage(stage_params)
    stack = ControlStack(controller, ts)
    t = np.arange(n) * ts
    out = {k: np.zeros((n, 2)) for k in ('r', 'rd', 'y', 'x', 'v', 'f_h', 'u', 'a', 'a_eff',
                                         'e_t')}
    # start, middle and end of each period (rows 2k, 2k + 1, 2k + 2), as the graph sends them
    r_all, rd_all, rdd_all = trajectory.evaluate(period_sample_times(0, n, ts))
    a0 = stack.initial_amplitude()
    d = controller.amplitude_delay
    for k in range(n):
        rows = slice(2 * k, 2 * k + 3)
        r, rd, rdd = r_all[rows], rd_all[rows], rdd_all[rows]
        u_ff = stack.command(t[k], r, rd, rdd, out['a_eff'][k - d] if k >= d else a0)
        y = stage.measure()
        out['x'][k] = stage.state[:, 0]
        out['v'][k] = stage.state[:, 1]
        out['f_h'][k] = stage.hysteresis_force()
        a, a_eff = stack.dither_amplitude(r[0] - y)
        u_fb = stack.feedback(r[0], y)
        out['u'][k] = stage.step(u_ff + u_fb)  # the stage adds its servo to the command
        out['r'][k], out['rd'][k], out['y'][k] = r[0], rd[0], y
        out['a'][k], out['a_eff'][k] = a, a_eff
        out['e_t'][k] = [ad.e_t for ad in stack.adaptive]
    c = stage.counters
    return RunResult(t=t, counters=dict(steps=c.steps, dac_clips=c.dac_clips,
                                        adc_clips=c.adc_clips,
                                        refused_commands=c.refused_commands), **out)
