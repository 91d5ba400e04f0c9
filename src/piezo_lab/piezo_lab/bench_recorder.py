"""``piezo-lab bench`` section ``recorder``: how much ``bag_recorder`` takes, and how long
``piezo-lab analyze`` needs for a bag.

``bag_recorder`` as a process recording one two-axis JointState topic that the bench publishes
(pre-serialized, control QoS) at rising rates; the bag is read back and each stage's messages
counted by stamp: ``sustained_msgs_per_s`` (highest achieved rate with none dropped),
``dropped``, ``drops_begin_at_msgs_per_s``, beside the recorder's own count of drops
(``recorder_reported_dropped``, by topic too) and what the 1 kHz graph offers
(``graph_full_rate_msgs_per_s``: the messages per second in the bag of the graph section's
separate run, measured there). ``analyze``: the wall time of ``piezo-lab analyze`` of a 60 s
(10 s ``--quick``) two-axis 1 kHz bag against reading the same messages raw with the mcap
library.
"""
from __future__ import annotations

import os
import time

import numpy as np

from .bench_realtime import GRAPH_DOMAIN_ID

RECORDER_TOPIC = 'bench_load'


def _publish_paced(pub, rate: float, seconds: float, stage: int) -> tuple[int, float]:
    """Publish pre-serialized two-axis JointStates at ``rate`` for ``seconds``; stamps encode
    the stage (``stage`` s + i us). Returns (sent, achieved rate)."""
    from piezo_msgs_py.packing import joint_state_bytes
    from piezo_msgs_py.periods import Periods
    us = Periods(1e-6)
    y = np.array([1e-6, -2e-6])
    msgs = [joint_state_bytes(us.stamp(stage * 1_000_000 + i), y, y, y)
            for i in range(int(rate * seconds))]
    t0 = time.perf_counter()
    for i, raw in enumerate(msgs):
        pub.publish(raw)
        if i % 16 == 15:
            lag = t0 + (i + 1) / rate - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    return len(msgs), len(msgs) / (time.perf_counter() - t0)


def recorder_throughput(rates: list[float], seconds: float, domain_id: int) -> dict:
    """``bag_recorder`` as its own process, recording one topic that this process publishes
    (two-axis JointState, the control QoS) at each rate in turn; the bag is read back
    afterwards and every stage's messages counted by stamp. dropped = sent - written."""
    from pathlib import Path
    import tempfile

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from piezo_msgs_py import topics as tp
    from piezo_msgs_py.periods import raw_stamp_ns

    from .graph import Graph, RECORDER, ros_env
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-recorder-'))
    bag = workdir / 'bag'
    env = ros_env(domain_id)
    graph = Graph({RECORDER: {'output': str(bag), 'topics': ['/' + RECORDER_TOPIC]}}, env,
                  workdir=workdir)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'piezo_bench_load_{domain_id}', context=context)
    pub = node.create_publisher(tp.message_type(tp.STATE), RECORDER_TOPIC,
                                tp.qos_profile(tp.STATE))
    stages = []
    try:
        graph.start()
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1:
            if time.monotonic() > deadline or not graph.alive():
                raise RuntimeError('bag_recorder did not subscribe: '
                                   + graph.log_tail(RECORDER, 5))
            time.sleep(0.05)
        time.sleep(0.5)
        for i, rate in enumerate(rates):
            sent, achieved = _publish_paced(pub, rate, seconds, i + 1)
            stages.append(dict(offered_msgs_per_s=rate, achieved_msgs_per_s=achieved,
                               sent=sent))
            time.sleep(1.0)  # let the recorder drain before the next stage
        time.sleep(1.0)
    finally:
        codes = graph.stop()
        node.destroy_node()
        context.try_shutdown()
    from mcap.reader import make_reader

    from piezo_msgs_py.bag_reader import bag_info, dropped_by_topic
    counts = [0] * (len(rates) + 1)
    for mcap in sorted(bag.glob('*.mcap')):
        with open(mcap, 'rb') as fh:
            for _, channel, message in make_reader(fh).iter_messages():
                if channel.topic == '/' + RECORDER_TOPIC:
                    ns = raw_stamp_ns(message.data)
                    stage = 0 if ns is None else ns // 10**9
                    if 0 < stage <= len(rates):
                        counts[stage] += 1
    reported = int(bag_info(bag)['custom_data'].get('piezo.dropped_messages', -1))
    reported_by_topic = dropped_by_topic(bag)
    for i, st in enumerate(stages):
        st['written'] = counts[i + 1]
        st['dropped'] = st['sent'] - st['written']
    clean = [st for st in stages if st['dropped'] == 0]
    first_drop = next((st for st in stages if st['dropped'] > 0), None)
    return dict(
        stage_s=seconds, stages=stages, recorder_exit=codes.get(RECORDER),
        recorder_reported_dropped=reported, recorder_reported_dropped_by_topic=reported_by_topic,
        sustained_msgs_per_s=max((st['achieved_msgs_per_s'] for st in clean), default=0.0),
        dropped=sum(st['dropped'] for st in stages),
        drops_begin_at_msgs_per_s=None if first_drop is None
        else first_drop['achieved_msgs_per_s'])


def analyze_time(seconds: float) -> dict:
    """Wall time of ``analyze`` of one bag of a ``seconds`` long two-axis 1 kHz run (batch
    engine, paper/tracking/adaptive, written by ``recording.write_run_bag``), against reading
    the same bag's messages raw with the mcap library (no deserialization), same run."""
    from pathlib import Path
    import tempfile

    from mcap.reader import make_reader

    from .analysis import analyze
    from .experiments import run_experiment
    from .recording import write_run_bag
    workdir = Path(tempfile.mkdtemp(prefix='piezo-bench-analyze-'))
    bags = []

    def on_run(meta: dict, run) -> None:
        bags.append(write_run_bag(run, workdir / f'run{len(bags)}', meta))
    run_experiment('tracking', 'paper', 'adaptive', on_run=on_run, duration=seconds)
    bag = bags[0]
    t0 = time.perf_counter()
    n = 0
    for mcap in sorted(bag.glob('*.mcap')):
        with open(mcap, 'rb') as fh:
            for _ in make_reader(fh).iter_messages():
                n += 1
    raw_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, errors = analyze([bag], workdir / 'analysis', say=lambda *_a, **_k: None)
    analyze_s = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in bag.iterdir())
    return dict(simulated_s=seconds, messages=n, bag_mib=size / 2**20, analyze_s=analyze_s,
                raw_mcap_read_s=raw_s, ratio_vs_raw_read=analyze_s / raw_s,
                errors=len(errors))


def bench_recorder(quick: bool, domain_id: int | None = None) -> dict:
    """The ``recorder`` section: throughput into the bag and analyze time."""
    from .graph import recorder_available
    if domain_id is None:
        domain_id = int(os.environ.get('PIEZO_BENCH_DOMAIN_ID', GRAPH_DOMAIN_ID)) + 5
    out = {}
    if recorder_available():
        rates = ([1000.0, 6000.0] if quick
                 else [1000.0, 3000.0, 6000.0, 10000.0, 20000.0, 30000.0, 45000.0])
        out = recorder_throughput(rates, 1.0 if quick else 5.0, domain_id)
    out['analyze'] = analyze_time(10.0 if quick else 60.0)
    return out


def markdown_rows(rec: dict) -> list[str]:
    """The section's lines in the bench table."""
    rows = ['', 'Recorder (bag_recorder process; one two-axis JointState topic published '
            'from the bench process at each rate in turn, the bag read back):', '',
            '| offered [msg/s] | achieved [msg/s] | sent | written | dropped |',
            '|---|---|---|---|---|']
    rows += [f'| {st["offered_msgs_per_s"]:.0f} | {st["achieved_msgs_per_s"]:.0f} | '
             f'{st["sent"]} | {st["written"]} | {st["dropped"]} |'
             for st in rec.get('stages', [])]
    if 'stages' in rec:
        begin = rec['drops_begin_at_msgs_per_s']
        rows += ['', f'Sustained without a drop: {rec["sustained_msgs_per_s"]:.0f} msg/s '
                 f'(the 1 kHz graph above recorded '
                 f'{rec.get("graph_full_rate_msgs_per_s", float("nan")):.0f}); '
                 + ('no drops at any rate tried' if begin is None
                    else f'drops begin at {begin:.0f} msg/s')
                 + f'; the recorder itself reported {rec["recorder_reported_dropped"]} '
                 'dropped.']
    a = rec['analyze']
    rows += ['', f'`analyze` of a {a["simulated_s"]:g} s two-axis 1 kHz bag '
             f'({a["messages"]} messages, {a["bag_mib"]:.1f} MiB): {a["analyze_s"]:.1f} s; '
             f'reading its messages raw with mcap: {a["raw_mcap_read_s"]:.2f} s '
             f'(ratio {a["ratio_vs_raw_read"]:.0f}).']
    return rows
