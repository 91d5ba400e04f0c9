"""Reference trajectories for both axes with exact r, r' and r''.

Every trajectory is an object with ``evaluate(t)`` returning ``(r, rd, rdd)``, each of shape
(n, 2) for times ``t`` of shape (n,) [s]; columns are the x and y axes [m, m/s, m/s^2].
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .excitation import Excitation

TWO_PI = 2.0 * math.pi


def _as_time(t) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=np.float64))


def period_sample_times(k0: int, n: int, ts: float) -> np.ndarray:
    """The reference's sample times of the ``n`` command periods k0 .. k0 + n - 1: 2n + 1
    times t_k0, t_k0 + Ts/2, t_k0+1, ..., t_k0+n [s] (start, middle and end of each period,
    t_k = float64(k) * Ts; one period's end is exactly the next one's start). Period k0 + m
    uses rows 2m, 2m + 1, 2m + 2. The batch loop and ``trajectory_generator`` both use it, so
    the graph's reference equals the batch engine's bit for bit."""
    t_k = np.arange(k0, k0 + n + 1, dtype=np.int64) * ts
    times = np.empty(2 * n + 1)
    times[0::2] = t_k
    times[1::2] = t_k[:-1] + ts / 2
    return times


def quintic_ramp(t: np.ndarray, duration: float):
    """Envelope s(t) rising 0 -> 1 over [0, duration] with s', s'' zero at both ends;
    returns (s, s', s''). ``duration = 0`` gives s = 1."""
    if duration <= 0.0:
        one = np.ones_like(t)
        return one, 0.0 * one, 0.0 * one
    x = np.clip(t / duration, 0.0, 1.0)
    inside = (t > 0.0) & (t < duration)
    s = 10 * x**3 - 15 * x**4 + 6 * x**5
    sd = np.where(inside, (30 * x**2 - 60 * x**3 + 30 * x**4) / duration, 0.0)
    sdd = np.where(inside, (60 * x - 180 * x**2 + 120 * x**3) / duration**2, 0.0)
    return s, sd, sdd


@dataclass(frozen=True)
class AxisSine:
    """``offset + amplitude s(t) sin(2 pi f t + phase)`` on one axis (amplitude in m, f in Hz,
    phase in rad), with an optional amplitude envelope s(t) rising over ``ramp`` seconds
    (see :func:`quintic_ramp`; 0 = none). ``amplitude = 0`` holds the axis at ``offset``."""

    amplitude: float = 0.0
    frequency: float = 1.0
    phase: float = 0.0
    offset: float = 0.0
    ramp: float = 0.0

    def evaluate(self, t: np.ndarray):
        """Return r, r', r'' of this axis at ``t``."""
        w = TWO_PI * self.frequency
        arg = w * t + self.phase
        sn, c = np.sin(arg), np.cos(arg)
        a = self.amplitude
        e, ed, edd = quintic_ramp(t, self.ramp)
        return (self.offset + a * e * sn, a * (ed * sn + e * w * c),
                a * (edd * sn + 2 * ed * w * c - e * w * w * sn))


@dataclass(frozen=True)
class Sine:
    """Independent sines on x and y (the ``tracking`` test: x only)."""

    x: AxisSine = AxisSine(110e-6, 1.0)
    y: AxisSine = AxisSine()

    def evaluate(self, t):
        """Return (r, rd, rdd), each (n, 2)."""
        t = _as_time(t)
        ex, ey = self.x.evaluate(t), self.y.evaluate(t)
        return tuple(np.column_stack([a, b]) for a, b in zip(ex, ey))


def circle(radius: float = 110e-6, frequency: float = 1.0, ramp: float = 0.5) -> Sine:
    """Return the ``contour`` reference: x = R sin(2 pi f t), y = R sin(2 pi f t + 90 deg).

    A stage at rest at the origin cannot jump to (0, R), so the radius grows from 0 to R
    along a spiral over the first ``ramp`` seconds (r, r', r'' continuous, all zero at
    t = 0); with the default 0.5 s this lies inside the metrics' settling window.
    """
    return Sine(AxisSine(radius, frequency, ramp=ramp),
                AxisSine(radius, frequency, math.pi / 2, ramp=ramp))


@dataclass(frozen=True)
class MultiSine:
    """The ``multi`` schedule: sine segments of (amplitude [m], frequency [Hz], cycles) on x.

    Each segment is a whole number of cycles starting at phase 0, so r is continuous (zero)
    at every switch; r' and r'' change there (amplitude and frequency change).
    """

    segments: tuple = ((90e-6, 0.25, 1), (110e-6, 0.5, 2), (130e-6, 1.0, 4))

    def switch_times(self) -> np.ndarray:
        """Times at which a segment starts [s] (the first is 0)."""
        d = [c / f for _, f, c in self.segments]
        return np.concatenate([[0.0], np.cumsum(d)])[:-1]

    @property
    def duration(self) -> float:
        """Total length of the schedule [s]."""
        return float(sum(c / f for _, f, c in self.segments))

    def evaluate(self, t):
        """Return (r, rd, rdd), each (n, 2); after the last segment r holds at 0."""
        t = _as_time(t)
        r, rd, rdd = (np.zeros((t.size, 2)) for _ in range(3))
        starts = self.switch_times()
        for (a, f, c), t0 in zip(self.segments, starts):
            m = (t >= t0) & (t < t0 + c / f)
            pr, pv, pa = AxisSine(a, f).evaluate(t[m] - t0)
            r[m, 0], rd[m, 0], rdd[m, 0] = pr, pv, pa
        return r, rd, rdd


@dataclass(frozen=True)
class Triangle:
    """Symmetric triangle scan on x of peak ``amplitude`` [m] and ``frequency`` [Hz], its
    corners rounded by a cubic blend of half-width ``corner`` (fraction of a half period) so
    r' is continuous and r'' bounded; y held."""

    amplitude: float = 50e-6
    frequency: float = 1.0
    corner: float = 0.05

    def _axis(self, t: np.ndarray):
        period = 1.0 / self.frequency
        half = 0.5 * period
        slope = 2.0 * self.amplitude / half
        b = self.corner * half
        phi = np.mod(t + half / 2.0, period)  # 0 at the lower corner, r(0) = 0
        r = np.where(phi < half, -self.amplitude + slope * phi,
                     self.amplitude - slope * (phi - half))
        rd = np.where(phi < half, slope, -slope)
        rdd = np.zeros_like(t)
        # parabolic blends: r' goes linearly through each corner over [-b, b]
        x = np.where(phi >= period - b, phi - period, phi)
        m = np.abs(x) < b
        r[m] = -self.amplitude + slope * b / 2 + slope * x[m] ** 2 / (2 * b)
        rd[m] = slope * x[m] / b
        rdd[m] = slope / b
        x = phi - half
        m = np.abs(x) < b
        r[m] = self.amplitude - slope * b / 2 - slope * x[m] ** 2 / (2 * b)
        rd[m] = -slope * x[m] / b
        rdd[m] = -slope / b
        return r, rd, rdd

    def evaluate(self, t):
        """Return (r, rd, rdd), each (n, 2)."""
        t = _as_time(t)
        z = np.zeros_like(t)
        ex = self._axis(t)
        return tuple(np.column_stack([a, z]) for a in ex)


@dataclass(frozen=True)
class Raster:
    """Raster scan: x a rounded triangle (fast axis), y a slow linear ramp over ``lines``
    lines from -height/2 to +height/2 [m] in ``lines / (2 f)`` seconds, then held."""

    width: float = 50e-6
    height: float = 50e-6
    frequency: float = 1.0
    lines: int = 10

    def evaluate(self, t):
        """Return (r, rd, rdd), each (n, 2)."""
        t = _as_time(t)
        rx, vx, ax = Triangle(self.width / 2, self.frequency).evaluate(t)
        duration = self.lines / (2.0 * self.frequency)
        speed = self.height / duration
        ty = np.clip(t, 0.0, duration)
        ry = -self.height / 2 + speed * ty
        vy = np.where((t >= 0) & (t < duration), speed, 0.0)
        return (np.column_stack([rx[:, 0], ry]), np.column_stack([vx[:, 0], vy]),
                np.column_stack([ax[:, 0], np.zeros_like(t)]))


@dataclass(frozen=True)
class SmoothStep:
    """Step of ``height`` [m] on x from ``offset`` at ``t0`` [s], with a quintic edge of
    duration ``rise`` [s] (r, r', r'' continuous)."""

    height: float = 10e-6
    t0: float = 0.5
    rise: float = 0.01
    offset: float = 0.0

    def evaluate(self, t):
        """Return (r, rd, rdd), each (n, 2)."""
        t = _as_time(t)
        s = np.clip((t - self.t0) / self.rise, 0.0, 1.0)
        inside = (t > self.t0) & (t < self.t0 + self.rise)
        r = self.offset + self.height * (10 * s**3 - 15 * s**4 + 6 * s**5)
        rd = np.where(inside, self.height / self.rise * (30 * s**2 - 60 * s**3 + 30 * s**4), 0)
        rdd = np.where(inside, self.height / self.rise**2 * (60 * s - 180 * s**2 + 120 * s**3),
                       0)
        z = np.zeros_like(t)
        return np.column_stack([r, z]), np.column_stack([rd, z]), np.column_stack([rdd, z])


SHAPES = ('sine', 'circle', 'multi', 'triangle', 'raster', 'step', 'excitation')


def make_trajectory(shape: str, amplitude: float = 110e-6, frequency: float = 1.0,
                    phase: float = 0.0, offset: float = 0.0):
    """Build a trajectory by name (what the trajectory_generator node's parameters select).

    ``amplitude`` [m] is the peak (sine, circle radius, triangle, raster half width,
    excitation) or the height (step); ``frequency`` [Hz] (excitation: 1 / one axis's segment);
    ``phase`` [rad] (sine); ``offset`` [m].
    """
    if shape == 'sine':
        return Sine(AxisSine(amplitude, frequency, phase, offset))
    if shape == 'circle':
        return circle(amplitude, frequency)
    if shape == 'multi':
        return MultiSine()
    if shape == 'triangle':
        return Triangle(amplitude, frequency)
    if shape == 'raster':
        return Raster(2 * amplitude, 2 * amplitude, frequency)
    if shape == 'step':
        return SmoothStep(amplitude, offset=offset)
    if shape == 'excitation':  # the identification signal (for the pass-through model)
        return Excitation(amplitude, frequency)
    raise ValueError(f'unknown trajectory shape {shape!r}; choose one of {SHAPES}')
