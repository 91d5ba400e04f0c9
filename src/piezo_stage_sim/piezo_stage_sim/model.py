"""Parameters of one axis of the piezo stage (spec section 1) and of the two-axis stage.

Everything is SI: kg, N s/m, N/m, N/V, V, m, s. The defaults are the seed's Table I.
These dataclasses validate themselves; a rejection raises ``ValueError`` naming the field.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math

import numpy as np

DAHL_FORMS = ('path', 'literal')


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


@dataclass(frozen=True)
class AxisParams:
    """Mechanics and Dahl hysteresis of one axis, eqs (1)-(3).

    Attributes
    ----------
    M : equivalent mass [kg]
    D : damping [N s/m]
    K : stiffness [N/m]
    T : piezoelectric coefficient, force per volt [N/V]
    a1, a2 : Dahl oscillator coefficients (path domain) [1/m], [1/m^2]
    b1, b0 : Dahl output gains [N per unit state]
    u_p : Dahl input constant (the seed's 30)
    """

    M: float = 0.1828
    D: float = 2.5973e3
    K: float = 2.6065e4
    T: float = 0.0468
    a1: float = 121.9874
    a2: float = 1.1773e6
    b1: float = 1.8485e6
    b0: float = 0.0
    u_p: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _finite(f.name, getattr(self, f.name)))
        for name in ('M', 'K', 'a2'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)!r}')
        if self.D < 0.0 or self.a1 < 0.0:
            raise ValueError('D and a1 must be >= 0')
        if self.T == 0.0:
            raise ValueError('T must be non-zero (no voltage would move the stage)')

    def as_array(self) -> np.ndarray:
        """Return ``[M, D, K, T, a1, a2, b1, b0, u_p]`` as float64 (the kernel's layout)."""
        return np.array([self.M, self.D, self.K, self.T, self.a1, self.a2, self.b1, self.b0,
                         self.u_p], dtype=np.float64)

    def scaled(self, **factors: float) -> 'AxisParams':
        """Return a copy with the named parameters multiplied by the given factors."""
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})

    def linear_poles(self) -> np.ndarray:
        """Return the poles of M s^2 + D s + K [rad/s] (eq. (1) without F_h)."""
        return np.sort(np.roots([self.M, self.D, self.K]).real)

    def static_gain(self) -> float:
        """Return T / K [m/V]."""
        return self.T / self.K


@dataclass(frozen=True)
class DacParams:
    """Amplifier command quantisation and limits: ``bits`` over [u_min, u_max] [V].

    ``bits = 0`` means no quantisation (only the clip).
    """

    bits: int = 16
    u_min: float = -100.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        _finite('u_min', self.u_min)
        _finite('u_max', self.u_max)
        if not self.u_min < self.u_max:
            raise ValueError(f'u_min ({self.u_min}) must be < u_max ({self.u_max})')
        if not 0 <= int(self.bits) <= 32:
            raise ValueError(f'DAC bits must be in 0..32, got {self.bits}')


@dataclass(frozen=True)
class SensorParams:
    """Position sensor: white noise ``noise_std`` [m] (seeded) and an ADC of ``bits`` over
    +-``range_m`` [m]. ``bits = 0`` means no ADC quantisation."""

    noise_std: float = 0.5e-9
    bits: int = 24
    range_m: float = 150e-6
    seed: int = 1

    def __post_init__(self) -> None:
        if _finite('noise_std', self.noise_std) < 0.0:
            raise ValueError('noise_std must be >= 0')
        if _finite('range_m', self.range_m) <= 0.0:
            raise ValueError('range_m must be > 0')
        if not 0 <= int(self.bits) <= 32:
            raise ValueError(f'ADC bits must be in 0..32, got {self.bits}')


@dataclass(frozen=True)
class Disturbance:
    """A step force ``force`` [N] on ``axis`` (0 = x, 1 = y) from time ``t_on`` [s]."""

    force: float = 0.0
    t_on: float = 0.0
    axis: int = 0


@dataclass(frozen=True)
class StageParams:
    """Everything that defines the simulated two-axis stage.

    Attributes
    ----------
    x, y : per-axis mechanics and hysteresis
    dahl_form : 'path' (Bliman-Sorine, default) or 'literal' (the seed's printed equation)
    e_xy, e_yx : kinematic cross-coupling of the measured outputs
    dac, sensor : None for ideal (profile ``paper``)
    disturbance : step force, or None
    command_period : Ts [s]
    max_substep : largest RK4 sub-step [s]; explicit RK4 is unstable above about 1.9e-4 s
    """

    x: AxisParams = field(default_factory=AxisParams)
    y: AxisParams = field(default_factory=AxisParams)
    dahl_form: str = 'path'
    e_xy: float = 0.0
    e_yx: float = 0.0
    dac: DacParams | None = None
    sensor: SensorParams | None = None
    disturbance: Disturbance | None = None
    command_period: float = 1e-3
    max_substep: float = 1e-4

    def __post_init__(self) -> None:
        if self.dahl_form not in DAHL_FORMS:
            raise ValueError(f'dahl_form must be one of {DAHL_FORMS}, got {self.dahl_form!r}')
        if not _finite('command_period', self.command_period) > 0.0:
            raise ValueError('command_period must be > 0')
        if not 0.0 < _finite('max_substep', self.max_substep) <= 1.9e-4:
            raise ValueError('max_substep must be in (0, 1.9e-4] s (RK4 stability limit)')
        for name in ('e_xy', 'e_yx'):
            if abs(_finite(name, getattr(self, name))) >= 1.0:
                raise ValueError(f'{name} must be in (-1, 1)')

    @property
    def substeps(self) -> int:
        """RK4 sub-steps per command period."""
        return max(1, math.ceil(self.command_period / self.max_substep - 1e-9))

    def axis_matrix(self) -> np.ndarray:
        """Return the (2, 9) parameter matrix of both axes."""
        return np.vstack([self.x.as_array(), self.y.as_array()])


PROFILES = ('paper', 'lab')

LAB_PLANT_FACTORS = dict(M=1.05, D=0.95, K=1.08, T=0.96, b1=1.10, a2=0.95)
"""Spec section 6: the lab plant differs from Table I by these factors."""


def stage_profile(profile: str, command_period: float = 1e-3, dahl_form: str = 'path',
                  seed: int = 1) -> StageParams:
    """Return the plant of profile ``paper`` or ``lab`` (spec section 6)."""
    if profile == 'paper':
        return StageParams(command_period=command_period, dahl_form=dahl_form)
    if profile == 'lab':
        axis = AxisParams().scaled(**LAB_PLANT_FACTORS)
        return StageParams(x=axis, y=axis, dahl_form=dahl_form, e_xy=0.01, e_yx=0.01,
                           dac=DacParams(), sensor=SensorParams(seed=seed),
                           disturbance=Disturbance(force=0.02, t_on=2.0, axis=0),
                           command_period=command_period)
    raise ValueError(f'unknown profile {profile!r}; choose one of {PROFILES}')
