"""What the fault kinds measure and judge: the applied voltages, the nodes' refusal counters,
tracebacks in the logs, memory, resumed tracking, the data flow."""
from __future__ import annotations

import math
from pathlib import Path
import time

import numpy as np

from piezo_controllers.nodes import NODES
from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.safety import hardware_limits

from .context import FaultContext
from .injector import Injector

TRAVEL_M = 150e-6
"""The stage's travel per axis [m]: a state beyond it fails ``applied_ok``."""

RESTART_TOPICS = {'dahl_plant': '/state', 'trajectory_generator': '/reference',
                  'adaptive_dither_pid': '/dither_amplitude',
                  'inverse_dahl_feedforward': '/command'}
"""What each restarted node publishes, where the recorder must mark the restart."""

DIAG_AFTER_RESTART = ('periods', 'deadline_misses', 'watchdog_active', 'stale_commands',
                      'expired_inputs', 'matched_publishers.command',
                      'matched_publishers.reference_publishers', 'input_misses',
                      'late_periods', 'realtime_factor', 'refused_inputs',
                      'last_refused_input', 'late_inputs', 'last_period', 'period_index')


def new_tracebacks(procs, sizes: dict[str, int]) -> list[str]:
    """Names of the processes whose log gained a 'Traceback' after offset ``sizes[name]``."""
    found = []
    for p in procs:
        with open(p.log, 'rb') as fh:
            fh.seek(sizes[p.name])
            if b'Traceback' in fh.read():
                found.append(p.name)
    return found


def drops_by_topic(bag: Path) -> dict[str, int]:
    """``bag_reader.dropped_by_topic``, empty if the bag is unreadable (the count itself is
    reported from the bag's total)."""
    try:
        from piezo_msgs_py.bag_reader import dropped_by_topic
        return dropped_by_topic(bag)
    except Exception:  # noqa: BLE001 - a breakdown, not the count itself
        return {}


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` [MB] (nan if it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def refused(inj: Injector, node: str, topic: str) -> int:
    """Messages on ``topic`` that ``node`` counted as refused (the plant's stale commands
    too: late, or for periods it stepped already, dropped unparsed as ``stale.command``)."""
    n = int(inj.value(node, f'refused.{topic}'))
    if node == 'dahl_plant' and topic == 'command':
        n += int(inj.value(node, 'stale_commands') + inj.value(node, 'stale.command'))
    return n


def applied_ok(ctx: FaultContext, since: float) -> tuple[bool, str]:
    """Every applied voltage since ``since`` inside the hardware limits of the lab stage
    (``safety.hardware_limits``) and its slew, every state within the travel."""
    hw = hardware_limits(stage_profile('lab'))
    g_lo, g_hi, slew = hw.u_min, hw.u_max, hw.max_slew
    with ctx.inj.lock:
        seq = [(k, u) for k, t, u in ctx.inj.applied if t >= since]
    if not seq:
        return False, 'no applied_command received'
    us = np.array([u for _, u in seq])
    if not np.all(np.isfinite(us)) or us.min() < g_lo or us.max() > g_hi:
        return False, f'applied voltage out of range: [{us.min():g}, {us.max():g}] V'
    ks = np.array([k for k, _ in seq])
    consecutive = np.diff(ks) == 1
    du = np.abs(np.diff(us, axis=0))[consecutive]
    if du.size and du.max() > slew / ctx.cfg.rate_hz * (1 + 1e-9):
        return False, f'slew {du.max() * ctx.cfg.rate_hz:g} V/s above {slew:g}'
    with ctx.inj.lock:
        ys = [y for y, t in ctx.inj.state.values() if t >= since]
    if ys and np.max(np.abs(ys)) > TRAVEL_M + 1e-12:
        return False, 'position beyond the travel'
    return True, f'{len(seq)} applied commands in range'


def subscribers_of(ctx: FaultContext, topic: str) -> tuple[str, ...]:
    """The graph's nodes subscribed to ``topic`` now (not this process, not the
    recorder): the data flow may change, the checks follow it."""
    infos = ctx.inj.node.get_subscriptions_info_by_topic('/' + topic)
    # a polled input lives on the node's hidden reader node, _<node>_reader
    names = {i.node_name.removeprefix('_').removesuffix('_reader') for i in infos}
    return tuple(sorted(names & set(NODES)))


def plant_misses(ctx: FaultContext, seconds: float) -> tuple[float, float]:
    """The plant's deadline misses and periods over the next ``seconds``."""
    inj = ctx.inj
    inj.fresh_diag(['dahl_plant'])
    m0, p0 = inj.value('dahl_plant', 'deadline_misses'), inj.value('dahl_plant', 'periods')
    time.sleep(seconds)
    inj.fresh_diag(['dahl_plant'])
    return (inj.value('dahl_plant', 'deadline_misses') - m0,
            max(1.0, inj.value('dahl_plant', 'periods') - p0))


def resume_periods(ctx: FaultContext, k_ready: int) -> int | None:
    """Periods from ``k_ready`` until tracking resumed: the end of the first run of 10
    consecutive periods within ``track_limit_m``, looked for in the 1.5 s of stage time
    after ``k_ready`` (counted in the stage's own periods, so this process's lag in
    taking the messages does not enter); None if it did not resume."""
    ts = ctx.inj.periods.period
    horizon = k_ready + int(round(1.5 / ts))
    deadline = time.monotonic() + 10.0
    while ctx.inj.k_now() < horizon and time.monotonic() < deadline:
        time.sleep(0.05)
    run, prev = 0, None
    for k, e in ctx.inj.tracking_error_periods(k_ready):
        if k > horizon:
            break
        run = run + 1 if e < ctx.cfg.track_limit_m and (prev is None or k == prev + 1) \
            else int(e < ctx.cfg.track_limit_m)
        prev = k
        if run >= 10:
            return k - k_ready
    return None


def restart_after(ctx: FaultContext) -> float:
    """Wall time between a SIGKILL and the restart [s] (``FaultConfig.restart_after_s``)."""
    from piezo_msgs_py.ros_util import restart_delay
    return restart_delay() if ctx.cfg.restart_after_s is None else ctx.cfg.restart_after_s
