"""Runs recorded as bags and analysed back: the same metrics, any reader."""
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from piezo_lab.cli import main
from piezo_lab.recording import BAG_BLOCK

VOLATILE = ('figures', 'wall_time_s', 'bags')


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _same(live: dict, analysed: dict) -> None:
    for key, value in live.items():
        if key in VOLATILE:
            continue
        assert analysed[key] == value, key


@pytest.mark.parametrize('experiment,controller,extra', [
    ('tracking', 'adaptive', ()),
    ('contour', 'feedback', ('--profile', 'lab')),
    ('hysteresis', 'dither', ('--cycles', '2', '--dither-amplitude', '1e-10')),
])
def test_metrics_of_a_run_equal_the_analysis_of_its_bags(tmp_path, experiment, controller,
                                                          extra):
    run = tmp_path / 'run'
    assert main(['experiment', experiment, '--controller', controller, '--out', str(run),
                 *extra]) == 0
    live = _json(run / 'metrics.json')
    bags = sorted((run / 'bags').iterdir())
    assert [str(b) for b in bags] == live['bags']
    assert main(['analyze', *map(str, bags), '--out', str(tmp_path / 'an')]) == 0
    _same(live, _json(tmp_path / 'an' / 'metrics.json'))
    assert (tmp_path / 'an' / 'report.md').exists()


def test_sr_sweep_bags_give_the_same_curve(tmp_path):
    run = tmp_path / 'run'
    assert main(['experiment', 'sr-sweep', '--out', str(run)]) == 0
    live = _json(run / 'metrics.json')
    bags = sorted((run / 'bags').iterdir())
    assert len(bags) == 21  # 20 amplitudes + the undithered run
    assert main(['analyze', *map(str, bags), '--out', str(tmp_path / 'an')]) == 0
    analysed = _json(tmp_path / 'an' / 'metrics.json')
    assert analysed['sweep'] == live['sweep']
    assert analysed['best_amplitude_m'] == live['best_amplitude_m']
    assert (tmp_path / 'an' / 'sr_curve.png').exists()


def test_batch_bag_opens_in_rosbags_with_the_jazzy_typestore(tmp_path):
    assert main(['experiment', 'tracking', '--out', str(tmp_path)]) == 0
    bag = next((tmp_path / 'bags').iterdir())
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert set(topics.values()) == {'trajectory_msgs/msg/JointTrajectory'}
        decoded = {t: [] for t in topics}
        for c, _, raw in reader.messages():
            decoded[c.topic].append(reader.deserialize(raw, c.msgtype))  # strict decoder
    assert len(decoded['/reference']) == 4000  # one message a period
    for topic in ('/state', '/applied_command', '/dither_amplitude'):  # sample blocks
        assert len(decoded[topic]) == 4000 // BAG_BLOCK
        assert sum(len(m.points) for m in decoded[topic]) == 4000
    ys = [p.positions[0] for m in decoded['/state'] for p in m.points]
    assert 100e-6 < np.max(ys) < 120e-6
    # and rclpy reads the same bytes
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory
    with AnyReader([bag], default_typestore=store) as reader:
        conn = [c for c in reader.connections if c.topic == '/reference']
        _, _, raw = next(reader.messages(connections=conn))
    msg = deserialize_message(raw, JointTrajectory)
    assert list(msg.joint_names) == ['x', 'y'] and len(msg.points) == 1


def test_a_bag_without_a_needed_topic_is_one_clear_error(tmp_path, capsys):
    from piezo_msgs_py.bag import BagWriter
    bag = tmp_path / 'empty_bag'
    with BagWriter(bag, fsync=False) as w:
        w.add_topic('/other', 'std_msgs/msg/String')
    assert main(['analyze', str(bag), '--out', str(tmp_path / 'an')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no topic /state' in err[0]


def test_parameter_changes_and_gap_markers_are_placed_at_run_time(tmp_path):
    """The marks on a figure's time axis: a parameter change and a recorder gap marker,
    both received on the wall clock, land at the run time the state stamps give them (the
    run here is slower than real time, 2 s of wall clock per simulated s)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
    from rclpy.serialization import serialize_message

    from piezo_lab.analysis import _events
    from piezo_msgs_py.bag import BagWriter
    from piezo_msgs_py.packing import joint_state
    from piezo_msgs_py.periods import Periods
    from piezo_msgs_py.topics import GAPS_TOPIC
    wall0 = 1_700_000_000_000_000_000
    p = Periods(1e-3)
    w = BagWriter(tmp_path / 'b', flush_period_s=1e9)
    w.open()
    w.add_topic('/state', 'sensor_msgs/msg/JointState')
    w.add_topic('/parameter_events', 'rcl_interfaces/msg/ParameterEvent')
    w.add_topic(GAPS_TOPIC, 'diagnostic_msgs/msg/DiagnosticStatus')
    for k in range(3000):  # run time k ms, received at 2 k ms
        t = wall0 + 2 * k * 1_000_000
        w.write('/state', serialize_message(joint_state(p.stamp(k), [0.0, 0.0])), t, t)
    snap = ParameterEvent(node='/adaptive_dither_pid', stamp=Time(sec=1_700_000_000))
    snap.new_parameters = [Parameter(name='k_p', value=ParameterValue(type=3, double_value=1.0))]
    change = ParameterEvent(node='/adaptive_dither_pid', stamp=Time(sec=1_700_000_002))
    change.changed_parameters = [Parameter(name='k_p',
                                           value=ParameterValue(type=3, double_value=2.0))]
    for ev in (snap, change):
        t = ev.stamp.sec * 10**9
        w.write('/parameter_events', serialize_message(ev), t, t)
    gap = DiagnosticStatus(name='/command', message='publisher restarted', values=[
        KeyValue(key='from_ns', value=str(wall0 + 4 * 10**9)),
        KeyValue(key='to_ns', value=str(wall0 + 5 * 10**9)),
        KeyValue(key='silence_s', value='1.0')])
    w.write(GAPS_TOPIC, serialize_message(gap), wall0 + 5 * 10**9, wall0 + 5 * 10**9)
    w.finish()
    events = _events(str(tmp_path / 'b'))
    assert [label for _, label in events] == [
        'adaptive_dither_pid.k_p=2.0', 'publisher restarted: /command (1.00 s)']
    assert events[0][0] == pytest.approx(1.0, abs=2e-3)  # 2 s of wall clock in
    assert events[1][0] == pytest.approx(2.0, abs=2e-3)  # 4 s in
