"""A bare rclpy ping-pong between two processes: the DDS + rclpy floor of one round trip.

The baseline ``piezo-lab bench`` compares the graph's latency with, measured in the same run:
``ping`` publishes a ``sensor_msgs/JointState`` shaped like the plant's ``state`` (stamp,
names, two positions, velocities, efforts) on ``ping`` at the command rate (steady timer);
``echo`` answers each with a JointState shaped like ``command`` (stamp, names, two efforts)
on ``pong``; ``ping`` records the round trip (monotonic clock, same process). Both use the
control QoS of the contract and plain ``rclpy.spin`` (SingleThreadedExecutor), no node base
class, no parameters of ours: the floor a graph hop cannot beat with stock rclpy.

Run: ``python -m piezo_controllers.pingpong echo`` and, in another process,
``python -m piezo_controllers.pingpong ping --duration 10``; ``ping`` prints one JSON line
(``rtt_p50_us``, ``rtt_p99_us``, ``rtt_max_us``, ``samples``, ``lost``) and both exit.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _qos():
    from piezo_msgs_py import topics as tp
    return tp.qos_profile(tp.STATE)


def _executor():
    """SingleThreadedExecutor (what rclpy.spin uses); $PINGPONG_EXECUTOR=events for the
    EventsExecutor (comparison runs only)."""
    import os
    if os.environ.get('PINGPONG_EXECUTOR') == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def echo(duration: float) -> int:
    """Answer every ping until ``duration`` seconds pass or a ping with stamp.sec < 0."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('pingpong_echo')
    pub = node.create_publisher(JointState, 'pong', _qos())
    names = ['x', 'y']

    def on_ping(msg) -> None:
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = names
        out.effort = list(msg.position)
        pub.publish(out)

    node.create_subscription(JointState, 'ping', on_ping, _qos())
    exe = _executor()
    exe.add_node(node)
    end = time.monotonic() + duration
    try:
        while rclpy.ok() and time.monotonic() < end:  # what rclpy.spin does, with an end
            exe.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def ping(duration: float, rate: float, warmup: float = 1.0, wait: float = 20.0) -> dict:
    """Ping at ``rate`` [Hz] for ``duration`` [s] after ``warmup``; return the statistics."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.clock import Clock, ClockType
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('pingpong_ping')
    pub = node.create_publisher(JointState, 'ping', _qos())
    n_max = int((duration + warmup) * rate) + 10
    sent = np.zeros(n_max)
    rtt = np.full(n_max, np.nan)
    state = {'seq': 0}
    names = ['x', 'y']

    def on_pong(msg) -> None:
        k = msg.header.stamp.nanosec
        if 0 <= k < n_max:
            rtt[k] = time.monotonic() - sent[k]

    def on_timer() -> None:
        k = state['seq']
        if k >= n_max:
            return
        msg = JointState()
        msg.header.stamp = Time(sec=0, nanosec=k)
        msg.name = names
        msg.position = [1e-6 * k, 2e-6]
        msg.velocity = [0.0, 0.0]
        msg.effort = [0.0, 0.0]
        sent[k] = time.monotonic()
        pub.publish(msg)
        state['seq'] = k + 1

    node.create_subscription(JointState, 'pong', on_pong, _qos())
    exe = _executor()
    exe.add_node(node)
    deadline = time.monotonic() + wait
    while node.count_subscribers('ping') < 1 or node.count_publishers('pong') < 1:
        exe.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise RuntimeError('pingpong: no echo process')
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        exe.spin_once(timeout_sec=0.05)
    node.create_timer(1.0 / rate, on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
    end = time.monotonic() + duration + warmup + 0.2
    while time.monotonic() < end:
        exe.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    n = state['seq']
    skip = int(warmup * rate)
    r = rtt[skip:n]
    got = r[np.isfinite(r)] * 1e6
    if got.size == 0:
        raise RuntimeError('pingpong: no pong received')
    return dict(rtt_p50_us=float(np.median(got)), rtt_p99_us=float(np.percentile(got, 99)),
                rtt_max_us=float(got.max()), samples=int(got.size),
                lost=int(r.size - got.size), rate_hz=rate)


def main(argv: list[str] | None = None) -> int:
    """``python -m piezo_controllers.pingpong {ping,echo}``."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('role', choices=('ping', 'echo'))
    p.add_argument('--duration', type=float, default=10.0, help='measured time [s]')
    p.add_argument('--rate', type=float, default=1000.0, help='ping rate [Hz]')
    a = p.parse_args(argv)
    if a.role == 'echo':
        return echo(a.duration)
    print(json.dumps(ping(a.duration, a.rate)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
