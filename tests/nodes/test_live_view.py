"""The Foxglove live view against a running graph, through a real WebSocket client that speaks
the Foxglove protocol (``piezo_lab.live_client`` over ``websockets``).

One realtime graph (lab profile, 200 Hz, four node processes plus ``live_view`` at 50
samples/s: about every 4th period) serves the whole module. A client subscribes and receives the
tracking error of periods whose state and reference this test also takes from the graph over
ROS: the values must be the graph's, exactly. Two clients at once, one that vanishes without
closing, and a port that is already taken. No wall-clock figures are asserted (a loaded
2-core machine).
"""
import socket
import subprocess

import pytest
from ros_helpers import assert_graph_stopped, env_for, next_domain, RosClient, wait_for

from piezo_controllers.parameters import graph_values
from piezo_lab.graph import executable, free_port, Graph, LIVE_VIEW, with_live_view
from piezo_lab.live_client import LiveClient
from piezo_msgs_py import topics as tp
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.validation import check_reference, reference_rows
from piezo_stage_sim.model import stage_profile

pytestmark = pytest.mark.ros
RATE = 200.0
EVERY = 4  # 200 Hz / 50 samples per second, nominally
ERR = '/live_view/tracking_error'


@pytest.fixture(scope='module')
def graph():
    domain = next_domain()
    stage = stage_profile('lab', command_period=1.0 / RATE)
    values = graph_values('lab', 'realtime', stage=stage)
    values['inverse_dahl_feedforward']['dither.frequency'] = RATE / 4
    port = free_port()
    assert with_live_view(values, port) is None
    assert values[LIVE_VIEW]['command_rate_hz'] == RATE
    plant = values['dahl_plant']  # the live view's subscriptions were added; now this test's
    plant['start_subscribers'] += 1
    plant['start.reference'] += 1
    client = RosClient(domain)
    for topic in (tp.DIAGNOSTICS, tp.STATE, tp.REFERENCE):
        client.listen(topic)
    g = Graph(values, env_for(domain)).start()
    try:
        url = f'ws://127.0.0.1:{port}'
        assert wait_for(lambda: _connects(url), 60), ('live view not serving', g.failed(),
                                                      g.log_tail(LIVE_VIEW))
        assert wait_for(lambda: len(client.messages['state']) > RATE, 60), (
            'graph did not start', g.failed())
        yield g, client, url
    finally:
        codes = g.stop()
        client.close()
    assert_graph_stopped(g, codes)


def _connects(url: str) -> bool:
    try:
        with LiveClient(url, timeout=2.0):
            return True
    except (OSError, TimeoutError):
        return False


def _ros_periods(client):
    """period -> measured position, and period -> reference at the period start, as the graph
    published them (taken over ROS by this test)."""
    periods = Periods(1.0 / RATE)
    with client.lock:
        states = list(client.messages['state'])
        refs = list(client.messages['reference'])
    y = {periods.index(m.header.stamp): list(m.position) for m in states}
    r = {}
    for m in refs:
        arrays, reason = check_reference(m)
        assert reason is None, reason
        k = periods.index(m.header.stamp)
        for j, (rows, _, _) in reference_rows(arrays):
            r[k + j] = [float(v) for v in rows[0]]
    return y, r


def _errors(msgs):
    return {m['period']: m for topic, _, m in msgs if topic == ERR}


def test_error_is_the_graphs_reference_minus_state_of_the_same_period(graph):
    g, client, url = graph
    with LiveClient(url) as c:
        assert {'/state', '/reference', '/applied_command', '/dither_amplitude', '/command',
                '/feedback_command', '/diagnostics', ERR,
                '/live_view/stage_timing'} <= set(c.channels)
        assert c.channels[ERR]['encoding'] == 'json'
        c.subscribe(ERR, '/state', '/reference', '/diagnostics', '/live_view/stage_timing')
        # every node reports once a second: wait for the stage's own report too (a window
        # of 40 samples, under a second, may end before it: seen in a fresh-clone run)
        seen = {'n': 0, 'errors': 0, 'timing': False, 'stage': False}

        def enough(out):  # looks at the messages not seen yet only
            for t, _, m in out[seen['n']:]:
                seen['errors'] += t == ERR
                seen['timing'] |= t == '/live_view/stage_timing'
                seen['stage'] |= t == '/diagnostics' and any(
                    st['name'] == 'piezo/dahl_plant' for st in m['status'])
            seen['n'] = len(out)
            return seen['errors'] >= 40 and seen['timing'] and seen['stage']
        msgs = c.receive(20.0, until=enough)
    errors = _errors(msgs)
    assert len(errors) >= 40, (len(msgs), g.log_tail(LIVE_VIEW))
    # sampled: the newest period at each tick, about EVERY periods apart (the tick's timer
    # jitters on a loaded machine, so only the median is asserted, loosely)
    ks = sorted(errors)
    gaps = sorted(b - a for a, b in zip(ks, ks[1:]))
    assert 2 <= gaps[len(gaps) // 2] <= 3 * EVERY, gaps
    assert wait_for(lambda: max(ks) in _ros_periods(client)[0], 10)
    y, r = _ros_periods(client)
    checked = 0
    for k, m in errors.items():
        if k not in y or k not in r:
            continue
        # exactly the graph's values of that period (JSON keeps a float's repr)
        assert m['position'] == y[k] and m['reference'] == r[k], k
        assert m['x'] == r[k][0] - y[k][0] and m['y'] == r[k][1] - y[k][1], k
        assert m['header']['stamp'] == {'sec': k * 5_000_000 // 10**9,
                                        'nsec': k * 5_000_000 % 10**9}
        checked += 1
    assert checked >= 30, (checked, len(errors))
    # the state and reference channels carry the same period's values, shaped as the ROS
    # messages (one message path reads a bag and the live view)
    periods = Periods(1.0 / RATE)
    states = {periods.index_ns(m['header']['stamp']['sec'] * 10**9
                               + m['header']['stamp']['nsec']): m
              for t, _, m in msgs if t == '/state'}
    refs = {periods.index_ns(m['header']['stamp']['sec'] * 10**9
                             + m['header']['stamp']['nsec']): m
            for t, _, m in msgs if t == '/reference'}
    both = set(states) & set(errors) & set(refs)
    assert len(both) >= 30
    for k in both:
        assert states[k]['points'][0]['positions'] == errors[k]['position']
        assert refs[k]['points'][0]['positions'] == errors[k]['reference']
    # /diagnostics as the ROS message, and the stage's timing as numbers
    diag = [m for t, _, m in msgs if t == '/diagnostics']
    names = {st['name'] for m in diag for st in m['status']}
    assert 'piezo/dahl_plant' in names, names
    timing = [m for t, _, m in msgs if t == '/live_view/stage_timing']
    assert timing[-1]['node'] == 'dahl_plant' and timing[-1]['periods'] > 0
    assert g.alive(), g.failed()


def test_two_clients_then_one_vanishes_without_closing(graph):
    g, _, url = graph
    a, b = LiveClient(url), LiveClient(url)
    try:
        a.subscribe(ERR)
        b.subscribe(ERR)
        ea = _errors(a.receive(15.0, until=lambda out: len(out) >= 20))
        eb = _errors(b.receive(15.0, until=lambda out: len(out) >= 20))
        common = set(ea) & set(eb)
        assert len(common) >= 5, (sorted(ea)[:5], sorted(eb)[:5])
        assert all(ea[k] == eb[k] for k in common)  # both get the same samples
        a.drop()  # no close frame, the TCP connection just goes
        after = _errors(b.receive(15.0, until=lambda out: len(out) >= 20))
        assert len(after) >= 20 and min(after) > max(common)
    finally:
        b.close()
    with LiveClient(url) as c:  # and the server still takes new clients
        c.subscribe(ERR)
        assert len(_errors(c.receive(15.0, until=lambda out: len(out) >= 5))) >= 5
    assert g.alive(), g.failed()


def test_a_port_in_use_is_one_error_line_and_status_2(ros_env, tmp_path):
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        res = subprocess.run([executable('live_view'), '--ros-args', '-p', f'port:={port}'],
                             env=ros_env, capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, (res.stdout, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and 'already in use' in lines[0], res.stderr
        assert lines[0].startswith('live_view: error: port ')
        up = subprocess.run([executable('piezo-lab'), 'up', '--live', '--live-port', str(port)],
                            env=ros_env, capture_output=True, text=True, timeout=60,
                            cwd=tmp_path)
        assert up.returncode == 2, (up.stdout, up.stderr)
        lines = up.stderr.strip().splitlines()
        assert len(lines) == 1 and 'already in use' in lines[0], up.stderr
