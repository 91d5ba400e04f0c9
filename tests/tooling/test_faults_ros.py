"""Fault injection against the real realtime graph (the functions of ``piezo-lab faults``,
shorter): bad messages on every input topic, over-voltage, hostile SetParameters, a flood,
a command stall (watchdog) and SIGKILL + restart of each node, at 200 Hz."""
import json

import pytest

from piezo_lab.faults import FaultConfig, run_faults, summary_line

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp('faults')
    cfg = FaultConfig(param_calls=24, settle_s=1.5, flood_s=1.0,
                      domain_id=161)
    s = run_faults(out, cfg)
    assert json.loads((out / 'faults.json').read_text())['injected'] == s['injected']
    print(summary_line(s))
    return {r['kind']: r for r in s['faults']}, s


def test_every_fault_kind_was_injected(summary):
    by_kind, s = summary
    assert {'bad_command', 'bad_state', 'bad_reference', 'bad_dither_amplitude', 'overvoltage',
            'parameters', 'flood_reference',
            'flood_command', 'watchdog',
            'restart_dahl_plant', 'restart_bag_recorder'} <= set(by_kind)
    assert s['bad_inputs_tried'] >= 4 * 60 + 24
    # every node (restarted ones included) stops cleanly at the end: nothing crashed
    # (a process whose work was done but whose middleware teardown then hung, the rare
    # destroy_node hang, is listed in teardown_hangs with its stack dump, not a crash)
    assert all(c == 0 or n in s['teardown_hangs'] for n, c in s['exit_codes'].items()), (
        s['exit_codes'], s['teardown_hangs'])
    # what the recorder lost is counted per bag (reported, not asserted: under these faults a
    # run has lost 0 to a few hundred of ~50000, from the stalls after a SIGKILL)
    assert all(isinstance(v, int) and v >= 0 for v in s['messages_lost_by_bag'].values()), (
        s['messages_lost_by_bag'])
    # what the shared-memory clean-up at the end did is reported (in these runs Fast DDS had
    # reclaimed the killed processes' segments itself: 0 removed)
    assert set(s['shm_cleaned']) == {'segments_removed', 'ports_removed', 'in_use'}
    # and broken down by topic, adding up to the same count
    assert sum(s['messages_lost_by_topic'].values()) == s['messages_lost'], (
        s['messages_lost_by_topic'], s['messages_lost'])


def test_the_recorder_marks_every_restart(summary):
    _, s = summary
    assert s['recorder_marked_restarts'] and all(s['recorder_marked_restarts'].values()), (
        s['recorder_marked_restarts'], s['recorder_markers'])


# every kind, with its pass condition (piezo_lab.faults): bad input on each topic, over-voltage,
# hostile parameters, floods (memory flat, period kept, recovered), the watchdog, and SIGKILL +
# restart of each node and of the recorder (tracking back within 1 s of the new process's
# first message, no traceback elsewhere)
@pytest.mark.parametrize('kind', ['bad_command', 'bad_state', 'bad_reference',
                                  'bad_dither_amplitude',
                                  'overvoltage', 'parameters', 'flood_reference',
                                  'flood_command', 'watchdog', 'restart_trajectory_generator',
                                  'restart_adaptive_dither_pid',
                                  'restart_inverse_dahl_feedforward', 'restart_dahl_plant',
                                  'restart_bag_recorder'])
def test_fault_survived(summary, kind):
    by_kind, _ = summary
    # the whole record as text: pytest would shorten a dict, and a failure needs its figures
    assert by_kind[kind]['passed'], json.dumps(by_kind[kind], indent=1, default=str)
