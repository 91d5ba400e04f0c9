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
        self.integral = np.zeros(self.n_axes)
        self.d_term = np.zeros(self.n_axes)
        self.y_last: np.ndarray | None = None
        self.output = np.zeros(self.n_axes)

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next period on."""
        self.gains = gains
        self.integral = np.clip(self.integral, gains.u_min, gains.u_max)

    def step(self, reference: np.ndarray, measured: np.ndarray, dt: float) -> np.ndarray:
        """Return the PID voltage [V] for error ``reference - measured`` [m].

        ``dt == 0`` returns the last output; ``dt < 0`` or non-finite inputs raise
        ValueError and leave the state unchanged.
        """
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f'dt must be finite and >= 0, got {dt!r}')
        reference = np.asarray(reference, dtype=np.float64)
        measured = np.asarray(measured, dtype=np.float64)
        if not (np.all(np.isfinite(reference)) and np.all(np.isfinite(measured))):
            raise ValueError('reference and measured position must be finite')
        if dt == 0.0:
            return self.output.copy()
        g = self.gains
        e = reference - measured
        if self.y_last is not None and g.k_d > 0.0:
            # derivative on the measurement, filtered: tau dD/dt + D = -k_d dy/dt
            alpha = g.tau_d / (g.tau_d + dt)
            self.d_term = alpha * self.d_term - g.k_d * (measured - self.y_last) / (g.tau_d + dt)
        self.y_last = measured
        candidate = self.integral + g.k_i * e * dt
        unsat = g.k_p * e + candidate + self.d_term
        out = np.clip(unsat, g.u_min, g.u_max)
        # conditional integration: keep the new integral unless it deepens a saturation
        winding = ((unsat > g.u_max) & (e > 0)) | ((unsat < g.u_min) & (e < 0))
        self.integral = np.where(winding, self.integral, candidate)
        self.output = out
        return out.copy()
