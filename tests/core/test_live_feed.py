"""The live view's decimation, pairing and error, without ROS (``piezo_lab.live_feed``)."""
import json
import math

import pytest

from piezo_lab import live_feed as lf


@pytest.mark.parametrize('rate,live,every', [(1000.0, 50.0, 20), (200.0, 50.0, 4),
                                             (1000.0, 30.0, 33), (10.0, 50.0, 1)])
def test_decimation_is_rounded_periods_per_sample(rate, live, every):
    assert lf.decimation(rate, live) == every


def test_decimation_refuses_bad_rates():
    with pytest.raises(ValueError):
        lf.decimation(1000.0, 0.0)


def test_join_pairs_by_period_forgets_the_older_and_stays_bounded():
    join = lf.PeriodJoin(keep=100)
    for k in range(0, 120):
        join.stash('reference', k, (1e-6 * k, 0.0))
    assert join.take('reference', 8) == (8e-6, 0.0)
    assert join.take('reference', 8) is None  # taken once
    assert min(join.store['reference']) == 9  # no later sample is of an earlier period
    assert join.take('reference', 200) is None  # not come (yet)
    # no state for long (the stage stopped): what waits beyond keep is dropped, and counted
    for k in range(200, 600):
        join.stash('reference', k, (0.0, 0.0))
    assert len(join.store['reference']) <= 2 * 100 + 1 and join.dropped > 0
    assert max(join.store['reference']) == 599


def test_error_is_reference_minus_position_of_the_period():
    s = lf.ErrorSample(40, (1.0e-6, -2.0e-6), (0.9e-6, -2.5e-6))
    assert s.error == pytest.approx((0.1e-6, 0.5e-6))
    msg = lf.tracking_error(s, 1_000_000, ('x', 'y'))
    assert msg['header']['stamp'] == {'sec': 0, 'nsec': 40_000_000}
    assert msg['period'] == 40
    assert msg['x'] == s.reference[0] - s.position[0]
    assert msg['x_nm'] == pytest.approx(100.0) and msg['y_nm'] == pytest.approx(500.0)
    assert msg['norm_nm'] == pytest.approx(math.hypot(100.0, 500.0))
    json.dumps(msg, allow_nan=False)


def test_messages_are_shaped_as_the_ros_messages_and_valid_json():
    js = lf.sample_point(1001, 1_000_000, ('x', 'y'), [1.0, float('nan')], [], [3.0, 4.0])
    assert js['header']['stamp'] == {'sec': 1, 'nsec': 1_000_000}
    assert js['joint_names'] == ['x', 'y'] and len(js['points']) == 1
    point = js['points'][0]
    assert point['positions'] == [1.0, None] and point['velocities'] == []
    assert point['effort'] == [3.0, 4.0] and point['time_from_start'] == {'sec': 0, 'nsec': 0}
    ref = lf.reference_point(3, 1_000_000, ('x', 'y'), [1e-6, 2e-6], [0.0, 0.0], [0.0, 0.0])
    assert ref['points'][0]['positions'] == [1e-6, 2e-6]
    diag = lf.diagnostic_array(2_500_000_000, [(1, 'piezo/dahl_plant', 'late', 'piezo_stage',
                                                {'deadline_misses': 3})])
    assert diag['status'][0]['values'] == [{'key': 'deadline_misses', 'value': '3'}]
    timing = lf.stage_timing('gcs_bridge', {'deadline_misses': '3', 'realtime_factor': '0.99',
                                            'realtime_setup': 'gc frozen'})
    assert timing == {'node': 'gcs_bridge', 'deadline_misses': 3.0, 'realtime_factor': 0.99}
    for m in (js, ref, diag, timing):
        json.dumps(m, allow_nan=False)


def test_every_channel_has_a_titled_json_schema():
    names = [n for n, _ in lf.CHANNELS]
    assert len(names) == len(set(names))
    for _, schema in lf.CHANNELS:
        assert schema['type'] == 'object' and schema['title']
        json.dumps(schema)


def test_config_builder():
    cfg = lf.build_live_view_config(dict(command_rate_hz=1000.0, rate_hz=50.0,
                                         host='127.0.0.1', port=8765))
    assert cfg.every == 20 and cfg.period == 1e-3
    with pytest.raises(ValueError):
        lf.build_live_view_config(dict(command_rate_hz=1000.0, rate_hz=50.0, host=' ',
                                       port=8765))
