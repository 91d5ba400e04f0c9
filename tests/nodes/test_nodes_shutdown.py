"""Clean shutdown: each node and ``piezo-lab up`` end with status 0 and no traceback on
SIGINT and SIGTERM; a node also starts from the shipped ``--params-file``."""
import os
from pathlib import Path
import signal
import subprocess
import time

import pytest
from rcl_interfaces.msg import ParameterType
from ros_helpers import (
    assert_graph_stopped,
    assert_up_stopped,
    env_for,
    next_domain,
    NodeProc,
    RosClient,
    wait_for,
)

from piezo_lab.graph import executable, NODES
from piezo_msgs_py import topics as tp
from piezo_stage_sim.model import AxisParams, LAB_PLANT_FACTORS

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]


def _reporting(client) -> set[str]:
    """Nodes whose /diagnostics this client has received."""
    with client.lock:
        return {st.name.split('/')[-1] for m in client.messages['/diagnostics']
                for st in m.status}


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_each_node_exits_cleanly(sig):
    domain = next_domain()
    env = env_for(domain)
    client = RosClient(domain)
    client.listen(tp.DIAGNOSTICS)
    procs = [NodeProc(name, ['--ros-args', '-p', 'mode:=lockstep'], env) for name in NODES]
    try:
        # all four up and spinning: each has published its /diagnostics (a fixed start-up
        # sleep was too short for four Python processes starting at once on a busy machine)
        assert wait_for(lambda: _reporting(client) >= set(NODES), 60), _reporting(client)
        assert all(p.popen.poll() is None for p in procs), [p.output() for p in procs]
    finally:
        client.close()
        codes = {p.name: p.stop(sig) for p in procs}
    for p in procs:
        assert codes[p.name] == 0, (p.name, codes[p.name], p.output())
        assert 'Traceback' not in p.stderr(), (p.name, p.stderr())


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_composed_graph_serves_each_node_and_exits_cleanly(sig):
    """composed_graph: the four nodes in one process, each with its own parameters (the
    shipped lab file's sections by node name) and parameter services; one signal stops all."""
    domain = next_domain()
    params = [str(ROOT / f'src/{pkg}/config/lab.yaml')
              for pkg in ('piezo_stage_sim', 'piezo_controllers')]
    proc = NodeProc('composed_graph', ['--ros-args', '-p', 'mode:=lockstep',
                                       *[a for f in params for a in ('--params-file', f)]],
                    env_for(domain))
    client = RosClient(domain)
    try:
        k = client.get_param('dahl_plant', 'x.K')
        assert k[1] == pytest.approx(AxisParams().K * LAB_PLANT_FACTORS['K'], rel=1e-15)
        assert client.set_param('adaptive_dither_pid', 'k_p', 100).successful  # int literal
        assert client.get_param('adaptive_dither_pid', 'k_p') == \
            (ParameterType.PARAMETER_DOUBLE, 100.0)
        refused = client.set_param('inverse_dahl_feedforward', 'dither.waveform', 'bogus')
        assert not refused.successful and refused.reason
        assert proc.popen.poll() is None, proc.output()
    finally:
        client.close()
        code = proc.stop(sig)
    assert code == 0, (code, proc.output())
    assert 'Traceback' not in proc.stderr(), proc.stderr()


def test_composed_graph_refuses_an_unknown_node(ros_env):
    proc = NodeProc('composed_graph', ['--nodes', 'dahl_plant,nonsense'], ros_env)
    assert proc.popen.wait(30) == 2
    assert 'nonsense' in proc.stderr()


def test_plant_reads_the_shipped_lab_params_file():
    domain = next_domain()
    plant = NodeProc('dahl_plant', ['--ros-args', '--params-file',
                                    str(ROOT / 'src/piezo_stage_sim/config/lab.yaml')],
                     env_for(domain))
    client = RosClient(domain)
    try:
        k = client.get_param('dahl_plant', 'x.K')
        assert k[0] == ParameterType.PARAMETER_DOUBLE
        assert k[1] == pytest.approx(AxisParams().K * LAB_PLANT_FACTORS['K'], rel=1e-15)
        assert client.get_param('dahl_plant', 'sensor.enabled') == \
            (ParameterType.PARAMETER_BOOL, True)
    finally:
        client.close()
        assert plant.stop(signal.SIGTERM) == 0, plant.output()


@pytest.mark.parametrize('sig, composed', [(signal.SIGINT, False), (signal.SIGTERM, False),
                                           (signal.SIGINT, True)],
                         ids=['SIGINT', 'SIGTERM', 'composed-SIGINT'])
def test_piezo_lab_up_runs_and_stops_cleanly(sig, composed, tmp_path, ros_env):
    env = ros_env
    out, err = tmp_path / 'out', tmp_path / 'err'
    with open(out, 'wb') as fo, open(err, 'wb') as fe:
        p = subprocess.Popen([executable('piezo-lab'), 'up', '--mode', 'lockstep',
                              '--status-period', '1', *(['--composed'] if composed else [])],
                             env=env, stdout=fo, stderr=fe)
        try:
            # every node reports its rate (composed: the controllers in one process)
            assert wait_for(lambda: all(f'{n} ' in out.read_text() for n in NODES)
                            and 'rate_hz=' in out.read_text(), 30), out.read_text()
        finally:
            p.send_signal(sig)
            rc = p.wait(30)
    text = out.read_text()
    assert rc == 0, (text, err.read_text())
    assert 'Traceback' not in err.read_text()
    assert_up_stopped(text, ['dahl_plant', 'composed_graph'] if composed else NODES)


def _child_pid(parent: int, exe_name: str) -> int | None:
    """The pid of ``parent``'s child process running executable ``exe_name``."""
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
            cmdline = (stat.parent / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if int(fields[1]) == parent and any(Path(a.decode()).name == exe_name
                                            for a in cmdline[:2]):
            return int(stat.parent.name)
    return None


def test_piezo_lab_up_restart_brings_a_killed_node_back_and_says_so(tmp_path, ros_env):
    env = ros_env
    out, err = tmp_path / 'out', tmp_path / 'err'
    with open(out, 'wb') as fo, open(err, 'wb') as fe:
        p = subprocess.Popen([executable('piezo-lab'), 'up', '--restart', '--profile', 'lab',
                              '--status-period', '1'], env=env, stdout=fo, stderr=fe)
        try:
            assert wait_for(lambda: 'rate_hz=' in out.read_text(), 30), out.read_text()
            def ff_periods() -> int:  # the feedforward's period count in the last status
                lines = [ln for ln in out.read_text().splitlines()
                         if ln.strip().startswith('inverse_dahl_feedforward ')]
                return int(lines[-1].split('periods=')[1].split()[0]) if (
                    lines and 'periods=' in lines[-1]) else -1
            # long enough that the new process's first counts (1 s after it starts) are lower
            assert wait_for(lambda: ff_periods() > 3000, 30), out.read_text()
            old = _child_pid(p.pid, 'inverse_dahl_feedforward')
            assert old is not None
            before = ff_periods()
            os.kill(old, signal.SIGKILL)
            assert wait_for(lambda: 'inverse_dahl_feedforward exited' in out.read_text()
                            and 'restarting it in' in out.read_text(), 15), out.read_text()
            assert wait_for(lambda: 'inverse_dahl_feedforward restarted' in out.read_text(),
                            20), out.read_text()
            # polled: a process in execve (every Python start re-executes itself once, the
            # ROS wheels' .pth hook) shows an empty cmdline for that moment
            assert wait_for(lambda: _child_pid(p.pid, 'inverse_dahl_feedforward')
                            not in (None, old), 10), out.read_text()
            # the new process reports its own count (from 0), and it grows: it computes
            assert wait_for(lambda: 0 <= ff_periods() < before, 20), out.read_text()
            first = ff_periods()
            assert wait_for(lambda: ff_periods() > first, 10), out.read_text()
            assert p.poll() is None  # up kept the graph running
        finally:
            p.send_signal(signal.SIGINT)
            rc = p.wait(30)
    text = out.read_text()
    assert rc == 0, (text, err.read_text())
    assert 'Traceback' not in err.read_text()


TEARDOWNS = {  # how the teardown behaves -> Python code of a teardown
    'hangs': 'lambda: time.sleep(60)',
    'hangs-holding-the-gil': "lambda: re.match(r'(a+)+$', 'a' * 40 + 'b')",  # C, GIL held
    'returns': 'lambda: time.sleep(0.1)'}


@pytest.mark.parametrize('kind', list(TEARDOWNS))
def test_a_hanging_middleware_teardown_cannot_keep_a_stopped_node_alive(kind):
    import sys

    from piezo_msgs_py.runner import TEARDOWN_HANG_MARK
    code = ('import re, time\n'
            'from piezo_msgs_py.runner import bounded_teardown\n'
            f'bounded_teardown({TEARDOWNS[kind]}, 1.0, "demo")\n'
            'print("teardown returned", flush=True)\n')
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    if kind == 'hangs':  # the Python timer: a message and status 0
        assert r.returncode == 0, r
        assert 'did not finish tearing down within 1 s' in r.stderr, r.stderr
        assert 'teardown returned' not in r.stdout and took < 20
    elif kind == 'hangs-holding-the-gil':  # faulthandler: the stacks and status 1
        assert r.returncode == 1, r
        assert TEARDOWN_HANG_MARK in r.stderr, r.stderr
        assert 'teardown returned' not in r.stdout and took < 20
    else:
        assert r.returncode == 0 and 'teardown returned' in r.stdout, r
        assert not r.stderr.strip(), r


def test_graph_tells_a_teardown_hang_from_a_crash(tmp_path):
    """A process that hung in its teardown (the stack dump of bounded_teardown in its log,
    status 1) is a teardown hang; one that failed otherwise is not."""
    import sys

    from piezo_lab.graph import Graph, Proc
    progs = {'hung': ('import re\nfrom piezo_msgs_py.runner import bounded_teardown\n'
                      "bounded_teardown(lambda: re.match(r'(a+)+$', 'a' * 40 + 'b'), 0.5, 'x')\n"),
             'crashed': 'raise SystemExit(1)\n', 'clean': 'pass\n'}
    procs = []
    for name, code in progs.items():
        log = tmp_path / f'{name}.log'
        with open(log, 'wb') as fh:
            procs.append(Proc(name, subprocess.Popen([sys.executable, '-c', code], stdout=fh,
                                                     stderr=subprocess.STDOUT), log))
    for p in procs:  # each ends by itself (the hung one through faulthandler)
        p.popen.wait(30)
    g = Graph({}, {}, workdir=tmp_path, procs=procs)
    codes = g.stop()
    assert codes == {'hung': 1, 'crashed': 1, 'clean': 0}
    assert g.teardown_hangs() == ['hung']
    # the helper every graph-stopping test uses: the hang passes, the crash does not
    assert_graph_stopped(g, {'hung': 1, 'clean': 0})
    with pytest.raises(AssertionError, match='crashed'):
        assert_graph_stopped(g, codes)


def test_a_node_started_without_the_graph_profile_still_has_its_short_lease():
    """A node started as ``ros2 run`` starts it (no FASTRTPS_DEFAULT_PROFILES_FILE in its
    environment) takes the suite's Fast DDS profile itself: SIGKILLed, it is gone from the
    others' graph within the profile's 3 s lease, not Fast DDS's default 20 s."""
    from piezo_msgs_py.ros_util import FASTDDS_PROFILE_ENV, participant_lease_s
    domain = next_domain()
    env = env_for(domain)
    env.pop(FASTDDS_PROFILE_ENV)
    lease = participant_lease_s({})
    assert lease < 10.0
    client = RosClient(domain)
    node = NodeProc('trajectory_generator', [], env)
    try:
        def listed():
            return 'trajectory_generator' in client.node.get_node_names()
        assert wait_for(listed, 60), node.output()
        node.popen.kill()  # no goodbye: only the lease removes it
        node.popen.wait()
        t0 = time.monotonic()
        assert wait_for(lambda: not listed(), 20.0), 'still listed after 20 s'
        gone = time.monotonic() - t0
        assert gone < lease + 4.0, (gone, lease)
    finally:
        node.stop()
        client.close()
