"""Adaptive dither amplitude, seed equations (8)-(10), spec section 4.

    d   = e_t - c
    A_d = K_s (K_p d + K_i integral(d dt) + K_d d')
    A   = clip(A1 - A_d, A_min, A_max),   A_eff = A * dither_unit

e_t is the RMS of the tracking error r - x_m over a sliding window (default one period of
the 1 Hz reference). The integrator stops while A is clipped (anti-windup).

K_s is not given by the seed. Its default, 5e6, is chosen so that A moves inside [1, 10] on
the ``tracking`` test (paper profile) rather than sitting on a bound: there e_t ~ 0.5 nm,
so A = A1 - K_s K_p (e_t - c) = 6 + 5e8 (3.73e-9 - e_t) ~ 7.6, and A follows e_t (the
start-up transient, the dither's own contribution). With K_s = 2e7 it pins at 10.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
import math

import numpy as np


@dataclass(frozen=True)
class AdaptiveDitherParams:
    """Gains and limits of the adaptive dither law (seed values by default).

    Attributes
    ----------
    c : target tracking error [m] (the seed's 37.3e-10)
    a1 : initial best estimate of A (dimensionless)
    k_p, k_i, k_d : PID gains on d [1/m, 1/(m s), s/m]
    k_s : scale from the PID output to A [dimensionless per PID unit]
    a_min, a_max : limits of A
    dither_unit : metres per unit of A
    window : length of the sliding RMS window of e_t [s]
    """

    c: float = 3.73e-9
    a1: float = 6.0
    k_p: float = 100.0
    k_i: float = -0.1
    k_d: float = 0.0
    k_s: float = 5e6
    a_min: float = 1.0
    a_max: float = 10.0
    dither_unit: float = 1e-11
    window: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f'{f.name} must be finite, got {v!r}')
        if self.a_min > self.a_max:
            raise ValueError(f'a_min ({self.a_min}) must be <= a_max ({self.a_max})')
        if self.dither_unit < 0.0:
            raise ValueError('dither_unit must be >= 0')
        if self.window <= 0.0:
            raise ValueError('window must be > 0')


class SlidingRms:
    """RMS over the last ``n`` samples, O(1) per sample (exact sum refreshed every n)."""

    def __init__(self, n: int) -> None:
        self.n = max(1, int(n))
        self.buf = np.zeros(self.n)
        self.i = 0
        self.count = 0
        self.sum = 0.0

    def push(self, e: float) -> float:
        """Add one sample and return the RMS of the window."""
        sq = e * e
        self.sum += sq - self.buf[self.i]
        self.buf[self.i] = sq
        self.i = (self.i + 1) % self.n
        self.count = min(self.count + 1, self.n)
        if self.i == 0:
            self.sum = float(self.buf.sum())
        return math.sqrt(max(self.sum, 0.0) / self.count)


class AdaptiveDither:
    """The law of eqs (8)-(10) for one axis; :meth:`step` once per command period."""

    def __init__(self, params: AdaptiveDitherParams = AdaptiveDitherParams(),
                 period: float = 1e-3) -> None:
        if not period > 0.0:
            raise ValueError('period must be > 0')
        self.period = period
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Clear the window, the integrator and the derivative memory."""
        self.rms = SlidingRms(round(self.params.window / self.period))
        self.integral = 0.0
        self.d_last: float | None = None
        self.e_t = 0.0
        self.d = 0.0
        self.a = float(np.clip(self.params.a1, self.params.a_min, self.params.a_max))
        self.clipped = False

    def set_params(self, params: AdaptiveDitherParams) -> None:
        """Take new gains from the next period on (a new window length restarts e_t)."""
        old = self.params
        self.params = params
        if params.window != old.window:
            self.rms = SlidingRms(round(params.window / self.period))

    @property
    def a_eff(self) -> float:
        """Effective dither amplitude A * dither_unit [m]."""
        return self.a * self.params.dither_unit

    def step(self, error: float, dt: float | None = None) -> float:
        """Take one tracking error sample r - x_m [m]; return A (dimensionless).

        ``dt`` defaults to the period; ``dt == 0`` returns the last A, ``dt < 0`` raises,
        a non-finite error is refused (ValueError) and leaves the state unchanged.
        """
        dt = self.period if dt is None else float(dt)
        if dt < 0.0 or not math.isfinite(dt):
            raise ValueError(f'dt must be finite and >= 0, got {dt!r}')
        if not math.isfinite(error):
            raise ValueError(f'tracking error must be finite, got {error!r}')
        if dt == 0.0:
            return self.a
        p = self.params
        self.e_t = self.rms.push(float(error))
        d = self.e_t - p.c
        deriv = 0.0 if self.d_last is None else (d - self.d_last) / dt
        integral = self.integral + d * dt
        raw = p.a1 - p.k_s * (p.k_p * d + p.k_i * integral + p.k_d * deriv)
        self.a = min(max(raw, p.a_min), p.a_max)
        self.clipped = raw != self.a
        if not self.clipped:
            self.integral = integral  # anti-windup: the integrator stops while clipped
        self.d_last = d
        self.d = d
        return self.a
