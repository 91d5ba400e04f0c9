"""``piezo-lab analyze``: recorded bags into the metrics, figures and Table II of the seed.

Bags are grouped into experiments by the run description they carry (experiment, profile,
controller): a tracking bag is one experiment; the 21 bags of an ``sr-sweep`` are one; a
``hysteresis`` bag and its undithered baseline are one. Each group's metrics are computed by
the same functions as a live run (:mod:`piezo_lab.experiments`), so a run's
``metrics.json`` and the analysis of its bags agree.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path
import sys

import numpy as np

from piezo_controllers.metrics import percent_reduction
from piezo_msgs_py.bag_reader import (
    bag_info,
    BagError,
    read_gap_markers,
    read_joint_states,
    read_parameter_events,
)
from piezo_stage_sim.model import stage_profile

from . import plotting as pl
from .experiments import (
    before_disturbance,
    error_definition,
    experiment,
    EXPERIMENTS,
    hysteresis_metrics,
    run_metrics,
    SEED_TABLE2,
    sweep_summary,
    table2_markdown,
    tracking_metrics,
)
from .recording import read_run_bag

IDENTITY = ('experiment', 'profile', 'controller', 'engine', 'settling_s')


def _progress_bar(label: str):
    """A one-line progress bar on stderr for long bags (only on a terminal)."""
    if not sys.stderr.isatty():
        return None

    def show(done: int, total: int) -> None:
        if total and (done % 2000 == 0 or done == total):
            n = int(30 * done / total)
            sys.stderr.write(f'\r{label} [{"#" * n}{"." * (30 - n)}] {done}/{total}')
            if done == total:
                sys.stderr.write('\n')
    return show


def load(bags, say=print) -> tuple[list, list[str]]:
    """Read each bag; return ([(meta, run)], [one error line per unreadable bag])."""
    loaded, errors = [], []
    for bag in bags:
        try:
            run, meta = read_run_bag(Path(bag), _progress_bar(Path(bag).name))
        except (BagError, OSError, ValueError, KeyError) as exc:
            errors.append(f'{bag}: {exc}')
            continue
        if meta.get('experiment') == 'excitation':  # not an experiment: `piezo-lab identify`
            say(f'{bag}: an excitation run (open loop, for `piezo-lab identify`): skipped')
            continue
        if meta.get('experiment') not in EXPERIMENTS:
            errors.append(f'{bag}: no piezo run description (experiment) in its metadata')
            continue
        if meta['truncated']:
            say(f'{bag}: truncated bag; analysing the {meta["periods"]} periods it holds')
        loaded.append((meta, run))
    return loaded, errors


def _events(bag: str) -> list[tuple[float, str]]:
    """What to mark on a run's time axes: its parameter changes (not the start snapshot) and
    the recorder's gap markers, as (run time t [s], label), run time from /state (its stamps
    against its receive times)."""
    try:
        topics = bag_info(bag)['topics']
        changes = ([r for r in read_parameter_events(bag) if r.kind != 'new']
                   if '/parameter_events' in topics else [])
        gaps = read_gap_markers(bag)
        if not changes and not gaps:
            return []
        state = read_joint_states(bag, '/state')
    except BagError:
        return []
    if state['t'].size == 0:
        return []

    def run_time(t: float) -> float:
        # a stamp under 1e8 s is already run time (a node on sim time stamps its parameter
        # events with the plant's /clock); wall-clock times map through the state messages
        return t if t < 1e8 else float(np.interp(t, state['t'], state['stamp']))
    out = [(run_time(r.t), f'{r.node.lstrip("/")}.{r.name}={r.value}') for r in changes]
    out += [(run_time(g['from_s']), f'{g["kind"]}: {g["topic"]} ({g["silence_s"]:.2f} s)')
            for g in gaps]
    return sorted(out)


def group_metrics(items: list) -> dict:
    """Metrics of one experiment from its bags, keyed like ``piezo-lab experiment``."""
    meta0, run0 = items[0]
    name = meta0['experiment']
    settling = meta0.get('settling_s', 0.5)
    out = {k: meta0.get(k) for k in IDENTITY}
    out['error_definition'] = error_definition(name)
    if name == 'sr-sweep':
        base = [r for m, r in items if m.get('sweep_point') == -1]
        pts = sorted(((m['sweep_point'], m['dither_amplitude_m'], r) for m, r in items
                      if m.get('sweep_point', -1) >= 0), key=lambda p: p[0])
        points = [dict(amplitude_m=a, rms_error_nm=tracking_metrics(r, 'x', settling)
                       ['rms_error_nm']) for _, a, r in pts]
        undithered = (tracking_metrics(base[0], 'x', settling)['rms_error_nm'] if base
                      else float('nan'))
        out['controller'] = 'pfc'
        out.update(sweep_summary(points, undithered))
        out['rms_error_nm'] = out['best_rms_error_nm']
        out['max_error_nm'] = float('nan')
        return out
    main = [(m, r) for m, r in items if not m.get('baseline')]
    meta, run = main[0] if main else items[0]
    out['dither_amplitude_m'] = meta.get('dither_amplitude_m', 0.0)
    out.update(run_metrics(name, run, settling))
    out.update(before_disturbance(run, stage_profile(out['profile']), experiment(name).axes,
                                  settling))
    if meta.get('model', 'nominal') != 'nominal':
        out['model'] = meta['model']
    if name == 'hysteresis':
        base = [r for m, r in items if m.get('baseline') or m['controller'] == 'pfc']
        if base:
            ref = hysteresis_metrics(base[0])
            out['undithered_loop_area'] = ref['loop_area']
            out['loop_area_change_pct'] = -percent_reduction(ref['loop_area'],
                                                             out['loop_area'])
            out['loop_area_u_change_pct'] = -percent_reduction(ref['loop_area_u'],
                                                               out['loop_area_u'])
    return out


def _group_key(meta: dict) -> tuple:
    ctrl = 'sweep' if meta['experiment'] == 'sr-sweep' else meta['controller']
    return (meta['experiment'], meta['profile'], meta.get('engine'), ctrl,
            meta.get('dither_amplitude_m') if meta['experiment'] == 'sr-sweep' else None,
            meta.get('model', 'nominal'))


def analyze(bags, out: Path, say=print) -> tuple[dict, list[str]]:
    """Analyse ``bags`` into ``out``; return (metrics, error lines)."""
    loaded, errors = load(bags, say)
    groups: dict[tuple, list] = defaultdict(list)
    for meta, run in loaded:
        key = _group_key(meta)
        if meta.get('baseline'):  # the undithered loop of a hysteresis run joins it
            key = None
        groups[key].append((meta, run))
    baselines = groups.pop(None, [])
    for m, r in baselines:
        for key, items in groups.items():
            if key[0] == 'hysteresis' and key[1] == m['profile']:
                items.append((m, r))
    sweep_groups: dict[tuple, list] = defaultdict(list)
    for key in list(groups):
        if key[0] == 'sr-sweep':
            sweep_groups[key[:3]].extend(groups.pop(key))
    results = [group_metrics(v) for v in groups.values()]
    results += [group_metrics(v) for v in sweep_groups.values()]
    out.mkdir(parents=True, exist_ok=True)
    figures = _figures(groups, sweep_groups, results, out, [str(b) for b in bags])
    table = table2_from(results)
    if len(results) == 1 and not table:
        data = dict(results[0], figures=figures)
    else:
        data = dict(runs=results, figures=figures)
        if table:
            data['table2'] = table
    _report(out, data, results, table, figures, bags)
    return data, errors


def table2_from(results: list[dict]) -> dict | None:
    """Table II from analysed tracking and contour results, when the three seed rows exist."""
    rows = []
    for ctrl in ('pfc', 'dither', 'adaptive', 'feedback'):
        tr = [r for r in results if r['experiment'] == 'tracking' and r['controller'] == ctrl]
        co = [r for r in results if r['experiment'] == 'contour' and r['controller'] == ctrl]
        if tr and co:
            rows.append(dict(controller=ctrl, rms_error_nm=tr[0]['rms_error_nm'],
                             rms_contour_error_nm=co[0]['rms_contour_error_nm'],
                             dither_amplitude_m=tr[0].get('dither_amplitude_m', 0.0),
                             seed=SEED_TABLE2.get(ctrl)))
    if len(rows) < 3 or rows[0]['controller'] != 'pfc':
        return None
    for r in rows:
        r['error_reduction_pct'] = percent_reduction(rows[0]['rms_error_nm'], r['rms_error_nm'])
    best = [r['dither_amplitude_m'] for r in rows if r['controller'] == 'dither']
    tr0 = [r for r in results if r['experiment'] == 'tracking'][0]
    return dict(profile=tr0['profile'], engine=tr0['engine'], settling_s=tr0['settling_s'],
                best_amplitude_m=best[0] if best else 0.0, rows=rows)


def _figures(groups, sweep_groups, results, out: Path, bags) -> list[str]:
    figs = []
    by_exp: dict[str, dict] = defaultdict(dict)
    marks: dict[tuple, list] = defaultdict(list)  # per figure: the events of its runs' bags
    for key, items in groups.items():
        main = [(m, r) for m, r in items if not m.get('baseline')]
        if main:
            by_exp[(key[0], key[1])][key[3]] = main[0][1]
            marks[(key[0], key[1])] += [(t, f'{key[3]}: {label}')
                                        for t, label in _events(main[0][0]['bag'])]
    for (name, profile), runs in by_exp.items():
        tag = f'{name}_{profile}'
        events = sorted(marks[(name, profile)])
        figs.append(pl.tracking_error(runs, out / f'{tag}_tracking_error.png', 0.5,
                                      events=events))
        if name == 'contour':
            figs.append(pl.contour(runs, out / f'{tag}_contour.png', 0.5))
        if name == 'multi':
            figs.append(pl.input_output(runs, out / f'{tag}_input_output.png'))
        if name == 'hysteresis':
            figs.append(pl.hysteresis_loops(runs, out / f'{tag}_hysteresis.png'))
        if 'adaptive' in runs:
            figs.append(pl.dither_level({'adaptive': runs['adaptive']},
                                        out / f'{tag}_dither_level.png', events=events))
    sweeps = {f'{r["profile"]} ({r["engine"]})': r for r in results
              if r['experiment'] == 'sr-sweep'}
    if sweeps:
        figs.append(pl.sr_curve(sweeps, out / 'sr_curve.png'))
    return [f.name for f in figs]


def _report(out: Path, data, results, table, figures, bags) -> None:
    lines = ['# Analysis of recorded runs', '', f'{len(bags)} bag(s): ' +
             ', '.join(f'`{b}`' for b in bags), '',
             '| experiment | profile | controller | engine | RMS error (nm) | max error (nm) '
             '| RMS contour error (nm) |', '|---|---|---|---|---|---|---|']
    for r in results:
        ce = r.get('rms_contour_error_nm')
        lines.append(f'| {r["experiment"]} | {r["profile"]} | {r["controller"]} | '
                     f'{r["engine"]} | {r["rms_error_nm"]:.3f} | {r["max_error_nm"]:.3f} | '
                     f'{"" if ce is None else f"{ce:.3f}"} |')
    if table:
        lines += ['', table2_markdown(table)]
    lines += [''] + [f'![{f}]({f})' for f in figures] + ['']
    (out / 'report.md').write_text('\n'.join(lines))
