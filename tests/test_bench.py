"""``piezo-lab bench --quick`` writes bench.json with every section and key (no speed asserted:
the figures depend on the machine and its load)."""
import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

GRAPH_KEYS = ('period_jitter_p50_us', 'period_jitter_p99_us', 'period_jitter_max_us',
              'deadline_misses', 'deadline_miss_fraction', 'latency_p50_us', 'latency_p99_us',
              'pingpong_rtt_p50_us', 'pingpong_rtt_p99_us', 'latency_ratio_vs_rclpy_pingpong',
              'lockstep_steps_per_s', 'cpu_us_per_period', 'realtime', 'pingpong',
              'realtime_composed')
NODES = ('dahl_plant', 'trajectory_generator', 'adaptive_dither_pid', 'inverse_dahl_feedforward')


def test_bench_quick_writes_every_section(tmp_path: Path):
    env = dict(os.environ, PIEZO_BENCH_DOMAIN_ID=os.environ.get('PIEZO_BENCH_DOMAIN_ID', '121'))
    res = subprocess.run([str(Path(sys.executable).parent / 'piezo-lab'), 'bench', '--quick',
                          '--out', str(tmp_path)], env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    bench = json.loads((tmp_path / 'bench.json').read_text())
    assert {'machine', 'quick', 'batch', 'graph', 'recorder', 'memory'} <= set(bench)
    assert 'axis_steps_per_s' in bench['batch']
    g = bench['graph']
    for key in GRAPH_KEYS:
        assert key in g, key
    assert g['realtime']['periods'] > 0
    # the composed run: one process ran the four nodes for every period
    c = g['realtime_composed']
    assert c['composed'] and c['periods'] == g['realtime']['periods']
    assert set(c['cpu_us_per_period']) >= {'composed_graph'}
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
    assert rec['analyze']['errors'] == 0 and rec['analyze']['messages'] >= 4 * 10_000
    md = (tmp_path / 'bench.md').read_text()
    assert 'latency ratio vs ping-pong' in md and 'Sustained without a drop' in md
