"""piezo_msgs_py.cdr: the hand-written JointState / JointTrajectory bytes deserialize (rclpy) to
exactly the messages piezo_msgs_py.packing builds, and parse back to the same float64 values."""
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from piezo_msgs_py import cdr
from piezo_msgs_py.packing import joint_state, trajectory_msg
from piezo_msgs_py.periods import Periods


def test_cdr_round_trips_exactly():
    rng = np.random.default_rng(1)
    P = Periods(1e-3)
    for k in (0, 1, 999, 123456789):
        y, v, f = rng.normal(size=(3, 2))
        a = serialize_message(joint_state(P.stamp(k), y, v, f))
        s = P.stamp(k)
        b = cdr.joint_state_bytes(s.sec, s.nanosec, ['x', 'y'], list(y), list(v), list(f))
        assert deserialize_message(b, JointState) == joint_state(P.stamp(k), y, v, f)
        a = serialize_message(joint_state(P.stamp(k), effort=f))
        b = cdr.joint_state_bytes(s.sec, s.nanosec, ['x', 'y'], (), (), list(f))
        assert deserialize_message(b, JointState) == joint_state(P.stamp(k), effort=f)
        m = cdr.parse_joint_state(a)
        assert m.effort == list(f) and m.position == [] and m.header.stamp.nanosec == s.nanosec
        r, rd, rdd = rng.normal(size=(3, 3, 2))
        a = serialize_message(trajectory_msg(P.stamp(k), (0.0, 5e-4, 1e-3), r, rd, rdd))
        pts = [(list(r[j]), list(rd[j]), list(rdd[j]), (0, n))
               for j, n in enumerate((0, 500000, 1000000))]
        b = cdr.trajectory_bytes(s.sec, s.nanosec, ['x', 'y'], pts)
        assert deserialize_message(b, JointTrajectory) == trajectory_msg(
            P.stamp(k), (0.0, 5e-4, 1e-3), r, rd, rdd)
        m = cdr.parse_trajectory(a)
        assert [p.positions for p in m.points] == [list(x) for x in r]
        assert m.points[2].time_from_start.nanosec == 1000000
