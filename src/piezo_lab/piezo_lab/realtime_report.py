"""The main job's real-time section: tracking and contour on ``lab`` with the feedback
controller, in real time, on the simulated stage (``dahl_plant``) and through the GCS bridge
to the emulated controller (``gcs_bridge`` + ``gcs_emulator``), side by side.

Both are the node graph at 1 kHz of wall time (the ``realtime`` and ``bridge`` engines),
recorded like every run; the ratio of their RMS errors is the bridge's cost (issue 14's
target: within 1.5x).
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

from .experiments import run_experiment

STAGES = (('realtime', 'sim'), ('bridge', 'emulator'))
"""(engine name, stage) of the two columns."""
EXPERIMENTS = ('tracking', 'contour')
TARGET_RATIO = 1.5


def realtime_rows(out: Path, duration: float | None, record, say, attempts: int = 2) -> dict:
    """Run the four runs (each graph run tried up to ``attempts`` times); return rows and
    the bridge-to-simulation ratios."""
    from piezo_msgs_py.realtime import StealMeter

    from .graph import default_domain_id
    from .ros_engine import GraphFailed, run_closed_loop_ros
    rows, failures = [], []
    for i, (engine, stage) in enumerate(STAGES):
        runner = partial(run_closed_loop_ros, mode='realtime', stage=stage,
                         domain_id=default_domain_id() + 20 + i)
        for name in EXPERIMENTS:
            for attempt in range(1, attempts + 1):
                steal = StealMeter()  # the VM's host taking the CPU: the machine not there
                try:
                    m, runs = run_experiment(name, 'lab', 'feedback', runner, engine,
                                             progress=say, on_run=record, duration=duration)
                    c = runs['feedback'].counters
                    bad = {k: c.get(k, 0) for k in ('watchdog_trips', 'lost_periods',
                                                    'device_underruns') if c.get(k, 0)}
                    if bad:  # periods the stage did not do as commanded: not the
                        # controller's error, and not a valid run
                        raise GraphFailed(f'stage faults {bad}; not a valid run')
                    break
                except GraphFailed as exc:
                    failures.append(f'{engine} {name} (attempt {attempt}): {exc} (CPU steal '
                                    f'{100 * steal.fraction():.1f} %)')
                    say(f'realtime {engine} {name}: failed ({exc}); '
                        + ('again' if attempt < attempts else 'giving up'))
            else:
                rows.append(dict(experiment=name, engine=engine, error=failures[-1]))
                continue
            c = runs['feedback'].counters
            rows.append(dict(experiment=name, engine=engine, stage=stage,
                             rms_error_nm=m['rms_error_nm'], max_error_nm=m['max_error_nm'],
                             contour_rms_nm=m.get('rms_contour_error_nm'),
                             deadline_misses=c.get('deadline_misses', 0),
                             input_misses=c.get('input_misses', 0),
                             lost_periods=c.get('lost_periods', 0),
                             cpu_steal_pct=100 * steal.fraction()))
    by = {(r['experiment'], r['engine']): r for r in rows}
    ratios = {}
    for name in EXPERIMENTS:
        sim, br = by.get((name, 'realtime')), by.get((name, 'bridge'))
        if sim and br and 'error' not in sim and 'error' not in br:
            ratios[name] = br['rms_error_nm'] / sim['rms_error_nm']
    return dict(rows=rows, ratios=ratios, failures=failures, target_ratio=TARGET_RATIO)


def realtime_markdown(section: dict) -> list[str]:
    """The report's lines of the section."""
    lines = ['', '## Real time: the simulated stage and the GCS bridge', '',
             'Profile `lab`, feedback controller, the node graph at 1 kHz of wall time: on '
             '`dahl_plant` (engine `realtime`) and through `gcs_bridge` to `gcs_emulator`, a '
             'GCS controller running the same plant and servo at its own 5 kHz cycle (engine '
             '`bridge`). Both recorded as bags.', '',
             '| experiment | stage | RMS error (nm) | max error (nm) | contour RMS (nm) | '
             'deadline misses | lost periods | CPU steal |', '|---|---|---|---|---|---|---|---|']
    for r in section['rows']:
        if 'error' in r:
            lines.append(f'| {r["experiment"]} | {r["engine"]} | failed: {r["error"][:80]} '
                         '| | | | | |')
            continue
        contour = '' if r['contour_rms_nm'] is None else f'{r["contour_rms_nm"]:.3f}'
        lines.append(f'| {r["experiment"]} | {r["engine"]} | {r["rms_error_nm"]:.3f} | '
                     f'{r["max_error_nm"]:.3f} | {contour} | {r["deadline_misses"]} | '
                     f'{r["lost_periods"]} | {r.get("cpu_steal_pct", float("nan")):.1f} % |')
    for name, ratio in section['ratios'].items():
        verdict = 'met' if ratio <= section['target_ratio'] else 'NOT met'
        lines.append(f'\n{name}: bridge / simulated stage = {ratio:.3g} (target <= '
                     f'{section["target_ratio"]:g}: {verdict}).')
    if section['failures']:
        lines += ['', 'Runs that failed (and were tried again):']
        lines += [f'- {f}' for f in section['failures']]
    return lines
