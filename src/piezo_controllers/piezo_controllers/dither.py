"""Dither waveforms of unit amplitude (spec section 3).

The dither is a displacement added to the reference that the inverse model sees:
``r_dithered = r + A_eff w(2 pi f_d t)``. ``DitherGenerator.evaluate(t)`` returns ``w``,
``w'`` and ``w''`` (per second) at the times ``t`` [s]; the noise waveforms are held for one
dither interval 1/f_d (seeded, reproducible) and so have zero derivatives.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

WAVEFORMS = ('sine', 'triangle', 'square', 'uniform', 'gaussian')


@dataclass(frozen=True)
class DitherParams:
    """Waveform, frequency f_d [Hz] and noise seed of the dither."""

    waveform: str = 'sine'
    frequency: float = 100.0
    seed: int = 7

    def validate(self, command_rate: float) -> None:
        """Raise ValueError unless the waveform is known and 0 < f_d < command_rate / 2."""
        if self.waveform not in WAVEFORMS:
            raise ValueError(f'unknown dither waveform {self.waveform!r}; choose one of '
                             f'{WAVEFORMS}')
        if not (math.isfinite(self.frequency) and 0.0 < self.frequency < command_rate / 2):
            raise ValueError(f'dither frequency must be in (0, {command_rate / 2:g}) Hz '
                             f'(below half the command rate), got {self.frequency!r}')


class DitherGenerator:
    """Unit-amplitude dither w(t) with its derivatives.

    Noise samples are drawn in order of their interval index, so a generator evaluated at
    increasing times (as every controller does) is deterministic for a given seed.
    """

    def __init__(self, params: DitherParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self._noise: list[float] = []

    def _noise_at(self, idx: np.ndarray) -> np.ndarray:
        need = int(idx.max()) + 1 if idx.size else 0
        while len(self._noise) < need:
            n = max(1024, need - len(self._noise))
            if self.params.waveform == 'uniform':
                self._noise.extend(self._rng.uniform(-1.0, 1.0, n).tolist())
            else:
                self._noise.extend(self._rng.standard_normal(n).tolist())
        return np.asarray(self._noise, dtype=np.float64)[np.maximum(idx, 0)]

    def evaluate(self, t):
        """Return (w, w', w'') at times ``t`` [s]; arrays of the shape of ``t``."""
        t = np.asarray(t, dtype=np.float64)
        f = self.params.frequency
        wave = self.params.waveform
        omega = 2.0 * math.pi * f
        zero = np.zeros_like(t)
        if wave == 'sine':
            s, c = np.sin(omega * t), np.cos(omega * t)
            return s, omega * c, -omega * omega * s
        if wave == 'triangle':
            # peak 1, zero at t = 0 rising, slope 4 f
            w = (2.0 / math.pi) * np.arcsin(np.sin(omega * t))
            return w, 4.0 * f * np.sign(np.cos(omega * t)), zero
        if wave == 'square':
            return np.where(np.sin(omega * t) >= 0.0, 1.0, -1.0), zero, zero
        idx = np.floor(t * f + 1e-9).astype(np.int64)
        return self._noise_at(np.atleast_1d(idx)).reshape(t.shape), zero, zero
