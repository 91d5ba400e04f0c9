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


class PositionPid:
    """Discrete PID for ``n_axes`` axes; :meth:`step` once per command period."""

    def __init__(self, gains: PidGains = PidGains(), n_axes: int = 2) -> None:
        self.gains = gains
        self.n_axes = n_axes
        self.reset()

    def reset(self) -> None:
        """Clear the integrator and derivative state."""
        self._integral = [0.0] * self.n_axes
        self._d_term = [0.0] * self.n_axes
        self._y_last: list[float] | None = None
        self._output = [0.0] * self.n_axes

    integral = property(lambda self: np.array(self._integral), doc='integrator state [V]')
    d_term = property(lambda self: np.array(self._d_term), doc='filtered derivative term [V]')
    output = property(lambda self: np.array(self._output), doc='last output [V]')

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next period on."""
        self.gains = gains
        self._integral = [min(max(v, gains.u_min), gains.u_max) for v in self._integral]

    def step(self, reference: np.ndarray, measured: np.ndarray, dt: float) -> np.ndarray:
        """Return the PID voltage [V] for error ``reference - measured`` [m].

        ``dt == 0`` returns the last output; ``dt < 0`` or non-finite inputs raise
        ValueError and leave the state unchanged. Computed axis by axis on floats (the
        same IEEE operations as elementwise on arrays, without numpy's per-call cost: this
        runs in the stage's fast loop).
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
            return np.array(self._output)
        g = self.gains
        derivative = self._y_last is not None and g.k_d > 0.0
        if derivative:
            # derivative on the measurement, filtered: tau dD/dt + D = -k_d dy/dt
            alpha = g.tau_d / (g.tau_d + dt)
        out = []
        for i in range(self.n_axes):
            e = r[i] - y[i]
            if derivative:
                self._d_term[i] = (alpha * self._d_term[i]
                                   - g.k_d * (y[i] - self._y_last[i]) / (g.tau_d + dt))
            candidate = self._integral[i] + g.k_i * e * dt
            unsat = g.k_p * e + candidate + self._d_term[i]
            out.append(min(max(unsat, g.u_min), g.u_max))
            # conditional integration: keep the new integral unless it deepens a saturation
            if not ((unsat > g.u_max and e > 0) or (unsat < g.u_min and e < 0)):
                self._integral[i] = candidate
        self._y_last = y
        self._output = out
        return np.array(out)
