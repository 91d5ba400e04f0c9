"""The main job: every experiment for the seed's three controllers plus ``feedback``, on each
profile, Table II, the figures, and a Markdown report that embeds them."""
from __future__ import annotations

from pathlib import Path
import platform
import time

from . import plotting as pl
from .experiments import SEED_TABLE2, run_experiment, table2, table2_markdown

CONTROLLERS = ('pfc', 'dither', 'adaptive', 'feedback')


def main_job(out: Path, profiles, runner, engine: str, say) -> int:
    """Run everything into ``out``; return the exit status."""
    from .cli import bag_recorder, write_json
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    lines = ['# Piezo stage suite: the seed\'s experiments, reproduced', '',
             f'Engine `{engine}`; Python {platform.python_version()}. Every figure below is '
             'computed by this run; the seed paper\'s figures appear only in columns labelled '
             '"seed". Metrics leave out the first 0.5 s (settling window).', '',
             f'Every run is recorded as a rosbag2 MCAP bag under `{out / "bags"}`; '
             '`piezo-lab analyze BAG ... --out DIR` recomputes any of these figures from '
             'them (ros2 bag info, Foxglove and rosbags open them too).', '']
    summary = {}
    for profile in profiles:
        pdir = out / profile
        pdir.mkdir(exist_ok=True)
        record = bag_recorder(out / 'bags' / profile)
        say(f'== profile {profile}: Table II (sr-sweep, tracking, contour)')
        table, runs = table2(profile, runner, engine, progress=say, on_run=record)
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
        for name in ('multi', 'hysteresis'):
            exp_runs = {}
            for ctrl in CONTROLLERS:
                say(f'== profile {profile}: {name} / {ctrl}')
                m, r = run_experiment(name, profile, ctrl, runner, engine,
                                      best if ctrl == 'dither' else None, on_run=record)
                results[f'{name}/{ctrl}'] = m
                exp_runs[ctrl] = r[ctrl]
            if name == 'multi':
                figs.append(pl.input_output(exp_runs, pdir / 'input_output.png'))
                figs.append(pl.tracking_error(exp_runs, pdir / 'multi_error.png', 0.5))
            else:
                figs.append(pl.hysteresis_loops(exp_runs, pdir / 'hysteresis.png'))
        write_json(pdir / 'results.json', results)
        say(f'== profile {profile}: {len(record.written)} runs recorded under '
            f'{out / "bags" / profile}')
        summary[profile] = results
        lines += _profile_section(profile, table, results, figs, out)
    write_json(out / 'summary.json', summary)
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
        if key == 'table2':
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
    return lines
