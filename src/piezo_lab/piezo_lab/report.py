"""The main job: every experiment for the seed's three controllers plus ``feedback``, on each
profile, Table II, the figures, and a Markdown report that embeds them."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import platform
import time

import numpy as np

from piezo_controllers.closed_loop import CONTROLLERS

from . import plotting as pl
from .experiments import (
    run_experiment,
    SEED_TABLE2,
    sweep,
    SWEEP_AMPLITUDES,
    table2,
    table2_markdown,
)
from .outputs import bag_recorder, write_json
from .parallel import dry_jobs, PrefetchRunner


@dataclass(frozen=True)
class Plan:
    """How long the main job's runs are: ``full`` (the spec's experiments) or ``quick``."""

    amplitudes: tuple = SWEEP_AMPLITUDES
    duration: float | None = None  # tracking and contour; None: the experiment's own 4 s
    multi_duration: float | None = None  # None: the whole 12 s schedule
    cycles: int = 30  # hysteresis
    excitation_s: float = 20.0  # identification on lab: the excitation's length
    identify_maxiter: int = 20  # and the global search's generations
    robustness_samples: int = 200  # plants of the Monte Carlo robustness study
    robustness_duration: float | None = None  # None: tracking's own 4 s

    def experiment_kwargs(self, name: str) -> dict:
        """Keyword arguments of run_experiment for experiment ``name``."""
        if name == 'multi':
            return dict(duration=self.multi_duration)
        if name == 'hysteresis':
            return dict(hysteresis_cycles=self.cycles)
        return dict(duration=self.duration)


FULL = Plan()
QUICK = Plan(amplitudes=SWEEP_AMPLITUDES[::4], duration=2.5, multi_duration=4.5, cycles=3,
             excitation_s=6.0, identify_maxiter=10, robustness_samples=8,
             robustness_duration=1.5)
IDENTIFY_PROFILES = ('lab',)
"""Profiles whose section identifies the plant and reruns pfc and feedback on that model
(``paper``'s plant is Table I itself)."""

ROBUST_FACTORS = ('M', 'D', 'K', 'T', 'a2', 'b1')
ROBUST_SPREAD = 0.10


def robustness_spec(plan: Plan):
    """The robustness study: ``tracking`` on plants with each of M, D, K, T, a2, b1 drawn
    uniformly within +-10 % of Table I (both axes alike; the controllers keep the Table I
    model), pfc against feedback on the same plants."""
    from .sweep import parse_spec
    fixed = dict(experiment='tracking', profile='paper')
    if plan.robustness_duration is not None:
        fixed['duration'] = plan.robustness_duration
    lo, hi = 1.0 - ROBUST_SPREAD, 1.0 + ROBUST_SPREAD
    return parse_spec(dict(
        name='robustness', fixed=fixed, grid=dict(controller=['pfc', 'feedback']),
        monte_carlo=dict(samples=plan.robustness_samples, seed=16, parameters={
            f'plant_factor.{k}': {'uniform': [lo, hi]} for k in ROBUST_FACTORS})),
        'robustness')


def robustness_study(out: Path, plan: Plan, workers: int, say) -> dict:
    """Run the study into ``out`` (resumable store, results.csv, figures) on ``workers``
    processes (1: this one); return its summary with per-controller statistics."""
    from .sweep import point_map
    from .sweep.study import metric_stats, run_study
    spec = robustness_spec(plan)
    say(f'== robustness: {len(spec.points)} tracking runs ({plan.robustness_samples} plants '
        f'x pfc, feedback), batch engine')
    with point_map(workers=workers) as pmap:
        summary, result = run_study(spec, out, pmap)
    result.raise_failures()
    summary['stats'] = metric_stats(result.records)
    pairs = {}
    for r in result.records:
        pairs.setdefault(r['inputs']['sample'], {})[r['inputs']['controller']] = \
            r['metrics']['rms_error_nm']
    summary['feedback_better_fraction'] = float(np.mean(
        [p['feedback'] < p['pfc'] for p in pairs.values()]))
    return summary


def _robustness_section(robust: dict, out: Path, rdir: Path) -> list[str]:
    spread = f'+-{ROBUST_SPREAD * 100:g} %'
    lines = ['## Robustness: tracking on plants off Table I', '',
             f'{robust["points"] // 2} plants, each of {", ".join(ROBUST_FACTORS)} drawn '
             f'uniformly within {spread} of Table I (both axes alike, seeded per sample), '
             'profile `paper` otherwise; the controllers keep the Table I model. `tracking`, '
             f'batch engine, run {robust["where"]} in {robust["wall_time_s"]:.1f} s. RMS '
             'tracking error (nm) over the plants:', '',
             '| controller | n | mean | min | 5 % | median | 95 % | max |',
             '|---|---|---|---|---|---|---|---|']
    for ctrl, st in robust['stats'].items():
        lines.append(f'| {ctrl} | {st["n"]} | {st["mean"]:.3g} | {st["min"]:.3g} | '
                     f'{st["p5"]:.3g} | {st["median"]:.3g} | {st["p95"]:.3g} | '
                     f'{st["max"]:.3g} |')
    lines += ['', f'feedback is below pfc on {robust["feedback_better_fraction"] * 100:.0f} % '
              f'of the plants. Every point: `{(rdir / "results.csv").relative_to(out)}`.', '']
    for f in robust['figures']:
        lines.append(f'![{Path(f).stem}]({(rdir / f).relative_to(out)})')
    lines.append('')
    return lines


def _experiments(profile, runner, engine, best, plan: Plan, on_run=None, say=None):
    """multi and hysteresis for every controller: {(name, ctrl): (metrics, runs)}."""
    out = {}
    for name in ('multi', 'hysteresis'):
        for ctrl in CONTROLLERS:
            if say:
                say(f'== profile {profile}: {name} / {ctrl}')
            out[(name, ctrl)] = run_experiment(name, profile, ctrl, runner, engine,
                                               best if ctrl == 'dither' else None,
                                               on_run=on_run, **plan.experiment_kwargs(name))
    return out


def prefetch_profile(runner: PrefetchRunner, profile: str, engine: str, plan: Plan,
                     say) -> None:
    """Run every run the main job needs for ``profile``, ``runner.workers`` at a time: first
    the sr-sweep (the best dither amplitude depends on it), then the rest."""
    runner.prefetch(dry_jobs(lambda r: sweep(profile, r, plan.amplitudes)), say)
    best = sweep(profile, runner, plan.amplitudes)['best_amplitude_m']
    runner.prefetch(dry_jobs(lambda r: (
        table2(profile, r, engine, amplitudes=plan.amplitudes, duration=plan.duration),
        _experiments(profile, r, engine, best, plan)), runner.cache), say)


def main_job(out: Path, profiles, runner, engine: str, say, workers: int = 1,
             plan: Plan = FULL) -> int:
    """Run everything into ``out``; return the exit status.

    With ``workers > 1`` the runs of each profile are computed that many at a time first
    (for the node graph: concurrent graphs on their own ROS_DOMAIN_IDs) and then served to
    the same sequential code, so the results do not depend on ``workers``.
    """
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if workers > 1 or engine == 'ros':  # (the cache also runs each distinct run once)
        from .graph import default_domain_id
        base_id = default_domain_id()
        runner = PrefetchRunner(runner, workers,
                                (lambda i: {'domain_id': base_id + i}) if engine == 'ros'
                                else None)
    lines = ['# Piezo stage suite: the seed\'s experiments, reproduced', '',
             f'Engine `{engine}`' + (' (the real node graph: separate processes over DDS, '
                                     'lockstep)' if engine == 'ros' else '')
             + f'; Python {platform.python_version()}. Every figure below is '
             'computed by this run; the seed paper\'s figures appear only in columns labelled '
             '"seed". Metrics leave out the first 0.5 s (settling window).', '',
             f'Every run is recorded as a rosbag2 MCAP bag under `{out / "bags"}`; '
             '`piezo-lab analyze BAG ... --out DIR` recomputes any of these figures from '
             'them (ros2 bag info, Foxglove and rosbags open them too).', '']
    summary = {}
    for profile in profiles:
        pdir = out / profile
        pdir.mkdir(exist_ok=True)
        if isinstance(runner, PrefetchRunner):
            say(f'== profile {profile}: running the graph, {runner.workers} runs at a time')
            prefetch_profile(runner, profile, engine, plan, say)
        record = bag_recorder(out / 'bags' / profile)
        say(f'== profile {profile}: Table II (sr-sweep, tracking, contour)')
        table, runs = table2(profile, runner, engine, progress=say, on_run=record,
                             amplitudes=plan.amplitudes, duration=plan.duration)
        write_json(pdir / 'table2.json', table)
        (pdir / 'table2.md').write_text(table2_markdown(table))
        best = table['best_amplitude_m']
        results = {'table2': table}
        figs = [pl.sr_curve({profile: table['sweep']}, pdir / 'sr_curve.png'),
                pl.tracking_error({c: runs[f'tracking/{c}'] for c in CONTROLLERS},
                                  pdir / 'tracking_error.png', 0.5),
                pl.contour({c: runs[f'contour/{c}'] for c in CONTROLLERS},
                           pdir / 'contour.png', 0.5),
                pl.dither_level({'adaptive': runs['tracking/adaptive']},
                                pdir / 'dither_level.png')]
        done = _experiments(profile, runner, engine, best, plan, record, say)
        for name in ('multi', 'hysteresis'):
            exp_runs = {}
            for ctrl in CONTROLLERS:
                m, r = done[(name, ctrl)]
                results[f'{name}/{ctrl}'] = m
                exp_runs[ctrl] = r[ctrl]
            if name == 'multi':
                figs.append(pl.input_output(exp_runs, pdir / 'input_output.png'))
                figs.append(pl.tracking_error(exp_runs, pdir / 'multi_error.png', 0.5))
            else:
                figs.append(pl.hysteresis_loops(exp_runs, pdir / 'hysteresis.png'))
        if profile in IDENTIFY_PROFILES:
            from .identification import identification_rows
            from .outputs import CliError
            say(f'== profile {profile}: identification (excitation, identify, the identified '
                'model)')
            try:
                results['identification'] = identification_rows(
                    profile, runner, engine, pdir, say, record, plan.excitation_s,
                    plan.duration, maxiter=plan.identify_maxiter)
            except CliError as exc:  # a fit that did not hold is reported, not used
                results['identification'] = dict(error=str(exc))
        write_json(pdir / 'results.json', results)
        say(f'== profile {profile}: {len(record.written)} runs recorded under '
            f'{out / "bags" / profile}')
        summary[profile] = results
        lines += _profile_section(profile, table, results, figs, out)
    if engine != 'batch':  # the node graph is there: real time, simulated and bridged
        from .realtime_report import realtime_markdown, realtime_rows
        say('== real time: lab, feedback, tracking and contour on dahl_plant and through '
            'gcs_bridge')
        section = realtime_rows(out, plan.duration, bag_recorder(out / 'bags' / 'realtime'),
                                say)
        summary['realtime'] = section
        write_json(out / 'realtime.json', section)
        lines += realtime_markdown(section)
    robust = robustness_study(out / 'robustness', plan, workers, say)
    summary['robustness'] = {k: robust[k] for k in ('stats', 'feedback_better_fraction',
                                                     'points')}
    lines += _robustness_section(robust, out, out / 'robustness')
    write_json(out / 'summary.json', summary)
    if isinstance(runner, PrefetchRunner):
        lines += ['', f'Graph runs that failed and were repeated: {len(runner.failures)}'
                  + ''.join(f'\n- {f}' for f in runner.failures)]
    lines += ['', f'Wall time: {time.perf_counter() - t0:.1f} s.', '']
    (out / 'report.md').write_text('\n'.join(lines))
    say(f'report: {out / "report.md"}')
    print(out / 'report.md')
    return 0


def _profile_section(profile, table, results, figs, out: Path) -> list[str]:
    s = table['sweep']
    lines = [f'## Profile `{profile}`', '', table2_markdown(table), '',
             f'sr-sweep: best constant dither {s["best_amplitude_m"]:.3g} m '
             f'({s["best_rms_error_nm"]:.3f} nm RMS) against {s["undithered_rms_error_nm"]:.3f}'
             f' nm undithered ({s["best_reduction_pct"]:.2f} % lower); stochastic-resonance dip '
             f'(interior minimum more than 1 % below undithered): {s["resonance_dip"]}. '
             f'(The seed reports a stochastic-resonance minimum at 1e-10 m; this is what our '
             f'model shows.)', '',
             '| experiment | controller | RMS error (nm) | max error (nm) | extra |',
             '|---|---|---|---|---|']
    for key, m in results.items():
        if key in ('table2', 'identification'):
            continue
        name, ctrl = key.split('/')
        extra = ''
        if name == 'hysteresis':
            extra = (f'loop area x_m vs r {m["loop_area"]:.3g} m^2 '
                     f'({m["loop_area_change_pct"]:+.1f} % vs pfc); x_m vs u '
                     f'{m["loop_area_u"]:.3g} m V ({m["loop_area_u_change_pct"]:+.1f} %)')
        if name == 'multi':
            extra = '; '.join(f'switch {w["t_switch_s"]:g} s: RMS {w["rms_error_nm"]:.2f} nm'
                              for w in m['switches'])
        lines.append(f'| {name} | {ctrl} | {m["rms_error_nm"]:.3f} | {m["max_error_nm"]:.3f} '
                     f'| {extra} |')
    lines.append('')
    seed_ref = ', '.join(f'{v["label"]}: {v["rms_error_nm"]} nm' for v in SEED_TABLE2.values())
    lines.append(f'Seed figures for reference (seed, not ours): {seed_ref}.')
    lines.append('')
    for f in figs:
        lines.append(f'![{f.stem}]({f.relative_to(out)})')
    lines.append('')
    if 'identification' in results:
        from .identification import identification_markdown
        lines += identification_markdown(results['identification'],
                                         f'{profile}/identification')
    return lines
