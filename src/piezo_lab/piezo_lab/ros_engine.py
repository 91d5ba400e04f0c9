"""The ``ros`` engine: one closed-loop run on the real node graph (lockstep by default; real
time, on the simulated stage or through the GCS emulator and bridge: the ``bridge`` engine).

:func:`run_closed_loop_ros` has the signature of ``closed_loop.run_closed_loop`` and returns
the same ``RunResult``. It starts the four nodes as separate processes on an isolated
ROS_DOMAIN_ID, configures them through their parameters (one ``--params-file`` built by
``parameters.graph_values`` from the StageParams, trajectory and ControllerConfig), lets the
plant run ``n = round(duration / Ts)`` lockstep periods (``max_steps``), and collects the
per-period series: by recording a bag with ``bag_recorder`` (a fifth process) and reading it
with ``recording.read_run_bag`` (the same reader as ``piezo-lab analyze``), or, when the
recorder is not installed or ``record=False``, by subscribing from this process to
``reference``, ``state``, ``applied_command`` and ``dither_amplitude``. The plant's
/diagnostics (its final counters, ``finished``) are always read from this process.

Every float64 passes through the messages unchanged and every node calls the core objects in
the batch loop's order with the same inputs, so the positions equal run_closed_loop's
bit for bit (tests/nodes/test_nodes_lockstep.py checks it).

What differs from the batch RunResult: ``x`` (true position) is not on any topic; it is NaN.
``a``, ``a_eff``, ``e_t`` come from ``dither_amplitude`` when the controller is adaptive; else
they are what the feedforward used (0, the constant amplitude, 0), as in the batch loop.
``counters`` also holds ``periods_stepped`` (the stage's own count, its last report),
``lockstep_faults``, ``wall_time_s`` and ``steps_per_s`` (lockstep periods per wall second,
from period 0 to the last applied command).
"""
from __future__ import annotations

from pathlib import Path
import sys
import tempfile
import threading
import time

import numpy as np

from piezo_controllers.closed_loop import ControllerConfig, RunResult
from piezo_controllers.parameters import graph_values
from piezo_msgs_py import topics as tp

from .graph import (
    BRIDGE,
    default_domain_id,
    Graph,
    RECORDER,
    recorder_available,
    ros_env,
    with_stage,
)
from .listener import GraphListener

RECORDER_REPORT_S = 0.2
"""bag_recorder's /diagnostics period in engine runs (the run waits for two alike)."""
STATE_DEPTH = 10000
"""History of this process's ``state`` reader (one sample per lockstep period), as the
recorder's: a few seconds of lockstep, so a busy runner process loses none."""


class GraphFailed(RuntimeError):
    """The graph stopped or stalled before the run was complete."""


class Collector(GraphListener):
    """Subscriptions of the runner's own process, spun in a background thread.

    ``series=False``: /diagnostics only (the bag holds the series).

    The ``state`` subscription comes last (:meth:`subscribe_state`), once every other series
    subscription has matched its publisher from this side: the plant starts only when its
    ``state`` subscriptions are matched, so by then the other publishers have been discovered
    too (the plant's graph view alone once let a run start before the adaptive node's writer
    knew this reader: every ``dither_amplitude`` sample was missed).
    """

    def __init__(self, n: int, period: float, domain_id: int, series: bool = True,
                 amplitude: bool = False, stage_node: str = 'dahl_plant') -> None:
        super().__init__(f'piezo_ros_engine_{domain_id}', domain_id, period)
        self.n = n
        self.stage_node = stage_node
        self.series = series
        self.data: dict[str, dict] = {name: {} for name in ('r', 'rd', 'y', 'v', 'f_h', 'u',
                                                            'amp')}
        self.amplitude = series and amplitude  # dither_amplitude is expected (adaptive on)
        self.plant_diag: dict[str, str] = {}
        self.recorder_received = -1  # bag_recorder's messages_received (its /diagnostics)
        self.recorder_reports: list[int] = []  # messages_received of each report
        self.recorder_points: dict[str, int] = {}  # its JointTrajectory points per topic
        self.done = threading.Event()
        self._series_subs = []
        if series:
            self._series_subs = [self.listen(topic, cb) for topic, cb in (
                (tp.REFERENCE, self._on_ref), (tp.APPLIED_COMMAND, self._on_applied),
                *([(tp.DITHER_AMPLITUDE, self._on_amp)] if self.amplitude else []))]
        self._state_sub = None

    def subscribe_state_when_matched(self) -> None:
        """Create the ``state`` subscription (the last one the plant's start gate needs) once
        every other series subscription has matched a publisher; call until it has."""
        if (self.series and self._state_sub is None
                and all(sub.get_publisher_count() >= 1 for sub in self._series_subs)):
            self._state_sub = self.listen(tp.STATE, self._on_state, depth=STATE_DEPTH)

    def _on_ref(self, msg) -> None:
        from piezo_msgs_py.validation import check_reference, reference_rows
        arrays, reason = check_reference(msg)
        if reason:
            return
        k = self.k(msg)
        for m, (r, rd, _) in reference_rows(arrays):
            self.data['r'][k + m] = r[0].tolist()
            self.data['rd'][k + m] = rd[0].tolist()

    def _on_state(self, msg) -> None:
        k = self.k(msg)
        self.data['y'][k] = list(msg.position)
        self.data['v'][k] = list(msg.velocity)
        self.data['f_h'][k] = list(msg.effort)

    def _on_applied(self, msg) -> None:
        self.data['u'][self.k(msg)] = list(msg.effort)

    def _on_amp(self, msg) -> None:
        self.data['amp'][self.k(msg)] = (list(msg.effort), list(msg.position),
                                          list(msg.velocity))

    def on_status(self, node: str, values: dict[str, str]) -> None:
        if node == self.stage_node:
            self.plant_diag = values
            if values.get('finished') == 'True':
                self.done.set()
        elif node == RECORDER:
            self.recorder_received = int(values.get('messages_received', -1))
            self.recorder_reports.append(self.recorder_received)
            self.recorder_points = {k[len('points.'):]: int(v)
                                    for k, v in values.items() if k.startswith('points.')}

    def complete(self) -> bool:
        """True when the plant has finished and (series) every period has arrived."""
        if not self.done.is_set():
            return False
        keys = ('r', 'y', 'u') + (('amp',) if self.amplitude else ())
        return not self.series or all(len(self.data[k]) >= self.n for k in keys)


def _series(store: dict, n: int) -> np.ndarray:
    missing = [k for k in range(n) if k not in store]
    if missing:
        raise GraphFailed(f'{len(missing)} of {n} periods missing (first: {missing[0]})')
    return np.array([store[k] for k in range(n)], dtype=np.float64)


def _from_collector(d: dict, n: int, controller: ControllerConfig) -> dict:
    out = {k: _series(d[k], n) for k in ('r', 'rd', 'y', 'v', 'f_h', 'u')}
    if controller.adaptive_on:
        amp = _series({k: list(zip(*v)) for k, v in d['amp'].items()}, n)  # (n, 2, 3)
        out['a'], out['a_eff'], out['e_t'] = (amp[:, :, i] for i in range(3))
    return out


def _from_bag(path: Path, n: int, ts: float) -> dict:
    from .recording import read_run_bag
    run, _ = read_run_bag(path)
    k = np.round(run.t / ts).astype(np.int64)
    if k.size < n or not np.array_equal(k[:n], np.arange(n)):
        raise GraphFailed(f'bag {path}: {k.size} complete periods, expected {n}')
    return {f: getattr(run, f)[:n] for f in ('r', 'rd', 'y', 'v', 'f_h', 'u', 'a', 'a_eff',
                                             'e_t')}


def run_closed_loop_ros(stage_params, trajectory, controller: ControllerConfig,
                        duration: float, domain_id: int | None = None,
                        timeout: float | None = None, record: bool | None = None,
                        workdir: Path | None = None,
                        allow_lockstep_faults: bool = False,
                        composed: bool = False, mode: str = 'lockstep',
                        stage: str = 'sim') -> RunResult:
    """Run the stack on the node graph (separate processes unless ``composed``) for
    ``duration`` [s].

    Parameters
    ----------
    stage_params, trajectory, controller, duration : as ``closed_loop.run_closed_loop``
    domain_id : ROS_DOMAIN_ID of the graph (default: $PIEZO_ROS_DOMAIN_ID, else 200:
        ``graph.default_domain_id``)
    timeout : wall-time limit [s] (default: 60 s + 20 ms per period)
    record : record with bag_recorder and read the bag (default: if it is installed)
    workdir : where the params YAML, the logs and the bag go (default: a temporary dir)
    allow_lockstep_faults : return a run in which the plant held a command past
        ``lockstep_timeout`` (default: raise GraphFailed, the run is not the experiment's)
    composed : the three controllers in one ``composed_graph`` process (the stage and the
        recorder apart)
    mode : 'lockstep' (the plant is the graph's clock: bit-equal to the batch loop) or
        'realtime' (1 period per Ts of wall time)
    stage : 'sim' (``dahl_plant``) or 'emulator' (``gcs_emulator`` + ``gcs_bridge``; real
        time only; the emulator's plant is the profile's, at its own servo cycle)

    Raises
    ------
    GraphFailed : a node exited, the run did not complete within ``timeout``, or (unless
        allowed) a period's command missed the lockstep timeout (seen once at start-up: a
        writer matched its reader after the first reference was out)
    ValueError : the trajectory or configuration cannot be expressed as node parameters
    """
    ts = stage_params.command_period
    n = int(round(duration / ts))
    if 1.0 / (1.0 / ts) != ts:
        raise ValueError(f'command period {ts!r} does not survive command_rate_hz = 1/Ts')
    if domain_id is None:
        domain_id = default_domain_id()
    record = recorder_available() if record is None else record
    if stage == 'emulator' and mode != 'realtime':
        raise ValueError('the emulator stage runs in real time only (mode realtime)')
    values = graph_values('lab' if stage_params.sensor else 'paper', mode, trajectory,
                          controller, stage_params)
    # trajectory_generator, adaptive_dither_pid and the recorder or this process hear t_0
    values['dahl_plant'].update({'max_steps': n, 'start_subscribers': 3,
                                 'start.reference': 4, 'start.dither_amplitude': 2,
                                 'start.applied_command': 1})
    values = with_stage(values, stage)
    stage_node = BRIDGE if stage == 'emulator' else 'dahl_plant'
    workdir = Path(tempfile.mkdtemp(prefix='piezo-ros-run-')) if workdir is None else workdir
    bag = workdir / 'bag'
    if record:
        values[RECORDER] = {'output': str(bag), 'diagnostics_period_s': RECORDER_REPORT_S,
                            'topics': ['/' + t.name for t in (
                                tp.STATE, tp.REFERENCE, tp.APPLIED_COMMAND,
                                tp.DITHER_AMPLITUDE)]}
    timeout = 60.0 + 0.02 * n if timeout is None else timeout
    collector = Collector(n, ts, domain_id, series=not record,
                          amplitude=controller.adaptive_on, stage_node=stage_node)
    graph = Graph(values, ros_env(domain_id), workdir=workdir, composed=composed).start()
    t0 = time.monotonic()
    try:
        deadline = t0 + timeout
        while not collector.complete():
            collector.subscribe_state_when_matched()
            if not graph.alive():
                raise GraphFailed('node exited: ' + ', '.join(graph.failed()) + '\n'
                                  + '\n'.join(graph.log_tail(p.name, 5) for p in graph.procs))
            if time.monotonic() > deadline:
                raise GraphFailed(f'run incomplete after {timeout:g} s; plant: '
                                  f'{collector.plant_diag}')
            time.sleep(0.02)
        if record:  # the recorder may lag a fast lockstep run: wait until it has taken every
            # period of its three per-period topics (its per-topic sample counts: points of
            # their sample blocks) and its total has
            # stopped growing (two reports alike: the references, several periods per
            # message, run lookahead periods past the end), then it flushes on SIGINT
            per_period = ['/' + t.name for t in (tp.STATE, tp.APPLIED_COMMAND,
                                                 tp.DITHER_AMPLITUDE)]
            catch_up = time.monotonic() + 30.0
            while time.monotonic() < catch_up and graph.alive():
                r, by = collector.recorder_reports, collector.recorder_points
                if (len(r) >= 2 and r[-1] == r[-2]
                        and all(by.get(t, 0) >= n for t in per_period)):
                    break
                time.sleep(0.05)
    finally:
        codes = graph.stop()
        collector.close()
    hung = graph.teardown_hangs()  # stopped, then hung in Fast DDS teardown: data complete
    if hung:
        print(f'piezo-lab: warning: middleware teardown hung in {", ".join(hung)} after the '
              f'run (exit statuses {[codes[h] for h in hung]}); the run is complete',
              file=sys.stderr, flush=True)
    bad = {k: c for k, c in codes.items() if c != 0 and k not in hung}
    if bad:
        raise GraphFailed(f'unclean node exits: {bad}')
    out = _from_bag(bag, n, ts) if record else _from_collector(collector.data, n, controller)
    if not controller.adaptive_on:
        out['a'], out['e_t'] = np.zeros((n, 2)), np.zeros((n, 2))
        out['a_eff'] = np.full((n, 2), controller.constant_amplitude())
    diag = collector.plant_diag
    wall = float(diag.get('run_wall_time_s', 'nan'))
    counters = dict(steps=n, periods_stepped=int(diag.get('period_index', -1)),
                    dac_clips=int(diag.get('dac_clips', 0)),
                    adc_clips=int(diag.get('adc_clips', 0)),
                    refused_commands=int(diag.get('stage_refused_commands', 0)),
                    lockstep_faults=int(diag.get('lockstep_faults', 0)),
                    lockstep_ack_wait_s=float(diag.get('lockstep_ack_wait_s', 0.0)),
                    wall_time_s=wall, steps_per_s=n / wall if wall > 0 else float('nan'),
                    recorded=bool(record), teardown_hangs=hung, mode=mode, stage=stage,
                    **{k: int(diag[k]) for k in ('deadline_misses', 'input_misses',
                                                 'watchdog_trips', 'lost_periods',
                                                 'connection_faults', 'device_underruns')
                       if k in diag})
    if counters['lockstep_faults'] and not allow_lockstep_faults:
        raise GraphFailed(f'{counters["lockstep_faults"]} lockstep fault(s): a command missed '
                          'its period and the plant held the last one; not a valid run')
    return RunResult(t=np.arange(n) * ts, x=np.full((n, 2), np.nan), counters=counters,
                     bag=bag if record else None, **out)
