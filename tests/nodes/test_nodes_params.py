"""Live parameters of the running graph, through the real SetParameters service.

One lockstep graph (four node processes, adaptive controller, paper profile) runs while the
test sets parameters as ``ros2 param set`` does: accepted changes show in the published
values within the next periods; refusals (NaN, range, wrong type, a_min > a_max, unknown
waveform, read-only) come back with a reason, change nothing, and are counted in
/diagnostics. Every refusal carries the reason of piezo_msgs_py.params (it judges a set before
rclpy's descriptor check, whose generic reasons come second); consistency refusals carry the
core's ValueError.
"""
import math
import re

import pytest
from rcl_interfaces.msg import ParameterType
from ros_helpers import assert_graph_stopped, env_for, next_domain, RosClient, wait_for

from piezo_controllers.closed_loop import ControllerConfig
from piezo_controllers.parameters import graph_values, TRAJECTORY_SPECS
from piezo_lab.graph import Graph
from piezo_msgs_py import topics as tp
from piezo_msgs_py.periods import Periods

pytestmark = pytest.mark.ros
PERIODS = Periods(1e-3)
ADAPTIVE = 'adaptive_dither_pid'
FF = 'inverse_dahl_feedforward'
TRAJ = 'trajectory_generator'
LOOKAHEAD = next(s.default for s in TRAJECTORY_SPECS if s.name == 'lookahead')
SWITCH_WITHIN_S = 10.0
"""Wall time within which a set shows in what this process receives. The stream is judged
by its stamps, not against a period taken at the set: the node's /clock (use_sim_time) fell
40-120 periods behind what it had computed under a CPU hog (best-effort /clock), and this
process's own listener fell thousands of periods behind the lockstep graph."""


@pytest.fixture(scope='module')
def graph():
    domain = next_domain()
    values = graph_values('paper', 'lockstep', controller=ControllerConfig(name='adaptive'))
    # this test hears t_0 too: reference (adaptive, ff, test), dither_amplitude (ff, test)
    values['dahl_plant'].update({'start.reference': 4, 'start.dither_amplitude': 2})
    # its parameter events are stamped with the period it is at (the plant's /clock)
    values[ADAPTIVE]['use_sim_time'] = True
    values[TRAJ]['use_sim_time'] = True
    client = RosClient(domain)
    for topic in (tp.DITHER_AMPLITUDE, tp.REFERENCE, tp.DIAGNOSTICS, tp.PARAMETER_EVENTS):
        client.listen(topic)
    g = Graph(values, env_for(domain)).start()
    try:
        assert wait_for(lambda: len(client.messages['dither_amplitude']) > 20, 30), \
            'graph did not start: ' + ', '.join(g.failed())
        yield g, client
    finally:
        codes = g.stop()
        client.close()
    assert_graph_stopped(g, codes)


def _period_now(client) -> int:
    return PERIODS.index(client.latest('dither_amplitude').header.stamp)


def _after(client, k0: int, lag: int = 3):
    """dither_amplitude messages of periods after k0 + lag (once a few have arrived)."""
    assert wait_for(lambda: _period_now(client) > k0 + lag + 5, 10)
    with client.lock:
        return [m for m in client.messages['dither_amplitude']
                if PERIODS.index(m.header.stamp) > k0 + lag]


def _set(client, name: str, value, node: str = ADAPTIVE) -> int:
    """Set ``node``'s ``name`` = ``value``; return the period the node was at when it applied
    it: the stamp of the /parameter_events message the set caused (the node's clock is the
    plant's /clock)."""
    def events():
        with client.lock:
            return [m for m in client.messages['/parameter_events']
                    if m.node == f'/{node}'
                    and any(p.name == name for p in m.changed_parameters)]
    n = len(events())
    assert client.set_param(node, name, value).successful
    assert wait_for(lambda: len(events()) > n, 10), f'no parameter event for {name}'
    return PERIODS.index(events()[n].stamp)


def _switch(client, k0: int, name: str, value: float, ok) -> int:
    """Set ADAPTIVE ``name`` = ``value`` and return the period from which every
    dither_amplitude message satisfies ``ok``: the switch is one period boundary, after k0
    (the last period this process had seen before the set), every message from it on
    satisfies ``ok``, and it shows within SWITCH_WITHIN_S."""
    _set(client, name, value)

    def after():
        with client.lock:
            return [m for m in client.messages['dither_amplitude']
                    if PERIODS.index(m.header.stamp) > k0]
    assert wait_for(lambda: any(ok(m) for m in after()), SWITCH_WITHIN_S), \
        f'no period after {k0} shows the change'
    assert wait_for(lambda: _period_now(client) > PERIODS.index(
        next(m for m in after() if ok(m)).header.stamp) + 20, SWITCH_WITHIN_S)
    msgs = after()
    first = next(i for i, m in enumerate(msgs) if ok(m))
    assert all(ok(m) for m in msgs[first:])
    return PERIODS.index(msgs[first].header.stamp)


def _law_at_a1_3(client) -> int:
    """Set K_s = 0 and A_max above A1 = 3 (eq. (10) then gives A = clip(A1) = 3 exactly);
    return the last period that still shows the values before."""
    _set(client, 'a_max', 10.0)
    _set(client, 'k_s', 0.0)
    return _switch(client, _period_now(client), 'a1', 3.0, lambda m: m.effort[0] == 3.0) - 1


def test_integer_literal_for_double_is_accepted_and_stored_as_double(graph):
    _, client = graph
    res = client.set_param(ADAPTIVE, 'k_p', 100)  # INTEGER, as `ros2 param set ... 100`
    assert res.successful, res.reason
    assert client.get_param(ADAPTIVE, 'k_p') == (ParameterType.PARAMETER_DOUBLE, 100.0)
    res = client.set_param(ADAPTIVE, 'k_p', 120)
    assert res.successful and client.get_param(ADAPTIVE, 'k_p')[1] == 120.0


def test_live_change_takes_effect_within_the_next_periods(graph):
    _, client = graph
    assert client.set_param(ADAPTIVE, 'a_max', 10.0).successful  # a rerun starts clean
    # with K_s = 0, eq. (10) gives A = clip(A1) exactly: the published level shows A1
    assert client.set_param(ADAPTIVE, 'k_s', 0.0).successful
    # A_eff = A dither_unit
    _switch(client, _period_now(client), 'a1', 3.0,
            lambda m: m.effort[0] == 3.0 and m.position[0] == 3.0 * 1e-11)
    _switch(client, _period_now(client), 'a_max', 2.5, lambda m: m.effort[0] == 2.5)
    assert client.set_param(ADAPTIVE, 'a_max', 10.0).successful


@pytest.mark.parametrize('node, name, value, reason', [
    (ADAPTIVE, 'k_p', math.nan, 'range|finite'),
    (ADAPTIVE, 'a_max', 1e9, 'range|<='),
    (ADAPTIVE, 'k_i', 'fast', '[Tt]ype|double'),
    (ADAPTIVE, 'a_min', 20.0, 'a_min'),
    ('dahl_plant', 'servo.u_min', 50.0, 'u_min'),
    (ADAPTIVE, 'command_rate_hz', 500.0, 'read-only'),
    (FF, 'dither.waveform', 'sawtooth', 'waveform'),
    (FF, 'dither.frequency', 600.0, 'half the command rate'),
    (FF, 'model.x.M', -1.0, 'range|>='),
    (FF, 'adaptive_amplitude', 1, '[Tt]ype|bool'),
    (TRAJ, 'shape', 'zigzag', 'shape'),
])
def test_invalid_value_is_refused_with_a_reason_and_changes_nothing(graph, node, name, value,
                                                                    reason):
    _, client = graph
    before = client.get_param(node, name)
    res = client.set_param(node, name, value)
    assert not res.successful
    assert re.search(reason, res.reason), res.reason
    assert client.get_param(node, name) == before


def _refusals_reported(client) -> int:
    """ADAPTIVE's ``parameter_refusals`` as of now: its second /diagnostics report received
    after this call (the first may have been sent before what this process did last)."""
    with client.lock:
        n = len(client.messages['/diagnostics'])

    def reports():
        with client.lock:
            return [int({kv.key: kv.value for kv in st.values}['parameter_refusals'])
                    for m in client.messages['/diagnostics'][n:] for st in m.status
                    if st.name == f'piezo/{ADAPTIVE}']
    assert wait_for(lambda: len(reports()) >= 2, 10), 'no /diagnostics report'
    return reports()[1]


def test_refusals_leave_the_law_running_and_are_counted_in_diagnostics(graph):
    _, client = graph
    k0 = _law_at_a1_3(client)
    before = _refusals_reported(client)
    assert not client.set_param(ADAPTIVE, 'a_min', 50.0).successful
    assert all(m.effort[0] == 3.0 for m in _after(client, k0))
    assert _refusals_reported(client) == before + 1


def test_trajectory_stop_holds_the_reference(graph):
    _, client = graph

    def since(k):
        with client.lock:
            return [m for m in client.messages['reference'] if PERIODS.index(m.header.stamp) > k]

    def held(m):
        return all(p.velocities[0] == 0.0 for p in m.points)
    k0 = PERIODS.index(client.latest('reference').header.stamp)
    _set(client, 'enabled', False, node=TRAJ)
    # judged by the stamps (see SWITCH_WITHIN_S): from one message on, every reference is
    # held, at the position where the moving one left off
    assert wait_for(lambda: sum(map(held, since(k0))) > 2 * LOOKAHEAD // 10, SWITCH_WITHIN_S)
    msgs = since(k0 - 1)  # from the last one seen before the set
    first = next(i for i, m in enumerate(msgs) if held(m))
    assert first > 0, 'the reference did not move before the set'
    assert all(held(m) for m in msgs[first:])
    assert len({tuple(m.points[0].positions) for m in msgs[first:]}) == 1
    moving = msgs[first - 1]  # its last period's start is where the hold stays
    assert list(msgs[first].points[0].positions) == list(moving.points[-3].positions)
    assert client.set_param(TRAJ, 'enabled', True).successful
