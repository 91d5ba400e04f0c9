"""The seed's experiments (spec section 7) and Table II, on any engine.

An engine is a callable ``runner(stage_params, trajectory, controller, duration) ->
RunResult``: :func:`piezo_controllers.closed_loop.run_closed_loop` in-process (``batch``),
or the node graph. Metrics are computed from a RunResult only, so a run and the analysis of
its recording share one path.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
import math
from typing import Callable

import numpy as np

from piezo_controllers import metrics as mt
from piezo_controllers.closed_loop import ControllerConfig, run_closed_loop, RunResult
from piezo_controllers.metrics import percent_reduction
from piezo_controllers.trajectories import circle, MultiSine, Sine
from piezo_stage_sim.model import stage_profile

EXPERIMENTS = ('tracking', 'multi', 'contour', 'sr-sweep', 'hysteresis')
RADIUS = 110e-6
SWEEP_AMPLITUDES = tuple(np.logspace(-12, -7, 20))
"""Constant dither amplitudes of ``sr-sweep`` [m]: 20 log-spaced points, 1 pm to 100 nm."""

SEED_TABLE2 = {
    'pfc': dict(label='undithered (pure feedforward)', rms_error_nm=37.22,
                error_reduction_pct=0.0, rms_contour_error_nm=85.483),
    'dither': dict(label='unadaptive best displacement dither', rms_error_nm=31.42,
                   error_reduction_pct=15.788, rms_contour_error_nm=79.319),
    'adaptive': dict(label='PID adaptive dither', rms_error_nm=29.546,
                     error_reduction_pct=20.617, rms_contour_error_nm=70.964),
}
"""The seed paper's Table II, shown beside our figures, never used as a result."""

SR_DIP_PCT = 1.0
"""A sweep shows a stochastic-resonance dip when its minimum is interior and at least this many
percent below the undithered error (smaller differences are numerical noise)."""

Runner = Callable[..., RunResult]
OnRun = Callable[[dict, RunResult], None]


def _run(runner: Runner, on_run: OnRun | None, meta: dict, plant, traj,
         cfg: ControllerConfig, duration: float) -> RunResult:
    """Call the engine once; hand the run and its description to ``on_run`` (recording)."""
    run = runner(plant, traj, cfg, duration)
    if on_run is not None:
        on_run(dict(meta, controller=cfg.name, dither_amplitude_m=cfg.constant_amplitude(),
                    command_period_s=plant.command_period, duration_s=duration), run)
    return run


@dataclass(frozen=True)
class Experiment:
    """Reference and length of one experiment."""

    name: str
    trajectory: object
    duration: float
    axes: str  # 'x' or 'xy': which axes the error metrics cover


def experiment(name: str, hysteresis_cycles: int = 30) -> Experiment:
    """Return the definition of experiment ``name`` (``sr-sweep`` runs ``tracking``)."""
    if name in ('tracking', 'sr-sweep'):
        return Experiment(name, Sine(), 4.0, 'x')
    if name == 'multi':
        traj = MultiSine()
        return Experiment(name, traj, traj.duration, 'x')
    if name == 'contour':
        return Experiment(name, circle(RADIUS, 1.0), 4.0, 'xy')
    if name == 'hysteresis':
        return Experiment(name, Sine(), float(hysteresis_cycles), 'x')
    raise ValueError(f'unknown experiment {name!r}; choose one of {EXPERIMENTS}')


def controller_config(name: str, dither_amplitude: float | None = None,
                      **overrides) -> ControllerConfig:
    """Return the configuration of controller ``name`` (see ControllerConfig)."""
    return ControllerConfig(name=name, dither_amplitude=dither_amplitude or 0.0, **overrides)


def tracking_metrics(run: RunResult, axes: str, settling: float) -> dict:
    """RMS and max of r - x_m [nm] after the settling window (x, or both axes combined)."""
    m = mt.settled(run.t, settling)
    e = (run.r - run.y)[m]
    e = e[:, 0] if axes == 'x' else e
    return dict(rms_error_nm=mt.nm(mt.rms(e)), max_error_nm=mt.nm(mt.max_abs(e)),
                rms_error_x_nm=mt.nm(mt.rms(e if axes == 'x' else e[:, 0])))


def before_disturbance(run: RunResult, plant, axes: str, settling: float) -> dict:
    """RMS error [nm] over [settling, disturbance.t_on), where a plant has a step disturbance
    (no feedforward can reject it, so a model is judged before it); {} otherwise."""
    d = plant.disturbance
    if d is None or d.force == 0.0 or d.t_on <= settling:
        return {}
    m = mt.settled(run.t, settling) & (run.t < d.t_on - 1e-12)
    e = (run.r - run.y)[m]
    return dict(rms_error_before_disturbance_nm=mt.nm(mt.rms(e[:, 0] if axes == 'x' else e)),
                disturbance_t_on_s=float(d.t_on))


def contour_metrics(run: RunResult, settling: float, radius: float = RADIUS) -> dict:
    """RMS and max contour error [nm] of the measured circle."""
    m = mt.settled(run.t, settling)
    ce = mt.contour_error_circle(run.y[m], radius)
    return dict(rms_contour_error_nm=mt.nm(mt.rms(ce)),
                max_contour_error_nm=mt.nm(mt.max_abs(ce)))


def switch_metrics(run: RunResult, traj: MultiSine, half_window: float = 0.25) -> list:
    """Error around each amplitude/frequency switch of ``multi``: +-half_window [s]."""
    out = []
    for ts in traj.switch_times()[1:]:
        m = np.abs(run.t - ts) <= half_window
        if not np.any(m):  # a shortened run ends before this switch
            continue
        e = (run.r - run.y)[m, 0]
        out.append(dict(t_switch_s=float(ts), rms_error_nm=mt.nm(mt.rms(e)),
                        max_error_nm=mt.nm(mt.max_abs(e))))
    return out


def last_cycle(run: RunResult, frequency: float = 1.0) -> np.ndarray:
    """Mask of the samples of the last whole reference cycle."""
    period = 1.0 / frequency
    t_end = run.t[-1] + (run.t[1] - run.t[0])
    return run.t >= t_end - period - 1e-12


def hysteresis_metrics(run: RunResult) -> dict:
    """Loop areas over the last cycle: x_m against r [m^2] and against u [m V]."""
    m = last_cycle(run)
    return dict(loop_area=mt.loop_area(run.r[m, 0], run.y[m, 0]),
                loop_area_u=mt.loop_area(run.u[m, 0], run.y[m, 0]))


def dither_metrics(run: RunResult, settling: float) -> dict:
    """Mean and range of the adaptive dither level A on x after the settling window."""
    m = mt.settled(run.t, settling)
    a = run.a[m, 0]
    return dict(dither_level_mean=float(a.mean()), dither_level_min=float(a.min()),
                dither_level_max=float(a.max()),
                dither_amplitude_mean_m=float(run.a_eff[m, 0].mean()))


def error_definition(name: str) -> str:
    """What ``rms_error_nm`` measures for experiment ``name``."""
    if name == 'contour':
        return 'r - x_m, both axes: RMS of the error vector norm'
    return 'r - x_m at each period start, x axis'


def run_metrics(name: str, run: RunResult, settling: float,
                exp: Experiment | None = None) -> dict:
    """All metrics of one run of experiment ``name`` (not ``sr-sweep``); ``exp`` is the
    experiment as run (default: its definition; a contour's radius is its x amplitude)."""
    exp = exp or experiment(name)
    out = tracking_metrics(run, exp.axes, settling)
    if name == 'contour':
        out.update(contour_metrics(run, settling, exp.trajectory.x.amplitude))
    if name == 'multi':
        out['switches'] = switch_metrics(run, exp.trajectory)
    if name == 'hysteresis':
        out.update(hysteresis_metrics(run))
    out.update(dither_metrics(run, settling))
    out['clips'] = run.counters
    return out


def sr_sweep_points(profile: str, amplitudes=SWEEP_AMPLITUDES,
                    settling: float = mt.DEFAULT_SETTLING_S) -> list[dict]:
    """The ``sr-sweep`` as sweep points (see :mod:`piezo_lab.sweep`): the undithered
    tracking run, then one ``dither`` run per constant amplitude [m]."""
    base = dict(experiment='tracking', profile=profile, settling=float(settling))
    return [dict(base, controller='pfc')] + [
        dict(base, controller='dither', **{'dither.amplitude': float(a)}) for a in amplitudes]


def sweep(profile: str, runner: Runner = run_closed_loop, amplitudes=SWEEP_AMPLITUDES,
          settling: float = mt.DEFAULT_SETTLING_S,
          progress: Callable[[str], None] | None = None, on_run: OnRun | None = None,
          engine: str = 'batch', pmap=None) -> dict:
    """The ``sr-sweep``: tracking with constant dither amplitudes; the undithered run too.

    Its points run through :func:`piezo_lab.sweep.run_points` on ``pmap`` (a
    :func:`piezo_lab.sweep.point_map`; default: in this process, with ``runner``, which is
    what the node graph and the main job's prefetching need). Each run reaches ``on_run``
    in point order, whichever process computed it.
    """
    from .sweep import point_map, run_points
    from .sweep.point import evaluate
    points = sr_sweep_points(profile, amplitudes, settling)
    amps = [None, *amplitudes]

    def say(done: int, total: int, record: dict) -> None:
        if progress and record:
            i = points.index(record['inputs'])
            if i > 0:
                progress(f'sr-sweep {i}/{len(amplitudes)}: A_eff = {amps[i]:.3g} m, RMS '
                         f'{record["metrics"]["rms_error_nm"]:.3f} nm')

    fn = partial(evaluate, runner=runner, engine=engine, keep_runs=on_run is not None)
    result = run_points(points, fn, pmap or point_map(workers=1), on_point=say)
    result.raise_failures()
    records = result.records
    if on_run is not None:
        meta = dict(experiment='sr-sweep', profile=profile, engine=engine, settling_s=settling)
        for i, record in enumerate(records):
            for run_meta, run in record['runs']:
                on_run(dict(run_meta, **meta, sweep_point=i - 1), run)
    undithered = records[0]['metrics']['rms_error_nm']
    sweep_pts = [dict(amplitude_m=float(a), rms_error_nm=r['metrics']['rms_error_nm'])
                 for a, r in zip(amplitudes, records[1:])]
    return sweep_summary(sweep_pts, undithered)


def sweep_summary(points: list, undithered_nm: float) -> dict:
    """Best amplitude of a sweep and whether the curve has a stochastic-resonance dip."""
    errs = np.array([p['rms_error_nm'] for p in points])
    i = int(np.argmin(errs))
    gain = percent_reduction(undithered_nm, float(errs[i]))
    return dict(sweep=points, best_amplitude_m=points[i]['amplitude_m'],
                best_rms_error_nm=float(errs[i]), undithered_rms_error_nm=undithered_nm,
                best_reduction_pct=gain, interior_minimum=bool(0 < i < len(points) - 1),
                resonance_dip=bool(0 < i < len(points) - 1 and gain > SR_DIP_PCT))


def run_experiment(name: str, profile: str, controller: str, runner: Runner = run_closed_loop,
                   engine: str = 'batch', dither_amplitude: float | None = None,
                   settling: float = mt.DEFAULT_SETTLING_S, hysteresis_cycles: int = 30,
                   progress: Callable[[str], None] | None = None,
                   on_run: OnRun | None = None,
                   duration: float | None = None, model=None, *, plant=None,
                   trajectory=None, config: ControllerConfig | None = None,
                   pmap=None) -> tuple[dict, dict]:
    """Run one experiment; return (metrics, runs) where runs maps a label to RunResult.

    ``duration`` [s] overrides the experiment's simulated length (not for sr-sweep).
    ``model``: the controllers' model (AxisParams of x and y) instead of Table I.
    ``plant`` (StageParams), ``trajectory`` and ``config`` (the ControllerConfig of
    ``controller``) override the profile's plant, the experiment's reference and the
    controller's defaults (what a sweep point varies). ``pmap`` runs an sr-sweep's points
    (see :func:`sweep`).

    ``dither`` without ``dither_amplitude`` first runs the profile's ``sr-sweep`` and uses
    its best amplitude. ``hysteresis`` also runs the undithered (pfc) stack for the percent
    change of the loop area.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f'unknown experiment {name!r}; choose one of {EXPERIMENTS}')
    if not (math.isfinite(settling) and settling >= 0.0):
        raise ValueError('settling must be finite and >= 0 s')
    if config is not None and config.name != controller:
        raise ValueError(f'config is for {config.name!r}, not {controller!r}')
    if config is not None and model:
        raise ValueError('give the model in config or as model, not both')
    base = config or controller_config(
        controller, dither_amplitude,
        **(dict(model_x=model[0], model_y=model[1]) if model else {}))
    result = dict(experiment=name, profile=profile, controller=controller, engine=engine,
                  settling_s=settling, error_definition=error_definition(name))
    if name == 'sr-sweep':
        s = sweep(profile, runner, settling=settling, progress=progress, on_run=on_run,
                  engine=engine, pmap=pmap)
        result.update(s)
        result['rms_error_nm'] = s['best_rms_error_nm']
        result['max_error_nm'] = float('nan')
        return result, {}
    if controller == 'dither' and dither_amplitude is None and config is None:
        s = sweep(profile, runner, settling=settling, progress=progress, on_run=on_run,
                  engine=engine, pmap=pmap)
        base = replace(base, dither_amplitude=s['best_amplitude_m'])
        result['best_amplitude_m'] = s['best_amplitude_m']
    result['dither_amplitude_m'] = base.constant_amplitude()
    exp = experiment(name, hysteresis_cycles)
    if duration is not None:
        if not (math.isfinite(duration) and duration > settling):
            raise ValueError(f'duration must be longer than the settling window '
                             f'({settling:g} s), got {duration!r}')
        exp = replace(exp, duration=float(duration))
    if trajectory is not None:
        exp = replace(exp, trajectory=trajectory)
    plant = plant or stage_profile(profile)
    if progress:
        progress(f'{name} / {profile} / {controller}: {exp.duration:g} s simulated')
    meta = dict(experiment=name, profile=profile, engine=engine, settling_s=settling,
                **({'model': 'identified'} if model else {}))
    run = _run(runner, on_run, meta, plant, exp.trajectory, base, exp.duration)
    runs = {controller: run}
    result.update(run_metrics(name, run, settling, exp))
    result.update(before_disturbance(run, plant, exp.axes, settling))
    if name == 'hysteresis':
        if controller == 'pfc':
            base_run = run
        else:
            base_run = _run(runner, on_run, dict(meta, baseline=True), plant, exp.trajectory,
                            replace(base, name='pfc', dither_amplitude=0.0), exp.duration)
            runs['pfc'] = base_run
        ref = hysteresis_metrics(base_run)
        result['undithered_loop_area'] = ref['loop_area']
        result['loop_area_change_pct'] = -mt.percent_reduction(ref['loop_area'],
                                                               result['loop_area'])
        result['loop_area_u_change_pct'] = -mt.percent_reduction(ref['loop_area_u'],
                                                                 result['loop_area_u'])
    return result, runs


def table2(profile: str, runner: Runner = run_closed_loop, engine: str = 'batch',
           settling: float = mt.DEFAULT_SETTLING_S,
           progress: Callable[[str], None] | None = None,
           on_run: OnRun | None = None, amplitudes=SWEEP_AMPLITUDES,
           duration: float | None = None) -> tuple[dict, dict]:
    """Our Table II: tracking and contour RMS for pfc, best dither, adaptive (and feedback).

    Returns (table, runs) with ``table['rows']`` one per controller. ``amplitudes`` of the
    sweep and ``duration`` [s] of each run may be reduced for a quick run.
    """
    s = sweep(profile, runner, amplitudes, settling=settling,
              progress=progress, on_run=on_run, engine=engine)
    best = s['best_amplitude_m']
    rows, runs = [], {}
    for ctrl in ('pfc', 'dither', 'adaptive', 'feedback'):
        amp = best if ctrl == 'dither' else None
        tr, r1 = run_experiment('tracking', profile, ctrl, runner, engine, amp, settling,
                                progress=progress, on_run=on_run, duration=duration)
        co, r2 = run_experiment('contour', profile, ctrl, runner, engine, amp, settling,
                                progress=progress, on_run=on_run, duration=duration)
        runs[f'tracking/{ctrl}'] = r1[ctrl]
        runs[f'contour/{ctrl}'] = r2[ctrl]
        rows.append(dict(controller=ctrl, rms_error_nm=tr['rms_error_nm'],
                         rms_contour_error_nm=co['rms_contour_error_nm'],
                         dither_amplitude_m=tr['dither_amplitude_m'],
                         seed=SEED_TABLE2.get(ctrl)))
    base = rows[0]['rms_error_nm']
    for row in rows:
        row['error_reduction_pct'] = mt.percent_reduction(base, row['rms_error_nm'])
    table = dict(profile=profile, engine=engine, settling_s=settling,
                 best_amplitude_m=best, sweep=s, rows=rows)
    return table, runs


def table2_markdown(table: dict) -> str:
    """Render Table II: our figures, with the seed's beside them, labelled."""
    lines = [f'Table II, profile `{table["profile"]}`, engine `{table["engine"]}`, settling '
             f'window {table["settling_s"]:g} s left out; best constant dither '
             f'{table["best_amplitude_m"]:.3g} m.', '',
             '| controller | RMS error (nm) | % error reduction | RMS contour error (nm) '
             '| seed: RMS error (nm) | seed: % reduction | seed: RMS contour (nm) |',
             '|---|---|---|---|---|---|---|']
    for r in table['rows']:
        s = r['seed'] or {}
        seed = [f'{s[k]:g}' if k in s else '(not in seed)' for k in
                ('rms_error_nm', 'error_reduction_pct', 'rms_contour_error_nm')]
        lines.append(f'| {r["controller"]} | {r["rms_error_nm"]:.3f} | '
                     f'{r["error_reduction_pct"]:.2f} | {r["rms_contour_error_nm"]:.3f} | '
                     + ' | '.join(seed) + ' |')
    return '\n'.join(lines) + '\n'
