"""The node graph as separate processes: start, watch, stop (``piezo-lab up``, ROS engine).

:class:`Graph` writes one ``--params-file`` YAML for the whole graph (node name ->
parameters, from :func:`piezo_controllers.parameters.graph_values`), starts each executable
of the graph (the four nodes, plus ``bag_recorder`` when asked and installed) as its own
process with the given ROS environment, and stops them with SIGINT, then SIGTERM, then SIGKILL
after a grace period each, reporting every exit status.

``piezo-lab up`` (:func:`cmd_up`) runs a graph until Ctrl-C or SIGTERM and prints, every few
seconds, each node's process state and its /diagnostics (rate, deadline misses, ...).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

from piezo_controllers.nodes import NODES  # executables (= node names), in start order

RECORDER = 'bag_recorder'
COMPOSED = 'composed_graph'
PLANT = 'dahl_plant'
"""The simulated stage: a process of its own also in a composed graph (its fast loop)."""
EMULATOR = 'gcs_emulator'
"""The GCS controller emulator (not a ROS node: its values are its command-line options)."""
BRIDGE = 'gcs_bridge'
LIVE_VIEW = 'live_view'
"""The Foxglove live view (``piezo-lab up --live``; a ROS node of ``piezo_lab``)."""
STAGES = ('sim', 'emulator')
"""``sim``: ``dahl_plant`` is the stage; ``emulator``: ``gcs_emulator`` + ``gcs_bridge``."""
"""Executable running several of the nodes in one process (``Graph(composed=True)``)."""


DEFAULT_DOMAIN_ID = 200
"""ROS_DOMAIN_ID of the ros engine's graphs when neither the caller nor $PIEZO_ROS_DOMAIN_ID
gives one (the main job's concurrent graphs take this and the next ids); outside the test
suite's 20-59."""


def default_domain_id() -> int:
    """$PIEZO_ROS_DOMAIN_ID, else :data:`DEFAULT_DOMAIN_ID`."""
    return int(os.environ.get('PIEZO_ROS_DOMAIN_ID', DEFAULT_DOMAIN_ID))


def executable(name: str) -> str:
    """Path of a console script: next to this Python first, then on PATH."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f'executable {name!r} not found (run ./lab env)')
    return found


def recorder_available() -> bool:
    """True if the ``bag_recorder`` executable and its module are installed."""
    try:
        executable(RECORDER)
    except FileNotFoundError:
        return False
    import importlib.util
    return importlib.util.find_spec('piezo_msgs_py.recorder_node') is not None


def ros_env(domain_id: int | None = None, base: dict | None = None) -> dict[str, str]:
    """Environment for the graph's processes: localhost discovery, ament prefix, numba cache,
    the graph's Fast DDS profile (``ros_util.fastdds_profile``)."""
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    prefix = str(Path(sys.executable).parent.parent)
    if prefix not in env.get('AMENT_PREFIX_PATH', '').split(':'):
        env['AMENT_PREFIX_PATH'] = ':'.join(p for p in (prefix, env.get('AMENT_PREFIX_PATH'))
                                            if p)
    env.setdefault('NUMBA_CACHE_DIR', str(Path(prefix) / 'numba-cache'))
    env['PYTHONUNBUFFERED'] = '1'
    from piezo_msgs_py.ros_util import use_graph_profile
    return use_graph_profile(env)


@dataclass
class Proc:
    """One process of the graph."""

    name: str
    popen: subprocess.Popen
    log: Path
    returncode: int | None = None
    output: str | None = None  # a restarted recorder's new bag directory
    args: tuple[str, ...] = ()  # arguments before --ros-args (composed_graph's --nodes)

    def nodes(self) -> list[str]:
        """Names of the nodes this process runs (several for ``composed_graph``)."""
        if self.name == COMPOSED and '--nodes' in self.args:
            return self.args[self.args.index('--nodes') + 1].split(',')
        return [self.name]

    def state(self) -> str:
        """'running' or 'exited N'."""
        rc = self.popen.poll()
        return 'running' if rc is None else f'exited {rc}'


@dataclass
class Graph:
    """The graph's processes.

    Parameters
    ----------
    values : node name -> parameter values (written to one params YAML); a node starts if
        it has an entry (``bag_recorder`` included)
    env : environment of every process (see :func:`ros_env`)
    workdir : directory for the YAML and the logs (default: a new temporary directory)
    composed : True: the controllers run in one ``composed_graph`` process (one executor);
        the stage (``dahl_plant`` or ``gcs_bridge``), the recorder and the live view keep
        processes of their own, so the stage's fast loop shares its GIL with no callback of
        theirs; False: one process per node
    """

    values: dict[str, dict[str, Any]]
    env: dict[str, str]
    workdir: Path | None = None
    composed: bool = False
    procs: list[Proc] = field(default_factory=list)

    def start(self) -> 'Graph':
        """Start every process (returns at once; the plant waits for its subscribers)."""
        from piezo_controllers.parameters import graph_yaml
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix='piezo-graph-'))
        self.workdir.mkdir(parents=True, exist_ok=True)
        params = self.workdir / 'graph.yaml'
        params.write_text(graph_yaml({n: v for n, v in self.values.items() if n != EMULATOR}))
        nodes = [n for n in NODES if n in self.values]
        controllers = [n for n in nodes if n != PLANT]
        starts: list[tuple[str, tuple[str, ...]]] = (
            [(n, ()) for n in nodes if n == PLANT]
            + [(COMPOSED, ('--nodes', ','.join(controllers)))]
            if self.composed and controllers else [(n, ()) for n in nodes])
        starts = [(BRIDGE, ())] * (BRIDGE in self.values) + starts
        starts += [(RECORDER, ())] if RECORDER in self.values else []
        starts += [(LIVE_VIEW, ())] if LIVE_VIEW in self.values else []
        if EMULATOR in self.values:
            opts = [f'--{k.replace("_", "-")}={v}' for k, v in self.values[EMULATOR].items()]
            self._launch(EMULATOR, [executable(EMULATOR), *opts], ())
        for name, args in starts:
            cmd = [executable(name), *args, '--ros-args', '--params-file', str(params)]
            self._launch(name, cmd, args)
        return self

    def _launch(self, name: str, cmd: list[str], args: tuple[str, ...]) -> None:
        log = self.workdir / f'{name}.log'
        with open(log, 'wb') as fh:
            popen = subprocess.Popen(cmd, env=self.env, stdout=fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs.append(Proc(name, popen, log, args=args))

    def restart(self, name: str) -> Proc:
        """Start process ``name`` again with the same parameters (after it died or was
        killed); its log is appended to. Returns the new Proc.

        A restarted ``bag_recorder`` cannot reopen its bag (the killed one is closed as far as
        its last flush): it records into ``<output>_restart<N>``, the first N not taken.
        """
        old = next(p for p in self.procs if p.name == name)
        if old.popen.poll() is None:
            old.popen.kill()
            old.popen.wait()
        cmd = ([executable(name), *[f'--{k.replace("_", "-")}={v}'
                                    for k, v in self.values[name].items()]]
               if name == EMULATOR else
               [executable(name), *old.args, '--ros-args', '--params-file',
                str(self.workdir / 'graph.yaml')])
        output = self.values.get(name, {}).get('output') if name == RECORDER else None
        if output:
            n = 1
            while Path(f'{output}_restart{n}').exists():
                n += 1
            cmd += ['-p', f'output:={output}_restart{n}']
        with open(old.log, 'ab') as fh:
            popen = subprocess.Popen(cmd, env=self.env, stdout=fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        new = Proc(name, popen, old.log, output=f'{output}_restart{n}' if output else None,
                   args=old.args)
        self.procs[self.procs.index(old)] = new
        return new

    def alive(self) -> bool:
        """True while every process runs."""
        return all(p.popen.poll() is None for p in self.procs)

    def failed(self) -> list[str]:
        """Names and statuses of processes that have exited."""
        return [f'{p.name} ({p.state()})' for p in self.procs if p.popen.poll() is not None]

    def log_tail(self, name: str, lines: int = 20) -> str:
        """The last lines of a process's combined output."""
        for p in self.procs:
            if p.name == name and p.log.exists():
                return '\n'.join(p.log.read_text(errors='replace').splitlines()[-lines:])
        return ''

    def stop(self, grace: float = 5.0) -> dict[str, int]:
        """SIGINT every process, then SIGTERM, then SIGKILL; return name -> exit status."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            running = [p for p in self.procs if p.popen.poll() is None]
            if not running:
                break
            for p in running:
                try:
                    p.popen.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            for p in running:
                try:
                    p.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for p in self.procs:
            p.returncode = p.popen.wait()
        return {p.name: p.returncode for p in self.procs}

    def teardown_hangs(self) -> list[str]:
        """Processes that exited non-zero after their own stop work was done, hung in the
        middleware's teardown (their log holds the stack dump of
        ``runner.bounded_teardown``): the data they made are complete."""
        from piezo_msgs_py.runner import TEARDOWN_HANG_MARK
        return [p.name for p in self.procs if p.returncode not in (None, 0) and p.log.exists()
                and TEARDOWN_HANG_MARK in p.log.read_text(errors='replace')]

    def __enter__(self) -> 'Graph':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# piezo-lab up ------------------------------------------------------------------------------

def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for an emulator)."""
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def with_stage(values: dict[str, dict[str, Any]], stage: str,
               port: int | None = None) -> dict[str, dict[str, Any]]:
    """The graph's values with ``stage`` as its stage: ``sim`` leaves ``dahl_plant``;
    ``emulator`` puts ``gcs_emulator`` (on ``port``, default a free one; the plant's profile
    and sensor seed) and ``gcs_bridge`` (the plant's contract parameters) in its place."""
    if stage not in STAGES:
        raise ValueError(f'stage must be one of {STAGES}, got {stage!r}')
    if stage == 'sim':
        return values
    from piezo_gcs.parameters import bridge_values
    values = dict(values)
    plant = values.pop(PLANT)
    port = free_port() if port is None else port
    values[BRIDGE] = bridge_values(plant, port=port)
    values[EMULATOR] = {'port': port, 'profile': plant.get('profile', 'paper'),
                        'seed': int(plant.get('sensor.seed', 1))}
    return values


def with_live_view(values: dict[str, dict[str, Any]], port: int,
                   host: str = '127.0.0.1') -> str | None:
    """Add ``live_view`` (on ``host:port``, at the stage's command rate) to the graph's values;
    the stage then waits for its state and reference subscriptions too, as for the recorder's
    (the viewer's must not stand in for a controller's at the start gate). Returns an error
    line if the port is taken (nothing added)."""
    from .live_server import port_free
    if not port_free(host, port):
        return (f'--live-port {port} on {host} is already in use (another live view or '
                'foxglove_bridge?); choose another with --live-port')
    stage = values.get(PLANT, values.get(BRIDGE))
    rate = float(stage.get('command_rate_hz', 1000.0)) if stage else 1000.0
    if stage is not None:
        stage['start_subscribers'] = int(stage.get('start_subscribers', 2)) + 1
        stage['start.reference'] = int(stage.get('start.reference', 3)) + 1
    values[LIVE_VIEW] = {'host': host, 'port': int(port), 'command_rate_hz': rate}
    return None


def layout_path() -> str:
    """The shipped Foxglove layout: in the checkout, else under the install's share/."""
    from .layout import LAYOUT_FILE
    if LAYOUT_FILE.exists():
        return str(LAYOUT_FILE)
    return str(Path(sys.prefix) / 'share' / 'piezo_lab' / 'layouts' / LAYOUT_FILE.name)


def status_line(name: str, proc_state: str, diag: dict[str, str] | None) -> str:
    """One line of ``piezo-lab up``'s status table."""
    if not diag:
        return f'  {name:26s} {proc_state:10s} (no diagnostics yet)'
    keys = ('rate_hz', 'periods', 'realtime_factor', 'deadline_misses', 'input_misses',
            'late_periods', 'skipped_periods', 'watchdog_trips', 'lockstep_faults',
            'clipped_commands', 'refused_inputs', 'parameter_refusals', 'connected',
            'lost_periods', 'connection_faults', 'last_device_error')
    vals = ' '.join(f'{k}={diag[k]}' for k in keys if k in diag)
    return f'  {name:26s} {proc_state:10s} {vals}'


def cmd_up(args) -> int:
    """``piezo-lab up``: run the graph until Ctrl-C or SIGTERM; exit 0 after a clean stop."""
    from piezo_controllers.parameters import graph_values
    stop = threading.Event()

    def _on_signal(signum, frame) -> None:
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stage = getattr(args, 'stage', 'sim')
        if stage == 'emulator' and args.mode != 'realtime':
            print('piezo-lab up: error: --stage emulator runs in real time only (a '
                  'controller keeps its own time): drop --mode lockstep', file=sys.stderr)
            return 2
        values = with_stage(graph_values(args.profile, args.mode), stage,
                            getattr(args, 'port', None))
        env = ros_env(args.domain_id)
        if args.record:
            if not recorder_available():
                print('piezo-lab up: error: bag_recorder is not installed', file=sys.stderr)
                return 2
            values[RECORDER] = {'output': str(Path(args.record).resolve())}
        if getattr(args, 'live', False):
            error = with_live_view(values, args.live_port)
            if error:
                print(f'piezo-lab up: error: {error}', file=sys.stderr)
                return 2
        graph = Graph(values, env, composed=getattr(args, 'composed', False)).start()
        print(f'piezo-lab up: profile {args.profile}, mode {args.mode}, stage {stage}, '
              f'ROS_DOMAIN_ID '
              f'{env.get("ROS_DOMAIN_ID", "0")}, logs in {graph.workdir}; Ctrl-C stops',
              flush=True)
        if LIVE_VIEW in values:
            lv = values[LIVE_VIEW]
            print(f'piezo-lab up: live view on ws://{lv["host"]}:{lv["port"]} (Foxglove app: '
                  'Open connection, Foxglove WebSocket; layout: '
                  f'{layout_path()})', flush=True)
        from .listener import GraphListener  # keeps the last /diagnostics of each node
        watcher = GraphListener('piezo_lab_up', int(env['ROS_DOMAIN_ID'])
                                if env.get('ROS_DOMAIN_ID') else None, diagnostics_depth=None)
        from piezo_msgs_py.ros_util import restart_delay
        delay = restart_delay(env)
        due: dict[str, float] = {}  # dead process -> when to start it again
        try:
            next_print = time.monotonic() + 1.0
            while not stop.is_set():
                stop.wait(0.2)
                if time.monotonic() >= next_print and not stop.is_set():
                    next_print += args.status_period
                    print(time.strftime('%H:%M:%S'), flush=True)
                    for p in graph.procs:
                        if p.name == EMULATOR:  # a TCP server, not a ROS node
                            print(f'  {p.name:26s} {p.state():10s} GCS controller on '
                                  f'127.0.0.1:{values[EMULATOR]["port"]} (see gcs_bridge)',
                                  flush=True)
                            continue
                        for name in p.nodes():
                            print(status_line(name, p.state(), watcher.status(name)),
                                  flush=True)
                if not graph.alive() and getattr(args, 'restart', False):
                    now = time.monotonic()
                    for p in [p for p in graph.procs if p.popen.poll() is not None]:
                        if p.name not in due:
                            due[p.name] = now + delay
                            print(f'piezo-lab up: {p.name} {p.state()}; restarting it in '
                                  f'{delay:g} s (after its DDS participant lease)', flush=True)
                        elif now >= due[p.name]:
                            del due[p.name]
                            new = graph.restart(p.name)
                            print(f'piezo-lab up: {p.name} restarted', flush=True)
                            if new.output:
                                print(f'piezo-lab up: {p.name} now records into {new.output}',
                                      flush=True)
                    continue
                if not graph.alive() and not args.keep_going:
                    print(f'piezo-lab up: stopping, exited: {", ".join(graph.failed())}',
                          flush=True)
                    break
        finally:
            watcher.close()
            codes = graph.stop()
        print('piezo-lab up: stopped; exit statuses: '
              + ', '.join(f'{n}={c}' for n, c in codes.items()), flush=True)
        hung = graph.teardown_hangs()  # as the ros engine and the fault suite count them
        if hung:
            print(f'piezo-lab up: {", ".join(hung)} stopped, then hung in the middleware\'s '
                  'teardown and ended itself (its stack is in its log): what it made is '
                  'complete', flush=True)
        return 0 if all(c == 0 or n in hung for n, c in codes.items()) else 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def add_up_parser(sub, profiles) -> None:
    """Add the ``up`` subcommand to ``piezo-lab``'s subparsers."""
    import argparse
    u = sub.add_parser('up', help='start the node graph (separate processes) until Ctrl-C',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Start dahl_plant, trajectory_generator, '
                                   'adaptive_dither_pid and inverse_dahl_feedforward (and '
                                   "bag_recorder with --record) with the profile's "
                                   'parameters; print their state; stop all on Ctrl-C or '
                                   'SIGTERM.')
    u.add_argument('--profile', choices=profiles, default='paper', help='parameter profile')
    u.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime',
                   help='realtime: 1 kHz wall clock; lockstep: as fast as the graph computes')
    u.add_argument('--domain-id', type=int, default=None,
                   help="ROS_DOMAIN_ID of the graph (default: the environment's)")
    u.add_argument('--stage', choices=STAGES, default='sim',
                   help='sim: the simulated stage dahl_plant; emulator: gcs_emulator (a GCS '
                        'controller around the same model, on 127.0.0.1:--port) driven through '
                        'gcs_bridge')
    u.add_argument('--port', type=int, default=50000, help='the emulator\'s TCP port')
    u.add_argument('--record', default=None, help='record a bag to this path (bag_recorder)')
    u.add_argument('--live', action='store_true',
                   help='also start live_view: the graph served to the Foxglove app over its '
                        'WebSocket protocol on 127.0.0.1:--live-port (50 samples/s, the '
                        'tracking error per axis, /diagnostics)')
    u.add_argument('--live-port', type=int, default=8765,
                   help="the live view's WebSocket port")
    u.add_argument('--status-period', type=float, default=2.0, help='seconds between status')
    u.add_argument('--composed', action='store_true',
                   help='run the three controllers in one composed_graph process (one '
                        'executor, fewer processes and messages between them stay inside '
                        'it); the stage and the recorder keep processes of their own')
    u.add_argument('--keep-going', action='store_true',
                   help='keep the others running when a process exits')
    u.add_argument('--restart', action='store_true',
                   help='restart a process that exits (or is killed) by itself, and say so, '
                        'once its DDS participant lease has run out (3.5 s with the graph\'s '
                        'Fast DDS profile); the graph resumes on its own (the nodes follow a '
                        'restarted plant\'s new time line after 5 periods)')
    u.set_defaults(func=cmd_up)
