"""An experiment through the real node graph leaves the graph's own bag; analysing it gives
the run's metrics, and an independent reader decodes every message."""
import json
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from piezo_lab.cli import main

pytestmark = pytest.mark.ros


def test_ros_engine_run_leaves_a_bag_that_analyses_to_the_same_metrics(tmp_path, monkeypatch):
    monkeypatch.setenv('PIEZO_ROS_DOMAIN_ID', '91')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    run = tmp_path / 'run'
    assert main(['experiment', 'tracking', '--controller', 'adaptive', '--engine', 'ros',
                 '--duration', '1.0', '--out', str(run)]) == 0
    live = json.loads((run / 'metrics.json').read_text())
    assert live['engine'] == 'ros'
    bags = [Path(b) for b in live['bags']]
    assert len(bags) == 1 and (bags[0] / 'metadata.yaml').exists()
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader(bags, default_typestore=store) as reader:
        topics = {c.topic for c in reader.connections}
        periods = {}  # topic -> command periods its messages carry
        for c, _, raw in reader.messages():
            msg = reader.deserialize(raw, c.msgtype)
            # a reference of 2B + 1 points carries B periods, a sample block one per point
            points = len(getattr(msg, 'points', ()))
            span = (points - 1) // 2 if c.topic == '/reference' else points
            periods[c.topic] = periods.get(c.topic, 0) + span
    assert {'/state', '/reference', '/applied_command', '/dither_amplitude'} <= topics
    # 1 s at 1 kHz: every period on every per-period topic (the reference several per message)
    for topic in ('/state', '/reference', '/applied_command', '/dither_amplitude'):
        assert periods[topic] >= 1000, (topic, periods)
    assert main(['analyze', str(bags[0]), '--out', str(tmp_path / 'an')]) == 0
    analysed = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    for key, value in live.items():
        if key not in ('figures', 'wall_time_s', 'bags'):
            assert analysed[key] == value, key
