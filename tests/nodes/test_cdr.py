"""piezo_msgs_py.cdr: the hand-written JointState / JointTrajectory bytes (and sample blocks)
deserialize (rclpy) to exactly the messages piezo_msgs_py.packing builds, and parse back to the
same float64 values."""
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from piezo_msgs_py import cdr
from piezo_msgs_py.packing import joint_state, sample_block, SampleBlock, trajectory_msg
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


def test_a_sample_block_carries_each_sample_exactly_and_reads_back_per_sample():
    rng = np.random.default_rng(2)
    P = Periods(1e-3)
    for ks in ((0,), (999, 1000, 1001, 1002, 1003),
               (123456789, 123456791, 123457000)):  # gaps are allowed
        samples = [joint_state(P.stamp(k), *rng.normal(size=(3, 2))) for k in ks]
        block = SampleBlock()
        for m in samples:
            block.add(m.header.stamp, m.position, m.velocity, m.effort)
        assert len(block) == len(ks)
        raw = block.take()
        assert block.take() is None  # taken: empty again
        assert deserialize_message(raw, JointTrajectory) == sample_block(samples)
        for msg in (cdr.parse_trajectory(raw), deserialize_message(raw, JointTrajectory)):
            back = cdr.samples_of(msg)
            assert [P.index(m.header.stamp) for m in back] == list(ks)
            for got, want in zip(back, samples):
                assert got.name == ['x', 'y']
                assert (got.position, got.velocity, got.effort) == (
                    list(want.position), list(want.velocity), list(want.effort))


def test_a_sample_block_copies_what_it_is_given():
    """A stage reuses its arrays between periods: the block keeps the values of the add."""
    y = np.array([1.0, 2.0])
    block = SampleBlock()
    block.add(Periods(1e-3).stamp(0), y)
    y[:] = 0.0
    assert cdr.samples_of(cdr.parse_trajectory(block.take()))[0].position == [1.0, 2.0]


def _point_by_point(names, points) -> bytes:
    """A JointTrajectory written field by field (``cdr._Writer``), for comparison."""
    w = cdr._Writer()
    w.time(5, 7)
    w.string('')
    w.strings(names)
    w.u32(len(points))
    for pos, vel, acc, eff, (ds, dns) in points:
        for values in (pos, vel, acc, eff):
            w.doubles(values)
        w.time(ds, dns)
    return bytes(w.buf)


def test_points_of_one_layout_are_written_and_read_in_one_call():
    """The one-struct-call path (points of one layout) against field-by-field writing and
    rclpy: the same bytes, and rclpy's messages read back to the same numbers, for point
    counts and names that put the points at either alignment; a point of another size takes
    the point-by-point path."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectoryPoint
    rng = np.random.default_rng(3)
    for names in (['x', 'y'], ['x'], ['axis_a', 'b', 'c']):
        for n in (1, 2, 3, 7, 21, 200):
            for sizes in ((2, 2, 2, 0), (2, 2, 0, 2), (1, 0, 3, 0), (0, 0, 0, 0)):
                odd = n // 2 if n > 2 and sizes == (2, 2, 0, 2) else None  # one 1-effort
                points = [tuple(rng.normal(size=k if not (i == odd and f == 3) else 1)
                                .tolist() for f, k in enumerate(sizes)) + ((i, 3 * i),)
                          for i in range(n)]
                msg = JointTrajectory(joint_names=names)
                msg.header.stamp.sec, msg.header.stamp.nanosec = 5, 7
                for pos, vel, acc, eff, (ds, dns) in points:
                    msg.points.append(JointTrajectoryPoint(
                        positions=pos, velocities=vel, accelerations=acc, effort=eff,
                        time_from_start=Duration(sec=ds, nanosec=dns)))
                got = cdr.parse_trajectory(serialize_message(msg))
                assert (got.arrays is not None) == (odd is None), (names, n, sizes)
                # the last point's time_from_start without parsing (a stale check's span)
                last = points[-1][-1][0] * 1_000_000_000 + points[-1][-1][1]
                assert cdr.raw_last_offset_ns(serialize_message(msg)) == (
                    last if odd is None else None), (names, n, sizes)
                assert [(p.positions, p.velocities, p.accelerations, p.effort,
                         (p.time_from_start.sec, p.time_from_start.nanosec))
                        for p in got.points] == points
                if sizes[3] == 0:  # what trajectory_bytes writes: no effort
                    raw = cdr.trajectory_bytes(5, 7, names, [(a, b, c, t)
                                                             for a, b, c, _, t in points])
                    assert raw == _point_by_point(names, points)
                    assert deserialize_message(raw, JointTrajectory) == msg
                if sizes[2] == 0:  # what a sample block writes: no accelerations
                    raw = cdr.sample_block_bytes(names, [(5 + ds, 7 + dns, a, b, e)
                                                         for a, b, _, e, (ds, dns) in points])
                    assert raw == _point_by_point(names, points)
                    assert deserialize_message(raw, JointTrajectory) == msg
