"""The fault run: start the lab graph and the injector, run every fault kind in order, stop
the graph, and summarize it with the recorder's bags into faults.json."""
from __future__ import annotations

from dataclasses import asdict
import json
from pathlib import Path
import random
import time

import numpy as np

from piezo_controllers.parameters import graph_values
from piezo_stage_sim.model import stage_profile

from ..graph import Graph, RECORDER, recorder_available, ros_env
from .checks import drops_by_topic, RESTART_TOPICS
from .config import FaultConfig
from .context import FaultContext
from .hostile import INPUTS
from .injector import Injector
from .kinds import (
    fault_bad,
    fault_flood,
    fault_overvoltage,
    fault_parameters,
    fault_restart,
    fault_restart_recorder,
    fault_watchdog,
)


def _bound(kind, ctx: FaultContext):
    """``kind(ctx)`` as a step named like the kind (a step that raises is reported under
    its name)."""
    def step() -> dict:
        return kind(ctx)
    step.__name__ = kind.__name__
    return step


def execute(cfg: FaultConfig, out: Path) -> dict:
    """Start the graph and the injector, inject every fault in order, stop, summarize."""
    out.mkdir(parents=True, exist_ok=True)
    stage = stage_profile('lab', command_period=1.0 / cfg.rate_hz)
    values = graph_values('lab', 'realtime', stage=stage)
    values['inverse_dahl_feedforward']['dither.frequency'] = cfg.rate_hz / 4  # < rate/2
    bag = out / 'bag'
    if bag.exists() or any(bag.parent.glob(bag.name + '_restart*')):
        raise FileExistsError(f'{bag} exists (an earlier run): give --out a new directory')
    if recorder_available():
        values[RECORDER] = {'output': str(bag)}
    env = ros_env(cfg.domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    rng = random.Random(cfg.seed)
    inj = Injector(cfg.domain_id, stage.command_period)
    graph = Graph(values, env, workdir=out / 'graph').start()
    ctx = FaultContext(cfg, inj, graph, rng)
    results: list[dict] = []
    t0 = time.monotonic()
    try:
        while len(inj.state) < 20:
            if not graph.alive() or time.monotonic() - t0 > 60:
                raise RuntimeError('graph did not start: ' + ', '.join(graph.failed()))
            time.sleep(0.05)
        time.sleep(cfg.settle_s)
        steps = [*(lambda t=t: fault_bad(ctx, t) for t in INPUTS),
                 _bound(fault_overvoltage, ctx), _bound(fault_parameters, ctx),
                 *(lambda t=t: fault_flood(ctx, t) for t in ('reference', 'command')),
                 _bound(fault_watchdog, ctx),
                 *(lambda n=n: fault_restart(ctx, n) for n in cfg.restarts),
                 *([_bound(fault_restart_recorder, ctx)] if RECORDER in values else [])]
        for step in steps:
            try:
                res = step()
            except Exception as exc:  # noqa: BLE001 - a fault that breaks the runner fails
                res = dict(kind=getattr(step, '__name__', 'fault'), passed=False,
                           error=f'{type(exc).__name__}: {exc}')
            results.append(res)
            print(f"  {res['kind']:28s} {'ok' if res['passed'] else 'FAILED'}", flush=True)
        recorder_diag = dict(inj.status(RECORDER) or {})
    finally:
        codes = graph.stop()
        inj.close()
    from piezo_msgs_py.shm import clean_left_behind
    shm = clean_left_behind()  # what the SIGKILLed processes left in /dev/shm
    lost, gaps = _bag_summary(bag, recorder_diag, cfg.rate_hz)
    lost_by_bag = {str(bag): lost}
    lost_by_topic = drops_by_topic(bag)
    for extra in sorted(bag.parent.glob(bag.name + '_restart*')):  # a restarted recorder's
        more, _ = _bag_summary(extra, {}, cfg.rate_hz)
        lost_by_bag[str(extra)] = more
        lost = None if lost is None or more is None else lost + more
        for t, n in drops_by_topic(extra).items():
            lost_by_topic[t] = lost_by_topic.get(t, 0) + n
    markers = _recorder_markers(bag)
    # the recorder marks each restart: a 'publisher restarted' marker on what it publishes
    marked = {name: any(m['kind'] == 'publisher restarted' and m['topic'] == topic
                        for m in markers)
              for name, topic in RESTART_TOPICS.items() if name in cfg.restarts}
    summary = dict(
        injected=len(results), survived=sum(1 for r in results if r['passed']),
        bad_inputs_tried=ctx.bad_inputs, invalid_accepted=ctx.invalid_accepted,
        messages_lost=lost, messages_lost_by_bag=lost_by_bag,
        messages_lost_by_topic=lost_by_topic,
        messages_lost_causes_last_recorder={k: int(recorder_diag[k]) for k in
                                            ('dropped_queue_full', 'dropped_middleware')
                                            if k in recorder_diag},
        exit_codes=codes, teardown_hangs=graph.teardown_hangs(), shm_cleaned=shm,
        rate_hz=cfg.rate_hz,
        config=asdict(cfg), gaps=gaps, recorder_marked_restarts=marked,
        recorder_markers=markers[:50], faults=results)
    return summary

def _recorder_markers(bag: Path) -> list[dict]:
    """The recorder's own gap markers (``/bag_recorder/gaps``), or one error entry."""
    if not bag.exists():
        return []
    try:
        from piezo_msgs_py.bag_reader import read_gap_markers
        return [dict(m, from_s=round(m['from_s'], 3), to_s=round(m['to_s'], 3))
                for m in read_gap_markers(bag)]
    except Exception as exc:  # noqa: BLE001 - report, do not fail the run
        return [dict(topic='', kind=f'error: {type(exc).__name__}: {exc}')]

def _bag_summary(bag: Path, diag: dict, rate_hz: float) -> tuple[int | None, list]:
    """Messages lost (the bag's count, else the recorder's /diagnostics) and the stamp gaps of
    ``state`` and ``command`` in ``bag``."""
    lost = int(diag['messages_dropped']) if 'messages_dropped' in diag else None
    gaps: list = []
    if not bag.exists():
        return lost, gaps
    try:
        from piezo_msgs_py.bag_reader import bag_info, read_joint_states
        info = bag_info(bag)
        if 'piezo.dropped_messages' in info['custom_data']:
            lost = int(info['custom_data']['piezo.dropped_messages'])
        for topic in ('/state', '/command'):
            d = read_joint_states(bag, topic)
            k = np.round(d['stamp'] * rate_hz).astype(np.int64)
            ok = (d['position' if topic == '/state' else 'effort'].shape[0] == k.size)
            jumps = np.nonzero(np.diff(k) != 1)[0] if ok else []
            for j in jumps:
                if k[j + 1] <= k[j] and k[j + 1] > 0:
                    continue  # our own hostile or duplicate stamps, not a gap
                if abs(int(k[j + 1]) - int(k[j])) > 10**5:
                    continue  # hostile far-future / far-past stamps
                gaps.append(dict(topic=topic, from_period=int(k[j]),
                                 to_period=int(k[j + 1]),
                                 wall_s=round(float(d['t'][j + 1] - d['t'][j]), 3)))
    except Exception as exc:  # noqa: BLE001 - report, do not fail the run
        gaps.append(dict(error=f'{type(exc).__name__}: {exc}'))
    return lost, [g for g in gaps if 'error' in g or g['to_period'] - g['from_period'] > 2
                  or g['to_period'] < g['from_period']][:50]


def run_faults(out: Path, cfg: FaultConfig | None = None) -> dict:
    """Run every fault against the real graph; write ``out/faults.json``; return it."""
    cfg = cfg or FaultConfig()
    summary = execute(cfg, Path(out))
    (Path(out) / 'faults.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    return summary


def summary_line(s: dict) -> str:
    """The one-line summary ``piezo-lab faults`` prints."""
    failed = [r['kind'] for r in s['faults'] if not r['passed']]
    return (f"faults: {s['survived']}/{s['injected']} survived, "
            f"{s['bad_inputs_tried']} bad inputs tried, {s['invalid_accepted']} invalid "
            f"accepted, {s['messages_lost']} messages lost"
            + (f"; FAILED: {', '.join(failed)}" if failed else ''))
