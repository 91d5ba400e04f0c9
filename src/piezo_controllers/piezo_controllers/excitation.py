"""The identification excitation: an open-loop voltage signal that shows every model parameter.

Per axis, one segment of length L = 1 / ``frequency`` (the other axis held at 0 V meanwhile,
so each axis's response and the sensor's cross-coupling are seen apart):

- 0.6 L of whole sine cycles at 0.5-4 Hz with six different amplitudes (15 % to 100 % of the
  peak): the Dahl hysteresis is rate independent but amplitude dependent, so its loops
  (b1, a1, a2) show only through several amplitudes; these frequencies sit around the slow
  pole K/D (about 1.6 Hz), where the stiffness and damping show;
- 0.3 L of a logarithmic chirp 5-250 Hz at 40 % of the peak, inside a smooth envelope: the
  damping and mass show only well above the slow pole (M w / D is a few percent at 100 Hz);
- 0.1 L at 0 V: the decay to the hysteresis remnant.

Each cycle starts and ends at 0 V, so the voltage never jumps (the command guard's slew limit
is far above the signal's 250 Hz x 2 pi x peak). The graph has no voltage input, so the signal
travels as a reference through a pass-through feedforward model (u = K r / T with M, D and the
hysteresis off: :data:`PASS_THROUGH`, ``closed_loop.open_loop_controller``), which commands
exactly the Simpson mean of the voltage over each period; the bag's ``applied_command`` is what the
stage received, whatever the path.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from piezo_stage_sim.model import AxisParams

VOLTS_PER_METRE = 1e6
"""Gain of the pass-through model: a reference of 1 um commands 1 V."""

PASS_THROUGH = AxisParams(M=1e-6, D=0.0, K=VOLTS_PER_METRE, T=1.0, b1=0.0, b0=0.0)
"""Feedforward model that turns a reference r [m] into u = K r / T (+ 1e-12 s^2 r'', which is
micro-volts at 250 Hz): the excitation's voltage path through the graph."""

CYCLES = ((1.0, 1.0), (2.0, 0.4), (0.5, 0.7), (1.0, 0.15), (4.0, 0.55), (1.0, 0.85))
"""(frequency [Hz], fraction of the peak) of the sine cycles of the low-frequency part, at the
default segment length 10 s (their frequencies scale with 10 s / L)."""
CHIRP_HZ = (5.0, 250.0)
CHIRP_LEVEL = 0.4
PARTS = (0.6, 0.3, 0.1)
"""Fractions of the segment: sine cycles, chirp, rest."""


@dataclass(frozen=True)
class Excitation:
    """The excitation on x then y; ``evaluate`` gives (u, u', u''), each (n, 2), in the units
    of ``amplitude`` (V as a voltage; m as the pass-through model's reference).

    Attributes
    ----------
    amplitude : peak value (default 75 um of reference = 75 V: about 120 um of lab travel)
    frequency : 1 / L, L the length of one axis's segment [Hz] (default 0.1: 20 s in all)
    """

    amplitude: float = 75e-6
    frequency: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.amplitude) and math.isfinite(self.frequency)
                and self.frequency > 0.0):
            raise ValueError('excitation amplitude must be finite and frequency > 0')

    @property
    def duration(self) -> float:
        """Both segments [s]."""
        return 2.0 / self.frequency

    def _segment(self, t: np.ndarray):
        """One axis's signal at segment times ``t`` [s] (0 outside [0, L))."""
        L = 1.0 / self.frequency
        scale = 10.0 / L  # cycle frequencies scale with the segment length
        u, ud, udd = (np.zeros_like(t) for _ in range(3))
        total = sum(1.0 / (f * scale) for f, _ in CYCLES)
        stretch = PARTS[0] * L / total  # cycles fill the first part exactly
        t0 = 0.0
        for f, level in CYCLES:
            w = 2 * math.pi * f * scale / stretch
            dur = 2 * math.pi / w
            m = (t >= t0) & (t < t0 + dur)
            arg = w * (t[m] - t0)
            a = level * self.amplitude
            u[m], ud[m], udd[m] = a * np.sin(arg), a * w * np.cos(arg), -a * w * w * np.sin(arg)
            t0 += dur
        c0, c1 = PARTS[0] * L, (PARTS[0] + PARTS[1]) * L
        m = (t >= c0) & (t < c1)
        tc = t[m] - c0
        dur = c1 - c0
        f0, f1 = CHIRP_HZ
        k = math.log(f1 / f0) / dur
        phase = 2 * math.pi * f0 * (np.exp(k * tc) - 1.0) / k
        w = 2 * math.pi * f0 * np.exp(k * tc)
        wd = k * w
        env = np.sin(math.pi * tc / dur) ** 2  # smooth in and out
        envd = math.pi / dur * np.sin(2 * math.pi * tc / dur)
        envdd = 2 * (math.pi / dur) ** 2 * np.cos(2 * math.pi * tc / dur)
        a = CHIRP_LEVEL * self.amplitude
        s, c = np.sin(phase), np.cos(phase)
        u[m] = a * env * s
        ud[m] = a * (envd * s + env * w * c)
        udd[m] = a * (envdd * s + 2 * envd * w * c + env * (wd * c - w * w * s))
        return u, ud, udd

    def evaluate(self, t):
        """Return (u, u', u''), each of shape (n, 2): x's segment, then y's."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        L = 1.0 / self.frequency
        out = [np.zeros((t.size, 2)) for _ in range(3)]
        for axis in range(2):
            local = t - axis * L
            inside = (local >= 0.0) & (local < L)
            for o, v in zip(out, self._segment(np.where(inside, local, -1.0))):
                o[:, axis] = np.where(inside, v, 0.0)
        return tuple(out)

    def peak_voltage(self) -> float:
        """Largest commanded voltage when used as a pass-through reference [V]."""
        return abs(self.amplitude) * VOLTS_PER_METRE
