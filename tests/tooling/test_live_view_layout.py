"""The shipped Foxglove layout: current, installed, and naming only what exists live and in bags.

Every message path of ``src/piezo_lab/layouts/piezo_stage.json`` must resolve in the JSON
schema of the live view's channel of that topic, and every topic it names but the live view's
own two must be a topic of the graph's contract (what ``bag_recorder`` records).
"""
import json
from pathlib import Path
import re

from piezo_lab import layout
from piezo_lab.live_feed import CHANNELS, ERROR_TOPIC, STAGE_TIMING_TOPIC
from piezo_msgs_py import topics as tp

ROOT = Path(__file__).resolve().parents[2]


def _abs(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def _paths(text: str) -> list[str]:
    out = []

    def walk(node):
        if isinstance(node, dict):
            for key, v in node.items():
                if key in ('value', 'xValuePath') and isinstance(v, str):
                    out.append(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(json.loads(text))
    return out


def _resolves(schema: dict, fields: str) -> bool:
    node = schema
    for part in re.findall(r'\.([A-Za-z_]\w*)(?:\[\d+\])?', fields):
        while node.get('type') == 'array':
            node = node['items']
        props = node.get('properties', {})
        if part not in props:
            return False
        node = props[part]
    return True


def test_the_shipped_layout_is_the_generated_one_and_installed():
    assert layout.LAYOUT_FILE == ROOT / 'src/piezo_lab/layouts/piezo_stage.json'
    assert layout.LAYOUT_FILE.read_text() == layout.layout_json(), \
        'stale: run python -m piezo_lab.layout --write'
    setup = (ROOT / 'src/piezo_lab/setup.py').read_text()
    assert "('share/piezo_lab/layouts', ['layouts/piezo_stage.json'])" in setup


def test_every_path_resolves_live_and_every_topic_but_the_live_ones_is_recorded():
    text = layout.LAYOUT_FILE.read_text()
    schemas = {_abs(name): schema for name, schema in CHANNELS}
    paths = _paths(text)
    assert len(paths) >= 20
    for path in paths:
        topic, fields = re.fullmatch(r'(/[\w/]+)((?:\.\w+(?:\[\d+\])?)*)', path).groups()
        assert topic in schemas, path
        assert _resolves(schemas[topic], fields), path
    live_only = {_abs(ERROR_TOPIC), _abs(STAGE_TIMING_TOPIC)}
    recorded = {_abs(t.name) for t in tp.ALL_TOPICS}
    used = layout.topics_used(text)
    assert live_only <= used  # the error is plotted
    assert used - live_only <= recorded, used - live_only - recorded
    for wanted in ('/state', '/reference', '/applied_command', '/dither_amplitude',
                   '/diagnostics'):
        assert wanted in used, wanted
    # the contour: y against x, of the position and of the reference
    assert {'/state.points[0].positions[0]', '/reference.points[0].positions[0]'} <= set(paths)
