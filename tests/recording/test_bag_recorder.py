"""The real ``bag_recorder`` executable against a real 1 kHz publisher process over DDS."""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores

from piezo_msgs_py.bag import DROPPED_KEY
from piezo_msgs_py.bag_reader import bag_info, open_bag, read_joint_states, read_parameter_events

pytestmark = pytest.mark.ros

RECORDER = Path(sys.executable).with_name('bag_recorder')
RATE_HZ = 1000.0

PUBLISHER = textwrap.dedent('''
    """JointState at RATE Hz on TOPICS for DURATION s; position[0] = sequence number k."""
    import sys
    import threading
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    topics, rate, duration = sys.argv[1].split(','), float(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = Node('seq_publisher')
    node.declare_parameter('rate_hz', rate)
    node.declare_parameter('label', 'seq')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(JointState, t, qos) for t in topics]
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()  # answers the recorder's parameter service calls
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs):
        time.sleep(0.02)
    time.sleep(0.3)
    print('matched', flush=True)
    msg = JointState(name=['x', 'y'], velocity=[0.0, 0.0], effort=[0.0, 0.0])
    n = int(duration * rate)
    t0 = time.monotonic()
    for k in range(n):
        while time.monotonic() < t0 + k / rate:
            time.sleep(0.0002)
        msg.header.stamp.sec, msg.header.stamp.nanosec = k // 1000, (k % 1000) * 1000000
        msg.position = [float(k), -float(k)]
        for p in pubs:
            p.publish(msg)
        if k == n // 2:
            print('half', time.time_ns(), flush=True)
    print('published', n, time.monotonic() - t0, flush=True)
    time.sleep(1.0)  # keep the parameter services up for the recorder
    executor.shutdown()
    spinner.join()
    node.destroy_node()
    rclpy.try_shutdown()
''')


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1')
    return env


def start_recorder(bag: Path, env: dict[str, str], *params: str) -> subprocess.Popen:
    args = [str(RECORDER), '--ros-args', '-p', f'output:={bag}']
    for p in params:
        args += ['-p', p]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline()  # printed once the bag exists
    assert f'recording to {bag}' in line, line + proc.stderr.read() if not line else line
    return proc


def start_publisher(tmp_path: Path, env: dict[str, str], topics: str,
                    duration: float) -> subprocess.Popen:
    script = tmp_path / 'seq_publisher.py'
    script.write_text(PUBLISHER)
    return subprocess.Popen([sys.executable, str(script), topics, str(RATE_HZ), str(duration)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen, sig: int) -> tuple[int, str, str]:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    return proc.returncode, out, err


def sequence(js: dict) -> np.ndarray:
    return js['position'][:, 0].astype(int)


def test_records_every_message_and_parameters_then_stops_cleanly_on_sigint(tmp_path):
    env = ros_env(71)
    bag = tmp_path / 'run'
    recorder = start_recorder(bag, env)
    publisher = start_publisher(tmp_path, env, 'state,command', 3.0)
    pub_out, pub_err = publisher.communicate(timeout=40)
    assert publisher.returncode == 0, pub_err
    n = int(3.0 * RATE_HZ)
    rc, out, err = stop(recorder, signal.SIGINT)
    assert rc == 0, err
    assert 'Traceback' not in err, err
    assert 'bag closed' in err and '0 dropped' in err, err

    info = bag_info(bag)
    assert info['truncated'] is False
    assert info['custom_data'][DROPPED_KEY] == '0'
    for topic in ('/state', '/command'):
        assert info['topics'][topic]['count'] == n
        js = read_joint_states(bag, topic)
        np.testing.assert_array_equal(np.sort(sequence(js)), np.arange(n))
        assert (np.diff(js['t_ns']) >= 0).all()
        np.testing.assert_allclose(js['stamp'], sequence(js) * 1e-3, atol=1e-9)
    assert info['topics']['/diagnostics']['count'] >= 2
    assert '/rosout' in info['topics']

    params = {(p.node, p.name): p for p in read_parameter_events(bag)}
    assert params[('/seq_publisher', 'rate_hz')].value == RATE_HZ
    assert params[('/seq_publisher', 'label')].value == 'seq'
    assert params[('/seq_publisher', 'rate_hz')].kind == 'new'
    assert params[('/bag_recorder', 'output')].value == str(bag)

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=typestore) as reader:  # strict rosbags decode
        count = 0
        last = {}
        for conn, _, raw in reader.messages():
            last[conn.topic] = reader.deserialize(raw, conn.msgtype)
            count += 1
        assert count == info['message_count']
    values = {kv.key: kv.value for kv in last['/diagnostics'].status[0].values}
    assert values['messages_dropped'] == '0'
    assert values['bag_path'] == str(bag)
    assert int(values['messages_written']) > 0
    assert '/state' in values['topics']


def test_sigkill_leaves_a_readable_bag_up_to_the_last_flush(tmp_path):
    env = ros_env(72)
    bag = tmp_path / 'killed'
    flush_s = 0.5
    recorder = start_recorder(bag, env, f'flush_period_s:={flush_s}', 'topics:=[state]')
    publisher = start_publisher(tmp_path, env, 'state', 3.0)
    assert publisher.stdout.readline().startswith('matched')
    half = publisher.stdout.readline().split()
    assert half[0] == 'half'
    time.sleep(0.2)
    t_kill = time.time_ns()
    recorder.kill()
    recorder.communicate(timeout=10)
    publisher.communicate(timeout=30)

    with open_bag(bag) as b:
        truncated = b.truncated
    if not truncated:  # the usual case: the footer was complete when the kill came
        with Reader(bag) as reader:
            assert reader.message_count > 0
    js = read_joint_states(bag, 'state')
    seq = sequence(js)
    assert len(seq) > 0
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # nothing lost before the end
    lag = (t_kill - js['t_ns'][-1]) * 1e-9
    assert 0.0 <= lag <= flush_s + 0.35, lag  # holds everything up to about the last flush
    assert int(half[1]) <= js['t_ns'][-1] + int((flush_s + 0.1) * 1e9)


def test_sigterm_closes_the_bag_cleanly(tmp_path):
    env = ros_env(73)
    bag = tmp_path / 'term'
    recorder = start_recorder(bag, env, 'topics:=[/diagnostics]')
    time.sleep(2.5)
    rc, out, err = stop(recorder, signal.SIGTERM)
    assert rc == 0, err
    assert 'Traceback' not in err, err
    with Reader(bag) as reader:
        # the topics asked for, plus the parameter snapshots (always on /parameter_events)
        assert {c.topic for c in reader.connections} == {'/diagnostics', '/parameter_events'}
        assert reader.message_count >= 1


EXPIRING = textwrap.dedent('''
    """N publishers of String "i k" on 'log_stream', transient local, lifespan 0.3 s, 100 Hz
    each, for DURATION s (the QoS of rcl's /rosout writers, shorter)."""
    import sys
    import time

    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    n, duration = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('expiring_publisher')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     lifespan=Duration(seconds=0.3))
    pubs = [node.create_publisher(String, 'log_stream', qos) for _ in range(n)]
    print('publishing', flush=True)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < duration:
        for i, p in enumerate(pubs):
            p.publish(String(data=f'{i} {k}'))
        k += 1
        time.sleep(0.01)
    print('published', k, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
''')


def test_a_late_recorder_loses_nothing_of_a_history_that_expires(tmp_path):
    """A recorder that joins publishers whose transient local history has a finite lifespan
    (as /rosout's do) records them from its start: taking that history, Fast DDS reported
    the samples that expired while it was replayed as lost (17 in 10 joins measured)."""
    from piezo_msgs_py.bag_reader import dropped_by_topic

    env = ros_env(74)
    script = tmp_path / 'expiring.py'
    script.write_text(EXPIRING)
    publisher = subprocess.Popen([sys.executable, str(script), '8', '6'], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert publisher.stdout.readline().startswith('publishing')
    time.sleep(1.5)  # every history full, its oldest samples about to expire
    bag = tmp_path / 'late'
    recorder = start_recorder(bag, env, 'topics:=[log_stream]')
    out, err = publisher.communicate(timeout=40)
    assert publisher.returncode == 0, err
    rc, _, rec_err = stop(recorder, signal.SIGINT)
    assert rc == 0, rec_err
    assert 'log_stream [std_msgs/msg/String] reliable/volatile' in rec_err, rec_err
    assert bag_info(bag)['custom_data'][DROPPED_KEY] == '0', rec_err
    assert dropped_by_topic(bag) == {}
    typestore = get_typestore(Stores.ROS2_JAZZY)
    seen: dict[int, list[int]] = {}
    with AnyReader([bag], default_typestore=typestore) as reader:
        conns = [c for c in reader.connections if c.topic == '/log_stream']
        for conn, _, raw in reader.messages(connections=conns):
            i, k = map(int, reader.deserialize(raw, conn.msgtype).data.split())
            seen.setdefault(i, []).append(k)
    assert sorted(seen) == list(range(8))
    for ks in seen.values():  # each publisher's samples from the recorder's start, every one
        assert len(ks) > 100 and ks == list(range(ks[0], ks[0] + len(ks))), ks[:5]
