"""One sweep point: its hash, the plant/trajectory/controllers it stands for, its metrics.

A point is a flat dict of inputs (see :data:`piezo_lab.sweep.spec.PARAMETERS`). Its hash is
the SHA-256 of its canonical JSON (sorted keys, floats as their shortest exact repr) and a
version tag, so the same inputs give the same key in any process, and the noise seed of a
``noise_seed: point`` run is derived from it, not from a global stream. The run itself goes
through :func:`piezo_lab.experiments.run_experiment`, the engine every other command uses.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import hashlib
import json
import os
import time

from piezo_controllers.adaptive_dither import AdaptiveDitherParams
from piezo_controllers.closed_loop import ControllerConfig, run_closed_loop
from piezo_controllers.dither import DitherParams
from piezo_controllers.trajectories import AxisSine, circle, Sine
from piezo_stage_sim.model import stage_profile, StageParams
from piezo_stage_sim.servo import PidGains

from .spec import SpecError

VERSION = 'piezo-sweep-1'
"""Part of every hash: bump it when a change to the engine changes the numbers of a point."""

LABEL_KEYS = ('experiment', 'profile', 'controller', 'engine', 'settling_s',
              'error_definition', 'dither_amplitude_m', 'wall_time_s')
"""Keys of run_experiment's metrics that repeat an input or describe the run, not measure it."""


def canonical(point: dict) -> str:
    """The point as canonical JSON (what its hash is taken of)."""
    return json.dumps(point, sort_keys=True, separators=(',', ':'), allow_nan=False)


def point_hash(point: dict) -> str:
    """32 hex digits of SHA-256 over the version tag and the canonical inputs."""
    return hashlib.sha256(f'{VERSION}\n{canonical(point)}'.encode()).hexdigest()[:32]


@dataclass(frozen=True)
class Setup:
    """What a point runs: the arguments of run_experiment."""

    experiment: str
    profile: str
    controller: str
    plant: StageParams
    trajectory: object | None
    config: ControllerConfig
    duration: float | None
    settling: float


def _group(point: dict, prefix: str) -> dict:
    return {k[len(prefix):]: v for k, v in point.items() if k.startswith(prefix)}


def noise_seed(point: dict) -> int | None:
    """The point's noise seed: as given, derived from its hash for ``"point"``, or None."""
    seed = point.get('noise_seed')
    if seed == 'point':
        return int(point_hash(point)[:8], 16)
    return seed


def setup(point: dict) -> Setup:
    """Build the plant, trajectory and controller configuration of a point."""
    name, profile, ctrl = point['experiment'], point['profile'], point['controller']
    seed = noise_seed(point)
    plant = stage_profile(profile) if seed is None else stage_profile(profile, seed=seed)
    factors = _group(point, 'plant_factor.')
    if factors:
        plant = replace(plant, x=plant.x.scaled(**factors), y=plant.y.scaled(**factors))
    dither_kw = {k: v for k, v in _group(point, 'dither.').items() if k != 'amplitude'}
    if seed is not None:
        dither_kw['seed'] = seed
    dither = DitherParams(**dither_kw)
    config = ControllerConfig(name=ctrl, dither_amplitude=point.get('dither.amplitude', 0.0),
                              dither=dither, pid=PidGains(**_group(point, 'pid.')),
                              adaptive=AdaptiveDitherParams(**_group(point, 'adaptive.')))
    traj = _group(point, 'trajectory.')
    trajectory = None
    if traj:
        if name == 'multi':
            raise ValueError('trajectory.* is not for experiment multi (its schedule is fixed)')
        amp = traj.get('amplitude', 110e-6)
        freq = traj.get('frequency', 1.0)
        trajectory = circle(amp, freq) if name == 'contour' else Sine(AxisSine(amp, freq))
    return Setup(name, profile, ctrl, plant, trajectory, config, point.get('duration'),
                 point['settling'])


def check_point(point: dict, where: str) -> None:
    """Raise SpecError (prefixed with ``where``) unless the point can run."""
    try:
        s = setup(point)
        s.config.dither.validate(1.0 / s.plant.command_period)
    except (TypeError, ValueError) as exc:
        raise SpecError(f'{where}: {exc}') from None
    if s.controller == 'dither' and 'dither.amplitude' not in point:
        raise SpecError(f'{where}: controller dither needs dither.amplitude (a sweep does not '
                        'run an sr-sweep per point)')
    if s.duration is not None and s.duration <= s.settling:
        raise SpecError(f'{where}: duration ({s.duration:g} s) must be longer than settling '
                        f'({s.settling:g} s)')


def flatten(metrics: dict, prefix: str = '') -> dict:
    """Numbers of a metrics dict as flat columns: ``clips.dac_clips``, ``switches.0.rms...``."""
    out = {}
    for k, v in metrics.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(flatten(v, f'{key}.'))
        elif isinstance(v, (list, tuple)):
            for i, item in enumerate(v):
                out.update(flatten(item if isinstance(item, dict) else {'': item},
                                   f'{key}.{i}.'))
        elif isinstance(v, bool):
            out[key] = int(v)
        elif isinstance(v, (int, float)):
            out[key.rstrip('.')] = float(v) if isinstance(v, float) else v
    return out


def evaluate(point: dict, runner=run_closed_loop, engine: str = 'batch',
             keep_runs: bool = False) -> dict:
    """Run one point; return its record: ``hash``, ``inputs``, ``metrics`` (flat numbers),
    ``seconds`` (wall time of the run in the process that ran it), ``pid``, and with
    ``keep_runs`` the ``runs`` as [(meta, RunResult)], as run_experiment's ``on_run`` got them.
    """
    from ..experiments import run_experiment
    s = setup(point)
    runs = []
    t0 = time.perf_counter()
    metrics, _ = run_experiment(s.experiment, s.profile, s.controller, runner, engine,
                                settling=s.settling, duration=s.duration, plant=s.plant,
                                trajectory=s.trajectory, config=s.config,
                                on_run=(lambda meta, run: runs.append((meta, run)))
                                if keep_runs else None)
    record = dict(hash=point_hash(point), inputs=point,
                  metrics=flatten({k: v for k, v in metrics.items() if k not in LABEL_KEYS}),
                  seconds=time.perf_counter() - t0, pid=os.getpid())
    if keep_runs:
        record['runs'] = runs
    return record
