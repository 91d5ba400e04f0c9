"""The plant's command guard: voltage limits and a slew-rate limit, always on (ROS-free).

Every command reaches the plant model through :meth:`CommandGuard.apply` (``DahlStage``
calls it in ``step`` and ``advance``, so the batch engine and the node graph share it and stay
bit-exact)::

    u_safe = clip(u, max(u_prev - S dt, u_min), min(u_prev + S dt, u_max))

with u_prev the last voltage the guard let through, S the slew limit [V/s] and dt the time
since that command [s]. A non-finite or wrongly shaped command is refused and u_prev held.
Every clip and refusal is counted (``GuardCounters``), never silent.

Hardware limits: :func:`hardware_limits` of a stage is the amplifier/DAC range (lab: the 16-bit
DAC's -100..+100 V; paper, which models no DAC: the same +-100 V amplifier) and
:data:`HARDWARE_MAX_SLEW`. :meth:`CommandGuard.set_limits` narrows the limits at run time but
never widens them past the hardware limits (ValueError).

Default slew limit: 1e5 V/s (100 V per 1 ms period). The seed's experiments on both profiles
(tracking, multi, contour; pfc, adaptive, feedback) peak at 3.9e4 V/s, in the first period of
``tracking`` (0 V -> u_ff(0) = 38.6 V, the damping term of the sine's initial speed); the steady
1 Hz sine needs under 1e3 V/s. So the default never clips a normal experiment (tested: batch
results unchanged) and still stops a full-range jump (-100 -> +100 V) inside one period.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

HARDWARE_U_MIN = -100.0
HARDWARE_U_MAX = 100.0
"""Amplifier range when the stage models no DAC (profile paper) [V]."""
HARDWARE_MAX_SLEW = 1e5
"""Largest slew rate the guard can be set to, and its default [V/s]."""


@dataclass
class GuardCounters:
    """What the guard changed or refused (reported in /diagnostics)."""

    commands: int = 0
    voltage_clips: int = 0
    slew_clips: int = 0
    refused: int = 0

    @property
    def clips(self) -> int:
        """Entries changed by either limit."""
        return self.voltage_clips + self.slew_clips


@dataclass(frozen=True)
class GuardLimits:
    """Voltage range [u_min, u_max] [V] and slew limit max_slew [V/s] (> 0)."""

    u_min: float = HARDWARE_U_MIN
    u_max: float = HARDWARE_U_MAX
    max_slew: float = HARDWARE_MAX_SLEW

    def __post_init__(self) -> None:
        for name in ('u_min', 'u_max', 'max_slew'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f'{name} must be a finite number, got {v!r}')
        if not self.u_min < self.u_max:
            raise ValueError(f'u_min ({self.u_min}) must be < u_max ({self.u_max})')
        if not self.max_slew > 0.0:
            raise ValueError(f'max_slew must be > 0, got {self.max_slew}')

    def within(self, hw: 'GuardLimits') -> str | None:
        """Why these limits are wider than ``hw``, or None."""
        if self.u_min < hw.u_min or self.u_max > hw.u_max:
            return (f'voltage limits [{self.u_min:g}, {self.u_max:g}] V exceed the hardware '
                    f'range [{hw.u_min:g}, {hw.u_max:g}] V')
        if self.max_slew > hw.max_slew:
            return f'max_slew {self.max_slew:g} V/s exceeds the hardware {hw.max_slew:g} V/s'
        return None


def hardware_limits(stage_params) -> GuardLimits:
    """The hardware limits of a ``StageParams``: its DAC range, else +-100 V."""
    dac = getattr(stage_params, 'dac', None)
    if dac is not None:
        return GuardLimits(float(dac.u_min), float(dac.u_max), HARDWARE_MAX_SLEW)
    return GuardLimits()


class CommandGuard:
    """Voltage and slew limits on every command to the plant (see the module docstring).

    Parameters
    ----------
    hardware : the limits that can never be widened
    limits : the active limits (default: the hardware's); must lie within ``hardware``
    """

    def __init__(self, hardware: GuardLimits, limits: GuardLimits | None = None) -> None:
        self.hardware = hardware
        self.limits = hardware
        self.counters = GuardCounters()
        self.last = np.zeros(2)
        if limits is not None:
            self.set_limits(limits)

    def set_limits(self, limits: GuardLimits) -> None:
        """Narrow (or restore) the active limits; ValueError if wider than the hardware's."""
        reason = limits.within(self.hardware)
        if reason:
            raise ValueError(reason)
        self.limits = limits

    def narrow_to(self, limits: GuardLimits) -> None:
        """Set the active limits to ``limits`` intersected with the hardware's (never wider)."""
        hw = self.hardware
        self.set_limits(GuardLimits(max(limits.u_min, hw.u_min), min(limits.u_max, hw.u_max),
                                    min(limits.max_slew, hw.max_slew)))

    def reset(self, last=(0.0, 0.0)) -> None:
        """Forget the previous command (the plant is back at rest with ``last`` applied)."""
        self.last = np.asarray(last, dtype=np.float64).copy()

    def apply_xy(self, u0: float, u1: float, dt: float) -> tuple[float, float]:
        """:meth:`apply` on two Python floats (the same limits, slew and counters), for a
        caller stepping one short cycle at a time without numpy's overhead per call."""
        self.counters.commands += 1
        if not (math.isfinite(u0) and math.isfinite(u1)):
            self.counters.refused += 1
            l0, l1 = self.last.tolist()
            return l0, l1
        lim = self.limits
        lo, hi = lim.u_min, lim.u_max
        v0 = hi if u0 > hi else (lo if u0 < lo else u0)
        v1 = hi if u1 > hi else (lo if u1 < lo else u1)
        self.counters.voltage_clips += (v0 != u0) + (v1 != u1)
        step = lim.max_slew * max(float(dt), 0.0)
        l0, l1 = self.last.tolist()
        w0 = min(max(v0, max(l0 - step, lo)), min(l0 + step, hi))
        w1 = min(max(v1, max(l1 - step, lo)), min(l1 + step, hi))
        self.counters.slew_clips += (w0 != v0) + (w1 != v1)
        self.last = np.array([w0, w1])
        return w0, w1

    def apply(self, u, dt: float) -> np.ndarray:
        """Return the command that may reach the plant for ``u`` [V], ``dt`` [s] after the
        previous one. Refused (non-finite, shape != (2,)): the previous command."""
        u = np.asarray(u, dtype=np.float64)
        self.counters.commands += 1
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            self.counters.refused += 1
            return self.last.copy()
        lim = self.limits
        v = np.clip(u, lim.u_min, lim.u_max)
        self.counters.voltage_clips += int(np.count_nonzero(v != u))
        step = lim.max_slew * max(float(dt), 0.0)
        lo = np.maximum(self.last - step, lim.u_min)
        hi = np.minimum(self.last + step, lim.u_max)
        w = np.minimum(np.maximum(v, lo), hi)
        self.counters.slew_clips += int(np.count_nonzero(w != v))
        self.last = w
        return w.copy()
