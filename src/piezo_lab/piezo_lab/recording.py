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

from piezo_controllers.closed_loop import RunResult
from piezo_msgs_py import topics as tp
from piezo_msgs_py.bag_reader import bag_info, BagError, read_joint_states, read_trajectory_points

RUN_KEY = 'piezo.run'
BAG_BLOCK = 10
"""Periods per sample block in a batch run's bag (the graph's own blocks vary)."""
COUNTERS_KEY = 'piezo.counters'


def _abs(topic: tp.Topic) -> str:
    """Absolute name of a contract topic in the root namespace (as a recorder stores it)."""
    return topic.name if topic.name.startswith('/') else '/' + topic.name


def write_run_bag(run: RunResult, path: Path, meta: dict) -> Path:
    """Write ``run`` as a bag directory at ``path``; returns the path.

    Messages are serialised with rosbags' Jazzy typestore: exact CDR (little endian), which
    rclpy's ``deserialize_message`` and every rosbag2 reader decode. (rclpy's own
    ``serialize_message`` pads some messages to its size estimate, which strict readers
    refuse.)
    """
    from rosbags.typesys import get_typestore, Stores

    from piezo_msgs_py.bag import BagWriter

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    time_cls = types['builtin_interfaces/msg/Time']
    header_cls = types['std_msgs/msg/Header']
    traj_cls = types['trajectory_msgs/msg/JointTrajectory']
    point_cls = types['trajectory_msgs/msg/JointTrajectoryPoint']
    duration_cls = types['builtin_interfaces/msg/Duration']
    names = list(tp.AXES)
    empty = np.zeros(0)
    t0_ns = time.time_ns()

    def header(t: float):
        ns = int(round(t * 1e9))
        return header_cls(stamp=time_cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                          frame_id='')

    def stamp_ns(t: float) -> int:
        return int(round(t * 1e9))

    def block(k0: int, k1: int, position=None, velocity=None, effort=None) -> bytes:
        """A sample block of periods k0 .. k1 - 1 (``topics.Topic.samples``)."""
        base = stamp_ns(run.t[k0])
        points = []
        for k in range(k0, k1):
            d = stamp_ns(run.t[k]) - base
            points.append(point_cls(
                positions=empty if position is None else position[k].astype(np.float64),
                velocities=empty if velocity is None else velocity[k].astype(np.float64),
                accelerations=empty,
                effort=empty if effort is None else effort[k].astype(np.float64),
                time_from_start=duration_cls(sec=d // 1_000_000_000,
                                             nanosec=d % 1_000_000_000)))
        msg = traj_cls(header=header(run.t[k0]), joint_names=names, points=points)
        return bytes(store.serialize_cdr(msg, traj_cls.__msgtype__))

    with BagWriter(path, fsync=False) as bag:
        for topic in (tp.STATE, tp.REFERENCE, tp.DITHER_AMPLITUDE, tp.APPLIED_COMMAND):
            bag.add_topic(_abs(topic), topic.type)
        bag.set_custom_data(RUN_KEY, json.dumps(meta))
        bag.set_custom_data(COUNTERS_KEY, json.dumps(run.counters))
        for k, t in enumerate(run.t):
            log = t0_ns + stamp_ns(t)
            h = header(t)
            ref = traj_cls(header=h, joint_names=names, points=[point_cls(
                positions=run.r[k].astype(np.float64), velocities=run.rd[k].astype(np.float64),
                accelerations=empty, effort=empty,
                time_from_start=duration_cls(sec=0, nanosec=0))])
            bag.write(_abs(tp.REFERENCE), bytes(store.serialize_cdr(ref, traj_cls.__msgtype__)),
                      log)
            if (k + 1) % BAG_BLOCK and k + 1 < len(run.t):
                continue
            k0 = k - k % BAG_BLOCK  # a block of the periods up to k, out when k is done
            bag.write(_abs(tp.STATE), block(k0, k + 1, run.y, run.v, run.f_h), log)
            bag.write(_abs(tp.DITHER_AMPLITUDE), block(k0, k + 1, run.a_eff, run.e_t, run.a),
                      log)
            bag.write(_abs(tp.APPLIED_COMMAND), block(k0, k + 1, effort=run.u), log)
    return path


def adopt_graph_bag(src: Path, dest: Path, meta: dict, counters: dict) -> Path:
    """Move a bag the graph's recorder wrote to ``dest`` and add the run's description to its
    metadata.yaml ``custom_data`` (rosbag2 keeps custom_data as string -> string)."""
    import shutil

    import yaml
    shutil.move(str(src), str(dest))
    old = dest / f'{Path(src).name}_0.mcap'
    new = dest / f'{dest.name}_0.mcap'
    if old.exists() and old != new:
        old.rename(new)
    md_path = dest / 'metadata.yaml'
    md = yaml.safe_load(md_path.read_text())
    info = md['rosbag2_bagfile_information']
    info['relative_file_paths'] = [new.name]
    for f in info.get('files', []):
        f['path'] = new.name
    custom = info.get('custom_data') or {}
    custom[RUN_KEY] = json.dumps(meta)
    custom[COUNTERS_KEY] = json.dumps(counters)
    info['custom_data'] = custom
    tmp = md_path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump(md, sort_keys=False))
    tmp.replace(md_path)
    return dest


def effective_dither(run: RunResult, meta: dict) -> RunResult:
    """Apply the rule every engine uses: without adaptation, A = 0, e_t = 0 and A_eff is
    the constant amplitude (the graph's adaptive node publishes its law regardless)."""
    if meta.get('controller', 'adaptive') == 'adaptive':
        return run
    n = len(run.t)
    run.a = np.zeros((n, 2))
    run.e_t = np.zeros((n, 2))
    run.a_eff = np.full((n, 2), float(meta.get('dither_amplitude_m', 0.0)))
    return run


def align_periods(path, series: list[dict], period: float | None = None):
    """The command periods present on every topic of ``series`` (read_joint_states-like
    dicts, the first being ``state``): returns (Ts, periods k, pick) where
    ``pick(i, field)`` gives that field of ``series[i]`` at those periods (the first message of
    a period wins). Ts is ``period``, else the median interval of the first series' stamps."""
    if len(series[0]['stamp']) < 2:
        raise BagError(f'bag {path}: topic {tp.STATE.name} has fewer than two samples')
    ts = period or float(np.median(np.diff(series[0]['stamp'])))
    keys = [np.round(s['stamp'] / ts).astype(np.int64) for s in series]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    if common.size == 0:
        raise BagError(f'bag {path}: no command period is present on every topic')

    def pick(i, field):
        _, first = np.unique(keys[i], return_index=True)
        lookup = dict(zip(keys[i][first], first))
        return series[i][field][[lookup[c] for c in common]]
    return ts, common, pick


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
    series = [state, ref, cmd] + ([dith] if dith is not None else [])
    ts, common, pick = align_periods(path, series, meta.get('command_period_s'))
    n = common.size
    nan = np.full((n, 2), np.nan)
    zero = np.zeros((n, 2))
    run = RunResult(
        t=common * ts, r=pick(1, 'positions'), rd=pick(1, 'velocities'),
        y=pick(0, 'position'), x=nan, v=pick(0, 'velocity'),
        f_h=pick(0, 'effort'), u=pick(2, 'effort'),
        a=pick(3, 'effort') if dith is not None else zero,
        a_eff=pick(3, 'position') if dith is not None else zero,
        e_t=pick(3, 'velocity') if dith is not None else zero,
        counters=counters)
    effective_dither(run, meta)
    meta = dict(meta)
    meta['truncated'] = bool(state['truncated'] or ref['truncated'] or cmd['truncated'])
    meta['periods'] = int(n)
    meta['bag'] = str(path)
    return run, meta
