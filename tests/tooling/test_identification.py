"""``piezo-lab experiment excitation``, ``identify`` and ``--model`` end to end (batch engine,
lab profile, whose true plant the test knows from the spec's section 6): the identified model
is a params file the feedforward node accepts, and running on it beats the nominal model."""
import json
from pathlib import Path

import pytest
import yaml

from piezo_lab.cli import main
from piezo_lab.identification import load_model
from piezo_lab.outputs import CliError
from piezo_stage_sim.identify import COMBOS, combos
from piezo_stage_sim.model import stage_profile


@pytest.fixture(scope='module')
def identified(tmp_path_factory):
    base = tmp_path_factory.mktemp('ident')
    assert main(['experiment', 'excitation', '--profile', 'lab', '--duration', '6',
                 '--out', str(base / 'exc')]) == 0
    bags = json.loads((base / 'exc' / 'metrics.json').read_text())['bags']
    assert len(bags) == 1
    assert main(['identify', *bags, '--out', str(base / 'fit'), '--maxiter', '10']) == 0
    return base


def _metrics(out: Path) -> dict:
    return json.loads((out / 'metrics.json').read_text())


def test_identify_writes_a_params_file_fit_json_and_figures(identified):
    fit = json.loads((identified / 'fit' / 'fit.json').read_text())
    assert fit['status'] == 'ok' and fit['problems'] == []
    lab = stage_profile('lab')
    for axis in 'xy':
        true = combos(getattr(lab, axis))
        for c, t in zip(COMBOS, true):
            e = fit['axes'][axis][c]
            assert abs(e['value'] / t - 1) < 0.02, (axis, c, e, t)  # the target
            assert e['sigma'] > 0
        assert fit['residual_rms_nm'][axis] < 0.7  # the sensor's 0.5 nm noise
    assert fit['coupling']['e_xy']['value'] == pytest.approx(0.01, abs=1e-4)
    assert set(fit['fixed']) == {'T', 'u_p', 'b0'}
    assert fit['evaluations']['de_x'] > 0 and fit['wall_time_s'] > 0
    for f in fit['figures']:
        assert (identified / 'fit' / f).stat().st_size > 5000
    doc = yaml.safe_load((identified / 'fit' / 'identified.yaml').read_text())
    params = doc['inverse_dahl_feedforward']['ros__parameters']
    assert set(params) == {'model'} and set(params['model']) == {'x', 'y'}
    # the node's own checks accept it
    mx, my = load_model(identified / 'fit' / 'identified.yaml')
    assert combos(mx)[2] == pytest.approx(combos(lab.x)[2], rel=1e-3)


@pytest.mark.ros
def test_the_feedforward_node_runs_on_identified_yaml_as_its_params_file(identified, ros_env,
                                                                         ros_domain):
    """What a lab does with a live graph: ``inverse_dahl_feedforward --ros-args --params-file
    identified.yaml``; the node holds every identified model parameter (get_parameters)."""
    from ros_helpers import NodeProc, RosClient, wait_for
    path = identified / 'fit' / 'identified.yaml'
    model = yaml.safe_load(path.read_text())['inverse_dahl_feedforward']['ros__parameters'][
        'model']
    node = NodeProc('inverse_dahl_feedforward', ['--ros-args', '--params-file', str(path)],
                    ros_env)
    client = RosClient(ros_domain)
    try:
        assert wait_for(lambda: client.node.count_subscribers('reference') > 0, 30), \
            node.output()
        names = [f'model.{axis}.{k}' for axis in 'xy' for k in model[axis]]
        assert len(names) >= 2 * 6
        got = dict(zip(names, client.get_param_values('inverse_dahl_feedforward', names)))
        for name in names:
            axis, k = name.split('.')[1:]
            assert got[name].double_value == pytest.approx(model[axis][k], rel=1e-12), name
    finally:
        client.close()
        assert node.stop() == 0, node.output()


def test_the_identified_model_beats_the_nominal_one(identified, tmp_path):
    model = str(identified / 'fit' / 'identified.yaml')
    out = {}
    for ctrl in ('pfc', 'feedback'):
        for label, extra in (('nominal', []), ('identified', ['--model', model])):
            d = tmp_path / f'{ctrl}_{label}'
            assert main(['experiment', 'tracking', '--profile', 'lab', '--controller', ctrl,
                         '--duration', '2.5', '--no-bag', '--out', str(d), *extra]) == 0
            out[(ctrl, label)] = _metrics(d)
    pfc_n, pfc_i = out[('pfc', 'nominal')], out[('pfc', 'identified')]
    assert pfc_i['model'] == model
    # the target: feedforward alone, before the step disturbance, <= 20 nm
    assert pfc_i['rms_error_before_disturbance_nm'] <= 20
    assert pfc_n['rms_error_before_disturbance_nm'] > 1000
    fb_n, fb_i = out[('feedback', 'nominal')], out[('feedback', 'identified')]
    assert fb_i['rms_error_nm'] <= fb_n['rms_error_nm']
    assert fb_i['rms_error_before_disturbance_nm'] <= fb_n['rms_error_before_disturbance_nm']


def test_a_model_file_the_node_would_refuse_is_one_error(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'inverse_dahl_feedforward': {'ros__parameters': {
        'model': {'x': {'M': -1.0}}}}}))
    with pytest.raises(CliError, match='model.x.M'):
        load_model(bad)
    assert main(['experiment', 'tracking', '--model', str(bad), '--no-bag',
                 '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'model.x.M' in err[0]


def test_bad_bags_are_one_clear_error_line(tmp_path, capsys):
    from piezo_msgs_py.bag import BagWriter
    empty = tmp_path / 'no_topics'
    with BagWriter(empty, fsync=False) as w:
        w.add_topic('/other', 'std_msgs/msg/String')
    assert main(['identify', str(empty), '--out', str(tmp_path / 'a')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no topic /state' in err[0]
    # a bag that is too short: 1 s of tracking
    assert main(['experiment', 'tracking', '--duration', '1', '--out',
                 str(tmp_path / 'short')]) == 0
    capsys.readouterr()
    bag = _metrics(tmp_path / 'short')['bags'][0]
    assert main(['identify', bag, '--out', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'too short' in err[0]
    assert not (tmp_path / 'b' / 'identified.yaml').exists()


def test_excitation_refuses_a_controller(tmp_path, capsys):
    assert main(['experiment', 'excitation', '--controller', 'feedback', '--out',
                 str(tmp_path)]) == 2
    assert 'open loop' in capsys.readouterr().err


def test_the_global_search_on_a_local_dask_cluster_equals_it_in_process(identified, tmp_path):
    """``identify --workers 2``: the populations go through the sweeps' point map (a local
    Dask cluster of 2 processes); the same map run in this process gives the same fit."""
    bags = json.loads((identified / 'exc' / 'metrics.json').read_text())['bags']
    assert main(['identify', *bags, '--out', str(tmp_path / 'dask'), '--maxiter', '10',
                 '--workers', '2']) == 0
    from piezo_lab.identification import identify_bags
    from piezo_lab.sweep import point_map
    with point_map(workers=1) as pmap:
        identify_bags(bags, tmp_path / 'here', lambda m: None, maxiter=10, workers=pmap)
    a = json.loads((tmp_path / 'dask' / 'fit.json').read_text())
    b = json.loads((tmp_path / 'here' / 'fit.json').read_text())
    for axis in 'xy':
        for c in COMBOS:
            assert a['axes'][axis][c]['value'] == b['axes'][axis][c]['value'], (axis, c)
    assert a['evaluations'] == b['evaluations']


def test_analyze_keeps_identified_runs_apart_and_skips_the_excitation(identified, tmp_path):
    """A main job's lab bags hold the excitation and runs on both models: ``analyze`` of all
    of them recomputes each run's metrics on its own (the model is in the run description)."""
    model = str(identified / 'fit' / 'identified.yaml')
    runs = {}
    for label, extra in (('nominal', []), ('identified', ['--model', model])):
        d = tmp_path / label
        assert main(['experiment', 'tracking', '--profile', 'lab', '--controller', 'pfc',
                     '--duration', '2.5', '--out', str(d), *extra]) == 0
        runs[label] = _metrics(d)
    excitation = json.loads((identified / 'exc' / 'metrics.json').read_text())['bags']
    bags = excitation + runs['nominal']['bags'] + runs['identified']['bags']
    assert main(['analyze', *bags, '--out', str(tmp_path / 'an')]) == 0
    analysed = _metrics(tmp_path / 'an')['runs']
    assert len(analysed) == 2
    by_model = {r.get('model', 'nominal'): r for r in analysed}
    for label in ('nominal', 'identified'):
        for key in ('rms_error_nm', 'rms_error_before_disturbance_nm'):
            assert by_model[label][key] == runs[label][key], (label, key)
