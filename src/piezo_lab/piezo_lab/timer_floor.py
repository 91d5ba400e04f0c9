"""The rclpy floor of a 1 kHz loop: a bare node whose timer publishes one JointState per tick.

``python -m piezo_lab.timer_floor --duration S [--rate HZ]`` prints one JSON line:
``ticks``, ``cpu_s`` (this process, user + system, over the ticking time) and
``rclpy_timer_cpu_us_per_tick``. ``piezo-lab bench`` runs it on its own ROS domain in the same
run as the graph: what any rclpy node pays per period before it does any work.
"""
from __future__ import annotations

import argparse
import json
import os
import time


def main(argv: list[str] | None = None) -> int:
    """Tick for ``--duration`` seconds, then print the JSON line."""
    ap = argparse.ArgumentParser(prog='timer_floor', description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=5.0, help='ticking time [s]')
    ap.add_argument('--rate', type=float, default=1000.0, help='timer rate [Hz]')
    args = ap.parse_args(argv)
    import rclpy
    from rclpy.clock import Clock, ClockType
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('piezo_timer_floor')
    pub = node.create_publisher(JointState, 'timer_floor', 10)
    ticks = [0]

    def tick() -> None:
        msg = JointState()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.name = ['x', 'y']
        msg.position = [0.0, 0.0]
        pub.publish(msg)
        ticks[0] += 1

    node.create_timer(1.0 / args.rate, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
    from rclpy.experimental import EventsExecutor
    exe = EventsExecutor()
    exe.add_node(node)
    for _ in range(200):  # start-up work out of the measurement
        exe.spin_once(timeout_sec=0.01)
    c0, n0, t0 = os.times(), ticks[0], time.monotonic()
    while time.monotonic() - t0 < args.duration:
        exe.spin_once(timeout_sec=0.1)
    c1, n = os.times(), ticks[0] - n0
    cpu = (c1.user - c0.user) + (c1.system - c0.system)
    print(json.dumps(dict(ticks=n, cpu_s=cpu, rclpy_timer_cpu_us_per_tick=1e6 * cpu / max(n, 1),
                          rate_hz=args.rate)), flush=True)
    exe.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
