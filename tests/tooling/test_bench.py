"""``piezo-lab bench --quick`` writes bench.json with every section and key (no speed asserted:
the figures depend on the machine and its load)."""
import json
import math
import os
from pathlib import Path
import subprocess
import sys

import pytest

from piezo_lab.recording import BAG_BLOCK

pytestmark = pytest.mark.ros

RUN_KEYS = ('deadline_miss_fraction', 'watchdog_trips', 'period_jitter_p99_us', 'rms_error_nm',
            'lockstep_rms_error_nm', 'cpu_us_per_period', 'cpu_us_per_period_total',
            'targets_met', 'realtime_factor_run', 'input_misses', 'late_periods',
            'cpu_steal_fraction')
PLATFORM_KEYS = ('lateness_p50_us', 'lateness_p99_us', 'lateness_p999_us',
                 'late_half_period_fraction', 'rclpy_timer_cpu_us_per_tick', 'cpu_steal_fraction')
NODES = ('dahl_plant', 'trajectory_generator', 'adaptive_dither_pid', 'inverse_dahl_feedforward')


def test_bench_quick_writes_every_section(tmp_path: Path):
    env = dict(os.environ, PIEZO_BENCH_DOMAIN_ID=os.environ.get('PIEZO_BENCH_DOMAIN_ID', '121'))
    res = subprocess.run([str(Path(sys.executable).parent / 'piezo-lab'), 'bench', '--quick',
                          '--out', str(tmp_path)], env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    bench = json.loads((tmp_path / 'bench.json').read_text())
    assert {'machine', 'quick', 'batch', 'platform', 'graph', 'recorder', 'memory',
            'gcs', 'identification'} <= set(bench)
    ident = bench['identification']  # a 6 s excitation bag of lab, through identify's path
    assert ident['bag_duration_s'] == pytest.approx(6.0) and ident['bag_periods'] == 6000
    assert ident['wall_time_s'] > 0 and ident['fit_wall_time_s'] > 0
    assert ident['evaluations']['de_x'] > 0 and ident['model_evaluations'] > 0
    assert ident['status'] == 'ok' and ident['error'] == '', ident
    # what test_identification demands of a 6 s bag: each combination within 2 % of lab's
    err = ident['max_combination_error_pct']
    assert math.isfinite(err) and err < 2.0, ident['combination_error_pct']
    assert ident['targets_met'] == {'max_combination_error_pct': True}  # no wall target: 6 s
    gcs = bench['gcs']  # the link's round trips beside a bare TCP one, and the bridge's run
    for key in ('device_cycle', 'tcp_floor', 'query_idle', 'query_streaming'):
        assert gcs[key]['n'] > 0 and gcs[key]['p50_us'] > 0, key
    assert gcs['stream_points_per_s'] > 0 and gcs['recorder_blocks_per_s'] > 0
    b = gcs['bridge']  # every period published, or counted lost (a new stream after a fault)
    assert b['periods'] + b['lost_periods'] >= 10_000 and b['rms_error_nm'] > 0, b
    assert 0.0 <= b['cpu_steal_fraction'] <= 1.0, b
    assert {'gcs_bridge', 'gcs_emulator'} <= set(gcs['bridge']['cpu_us_per_period'])
    assert gcs['rms_ratio_vs_sim'] > 0
    assert 'axis_steps_per_s' in bench['batch']
    sw = bench['sweep']  # serial against a 2-worker local cluster, same points, same numbers
    assert sw['workers'] == 2 and sw['cluster_equals_serial'] is True
    for key in ('serial_points_per_s', 'cluster_points_per_s', 'speedup', 'pool_speedup',
                'overhead_per_point_ms', 'point_cost_ms'):
        assert sw[key] > 0, key
    for key in PLATFORM_KEYS:
        assert bench['platform'][key] >= 0, key
    g = bench['graph']
    for name in ('realtime_separate', 'realtime_composed'):
        run = g[name]
        for key in RUN_KEYS:
            assert key in run, (name, key)
        # every period of the run was stepped, and its error was measured from the bag
        assert run['periods'] == 10_000 and run['rms_error_nm'] > 0, run
        assert set(run['targets_met']) == {'deadline_miss_fraction', 'watchdog_trips',
                                           'rms_error_nm', 'cpu_us_per_period_total',
                                           'period_jitter_p99_us'}
    assert set(g['realtime_composed']['cpu_us_per_period']) >= {'composed_graph'}
    # the same run with the live view and a Foxglove protocol client subscribed to it all
    live = g['realtime_separate_live']
    for key in RUN_KEYS:
        assert key in live, key
    assert live['periods'] == 10_000 and live['rms_error_nm'] > 0, live
    lv = live['live_view']
    assert lv['client_error'] == '' and lv['messages_received'] > 0, lv
    assert lv['by_topic'].get('/live_view/tracking_error', 0) > 0, lv
    assert live['cpu_us_per_period']['live_view'] > 0 and lv['peak_rss_mib'] > 0
    assert g['lockstep_steps_per_s'] > 0
    for node in NODES:
        assert bench['memory'][node]['peak_rss_mib'] > 0, node
    rec = bench['recorder']
    # every message sent is in the bag or counted as dropped, and the recorder's own count
    # of drops (bag custom_data) is the bench's count from the bag read back
    assert rec['recorder_exit'] == 0
    for st in rec['stages']:
        assert st['written'] + st['dropped'] == st['sent'] > 0, st
    assert rec['recorder_reported_dropped'] == rec['dropped']
    assert sum(rec['recorder_reported_dropped_by_topic'].values()) == rec['dropped']
    # a 10 s batch bag: a reference per period, three per-period topics in sample blocks
    assert rec['analyze']['errors'] == 0
    assert rec['analyze']['messages'] >= 10_000 + 3 * 10_000 // BAG_BLOCK
    md = (tmp_path / 'bench.md').read_text()
    assert 'Floors of this run' in md and 'speed-up' in md and 'Sustained without a drop' in md
    assert 'with live view' in md
    assert 'identification wall time' in md
