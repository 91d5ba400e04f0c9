"""``gcs_bridge`` in the real graph, against a real ``gcs_emulator`` process over TCP.

One realtime graph (lab profile: trajectory, feedforward and adaptive nodes as processes;
the bridge in place of ``dahl_plant``, the servo in the controller) runs through the faults
of issue 14 in order, none of them restarting a node by hand: the controller is not there at
start (the bridge keeps trying, with a growing wait), then starts; an error code; a garbled
reply; a truncated reply and a reply slower than the timeout (the controller goes to its
safe state meanwhile: the bridge reports its code and starts a new stream); the controller
killed and started again; a hostile command far beyond the output range. After each fault
the stage streams again (state every period) and no voltage beyond the controller's range
ever reached the wire (the emulator's own count).

The graph runs at 200 Hz (the emulator's servo cycle 1 kHz, five cycles per period, as 5 kHz
is to the default 1 kHz), so a busy 2-core machine keeps every process in real time: these
tests judge how the bridge handles faults, not how fast a host is. At the default 1 kHz the
same graph is measured by ``piezo-lab bench`` (``gcs.bridge``), against same-run floors.
"""
import os
import signal
import time

from gcs_helpers import Emulator
import numpy as np
import pytest
from ros_helpers import (
    assert_graph_stopped,
    assert_up_stopped,
    env_for,
    next_domain,
    RosClient,
    wait_for,
)

from piezo_controllers.parameters import graph_values
from piezo_gcs.stream import StreamConfig
from piezo_lab.faults.config import LOOKAHEAD
from piezo_lab.graph import BRIDGE, Graph, with_stage
from piezo_msgs_py import topics as tp
from piezo_msgs_py.packing import joint_state, sample_block
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.realtime import StealMeter
from piezo_stage_sim.model import stage_profile

pytestmark = pytest.mark.ros
RATE = 200.0
"""The graph's command rate [Hz]."""
CYCLE_HZ = 1000.0
"""The emulator's servo cycle [Hz]."""
PERIODS = Periods(1.0 / RATE)
WRITE_AHEAD = StreamConfig().write_ahead
"""device.write_ahead [periods]: a period still without its inputs this long before its
output is a miss."""
REPLY_TIMEOUT = 1.0
"""device.reply_timeout here [s]: longer than the inputs' lead (the trajectory's 120
periods, 0.6 s), so a reply that does not come leaves the controller without points."""


def _bridge(client) -> dict[str, str]:
    with client.lock:
        for m in reversed(client.messages['/diagnostics']):
            for st in m.status:
                if st.name == f'piezo/{BRIDGE}':
                    return {kv.key: kv.value for kv in st.values}
    return {}


STEAL = StealMeter()
"""CPU time the VM's host took since the graph started (restarted by the fixture)."""


def _why(client, g=None, emu=None) -> str:
    """The bridge's last report in full (and its log's tail), for an assertion message, with
    the CPU steal since the graph started (a real-time graph cannot keep its periods while
    the machine is not there) and the emulator's own counters (did it keep its cycle?)."""
    text = '\n'.join(f'{k}={v}' for k, v in _bridge(client).items())
    text += f'\nCPU steal since the graph started: {100 * STEAL.fraction():.1f} %'
    if emu is not None:
        try:
            text += f'\nemulator: {emu.counters()}'
        except OSError as exc:
            text += f'\nemulator: no counters ({exc})'
    return text + ('\n' + g.log_tail(BRIDGE, 30) if g is not None else '')


def _n(client, key: str) -> int:
    return int(_bridge(client).get(key, 0))


def _fresh(client, timeout: float = 5.0) -> dict[str, str]:
    """The bridge's next report (1 per s), not the one already here: a baseline read from
    a report up to 1 s old can miss a stream that started meanwhile."""
    with client.lock:
        seen = len(client.messages['/diagnostics'])

    def newer():
        with client.lock:
            return any(st.name == f'piezo/{BRIDGE}'
                       for m in client.messages['/diagnostics'][seen:] for st in m.status)
    assert wait_for(newer, timeout), 'no bridge report'
    return _bridge(client)


def _streams_again(client, timeout: float = 30.0, emu=None) -> None:
    """State flows every period again: 2 s of contiguous periods after now."""
    with client.lock:
        start = len(client.messages['state'])
    n = int(2 * RATE)

    def fresh():
        with client.lock:
            ks = [PERIODS.index(m.header.stamp) for m in client.messages['state'][start:]]
        return len(ks) > n + 20 and ks[-n:] == list(range(ks[-n], ks[-n] + n))
    assert wait_for(fresh, timeout), _why(client, emu=emu)


def _recovered(client, emu) -> None:
    """State every period again, and no voltage beyond the controller's range ever reached
    the wire (the emulator's own count, since its start)."""
    _streams_again(client, emu=emu)
    assert emu.counters()['out_of_limit_voltages'] == 0, emu.counters()


def _tracking_error(client, periods: int = int(2 * RATE)) -> float:
    """Median |reference - state| over the last ``periods`` periods with both [m] (a
    median: a write that reached a loaded controller late holds its output for a few periods,
    a transient the bridge counts in device_underruns, which an RMS would be all about)."""
    with client.lock:
        y = {PERIODS.index(m.header.stamp): m.position[0] for m in client.messages['state']}
        r = {}
        for m in client.messages['reference']:
            k = PERIODS.index(m.header.stamp)
            for j in range(0, len(m.points) - 1, 2):
                r[k + j // 2] = m.points[j].positions[0]
    ks = sorted(set(y) & set(r))[-periods:]
    return float(np.median([abs(y[k] - r[k]) for k in ks]))


def _simulated_error() -> float:
    """The same median of the same experiment on the simulated stage at RATE, in-process
    (``run_closed_loop``, no ROS), after 3 s: what the model itself tracks to at this rate."""
    from dataclasses import replace

    from piezo_controllers.closed_loop import run_closed_loop
    from piezo_controllers.parameters import profile_controller
    from piezo_controllers.trajectories import Sine
    c = profile_controller('lab', 1.0 / RATE)
    c = replace(c, dither=replace(c.dither, frequency=RATE / 4))
    run = run_closed_loop(stage_profile('lab', command_period=1.0 / RATE), Sine(), c, 8.0)
    return float(np.median(np.abs(run.r[:, 0] - run.y[:, 0])[int(3 * RATE):]))


@pytest.fixture(scope='module')
def lab():
    domain = next_domain()
    emu = Emulator(None, '--profile', 'lab', '--cycle-hz', f'{CYCLE_HZ:g}')
    stage = stage_profile('lab', command_period=1.0 / RATE)
    values = with_stage(graph_values('lab', 'realtime', stage=stage), 'emulator', emu.port)
    values.pop('gcs_emulator')  # started by the test, after the graph
    values['inverse_dahl_feedforward']['dither.frequency'] = RATE / 4
    # the test hears period 0 too; the guard may use more than the controller's range: the
    # bridge must narrow it to VMI?/VMA? itself
    values[BRIDGE].update({'start_subscribers': 3, 'start.reference': 4,
                           'device.u_min': -1000.0, 'device.u_max': 1000.0,
                           'safety.u_min': -1000.0, 'safety.u_max': 1000.0,
                           'device.reply_timeout': REPLY_TIMEOUT})
    client = RosClient(domain)
    for topic in (tp.DIAGNOSTICS, tp.STATE, tp.REFERENCE):
        client.listen(topic)
    STEAL.start()
    g = Graph(values, env_for(domain)).start()
    try:
        yield g, emu, client
    finally:
        codes = g.stop()
        client.close()
        emu.stop()
    assert_graph_stopped(g, codes, BRIDGE)


def test_controller_absent_at_start_is_retried_then_the_stage_streams(lab):
    g, emu, client = lab
    sim = _simulated_error()  # before the stream: its CPU must not fall in a window below
    assert wait_for(lambda: _n(client, 'connect_failures') >= 3, 30), _why(client)
    d = _bridge(client)
    assert d['connected'] == 'False' and 'connect' in d['last_fault']
    t0 = time.monotonic()
    n0 = _n(client, 'connect_failures')
    time.sleep(3.0)  # the wait doubles (0.2, 0.4, 0.8, ... s): few attempts in 3 s
    assert _n(client, 'connect_failures') - n0 <= 4, 'no backoff'
    assert time.monotonic() - t0 < 10
    emu.start()
    _streams_again(client, 60, emu)
    assert emu.counters()['out_of_limit_voltages'] == 0, emu.counters()
    assert wait_for(lambda: _bridge(client).get('streaming') == 'True', 5)  # 1 report / s
    d = _bridge(client)
    assert d['connected'] == 'True'
    assert d['guard_limits'].startswith('[-100, 100] V'), d['guard_limits']  # VMI?/VMA?
    # lab plant, feedforward + the controller's servo, against the simulated stage's own
    # error at this rate (seen: 93 against 83 nm at 200 Hz; bench, 1 kHz: 1.07x); pfc
    # alone is um off
    err = _tracking_error(client)
    assert err < 1.5 * sim, (err, sim)
    # the inputs come ahead: over 2 s of the stream, fewer than 1 % of the periods miss one.
    # Judged where the machine was there: in a burst of CPU steal (the VM's host taking both
    # CPUs) nothing here runs and the periods after it miss their inputs whatever the code
    # does (seen: 96 misses in 0.1 s of a fresh-clone run with 6.9 % steal)
    window = StealMeter()
    time.sleep(2.0)
    d2 = _fresh(client)
    misses = int(d2['input_misses']) - int(d['input_misses'])
    periods = int(d2['periods']) - int(d['periods'])
    assert periods > RATE, _why(client, g, emu)  # at least half of real time
    if window.fraction() < 0.01:
        assert misses < 0.01 * periods, f'{misses} of {periods}\n' + _why(client, g, emu)
    # the block timing it reports: blocks of 5 periods (5 ms), their gaps about that
    block_s = 5 * PERIODS.period
    assert 0.5 * block_s < float(d['block_gap_p50_us']) * 1e-6 < 2.0 * block_s, _why(client)
    # percentiles are bin centres (bins of 10 us), the maximum is exact: within half a bin
    assert float(d['block_gap_max_us']) >= float(d['block_gap_p99_us']) - 5.0 > 0, \
        _why(client)
    # each block asks the controller (status, then the exchange): their reply times
    assert int(d['reply_time_samples']) >= int(d['block_gap_samples']), _why(client)
    assert float(d['reply_time_max_us']) >= float(d['reply_time_p99_us']) - 5.0 > 0, \
        _why(client)


def test_the_controller_holds_what_the_graph_sent_ahead_through_a_stall_of_the_bridge(lab):
    """The bridge writes each period as soon as its inputs are in (about the trajectory's
    lookahead ahead), not only device.write_ahead (30) periods before its output: stopped
    for 1.4 write-aheads, longer than the old fixed lead but within the inputs' (more than
    two write-aheads), the bridge costs the controller no period."""
    g, emu, client = lab
    _streams_again(client, emu=emu)
    d0 = _fresh(client)
    # the lead it keeps: well beyond the write_ahead periods a miss is judged at
    assert float(d0['write_lead_p50_us']) * 1e-6 > 2 * WRITE_AHEAD * PERIODS.period, \
        _why(client, g, emu)
    under0 = emu.counters()['underrun_points']
    pid = next(p for p in g.procs if p.name == BRIDGE).popen.pid
    stall = 1.4 * WRITE_AHEAD * PERIODS.period
    window = StealMeter()
    os.kill(pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    time.sleep(stall)
    os.kill(pid, signal.SIGCONT)
    stopped = time.monotonic() - t_stop
    _streams_again(client, emu=emu)
    d1 = _fresh(client)
    if stopped > 1.5 * stall or window.fraction() >= 0.01:
        pytest.skip(f'the machine was not there: stopped {1e3 * stopped:.0f} ms, CPU steal '
                    f'{100 * window.fraction():.1f} %')
    assert emu.counters()['underrun_points'] == under0, (emu.counters(), _why(client, g))
    assert d1['lost_periods'] == d0['lost_periods'], _why(client, g, emu)
    assert d1['streams'] == d0['streams'], _why(client, g, emu)


def test_controller_error_code_is_reported_with_its_meaning(lab):
    _, emu, client = lab
    streams = int(_fresh(client)['streams'])
    safe_states = emu.counters()['safe_states']
    with emu.client() as c:
        c.send('XFI ERROR 17')
    # by its code and meaning, however many underruns (210, the newest code) come after it
    assert wait_for(lambda: '17: parameter out of range (x1)' in _bridge(client).get(
        'device_error_codes', ''), 10), _why(client, emu=emu)
    _recovered(client, emu)
    # an error code alone does not stop a stream: a new one only where the controller went
    # to its safe state by itself (an underrun on a loaded machine)
    restarts = _n(client, 'streams') - streams
    assert restarts <= emu.counters()['safe_states'] - safe_states, _why(client, emu=emu)


def test_garbled_reply_drops_the_connection_and_the_stream_goes_on(lab):
    _, emu, client = lab
    faults = int(_fresh(client)['connection_faults'])
    with emu.client() as c:
        c.send('XFI GARBLE 1')
    assert wait_for(lambda: _n(client, 'connection_faults') > faults, 10), _why(client)
    assert 'ProtocolError' in _bridge(client)['last_fault'], _why(client, emu=emu)
    _recovered(client, emu)


@pytest.mark.parametrize('fault, name', [('TRUNCATE 1', 'GcsTimeout'),
                                         (f'DELAY 1 {3 * REPLY_TIMEOUT:g}', 'GcsTimeout')])
def test_silent_host_puts_the_controller_in_its_safe_state_and_the_bridge_resumes(lab, fault,
                                                                                  name):
    """A truncated reply, or one slower than device.reply_timeout (:data:`REPLY_TIMEOUT`),
    leaves the bridge waiting longer than the points it wrote ahead last: the controller runs
    out of points, goes to its safe state (error 73 or the underrun 210), the bridge reports
    it and starts a new stream."""
    _, emu, client = lab
    d = _fresh(client)
    assert d['connected'] == d['streaming'] == 'True', d  # the fault hits the stream
    faults, streams = int(d['connection_faults']), int(d['streams'])
    before = emu.counters()
    with emu.client() as c:
        c.send(f'XFI {fault}')
    # the fault's own signature first: a stream can also restart after an underrun of a
    # loaded machine (its code 210), which does not drop the connection
    assert wait_for(lambda: _n(client, 'connection_faults') > faults, 20), _why(client)
    assert name in _bridge(client)['last_fault'], _why(client, emu=emu)
    assert wait_for(lambda: _n(client, 'streams') > streams, 20), _why(client, emu=emu)
    d = _bridge(client)
    assert d['last_device_error'].split(':')[0] in ('73', '210'), d['last_device_error']
    after = emu.counters()
    assert after['safe_states'] > before['safe_states'], (before, after)
    assert int(d['lost_periods']) > 0
    _recovered(client, emu)


def test_a_new_stream_refused_at_its_start_follows_the_periods_already_published(lab):
    """The bridge stopped longer than its lead: the controller runs out of points and goes
    to its safe state; the bridge starts a new stream, and that start's first command (WGO)
    is refused. The next block starts a stream again, after every period already published
    (before: at period 0, so the bridge published no state for as long as it took the new
    stream to pass them, and took the graph's commands as more than 2 s ahead)."""
    g, emu, client = lab
    _streams_again(client, emu=emu)
    safe_states = emu.counters()['safe_states']
    lost = int(_fresh(client)['lost_periods'])
    with emu.client() as c:
        c.send('XFI REFUSE 1 WGO 73')
    pid = next(p for p in g.procs if p.name == BRIDGE).popen.pid
    cycles = emu.counters()['cycles']
    t_stop = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    time.sleep(1.5)  # beyond the inputs' lead (0.6 s) and the controller's host timeout
    with client.lock:
        heard = PERIODS.index(client.messages['state'][-1].header.stamp)
    # the periods the controller output while the bridge stood (its own clock: a cycle it
    # slipped is not output)
    output = (emu.counters()['cycles'] - cycles) / (CYCLE_HZ / RATE)
    os.kill(pid, signal.SIGCONT)
    assert wait_for(lambda: 'WGO' in _bridge(client).get('last_fault', ''), 20), \
        _why(client, g, emu)
    assert emu.counters()['safe_states'] > safe_states, _why(client, g, emu)
    _streams_again(client, 15.0, emu)
    starts = [int(line.split('starts at period ')[1].split(',')[0])
              for line in g.log_tail(BRIDGE, 400).splitlines() if 'starts at period' in line]
    assert starts and starts[-1] > heard, (starts, heard)
    # the periods the stall cost, counted once (a refused start must not count them again):
    # at least those the controller output past the points written before the stop (no more
    # than LOOKAHEAD: no period is written before its reference is in; before: 20, the
    # underrun to the safe state, or 0, a WGI? read before the stop; and not the reconnect's,
    # from a now taken at the stopped generators' last point), at most the periods of wall
    # time since the stop
    d = _fresh(client)
    lost = int(d['lost_periods']) - lost
    assert output - LOOKAHEAD - 2 <= lost <= (time.monotonic() - t_stop) * RATE, \
        f'lost {lost}, output {output}\n' + _why(client, g, emu)


def test_controller_killed_and_started_again(lab):
    _, emu, client = lab
    streams = _n(client, 'streams')
    # the count is the emulator process's own: read it before the kill
    assert emu.counters()['out_of_limit_voltages'] == 0, emu.counters()
    emu.kill()
    assert wait_for(lambda: _bridge(client).get('connected') == 'False', 10)
    emu.start()
    assert wait_for(lambda: _n(client, 'streams') > streams, 30), _why(client, emu=emu)
    _recovered(client, emu)


def test_a_command_beyond_the_output_range_never_reaches_the_wire(lab):
    """Commands of 500 V for periods ahead: the bridge's guard (narrowed to the controller's
    VMA? of 100 V, its own limits set to 1000 V) clips them before the wire."""
    _, emu, client = lab
    clips = _n(client, 'guard_voltage_clips')
    pub = client.node.create_publisher(tp.message_type(tp.COMMAND), tp.COMMAND.name,
                                       tp.qos_profile(tp.COMMAND))
    assert wait_for(lambda: pub.get_subscription_count() >= 1, 10)
    # for periods the feedforward has sent already (it runs up to 100 periods ahead of the
    # stage) and the bridge has not written yet (30 ahead): 60-140 periods after the last
    # state this process heard, repeated, so some land in that window even if it hears
    # state up to ~110 ms late (a loaded machine)
    for _ in range(35):
        with client.lock:
            k = PERIODS.index(client.messages['state'][-1].header.stamp)
        pub.publish(sample_block(joint_state(PERIODS.stamp(j), effort=[500.0, -500.0])
                                 for j in range(k + 60, k + 140)))
        time.sleep(0.03)
    assert wait_for(lambda: _n(client, 'guard_voltage_clips') > clips, 10), \
        _why(client, emu=emu)
    client.node.destroy_publisher(pub)
    _recovered(client, emu)


def test_piezo_lab_up_stage_emulator_streams_and_stops_cleanly(tmp_path):
    """``piezo-lab up --stage emulator``: gcs_emulator and gcs_bridge in place of dahl_plant,
    the bridge connected and stepping periods in its status line, Ctrl-C stops every process
    with status 0."""
    import signal
    import subprocess

    from piezo_lab.graph import executable, free_port
    env = env_for(next_domain())
    out, err = tmp_path / 'out', tmp_path / 'err'
    with open(out, 'wb') as fo, open(err, 'wb') as fe:
        p = subprocess.Popen([executable('piezo-lab'), 'up', '--profile', 'lab', '--stage',
                              'emulator', '--port', str(free_port()), '--status-period', '1'],
                             env=env, stdout=fo, stderr=fe)
        try:
            def streaming():
                lines = [ln for ln in out.read_text().splitlines() if 'gcs_bridge ' in ln]
                return any('connected=True' in ln and 'periods=' in ln
                           and int(ln.split('periods=')[1].split()[0]) > 1000 for ln in lines)
            assert wait_for(streaming, 60), out.read_text()
            assert 'gcs_emulator' in out.read_text() and 'dahl_plant' not in out.read_text()
        finally:
            p.send_signal(signal.SIGINT)
            rc = p.wait(30)
    text = out.read_text()
    assert rc == 0, (text, err.read_text())
    assert 'Traceback' not in err.read_text()
    assert_up_stopped(text, ('gcs_emulator', 'gcs_bridge', 'trajectory_generator',
                             'adaptive_dither_pid', 'inverse_dahl_feedforward'))
