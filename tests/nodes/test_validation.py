"""The pure input checks (piezo_msgs_py.validation) and parameter validation, without ROS.

Property-based (hypothesis): any JointState / reference built from hostile values is either
refused with a reason or, when accepted, carries exactly two finite values within the range;
any parameter value the ParamSpec layer accepts passes the node's builder or is refused by it
with a ValueError, never anything else, and an accepted value is finite and within range.
"""
import math
from types import SimpleNamespace as NS

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from piezo_controllers import parameters as cp
from piezo_msgs_py import validation as v
from piezo_msgs_py.params import defaults
from piezo_stage_sim.parameters import build_plant_config, plant_specs

FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, 1e-6, -1e-6, 1e300, -1e300, 150e-6, 151e-6]))
ARRAYS = st.lists(FLOATS, min_size=0, max_size=4)
NAMES = st.one_of(st.just(['x', 'y']), st.lists(st.sampled_from(['x', 'y', 'z', '', 'X']),
                                               max_size=3))
STAMPS = st.builds(lambda s, n: NS(sec=s, nanosec=n), st.integers(-5, 2**31),
                   st.integers(-1, 2 * 10**9))


def js(name=('x', 'y'), position=(), velocity=(), effort=(), stamp=None):
    return NS(header=NS(stamp=stamp or NS(sec=1, nanosec=0)), name=list(name),
              position=list(position), velocity=list(velocity), effort=list(effort))


def ref(positions, velocities=((0, 0),) * 3, accelerations=((0, 0),) * 3, names=('x', 'y'),
        times=(0, 500_000, 1_000_000)):
    pts = [NS(positions=list(p), velocities=list(vv), accelerations=list(a),
              time_from_start=NS(sec=0, nanosec=t))
           for p, vv, a, t in zip(positions, velocities, accelerations, times)]
    return NS(header=NS(stamp=NS(sec=0, nanosec=0)), joint_names=list(names), points=pts)


def test_good_messages_pass():
    u, reason = v.check_command(js(effort=[1.0, -2.0]))
    assert reason is None and u.tolist() == [1.0, -2.0]
    y, reason = v.check_state(js(position=[1e-6, 0.0], velocity=[0, 0], effort=[0, 0]))
    assert reason is None
    arrays, reason = v.check_reference(ref([(1e-6, 0)] * 3))
    assert reason is None and arrays[0].shape == (3, 2)


@pytest.mark.parametrize('msg, check, word', [
    (js(effort=[math.nan, 0.0]), v.check_command, 'finite'),
    (js(effort=[math.inf, 0.0]), v.check_command, 'finite'),
    (js(effort=[1.0]), v.check_command, '2 values'),
    (js(effort=[1.0, 2.0, 3.0]), v.check_command, '2 values'),
    (js(name=['x'], effort=[1.0, 2.0]), v.check_command, 'name'),
    (js(name=['y', 'x'], effort=[1.0, 2.0]), v.check_command, 'name'),
    (js(name=['x', 'z'], effort=[1.0, 2.0]), v.check_command, 'name'),
    (js(effort=[1.0, 2.0], velocity=[math.nan, 0]), v.check_command, 'velocity'),
    (js(effort=[1.0, 2.0], stamp=NS(sec=-1, nanosec=0)), v.check_command, 'stamp'),
    (js(effort=[500.0, 0.0]), v.check_feedback, 'outside'),
    (js(position=[-1e-9, 0.0]), v.check_dither_amplitude, 'outside'),
    (ref([(1e-3, 0)] * 3), v.check_reference, 'outside'),
    (ref([(0, 0)] * 2), v.check_reference, '2B+1 points'),
    (ref([(0, 0)] * 4, ((0, 0),) * 4, ((0, 0),) * 4, times=(0, 1, 2, 3)), v.check_reference,
     '2B+1 points'),
    (ref([(0, 0)] * 3, names=('x',)), v.check_reference, 'joint_names'),
    (ref([(0, 0)] * 3, velocities=((math.nan, 0),) * 3), v.check_reference, 'finite'),
    (ref([(0, 0)] * 3, times=(0, 0, 0)), v.check_reference, 'time_from_start'),
])
def test_bad_messages_are_refused_with_a_reason(msg, check, word):
    value, reason = check(msg)
    assert value is None and word in reason


@settings(max_examples=400, deadline=None)
@given(name=NAMES, position=ARRAYS, velocity=ARRAYS, effort=ARRAYS, stamp=STAMPS)
def test_any_joint_state_is_refused_or_sane(name, position, velocity, effort, stamp):
    msg = js(name, position, velocity, effort, stamp)
    for check, field, lim in ((v.check_command, effort, math.inf),
                              (v.check_feedback, effort, v.VOLTAGE_RANGE_V),
                              (v.check_state, position, math.inf)):
        value, reason = check(msg)
        if reason is None:
            assert name == ['x', 'y'] and value.shape == (2,)
            assert np.all(np.isfinite(value)) and np.all(np.abs(value) <= lim)
            assert value.tolist() == [float(f) for f in field]
        else:
            assert value is None and isinstance(reason, str) and reason


def test_a_reference_may_carry_several_periods():
    n = 2 * 4 + 1  # four periods of Ts = 1 ms
    pos = [(1e-6 * i, -1e-6 * i) for i in range(n)]
    zeros = ((0, 0),) * n
    arrays, reason = v.check_reference(ref(pos, zeros, zeros,
                                           times=[500_000 * i for i in range(n)]), period=1e-3)
    assert reason is None and arrays[0].shape == (n, 2)
    assert arrays[0][2 * 3].tolist() == [6e-6, -6e-6]  # period 3 starts at point 6
    assert v.reference_periods(n) == 4
    # points that are not Ts/2 apart are refused when the period is known
    _, reason = v.check_reference(ref(pos, zeros, zeros, times=[400_000 * i for i in range(n)]),
                                  period=1e-3)
    assert 'expected' in reason
    # more periods than a message may carry
    big = 2 * (v.MAX_REFERENCE_PERIODS + 1) + 1
    _, reason = v.check_reference(ref([(0, 0)] * big, ((0, 0),) * big, ((0, 0),) * big,
                                      times=range(big)))
    assert '2B+1' in reason


@settings(max_examples=300, deadline=None)
@given(pos=st.lists(st.lists(FLOATS, min_size=2, max_size=2), min_size=3, max_size=3),
       vel=st.lists(st.lists(FLOATS, min_size=1, max_size=3), min_size=3, max_size=3))
def test_any_reference_is_refused_or_within_travel(pos, vel):
    arrays, reason = v.check_reference(ref(pos, vel))
    if reason is None:
        r, rd, _ = arrays
        assert np.all(np.abs(r) <= v.TRAVEL_M) and np.all(np.isfinite(rd))
    else:
        assert arrays is None


def test_stamp_window_refuses_past_and_future_and_follows_a_restart():
    w = v.StampWindow(ahead=100, behind=100, resync_after=5)
    assert w.check(1000)[0]
    assert w.check(1001)[0]
    ok, reason, _ = w.check(10**9)
    assert not ok and 'future' in reason
    ok, reason, _ = w.check(10)
    assert not ok and 'past' in reason
    assert w.check(1002)[0] and w.latest == 1002   # the window is unchanged by refusals
    # a restarted plant: 0, 1, 2, ... is followed after 5 consistent stamps
    results = [w.check(k, payload=f'message {k}') for k in range(5)]
    assert [r[0] for r in results] == [False] * 4 + [True] and results[-1][2]
    assert w.latest == 4 and w.check(5)[0]
    # the refused stamps that started it come back with their payloads, so a node can use
    # what their messages carried
    assert w.joined == tuple((k, f'message {k}') for k in range(5))


def test_stamp_window_never_goes_back_to_a_stale_backlog():
    # a (re)started node hears the live graph at 5000, then a backlog of old, consistent
    # stamps (its readers had them queued): it keeps the live time line and refuses them
    w = v.StampWindow(ahead=100, behind=100, resync_after=5)
    assert w.check(5000)[0]
    results = [w.check(k) for k in range(3000, 3400)]
    assert not any(ok for ok, _, _ in results)
    assert all('past' in reason for _, reason, _ in results)
    assert w.latest == 5000 and w.resyncs == 0 and w.check(5001)[0]


def test_stamp_window_moves_forward_after_an_outage():
    # the first stamp heard was stale (3000); the live ones (5000, 5005, ...) take over after
    # 5 consistent ones: the node is not stuck on its backlog
    w = v.StampWindow(ahead=100, behind=100, resync_after=5)
    assert w.check(3000)[0]
    assert w.check(5000)[0] is False
    assert w.check(9000)[0] is False  # inconsistent with 5000: the run starts again
    results = [w.check(5000 + 5 * i) for i in range(5)]
    assert [ok for ok, _, _ in results] == [False] * 4 + [True] and results[-1][2]
    assert [k for k, _ in w.joined] == [5000, 5005, 5010, 5015, 5020]
    assert w.latest == 5020 and w.check(5025)[0] and not w.check(3001)[0]


def test_only_the_clock_input_starts_a_new_time_line():
    # a restarted plant: its state (the clock) counts 0, 1, 2, ... while references of the
    # old time line, still in flight, keep coming; they neither interrupt the run nor, once
    # the node followed the plant, pull it back
    w = v.StampWindow(ahead=100, behind=100, resync_after=5)
    assert w.check(7000)[0]
    out = []
    for k in range(5):
        assert w.check(7001 + k, clock=False)[0]  # old line, in the window: accepted
        out.append(w.check(k))
    assert [ok for ok, _, _ in out] == [False] * 4 + [True] and out[-1][2]
    assert w.latest == 4
    stragglers = [w.check(7010 + i, clock=False) for i in range(20)]
    assert not any(ok or resync for ok, _, resync in stragglers)
    assert w.latest == 4 and w.check(5)[0]


def test_a_restart_first_heard_late_is_followed_as_far_as_the_old_line_was_quiet():
    # realtime, 200 Hz: the old line stops at 14011; the restarted plant's first references
    # reach the node 3.5 s later, from period 685 (its first 0.5 s were lost on the way):
    # 685 periods are within the 700 of silence, so the node follows; without a wall clock
    # (lockstep) a past line must start within `ahead` of period 0, so it does not
    now = [100.0]
    w = v.StampWindow(ahead=200, behind=200, resync_after=5, period=0.005,
                      wall_clock=lambda: now[0])
    lockstep = v.StampWindow(ahead=200, behind=200, resync_after=5)
    for k in range(13000, 14012, 20):
        now[0] += 0.1
        assert w.check(k)[0] and lockstep.check(k)[0]
    now[0] += 3.5
    assert w.restart_reach() == 200 + 700
    assert not w.too_old(685) and lockstep.too_old(1685)
    out = [w.check(685 + 20 * i) for i in range(5)]
    assert [ok for ok, _, _ in out] == [False] * 4 + [True] and out[-1][2]
    assert w.latest == 765 and w.resyncs == 1
    assert not any(lockstep.check(685 + 20 * i)[0] for i in range(5))
    # once followed, the line is live again: the reach is back to `ahead`
    now[0] += 0.1
    assert w.check(785)[0] and w.restart_reach() == 200


def test_a_live_line_keeps_a_backlog_out_however_long_the_node_ran():
    # the clock line never went quiet: the reach stays `ahead`, as without a wall clock
    now = [0.0]
    w = v.StampWindow(ahead=100, behind=100, resync_after=5, period=0.001,
                      wall_clock=lambda: now[0])
    for k in range(0, 60000, 20):
        now[0] += 0.02
        w.check(k)
    assert w.restart_reach() == 100 and w.too_old(501)
    assert not any(w.check(k)[0] for k in range(300, 500, 20)) and w.resyncs == 0


def test_too_old_is_what_the_window_refuses_whatever_it_carries():
    w = v.StampWindow(ahead=100, behind=100, resync_after=5)
    assert not w.too_old(0)  # nothing heard yet
    w.check(5000)
    assert not w.too_old(4900) and not w.too_old(4900, clock=False)  # inside the window
    assert w.too_old(4899, clock=False) and w.too_old(3000, clock=False)
    # the clock input: a past stamp a restart's run from near 0 may reach is judged
    assert w.too_old(501) and w.too_old(4899)
    assert not w.too_old(500) and not w.too_old(0)
    # a stale one is dropped unparsed: already used, or too old
    assert w.stale(4950, last_used=4960) and not w.stale(4970, last_used=4960)
    assert w.stale(3000, last_used=4960, clock=False) and not w.stale(10**6, last_used=4960)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(-10**6, 10**6), st.booleans()), max_size=40),
       st.integers(-10**6, 10**6), st.booleans(), st.booleans())
def test_a_stamp_too_old_is_refused_and_never_starts_a_time_line(history, k, clock, wall):
    import copy
    now = [0.0]
    w = v.StampWindow(ahead=50, behind=50, resync_after=3, period=0.001,
                      wall_clock=(lambda: now[0]) if wall else None)
    for j, c in history:
        now[0] += 0.01 * (abs(j) % 7)  # quiet spells of 0 .. 60 periods
        w.check(j, clock=c)
    if w.too_old(k, clock):  # dropped unparsed: check would have refused it
        ok, reason, resync = copy.deepcopy(w).check(k, clock=clock)
        assert not ok and not resync and 'past' in reason


def test_prune_periods_drops_old_pending_inputs_of_every_store():
    y = {k: k for k in range(0, 50)}
    r = {k: k for k in range(40, 60)}
    assert v.prune_periods((y, r), 45) == 45  # periods 0..44, counted once
    assert min(y) == 45 and min(r) == 45 and len(y) == 5 and len(r) == 15
    assert v.prune_periods((y, r), 45) == 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(-10**12, 10**12), max_size=30))
def test_random_stamps_never_move_the_window_without_consistency(ks):
    w = v.StampWindow(ahead=50, behind=50, resync_after=5)
    w.check(10**6)
    for k in ks:
        before = w.latest
        ok, reason, resync = w.check(k)
        if ok and not resync:
            assert before - 50 <= k <= before + 50
        assert ok or reason


# parameters: the pure validation layer (ParamSpec.check + the node's builder) -------------

NODE_SPECS = {'dahl_plant': (plant_specs('lab'), build_plant_config),
              'trajectory_generator': (cp.TRAJECTORY_SPECS, cp.build_trajectory_config),
              'adaptive_dither_pid': (cp.ADAPTIVE_SPECS, cp.build_adaptive_config),
              'inverse_dahl_feedforward': (cp.FEEDFORWARD_SPECS, cp.build_feedforward_config)}
HOSTILE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63),
                    st.booleans(), st.text(max_size=8), st.sampled_from(
                        [0.0, -0.0, 1e308, -1e308, 5e-324, 0, -1, 2**31, 'ramp', 'hold',
                         'sine', 'x']))


def judge(specs, build, changes):
    """What ParameterSet.validate does (without a node): (reason, config)."""
    by_name = {s.name: s for s in specs}
    values = defaults(specs)
    for name, value in changes.items():
        spec = by_name.get(name)
        if spec is None:
            return 'unknown', None
        if spec.read_only:
            return 'read-only', None
        reason = spec.check(value)
        if reason:
            return reason, None
    values.update({n: (float(x) if by_name[n].kind == 'double' else x)
                   for n, x in changes.items()})
    try:
        return None, build(values)
    except ValueError as exc:
        return str(exc), None


@settings(max_examples=600, deadline=None)
@given(node=st.sampled_from(sorted(NODE_SPECS)), data=st.data())
def test_hostile_parameter_sets_never_land_an_invalid_value(node, data):
    specs, build = NODE_SPECS[node]
    names = [s.name for s in specs] + ['no_such_param', 'safety.u_mx']
    changes = data.draw(st.dictionaries(st.sampled_from(names), HOSTILE, min_size=1,
                                        max_size=3))
    reason, config = judge(specs, build, changes)
    if reason is None:
        by_name = {s.name: s for s in specs}
        for n, x in changes.items():
            assert by_name[n].check(x) is None
            if by_name[n].kind == 'double':
                assert math.isfinite(float(x))
        if node == 'dahl_plant':
            g = config.guard
            assert -100.0 <= g.u_min < g.u_max <= 100.0 and 0 < g.max_slew <= 1e5
    else:
        assert config is None and isinstance(reason, str)


@pytest.mark.parametrize('changes', [
    {'safety.u_min': 50.0, 'safety.u_max': 40.0},        # contradictory pair
    {'safety.u_max': 150.0},                              # wider than the hardware
    {'safety.max_slew': 2e5},
    {'safety.max_slew': 0.0},
    {'safety.u_min': math.nan},
    {'watchdog.action': 'explode'},
])
def test_guard_parameters_cannot_be_widened_or_contradict(changes):
    specs, build = NODE_SPECS['dahl_plant']
    reason, config = judge(specs, build, changes)
    assert reason and config is None


def _block(rows):
    """A sample block as the nodes receive it: (k, position, velocity, effort) per sample,
    serialized, then parsed by ``cdr``."""
    from piezo_msgs_py.cdr import parse_trajectory
    from piezo_msgs_py.packing import SampleBlock
    from piezo_msgs_py.periods import Periods
    block, periods = SampleBlock(), Periods(1e-3)
    for k, position, velocity, effort in rows:
        block.add(periods.stamp(k), position, velocity, effort)
    return parse_trajectory(block.take())


def test_sample_rows_judge_a_block_as_each_sample_is_judged():
    from piezo_msgs_py.cdr import samples_of
    good = [(k, [1e-6 * k, -1e-6], [0.0, 0.5], [0.1, 0.2]) for k in range(10)]
    block = _block(good)
    stamps, values, reasons = v.sample_rows(block, *v.SAMPLE_CHECKS['state'])
    assert reasons == [] and stamps == [k * 1_000_000 for k in range(10)]
    assert values.shape == (10, 2)
    for m, ns, y in zip(samples_of(block), stamps, values):  # as check_state sees each
        alone, reason = v.check_state(m)
        assert reason is None and np.array_equal(alone, y)
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == ns
    # a NaN (uniform layout) and an out-of-range sample: only those two are refused
    bad = [*good[:3], (3, [math.nan, 0.0], [0.0, 0.5], [0.1, 0.2]), *good[4:6],
           (6, [1.0, 0.0], [0.0, 0.5], [0.1, 0.2]), *good[7:]]
    stamps, values, reasons = v.sample_rows(_block(bad), *v.SAMPLE_CHECKS['state'])
    assert stamps == [k * 1_000_000 for k in range(10) if k not in (3, 6)]
    assert np.array_equal(values, [g[1] for g in good if g[0] not in (3, 6)])
    assert len(reasons) == 2 and 'finite' in reasons[0] and 'outside' in reasons[1]
    # another layout in one sample (no velocity): judged sample by sample, all kept
    mixed = [*good[:5], (5, [1e-6, 0.0], [], [0.1, 0.2]), *good[6:]]
    stamps, values, reasons = v.sample_rows(_block(mixed), *v.SAMPLE_CHECKS['state'])
    assert reasons == [] and len(stamps) == 10 and values[5].tolist() == [1e-6, 0.0]
    # a dither amplitude must not be negative
    _, values, reasons = v.sample_rows(_block([(0, [-1e-9, 0.0], [], [])]),
                                       *v.SAMPLE_CHECKS['dither_amplitude'])
    assert values.shape == (0, 2) and 'outside' in reasons[0]
