"""A sweep specification: which inputs are fixed, gridded or drawn, expanded into points.

A spec (YAML or a dict) has up to four keys::

    name: robustness                      # optional, shown in the report
    fixed:                                # one value each
      experiment: tracking
      profile: paper
    grid:                                 # every combination, in the order given
      controller: [pfc, feedback]
      dither.amplitude: {logspace: [1.0e-12, 1.0e-7, 20]}
    monte_carlo:                          # seeded draws, the same plants for each grid point
      samples: 200
      seed: 1
      parameters:
        plant_factor.K: {uniform: [0.9, 1.1]}

A point is a flat dict of inputs (parameter name -> value). Sample ``i`` of a Monte Carlo draws
each parameter from its own stream, ``SeedSequence([seed, i, crc32(name)])``, so a point's
inputs depend on neither the order of evaluation nor the other samples: more samples keep the
first ones, and adding a parameter leaves the others' draws as they were.
"""
from __future__ import annotations

from dataclasses import dataclass
import itertools
import math
from pathlib import Path
import zlib

import numpy as np

from piezo_controllers.closed_loop import CONTROLLERS
from piezo_controllers.dither import WAVEFORMS
from piezo_stage_sim.model import PROFILES


class SpecError(ValueError):
    """A bad sweep spec: one line naming the field."""


@dataclass(frozen=True)
class Param:
    """One sweepable input: a number (with a lower bound) or one of ``choices``."""

    doc: str
    choices: tuple | None = None
    low: float | None = None
    low_open: bool = False
    integer: bool = False

    def check(self, field: str, value):
        """Return ``value`` in canonical form (float, int or str) or raise SpecError."""
        if self.choices is not None:
            if value not in self.choices:
                raise SpecError(f'{field}: {value!r} is not one of {", ".join(self.choices)}')
            return value
        if isinstance(value, bool):
            raise SpecError(f'{field}: expected a number, got {value!r}')
        if self.integer:
            if not isinstance(value, int):
                raise SpecError(f'{field}: expected an integer, got {value!r}')
            return int(value)
        try:  # YAML 1.1 reads 1e-10 (no dot) as a string
            number = float(value)
        except (TypeError, ValueError):
            raise SpecError(f'{field}: expected a number, got {value!r}') from None
        if not math.isfinite(number):
            raise SpecError(f'{field}: must be finite, got {value!r}')
        if self.low is not None and (number <= self.low if self.low_open else number < self.low):
            raise SpecError(f'{field}: must be {">" if self.low_open else ">="} {self.low:g}, '
                            f'got {value!r}')
        return number


POSITIVE = dict(low=0.0, low_open=True)
NON_NEGATIVE = dict(low=0.0)
PLANT_FACTORS = ('M', 'D', 'K', 'T', 'a1', 'a2', 'b1')
EXPERIMENTS = ('tracking', 'contour', 'multi', 'hysteresis')

PARAMETERS: dict[str, Param] = {
    'experiment': Param('experiment run at the point (default tracking)', EXPERIMENTS),
    'profile': Param('plant profile (default paper)', PROFILES),
    'controller': Param('controller (default pfc)', CONTROLLERS),
    'duration': Param("simulated length [s] (default: the experiment's own)", **POSITIVE),
    'settling': Param('seconds left out of every metric (default 0.5) [s]', **NON_NEGATIVE),
    **{f'plant_factor.{k}': Param(f"factor on the profile's {k} of both axes (1 = unchanged; "
                                  "the controllers keep the Table I model)", **POSITIVE)
       for k in PLANT_FACTORS},
    'pid.k_p': Param('position PID proportional gain [V/m] (feedback)', **NON_NEGATIVE),
    'pid.k_i': Param('position PID integral gain [V/(m s)] (feedback)', **NON_NEGATIVE),
    'pid.k_d': Param('position PID derivative gain [V s/m] (feedback)', **NON_NEGATIVE),
    'adaptive.c': Param('adaptive law target error c [m] (adaptive)'),
    'adaptive.k_p': Param('adaptive law k_p [1/m] (adaptive)'),
    'adaptive.k_i': Param('adaptive law k_i [1/(m s)] (adaptive)'),
    'adaptive.k_s': Param('adaptive law k_s (adaptive)'),
    'dither.amplitude': Param('constant dither amplitude A_eff [m] (dither, feedback)',
                              **NON_NEGATIVE),
    'dither.frequency': Param('dither frequency f_d [Hz]', **POSITIVE),
    'dither.waveform': Param('dither waveform', WAVEFORMS),
    'trajectory.amplitude': Param('reference amplitude (contour: radius) [m] (not multi)',
                                  **POSITIVE),
    'trajectory.frequency': Param('reference frequency [Hz] (not multi)', **POSITIVE),
    'noise_seed': Param('seed of the sensor noise and the noise dither; "point": derived from '
                        'the point\'s hash (default: the profile\'s fixed seeds)'),
    'sample': Param('Monte Carlo sample index (set by monte_carlo)', integer=True, low=0),
}
"""Every input a point may set, by name."""

DEFAULTS = dict(experiment='tracking', profile='paper', controller='pfc', settling=0.5)
"""Inputs every point has (the others, when absent, take the code's defaults)."""

DISTRIBUTIONS = ('uniform', 'normal', 'loguniform', 'choice')
GRID_RANGES = ('linspace', 'logspace')
TOP_KEYS = ('name', 'fixed', 'grid', 'monte_carlo')


def check_value(field: str, name: str, value):
    """Canonical form of ``value`` for parameter ``name`` (``field`` names it in errors)."""
    if name not in PARAMETERS:
        raise SpecError(f'{field}: unknown parameter (known: {", ".join(PARAMETERS)})')
    if name == 'noise_seed':
        if value == 'point':
            return value
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise SpecError(f'{field}: expected an integer >= 0 or "point", got {value!r}')
        return value
    return PARAMETERS[name].check(field, value)


def _numbers(field: str, args, n: int) -> list[float]:
    if not isinstance(args, list) or len(args) != n:
        raise SpecError(f'{field}: expected a list of {n} numbers, got {args!r}')
    return [Param('').check(field, a) for a in args]


def grid_values(field: str, name: str, spec) -> list:
    """The values of one grid axis: a non-empty list, or {linspace|logspace: [a, b, n]}."""
    if isinstance(spec, dict):
        if len(spec) != 1 or next(iter(spec)) not in GRID_RANGES:
            raise SpecError(f'{field}: a range is {{linspace: [a, b, n]}} or '
                            f'{{logspace: [a, b, n]}}, got {spec!r}')
        kind, args = next(iter(spec.items()))
        if not (isinstance(args, list) and len(args) == 3 and isinstance(args[2], int)
                and not isinstance(args[2], bool)):
            raise SpecError(f'{field}.{kind}: expected [a, b, n] with n an integer, got '
                            f'{args!r}')
        a, b = _numbers(f'{field}.{kind}', args[:2], 2)
        if args[2] < 1:
            raise SpecError(f'{field}.{kind}: empty range (n = {args[2]})')
        if kind == 'logspace':
            if a <= 0 or b <= 0:
                raise SpecError(f'{field}.logspace: a and b must be > 0, got {a!r}, {b!r}')
            values = np.geomspace(a, b, args[2])
        else:
            values = np.linspace(a, b, args[2])
        spec = [float(v) for v in values]
    if not isinstance(spec, list):
        raise SpecError(f'{field}: expected a list of values or a range, got {spec!r}')
    if not spec:
        raise SpecError(f'{field}: empty grid (no values)')
    return [check_value(f'{field}[{i}]', name, v) for i, v in enumerate(spec)]


@dataclass(frozen=True)
class Distribution:
    """A seeded distribution of one parameter."""

    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator):
        """One value."""
        if self.kind == 'uniform':
            return float(rng.uniform(*self.args))
        if self.kind == 'normal':
            return float(rng.normal(*self.args))
        if self.kind == 'loguniform':
            return float(np.exp(rng.uniform(*np.log(self.args))))
        return self.args[int(rng.integers(len(self.args)))]


def distribution(field: str, spec) -> Distribution:
    """Parse {uniform: [lo, hi]}, {normal: [mean, std]}, {loguniform: [lo, hi]} or
    {choice: [v, ...]}."""
    if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS):
        raise SpecError(f'{field}: a distribution is one of '
                        f'{", ".join(f"{{{d}: [...]}}" for d in DISTRIBUTIONS)}, got {spec!r}')
    kind, args = next(iter(spec.items()))
    f = f'{field}.{kind}'
    if kind == 'choice':
        if not isinstance(args, list) or not args:
            raise SpecError(f'{f}: expected a non-empty list of values, got {args!r}')
        return Distribution(kind, tuple(args))
    a, b = _numbers(f, args, 2)
    if kind in ('uniform', 'loguniform') and not a <= b:
        raise SpecError(f'{f}: empty range (low {a!r} > high {b!r})')
    if kind == 'loguniform' and a <= 0:
        raise SpecError(f'{f}: low must be > 0, got {a!r}')
    if kind == 'normal' and b < 0:
        raise SpecError(f'{f}: std must be >= 0, got {b!r}')
    return Distribution(kind, (a, b))


@dataclass(frozen=True)
class SweepSpec:
    """A parsed spec: its name, its points (flat input dicts) and the swept names."""

    name: str
    points: tuple
    swept: tuple
    """Parameters that vary between points (grid and Monte Carlo), in spec order."""


def _mapping(field: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SpecError(f'{field}: expected a mapping, got {value!r}')
    return value


def parse_spec(data, source: str = 'spec') -> SweepSpec:
    """Check and expand a spec (a dict) into its points; SpecError names the bad field."""
    from .point import check_point
    if not isinstance(data, dict):
        raise SpecError(f'{source}: expected a mapping with {", ".join(TOP_KEYS)}')
    for key in data:
        if key not in TOP_KEYS:
            raise SpecError(f'{source}: {key}: unknown key (known: {", ".join(TOP_KEYS)})')
    fixed = {k: check_value(f'{source}: fixed.{k}', k, v)
             for k, v in _mapping(f'{source}: fixed', data.get('fixed')).items()}
    grid = {k: grid_values(f'{source}: grid.{k}', k, v)
            for k, v in _mapping(f'{source}: grid', data.get('grid')).items()}
    mc = _mapping(f'{source}: monte_carlo', data.get('monte_carlo'))
    draws, samples, seed = {}, [None], 0
    if mc:
        for key in mc:
            if key not in ('samples', 'seed', 'parameters'):
                raise SpecError(f'{source}: monte_carlo.{key}: unknown key (known: samples, '
                                'seed, parameters)')
        n = mc.get('samples')
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise SpecError(f'{source}: monte_carlo.samples: expected an integer >= 1, got '
                            f'{n!r}')
        seed = mc.get('seed', 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SpecError(f'{source}: monte_carlo.seed: expected an integer >= 0, got '
                            f'{seed!r}')
        params = _mapping(f'{source}: monte_carlo.parameters', mc.get('parameters'))
        if not params:
            raise SpecError(f'{source}: monte_carlo.parameters: nothing to draw')
        for k, v in params.items():
            f = f'{source}: monte_carlo.parameters.{k}'
            if k not in PARAMETERS:
                raise SpecError(f'{f}: unknown parameter (known: {", ".join(PARAMETERS)})')
            draws[k] = distribution(f, v)
            if draws[k].kind == 'choice':
                for i, c in enumerate(draws[k].args):
                    check_value(f'{f}.choice[{i}]', k, c)
        samples = list(range(n))
    for part, names in (('fixed', fixed), ('grid', grid), ('monte_carlo.parameters', draws)):
        if 'sample' in names:
            raise SpecError(f'{source}: {part}.sample: set by monte_carlo, not by hand')
    overlap = (set(fixed) & set(grid)) | (set(fixed) & set(draws)) | (set(grid) & set(draws))
    if overlap:
        raise SpecError(f'{source}: {sorted(overlap)[0]}: set in more than one of fixed, grid, '
                        'monte_carlo')
    points = []
    for combo in itertools.product(*grid.values()):
        for i in samples:
            point = dict(DEFAULTS, **fixed, **dict(zip(grid, combo)))
            if i is not None:
                point['sample'] = i
                for k, d in draws.items():
                    rng = np.random.default_rng(np.random.SeedSequence(
                        [seed, i, zlib.crc32(k.encode())]))
                    point[k] = check_value(f'{source}: monte_carlo.parameters.{k}', k,
                                           d.draw(rng))
            points.append(point)
    for i, p in enumerate(points):
        check_point(p, f'{source}: point {i}')
    name = data.get('name', Path(source).stem)
    return SweepSpec(str(name), tuple(points), tuple([*grid, *draws]))


def load_spec(path: Path) -> SweepSpec:
    """Read and parse a YAML spec file."""
    import yaml
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SpecError(f'cannot read {path}: {exc.strerror}') from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f':{mark.line + 1}' if mark is not None else ''
        raise SpecError(f'{path}{where}: not valid YAML '
                        f'({getattr(exc, "problem", None) or exc})') from None
    return parse_spec(data, str(path))
