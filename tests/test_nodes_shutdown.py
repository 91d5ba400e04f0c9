"""Clean shutdown: each node and ``piezo-lab up`` end with status 0 and no traceback on
SIGINT and SIGTERM; a node also starts from the shipped ``--params-file``."""
from pathlib import Path
import signal
import subprocess
import time

from rcl_interfaces.msg import ParameterType
import pytest

from piezo_controllers.graph import executable, NODES
from piezo_stage_sim.model import LAB_PLANT_FACTORS, AxisParams
from ros_helpers import env_for, next_domain, NodeProc, RosClient, wait_for

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_each_node_exits_cleanly(sig):
    env = env_for(next_domain())
    procs = [NodeProc(name, ['--ros-args', '-p', 'mode:=lockstep'], env) for name in NODES]
    try:
        time.sleep(4.0)  # all four up and spinning
        assert all(p.popen.poll() is None for p in procs), [p.output() for p in procs]
    finally:
        codes = {p.name: p.stop(sig) for p in procs}
    for p in procs:
        assert codes[p.name] == 0, (p.name, codes[p.name], p.output())
        assert 'Traceback' not in p.stderr(), (p.name, p.stderr())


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


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_piezo_lab_up_runs_and_stops_cleanly(sig, tmp_path):
    env = env_for(next_domain())
    out, err = tmp_path / 'out', tmp_path / 'err'
    with open(out, 'wb') as fo, open(err, 'wb') as fe:
        p = subprocess.Popen([executable('piezo-lab'), 'up', '--mode', 'lockstep',
                              '--status-period', '1'], env=env, stdout=fo, stderr=fe)
        try:
            assert wait_for(lambda: 'rate_hz=' in out.read_text(), 30), out.read_text()
        finally:
            p.send_signal(sig)
            rc = p.wait(30)
    text = out.read_text()
    assert rc == 0, (text, err.read_text())
    assert 'Traceback' not in err.read_text()
    for name in NODES:
        assert f'{name}=0' in text, text
