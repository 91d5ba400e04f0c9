"""An experiment through the real node graph leaves the graph's own bag; analysing it gives
the run's metrics, and an independent reader decodes every message."""
import json
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from piezo_controllers.cli import main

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
        n = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert {'/state', '/reference', '/applied_command', '/dither_amplitude'} <= topics
    assert n >= 4 * 1000
    assert main(['analyze', str(bags[0]), '--out', str(tmp_path / 'an')]) == 0
    analysed = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    for key, value in live.items():
        if key not in ('figures', 'wall_time_s', 'bags'):
            assert analysed[key] == value, key
