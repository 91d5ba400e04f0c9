"""The simulated two-axis stage: plant (eqs (1)-(3)), DAC, sensor and command hold.

``DahlStage`` advances one command period at a time. Per period k::

    y_k = stage.measure()        # sensor sample of x(t_k): coupling, noise, ADC
    stage.step(u_k)              # DAC (clip, quantise), hold u_k over [t_k, t_k + Ts)

Every clip (DAC range, ADC range) is counted in ``stage.counters``, never silent. Every
command first passes the always-on :class:`piezo_stage_sim.safety.CommandGuard`
(``stage.guard``: voltage limits and slew-rate limit, its own counters), so no command
outside the guard's limits reaches the model, in the batch engine and the node alike.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .dahl import hysteresis_force, rk4_stage
from .model import StageParams
from .safety import CommandGuard, hardware_limits


@dataclass
class StageCounters:
    """Counts of what the stage changed or refused, reported in diagnostics."""

    steps: int = 0
    dac_clips: int = 0
    adc_clips: int = 0
    refused_commands: int = 0


def quantize(value: np.ndarray, lo: float, hi: float, bits: int) -> tuple[np.ndarray, int]:
    """Clip ``value`` to [lo, hi] and round to ``bits`` over that range.

    Returns the quantised array and how many entries were clipped. ``bits = 0``: clip only.
    """
    clipped = np.clip(value, lo, hi)
    n_clipped = int(np.count_nonzero(clipped != value))
    if bits > 0:
        lsb = (hi - lo) / (2.0 ** bits - 1.0)
        clipped = lo + np.round((clipped - lo) / lsb) * lsb
    return clipped, n_clipped


def quantize1(value: float, lo: float, hi: float, bits: int) -> tuple[float, int]:
    """:func:`quantize` of one Python float: (the value, 1 if it was clipped else 0)."""
    c = hi if value > hi else (lo if value < lo else value)
    clipped = int(c != value)
    if bits > 0:
        lsb = (hi - lo) / (2.0 ** bits - 1.0)
        c = lo + round((c - lo) / lsb) * lsb
    return c, clipped


class DahlStage:
    """Two-axis Dahl stage advancing one command period per :meth:`step`.

    Parameters
    ----------
    params : StageParams
        Plant, DAC, sensor, coupling, disturbance and timing.
    """

    def __init__(self, params: StageParams) -> None:
        self.params = params
        self._axis = params.axis_matrix()
        self._literal = params.dahl_form == 'literal'
        self._n = params.substeps
        self._dt = params.command_period / self._n
        self.counters = StageCounters()
        self.guard = CommandGuard(hardware_limits(params))
        self.reset()

    def reset(self) -> None:
        """Return to rest at x = 0 with the Dahl state V = 0, time 0, counters kept."""
        self.state = np.zeros((2, 4))
        self.k = 0
        self.last_command = np.zeros(2)
        self.guard.reset()
        seed = self.params.sensor.seed if self.params.sensor else 0
        self._rng = np.random.default_rng(seed)

    @property
    def time(self) -> float:
        """Current plant time t_k = k Ts [s]."""
        return self.k * self.params.command_period

    @property
    def position(self) -> np.ndarray:
        """True positions [x, y] [m] (before coupling and sensor)."""
        return self.state[:, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """True velocities [m/s]."""
        return self.state[:, 1].copy()

    def hysteresis_force(self) -> np.ndarray:
        """Current F_h of both axes [N]."""
        return np.array([hysteresis_force(s[2], s[3], s[1], p)
                         for s, p in zip(self.state, self._axis)])

    def disturbance_force(self, t: float) -> np.ndarray:
        """External force F_d on [x, y] at time ``t`` [N]."""
        f = np.zeros(2)
        d = self.params.disturbance
        if d is not None and d.force != 0.0 and t >= d.t_on - 1e-12:
            f[d.axis] = d.force
        return f

    def measure(self) -> np.ndarray:
        """Return the sensor sample of the current positions [m] (consumes noise draws):
        :meth:`measure_xy` as an array."""
        return np.array(self.measure_xy())

    def measure_xy(self) -> tuple[float, float]:
        """The sensor sample [m] on Python floats: coupling, noise, ADC clip and rounding,
        counted. One period's few values cost less as floats than numpy's overhead per call
        (the stage's fast loop, ``gcs_emulator``'s 5 kHz cycle, the batch engine)."""
        s = self.state
        x0, x1 = float(s[0, 0]), float(s[1, 0])
        p = self.params
        y0, y1 = x0 + p.e_xy * x1, p.e_yx * x0 + x1
        sensor = p.sensor
        if sensor is not None:
            if sensor.noise_std > 0.0:
                n0, n1 = self._rng.normal(0.0, sensor.noise_std, 2).tolist()
                y0, y1 = y0 + n0, y1 + n1
            lo, hi = -sensor.range_m, sensor.range_m
            y0, c0 = quantize1(y0, lo, hi, sensor.bits)
            y1, c1 = quantize1(y1, lo, hi, sensor.bits)
            self.counters.adc_clips += c0 + c1
        return y0, y1

    def step_xy(self, u0: float, u1: float) -> tuple[float, float]:
        """:meth:`step` on Python floats (see :meth:`measure_xy`): a non-finite command is
        refused (counted) and the last one held; then the guard, the DAC's clip and
        rounding (counted), the disturbance, one period of the model. Returns the voltage
        applied [V]."""
        if not (math.isfinite(u0) and math.isfinite(u1)):
            self.counters.refused_commands += 1
            u0, u1 = self.last_command.tolist()
        p = self.params
        dac = p.dac
        if dac is not None:
            self.counters.dac_clips += ((u0 < dac.u_min or u0 > dac.u_max)
                                        + (u1 < dac.u_min or u1 > dac.u_max))
        w0, w1 = self.guard.apply_xy(u0, u1, p.command_period)
        if dac is not None:
            w0, c0 = quantize1(w0, dac.u_min, dac.u_max, dac.bits)
            w1, c1 = quantize1(w1, dac.u_min, dac.u_max, dac.bits)
            self.counters.dac_clips += c0 + c1
        self.last_command = np.array([w0, w1])
        f = np.zeros(2)
        d = p.disturbance
        if d is not None and d.force != 0.0 and self.time >= d.t_on - 1e-12:
            f[d.axis] = d.force
        rk4_stage(self.state, self.last_command, f, self._axis, self._literal, self._dt,
                  self._n)
        self.k += 1
        self.counters.steps += 1
        return w0, w1

    def apply_limits(self, u: np.ndarray) -> np.ndarray:
        """Return the voltage the amplifier actually outputs for command ``u`` [V]."""
        dac = self.params.dac
        if dac is None:
            return np.asarray(u, dtype=np.float64)
        v, n = quantize(np.asarray(u, dtype=np.float64), dac.u_min, dac.u_max, dac.bits)
        self.counters.dac_clips += n
        return v

    def step(self, u) -> np.ndarray:
        """Hold command ``u`` = [u_x, u_y] [V] over one period and advance to t_{k+1}:
        :meth:`step_xy` on an array.

        A non-finite or wrongly shaped command is refused (counted) and the last applied
        command is held instead. Returns the voltage applied [V].
        """
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (2,):
            self.counters.refused_commands += 1
            u0, u1 = self.last_command.tolist()  # held, through the guard (step_xy)
        else:
            u0, u1 = float(u[0]), float(u[1])
        return np.array(self.step_xy(u0, u1))

    def advance(self, u, duration: float, t: float) -> np.ndarray:
        """Hold ``u`` [V] for ``duration`` [s] from time ``t`` (off the period grid; used by
        open-loop simulation of recorded voltages). Does not move the period counter."""
        if not (np.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'duration must be finite and >= 0, got {duration!r}')
        applied = self._accept(u, max(duration, self.params.command_period))
        if duration > 0.0:
            n = max(1, int(np.ceil(duration / self.params.max_substep - 1e-9)))
            rk4_stage(self.state, applied, self.disturbance_force(t), self._axis,
                      self._literal, duration / n, n)
        return applied

    def _accept(self, u, dt: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            self.counters.refused_commands += 1
            u = self.last_command  # held, through the guard (its limits may have narrowed)
        dac = self.params.dac
        if dac is not None:  # a command beyond the DAC range counts as a DAC clip, as before
            self.counters.dac_clips += int(np.count_nonzero((u < dac.u_min) | (u > dac.u_max)))
        self.last_command = self.apply_limits(self.guard.apply(u, dt))
        return self.last_command
