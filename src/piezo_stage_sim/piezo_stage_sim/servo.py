"""The stage's position servo: a PID on r - x_m (spec section 5), run in the stage's period step.

Parallel form with a first-order filtered derivative (time constant ``tau_d``) on the
measurement, output limits, and conditional-integration anti-windup (the integrator does
not move in a direction that would deepen a saturation). Vectorised over both axes.

Default gains (profile ``lab``): with the plant's low-frequency gain T/K = 1.8e-6 m/V and its
slow pole at 10 rad/s, k_p = 5e7 V/m puts the crossover near k_p (T/K) 10 = 900 rad/s
(143 Hz, well below the 1 kHz command rate); k_i / k_p = 200 rad/s puts the PI zero a
factor 4.5 below it. The phase margin is then about 47 deg (90 from the plant's pole,
26 from the half-period hold delay, 12 from the PI zero). Chosen by a sweep of k_p in
3e7..7e7 and k_i in 6e9..2e10 on ``tracking`` and ``contour`` (lab): RMS 3.6 nm and
1.3 nm; higher gains gain little and lose margin.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
import math

import numpy as np


@dataclass(frozen=True)
class PidGains:
    """Gains and limits of the position PID.

    Attributes
    ----------
    k_p : proportional gain [V/m]
    k_i : integral gain [V/(m s)]
    k_d : derivative gain [V s/m]
    tau_d : derivative filter time constant [s]
    u_min, u_max : output limits [V]
    """

    k_p: float = 5.0e7
    k_i: float = 1.0e10
    k_d: float = 0.0
    tau_d: float = 2e-4
    u_min: float = -30.0
    u_max: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f'{f.name} must be finite, got {v!r}')
        if self.u_min > self.u_max:
            raise ValueError(f'u_min ({self.u_min}) must be <= u_max ({self.u_max})')
        if self.tau_d < 0.0:
            raise ValueError('tau_d must be >= 0')
        if min(self.k_p, self.k_i, self.k_d) < 0.0:
            raise ValueError('PID gains must be >= 0 (the plant gain T/K is positive)')


DESIGN_RATE_HZ = 1000.0
"""Command rate the default gains were designed for [Hz]."""


def gains_for_rate(rate_hz: float, gains: PidGains = PidGains()) -> PidGains:
    """The design of ``gains`` (made at :data:`DESIGN_RATE_HZ`) moved to a slower command
    rate: crossover and PI zero scale with the rate (k_p by s = rate / 1 kHz, k_i by s^2,
    k_d unchanged in seconds), so the phase margin against the half-period hold delay stays
    the same. At 200 Hz the 1 kHz gains put the crossover where the hold delay alone costs
    129 deg: the PID chatters between its limits (the lab profile's batch loop: 3.4 um worst
    tracking error with them, 0.15 um with these). At or above the design rate: unchanged."""
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f'rate_hz must be finite and > 0, got {rate_hz!r}')
    s = min(1.0, rate_hz / DESIGN_RATE_HZ)
    return replace(gains, k_p=gains.k_p * s, k_i=gains.k_i * s * s)


class AxisPid:
    """The position PID of one axis on plain floats (parallel form, filtered derivative on
    the measurement, output limits, conditional integration): a period costs about a
    microsecond instead of a vectorised call's fifteen. The stage's servo
    (:class:`PositionPid`, one per axis) and the emulated controller's servo cycle
    (``piezo_gcs.servo_cycle``, its own gains per axis) both run it. SI: error [m],
    output [V]."""

    __slots__ = ('gains', 'k_p', 'k_i', 'k_d', 'tau_d', 'u_min', 'u_max', 'integral',
                 'd_term', 'y_last', 'output')

    def __init__(self, gains: PidGains) -> None:
        self.set_gains(gains)
        self.reset()

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next period on (the integral is clipped to the limits)."""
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
            # derivative on the measurement, filtered: tau dD/dt + D = -k_d dy/dt
            tau = self.tau_d
            self.d_term = (tau / (tau + dt) * self.d_term
                           - self.k_d * (measured - self.y_last) / (tau + dt))
        self.y_last = measured
        candidate = self.integral + self.k_i * e * dt
        unsat = self.k_p * e + candidate + self.d_term
        u_min, u_max = self.u_min, self.u_max
        out = u_max if unsat > u_max else (u_min if unsat < u_min else unsat)
        # conditional integration: keep the new integral unless it deepens a saturation
        if not ((unsat > u_max and e > 0.0) or (unsat < u_min and e < 0.0)):
            self.integral = candidate
        self.output = out
        return out


class PositionPid:
    """Discrete PID for ``n_axes`` axes (an :class:`AxisPid` each, the same gains);
    :meth:`step` once per command period."""

    def __init__(self, gains: PidGains = PidGains(), n_axes: int = 2) -> None:
        self.gains = gains
        self.n_axes = n_axes
        self.axes = [AxisPid(gains) for _ in range(n_axes)]

    def reset(self) -> None:
        """Clear the integrator and derivative state."""
        for a in self.axes:
            a.reset()

    integral = property(lambda self: np.array([a.integral for a in self.axes]),
                        doc='integrator state [V]')
    d_term = property(lambda self: np.array([a.d_term for a in self.axes]),
                      doc='filtered derivative term [V]')
    output = property(lambda self: np.array([a.output for a in self.axes]),
                      doc='last output [V]')

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next period on."""
        self.gains = gains
        for a in self.axes:
            a.set_gains(gains)

    def step_xy(self, r0: float, r1: float, y0: float, y1: float,
                dt: float) -> tuple[float, float]:
        """:meth:`step` of two axes on Python floats, without its checks: for the stage's
        period step, whose references passed validation, whose measurements are its own
        sensor's and whose ``dt`` is its period (> 0). The same arithmetic, bit for bit."""
        a0, a1 = self.axes
        return a0.step(r0, y0, dt), a1.step(r1, y1, dt)

    def step(self, reference: np.ndarray, measured: np.ndarray, dt: float) -> np.ndarray:
        """Return the PID voltage [V] for error ``reference - measured`` [m].

        ``dt == 0`` returns the last output; ``dt < 0`` or non-finite inputs raise
        ValueError and leave the state unchanged.
        """
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f'dt must be finite and >= 0, got {dt!r}')
        r = [float(v) for v in reference]
        y = [float(v) for v in measured]
        if len(r) != self.n_axes or len(y) != self.n_axes:
            raise ValueError(f'reference and measured position need {self.n_axes} values')
        if not all(map(math.isfinite, r + y)):
            raise ValueError('reference and measured position must be finite')
        if dt == 0.0:
            return self.output
        return np.array([a.step(ri, yi, dt) for a, ri, yi in zip(self.axes, r, y)])
