"""Jazzy's own ``ros2`` and ``launch`` against a colcon build of ``src/`` (issue 11).

ros2cli and launch are not on PyPI, so nothing else in the suite runs them. The tarballs in
``../shared/ros2-jazzy-tools`` (beside the checkout; commits in its ``SOURCES``) are their
jazzy branches, and its ``install VENV`` script installs them. This module owns the
environment it installs them into: a virtual environment in a temporary directory whose
``.pth`` file puts the project's ``.venv`` site-packages (the ROS 2 Jazzy wheels: rclpy, the
messages, colcon) on the path, so nothing is installed into ``.venv`` and the suite's own
packages come only from the install tree. Then, as on a lab PC with ROS 2 Jazzy:

- ``colcon build --symlink-install`` of ``src/`` into a temporary install tree, whose
  ``setup.bash`` is sourced (the environment is taken from it);
- every launch file loads (``ros2 launch PKG FILE --show-args``), and ``ros2 launch
  piezo_controllers lab.launch.py`` runs for both profiles, both modes and the recorder on and
  off (each pair of them at least once) and composed once: every expected node is listed by
  ``ros2 node list``, the plant starts period 0 with the profile's parameter file, and Ctrl-C
  (SIGINT to the launch's process group, as a terminal sends it) stops every process within
  10 s with status 0 and no traceback;
- ``ros2 run`` of every executable of the install tree: the node appears, Ctrl-C stops it
  cleanly; ``piezo-lab --help`` answers;
- ``ros2 param list/describe/dump/set`` on every live parameter of every node, enumerated from
  the live node: both ends of the advertised range are accepted (written without a decimal
  point, e.g. ``5e-05``, which the CLI sends as a STRING: the scientific-notation case), unless
  the refusal names a parameter that the descriptor's additional constraints name (then the
  middle of the range is tried too); a value outside is refused with a reason and changes
  nothing (the dump after the probes); the stored value is a double; a read-only parameter
  refuses a set saying so; the issue's ``ros2 param set ... amplitude 5e-05`` and ``get``
  through the ``ros2`` executable;
- every rate-dependent node starts with its defaults at the lowest, a middle and the highest
  ``command_rate_hz`` its descriptor allows, with rate-derived defaults and ranges (``get``,
  ``describe``).

The ``ros2 param`` calls run through ros2cli's own entry point (``ros2cli.cli.main``, what the
``ros2`` script calls) in a few long-lived driver processes, one command after another, so that
about two hundred calls do not each pay a Python start; the issue's own example also runs as
the ``ros2`` executable. The standalone nodes' domains have a ros2 daemon (``ros2 daemon
start``/``stop``), as ros2 would start by itself; elsewhere ``--no-daemon``. Each graph has its own
ROS_DOMAIN_ID in 200-228 (one with no node on it when taken: another session's graph was once
seen on one) and localhost discovery. Skipped, with the reason, where
``../shared/ros2-jazzy-tools`` is absent.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import contextlib
import decimal
import json
import os
from pathlib import Path
import queue
import re
import signal
import subprocess
import sys
import sysconfig
import threading
import time
import warnings

import pytest
import yaml

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
TOOLS = ROOT.parent / 'shared' / 'ros2-jazzy-tools'
PACKAGES = ('piezo_msgs_py', 'piezo_stage_sim', 'piezo_controllers', 'piezo_lab', 'piezo_gcs')
NODE_EXECUTABLES = {'dahl_plant': 'piezo_stage_sim',
                    'trajectory_generator': 'piezo_controllers',
                    'adaptive_dither_pid': 'piezo_controllers',
                    'inverse_dahl_feedforward': 'piezo_controllers',
                    'bag_recorder': 'piezo_msgs_py',
                    'gcs_bridge': 'piezo_gcs',
                    'live_view': 'piezo_lab'}
"""Executables that are one node each (named as the executable), with their package."""
GRAPH = ('/dahl_plant', '/trajectory_generator', '/adaptive_dither_pid',
         '/inverse_dahl_feedforward')
RATED = ('dahl_plant', 'trajectory_generator', 'adaptive_dither_pid',
         'inverse_dahl_feedforward')
"""The nodes with a ``command_rate_hz`` parameter."""
STOP_LIMIT_S = 10.0
CHUNK_COMMANDS = 20
DRIVERS = 12
CALL_LIMIT_S = 60.0
"""The parameter probes run in chunks of about this many commands, this many driver
processes at a time: a call is mostly waiting for discovery (about 1-3 s wall, 0.07 s CPU
here), so they overlap well."""
APPEAR_LIMIT_S = 120.0
"""Generous: a busy 2-core machine with other graphs running (polled, not slept)."""
DAEMON_STOP_LIMIT_S = 30.0
"""``ros2 daemon stop`` returns in about a second; one that has not after this long waits
for a daemon hung in its teardown (:meth:`Jazzy.stop_daemon`)."""

_DOMAINS = iter(range(200, 229))
"""Graphs' domains; 229 is for commands that start no node (--show-args, --help)."""


PTH = '''import os, sys; exec({code!r})
'''
PTH_CODE = '''import glob
base = {base!r}
sp = {site!r}
if not os.environ.get('_ROS_WHEELS_BOOTSTRAP_COMPLETE'):
    # what the wheels' own bootstrap does, with the project's prefix (it would use ours)
    parts = [os.path.join(base, 'lib')] + sorted(glob.glob(os.path.join(sp, 'ros_*.libs')))
    old = [p for p in os.environ.get('LD_LIBRARY_PATH', '').split(os.pathsep) if p]
    env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(parts + old),
               _ROS_WHEELS_BOOTSTRAP_COMPLETE='1')
    os.execve(sys.executable, sys.orig_argv, env)
sys.path.append(sp)  # its .pth files (the suite's editable installs) are not processed
'''
DRIVER_EXIT_S = 10.0
"""How long a driver that answered every command is given to exit by itself [s]."""
DRIVER = '''"""Run ros2cli commands (JSON list of argv lists on stdin) in this process, one after
another, through ros2cli's own entry point; print one JSON result per command."""
import contextlib, io, json, sys, time
from ros2cli.cli import main
for argv in json.load(sys.stdin):
    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv=argv)
        except SystemExit as exc:
            rc = exc.code
    print(json.dumps({'argv': argv, 'rc': rc if rc is None or isinstance(rc, int) else str(rc),
                      'stdout': out.getvalue(), 'stderr': err.getvalue(),
                      'seconds': time.monotonic() - t0}), flush=True)
'''


class Proc:
    """A process in its own process group (a terminal's job), output in a log file."""

    def __init__(self, argv: list[str], env: dict, log: Path, cwd: Path) -> None:
        self.argv = argv
        self.log = log
        self._out = open(log, 'wb')
        self.popen = subprocess.Popen(argv, env=env, cwd=cwd, stdout=self._out,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True)
        self.stopped: tuple[int | None, float] | None = None

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.log.read_text(errors='replace')

    def alive(self) -> bool:
        return self.popen.poll() is None

    def ctrl_c(self, limit: float = STOP_LIMIT_S) -> tuple[int | None, float]:
        """SIGINT to the process group (Ctrl-C); (exit status or None if it had to be
        killed after ``limit`` s, seconds taken)."""
        t0 = time.monotonic()
        if self.alive():
            try:
                os.killpg(self.popen.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        try:
            rc = self.popen.wait(limit)
        except subprocess.TimeoutExpired:
            rc = None
        elapsed = time.monotonic() - t0
        self.kill()
        self.stopped = (rc, elapsed)
        return self.stopped

    def kill(self) -> None:
        """SIGKILL whatever is left of the process group."""
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.popen.wait(5)
        except subprocess.TimeoutExpired:
            pass
        self._out.close()


class Jazzy:
    """The tools' environment: venv, install tree, sourced environment, process helpers."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.venv = tmp / 'venv'
        self.install = tmp / 'install'
        self.env: dict[str, str] = {}
        self.procs: list[Proc] = []
        self.driver = tmp / 'ros2cli_driver.py'
        self.ros2_exe = str(self.venv / 'bin' / 'ros2')
        self.busy: dict[int, set[str]] = {}  # domains skipped: another graph was on them
        self.pool = ThreadPoolExecutor(1)  # work that overlaps other tests (rate_cases)
        self.background: dict = {}

    # set-up ------------------------------------------------------------------------------

    def create(self) -> None:
        t0 = time.monotonic()
        base = os.environ.copy()
        for key in ('PYTHONPATH', 'VIRTUAL_ENV', 'AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH',
                    'ROS_DOMAIN_ID', 'PYTHONHOME'):
            base.pop(key, None)
        project_bin = str(Path(sys.prefix) / 'bin')
        path = [p for p in base.get('PATH', '').split(os.pathsep) if p and p != project_bin]
        base['PATH'] = os.pathsep.join([str(self.venv / 'bin'), *path])
        subprocess.run([sys.executable, '-m', 'venv', '--without-pip', str(self.venv)],
                       check=True, env=base, timeout=120)
        site = Path(subprocess.run(
            [str(self.venv / 'bin' / 'python'), '-I', '-c',
             'import sysconfig; print(sysconfig.get_paths()["purelib"])'],
            check=True, capture_output=True, text=True, env=base).stdout.strip())
        code = PTH_CODE.format(base=sys.prefix, site=sysconfig.get_paths()['purelib'])
        (site / 'zz_project_venv.pth').write_text(PTH.format(code=code))
        # through bash: CI's copy of ../shared has no write bits, and may lack exec bits too
        res = subprocess.run(['bash', str(TOOLS / 'install'), str(self.venv)], env=base,
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f'{TOOLS}/install failed:\n{res.stdout}\n{res.stderr}'
        self.setup_s = time.monotonic() - t0
        res = subprocess.run(
            [str(self.venv / 'bin' / 'python'), '-c',
             'import sys; from colcon_core.command import main; sys.exit(main())',
             '--log-base', str(self.tmp / 'log'), 'build', '--symlink-install',
             '--base-paths', str(ROOT / 'src'), '--build-base', str(self.tmp / 'build'),
             '--install-base', str(self.install)],
            cwd=self.tmp, env=base, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f'colcon build failed:\n{res.stdout}\n{res.stderr}'
        # what a ROS install provides: the tools' prefix and the wheels' (rclpy, messages)
        base['AMENT_PREFIX_PATH'] = os.pathsep.join([str(self.venv), sys.prefix])
        dump = subprocess.run(['bash', '-c', 'source "$1/setup.bash" && env -0', 'setup',
                               str(self.install)], env=base, capture_output=True,
                              check=True, timeout=120).stdout
        env = dict(item.split('=', 1) for item in dump.decode().split('\0') if '=' in item)
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                   MPLBACKEND='Agg', NUMBA_CACHE_DIR=str(self.tmp / 'numba-cache'),
                   ROS_LOG_DIR=str(self.tmp / 'ros-log'))
        self.env = env
        self.driver.write_text(DRIVER)
        self.build_s = time.monotonic() - t0 - self.setup_s

    def close(self) -> None:
        self.pool.shutdown(wait=True)  # its own processes are stopped by then
        for proc in self.procs:
            if proc.alive():
                proc.ctrl_c(5.0)
            else:
                proc.kill()
        # a ros2 daemon is never asked for (--no-daemon), but none of ours may outlive us
        mine = str(self.venv / 'bin' / 'python')
        for pid in os.listdir('/proc'):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            except OSError:
                continue
            if cmd and cmd[0].decode(errors='replace') == mine:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass

    # helpers -----------------------------------------------------------------------------

    def domains(self, n: int) -> list[int]:
        """``n`` ROS_DOMAIN_IDs of this module's range (200-229), one per graph, each with no
        node on it now (another session's graph on one was seen here: it is skipped)."""
        free: list[int] = []
        while len(free) < n:
            batch = []
            for _ in range(n - len(free)):
                d = next(_DOMAINS, None)
                assert d is not None, ('not enough free ROS_DOMAIN_IDs in 200-229; in use by '
                                       f'other graphs: {self.busy}')
                batch.append(d)
            with ThreadPoolExecutor(len(batch)) as pool:
                found = list(pool.map(lambda d: self.nodes(d, spin=1.5), batch))
            for d, nodes in zip(batch, found):
                if nodes:
                    self.busy[d] = nodes
                else:
                    free.append(d)
        return free

    def env_for(self, domain: int) -> dict[str, str]:
        return dict(self.env, ROS_DOMAIN_ID=str(domain))

    def ros2(self, args: list[str], domain: int, timeout: float = 120.0, cwd=None):
        """The ``ros2`` executable, to completion; Fast DDS's own log lines, which its C++
        writes to the same stdout, moved to stderr (:func:`split_middleware_log`)."""
        res = subprocess.run([self.ros2_exe, *args], env=self.env_for(domain),
                             cwd=cwd or self.tmp,
                             capture_output=True, text=True, timeout=timeout)
        res.stdout, logged = split_middleware_log(res.stdout)
        res.stderr = logged + res.stderr
        return res

    def stop_daemon(self, domain: int, limit: float = DAEMON_STOP_LIMIT_S) -> str:
        """``ros2 daemon stop`` on ``domain``; '' when it stopped. A daemon is an rclpy node:
        rarely its teardown never returns (the hang of ``runner.bounded_teardown``, inside
        rclpy's C++ with the GIL held, so its XML-RPC server does not answer either), and
        ``ros2 daemon stop`` then waits for it without end. After ``limit`` s that daemon (its
        command line names the domain) is killed, and what happened is returned."""
        try:
            self.ros2(['daemon', 'stop'], domain, timeout=limit)
            return ''
        except subprocess.TimeoutExpired:
            pass
        killed = kill_daemons(domain)
        return (f'domain {domain}: ros2 daemon stop had not returned after {limit:g} s; '
                f'killed the daemon {killed}')

    def start(self, args: list[str], domain: int, name: str, cwd: Path | None = None) -> Proc:
        """``ros2 ARGS`` in the background (its own process group)."""
        cwd = cwd or self.tmp / f'cwd-{name}'
        cwd.mkdir(parents=True, exist_ok=True)
        proc = Proc([self.ros2_exe, *args], self.env_for(domain), self.tmp / f'{name}.log',
                    cwd)
        self.procs.append(proc)
        return proc

    def cli(self, domain: int, commands: list[list[str]]) -> list:
        """ros2cli commands (argv after ``ros2``) in one driver process; their results.

        A command that has not answered after ``CALL_LIMIT_S`` is run again in a new driver
        (at most twice): ros2cli waits for a service response without a timeout
        (``spin_until_future_complete``), and a response lost to the service-matching race
        of DDS (a reply sent before the server matched the client's reader) hangs it for
        good; seen under load here, about once in a few hundred calls.
        """
        results: list = []
        retries = 0
        while len(results) < len(commands):
            todo = commands[len(results):]
            driver = subprocess.Popen(
                [str(self.venv / 'bin' / 'python'), str(self.driver)], env=self.env_for(domain),
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, cwd=self.tmp, start_new_session=True)
            lines: queue.Queue = queue.Queue()
            threading.Thread(target=lambda lines=lines, driver=driver: [
                lines.put(x) for x in driver.stdout] + [lines.put(None)], daemon=True).start()
            errs: list[str] = []  # read meanwhile: a full stderr pipe must not stall its exit
            err_reader = threading.Thread(
                target=lambda errs=errs, driver=driver: errs.append(driver.stderr.read()),
                daemon=True)
            err_reader.start()
            driver.stdin.write(json.dumps(todo))
            driver.stdin.close()
            stuck = False
            while len(results) < len(commands):
                try:
                    line = lines.get(timeout=CALL_LIMIT_S)
                except queue.Empty:
                    stuck = True
                    break
                if line is None:
                    break
                if line.startswith('{'):
                    results.append(json.loads(line))
            # a driver that answered everything exits by itself (stdin is closed): it is
            # let finish, so Fast DDS removes its participant and shared-memory ports as a
            # normal exit does. SIGKILLed the moment it answered (as before), it could die
            # inside that teardown; a ros2 daemon then kept a stale graph for good (twice
            # 'Node not found' for a running node, 30 s long; ros2/ros2cli#582: processes
            # that did not exit cleanly, Fast DDS's shared memory, a daemon that stops
            # updating its node list). Only a stuck driver is killed.
            if not stuck:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    driver.wait(DRIVER_EXIT_S)
            if driver.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
            err_reader.join(10.0)
            err = ''.join(errs)
            if len(results) < len(commands):
                retries += 1
                assert stuck and retries <= 2, (
                    f'ros2 {" ".join(commands[len(results)])}: '
                    f'{"no answer in %s s" % CALL_LIMIT_S if stuck else "driver died"}\n'
                    f'{err[-3000:]}')
        return results

    def nodes(self, domain: int, spin: float = 3.0) -> set[str]:
        res = self.ros2(['node', 'list', '--no-daemon', '--spin-time', str(spin)], domain)
        return {line.strip() for line in res.stdout.splitlines() if line.startswith('/')}

    def wait_nodes(self, domain: int, expected, procs=(), limit: float = APPEAR_LIMIT_S):
        """Poll ``ros2 node list`` until one listing holds every expected node."""
        expected = set(expected)
        t0 = time.monotonic()
        seen: set[str] = set()
        while time.monotonic() - t0 < limit:
            dead = [p for p in procs if not p.alive()]
            assert not dead, 'exited before its nodes appeared:\n' + '\n'.join(
                f'{p.argv}: {p.popen.returncode}\n{p.output()[-3000:]}' for p in dead)
            seen = self.nodes(domain)
            foreign = seen - expected
            assert not foreign, (f'ROS_DOMAIN_ID {domain} is shared with another graph '
                                 f'(nodes {sorted(foreign)}): these tests need 200-229 alone')
            if expected <= seen:
                return seen
        raise AssertionError(f'nodes {sorted(expected - seen)} not listed within {limit} s '
                             f'(listed: {sorted(seen)})')


@pytest.fixture(scope='module')
def jazzy(tmp_path_factory):
    if not (TOOLS / 'install').is_file():
        pytest.skip(f'{TOOLS} is absent: no ROS 2 Jazzy ros2cli/launch to test with')
    j = Jazzy(tmp_path_factory.mktemp('jazzy'))
    try:
        j.create()
        yield j
    finally:
        j.close()


def _clean_exit(proc: Proc, what: str) -> str:
    """Ctrl-C; assert status 0 within the limit and no traceback; return the output."""
    rc, elapsed = proc.ctrl_c()
    out = proc.output()
    assert rc is not None, f'{what}: still running {STOP_LIMIT_S} s after Ctrl-C:\n{out[-4000:]}'
    assert rc == 0, f'{what}: exit status {rc} after Ctrl-C:\n{out[-4000:]}'
    assert elapsed <= STOP_LIMIT_S
    assert 'Traceback' not in out, f'{what}:\n{out[-6000:]}'
    return out


def _installed_executables(jazzy) -> dict[str, str]:
    return {exe.name: pkg for pkg in PACKAGES
            for exe in (jazzy.install / pkg / 'lib' / pkg).iterdir()
            if exe.is_file() and os.access(exe, os.X_OK)}


# launch --------------------------------------------------------------------------------------

def test_every_launch_file_loads_under_jazzy_launch(jazzy):
    """Any launch file, also one added later: Jazzy's launch loads it (the nested-list
    PathJoinSubstitution failed here, before anything started)."""
    files = sorted((jazzy.install / pkg / 'share' / pkg / 'launch' / f.name, pkg)
                   for pkg in PACKAGES for f in (ROOT / 'src' / pkg).glob('launch/*.py'))
    assert files, 'no launch files installed'
    domain = 229  # nothing starts: no graph, no discovery
    for path, pkg in files:
        assert path.exists(), f'{path.name} not installed by colcon'
        res = jazzy.ros2(['launch', pkg, path.name, '--show-args'], domain)
        assert res.returncode == 0 and 'Arguments' in res.stdout, res.stdout + res.stderr
        assert 'Caught exception' not in res.stdout + res.stderr, res.stdout + res.stderr


LAUNCH_CASES = [  # every pair of (profile, mode, record) at least once, composed once
    dict(profile='paper', mode='realtime', record='false', composed='false'),
    dict(profile='paper', mode='lockstep', record='true', composed='false'),
    dict(profile='lab', mode='realtime', record='true', composed='false'),
    dict(profile='lab', mode='lockstep', record='false', composed='false'),
    dict(profile='lab', mode='realtime', record='false', composed='true'),
]


@pytest.mark.parametrize('case', LAUNCH_CASES,
                         ids=['-'.join(f'{k}={v}' for k, v in c.items()) for c in LAUNCH_CASES])
def test_ros2_launch_lab_starts_the_graph_and_ctrl_c_stops_it(jazzy, case):
    domain, = jazzy.domains(1)
    name = 'launch-' + '-'.join(case.values())
    cwd = jazzy.tmp / name  # the recorder's bags/<timestamp> go here
    proc = jazzy.start(['launch', 'piezo_controllers', 'lab.launch.py',
                        *(f'{k}:={v}' for k, v in case.items())], domain, name, cwd)
    expected = set(GRAPH) | ({'/bag_recorder'} if case['record'] == 'true' else set())
    jazzy.wait_nodes(domain, expected, [proc])
    t0 = time.monotonic()
    while 'period 0' not in proc.output() and time.monotonic() - t0 < APPEAR_LIMIT_S:
        assert proc.alive(), proc.output()[-4000:]
        time.sleep(0.5)
    out = proc.output()
    assert 'period 0' in out, 'the plant never started:\n' + out[-4000:]
    # the profile's parameter files reached the nodes (the substitution the fix is about)
    assert re.search(rf"{case['mode']} plant, profile {case['profile']}, Ts", out), out[-4000:]
    share = {pkg: str(jazzy.install / pkg / 'share' / pkg / 'config' / f"{case['profile']}.yaml")
             for pkg in ('piezo_stage_sim', 'piezo_controllers')}
    for exe, pid in re.findall(r'\[INFO\] \[(\S+)-\d+\]: process started with pid \[(\d+)\]', out):
        argv = Path(f'/proc/{pid}/cmdline').read_bytes().decode().split('\0')
        files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']
        want = {'dahl_plant': [share['piezo_stage_sim']], 'bag_recorder': [],
                'composed_graph': [share['piezo_controllers']]}.get(
                    exe, [share['piezo_controllers']])
        assert [f for f in files if f.startswith(str(jazzy.install))] == want, (exe, argv)
    out = _clean_exit(proc, f'ros2 launch {case}')
    started = len(re.findall(r'process started with pid', out))
    cleanly = len(re.findall(r'process has finished cleanly', out))
    # composed: the stage and one composed_graph process of the three controllers
    assert started == cleanly == (2 if case['composed'] == 'true' else 4) + (
        case['record'] == 'true'), out[-4000:]
    assert 'process has died' not in out
    if case['record'] == 'true':
        bags = list((cwd / 'bags').glob('*/metadata.yaml'))
        assert len(bags) == 1 and list(bags[0].parent.glob('*.mcap')), out[-3000:]
        assert 'bag closed' in out
        for f in bags[0].parent.iterdir():  # a lockstep graph writes MBs a second
            f.unlink()


def test_ros2_launch_stage_emulator_streams_through_the_bridge(jazzy):
    """``stage:=emulator``: gcs_emulator and gcs_bridge in place of dahl_plant (lab, realtime,
    recording); the bridge connects, its stream starts, and Ctrl-C stops all six processes
    cleanly, the bag written."""
    from piezo_lab.graph import free_port
    domain, = jazzy.domains(1)
    cwd = jazzy.tmp / 'launch-stage-emulator'
    args = dict(profile='lab', mode='realtime', record='true', stage='emulator',
                port=str(free_port()))
    proc = jazzy.start(['launch', 'piezo_controllers', 'lab.launch.py',
                        *(f'{k}:={v}' for k, v in args.items())], domain, 'stage-emulator', cwd)
    jazzy.wait_nodes(domain, {'/gcs_bridge', '/bag_recorder', *GRAPH[1:]}, [proc])
    t0 = time.monotonic()
    while not re.search(r'stream 1 starts', proc.output()) and \
            time.monotonic() - t0 < APPEAR_LIMIT_S:
        assert proc.alive(), proc.output()[-4000:]
        time.sleep(0.5)
    out = proc.output()
    assert 'stream 1 starts' in out, 'the bridge never streamed:\n' + out[-4000:]
    assert 'connected: ' in out and '[dahl_plant' not in out, out[-4000:]
    out = _clean_exit(proc, f'ros2 launch {args}')
    started = len(re.findall(r'process started with pid', out))
    cleanly = len(re.findall(r'process has finished cleanly', out))
    assert started == cleanly == 6, out[-4000:]  # emulator, bridge, 3 controllers, recorder
    bags = list((cwd / 'bags').glob('*/metadata.yaml'))
    assert len(bags) == 1 and list(bags[0].parent.glob('*.mcap')), out[-3000:]
    for f in bags[0].parent.iterdir():
        f.unlink()


# ros2 run ------------------------------------------------------------------------------------

def test_every_installed_executable_is_tested_here(jazzy):
    assert _installed_executables(jazzy) == {**NODE_EXECUTABLES,
                                             'composed_graph': 'piezo_controllers',
                                             'piezo-lab': 'piezo_lab',
                                             'gcs_emulator': 'piezo_gcs'}


def test_ros2_run_piezo_lab_answers(jazzy):
    res = jazzy.ros2(['run', 'piezo_lab', 'piezo-lab', '--help'], 229)  # no node
    assert res.returncode == 0 and 'usage' in res.stdout, res.stdout + res.stderr


def test_ros2_run_composed_graph_starts_the_four_nodes_and_ctrl_c_stops_it(jazzy):
    domain, = jazzy.domains(1)
    proc = jazzy.start(['run', 'piezo_controllers', 'composed_graph'], domain, 'run-composed')
    jazzy.wait_nodes(domain, GRAPH, [proc])
    _clean_exit(proc, 'ros2 run piezo_controllers composed_graph')


@pytest.fixture(scope='module')
def standalone(jazzy):
    """Each node executable by ``ros2 run`` with its defaults, each on its own domain (no
    graph forms: every node idles)."""
    procs = {}
    for (exe, pkg), domain in zip(NODE_EXECUTABLES.items(),
                                  jazzy.domains(len(NODE_EXECUTABLES))):
        procs[exe] = (domain, jazzy.start(['run', pkg, exe], domain, f'run-{exe}'))
    with ThreadPoolExecutor(len(procs)) as pool:
        seen = dict(zip(procs, pool.map(lambda e: jazzy.wait_nodes(
            procs[e][0], {f'/{e}'}, [procs[e][1]]), procs)))
        # the parameter calls on these domains use a ros2 daemon, as ros2 does by default:
        # it knows the graph already, which halves a call (0.6 s instead of 1.1 s here)
        started = list(pool.map(lambda e: jazzy.ros2(['daemon', 'start'], procs[e][0]), procs))
    assert all(r.returncode == 0 for r in started), started
    yield {exe: (domain, proc, seen[exe]) for exe, (domain, proc) in procs.items()}
    for _, proc in procs.values():
        if proc.alive():
            proc.ctrl_c()
    with ThreadPoolExecutor(len(procs)) as pool:
        hung = [h for h in pool.map(lambda e: jazzy.stop_daemon(procs[e][0]), procs) if h]
    for text in hung:  # the tool's known hang, not this suite's: said, not failed
        warnings.warn(text, stacklevel=2)


@pytest.mark.parametrize('exe', sorted(NODE_EXECUTABLES))
def test_ros2_run_starts_the_node(standalone, exe):
    domain, proc, seen = standalone[exe]
    assert f'/{exe}' in seen and proc.alive(), proc.output()[-3000:]


# ros2 param ----------------------------------------------------------------------------------

def dotless(x: float) -> str:
    """``x`` exactly, written without a decimal point (``5e-05``, ``49999999999999994e-14``):
    YAML reads that as a string, so ``ros2 param set`` sends a STRING."""
    sign, digits, exponent = decimal.Decimal(repr(float(x))).normalize().as_tuple()
    text = ('-' if sign else '') + ''.join(map(str, digits)) + f'e{exponent}'
    assert isinstance(yaml.safe_load(text), str) and float(text) == x, text
    return text


def parse_descriptions(text: str) -> dict[str, dict]:
    """``ros2 param describe`` output -> name -> {type, read_only, min, max, constraints}."""
    out: dict[str, dict] = {}
    for block in text.split('Parameter name: ')[1:]:
        lines = block.splitlines()
        d = {'read_only': False, 'min': None, 'max': None, 'constraints': ''}
        for line in lines[1:]:
            key, _, value = line.strip().partition(': ')
            if key == 'Type':
                d['type'] = value
            elif key == 'Read only':
                d['read_only'] = value == 'true'
            elif key in ('Min value', 'Max value'):
                d[key[:3].lower()] = float(value) if d.get('type') == 'double' else int(value)
            elif key == 'Additional constraints':
                d['constraints'] = value
        out[lines[0].strip()] = d
    return out


def _flat(tree: dict, prefix: str = '') -> dict:
    """``ros2 param dump``'s nested YAML -> dotted name -> value."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


_ANSI = re.compile(r'\x1b\[[0-9;]*m')
_FASTDDS_LOG = re.compile(r'^\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}\.\d{3} \[[A-Z_0-9 ]+ '
                          r'(Error|Warning|Info)\]')


def split_middleware_log(text: str) -> tuple[str, str]:
    """(``text`` without Fast DDS's own log lines, those lines). Fast DDS's C++ logs to the
    process's stdout, ahead of the CLI's output: under load a participant that waited more
    than 2 s for a shared-memory port's lock says ``[RTPS_TRANSPORT_SHM Error] Failed
    init_port ...: open_and_lock_file failed`` and takes another port (eProsima/Fast-DDS#6117);
    the command's own output is unchanged."""
    keep, logged = [], []
    for line in text.splitlines(keepends=True):
        (logged if _FASTDDS_LOG.match(_ANSI.sub('', line)) else keep).append(line)
    return ''.join(keep), ''.join(logged)


def kill_daemons(domain: int) -> list[int]:
    """SIGKILL every ros2 daemon of ``domain`` (``_ros2_daemon ... --ros-domain-id N`` on
    its command line); their PIDs."""
    killed = []
    for cmdline in Path('/proc').glob('[0-9]*/cmdline'):
        try:
            argv = cmdline.read_bytes().decode(errors='replace').split('\0')
        except OSError:
            continue
        if any(a.endswith('_ros2_daemon') for a in argv) and \
                ('--ros-domain-id', str(domain)) in zip(argv, argv[1:]):
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(cmdline.parent.name), signal.SIGKILL)
                killed.append(int(cmdline.parent.name))
    return killed


def test_a_hung_daemon_is_found_by_its_domain_and_killed():
    sleeper = 'import time; time.sleep(120)'
    mine = subprocess.Popen([sys.executable, '-c', sleeper, '/x/_ros2_daemon',
                             '--ros-domain-id', '231'])
    other = subprocess.Popen([sys.executable, '-c', sleeper, '/x/_ros2_daemon',
                              '--ros-domain-id', '2310'])
    try:
        assert kill_daemons(231) == [mine.pid]
        assert mine.wait(10) == -signal.SIGKILL
        assert other.poll() is None  # another domain's daemon is left alone
    finally:
        for p in (mine, other):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_fastdds_log_lines_are_told_apart_from_the_clis_output():
    # as seen on stdout of `ros2 param get` on a loaded machine (2026-12-17)
    logged = ('\x1b[37;1m2026-12-17 07:19:32.664 \x1b[31;1m[\x1b[37;1mRTPS_TRANSPORT_SHM'
              '\x1b[31;1m Error] \x1b[37mFailed init_port fastrtps_port7011: '
              'open_and_lock_file failed\x1b[34;1m -> Function \x1b[36mopen_port_internal'
              '\x1b[m\n')
    out, log = split_middleware_log(logged + 'Double value is: 5e-05\n')
    assert out == 'Double value is: 5e-05\n' and log == logged
    plain = '2026-12-17 07:19:32.664 [PARTICIPANT Warning] something\n'
    assert split_middleware_log(plain) == ('', plain)
    # the CLI's own lines stay, whatever they say
    text = 'Set parameter successful\nString value is: [RTPS Error] 2026\n'
    assert split_middleware_log(text) == (text, '')


def parse_value(text: str):
    """``ros2 param get`` output -> (type label, value)."""
    label, _, value = text.strip().partition(' is: ')
    kind = label.split()[0]
    conv = {'Double': float, 'Integer': int, 'String': str,
            'Boolean': lambda v: v == 'True'}[kind]
    return kind, conv(value)


def _ok(result) -> bool:
    return 'Set parameter successful' in result['stdout']


def _reason(result) -> str:
    text = result['stdout'] + result['stderr']
    return text.split('Setting parameter failed', 1)[-1].strip(': \n') if not _ok(result) else ''


def _partners(name: str, constraint: str, names) -> list[str]:
    """Other parameters a descriptor's additional constraints name (full and leaf names)."""
    others = [n for n in names if n != name and re.search(rf'\b{re.escape(n)}\b', constraint)]
    return others + [n.rsplit('.', 1)[-1] for n in others]


COMMON = ['--no-daemon', '--timeout', '30']
DAEMON = ['--timeout', '30']
"""Options of the parameter calls on the standalone nodes' domains (their ros2 daemon)."""
TYPES = {'double': float, 'integer': int, 'string': str, 'boolean': bool}


def _set(node: str, name: str, text: str) -> list[str]:
    # '--' ends the options: a value such as -1e6 is not an option (as on a command line)
    return ['param', 'set', *DAEMON, '--', f'/{node}', name, text]


def plan_node(node: str, desc: dict[str, dict], values: dict) -> list[dict]:
    """The probes of one node: per live parameter, both ends of its advertised range (a double
    written without a decimal point) or another allowed value, then one value outside; one
    read-only parameter set to its own value. [{name, desc, sets: [(text, value, inside)]}]"""
    plans = []
    for i, (name, d) in enumerate(sorted(desc.items())):
        if d['read_only']:
            continue
        v0 = values[name]
        sets: list[tuple[str, object, bool]] = []  # (text sent, value meant, inside?)
        if d['type'] in ('double', 'integer') and d['min'] is not None:
            lo, hi = d['min'], d['max']
            inside = [hi, lo]
            if _partners(name, d['constraints'], desc):  # a rule with another parameter
                inside.append(lo + (hi - lo) / 2)  # may refuse both ends: the middle too
            if d['type'] == 'double':
                margin = max(abs(lo), abs(hi), hi - lo) * 1e-2
                out = hi + margin if i % 2 else lo - margin
                sets += [(dotless(x), x, True) for x in inside] + [(repr(out), out, False)]
            else:
                sets += [(str(int(x)), int(x), True) for x in inside] + [
                    (str(hi + 1 if i % 2 else lo - 1), None, False)]
        elif d['type'] == 'boolean':
            sets += [('false' if v0 else 'true', not v0, True), ('maybe', None, False)]
        elif d['type'] == 'string' and d['constraints'].startswith('one of: '):
            choices = d['constraints'][len('one of: '):].split(';')[0].split(', ')
            other = next((c for c in choices if c != v0), v0)
            sets += [(other, other, True), ('no_such_choice', None, False)]
        else:
            raise AssertionError(f'{node} {name}: a live parameter this test cannot probe '
                                 f'(no range or choices: {d}); extend plan_node')
        plans.append(dict(name=name, desc=d, v0=v0, sets=sets,
                          commands=[_set(node, name, text) for text, _, _ in sets]))
    read_only = next(n for n, d in sorted(desc.items()) if d['read_only'] and n in values)
    value = values[read_only]
    text = str(value).lower() if isinstance(value, bool) else str(value)
    plans.append(dict(name=read_only, desc=desc[read_only], v0=value, read_only=True,
                      sets=[(text, None, False)], commands=[_set(node, read_only, text)]))
    return plans


def judge(node: str, plan: dict, results: list, final: dict, names) -> list[str]:
    """Problems of one parameter's probes (empty: it behaves as its descriptor says);
    ``final`` is the node's ``ros2 param dump`` after every probe."""
    name, d, v0 = plan['name'], plan['desc'], plan['v0']
    problems = []
    current = v0
    for (text, meant, inside), res in zip(plan['sets'], results):
        if inside:
            if _ok(res):
                current = meant
            else:
                why = _reason(res)
                partners = _partners(name, d['constraints'], names)
                if not any(re.search(rf'\b{re.escape(p)}\b', why) for p in partners):
                    problems.append(f'{node} {name} = {text} (inside the advertised range '
                                    f'[{d["min"]}, {d["max"]}]) refused: {why}')
        elif _ok(res):
            what = 'read-only' if plan.get('read_only') else 'outside'
            problems.append(f'{node} {name} = {text} ({what}) accepted')
        elif not _reason(res):
            problems.append(f'{node} {name} = {text} refused without a reason: {res}')
        elif plan.get('read_only') and not re.search('read-only|read only', _reason(res)):
            problems.append(f'{node} {name} (read-only) refused without saying so: '
                            f'{_reason(res)}')
    got = final.get(name)
    if type(got) is not TYPES[d['type']] or got != current:
        problems.append(f'{node} {name}: {got!r} after the probes, expected '
                        f'{TYPES[d["type"]].__name__} {current!r} (an outside value changed '
                        'it, or a set was lost)')
    return problems


def _chunks(plans: list[dict], size: int) -> list[list[dict]]:
    """Split a node's plans into chunks run concurrently; parameters whose constraints name
    each other stay in one chunk, in order (their outcome depends on the order)."""
    names = [p['name'] for p in plans]
    group = {n: n for n in names}

    def find(n):
        while group[n] != n:
            n = group[n]
        return n
    for p in plans:
        for other in _partners(p['name'], p['desc']['constraints'], names):
            if other in group:
                group[find(other)] = find(p['name'])
    groups: dict[str, list[dict]] = {}
    for p in plans:
        groups.setdefault(find(p['name']), []).append(p)
    chunks: list[list[dict]] = [[]]
    for g in groups.values():
        if chunks[-1] and sum(len(p['commands']) for p in chunks[-1] + g) > size:
            chunks.append([])
        chunks[-1].extend(g)
    return chunks


def _dump(jazzy, domain: int, node: str, proc=None) -> dict:
    for _ in range(3):  # ros2 param dump waits 5 s for the services of its new DirectNode
        # (hard-coded in ros2param.api), then prints only 'Wait for service timed out' to
        # stderr with status 0: the describe calls' discovery race (``described``)
        res = jazzy.cli(domain, [['param', 'dump', f'/{node}', *DAEMON]])[0]
        if 'Wait for service' not in res['stderr']:
            break
    dumped = yaml.safe_load(res['stdout'])
    if not (isinstance(dumped, dict) and f'/{node}' in dumped):
        # which view lost the node (seen twice: 'Node not found' for 30 s from the domain's
        # ros2 daemon while the node ran and had just answered parameter calls)
        daemon_view = jazzy.ros2(['node', 'list'], domain).stdout.split()
        direct_view = sorted(jazzy.nodes(domain))
        raise AssertionError(
            f'ros2 param dump /{node}: rc {res["rc"]} after {res["seconds"]:.1f} s, stdout '
            f'{res["stdout"][-500:]!r}, stderr {res["stderr"][-1500:]!r}; ros2 node list '
            f'now: the daemon {daemon_view}, --no-daemon {direct_view}; the node '
            f'{"runs" if proc is None or proc.alive() else "has exited"}; its log ends: '
            f'{proc.output()[-2000:] if proc is not None else "?"}')
    return _flat(dumped[f'/{node}']['ros__parameters'])


@pytest.fixture(scope='module')
def described(jazzy, standalone):
    """``ros2 param list``, ``describe`` and ``dump`` of every node."""
    def one(exe):
        domain = standalone[exe][0]
        for _ in range(10):  # list has no --timeout: 'Node not found' until discovered
            listed = jazzy.cli(domain, [['param', 'list', f'/{exe}']])[0]
            names = [n.strip() for n in listed['stdout'].splitlines() if n.strip()]
            if names:
                break
        assert names, listed
        for _ in range(3):  # 'Wait for service timed out' although list just answered: the
            # describe service's endpoints not matched yet (DDS discovery, seen once in a
            # loaded fresh-clone run; its node was up and serving), so ask again
            res = jazzy.cli(domain, [['param', 'describe', f'/{exe}', *names, *DAEMON]])[0]
            desc = parse_descriptions(res['stdout'])
            if sorted(desc) == sorted(names) or 'Wait for service' not in str(res):
                break
        assert sorted(desc) == sorted(names), res
        values = _dump(jazzy, domain, exe)
        assert sorted(values) == sorted(names), values  # dump shows every parameter
        return exe, (desc, values)
    with ThreadPoolExecutor(len(NODE_EXECUTABLES)) as pool:
        return dict(pool.map(one, sorted(NODE_EXECUTABLES)))


@pytest.fixture(scope='module')
def probed(jazzy, standalone, described):
    """Every live parameter of every node probed (the chunks of all nodes concurrently),
    then each node's parameters dumped: exe -> ([(plan, results)], final values)."""
    work = []
    for exe, (desc, values) in described.items():
        for chunk in _chunks(plan_node(exe, desc, values), CHUNK_COMMANDS):
            work.append((exe, chunk))
    jazzy.background['rates'] = jazzy.pool.submit(_rate_cases, jazzy)

    def run(item):
        exe, chunk = item
        results = jazzy.cli(standalone[exe][0], [c for p in chunk for c in p['commands']])
        out, i = [], 0
        for p in chunk:
            out.append((exe, p, results[i:i + len(p['commands'])]))
            i += len(p['commands'])
        return out
    with ThreadPoolExecutor(DRIVERS) as pool:
        done = [r for rs in pool.map(run, work) for r in rs]
        calls = sorted((x for _, _, rs in done for x in rs), key=lambda x: x['seconds'])
        seconds = [x['seconds'] for x in calls]
        (jazzy.tmp / 'probe-seconds.json').write_text(json.dumps(dict(
            chunks=len(work), calls=len(seconds), median=seconds[len(seconds) // 2],
            max=seconds[-1], total=sum(seconds),
            slowest=[{k: x[k] for k in ('argv', 'rc', 'seconds', 'stderr')}
                     for x in calls[-5:]])))
        finals = dict(zip(described, pool.map(
            lambda e: _dump(jazzy, standalone[e][0], e, standalone[e][1]), described)))
    return {exe: ([(p, r) for e, p, r in done if e == exe], finals[exe]) for exe in described}


@pytest.mark.parametrize('exe', sorted(NODE_EXECUTABLES))
def test_every_live_parameter_takes_its_range_and_refuses_the_outside(described, probed, exe):
    desc, _ = described[exe]
    probes, final = probed[exe]
    live = {n for n, d in desc.items() if not d['read_only']}
    assert {p['name'] for p, _ in probes if not p.get('read_only')} == live
    problems = [x for p, r in probes for x in judge(exe, p, r, final, list(desc))]
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('exe', sorted(NODE_EXECUTABLES))
def test_every_double_parameter_takes_scientific_notation(described, probed, exe):
    """Each double was set from a string such as 5e-05 (no decimal point: the CLI sends a
    STRING) at least once; the dump after the probes shows doubles."""
    desc, _ = described[exe]
    doubles = {n for n, d in desc.items() if d['type'] == 'double' and not d['read_only']}
    took = {p['name'] for p, r in probed[exe][0] if p['name'] in doubles
            and any(_ok(res) and isinstance(yaml.safe_load(text), str)
                    for (text, _, inside), res in zip(p['sets'], r) if inside)}
    assert took == doubles, sorted(doubles - took)
    assert all(isinstance(probed[exe][1][n], float) for n in doubles)


def test_the_issues_example_through_the_ros2_executable(jazzy, standalone, probed):
    """``ros2 param set /trajectory_generator amplitude 5e-05`` (issue 11) and a string that
    is no number, through the ``ros2`` executable itself."""
    domain = standalone['trajectory_generator'][0]
    node = '/trajectory_generator'
    res = jazzy.ros2(['param', 'set', node, 'amplitude', '5e-05', *DAEMON], domain)
    assert 'Set parameter successful' in res.stdout, res.stdout + res.stderr
    res = jazzy.ros2(['param', 'get', node, 'amplitude', *DAEMON], domain)
    assert res.stdout.strip() == 'Double value is: 5e-05', res.stdout + res.stderr
    res = jazzy.ros2(['param', 'set', node, 'amplitude', '5e-5m', *DAEMON], domain)
    assert 'Setting parameter failed' in res.stderr and 'not a number' in res.stderr, res


@pytest.mark.parametrize('exe', sorted(NODE_EXECUTABLES))
def test_ros2_run_stops_cleanly_on_ctrl_c(standalone, probed, exe):
    _, proc, _ = standalone[exe]
    _clean_exit(proc, f'ros2 run {exe}')


# start-up at every command rate ------------------------------------------------------------

RATES = [1.0, 200.0, 1e5]
"""command_rate_hz: the descriptor's lowest, the issue's example, the highest (lockstep there:
a realtime plant alone would spin a 100 kHz timer on this shared machine)."""


def _rate_case(jazzy, rate: float, domains: dict[str, int]) -> None:
    """The four rate-dependent nodes by ``ros2 run -p command_rate_hz:=RATE`` (each on its
    own domain), otherwise their defaults: they start and stay up, the rate-derived defaults
    and ranges are the ones :func:`piezo_msgs_py.params.resolve` gives, Ctrl-C stops them."""
    from piezo_controllers.parameters import FEEDFORWARD_SPECS, TRAJECTORY_SPECS
    from piezo_msgs_py.params import resolve
    extra = ['-p', 'mode:=lockstep'] if rate > 1e4 else []
    procs = {exe: jazzy.start(['run', NODE_EXECUTABLES[exe], exe, '--ros-args', '-p',
                               f'command_rate_hz:={rate!r}', *extra], domains[exe],
                              f'rate-{rate:g}-{exe}') for exe in RATED}
    derived = {'inverse_dahl_feedforward': ('dither.frequency', FEEDFORWARD_SPECS),
               'trajectory_generator': ('frequency', TRAJECTORY_SPECS)}

    def check(exe):
        jazzy.wait_nodes(domains[exe], {f'/{exe}'}, [procs[exe]])
        if exe not in derived:
            return
        name, specs = derived[exe]
        spec = {s.name: s for s in resolve(specs, {'command_rate_hz': rate})}[name]
        got = jazzy.cli(domains[exe], [['param', 'get', f'/{exe}', 'command_rate_hz', *COMMON],
                                       ['param', 'get', f'/{exe}', name, *COMMON],
                                       ['param', 'describe', f'/{exe}', name, *COMMON]])
        assert parse_value(got[0]['stdout']) == ('Double', rate), got[0]
        assert parse_value(got[1]['stdout']) == ('Double', spec.default), got[1]
        d = parse_descriptions(got[2]['stdout'])[name]
        assert d['max'] == spec.bounds()[1] and d['max'] < rate / 2, got[2]
        assert spec.default <= rate / 4
    try:
        with ThreadPoolExecutor(len(procs)) as pool:
            list(pool.map(check, procs))
        for exe, proc in procs.items():
            assert proc.alive(), f'{exe} at {rate} Hz exited:\n{proc.output()[-3000:]}'
        with ThreadPoolExecutor(len(procs)) as pool:
            list(pool.map(lambda e: _clean_exit(procs[e], f'ros2 run {e} at {rate} Hz'),
                          procs))
    finally:
        for proc in procs.values():
            if proc.alive():
                proc.kill()


def _rate_cases(jazzy) -> dict:
    """The three rates, each node on its own domain: rate -> the exception its case raised,
    or None."""
    free = iter(jazzy.domains(len(RATES) * len(RATED)))
    domains = {rate: {exe: next(free) for exe in RATED} for rate in RATES}

    def run(rate):
        try:
            _rate_case(jazzy, rate, domains[rate])
        except Exception as exc:  # reported by that rate's test
            return exc
        return None
    return {rate: run(rate) for rate in RATES}  # one rate at a time: 4 node starts at once


@pytest.fixture(scope='module')
def rate_cases(jazzy):
    """:func:`_rate_cases`, started in the background while the parameters are probed
    (both mostly wait for discovery) when those tests run too."""
    future = jazzy.background.get('rates')
    return future.result() if future is not None else _rate_cases(jazzy)


@pytest.mark.parametrize('rate', RATES)
def test_every_node_starts_with_its_defaults_at_any_allowed_rate(rate_cases, rate):
    if rate_cases[rate] is not None:
        raise rate_cases[rate]
