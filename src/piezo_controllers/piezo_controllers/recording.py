"""Runs as rosbag2 bags and back: the one path from a run to its analysis.

:func:`write_run_bag` records a batch run on the graph's topics (same names, types and
units as :mod:`piezo_msgs_py.topics`) with messages serialised by rclpy, so a batch bag and
a graph bag are read by the same :func:`read_run_bag`. The run's description (experiment,
profile, controller, ...) is stored as JSON in metadata.yaml ``custom_data['piezo.run']``.
"""
from __future__ import annotations

import json
from pathlib import Path
import time

import numpy as np

from piezo_msgs_py import topics as tp
from piezo_msgs_py.bag_reader import BagError, bag_info, read_joint_states, \
    read_trajectory_points

from .closed_loop import RunResult

RUN_KEY = 'piezo.run'
COUNTERS_KEY = 'piezo.counters'


def _abs(topic: tp.Topic) -> str:
    """Absolute name of a contract topic in the root namespace (as a recorder stores it)."""
    return topic.name if topic.name.startswith('/') else '/' + topic.name


def _time_msg(t: float):
    from builtin_interfaces.msg import Time
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def write_run_bag(run: RunResult, path: Path, meta: dict) -> Path:
    """Write ``run`` as a bag directory at ``path``; returns the path."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from piezo_msgs_py.bag import BagWriter

    names = list(tp.AXES)
    t0_ns = time.time_ns()
    with BagWriter(path, fsync=False) as bag:
        for topic in (tp.STATE, tp.REFERENCE, tp.DITHER_AMPLITUDE, tp.APPLIED_COMMAND):
            bag.add_topic(_abs(topic), topic.type)
        bag.set_custom_data(RUN_KEY, json.dumps(meta))
        bag.set_custom_data(COUNTERS_KEY, json.dumps(run.counters))

        def joint(t, position=(), velocity=(), effort=()):
            m = JointState(name=names, position=[float(v) for v in position],
                           velocity=[float(v) for v in velocity],
                           effort=[float(v) for v in effort])
            m.header.stamp = _time_msg(t)
            return serialize_message(m)

        for k, t in enumerate(run.t):
            log = t0_ns + int(round(t * 1e9))
            bag.write(_abs(tp.STATE), joint(t, run.y[k], run.v[k], run.f_h[k]), log)
            ref = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(
                positions=[float(v) for v in run.r[k]],
                velocities=[float(v) for v in run.rd[k]])])
            ref.header.stamp = _time_msg(t)
            bag.write(_abs(tp.REFERENCE), serialize_message(ref), log)
            bag.write(_abs(tp.DITHER_AMPLITUDE), joint(t, run.a_eff[k], run.e_t[k], run.a[k]),
                      log)
            bag.write(_abs(tp.APPLIED_COMMAND), joint(t, effort=run.u[k]), log)
    return path


def run_meta(path: Path) -> dict:
    """The run description stored in a bag (empty dict if it has none)."""
    info = bag_info(path)
    raw = info['custom_data'].get(RUN_KEY)
    return json.loads(raw) if raw else {}


def read_run_bag(path: Path, progress=None) -> tuple[RunResult, dict]:
    """Read a run back from its bag: one row per command period present on every topic.

    Raises BagError naming the problem when the bag lacks a needed topic or is unreadable.
    A truncated bag yields what can be read, with ``meta['truncated'] = True``.
    """
    info = bag_info(path)
    meta = json.loads(info['custom_data'].get(RUN_KEY, '{}') or '{}')
    counters = json.loads(info['custom_data'].get(COUNTERS_KEY, '{}') or '{}')
    state = read_joint_states(path, tp.STATE.name, progress=progress)
    ref = read_trajectory_points(path, tp.REFERENCE.name, progress=progress)
    cmd = read_joint_states(path, tp.APPLIED_COMMAND.name, progress=progress)
    topics = info['topics']
    dith = (read_joint_states(path, tp.DITHER_AMPLITUDE.name, progress=progress)
            if _abs(tp.DITHER_AMPLITUDE) in topics else None)
    if len(state['stamp']) < 2:
        raise BagError(f'bag {path}: topic {tp.STATE.name} has fewer than two samples')
    ts = meta.get('command_period_s') or float(np.median(np.diff(state['stamp'])))
    series = [state, ref, cmd] + ([dith] if dith is not None else [])
    keys = [np.round(s['stamp'] / ts).astype(np.int64) for s in series]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    if common.size == 0:
        raise BagError(f'bag {path}: no command period is present on every topic')

    def pick(s, k, field):
        _, first = np.unique(k, return_index=True)  # one message per period (first wins)
        lookup = dict(zip(k[first], first))
        return s[field][[lookup[c] for c in common]]

    n = common.size
    nan = np.full((n, 2), np.nan)
    zero = np.zeros((n, 2))
    run = RunResult(
        t=common * ts, r=pick(ref, keys[1], 'positions'), rd=pick(ref, keys[1], 'velocities'),
        y=pick(state, keys[0], 'position'), x=nan, v=pick(state, keys[0], 'velocity'),
        f_h=pick(state, keys[0], 'effort'), u=pick(cmd, keys[2], 'effort'),
        a=pick(dith, keys[3], 'effort') if dith is not None else zero,
        a_eff=pick(dith, keys[3], 'position') if dith is not None else zero,
        e_t=pick(dith, keys[3], 'velocity') if dith is not None else zero,
        counters=counters)
    meta = dict(meta)
    meta['truncated'] = bool(state['truncated'] or ref['truncated'] or cmd['truncated'])
    meta['periods'] = int(n)
    meta['bag'] = str(path)
    return run, meta
