"""The Foxglove layout shipped with the package, built with ``foxglove.layouts`` (foxglove-sdk).

``src/piezo_lab/layouts/piezo_stage.json`` (installed as
``share/piezo_lab/layouts/piezo_stage.json``) is :func:`layout_json`; ``python -m
piezo_lab.layout --write`` rewrites it, and ``tests/tooling/test_live_view.py`` fails while it
is stale. Its plots read message paths that a recorded bag and the live view both have
(``/state``, ``/reference``, ``/applied_command``, ``/feedback_command``, ``/command``,
``/dither_amplitude``, ``/diagnostics``: the live view sends them shaped as the ROS messages),
plus the two channels only the live view has: ``/live_view/tracking_error`` and
``/live_view/stage_timing`` (a bag shows them empty).

    python -m piezo_lab.layout              # print it
    python -m piezo_lab.layout --write      # rewrite the shipped file (from the checkout)
"""
from __future__ import annotations

import json
from pathlib import Path
import re
import sys

from .live_feed import ERROR_TOPIC, STAGE_TIMING_TOPIC

LAYOUT_FILE = Path(__file__).resolve().parents[1] / 'layouts' / 'piezo_stage.json'
"""The shipped layout in the checkout (``src/piezo_lab/layouts/piezo_stage.json``)."""

NOTE = f"""**Piezo stage** (piezo_lab layout). Live: `piezo-lab up --live`, then Open
connection, Foxglove WebSocket, `ws://localhost:8765`. A bag: open its `.mcap`.

The live view samples the graph (every 20th period at 1 kHz: 50 samples/s). A bag has
every period, in sample blocks of several periods a message; the plots show each block's
first sample. `/{ERROR_TOPIC}` (r - y per axis) and `/{STAGE_TIMING_TOPIC}` exist only live;
in a bag compare `/reference` with `/state`. A graph's bag records `/reference` when it
arrives, 100 periods ahead of its period: there the reference leads the position by 0.1 s."""


def _plot(title: str, series: list[tuple[str, str]], **config):
    import foxglove.layouts as fl
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=v, label=label) for v, label in series],
        show_legend=True, **config))


def _xy(title: str, series: list[tuple[str, str, str]]):
    import foxglove.layouts as fl
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        x_axis_val='custom', axis_scales_mode='lockedScales', show_legend=True,
        paths=[fl.PlotSeries(value=y, x_value_path=x, label=label) for x, y, label in series]))


def _column(*panels, proportions=None):
    import foxglove.layouts as fl
    proportions = proportions or [1] * len(panels)
    return fl.SplitContainer(direction='column', items=[
        fl.SplitItem(content=p, proportion=w) for p, w in zip(panels, proportions)])


def build_layout():
    """The layout: tab Tracking (error, position against reference per axis, the contour y
    against x, voltages, dither level) and tab Timing (the stage's timing, diagnostics)."""
    import foxglove.layouts as fl
    err = '/' + ERROR_TOPIC
    timing = '/' + STAGE_TIMING_TOPIC
    tracking = fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=_column(
            _plot('Tracking error r - y [nm] (live view only)',
                  [(f'{err}.x_nm', 'x'), (f'{err}.y_nm', 'y')]),
            _plot('x: position and reference [m]',
                  [('/state.points[0].positions[0]', 'position x_m'),
                   ('/reference.points[0].positions[0]', 'reference r')]),
            _plot('y: position and reference [m]',
                  [('/state.points[0].positions[1]', 'position y_m'),
                   ('/reference.points[0].positions[1]', 'reference r')]))),
        fl.SplitItem(proportion=2, content=_column(
            _xy('Contour: y against x [m]',
                [('/state.points[0].positions[0]', '/state.points[0].positions[1]',
                  'position'),
                 ('/reference.points[0].positions[0]', '/reference.points[0].positions[1]',
                  'reference')]),
            _plot('Voltage [V]',
                  [('/applied_command.points[0].effort[0]', 'applied x'),
                   ('/applied_command.points[0].effort[1]', 'applied y'),
                   ('/feedback_command.points[0].effort[0]', 'servo u_fb x'),
                   ('/feedback_command.points[0].effort[1]', 'servo u_fb y'),
                   ('/command.points[0].effort[0]', 'feedforward u_ff x'),
                   ('/command.points[0].effort[1]', 'feedforward u_ff y')]),
            _plot('Dither level A (adaptive_dither_pid)',
                  [('/dither_amplitude.points[0].effort[0]', 'A x'),
                   ('/dither_amplitude.points[0].effort[1]', 'A y')]),
            fl.MarkdownPanel(title='About this layout', config=fl.MarkdownConfig(
                markdown=NOTE)),
            proportions=[3, 2, 2, 1]))])
    timing_tab = fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=_column(
            _plot('Stage: deadline misses, input misses, late periods (live view only)',
                  [(f'{timing}.deadline_misses', 'deadline misses'),
                   (f'{timing}.input_misses', 'input misses'),
                   (f'{timing}.late_periods', 'late periods'),
                   (f'{timing}.watchdog_trips', 'watchdog trips')]),
            _plot('Stage: real-time factor (live view only)',
                  [(f'{timing}.realtime_factor', 'last window'),
                   (f'{timing}.realtime_factor_run', 'run')]),
            _plot('Dither: tracking error measure e_t [m]',
                  [('/dither_amplitude.points[0].velocities[0]', 'e_t x'),
                   ('/dither_amplitude.points[0].velocities[1]', 'e_t y')]))),
        fl.SplitItem(proportion=2, content=_column(
            fl.DiagnosticsSummaryPanel(config=fl.DiagnosticsSummaryConfig(
                topic_to_render='/diagnostics', sort_by_level=True)),
            fl.DiagnosticsDetailPanel(config=fl.DiagnosticsDetailConfig(
                topic_to_render='/diagnostics', selected_name='piezo/dahl_plant',
                selected_hardware_id='piezo_stage'))))])
    return fl.Layout(content=fl.TabContainer(tabs=[
        fl.TabItem(title='Tracking', content=tracking),
        fl.TabItem(title='Timing', content=timing_tab)]))


def layout_json() -> str:
    """The layout as the shipped file holds it (indented JSON, newline at the end)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + '\n'


def topics_used(text: str) -> set[str]:
    """Every topic a layout's message paths and panels name (``/a/b.field`` -> ``/a/b``)."""
    data = json.loads(text)
    found: set[str] = set()

    def walk(node) -> None:
        if isinstance(node, dict):
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
        elif isinstance(node, str):
            m = re.fullmatch(r'(/[A-Za-z_][\w/]*)(\.[^\s]*)?', node)
            if m:
                found.add(m.group(1))
    walk(data)
    return found


def main(argv: list[str]) -> int:
    """Print the layout, or ``--write`` it to :data:`LAYOUT_FILE`."""
    text = layout_json()
    if argv == ['--write']:
        LAYOUT_FILE.parent.mkdir(parents=True, exist_ok=True)
        LAYOUT_FILE.write_text(text)
        print(LAYOUT_FILE)
        return 0
    if argv:
        print('usage: python -m piezo_lab.layout [--write]', file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
