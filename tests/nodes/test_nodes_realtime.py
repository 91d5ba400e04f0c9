"""The realtime stage against the wall clock: it tracks with its own servo, accounts for every
period of wall time (a stall it could not step through is counted, and the real-time factor
shows it), and its inputs arrive ahead.

One realtime graph (four node processes, lab profile: feedforward + the stage's servo) at
200 Hz, so a busy 2-core machine keeps it; the stage process is then stopped (SIGSTOP) for
1.5 s, far longer than its catch-up window of ``MAX_LAG_PERIODS``.
"""
import os
import signal
import time

import pytest
from ros_helpers import (
    assert_graph_stopped,
    env_for,
    fifo_threads,
    may_use_fifo,
    next_domain,
    RosClient,
    wait_for,
)

from piezo_controllers.parameters import graph_values, PRODUCER_PRIORITY
from piezo_lab.graph import Graph
from piezo_msgs_py import topics as tp
from piezo_msgs_py.realtime import MAX_LAG_PERIODS
from piezo_stage_sim.model import stage_profile

pytestmark = pytest.mark.ros
RATE = 200.0


def _node(client, node: str) -> dict[str, str]:
    """The last /diagnostics values of ``node`` ({} before its first report)."""
    with client.lock:
        for m in reversed(client.messages['/diagnostics']):
            for st in m.status:
                if st.name == f'piezo/{node}':
                    return {kv.key: kv.value for kv in st.values}
    return {}


def _plant(client) -> dict[str, str]:
    return _node(client, 'dahl_plant')


def _fresh(client, after: float, timeout: float = 10.0) -> dict[str, str]:
    """The plant's first report sent after monotonic time ``after``."""
    time.sleep(max(0.0, after - time.monotonic()))
    with client.lock:
        start = len(client.messages['/diagnostics'])
    assert wait_for(lambda: any(st.name == 'piezo/dahl_plant'
                                for m in client.messages['/diagnostics'][start:]
                                for st in m.status), timeout)
    return _plant(client)


def test_stage_keeps_wall_time_and_counts_a_stall_it_could_not_step():
    domain = next_domain()
    stage = stage_profile('lab', command_period=1.0 / RATE)
    values = graph_values('lab', 'realtime', stage=stage)
    values['inverse_dahl_feedforward']['dither.frequency'] = RATE / 4
    values['dahl_plant'].update({'start_subscribers': 3, 'start.reference': 4})
    client = RosClient(domain)
    for topic in (tp.DIAGNOSTICS, tp.STATE, tp.REFERENCE):
        client.listen(topic)
    g = Graph(values, env_for(domain)).start()
    try:
        assert wait_for(lambda: int(_plant(client).get('periods', 0)) > 2 * RATE, 60), \
            ('graph did not start', g.failed())
        d0 = _fresh(client, time.monotonic())
        # the servo runs in the stage: enabled, and the stage's own inputs came ahead
        assert d0['servo_enabled'] == 'True'
        assert float(d0['command_lead_p50_us']) > 1e6 * 10 / RATE, d0  # > 10 periods ahead
        assert d0['realtime_setup'].startswith('gc frozen'), d0
        assert 'executor thread' in d0['realtime_setup'], d0
        # what start-up loaded (rclpy, numba, the model) is frozen: out of every collection
        assert int(d0['gc_frozen_objects']) > 10000, d0
        assert float(d0['gc_pause_max_ms']) >= 0.0 and '/' in d0['gc_collections'], d0
        plant = next(p for p in g.procs if p.name == 'dahl_plant')
        pid = plant.popen.pid
        if may_use_fifo():
            # the fast loop at realtime.priority, the executor serving its inputs (the
            # process's main thread) one below it: no priority inversion through the GIL
            loop_priority = values['dahl_plant'].get('realtime.priority', 10)
            assert loop_priority in fifo_threads(pid), (fifo_threads(pid), d0)
            assert os.sched_getscheduler(pid) == os.SCHED_FIFO, d0
            assert os.sched_getparam(pid).sched_priority == loop_priority - 1, d0
            # the controllers that send the stage its inputs ahead: their polling thread
            # below both, above every normal process (a controller that waits for the CPU
            # sends them late); the executor that serves their parameters stays normal
            for p in g.procs:
                if p.name in ('trajectory_generator', 'adaptive_dither_pid',
                              'inverse_dahl_feedforward'):
                    assert fifo_threads(p.popen.pid) == [PRODUCER_PRIORITY], p.name
                    assert os.sched_getscheduler(p.popen.pid) == os.SCHED_OTHER, p.name
            ff = _node(client, 'inverse_dahl_feedforward')
            assert f'SCHED_FIFO priority {PRODUCER_PRIORITY}' in ff['realtime_setup'], ff
        os.kill(pid, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(pid, signal.SIGCONT)
        t_cont = time.monotonic()
        d1 = _fresh(client, t_cont + 1.2)
        skipped = int(d1['skipped_periods']) - int(d0['skipped_periods'])
        misses = int(d1['deadline_misses']) - int(d0['deadline_misses'])
        # 1.5 s = 300 periods not stepped: beyond the catch-up window they are skipped,
        # counted, and every one of them is a deadline miss
        assert skipped >= 1.5 * RATE - MAX_LAG_PERIODS - 5 and skipped > 0, (d0, d1)
        assert misses >= skipped, (d0, d1)
        # the run's real-time factor shows the periods the stage lost
        lost = 1.0 - float(d1['realtime_factor_run'])
        assert lost > 0.5 * skipped / (RATE * float(d1['run_wall_time_s'])), (d0, d1)
        # and it runs at the wall clock's pace again afterwards
        d2 = _fresh(client, time.monotonic() + 1.1)
        assert abs(float(d2['realtime_factor']) - 1.0) < 0.1, d2
        assert g.alive(), g.failed()
    finally:
        codes = g.stop()
        client.close()
    assert_graph_stopped(g, codes)


def test_the_adaptive_law_in_realtime_sends_its_amplitudes_ahead():
    """With ``adaptive_amplitude`` on, the feedforward takes the newest amplitude that came
    instead of waiting for that of period k - amplitude_delay, which comes only after the stage
    ran that period: the stage gets its commands ahead, and the amplitude in use is a recent
    one. (Waiting, the commands came 2 periods ahead here, 29 % of the periods missed theirs
    and the watchdog tripped; at 1 kHz 99.9 % missed.)"""
    from piezo_controllers.parameters import TRAJECTORY_SPECS
    from piezo_lab.experiments import controller_config
    domain = next_domain()
    stage = stage_profile('lab', command_period=1.0 / RATE)
    controller = controller_config('adaptive')
    assert controller.adaptive_on and controller.amplitude_delay >= 1
    values = graph_values('lab', 'realtime', controller=controller, stage=stage)
    values['inverse_dahl_feedforward']['dither.frequency'] = RATE / 4
    values['dahl_plant'].update({'start_subscribers': 2, 'start.reference': 3})  # no client
    lookahead = next(s.default for s in TRAJECTORY_SPECS if s.name == 'lookahead')
    client = RosClient(domain)
    client.listen(tp.DIAGNOSTICS)
    g = Graph(values, env_for(domain)).start()
    try:
        assert wait_for(lambda: int(_plant(client).get('periods', 0)) > 2 * RATE, 60), \
            ('graph did not start', g.failed())
        d0 = _fresh(client, time.monotonic())
        ages = []
        for _ in range(5):  # the feedforward reports about once a second
            _fresh(client, time.monotonic() + 0.6)
            ages.append(int(_node(client, 'inverse_dahl_feedforward').get('amplitude_age', -1)))
        d1 = _plant(client)
        periods = int(d1['periods']) - int(d0['periods'])
        missed = int(d1['input_misses']) - int(d0['input_misses'])
        assert periods > 2 * RATE and missed < 0.1 * periods, (d0, d1)
        # the commands come about a lookahead ahead (waiting: 2 periods, 10 ms, here)
        assert float(d1['command_lead_p50_us']) > 1e6 * lookahead / 2 / RATE, d1
        # an amplitude of the adaptive node is in use, at least amplitude_delay old, and about
        # lookahead + a few bursts (its state block, its poll and its burst) old
        age = sorted(ages)[len(ages) // 2]
        burst = tp.burst_periods(1.0 / RATE)
        assert controller.amplitude_delay <= age <= lookahead + 20 * burst, ages
        assert g.alive(), g.failed()
    finally:
        codes = g.stop()
        client.close()
    assert_graph_stopped(g, codes)


def test_a_restarted_stage_is_followed_however_late_its_first_references_come():
    """The plant is killed and started again; the feedforward is stopped (SIGSTOP, 2 s) as
    the new time line's first reference appears, as a busy host may hold it. The first new
    references it then takes are too old to use (dropped by age), the rest start hundreds of
    periods past period 0: the new line must still be followed, since the old one has been
    quiet longer than that. (Before, a past line had to start within the 1 s window of period
    0: the feedforward refused every new reference and the stage got no command again.)"""
    from piezo_msgs_py.periods import Periods
    domain = next_domain()
    stage = stage_profile('lab', command_period=1.0 / RATE)
    values = graph_values('lab', 'realtime', stage=stage)
    values['inverse_dahl_feedforward']['dither.frequency'] = RATE / 4
    values['dahl_plant'].update({'start_subscribers': 2, 'start.reference': 3})
    periods = Periods(1.0 / RATE)
    client = RosClient(domain)
    for topic in (tp.DIAGNOSTICS, tp.REFERENCE):
        client.listen(topic)
    g = Graph(values, env_for(domain)).start()
    try:
        # 8 s: the new line's stamps stay far behind the old line's while it is followed
        assert wait_for(lambda: int(_plant(client).get('periods', 0)) > 8 * RATE, 60), \
            ('graph did not start', g.failed())
        plant = next(p for p in g.procs if p.name == 'dahl_plant')
        plant.popen.kill()
        plant.popen.wait()
        with client.lock:
            old = max(periods.index(m.header.stamp) for m in client.messages[tp.REFERENCE.name])
            seen = len(client.messages[tp.REFERENCE.name])
        time.sleep(1.0)
        ff = next(p for p in g.procs if p.name == 'inverse_dahl_feedforward')
        g.restart('dahl_plant')

        def new_line() -> bool:
            with client.lock:
                return any(periods.index(m.header.stamp) < old - 2 * RATE
                           for m in client.messages[tp.REFERENCE.name][seen:])
        assert wait_for(new_line, 60, interval=0.002), g.log_tail('dahl_plant')
        os.kill(ff.popen.pid, signal.SIGSTOP)
        time.sleep(2.0)  # below the 3 s lease: the graph keeps the node
        os.kill(ff.popen.pid, signal.SIGCONT)
        d0 = _fresh(client, time.monotonic() + 3.0)
        d1 = _fresh(client, time.monotonic() + 1.5)
        ran = int(d1['periods']) - int(d0['periods'])
        missed = int(d1['input_misses']) - int(d0['input_misses'])
        ffd = _node(client, 'inverse_dahl_feedforward')
        assert ran > 0.5 * RATE and missed < 0.1 * ran, (d0, d1, ffd)
        # it computes the new line's periods (its report and the stage's: up to 1 s apart)
        assert abs(int(ffd['last_period']) - int(d1['period_index'])) <= 2 * RATE, (d1, ffd)
        assert 'new time line' in g.log_tail('inverse_dahl_feedforward', 200), ffd
        assert g.alive(), g.failed()
    finally:
        codes = g.stop()
        client.close()
    assert_graph_stopped(g, codes)
