"""``piezo-lab bench`` sections ``platform`` and ``graph``: the node graph in real time against
the machine's floors, measured in the same run.

``platform``: a bare Python loop to absolute 1 kHz deadlines, no ROS (``lateness_p50_us``,
``lateness_p99_us``, ``lateness_p999_us``, ``late_half_period_fraction``: late by more than
Ts/2), and a bare rclpy node whose 1 kHz timer publishes one JointState per tick
(``rclpy_timer_cpu_us_per_tick``, in a process of its own: :mod:`piezo_lab.timer_floor`).

``graph``: the node graph in realtime at 1 kHz (:func:`piezo_lab.bench_realtime.realtime_run`),
lab profile, feedback controller, tracking, recorder on, 60 s (10 s ``--quick``), as separate
processes (``realtime_separate``), the same with ``live_view`` and a Foxglove protocol client
(``realtime_separate_live``), and with the three controllers composed in one
``composed_graph`` process beside the stage's own (``realtime_composed``):
``deadline_miss_fraction`` (late, skipped or input-missing periods), ``watchdog_trips``,
``period_jitter_p99_us`` (how late each wake of the stage's loop started against its
absolute deadline), ``rms_error_nm`` (from the recorded bag, after ``settling_s``)
beside ``lockstep_rms_error_nm`` (the same experiment and duration in lockstep; lockstep equals
batch bit for bit, so the batch engine computes it), ``cpu_us_per_period`` per process and
``cpu_us_per_period_total``; ``targets_met`` judges each against the floors
(:func:`targets`); then lockstep periods per second, separate and composed. ``memory``: each
process's peak RSS (VmHWM) during the separate realtime run.
"""
from __future__ import annotations

import os

from .bench_realtime import GRAPH_DOMAIN_ID, realtime_run


def timer_floor(duration: float, domain_id: int) -> dict:
    """A bare rclpy node whose 1 kHz timer publishes one JointState per tick
    (``piezo_lab.timer_floor``), in a process of its own."""
    import json
    import subprocess
    import sys

    from .graph import ros_env
    env = ros_env(domain_id)
    res = subprocess.run([sys.executable, '-m', 'piezo_lab.timer_floor', '--duration',
                          str(duration)], env=env, capture_output=True, text=True,
                         timeout=duration + 60)
    if res.returncode != 0:
        raise RuntimeError(f'timer_floor failed: {res.stderr.strip()[-500:]}')
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_platform(quick: bool, domain_id: int) -> dict:
    """The floors of this machine, taken in the same run as the graph: a bare Python loop to
    absolute 1 kHz deadlines (no ROS) and a bare rclpy 1 kHz timer's CPU per tick."""
    from piezo_msgs_py.realtime import lateness_floor
    out = lateness_floor(1e-3, 5.0 if quick else 20.0)
    out['rclpy_timer_cpu_us_per_tick'] = timer_floor(
        5.0 if quick else 10.0, domain_id)['rclpy_timer_cpu_us_per_tick']
    return out


def targets(platform: dict, run: dict) -> dict[str, bool]:
    """The real-time targets of a realtime run against the same run's floors."""
    return dict(
        deadline_miss_fraction=run['deadline_miss_fraction'] <= max(
            2 * platform['late_half_period_fraction'], 0.005),
        watchdog_trips=run['watchdog_trips'] == 0,
        rms_error_nm=run['rms_error_nm'] <= 1.5 * run['lockstep_rms_error_nm'],
        cpu_us_per_period_total=run['cpu_us_per_period_total'] <= 4 * platform[
            'rclpy_timer_cpu_us_per_tick'],
        period_jitter_p99_us=run['period_jitter_p99_us'] <= 1.5 * platform['lateness_p99_us'])


def bench_graph(quick: bool, domain_id: int | None = None) -> tuple[dict, dict]:
    """The ``platform`` and ``graph`` sections (see the module docstring)."""
    from piezo_controllers.closed_loop import run_closed_loop
    from piezo_controllers.metrics import DEFAULT_SETTLING_S
    from piezo_msgs_py.runner import EXECUTOR_ENV
    from piezo_stage_sim.model import stage_profile

    from .experiments import controller_config, experiment, tracking_metrics
    from .graph import recorder_available
    from .ros_engine import run_closed_loop_ros
    if domain_id is None:
        domain_id = int(os.environ.get('PIEZO_BENCH_DOMAIN_ID', GRAPH_DOMAIN_ID))
    duration = 10.0 if quick else 60.0
    platform_floor = bench_platform(quick, domain_id + 1)
    # the same experiment in lockstep: lockstep equals batch bit for bit (tested), so the
    # batch engine gives its error for the realtime run's whole duration
    exp = experiment('tracking')
    lock_run = run_closed_loop(stage_profile('lab'), exp.trajectory, controller_config(
        'feedback'), duration)
    lock_rms = tracking_metrics(lock_run, exp.axes, DEFAULT_SETTLING_S)['rms_error_nm']
    runs = {}
    # the live view's run right after the run without it: the same machine, minutes apart
    for key, composed, live, dom in (('realtime_separate', False, False, domain_id),
                                     ('realtime_separate_live', False, True, domain_id + 3),
                                     ('realtime_composed', True, False, domain_id + 5)):
        run = realtime_run(duration, dom, profile='lab', controller='feedback',
                           composed=composed, live=live)
        run['lockstep_rms_error_nm'] = lock_rms
        run['targets_met'] = targets(platform_floor, run)
        runs[key] = run
    lock = run_closed_loop_ros(stage_profile('paper'), exp.trajectory,
                               controller_config('adaptive'), 2.0 if quick else 10.0,
                               domain_id=domain_id + 2, allow_lockstep_faults=True)
    lock_c = run_closed_loop_ros(stage_profile('paper'), exp.trajectory,
                                 controller_config('adaptive'), 2.0 if quick else 10.0,
                                 domain_id=domain_id + 6, allow_lockstep_faults=True,
                                 composed=True)
    memory = runs['realtime_separate'].pop('memory')
    runs['realtime_composed'].pop('memory')
    live_memory = runs['realtime_separate_live'].pop('memory')
    runs['realtime_separate_live']['live_view']['peak_rss_mib'] = live_memory.get(
        'live_view', float('nan'))
    return platform_floor, dict(
        executor=os.environ.get(EXECUTOR_ENV, 'events'), **runs,
        lockstep_steps_per_s=lock.counters['steps_per_s'],
        lockstep_periods=lock.counters['steps'], lockstep_recorded=recorder_available(),
        lockstep_faults=lock.counters['lockstep_faults'],
        lockstep_composed_steps_per_s=lock_c.counters['steps_per_s'],
        lockstep_composed_faults=lock_c.counters['lockstep_faults'],
        memory={k: dict(peak_rss_mib=v) for k, v in memory.items()})


def markdown_rows(g: dict, pf: dict, memory: dict) -> list[str]:
    """The sections' lines in the bench table: the floors, the realtime runs side by side,
    each process's peak RSS and CPU, and the live view's comparison (``pf``: the
    ``platform`` section, ``memory``: the bench's ``memory``)."""
    rows = ['', 'Floors of this run: a bare Python loop to absolute 1 kHz deadlines was late '
            f'by p50 {pf["lateness_p50_us"]:.0f} / p99 {pf["lateness_p99_us"]:.0f} / '
            f'p99.9 {pf["lateness_p999_us"]:.0f} us, '
            f'{100 * pf["late_half_period_fraction"]:.2f} % of its wake-ups more than Ts/2 '
            f'(CPU steal meanwhile {100 * pf.get("cpu_steal_fraction", float("nan")):.2f} %); '
            'a bare rclpy 1 kHz timer publishing one '
            f'JointState per tick used {pf["rclpy_timer_cpu_us_per_tick"]:.0f} us of CPU per '
            'tick.', '',
            f'Realtime node graph, lab profile, feedback, tracking, 1 kHz, '
            f'{g["realtime_separate"]["duration_s"]:g} s, recorder on '
            f'({g["executor"]} executor):', '',
            '| figure | separate processes | composed | target |', '|---|---|---|---|']
    sep, com = g['realtime_separate'], g['realtime_composed']

    def row(label, key, fmt, target):
        def ok(r):
            return '' if key not in r['targets_met'] else (
                ' (met)' if r['targets_met'][key] else ' (NOT met)')
        rows.append(f'| {label} | {fmt(sep[key])}{ok(sep)} | {fmt(com[key])}{ok(com)} | '
                    f'{target} |')
    def pct(v):
        return f'{100 * v:.2f} %'
    row('deadline misses', 'deadline_miss_fraction', pct,
        f'<= max(2 x {pct(pf["late_half_period_fraction"])}, 0.5 %)')
    row('watchdog trips', 'watchdog_trips', str, '0')
    row('period jitter p99 [us]', 'period_jitter_p99_us', lambda v: f'{v:.0f}',
        f'<= 1.5 x {pf["lateness_p99_us"]:.0f}')
    row('RMS tracking error [nm]', 'rms_error_nm', lambda v: f'{v:.2f}',
        f'<= 1.5 x {sep["lockstep_rms_error_nm"]:.2f} (lockstep)')
    row('CPU per period, all processes [us]', 'cpu_us_per_period_total',
        lambda v: f'{v:.0f}', f'<= 4 x {pf["rclpy_timer_cpu_us_per_tick"]:.0f}')
    row('input misses (command or reference not there)', 'input_misses', str, '')
    row('late periods (> Ts/2)', 'late_periods', str, '')
    row('real-time factor (run)', 'realtime_factor_run', lambda v: f'{v:.4f}', '1')
    row('command lead p50 [us]', 'command_lead_p50_us', lambda v: f'{v:.0f}', '')
    row('CPU steal (the VM host took the CPU)', 'cpu_steal_fraction', pct, '')
    row('largest steal within 50 ms [ms, all CPUs]', 'cpu_steal_max_ms_per_50ms',
        lambda v: f'{v:.0f}', '')
    rows += [f'| lockstep periods per second | {g["lockstep_steps_per_s"]:.0f} | '
             f'{g.get("lockstep_composed_steps_per_s", float("nan")):.0f} | |']
    rows += ['', '| process | peak RSS [MiB] | CPU per period [us] |', '|---|---|---|']
    rows += [f'| {n} | {m["peak_rss_mib"]:.0f} | {sep["cpu_us_per_period"].get(n, 0):.0f} |'
             for n, m in memory.items()]
    rows += ['', 'Composed run, CPU per period [us]: ' + ', '.join(
        f'{n} {v:.0f}' for n, v in com['cpu_us_per_period'].items()) + '.']
    if 'realtime_separate_live' in g:
        rows += live_rows(sep, g['realtime_separate_live'], pf)
    return rows


def live_rows(sep: dict, live: dict, pf: dict) -> list[str]:
    """The markdown rows comparing the separate-process run without and with the live view."""
    lv = live['live_view']

    def pct(v):
        return f'{100 * v:.2f} %'
    rows = ['', 'The same graph with `live_view` as one more process and a Foxglove protocol '
            'client subscribed to all its channels (run right after the one without):', '',
            '| figure | without live view | with live view | target |', '|---|---|---|---|']
    for label, key, fmt, target in (
            ('deadline misses', 'deadline_miss_fraction', pct,
             f'<= max(2 x {pct(pf["late_half_period_fraction"])}, 0.5 %)'),
            ('watchdog trips', 'watchdog_trips', str, '0'),
            ('period jitter p99 [us]', 'period_jitter_p99_us', lambda v: f'{v:.0f}',
             f'<= 1.5 x {pf["lateness_p99_us"]:.0f}'),
            ('RMS tracking error [nm]', 'rms_error_nm', lambda v: f'{v:.2f}', ''),
            ('CPU per period, all processes [us]', 'cpu_us_per_period_total',
             lambda v: f'{v:.0f}', ''),
            ('input misses', 'input_misses', str, ''),
            ('late periods (> Ts/2)', 'late_periods', str, '')):
        rows.append(f'| {label} | {fmt(sep[key])} | {fmt(live[key])} | {target} |')
    rows += ['', f'live_view itself: {live["cpu_us_per_period"].get("live_view", 0):.0f} us '
             f'of CPU per period, {lv.get("peak_rss_mib", float("nan")):.0f} MiB peak RSS; its '
             f'client received {lv["messages_received"]} messages '
             f'({lv["messages_per_s"]:.0f} per s)'
             + (f'; client error: {lv["client_error"]}' if lv['client_error'] else '') + '.']
    return rows
