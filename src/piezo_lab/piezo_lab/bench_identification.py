"""``piezo-lab bench`` section ``identification``: issue 15's target, a 20 s two-axis bag
identified within 120 s of wall time on this machine, measured.

An excitation bag of the ``lab`` profile is recorded with the batch engine (the excitation
experiment of the main job and ``piezo-lab experiment excitation``:
:func:`piezo_lab.identification.run_excitation`; 20 s, 6 s ``--quick``), then identified
through ``piezo-lab identify``'s code path (:func:`piezo_lab.identification.identify_bags`)
with the command's default settings, read from its own parser (so the global search runs
as a user's ``identify`` without options runs it: serial, in this process), and with the true
``lab`` plant as ``truth`` as the main job gives it, so ``fit.json`` holds each combination's
error against it.

Figures: ``bag_duration_s`` and ``bag_periods`` (the bag as read back), ``excitation_wall_s``
(recording it), ``wall_time_s`` (the identification: reading the bag, the fit, the figures,
``identified.yaml`` and ``fit.json``), ``fit_wall_time_s`` and ``evaluations`` (fit.json's own;
``model_evaluations``: the global searches' and the refinement's, Jacobians apart),
``combination_error_pct`` (per axis and identifiable combination, fit.json's ``error_pct``)
and ``max_combination_error_pct``; ``targets_met`` judges ``wall_time_s`` (only for a bag of
at least 20 s: the target's) and ``max_combination_error_pct`` (<= 2 %).
"""
from __future__ import annotations

import json
from pathlib import Path
import time

PROFILE = 'lab'
TARGET_WALL_S = 120.0
"""Issue 15: identification within this wall time [s] ..."""
TARGET_BAG_S = 20.0
"""... of a two-axis bag this long [s] on the 2-core machine."""
TARGET_ERROR_PCT = 2.0
"""Issue 15: each identifiable combination within this of the true plant [%]."""


def identify_settings() -> dict:
    """``piezo-lab identify``'s fit settings when it is given none (its parser's defaults)."""
    import argparse

    from .identification import add_identify_parser
    parser = argparse.ArgumentParser()
    add_identify_parser(parser.add_subparsers())
    args = parser.parse_args(['identify', 'BAG', '--out', 'OUT'])
    if args.workers is not None or args.scheduler:
        raise RuntimeError('identify has a parallel default now: follow it here')
    # without --workers or --scheduler cmd_identify hands differential_evolution workers=1
    return dict(search_factor=args.search_factor, popsize=args.popsize,
                maxiter=args.maxiter, seed=args.seed, workers=1)


def bench_identification(quick: bool) -> dict:
    """The section's figures (see the module docstring)."""
    import tempfile

    from piezo_controllers.closed_loop import run_closed_loop

    from .identification import excitation_plant, identify_bags, run_excitation
    from .outputs import bag_recorder, CliError
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-identification-'))
    record = bag_recorder(workdir / 'bags')
    t0 = time.perf_counter()
    metrics, _ = run_excitation(PROFILE, run_closed_loop, 'batch', 6.0 if quick else 20.0,
                                record)
    excitation_s = time.perf_counter() - t0
    settings = identify_settings()
    plant = excitation_plant(PROFILE)
    error = ''
    t0 = time.perf_counter()
    try:
        identify_bags(record.written, workdir / 'fit', lambda _m: None,
                      truth={'x': plant.x, 'y': plant.y}, **settings)
    except CliError as exc:  # an ill-conditioned fit: fit.json is written, and says why
        if not (workdir / 'fit' / 'fit.json').exists():
            raise
        error = str(exc)
    wall_s = time.perf_counter() - t0
    fit = json.loads((workdir / 'fit' / 'fit.json').read_text())
    errors = {axis: {c: fit['axes'][axis][c]['error_pct'] for c in fit['identifiable']}
              for axis in 'xy'}
    worst_axis, worst = max(((axis, c) for axis in 'xy' for c in fit['identifiable']),
                            key=lambda ac: abs(errors[ac[0]][ac[1]]))
    max_error = abs(errors[worst_axis][worst])
    bag_s = fit['periods'][0] * metrics['command_period_s']
    met = dict(max_combination_error_pct=max_error <= TARGET_ERROR_PCT)
    if round(bag_s, 6) >= TARGET_BAG_S:
        met['wall_time_s'] = wall_s <= TARGET_WALL_S
    return dict(
        profile=PROFILE, engine='batch', bag_duration_s=bag_s, bag_periods=fit['periods'][0],
        excitation_wall_s=excitation_s, settings=settings, wall_time_s=wall_s,
        fit_wall_time_s=fit['wall_time_s'], evaluations=fit['evaluations'],
        model_evaluations=sum(v for k, v in fit['evaluations'].items()
                              if k != 'least_squares_jacobians'),
        status=fit['status'], problems=fit['problems'], error=error,
        residual_rms_nm=fit['residual_rms_nm'], combination_error_pct=errors,
        max_combination_error_pct=max_error, worst_combination=f'{worst_axis} {worst}',
        target_wall_s=TARGET_WALL_S, target_bag_duration_s=TARGET_BAG_S,
        target_combination_error_pct=TARGET_ERROR_PCT, targets_met=met)


def markdown_rows(s: dict) -> list[str]:
    """The section's lines in the bench table."""
    def ok(key):
        met = s['targets_met']
        return '' if key not in met else (' (met)' if met[key] else ' (NOT met)')
    ev = s['evaluations']
    res = s['residual_rms_nm']
    st = s['settings']
    return ['', f'Identification (an excitation bag of `{s["profile"]}`, {s["engine"]} engine, '
            'identified as `piezo-lab identify` does it with its defaults: search factor '
            f'{st["search_factor"]:g}, population {st["popsize"]}, at most {st["maxiter"]} '
            'generations, serial):', '',
            '| figure | value | target |', '|---|---|---|',
            f'| excitation bag (open loop, x then y): length; time to record it | '
            f'{s["bag_duration_s"]:g} s ({s["bag_periods"]} periods); '
            f'{s["excitation_wall_s"]:.1f} s | |',
            f'| identification wall time (read, fit, figures, files) | '
            f'{s["wall_time_s"]:.1f} s{ok("wall_time_s")} | <= {s["target_wall_s"]:g} s for '
            f'a {s["target_bag_duration_s"]:g} s bag |',
            f'| the fit (fit.json): wall time, model evaluations | {s["fit_wall_time_s"]:.1f} s, '
            f'{s["model_evaluations"]} (global search x {ev.get("de_x")}, y {ev.get("de_y")}; '
            f'least_squares {ev.get("least_squares")}) | |',
            f'| identifiable combinations against the true plant, max error | '
            f'{s["max_combination_error_pct"]:.3f} % ({s["worst_combination"]})'
            f'{ok("max_combination_error_pct")} | <= {s["target_combination_error_pct"]:g} % |',
            f'| status; residual RMS x / y [nm] | {s["status"]}; {res["x"]:.2f} / '
            f'{res["y"]:.2f} | ok |']
