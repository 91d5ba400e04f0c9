"""BagWriter round trips: rclpy-serialised messages -> rosbag2 MCAP bag -> rosbags / mcap."""
from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import sys

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

from piezo_msgs_py.bag import (
    BagWriteError,
    BagWriter,
    DROPPED_KEY,
    MessageDefinitions,
    qos_profile_dict,
    SEPARATOR,
)
from piezo_msgs_py.bag_reader import (
    bag_info,
    BagError,
    decode,
    read_joint_states,
    read_parameter_events,
    read_trajectory_points,
)

T0 = 1_700_000_000_000_000_000
N = 300
SHARE = Path(sys.prefix) / 'share'


def joint_state(k: int) -> JointState:
    msg = JointState(name=['x', 'y'], position=[k * 1e-6, -k * 1e-6],
                     velocity=[0.5 * k, 0.25], effort=[float(k), 2.0])
    msg.header.stamp = Time(sec=k // 1000, nanosec=(k % 1000) * 1_000_000)
    msg.header.frame_id = 'stage'
    return msg


def trajectory(k: int) -> JointTrajectory:
    msg = JointTrajectory(joint_names=['x', 'y'])
    msg.header.stamp = Time(sec=k // 1000, nanosec=(k % 1000) * 1_000_000)
    msg.points = [JointTrajectoryPoint(positions=[k + i, -k - i], velocities=[1.0 * i, 2.0],
                                       accelerations=[3.0, 4.0 * i],
                                       time_from_start=Duration(nanosec=500_000 * i))
                  for i in range(3)]
    return msg


def parameter_event(k: int) -> ParameterEvent:
    msg = ParameterEvent(node='/dahl_plant', stamp=Time(sec=k))
    msg.new_parameters = [
        Parameter(name='gain', value=ParameterValue(type=3, double_value=0.5 * k)),
        Parameter(name='mode', value=ParameterValue(type=4, string_value='lockstep')),
        Parameter(name='axes', value=ParameterValue(type=9, string_array_value=['x', 'y']))]
    return msg


def diagnostics(k: int) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(
        level=b'\x00', name='plant', message=f'tick {k}',
        values=[KeyValue(key='rate_hz', value='1000')])])


SPEC = {  # topic -> (type, factory, every k-th step)
    '/state': ('sensor_msgs/msg/JointState', joint_state, 1),
    '/reference': ('trajectory_msgs/msg/JointTrajectory', trajectory, 1),
    '/parameter_events': ('rcl_interfaces/msg/ParameterEvent', parameter_event, 50),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', diagnostics, 10),
}


def write_bag(path: Path, n: int = N, finish: bool = True) -> dict[str, list]:
    """Write the SPEC topics; return topic -> [(log_ns, pub_ns, raw, msg)]."""
    written: dict[str, list] = {t: [] for t in SPEC}
    writer = BagWriter(path, flush_period_s=1e9)
    writer.open()
    writer.add_topic('/state', SPEC['/state'][0], [qos_profile_dict()])
    writer.add_topic('/reference', SPEC['/reference'][0], [qos_profile_dict(), qos_profile_dict(
        reliability='best_effort', durability='volatile')])
    writer.add_topic('/parameter_events', SPEC['/parameter_events'][0])
    writer.add_topic('/diagnostics', SPEC['/diagnostics'][0], [qos_profile_dict(
        history='keep_last', depth=10)])
    for k in range(n):
        for topic, (_, make, every) in SPEC.items():
            if k % every:
                continue
            msg = make(k)
            raw = serialize_message(msg)
            log_ns, pub_ns = T0 + k * 1_000_000 + 7, T0 + k * 1_000_000
            writer.write(topic, raw, log_ns, pub_ns)
            written[topic].append((log_ns, pub_ns, raw, msg))
    writer.add_dropped(0)
    if finish:
        writer.finish()
    else:
        writer.flush()
    return written


def assert_same(decoded, original) -> None:
    """Compare a rosbags message with an rclpy message field by field."""
    for name in original.get_fields_and_field_types():
        a, b = getattr(decoded, name), getattr(original, name)
        if hasattr(b, 'get_fields_and_field_types'):
            assert_same(a, b)
        elif isinstance(b, (list, tuple)) and b and hasattr(b[0], 'get_fields_and_field_types'):
            assert len(a) == len(b)
            for x, y in zip(a, b):
                assert_same(x, y)
        elif isinstance(b, bytes):
            assert bytes([a]) == b or a == b
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> tuple[Path, dict[str, list]]:
    path = tmp_path_factory.mktemp('w') / 'run1'
    return path, write_bag(path)


@pytest.mark.parametrize('target', ['dir', 'mcap'])
def test_rosbags_reads_every_message_back(bag, target):
    path, written = bag
    src = path if target == 'dir' else path / 'run1_0.mcap'
    typestore = get_typestore(Stores.ROS2_JAZZY)
    got: dict[str, list] = {t: [] for t in SPEC}
    with AnyReader([src], default_typestore=typestore) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: s[0] for t, s in SPEC.items()}
        for conn, log_ns, raw in reader.messages():
            got[conn.topic].append((log_ns, raw, decode(reader.typestore, raw, conn.msgtype)))
    for topic, items in written.items():
        assert len(got[topic]) == len(items), topic
        for (log_ns, _, raw, msg), (glog, graw, gmsg) in zip(items, got[topic]):
            assert glog == log_ns
            assert graw == raw  # the exact bytes rclpy produced
            assert_same(gmsg, msg)


def test_state_decodes_with_plain_rosbags(bag):
    """Full JointStates have no rmw_serialize slack: rosbags' strict decoder takes them."""
    path, written = bag
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == '/state']
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert [m.effort[0] for m in msgs] == [float(k) for k in range(N)]


def test_mcap_layout_matches_rosbag2(bag):
    path, written = bag
    with open(path / 'run1_0.mcap', 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        log_times = {}
        for _, channel, message in reader.iter_messages():
            log_times.setdefault(channel.topic, []).append((message.log_time,
                                                            message.publish_time))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert metadata['rosbag2'] == {'ROS_DISTRO': 'jazzy'}
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {s[0] for s in SPEC.values()}
    assert all(s.encoding == 'ros2msg' for s in schemas.values())
    js = schemas['sensor_msgs/msg/JointState'].data.decode()
    assert js.startswith((SHARE / 'sensor_msgs/msg/JointState.msg').read_text())
    assert SEPARATOR + 'MSG: std_msgs/Header\n' in js
    assert SEPARATOR + 'MSG: builtin_interfaces/Time\n' in js
    pe = schemas['rcl_interfaces/msg/ParameterEvent'].data.decode()
    for dep in ('builtin_interfaces/Time', 'rcl_interfaces/Parameter',
                'rcl_interfaces/ParameterValue'):
        assert pe.count(f'MSG: {dep}\n') == 1, dep
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    by_topic = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        topic = by_topic[channel.topic]['topic_metadata']
        assert summary.schemas[channel.schema_id].name == topic['type']
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == (
            topic['offered_qos_profiles'])
        assert channel.metadata['topic_type_hash'] == topic['type_description_hash']
        pkg, ns, typ = topic['type'].split('/')
        hashes = json.loads((SHARE / pkg / ns / f'{typ}.json').read_text())['type_hashes']
        assert topic['type_description_hash'] == hashes[0]['hash_string']
        assert topic['type_description_hash'].startswith('RIHS01_')
        assert summary.statistics.channel_message_counts[channel.id] == len(
            written[channel.topic]) == by_topic[channel.topic]['message_count']
    for topic, items in written.items():
        assert log_times[topic] == [(a, b) for a, b, _, _ in items]


def test_metadata_yaml_is_rosbag2_v9(bag):
    path, written = bag
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    total = sum(len(v) for v in written.values())
    first = min(items[0][0] for items in written.values())
    last = max(items[-1][0] for items in written.values())
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['message_count'] == total
    assert info['starting_time'] == {'nanoseconds_since_epoch': first}
    assert info['duration'] == {'nanoseconds': last - first}
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['files'] == [{'path': 'run1_0.mcap', 'starting_time': info['starting_time'],
                              'duration': info['duration'], 'message_count': total}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] == {DROPPED_KEY: '0'}
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        assert meta['serialization_format'] == 'cdr'
        assert entry['message_count'] == len(written[meta['name']])
        assert isinstance(meta['offered_qos_profiles'], list)
    ref = next(e for e in info['topics_with_message_count']
               if e['topic_metadata']['name'] == '/reference')['topic_metadata']
    assert [q['reliability'] for q in ref['offered_qos_profiles']] == ['reliable', 'best_effort']
    assert ref['offered_qos_profiles'][0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    with Reader(path) as reader:  # rosbags' own metadata parser agrees
        assert reader.message_count == total
        assert reader.duration == last - first + 1
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert len(qos['/reference']) == 2
    assert not (path / 'metadata.yaml.tmp').exists()


def test_reader_arrays(bag):
    path, written = bag
    js = read_joint_states(path, 'state')
    assert js['truncated'] is False
    assert js['position'].shape == (N, 2)
    np.testing.assert_array_equal(js['effort'][:, 0], np.arange(N, dtype=float))
    np.testing.assert_array_equal(js['position'][:, 1], -np.arange(N) * 1e-6)
    np.testing.assert_allclose(js['stamp'], np.arange(N) * 1e-3)
    assert js['t_ns'][0] == T0 + 7
    tr = read_trajectory_points(path, '/reference')
    np.testing.assert_array_equal(tr['positions'][:, 0], np.arange(N, dtype=float))
    np.testing.assert_array_equal(tr['accelerations'][0], [3.0, 0.0])
    assert (tr['n_points'] == 3).all()
    params = read_parameter_events(path)
    assert len(params) == 3 * len(written['/parameter_events'])
    assert (params[1].node, params[1].name, params[1].value, params[1].kind) == (
        '/dahl_plant', 'mode', 'lockstep', 'new')
    assert params[2].value == ['x', 'y']
    info = bag_info(path)
    assert info['topics']['/state'] == {'type': 'sensor_msgs/msg/JointState', 'count': N}
    assert info['duration'] == pytest.approx((N - 1) * 1e-3)
    assert info['custom_data'][DROPPED_KEY] == '0'
    calls = []
    read_joint_states(path, 'state', progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (N, N)


def test_unfinished_bag_holds_everything_up_to_the_last_flush(tmp_path):
    """A copy taken while the writer is open is what a SIGKILL leaves behind."""
    path = tmp_path / 'live'
    writer = BagWriter(path, flush_period_s=1e9)
    writer.open()
    writer.add_topic('/state', 'sensor_msgs/msg/JointState')
    for k in range(100):
        writer.write('/state', serialize_message(joint_state(k)), T0 + k)
    writer.flush()
    for k in range(100, 150):  # not flushed yet
        writer.write('/state', serialize_message(joint_state(k)), T0 + k)
    snapshot = tmp_path / 'snapshot' / 'live'
    shutil.copytree(path, snapshot)
    writer.finish()
    with Reader(snapshot) as reader:  # plain rosbags opens it
        assert reader.message_count == 100
        assert len(list(reader.messages())) == 100
    js = read_joint_states(snapshot, 'state')
    assert js['truncated'] is False
    np.testing.assert_array_equal(js['effort'][:, 0], np.arange(100.0))
    assert read_joint_states(path, 'state')['position'].shape == (150, 2)


def test_metadata_text_is_the_dump_of_the_metadata(tmp_path):
    """The flush's metadata.yaml comes from a template (numbers filled in): it must be what
    PyYAML makes of the metadata, through writes, new topics and custom data."""
    from piezo_msgs_py.bag import _dump
    writer = BagWriter(tmp_path / 'meta', flush_period_s=1e9)
    writer.open()
    assert writer.metadata_text() == _dump(writer.metadata())  # empty
    writer.add_topic('/state', 'sensor_msgs/msg/JointState',
                     [qos_profile_dict(depth=1000)])
    for k in range(30):
        writer.write('/state', serialize_message(joint_state(k)), T0 + 7 * k)
        assert writer.metadata_text() == _dump(writer.metadata())
    writer.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
    writer.write('/diagnostics', serialize_message(DiagnosticArray()), T0 - 5)
    writer.set_custom_data('run', 'tracking')
    writer.add_dropped(3)
    text = writer.metadata_text()
    assert text == _dump(writer.metadata())
    info = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert info['message_count'] == 31 and info['starting_time'] == {
        'nanoseconds_since_epoch': T0 - 5}
    assert info['custom_data'] == {DROPPED_KEY: '3', 'run': 'tracking'}
    writer.finish()


def test_truncated_file_is_read_partially_and_flagged(tmp_path):
    path = tmp_path / 'cut'
    writer = BagWriter(path, flush_period_s=1e9)
    writer.open()
    writer.add_topic('/state', 'sensor_msgs/msg/JointState')
    for k in range(400):
        writer.write('/state', serialize_message(joint_state(k)), T0 + k)
        if k % 100 == 99:
            writer.flush()  # one chunk per flush
    writer.finish()
    mcap = path / 'cut_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.6)])
    js = read_joint_states(path, 'state')
    assert js['truncated'] is True
    assert 100 <= len(js['t']) < 400
    np.testing.assert_array_equal(js['effort'][:, 0], np.arange(len(js['t']), dtype=float))
    assert bag_info(mcap)['truncated'] is True


def test_errors_are_one_line_bag_errors(tmp_path, bag):
    path, _ = bag
    with pytest.raises(BagError, match='does not exist'):
        read_joint_states(tmp_path / 'missing', 'state')
    with pytest.raises(BagError, match=r'has no topic /command \(topics: '):
        read_joint_states(path, 'command')
    with pytest.raises(BagError, match='is sensor_msgs/msg/JointState, not'):
        read_trajectory_points(path, 'state')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='not a rosbag2 bag'):
        bag_info(tmp_path / 'empty')
    bad = tmp_path / 'bad'
    shutil.copytree(path, bad)
    (bad / 'run1_0.mcap').write_bytes(b'this is not an mcap file' * 10)
    with pytest.raises(BagError, match='not an MCAP file') as err:
        bag_info(bad)
    assert '\n' not in str(err.value)
    flipped = tmp_path / 'flipped'
    shutil.copytree(path, flipped)
    data = bytearray((flipped / 'run1_0.mcap').read_bytes())
    middle = len(data) // 3
    data[middle:middle + 64] = bytes(64)
    (flipped / 'run1_0.mcap').write_bytes(bytes(data))
    with pytest.raises(BagError, match='corrupt') as err:
        read_joint_states(flipped, 'state')
    assert '\n' not in str(err.value)
    os.remove(flipped / 'run1_0.mcap')
    with pytest.raises(BagError, match='missing'):
        bag_info(flipped)


def test_writer_refuses_misuse(tmp_path):
    path = tmp_path / 'b'
    path.mkdir()
    (path / 'x').write_text('occupied')
    with pytest.raises(BagWriteError, match='exists already'):
        BagWriter(path).open()
    with BagWriter(tmp_path / 'c') as writer:
        writer.add_topic('/state', 'sensor_msgs/msg/JointState')
        with pytest.raises(BagWriteError, match='not registered'):
            writer.write('/other', b'\x00\x01\x00\x00', T0)
        with pytest.raises(BagWriteError, match='cannot add as'):
            writer.add_topic('/state', 'std_msgs/msg/Header')
        with pytest.raises(BagWriteError, match='no definition'):
            writer.add_topic('/nope', 'no_such_msgs/msg/Thing')
    with pytest.raises(BagWriteError, match='finished'):
        writer.write('/state', b'', T0)


def test_definitions_resolve_like_rosbag2():
    defs = MessageDefinitions([SHARE])
    text = defs.full_text('trajectory_msgs/msg/JointTrajectory')
    names = [line[5:] for line in text.split('\n') if line.startswith('MSG: ')]
    assert names == ['std_msgs/Header', 'builtin_interfaces/Time',
                     'trajectory_msgs/JointTrajectoryPoint', 'builtin_interfaces/Duration']
    assert MessageDefinitions.dependencies('Header h\nfloat64[3] a\n# pkg/Nope x\n', 'std_msgs') \
        == ['std_msgs/Header']


def test_reader_expands_a_multi_period_reference(tmp_path):
    """A reference of 2B + 1 points gives one row per period (point 2m, stamp + its offset);
    a one-point message one row."""
    path = tmp_path / 'multi'
    writer = BagWriter(path, flush_period_s=1e9)
    writer.open()
    writer.add_topic('/reference', 'trajectory_msgs/msg/JointTrajectory', [qos_profile_dict()])
    msg = JointTrajectory(joint_names=['x', 'y'])
    msg.header.stamp = Time(sec=2, nanosec=0)
    msg.points = [JointTrajectoryPoint(positions=[float(i), -float(i)], velocities=[0.0, 0.0],
                                       accelerations=[0.0, 0.0],
                                       time_from_start=Duration(nanosec=500_000 * i))
                  for i in range(2 * 4 + 1)]  # four periods of 1 ms
    one = JointTrajectory(joint_names=['x', 'y'], points=[JointTrajectoryPoint(
        positions=[9.0, 9.0], velocities=[0.0, 0.0])])
    one.header.stamp = Time(sec=2, nanosec=4_000_000)
    writer.write('/reference', serialize_message(msg), T0, T0)
    writer.write('/reference', serialize_message(one), T0 + 1, T0 + 1)
    writer.finish()
    tr = read_trajectory_points(path, '/reference')
    np.testing.assert_array_equal(tr['positions'][:, 0], [0.0, 2.0, 4.0, 6.0, 9.0])
    np.testing.assert_allclose(tr['stamp'], [2.0, 2.001, 2.002, 2.003, 2.004])
    assert tr['n_points'].tolist() == [9, 9, 9, 9, 1]
