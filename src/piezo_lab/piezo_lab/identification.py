"""``piezo-lab experiment excitation``, ``piezo-lab identify`` and ``--model``: the lab side of
:mod:`piezo_stage_sim.identify` (which holds the fit) and
:mod:`piezo_controllers.excitation` (which holds the signal).

The excitation runs the profile's plant open loop without its scheduled step disturbance (an
identification is made on an undisturbed stage; the step belongs to the tracking experiments).
``identify`` reads ``applied_command`` and ``state`` of each bag, fits, and writes
``identified.yaml`` (a ``--params-file`` for ``inverse_dahl_feedforward``: ``model.x.*``,
``model.y.*``), ``fit.json`` and figures. :func:`load_model` reads such a file back through the
node's own parameter checks.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
import time
from typing import Callable

import numpy as np

from piezo_controllers.closed_loop import open_loop_controller
from piezo_controllers.excitation import Excitation
from piezo_msgs_py import topics as tp
from piezo_msgs_py.bag_reader import bag_info, BagError, read_joint_states
from piezo_stage_sim.identify import fit_summary, IdentificationError, identify, Record
from piezo_stage_sim.model import AxisParams, stage_profile

from .cluster_args import add_cluster_arguments, point_map_of
from .outputs import CliError, write_json
from .recording import align_periods, RUN_KEY

FF_NODE = 'inverse_dahl_feedforward'
DEFAULT_DURATION_S = 20.0


def excitation_plant(profile: str):
    """The profile's plant for an identification run: no scheduled step disturbance."""
    return replace(stage_profile(profile), disturbance=None)


def run_excitation(profile: str, runner, engine: str = 'batch',
                   duration: float = DEFAULT_DURATION_S, on_run=None,
                   say: Callable[[str], None] | None = None) -> tuple[dict, object]:
    """Drive the stage open loop with the excitation (``duration`` [s], both axes); return
    (metrics, run)."""
    if not duration >= 2.0:
        raise ValueError(f'excitation duration must be >= 2 s, got {duration!r}')
    exc = Excitation(frequency=2.0 / duration)
    plant = excitation_plant(profile)
    cfg = open_loop_controller()
    if say:
        say(f'excitation / {profile}: {duration:g} s open loop, x then y, peak '
            f'{exc.peak_voltage():g} V')
    run = runner(plant, exc, cfg, duration)
    meta = dict(experiment='excitation', profile=profile, engine=engine, controller='open-loop',
                dither_amplitude_m=0.0, command_period_s=plant.command_period,
                duration_s=duration, settling_s=0.0)
    if on_run is not None:
        on_run(meta, run)
    metrics = dict(meta, peak_voltage_v=float(np.abs(run.u).max()),
                   peak_position_um=[float(v) for v in 1e6 * np.abs(run.y).max(axis=0)],
                   clips=run.counters, disturbance='none (identification on an undisturbed '
                   'stage)', signal='per axis (x, then y): sine cycles at 0.5-4 Hz with six '
                   'amplitudes, a 5-250 Hz chirp, a rest at 0 V')
    return metrics, run


def record_from_bag(path: Path) -> Record:
    """The identification record of one bag: ``applied_command`` and ``state`` per period.

    Raises CliError (one line) for a bag without those topics, unreadable, or with a gap."""
    try:
        info = bag_info(path)
        import json
        meta = json.loads(info['custom_data'].get(RUN_KEY, '{}') or '{}')
        state = read_joint_states(path, tp.STATE.name)
        cmd = read_joint_states(path, tp.APPLIED_COMMAND.name)
        ts, common, pick = align_periods(path, [state, cmd], meta.get('command_period_s'))
    except (BagError, OSError, ValueError, KeyError) as exc:
        raise CliError(f'{path}: {exc}') from exc
    if np.any(np.diff(common) != 1):
        missing = int(common[-1] - common[0] + 1 - common.size)
        raise CliError(f'{path}: {missing} command periods missing between the first and '
                       'the last: the fit needs every period from rest')
    if common[0] != 0:
        raise CliError(f'{path}: starts at period {int(common[0])}, not 0: the fit simulates '
                       'from rest')
    return Record(u=pick(1, 'effort'), y=pick(0, 'position'), period=float(ts),
                  name=str(path))


def identified_values(fit) -> dict:
    """``model.x.*``, ``model.y.*`` parameter values of the identified model."""
    from piezo_controllers.parameters import FEEDFORWARD_SPECS
    names = [s.name for s in FEEDFORWARD_SPECS if s.name.startswith('model.')]
    return {n: float(getattr(fit.axes[n.split('.')[1]], n.split('.')[2])) for n in names}


def identified_yaml(fit, bags) -> str:
    """``identified.yaml``: a ROS parameter file for ``inverse_dahl_feedforward``."""
    from piezo_msgs_py.params import params_yaml
    head = ('# Identified by piezo-lab identify from ' + ', '.join(str(b) for b in bags)
            + '.\n# Only M/T, D/T, K/T, b1 u_p/T, a1 and a2 are identified; T, u_p and b0 '
            'keep Table I\n# (no measurement separates the overall scale). Sensor coupling '
            f'e_xy = {fit.coupling["e_xy"]:.6g}, e_yx = {fit.coupling["e_yx"]:.6g}\n'
            '# (plant side, not a feedforward parameter). See fit.json.\n')
    return head + params_yaml({FF_NODE: identified_values(fit)})


def load_model(path: Path) -> tuple[AxisParams, AxisParams]:
    """The (x, y) model of a ``--params-file`` for ``inverse_dahl_feedforward``, checked as the
    node checks it (ranges, then its builder). Raises CliError (one line) when it is not."""
    import yaml

    from piezo_controllers.parameters import build_feedforward_config, FEEDFORWARD_SPECS
    from piezo_msgs_py.params import defaults, resolve
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CliError(f'{path}: cannot read: {exc}') from exc
    section = None
    for key in (FF_NODE, '/' + FF_NODE, '/**'):
        if isinstance(doc, dict) and isinstance(doc.get(key), dict):
            section = doc[key].get('ros__parameters')
            break
    if not isinstance(section, dict):
        raise CliError(f'{path}: no {FF_NODE}: ros__parameters section')
    flat: dict = {}

    def walk(prefix, d):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(f'{prefix}{k}.', v)
            else:
                flat[prefix + str(k)] = v
    walk('', section)
    specs = {s.name: s for s in resolve(FEEDFORWARD_SPECS)}
    values = defaults(FEEDFORWARD_SPECS)
    for name, value in flat.items():
        if name not in specs:
            raise CliError(f'{path}: {FF_NODE} has no parameter {name}')
        why = specs[name].check(value)
        if why:
            raise CliError(f'{path}: {why}')
        values[name] = specs[name].coerce(value)
    try:
        cfg = build_feedforward_config(values)
    except ValueError as exc:
        raise CliError(f'{path}: refused by {FF_NODE}: {exc}') from exc
    return cfg.controller.model_x, cfg.controller.model_y


def identify_bags(bags, out: Path, say, truth=None, **kwargs) -> tuple[dict, object]:
    """Fit the bags, write ``identified.yaml`` (only when the fit holds), ``fit.json`` and the
    figures into ``out``; return (fit.json content, Fit). An ill-conditioned fit raises
    CliError after fit.json is written."""
    records = [record_from_bag(Path(b)) for b in bags]
    t0 = time.perf_counter()
    try:
        fit = identify(records, say=say, **kwargs)
    except IdentificationError as exc:
        raise CliError(str(exc)) from exc
    summary = fit_summary(fit, truth)
    summary['bags'] = [str(b) for b in bags]
    summary['periods'] = [len(r.u) for r in records]
    summary['wall_time_s'] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    summary['figures'] = _figures(records, fit, out)
    yaml_path = out / 'identified.yaml'
    if fit.status == 'ok':
        yaml_path.write_text(identified_yaml(fit, bags))
        summary['identified_yaml'] = str(yaml_path)
    elif yaml_path.exists():
        yaml_path.unlink()  # never leave an older good-looking model beside a failed fit
    write_json(out / 'fit.json', summary)
    if fit.status != 'ok':
        raise CliError(f'ill-conditioned fit, no identified.yaml written: '
                       f'{"; ".join(fit.problems)} (see {out / "fit.json"})')
    return summary, fit


def _figures(records, fit, out: Path) -> list[str]:
    from piezo_stage_sim.identify import simulate_axis

    from . import plotting as pl
    rec = records[0]
    pos = np.column_stack([simulate_axis(rec.u[:, i], fit.axes['xy'[i]], rec.period)
                           for i in range(2)])
    c = np.array([[1.0, fit.coupling['e_xy']], [fit.coupling['e_yx'], 1.0]])
    fitted = pos @ c.T
    t = np.arange(len(rec.u)) * rec.period
    figs = [pl.identification_response(t, rec.u, rec.y, fitted, out / 'fit_response.png'),
            pl.identification_loops(t, rec.u, rec.y, fitted, out / 'fit_hysteresis.png')]
    return [f.name for f in figs]


def identification_rows(profile: str, runner, engine: str, out: Path, say, record=None,
                        duration: float = DEFAULT_DURATION_S, run_duration=None,
                        **fit_kwargs) -> dict:
    """The main job's identification on ``profile``: excitation, identify, then tracking and
    contour with the identified model for pfc and feedback, beside the nominal model."""
    from .experiments import run_experiment
    metrics, run = run_excitation(profile, runner, engine, duration, record, say)
    bag = record.written[-1] if record is not None else None
    idir = out / 'identification'
    if bag is None:
        raise CliError('the identification needs the excitation recorded as a bag')
    summary, fit = identify_bags([bag], idir, say,
                                 truth={'x': excitation_plant(profile).x,
                                        'y': excitation_plant(profile).y}, **fit_kwargs)
    rows = []
    for name in ('tracking', 'contour'):
        for ctrl in ('pfc', 'feedback'):
            for label, model in (('nominal', None), ('identified', (fit.axes['x'],
                                                                    fit.axes['y']))):
                # the nominal runs are Table II's (not recorded twice)
                m, _ = run_experiment(name, profile, ctrl, runner, engine, progress=say,
                                      on_run=record if model else None,
                                      duration=run_duration, model=model)
                rows.append(dict(experiment=name, controller=ctrl, model=label,
                                 rms_error_nm=m['rms_error_nm'],
                                 rms_error_before_disturbance_nm=m.get(
                                     'rms_error_before_disturbance_nm'),
                                 rms_contour_error_nm=m.get('rms_contour_error_nm')))
    return dict(excitation=metrics, fit=summary, rows=rows)


def identification_markdown(ident: dict, rel: str) -> list[str]:
    """The report's identification section; its figures are under ``rel`` (from the report)."""
    if 'error' in ident:
        return ['### Identification', '', f'The identification failed: {ident["error"]}. '
                'No identified model was used.', '']
    fit = ident['fit']
    evals = sum(v for k, v in fit['evaluations'].items() if k != 'least_squares_jacobians')
    lines = ['### Identification (excitation, identify, the identified model)', '',
             f'Excitation {ident["excitation"]["duration_s"]:g} s open loop (peak '
             f'{ident["excitation"]["peak_voltage_v"]:.1f} V), identified in '
             f'{fit["wall_time_s"]:.1f} s ({evals} model evaluations); residual RMS x '
             f'{fit["residual_rms_nm"]["x"]:.2f} nm, '
             f'y {fit["residual_rms_nm"]["y"]:.2f} nm; status {fit["status"]}. T, u_p and b0 '
             'are fixed (not identifiable: the overall scale); the combinations:', '',
             '| axis | combination | identified | 1 sigma | true plant | error (%) |',
             '|---|---|---|---|---|---|']
    for axis in 'xy':
        for c in fit['identifiable']:
            e = fit['axes'][axis][c]
            true, err = e.get('true', float('nan')), e.get('error_pct', float('nan'))
            lines.append(f'| {axis} | {c} | {e["value"]:.6g} | {e["sigma"]:.2g} | '
                         f'{true:.6g} | {err:+.4f} |')
    cp = fit['coupling']
    lines += ['', f'Sensor coupling: e_xy {cp["e_xy"]["value"]:.6f}, e_yx '
              f'{cp["e_yx"]["value"]:.6f} (true 0.01).', '',
              '| experiment | controller | model | RMS error (nm) | RMS error before the '
              'disturbance (nm) | RMS contour error (nm) |', '|---|---|---|---|---|---|']
    for r in ident['rows']:
        b = r['rms_error_before_disturbance_nm']
        c = r['rms_contour_error_nm']
        lines.append(f'| {r["experiment"]} | {r["controller"]} | {r["model"]} | '
                     f'{r["rms_error_nm"]:.3f} | {"" if b is None else f"{b:.3f}"} | '
                     f'{"" if c is None else f"{c:.3f}"} |')
    lines.append('')
    for f in fit['figures']:
        lines.append(f'![{Path(f).stem}]({rel}/{f})')
    lines.append('')
    return lines


def cmd_excitation(args, out: Path, runner, say) -> int:
    """``piezo-lab experiment excitation``: the run, its bag and ``metrics.json``."""
    from .outputs import bag_recorder
    if args.controller != 'pfc' or args.model or args.dither_amplitude is not None:
        raise CliError('excitation runs open loop: --controller, --model and '
                       '--dither-amplitude do not apply')
    t0 = time.perf_counter()
    record = None if args.no_bag else bag_recorder(out / 'bags')
    metrics, run = run_excitation(args.profile, runner, args.engine,
                                  args.duration or DEFAULT_DURATION_S, record, say)
    metrics['wall_time_s'] = time.perf_counter() - t0
    if record is not None:
        metrics['bags'] = [str(p) for p in record.written]
    write_json(out / 'metrics.json', metrics)
    print(f'excitation / {args.profile}: {metrics["duration_s"]:g} s, peak '
          f'{metrics["peak_voltage_v"]:.1f} V -> '
          + (f'{metrics["bags"][0]}' if record is not None else str(out / 'metrics.json')))
    return 0


def cmd_identify(args) -> int:
    """``piezo-lab identify BAG ... --out DIR``."""
    import sys
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f'cannot create output directory {out}: {exc.strerror}') from exc
    # the global search's populations go through the sweeps' map (issue 16): a local Dask
    # cluster of --workers processes, or a running one; serial stays in this process
    if args.workers is None and not args.scheduler:
        args.workers = 1
    parallel = bool(args.scheduler) or args.workers > 1
    with point_map_of(args) as pmap:
        summary, fit = identify_bags(args.bags, out, lambda m: print(m, file=sys.stderr),
                                     search_factor=args.search_factor, popsize=args.popsize,
                                     maxiter=args.maxiter, seed=args.seed,
                                     workers=pmap if parallel else 1)
    r = summary['residual_rms_nm']
    print(f'identified {len(args.bags)} bag(s) in {summary["wall_time_s"]:.1f} s: residual '
          f'RMS x {r["x"]:.3g} nm, y {r["y"]:.3g} nm -> {out / "identified.yaml"}, '
          f'{out / "fit.json"}')
    return 0


def add_identify_parser(sub) -> None:
    """Add ``identify`` to ``piezo-lab``'s subparsers."""
    import argparse
    i = sub.add_parser('identify', help="fit the stage's model to recorded bags",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description="Reads each bag's applied_command and state (any engine; "
                                   'recorded from rest) and fits per axis M/T, D/T, K/T, '
                                   'b1 u_p/T, a1, a2 (T, u_p, b0 stay Table I: the overall '
                                   'scale is not identifiable) and the sensor couplings '
                                   'e_xy, e_yx: differential_evolution, then least_squares. '
                                   'Writes OUT/identified.yaml (--params-file for '
                                   'inverse_dahl_feedforward; only when the fit holds), '
                                   'OUT/fit.json and figures. A bad bag or an ill-conditioned '
                                   'fit is one error line, exit 2.')
    i.add_argument('bags', nargs='+', help='bag directories or .mcap files')
    i.add_argument('--out', required=True, help='output directory')
    i.add_argument('--search-factor', type=float, default=2.0,
                   help='global search within [c / f, c f] of each Table I combination c')
    i.add_argument('--popsize', type=int, default=8,
                   help='differential_evolution population per parameter')
    i.add_argument('--maxiter', type=int, default=20,
                   help='differential_evolution generations at most')
    i.add_argument('--seed', type=int, default=1, help='differential_evolution seed')
    add_cluster_arguments(
        i, workers_help='worker processes of a local Dask cluster for the global search '
                        '(default 1: serial, in this process)',
        scheduler_help='address of a running Dask scheduler (e.g. tcp://host:8786) for the '
                       'global search')
    i.set_defaults(func=cmd_identify)
