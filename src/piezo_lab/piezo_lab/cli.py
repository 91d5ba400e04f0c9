"""``piezo-lab``: run the seed's experiments, Table II and open-loop simulations.

Units: positions in metres (reports in nm), voltages in volts, times in seconds.
Bad arguments print one line ``piezo-lab: error: ...`` and exit with status 2.
"""
from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path
import sys
import time

import numpy as np

from .cluster_args import add_cluster_arguments, point_map_of
from .outputs import bag_recorder, CliError, write_json

CONTROLLER_HELP = ('pfc = inverse-Dahl feedforward only; dither = feedforward with the best '
                   'constant dither (the minimum of the profile\'s sr-sweep, or '
                   '--dither-amplitude); adaptive = the seed\'s PID-adapted dither (eqs 8-10); '
                   'feedback = feedforward plus position PID (with --dither-amplitude if '
                   'given)')


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line instead of usage + traceback
        self.exit(2, f'piezo-lab: error: {message} (see --help)\n')


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f'cannot create output directory {out}: {exc.strerror}') from exc
    return out


ENGINES = {'ros': dict(mode='lockstep', stage='sim'),
           'realtime': dict(mode='realtime', stage='sim'),
           'bridge': dict(mode='realtime', stage='emulator')}
"""The node-graph engines: ros (lockstep, bit-equal to batch), realtime (the simulated
stage at 1 period per Ts of wall time), bridge (gcs_emulator + gcs_bridge in real time)."""
ENGINE_HELP = ('batch: in-process simulation; ros: the node graph in lockstep (separate '
               'processes, ROS_DOMAIN_ID $PIEZO_ROS_DOMAIN_ID or 200); realtime: the graph in '
               'real time; bridge: the graph in real time through gcs_bridge and gcs_emulator '
               '(a GCS controller around the same plant)')


def _runner(engine: str):
    if engine == 'batch':
        from piezo_controllers.closed_loop import run_closed_loop
        return run_closed_loop
    if engine in ENGINES:
        from functools import partial

        from .ros_engine import run_closed_loop_ros
        return partial(run_closed_loop_ros, **ENGINES[engine])
    raise CliError(f'engine {engine!r} is not available')


def experiment_figures(name: str, metrics: dict, runs: dict, out: Path) -> list[str]:
    """Write the PNG figures of one experiment; return their file names."""
    from . import plotting as pl
    s = metrics['settling_s']
    figs = []
    if name == 'sr-sweep':
        figs.append(pl.sr_curve({metrics['profile']: metrics}, out / 'sr_curve.png'))
    else:
        figs.append(pl.tracking_error(runs, out / 'tracking_error.png', s))
    if name == 'contour':
        figs.append(pl.contour(runs, out / 'contour.png', s))
    if name == 'multi':
        figs.append(pl.input_output(runs, out / 'input_output.png'))
    if name == 'hysteresis':
        figs.append(pl.hysteresis_loops(runs, out / 'hysteresis.png'))
    if metrics['controller'] == 'adaptive':
        figs.append(pl.dither_level(runs, out / 'dither_level.png'))
    return [f.name for f in figs]


def cmd_experiment(args) -> int:
    from .experiments import run_experiment
    if args.experiment == 'excitation':
        from .identification import cmd_excitation
        return cmd_excitation(args, _out_dir(args.out), _runner(args.engine), _say)
    if args.engine != 'batch' and (args.scheduler or (args.workers or 1) > 1):
        raise CliError('--workers/--scheduler run batch points; only with --engine batch')
    if args.workers is None and not args.scheduler:
        args.workers = 1
    out = _out_dir(args.out)
    t0 = time.perf_counter()
    model = None
    if args.model:
        from .identification import load_model
        model = load_model(Path(args.model))
    record = None if args.no_bag else bag_recorder(out / 'bags')
    with point_map_of(args) as pmap:
        metrics, runs = run_experiment(args.experiment, args.profile, args.controller,
                                       _runner(args.engine), args.engine,
                                       args.dither_amplitude, args.settling, args.cycles,
                                       progress=_say, on_run=record, duration=args.duration,
                                       model=model, pmap=pmap)
    if args.model:
        metrics['model'] = args.model
    metrics['wall_time_s'] = time.perf_counter() - t0
    if record is not None:
        metrics['bags'] = [str(p) for p in record.written]
    metrics['figures'] = experiment_figures(args.experiment, metrics, runs, out)
    write_json(out / 'metrics.json', metrics)
    print(f'{args.experiment} / {args.profile} / {args.controller}: RMS error '
          f'{metrics["rms_error_nm"]:.3f} nm'
          + (f', RMS contour error {metrics["rms_contour_error_nm"]:.3f} nm'
             if 'rms_contour_error_nm' in metrics else '')
          + (f', best dither {metrics["best_amplitude_m"]:.3g} m'
             if 'best_amplitude_m' in metrics else '')
          + f' -> {out / "metrics.json"}')
    return 0


def cmd_analyze(args) -> int:
    from .analysis import analyze
    out = _out_dir(args.out)
    bags = [Path(b) for b in args.bags]
    data, errors = analyze(bags, out, say=_say)
    for line in errors:
        print(f'piezo-lab: error: {line}', file=sys.stderr)
    if not data.get('runs') and 'experiment' not in data:
        return 2
    write_json(out / 'metrics.json', data)
    print(f'{len(bags) - len(errors)} bag(s) analysed -> {out / "metrics.json"}, '
          f'{out / "report.md"}')
    return 2 if errors else 0


def cmd_table2(args) -> int:
    from .experiments import table2, table2_markdown
    out = _out_dir(args.out)
    table, _ = table2(args.profile, _runner(args.engine), args.engine, args.settling,
                      progress=_say)
    write_json(out / 'table2.json', table)
    md = table2_markdown(table)
    (out / 'table2.md').write_text(md)
    print(md)
    return 0


def read_voltage_csv(path: Path) -> np.ndarray:
    """Read ``t,u_x,u_y`` rows [s, V, V]; strictly increasing finite times."""
    try:
        with open(path, newline='') as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise CliError(f'cannot read {path}: {exc.strerror}') from exc
    if not rows or [c.strip() for c in rows[0]][:3] != ['t', 'u_x', 'u_y']:
        raise CliError(f'{path}: the first line must be the header t,u_x,u_y')
    data = []
    for i, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            vals = [float(v) for v in row[:3]]
        except ValueError as exc:
            raise CliError(f'{path}:{i}: not a number ({exc})') from exc
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise CliError(f'{path}:{i}: need three finite values t,u_x,u_y')
        data.append(vals)
    arr = np.array(data, dtype=np.float64).reshape(-1, 3)
    if len(arr) == 0:
        raise CliError(f'{path}: no data rows')
    if np.any(np.diff(arr[:, 0]) <= 0):
        raise CliError(f'{path}: times must be strictly increasing')
    return arr


def simulate_open_loop(profile: str, data: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Hold each voltage row until the next time; return true and measured positions at the
    input's times (x(t_i) before u_i is applied), and the stage's counters."""
    from piezo_stage_sim.model import stage_profile
    from piezo_stage_sim.stage import DahlStage
    stage = DahlStage(stage_profile(profile))
    t = data[:, 0]
    true = np.zeros((len(t), 2))
    meas = np.zeros((len(t), 2))
    for i in range(len(t)):
        true[i] = stage.state[:, 0]
        meas[i] = stage.measure()
        if i + 1 < len(t):
            stage.advance(data[i, 1:3], t[i + 1] - t[i], t[i])
    c = stage.counters
    return true, meas, dict(dac_clips=c.dac_clips, adc_clips=c.adc_clips)


def cmd_simulate(args) -> int:
    out = _out_dir(args.out)
    data = read_voltage_csv(Path(args.voltage))
    if data[0, 0] < 0:
        raise CliError('times must be >= 0 s')
    true, meas, counters = simulate_open_loop(args.profile, data)
    with open(out / 'response.csv', 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['t', 'x', 'y', 'x_m', 'y_m'])
        for row in np.column_stack([data[:, 0], true, meas]):
            w.writerow([repr(float(v)) for v in row])
    print(f'{len(data)} samples -> {out / "response.csv"} (clipped voltages: '
          f'{counters["dac_clips"]})')
    return 0


def cmd_bench(args) -> int:
    from .bench import markdown, run_bench
    out = _out_dir(args.out)
    result = run_bench(args.quick)
    write_json(out / 'bench.json', result)
    md = markdown(result)
    (out / 'bench.md').write_text(md)
    print(md)
    return 0


def cmd_sweep(args) -> int:
    from .sweep import load_spec
    from .sweep.study import run_study
    spec = load_spec(Path(args.spec))
    out = _out_dir(args.out)
    with point_map_of(args) as pmap:
        _say(f'sweep {spec.name}: {len(spec.points)} points, run {pmap.describe()}')
        summary, result = run_study(spec, out, pmap)
    for line in summary['failures'][:5]:
        print(f'piezo-lab: error: {line}', file=sys.stderr)
    print(f'{summary["points"]} points ({summary["computed"]} computed, {summary["reused"]} '
          f'from the store, {summary["failed"]} failed) in {summary["wall_time_s"]:.1f} s -> '
          f'{out / "results.csv"}')
    return 1 if summary['failed'] else 0


def cmd_main(args) -> int:
    from .report import FULL, main_job, QUICK
    return main_job(Path(args.out), args.profiles, _runner(args.engine), args.engine, _say,
                    args.workers, QUICK if args.quick else FULL)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    from piezo_controllers.closed_loop import CONTROLLERS
    from piezo_stage_sim.model import PROFILES

    from .experiments import EXPERIMENTS

    p = _Parser(prog='piezo-lab', description=__doc__,
                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True, parser_class=_Parser)

    def common(sp):
        sp.add_argument('--profile', choices=PROFILES, default='paper',
                        help='paper: ideal plant equal to the model; lab: mismatched plant, '
                             'DAC, sensor noise, coupling, 0.02 N step disturbance at 2 s')
        sp.add_argument('--engine', choices=('batch', *ENGINES), default='batch',
                        help=ENGINE_HELP)
        sp.add_argument('--settling', type=float, default=0.5,
                        help='seconds left out of every metric at the start [s]')
        sp.add_argument('--out', required=True, help='output directory')

    e = sub.add_parser('experiment', help='run one of the seed\'s experiments',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Run one experiment; writes OUT/metrics.json and PNGs.')
    e.add_argument('experiment', choices=EXPERIMENTS + ('excitation',),
                   help='tracking: 110 um 1 Hz sine on x; multi: 90/110/130 um at '
                        '0.25/0.5/1 Hz; contour: 110 um circle at 1 Hz; sr-sweep: tracking '
                        'over 20 dither amplitudes 1e-12..1e-7 m; hysteresis: loops over '
                        'the last of --cycles cycles; excitation: the open-loop signal for '
                        'identify (x then y, --duration s, default 20; no controller)')
    e.add_argument('--model', default=None,
                   help="the controllers' model from a ROS parameter file for "
                        'inverse_dahl_feedforward (model.x.*, model.y.*), e.g. '
                        "identify's identified.yaml (default: Table I)")
    e.add_argument('--controller', choices=CONTROLLERS, default='pfc', help=CONTROLLER_HELP)
    e.add_argument('--dither-amplitude', type=float, default=None,
                   help='constant dither amplitude A_eff [m] (dither, feedback)')
    e.add_argument('--cycles', type=int, default=30,
                   help='hysteresis: 1 Hz cycles simulated (the Dahl state needs tens of '
                        'cycles from V = 0 to settle)')
    e.add_argument('--duration', type=float, default=None,
                   help='simulated length [s] (default: tracking and contour 4 s, multi 12 s, '
                        'hysteresis --cycles s; not for sr-sweep)')
    e.add_argument('--no-bag', action='store_true',
                   help='do not record the runs as bags under OUT/bags')
    add_cluster_arguments(
        e, workers_help='sr-sweep points (also the sweep of dither without '
                        '--dither-amplitude) on a local Dask cluster of this many worker '
                        'processes (default 1: in this process; batch engine only)',
        scheduler_help='run those points on the Dask cluster at this address instead')
    common(e)
    e.set_defaults(func=cmd_experiment)

    w = sub.add_parser('sweep', help='a grid or Monte Carlo of batch experiments on Dask',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Runs every point of SPEC.yaml (fixed inputs, a grid, '
                                   'seeded distributions; see docs/command-line.md) that '
                                   'OUT/points/ does not hold yet, storing each as it '
                                   'finishes; writes OUT/results.csv (one row per point: '
                                   'inputs and metrics), OUT/distribution.png, '
                                   'OUT/error_vs_inputs.png and OUT/sweep.json. Rerun to '
                                   'resume a killed sweep or to add points.')
    w.add_argument('spec', help='the sweep spec (YAML)')
    w.add_argument('--out', required=True, help='output directory (and the store)')
    add_cluster_arguments(
        w, workers_help='worker processes of the local Dask cluster (default: one per CPU; '
                        '1 runs every point in this process)',
        scheduler_help='address of a running Dask scheduler (e.g. tcp://host:8786) to run '
                       'the points on instead of a local cluster')
    w.set_defaults(func=cmd_sweep)

    a = sub.add_parser('analyze', help='metrics, figures and Table II from recorded bags',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Reads rosbag2 MCAP bags (a directory with metadata.yaml, '
                                   'or a bare .mcap) with rosbags; writes OUT/metrics.json '
                                   '(the keys of `experiment`; for several experiments a list '
                                   'under "runs", and "table2" when the bags hold it), '
                                   'figures and OUT/report.md.')
    a.add_argument('bags', nargs='+', help='bag directories or .mcap files')
    a.add_argument('--out', required=True, help='output directory')
    a.set_defaults(func=cmd_analyze)

    t = sub.add_parser('table2', help='Table II from our own runs, beside the seed\'s',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Writes OUT/table2.md and OUT/table2.json.')
    common(t)
    t.set_defaults(func=cmd_table2)

    s = sub.add_parser('simulate', help='open-loop response to recorded voltages',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='IN.csv columns t,u_x,u_y [s, V, V], each voltage held '
                                   'until the next t. Writes OUT/response.csv with t,x,y '
                                   '[s, m, m] (true positions at the input times) and '
                                   'x_m,y_m (the profile\'s sensor).')
    s.add_argument('--profile', choices=PROFILES, default='paper', help='plant profile')
    s.add_argument('--voltage', required=True, help='input CSV t,u_x,u_y')
    s.add_argument('--out', required=True, help='output directory')
    s.set_defaults(func=cmd_simulate)

    b = sub.add_parser('bench', help='speed of the core against same-run baselines',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Writes OUT/bench.json and OUT/bench.md and prints the '
                                   'table. --quick is a smoke run (asserts nothing).')
    b.add_argument('--quick', action='store_true', help='short smoke version')
    b.add_argument('--out', required=True, help='output directory')
    b.set_defaults(func=cmd_bench)

    m = sub.add_parser('main', help='the main job: every experiment, Table II, report',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    m.add_argument('--out', default='results', help='output directory')
    m.add_argument('--profiles', nargs='+', choices=PROFILES, default=list(PROFILES))
    m.add_argument('--engine', choices=('batch', 'ros'), default='ros',
                   help='ros: every run through the real node graph (lockstep, recorded by '
                        'bag_recorder); batch: in-process')
    m.add_argument('--quick', action='store_true',
                   help='a short version: 5 sweep points, 2.5 s tracking/contour runs, the '
                        'first 4.5 s of multi, 3 hysteresis cycles')
    m.add_argument('--workers', type=int, default=1,
                   help='runs computed side by side (ros: concurrent graphs, each on its own '
                        'ROS_DOMAIN_ID from $PIEZO_ROS_DOMAIN_ID, default 200)')
    m.set_defaults(func=cmd_main)

    from .identification import add_identify_parser
    add_identify_parser(sub)
    from .graph import add_up_parser
    add_up_parser(sub, PROFILES)
    from .faults import add_faults_parser
    add_faults_parser(sub)
    c = sub.add_parser('shm-clean', help="remove Fast DDS shared-memory files no live "
                       "process holds (what SIGKILLed nodes leave in /dev/shm)")
    c.set_defaults(func=cmd_shm_clean)
    return p


def cmd_shm_clean(args) -> int:
    """``piezo-lab shm-clean``: ``piezo_msgs_py.shm.clean_left_behind`` and its counts."""
    from piezo_msgs_py.shm import clean_left_behind
    out = clean_left_behind()
    print(f"shm-clean: {out['segments_removed']} segments and {out['ports_removed']} ports "
          f"removed, {out['in_use']} in use (kept)")
    return 0


def main(argv=None) -> int:
    """Entry point of ``piezo-lab``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from .ros_engine import GraphFailed
    try:
        return args.func(args)
    except (CliError, ValueError, OSError) as exc:
        print(f'piezo-lab: error: {exc}', file=sys.stderr)
        return 2
    except GraphFailed as exc:  # a node graph run that failed (after the main job's retry)
        print(f'piezo-lab: error: graph run failed: {str(exc).splitlines()[0]}',
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('piezo-lab: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
