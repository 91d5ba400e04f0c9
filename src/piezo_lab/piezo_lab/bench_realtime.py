"""One realtime run of the node graph, measured: what the ``graph`` and ``gcs`` sections of
``piezo-lab bench`` (:mod:`piezo_lab.bench_graph`, :mod:`piezo_lab.bench_gcs`) both run.

:func:`realtime_run` starts the graph in realtime mode (the simulated stage, or
``gcs_emulator`` + ``gcs_bridge``; separate processes or composed; optionally with
``live_view`` and :class:`LiveLoad`, a Foxglove protocol client on a thread) and returns the
plant's timing figures from its ``/diagnostics`` (deadline misses, watchdog trips, period
jitter, input misses, late and lost periods), the RMS tracking error from the recorded bag
(:func:`bag_tracking_rms_nm`), each process's peak RSS and CPU time per period
(``/proc``), and for the bridge its block timing and the emulator's own counters.
:data:`GRAPH_DOMAIN_ID` is the ROS domain the sections count theirs from.
"""
from __future__ import annotations

import os
import time

KEEP_ENV = 'PIEZO_BENCH_KEEP'
"""Set (to anything): every run keeps its working folder (node logs, graph.yaml, the bag)
in the system's temporary folder; otherwise only a run that failed keeps it."""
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
                 live: bool = False, plant_values: dict | None = None) -> dict:
    """The graph in realtime mode at ``rate_hz`` for ``duration`` s: the plant's final timing
    figures, each process's peak RSS and CPU time per period (``composed``: the three
    controllers in one ``composed_graph`` process, the stage in its own; ``stage``
    'emulator': gcs_emulator + gcs_bridge;
    ``live``: with ``live_view`` as one more process, and a Foxglove protocol client in this
    process subscribed to every channel it serves, as the Foxglove app would be;
    ``plant_values``: parameters of ``dahl_plant`` set on top)."""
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
                                 'start.applied_command': int(record),
                                 **(plant_values or {})})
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
    from piezo_msgs_py.realtime import StealMeter
    steal = StealMeter()
    graph = Graph(values, ros_env(domain_id), workdir=workdir, composed=composed).start()
    if viewer is not None:
        viewer.start()
    procs = {}
    steal_fraction = float('nan')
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
            steal.sample()
        procs = {p.name: _proc_status(p.popen.pid) for p in graph.procs}
        steal_fraction = steal.fraction()
        if stage == 'emulator':
            device = _emulator_counters(values[EMULATOR]['port'])
    finally:
        if viewer is not None:
            viewer.stop()
        graph.stop()
        collector.close()
    d = collector.plant_diag
    periods = int(d.get('periods', n))
    rms_nm = bag_rate = float('nan')
    if record and (workdir / 'bag').exists():
        from piezo_controllers.metrics import DEFAULT_SETTLING_S
        from piezo_msgs_py.bag_reader import bag_info
        rms_nm = bag_tracking_rms_nm(workdir / 'bag', DEFAULT_SETTLING_S)
        info = bag_info(workdir / 'bag')  # what the recorder took, all topics
        bag_rate = info['message_count'] / info['duration'] if info['duration'] else 0.0
    if not os.environ.get(KEEP_ENV):  # a run that raised keeps its logs and bag
        import shutil
        shutil.rmtree(workdir, ignore_errors=True)
    cpu0 = cpu0 or {}
    run_periods = max(periods - k0, 1)
    misses = int(d.get('deadline_misses', 0))

    cpu = {k: 1e6 * (v.get('cpu_s', float('nan')) - cpu0.get(k, 0.0)) / run_periods
           for k, v in procs.items()}

    def f(key: str) -> float:
        return float(d.get(key, 'nan'))
    return dict(
        duration_s=duration, rate_hz=rate_hz, periods=periods, recorder=record,
        bag_messages_per_s=bag_rate,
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
        # CPU time the VM's host took meanwhile (the machine not there: see StealMeter)
        cpu_steal_fraction=steal_fraction,
        # the most CPU time [ms, all CPUs] it took within one 50 ms sample: one stall
        cpu_steal_max_ms_per_50ms=1e3 * steal.max_burst_s,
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
