"""``piezo-lab bench``: speed of the numerical core against baselines measured in the same run.

Section ``batch``: the compiled plant's RK4 sub-steps per second for one axis, against
``scipy.integrate.solve_ivp`` on the same equations and input (same run, accuracy stated),
the cost of one 1 kHz plant period of both axes (what the realtime node pays), and the
wall time of the 20-point ``sr-sweep``. Figures are distributions or same-run ratios.

Section ``sweep`` (:mod:`piezo_lab.sweep.bench`): sweep points per second in this process
against a 2-worker local Dask cluster, same points, same run; the scheduling overhead per point
against the cost of one point.

Section ``platform``: the floors of this machine in the same run: a bare Python loop to
absolute 1 kHz deadlines, no ROS (``lateness_p50_us``, ``lateness_p99_us``,
``lateness_p999_us``, ``late_half_period_fraction``: late by more than Ts/2), and a bare rclpy
node whose 1 kHz timer publishes one JointState per tick (``rclpy_timer_cpu_us_per_tick``).

Section ``graph``: the node graph in realtime at 1 kHz, lab profile, feedback controller,
tracking, recorder on, 60 s (10 s ``--quick``), as separate processes
(``realtime_separate``) and with the four nodes composed in one ``composed_graph`` process
(``realtime_composed``): ``deadline_miss_fraction`` (late, skipped or input-missing periods),
``watchdog_trips``, ``period_jitter_p99_us`` (how late each period step started against its
absolute deadline), ``rms_error_nm`` (from the recorded bag, after ``settling_s``) beside
``lockstep_rms_error_nm`` (the same experiment and duration in lockstep; lockstep equals batch
bit for bit, so the batch engine computes it), ``cpu_us_per_period`` per process and
``cpu_us_per_period_total``; ``targets_met`` judges each against the floors; then lockstep
periods per second, separate and composed. ``memory``: each process's peak RSS (VmHWM)
during the separate realtime run.

Section ``recorder``: ``bag_recorder`` as a process recording one two-axis JointState topic
that the bench publishes (pre-serialized, control QoS) at rising rates; the bag is read back
and each stage's messages counted: ``sustained_msgs_per_s`` (highest achieved rate with none
dropped), ``dropped``, ``drops_begin_at_msgs_per_s``; and ``analyze``: the wall time of
``piezo-lab analyze`` of a 60 s (10 s ``--quick``) two-axis 1 kHz bag against reading the same
messages raw with the mcap library.
"""
from __future__ import annotations

import os
import platform
import time

import numpy as np
from scipy.integrate import solve_ivp

from piezo_stage_sim.dahl import rk4_stage, stage_rhs
from piezo_stage_sim.model import stage_profile, StageParams
from piezo_stage_sim.stage import DahlStage


def machine() -> dict:
    """The machine the figures were measured on."""
    return dict(cores=os.cpu_count(), python=platform.python_version(),
                numpy=np.__version__, platform=platform.platform())


def _input(n_periods: int, ts: float) -> np.ndarray:
    t = np.arange(n_periods) * ts
    return np.column_stack([61.0 + 61.0 * np.sin(2 * np.pi * t), 30.0 * np.sin(4 * np.pi * t)])


def compiled_run(params: StageParams, u: np.ndarray) -> tuple[np.ndarray, float]:
    """Positions at each period end and the wall time of the compiled kernel alone."""
    state = np.zeros((2, 4))
    axis = params.axis_matrix()
    f_d = np.zeros(2)
    out = np.empty((len(u), 2))
    n, dt = params.substeps, params.command_period / params.substeps
    rk4_stage(state.copy(), u[0], f_d, axis, False, dt, n)  # compile/load outside the clock
    t0 = time.perf_counter()
    for k in range(len(u)):
        rk4_stage(state, u[k], f_d, axis, False, dt, n)
        out[k] = state[:, 0]
    return out, time.perf_counter() - t0


def solve_ivp_run(params: StageParams, u: np.ndarray) -> tuple[np.ndarray, float]:
    """The same trajectory by solve_ivp (LSODA, rtol 1e-8), period by period (exact hold)."""
    ts = params.command_period
    axis = params.axis_matrix()
    y = np.zeros(8)
    out = np.empty((len(u), 2))
    zero = np.zeros(2)
    t0 = time.perf_counter()
    for k in range(len(u)):
        uk = u[k]
        sol = solve_ivp(stage_rhs, (k * ts, (k + 1) * ts), y, method='LSODA', rtol=1e-8,
                        atol=1e-14, args=(lambda _t, uk=uk: uk, lambda _t: zero, axis, False))
        y = sol.y[:, -1]
        out[k] = y.reshape(2, 4)[:, 0]
    return out, time.perf_counter() - t0


def period_cost(profile: str, n: int) -> dict:
    """Distribution of the wall time of one ``measure() + step()`` of both axes [us]."""
    stage = DahlStage(stage_profile(profile))
    u = _input(n, stage.params.command_period)
    samples = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        stage.measure()
        stage.step(u[k])
        samples[k] = time.perf_counter() - t0
    us = samples * 1e6
    return dict(p50_us=float(np.median(us)), p99_us=float(np.percentile(us, 99)),
                max_us=float(us.max()))


def bench_batch(quick: bool) -> dict:
    """The ``batch`` section."""
    from .experiments import sweep
    params = StageParams()
    n_fast = 2000 if quick else 20000
    n_ivp = 100 if quick else 400
    u = _input(n_fast, params.command_period)
    fast, t_fast = compiled_run(params, u)
    ivp, t_ivp = solve_ivp_run(params, u[:n_ivp])
    err = float(np.abs(fast[:n_ivp] - ivp).max() / np.abs(ivp).max())
    axis_steps = 2 * params.substeps * n_fast / t_fast
    per_period_ours = t_fast / n_fast
    per_period_ivp = t_ivp / n_ivp
    t0 = time.perf_counter()
    amps = np.logspace(-12, -7, 4 if quick else 20)
    sweep('paper', amplitudes=amps)
    t_sweep = time.perf_counter() - t0
    return dict(axis_steps_per_s=axis_steps, substeps_per_period=params.substeps,
                speedup_vs_solve_ivp=per_period_ivp / per_period_ours,
                solve_ivp_settings='LSODA rtol 1e-8 atol 1e-14, restarted each period',
                max_relative_difference_vs_solve_ivp=err,
                period_cost_paper=period_cost('paper', n_fast // 2),
                period_cost_lab=period_cost('lab', n_fast // 2),
                sr_sweep_points=len(amps), sr_sweep_wall_s=t_sweep)


GRAPH_DOMAIN_ID = 118
"""Default ROS_DOMAIN_ID of the graph section ($PIEZO_BENCH_DOMAIN_ID overrides)."""


def _proc_status(pid: int) -> dict[str, float]:
    """Peak RSS [MiB] and CPU time [s] of a running process (/proc)."""
    out = {}
    try:
        with open(f'/proc/{pid}/status') as fh:
            for line in fh:
                if line.startswith('VmHWM:'):
                    out['peak_rss_mib'] = int(line.split()[1]) / 1024.0
        with open(f'/proc/{pid}/stat') as fh:
            fields = fh.read().rsplit(')', 1)[1].split()
        out['cpu_s'] = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        pass
    return out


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


def bag_tracking_rms_nm(bag, settling: float) -> float:
    """RMS tracking error of a realtime run from its recorded bag: the ``tracking``
    experiment's ``rms_error_nm`` (``experiments.tracking_metrics``, periods after
    ``settling`` s), on the bag read back as ``piezo-lab analyze`` reads it."""
    from .experiments import experiment, tracking_metrics
    from .recording import read_run_bag
    run, _ = read_run_bag(bag)
    return tracking_metrics(run, experiment('tracking').axes, settling)['rms_error_nm']


def _emulator_counters(port: int) -> dict[str, int]:
    """``gcs_emulator``'s ``XCN?`` counters (empty if it does not answer)."""
    from piezo_gcs.client import GcsError, ProtocolError
    from piezo_gcs.emulator import read_counters
    try:
        return read_counters(port)
    except (OSError, ProtocolError, GcsError):  # a timeout or lost connection: OSError
        return {}


def realtime_run(duration: float, domain_id: int, profile: str = 'paper',
                 controller: str = 'adaptive', record: bool | None = None,
                 rate_hz: float = 1000.0, composed: bool = False, stage: str = 'sim',
                 live: bool = False) -> dict:
    """The graph in realtime mode at ``rate_hz`` for ``duration`` s: the plant's final timing
    figures, each process's peak RSS and CPU time per period (``composed``: the four nodes
    in one ``composed_graph`` process; ``stage`` 'emulator': gcs_emulator + gcs_bridge;
    ``live``: with ``live_view`` as one more process, and a Foxglove protocol client in this
    process subscribed to every channel it serves, as the Foxglove app would be)."""
    from piezo_controllers.parameters import graph_values
    from piezo_msgs_py import topics as tp
    from piezo_stage_sim.model import stage_profile

    from .experiments import controller_config, experiment
    from .graph import BRIDGE, EMULATOR, Graph, RECORDER, recorder_available, ros_env, with_stage
    from .ros_engine import Collector
    plant = stage_profile(profile, command_period=1.0 / rate_hz)
    n = int(round(duration / plant.command_period))
    values = graph_values(profile, 'realtime', experiment('tracking').trajectory,
                          controller_config(controller), plant)
    values['inverse_dahl_feedforward']['dither.frequency'] = min(
        values['inverse_dahl_feedforward'].get('dither.frequency', 100.0), rate_hz / 4)
    record = recorder_available() if record is None else record
    values['dahl_plant'].update({'max_steps': n, 'start_subscribers': 2 + int(record),
                                 'start.reference': 3 + int(record),
                                 'start.applied_command': int(record)})
    from pathlib import Path
    import tempfile
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-graph-'))
    if record:
        values[RECORDER] = {'output': str(workdir / 'bag'), 'topics': [
            '/' + t.name for t in (tp.STATE, tp.REFERENCE, tp.APPLIED_COMMAND,
                                   tp.DITHER_AMPLITUDE, tp.FEEDBACK_COMMAND, tp.COMMAND)]}
    values = with_stage(values, stage)
    viewer = None
    if live:
        from .graph import free_port, with_live_view
        port = free_port()
        error = with_live_view(values, port)
        if error:
            raise RuntimeError(error)
        viewer = LiveLoad(f'ws://127.0.0.1:{port}')
    collector = Collector(n, plant.command_period, domain_id, series=False,
                          stage_node=BRIDGE if stage == 'emulator' else 'dahl_plant')
    graph = Graph(values, ros_env(domain_id), workdir=workdir, composed=composed).start()
    if viewer is not None:
        viewer.start()
    procs = {}
    device: dict[str, int] = {}  # the emulator's own counters (XCN?) at the end
    cpu0: dict[str, float] | None = None
    k0 = 0
    try:
        deadline = time.monotonic() + duration + 60.0
        while not collector.done.is_set():
            if cpu0 is None and collector.plant_diag.get('started') == 'True':
                k0 = int(collector.plant_diag.get('periods', 0))  # CPU of the run, not start-up
                cpu0 = {p.name: _proc_status(p.popen.pid).get('cpu_s', 0.0)
                        for p in graph.procs}
            if not graph.alive():
                raise RuntimeError('graph node exited: ' + ', '.join(graph.failed()))
            if time.monotonic() > deadline:
                raise RuntimeError(f'realtime run incomplete; plant: {collector.plant_diag}')
            time.sleep(0.05)
        procs = {p.name: _proc_status(p.popen.pid) for p in graph.procs}
        if stage == 'emulator':
            device = _emulator_counters(values[EMULATOR]['port'])
    finally:
        if viewer is not None:
            viewer.stop()
        graph.stop()
        collector.close()
    d = collector.plant_diag
    periods = int(d.get('periods', n))
    rms_nm = float('nan')
    if record and (workdir / 'bag').exists():
        from piezo_controllers.metrics import DEFAULT_SETTLING_S
        rms_nm = bag_tracking_rms_nm(workdir / 'bag', DEFAULT_SETTLING_S)
    cpu0 = cpu0 or {}
    run_periods = max(periods - k0, 1)
    misses = int(d.get('deadline_misses', 0))

    cpu = {k: 1e6 * (v.get('cpu_s', float('nan')) - cpu0.get(k, 0.0)) / run_periods
           for k, v in procs.items()}

    def f(key: str) -> float:
        return float(d.get(key, 'nan'))
    return dict(
        duration_s=duration, rate_hz=rate_hz, periods=periods, recorder=record,
        profile=profile, composed=composed,
        controller=controller, deadline_misses=misses,
        deadline_miss_fraction=misses / periods if periods else float('nan'),
        watchdog_trips=int(d.get('watchdog_trips', 0)),
        period_jitter_p50_us=f('period_jitter_p50_us'),
        period_jitter_p99_us=f('period_jitter_p99_us'),
        period_jitter_max_us=f('period_jitter_max_us'),
        input_misses=int(d.get('input_misses', 0)), late_periods=int(d.get('late_periods', 0)),
        lost_periods=int(d.get('lost_periods', 0)), stage=stage,
        skipped_periods=int(d.get('skipped_periods', 0)),
        realtime_factor_run=f('realtime_factor_run'),
        command_lead_p50_us=f('command_lead_p50_us'),
        command_lead_p99_us=f('command_lead_p99_us'),
        realtime_setup=d.get('realtime_setup', ''),
        # the GCS bridge's block and reply timing (its /diagnostics; absent for dahl_plant) [us]
        block_timing={k: float(v) for k, v in d.items()
                      if k.startswith(('block_time_', 'block_gap_', 'write_lead_',
                                       'reply_time_')) and not k.endswith('_samples')},
        emulator_counters=device,
        rms_error_nm=rms_nm,
        memory={k: v.get('peak_rss_mib', float('nan')) for k, v in procs.items()},
        cpu_us_per_period=cpu,
        cpu_us_per_period_total=sum(cpu.values()),
        **({} if viewer is None else {'live_view': viewer.figures()}))


class LiveLoad:
    """A Foxglove protocol client on a thread, subscribed to every channel of a live view
    (what the Foxglove app asks for with the shipped layout open), counting what it gets."""

    def __init__(self, url: str) -> None:
        import threading
        self.url = url
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, name='live_load', daemon=True)
        self.messages = 0
        self.by_topic: dict[str, int] = {}
        self.first = self.last = None
        self.error = ''

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        from .live_client import LiveClient
        client = None
        while client is None and not self.stop_event.is_set():
            try:
                client = LiveClient(self.url, timeout=2.0)
            except (OSError, TimeoutError):
                time.sleep(0.2)
        if client is None:
            return
        try:
            client.subscribe(*client.channels)
            while not self.stop_event.is_set():
                for topic, _, _ in client.receive(0.5):
                    now = time.monotonic()
                    self.first = self.first or now
                    self.last = now
                    self.messages += 1
                    self.by_topic[topic] = self.by_topic.get(topic, 0) + 1
        except Exception as exc:  # the bench reports it instead of failing the run
            self.error = f'{type(exc).__name__}: {exc}'
        finally:
            client.close()

    def stop(self) -> None:
        self.stop_event.set()
        self.thread.join(5.0)

    def figures(self) -> dict:
        """Messages the client received, per second while they came, and per channel."""
        span = (self.last - self.first) if self.first and self.last else 0.0
        return dict(messages_received=self.messages,
                    messages_per_s=self.messages / span if span > 0 else 0.0,
                    by_topic=dict(sorted(self.by_topic.items())), client_error=self.error)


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


RECORDER_TOPIC = 'bench_load'


def _publish_paced(pub, rate: float, seconds: float, stage: int) -> tuple[int, float]:
    """Publish pre-serialized two-axis JointStates at ``rate`` for ``seconds``; stamps encode
    the stage (``stage`` s + i us). Returns (sent, achieved rate)."""
    from piezo_msgs_py.packing import joint_state_bytes
    from piezo_msgs_py.periods import Periods
    us = Periods(1e-6)
    y = np.array([1e-6, -2e-6])
    msgs = [joint_state_bytes(us.stamp(stage * 1_000_000 + i), y, y, y)
            for i in range(int(rate * seconds))]
    t0 = time.perf_counter()
    for i, raw in enumerate(msgs):
        pub.publish(raw)
        if i % 16 == 15:
            lag = t0 + (i + 1) / rate - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    return len(msgs), len(msgs) / (time.perf_counter() - t0)


def recorder_throughput(rates: list[float], seconds: float, domain_id: int) -> dict:
    """``bag_recorder`` as its own process, recording one topic that this process publishes
    (two-axis JointState, the control QoS) at each rate in turn; the bag is read back
    afterwards and every stage's messages counted by stamp. dropped = sent - written."""
    from pathlib import Path
    import tempfile

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from piezo_msgs_py import topics as tp
    from piezo_msgs_py.periods import raw_stamp_ns

    from .graph import Graph, RECORDER, ros_env
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-recorder-'))
    bag = workdir / 'bag'
    env = ros_env(domain_id)
    graph = Graph({RECORDER: {'output': str(bag), 'topics': ['/' + RECORDER_TOPIC]}}, env,
                  workdir=workdir)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'piezo_bench_load_{domain_id}', context=context)
    pub = node.create_publisher(tp.message_type(tp.STATE), RECORDER_TOPIC,
                                tp.qos_profile(tp.STATE))
    stages = []
    try:
        graph.start()
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1:
            if time.monotonic() > deadline or not graph.alive():
                raise RuntimeError('bag_recorder did not subscribe: '
                                   + graph.log_tail(RECORDER, 5))
            time.sleep(0.05)
        time.sleep(0.5)
        for i, rate in enumerate(rates):
            sent, achieved = _publish_paced(pub, rate, seconds, i + 1)
            stages.append(dict(offered_msgs_per_s=rate, achieved_msgs_per_s=achieved,
                               sent=sent))
            time.sleep(1.0)  # let the recorder drain before the next stage
        time.sleep(1.0)
    finally:
        codes = graph.stop()
        node.destroy_node()
        context.try_shutdown()
    from mcap.reader import make_reader

    from piezo_msgs_py.bag_reader import bag_info, dropped_by_topic
    counts = [0] * (len(rates) + 1)
    for mcap in sorted(bag.glob('*.mcap')):
        with open(mcap, 'rb') as fh:
            for _, channel, message in make_reader(fh).iter_messages():
                if channel.topic == '/' + RECORDER_TOPIC:
                    ns = raw_stamp_ns(message.data)
                    stage = 0 if ns is None else ns // 10**9
                    if 0 < stage <= len(rates):
                        counts[stage] += 1
    reported = int(bag_info(bag)['custom_data'].get('piezo.dropped_messages', -1))
    reported_by_topic = dropped_by_topic(bag)
    for i, st in enumerate(stages):
        st['written'] = counts[i + 1]
        st['dropped'] = st['sent'] - st['written']
    clean = [st for st in stages if st['dropped'] == 0]
    first_drop = next((st for st in stages if st['dropped'] > 0), None)
    return dict(
        stage_s=seconds, stages=stages, recorder_exit=codes.get(RECORDER),
        recorder_reported_dropped=reported, recorder_reported_dropped_by_topic=reported_by_topic,
        sustained_msgs_per_s=max((st['achieved_msgs_per_s'] for st in clean), default=0.0),
        dropped=sum(st['dropped'] for st in stages),
        drops_begin_at_msgs_per_s=None if first_drop is None
        else first_drop['achieved_msgs_per_s'])


def analyze_time(seconds: float) -> dict:
    """Wall time of ``analyze`` of one bag of a ``seconds`` long two-axis 1 kHz run (batch
    engine, paper/tracking/adaptive, written by ``recording.write_run_bag``), against reading
    the same bag's messages raw with the mcap library (no deserialization), same run."""
    from pathlib import Path
    import tempfile

    from mcap.reader import make_reader

    from .analysis import analyze
    from .experiments import run_experiment
    from .recording import write_run_bag
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-analyze-'))
    bags = []

    def on_run(meta: dict, run) -> None:
        bags.append(write_run_bag(run, workdir / f'run{len(bags)}', meta))
    run_experiment('tracking', 'paper', 'adaptive', on_run=on_run, duration=seconds)
    bag = bags[0]
    t0 = time.perf_counter()
    n = 0
    for mcap in sorted(bag.glob('*.mcap')):
        with open(mcap, 'rb') as fh:
            for _ in make_reader(fh).iter_messages():
                n += 1
    raw_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, errors = analyze([bag], workdir / 'analysis', say=lambda *_a, **_k: None)
    analyze_s = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in bag.iterdir())
    return dict(simulated_s=seconds, messages=n, bag_mib=size / 2**20, analyze_s=analyze_s,
                raw_mcap_read_s=raw_s, ratio_vs_raw_read=analyze_s / raw_s,
                errors=len(errors))


def bench_recorder(quick: bool, domain_id: int | None = None) -> dict:
    """The ``recorder`` section: throughput into the bag and analyze time."""
    from .graph import recorder_available
    if domain_id is None:
        domain_id = int(os.environ.get('PIEZO_BENCH_DOMAIN_ID', GRAPH_DOMAIN_ID)) + 5
    out = {}
    if recorder_available():
        rates = ([1000.0, 6000.0] if quick
                 else [1000.0, 3000.0, 6000.0, 10000.0, 20000.0, 30000.0, 45000.0])
        out = recorder_throughput(rates, 1.0 if quick else 5.0, domain_id)
    # five per-period control topics at 1 kHz, plus the reference: ~one message per 5 periods
    out['graph_full_rate_msgs_per_s'] = 5200.0
    out['analyze'] = analyze_time(10.0 if quick else 60.0)
    return out


def markdown(result: dict) -> str:
    """The benchmark's table."""
    b = result['batch']
    m = result['machine']
    rows = [f'Machine: {m["cores"]} cores, Python {m["python"]}, numpy {m["numpy"]}'
            f'{" (quick run)" if result["quick"] else ""}.', '',
            '| figure | value | target |', '|---|---|---|',
            f'| plant RK4 sub-steps per second, one axis | {b["axis_steps_per_s"]:.3g} | '
            '>= 1e6 |',
            f'| speed-up vs solve_ivp, same equations and input | '
            f'{b["speedup_vs_solve_ivp"]:.0f}x (max rel. difference '
            f'{b["max_relative_difference_vs_solve_ivp"]:.1e}) | >= 50x |',
            f'| one 1 kHz period, both axes, paper: p50 / p99 / max [us] | '
            f'{b["period_cost_paper"]["p50_us"]:.1f} / {b["period_cost_paper"]["p99_us"]:.1f}'
            f' / {b["period_cost_paper"]["max_us"]:.1f} | <= 50 |',
            f'| one 1 kHz period, both axes, lab: p50 / p99 / max [us] | '
            f'{b["period_cost_lab"]["p50_us"]:.1f} / {b["period_cost_lab"]["p99_us"]:.1f}'
            f' / {b["period_cost_lab"]["max_us"]:.1f} | <= 50 |',
            f'| sr-sweep, {b["sr_sweep_points"]} points (+ undithered), wall time | '
            f'{b["sr_sweep_wall_s"]:.1f} s | seconds |']
    if 'sweep' in result:
        from .sweep.bench import markdown_rows
        rows += markdown_rows(result['sweep'])
    g = result.get('graph')
    if g:
        pf = result['platform']
        rows += ['', 'Floors of this run: a bare Python loop to absolute 1 kHz deadlines was late '
                 f'by p50 {pf["lateness_p50_us"]:.0f} / p99 {pf["lateness_p99_us"]:.0f} / '
                 f'p99.9 {pf["lateness_p999_us"]:.0f} us, '
                 f'{100 * pf["late_half_period_fraction"]:.2f} % of its wake-ups more than Ts/2; '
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
        rows += [f'| lockstep periods per second | {g["lockstep_steps_per_s"]:.0f} | '
                 f'{g.get("lockstep_composed_steps_per_s", float("nan")):.0f} | |']
        rows += ['', '| process | peak RSS [MiB] | CPU per period [us] |', '|---|---|---|']
        rows += [f'| {n} | {m["peak_rss_mib"]:.0f} | {sep["cpu_us_per_period"].get(n, 0):.0f} |'
                 for n, m in result['memory'].items()]
        rows += ['', 'Composed run, CPU per period [us]: ' + ', '.join(
            f'{n} {v:.0f}' for n, v in com['cpu_us_per_period'].items()) + '.']
        if 'realtime_separate_live' in g:
            rows += live_rows(sep, g['realtime_separate_live'], pf)
    if result.get('gcs'):
        from .bench_gcs import markdown as gcs_rows
        rows += gcs_rows(result['gcs'])
    rec = result.get('recorder')
    if rec:
        rows += ['', 'Recorder (bag_recorder process; one two-axis JointState topic published '
                 'from the bench process at each rate in turn, the bag read back):', '',
                 '| offered [msg/s] | achieved [msg/s] | sent | written | dropped |',
                 '|---|---|---|---|---|']
        rows += [f'| {st["offered_msgs_per_s"]:.0f} | {st["achieved_msgs_per_s"]:.0f} | '
                 f'{st["sent"]} | {st["written"]} | {st["dropped"]} |'
                 for st in rec.get('stages', [])]
        if 'stages' in rec:
            begin = rec['drops_begin_at_msgs_per_s']
            rows += ['', f'Sustained without a drop: {rec["sustained_msgs_per_s"]:.0f} msg/s '
                     f'(the graph at 1 kHz offers {rec["graph_full_rate_msgs_per_s"]:.0f}); '
                     + ('no drops at any rate tried' if begin is None
                        else f'drops begin at {begin:.0f} msg/s')
                     + f'; the recorder itself reported {rec["recorder_reported_dropped"]} '
                     'dropped.']
        a = rec['analyze']
        rows += ['', f'`analyze` of a {a["simulated_s"]:g} s two-axis 1 kHz bag '
                 f'({a["messages"]} messages, {a["bag_mib"]:.1f} MiB): {a["analyze_s"]:.1f} s; '
                 f'reading its messages raw with mcap: {a["raw_mcap_read_s"]:.2f} s '
                 f'(ratio {a["ratio_vs_raw_read"]:.0f}).']
    return '\n'.join(rows) + '\n'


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


def run_bench(quick: bool, graph: bool = True) -> dict:
    """All sections this build has (``graph=False``: the batch section only)."""
    from .sweep.bench import bench_sweep
    out = dict(machine=machine(), quick=quick, batch=bench_batch(quick),
               sweep=bench_sweep(quick))
    if graph:
        out['platform'], out['graph'] = bench_graph(quick)
        out['memory'] = out['graph'].pop('memory')  # peak RSS of each node, realtime run
        out['recorder'] = bench_recorder(quick)
        from .bench_gcs import bench_gcs
        base = int(os.environ.get('PIEZO_BENCH_DOMAIN_ID', GRAPH_DOMAIN_ID))
        out['gcs'] = bench_gcs(quick, base + 10, out['graph']['realtime_separate'])
    else:
        out['recorder'] = dict(analyze=analyze_time(10.0 if quick else 60.0))
    return out
