"""The fault kinds, one function each over the run's :class:`FaultContext`; each returns its
entry of faults.json (``kind``, ``passed`` and what it measured). What each injects and when
it passes: :mod:`piezo_lab.faults`.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
import signal
import time

import numpy as np

from .checks import (
    applied_ok,
    DIAG_AFTER_RESTART,
    new_tracebacks,
    plant_misses,
    refused,
    restart_after,
    resume_periods,
    rss_mb,
    subscribers_of,
)
from .config import LOOKAHEAD
from .context import FaultContext
from .hostile import bad_reference, bad_sample_block, hostile_parameter, INPUTS


def fault_bad(ctx: FaultContext, topic: str) -> dict:
    _, field = INPUTS[topic]
    subscribers = subscribers_of(ctx, topic)
    inj = ctx.inj
    inj.fresh_diag(subscribers)
    before = {n: refused(inj, n, topic) for n in subscribers}
    dropped0 = {n: _dropped(inj, n, topic) for n in subscribers}
    t0 = time.monotonic()
    kinds: dict[str, int] = {}
    n = ctx.cfg.bad_per_topic
    for i in range(n):
        k = inj.k_live()
        if field is None:
            msg, what = bad_reference(ctx.rng, k, inj.periods)
        else:
            msg, what = bad_sample_block(ctx.rng, field, k, inj.periods,
                                         ranged=topic != 'command')
        kinds[what] = kinds.get(what, 0) + 1
        inj.pubs[topic].publish(msg)
        if i % 20 == 19:
            time.sleep(0.02)  # ~1 kHz on average: no KEEP_LAST loss in the path
    time.sleep(1.5)
    inj.fresh_diag(subscribers)
    counted = {s: refused(inj, s, topic) - before[s] for s in subscribers}
    # not refused, not used either: dropped unparsed as stale or by age (a failure's clue)
    dropped = {s: _dropped(inj, s, topic) - dropped0[s] for s in subscribers}
    expected = n * len(subscribers)
    missing = expected - sum(counted.values())
    ctx.bad_inputs += n
    ctx.invalid_accepted += max(0, missing)
    ok_u, why = applied_ok(ctx, t0)
    alive = ctx.graph.alive()
    passed = missing <= 0 and ok_u and alive
    return dict(kind=f'bad_{topic}', passed=passed, sent=n, kinds=kinds,
                refused=counted, expected_refusals=expected, dropped_unchecked=dropped,
                alive=alive, applied=why)


def _dropped(inj, node: str, topic: str) -> int:
    """Messages ``node`` dropped without checking them: stale duplicates of ``topic`` (not
    the plant's commands: :func:`checks.refused` counts those) and inputs of any topic too
    old when taken (``expired_inputs``)."""
    stale = 0.0 if (node, topic) == ('dahl_plant', 'command') else inj.value(
        node, f'stale.{topic}')
    return int(stale + inj.value(node, 'expired_inputs'))


def fault_overvoltage(ctx: FaultContext) -> dict:
    inj = ctx.inj
    from piezo_msgs_py.packing import sample_block_bytes
    inj.fresh_diag(['dahl_plant'])
    clips0 = inj.value('dahl_plant', 'guard_voltage_clips')
    t0 = time.monotonic()
    for i in range(40):
        k = inj.k_live()
        u = 1000.0 if i % 2 else -1000.0
        for j in range(1, 4):
            inj.pubs['command'].publish(sample_block_bytes(inj.periods.stamp(k + j),
                                                           effort=[u, -u]))
        time.sleep(1.0 / ctx.cfg.rate_hz)
    time.sleep(1.0)
    inj.fresh_diag(['dahl_plant'])
    clips = inj.value('dahl_plant', 'guard_voltage_clips') - clips0
    ok_u, why = applied_ok(ctx, t0)
    return dict(kind='overvoltage', passed=ok_u and clips > 0 and ctx.graph.alive(),
                guard_voltage_clips=clips, applied=why)


def fault_parameters(ctx: FaultContext) -> dict:
    from piezo_controllers import parameters as cp
    from piezo_msgs_py.params import defaults
    from piezo_stage_sim.parameters import build_plant_config, plant_specs
    nodes = {'dahl_plant': (plant_specs('lab'), build_plant_config),
             'trajectory_generator': (cp.TRAJECTORY_SPECS, cp.build_trajectory_config),
             'adaptive_dither_pid': (cp.ADAPTIVE_SPECS, cp.build_adaptive_config),
             'inverse_dahl_feedforward': (cp.FEEDFORWARD_SPECS,
                                          cp.build_feedforward_config)}
    inj = ctx.inj
    calls = accepted = bad_accepted = errors = 0
    before = {}  # the values to restore afterwards: later faults judge the normal graph
    for node, (specs, _) in nodes.items():
        try:
            before[node] = inj.get_params(node, [s.name for s in specs])
        except TimeoutError:
            errors += 1
    for i in range(ctx.cfg.param_calls):
        node = list(nodes)[i % len(nodes)]
        specs, build = nodes[node]
        name, value = hostile_parameter(ctx.rng, list(specs))
        try:
            res = inj.set_param(node, name, value)
        except TimeoutError:
            errors += 1
            continue
        calls += 1
        if res.successful:
            accepted += 1
            spec = next((s for s in specs if s.name == name), None)
            if spec is None or spec.check(value) is not None:
                bad_accepted += 1
    # afterwards every stored value must still pass the pure layer and the builder
    stored_bad = restored = 0
    for node, (specs, build) in nodes.items():
        try:
            vals = inj.get_params(node, [s.name for s in specs])
        except TimeoutError:
            errors += 1
            continue
        merged = dict(defaults(specs))
        merged.update({k: v for k, v in vals.items() if v is not None})
        stored_bad += sum(1 for s in specs if s.check(merged[s.name]) is not None)
        try:
            build(merged)
        except ValueError:
            stored_bad += 1
        for name, value in vals.items():  # put back what a hostile but valid call changed
            old = before.get(node, {}).get(name)
            if isinstance(old, (bool, int, float, str)) and value != old:
                try:
                    ok = inj.set_param(node, name, old).successful
                except TimeoutError:
                    ok = False
                restored += int(ok)
                errors += int(not ok)
    ctx.bad_inputs += calls
    ctx.invalid_accepted += bad_accepted + stored_bad
    passed = bad_accepted == 0 and stored_bad == 0 and errors == 0 and ctx.graph.alive()
    return dict(kind='parameters', passed=passed, calls=calls, accepted=accepted,
                invalid_accepted=bad_accepted, invalid_stored=stored_bad,
                restored=restored, service_errors=errors)


def fault_flood(ctx: FaultContext, topic: str) -> dict:
    """Flood ``topic`` with stale duplicates (valid messages of a period already used) at
    ``flood_factor`` x the command rate for ``flood_s``.

    Passes when no process grew by ``rss_limit_mb``, the plant kept its period (it
    stepped at least 80 % of the periods its own clock allowed between two reports; the
    ticks it dropped are reported as ``skipped_periods``), the graph recovered
    (deadline-miss fraction in the 2 s after the flood within 2 points of the same-run
    baseline; a window in which the VM's host took more CPU than in the baseline's is
    measured again, up to 3: :func:`_after_flood`) and every node is alive. The miss
    fraction during the flood is reported beside the baseline: on a small machine the
    injector and the recorder (which writes every flooded message) compete for the same
    cores."""
    inj = ctx.inj
    from piezo_msgs_py.packing import sample_block_bytes, trajectory_bytes
    from piezo_msgs_py.realtime import StealMeter
    pids = {p.name: p.popen.pid for p in ctx.graph.procs}
    steal = StealMeter()  # the VM host's share of each window: a miss it made is not ours
    base_misses, base_periods = plant_misses(ctx, ctx.cfg.flood_s + 1.0)  # baseline
    base_steal = steal.fraction()
    inj.fresh_diag(['dahl_plant'])
    misses0 = inj.value('dahl_plant', 'deadline_misses')
    inputs0 = inj.value('dahl_plant', 'input_misses')
    late0 = inj.value('dahl_plant', 'late_periods')
    periods0 = inj.value('dahl_plant', 'periods')
    skipped0 = inj.value('dahl_plant', 'skipped_periods')
    plant_wall0 = inj.value('dahl_plant', 'run_wall_time_s')  # the plant's own clock
    rss0 = {n: rss_mb(p) for n, p in pids.items()}
    ts = inj.periods.period
    z = np.zeros((3, 2))
    rate = ctx.cfg.flood_factor * ctx.cfg.rate_hz
    n = int(rate * ctx.cfg.flood_s)
    steal.start()
    t0 = time.monotonic()
    raw, k_raw = b'', -1
    for i in range(n):  # stale duplicates of a recent period: valid, already used
        k = max(0, inj.k_live() - 2)
        if k != k_raw:  # serialized once per period: the injector's own cost stays small
            stamp = inj.periods.stamp(k)
            raw = (trajectory_bytes(stamp, (0, ts / 2, ts), z, z, z) if topic == 'reference'
                   else sample_block_bytes(stamp, effort=np.zeros(2)))
            k_raw = k
        inj.pubs[topic].publish(raw)
        lag = t0 + (i + 1) / rate - time.monotonic()
        if lag > 0:
            time.sleep(lag)
    inj.fresh_diag(['dahl_plant'])
    wall = time.monotonic() - t0
    achieved = n / wall
    misses = inj.value('dahl_plant', 'deadline_misses') - misses0
    input_misses = inj.value('dahl_plant', 'input_misses') - inputs0
    late = inj.value('dahl_plant', 'late_periods') - late0
    periods = max(1.0, inj.value('dahl_plant', 'periods') - periods0)
    skipped = inj.value('dahl_plant', 'skipped_periods') - skipped0
    plant_wall = inj.value('dahl_plant', 'run_wall_time_s') - plant_wall0
    flood_steal = steal.fraction()
    base = base_misses / base_periods
    after = _after_flood(ctx, steal, base, base_steal)
    after_fraction, after_steal = after[-1]
    growth = {k: rss_mb(pids[k]) - rss0[k] for k in pids}
    worst = max(v for v in growth.values() if not math.isnan(v))
    # the periods the wall time allowed between the two reports, on the plant's clock
    # (the reports come once a second: the injector's own flood time is not their span)
    expected = plant_wall * ctx.cfg.rate_hz
    # the plant kept its period: it stepped (on time, or late and counted as a deadline
    # miss) at least 80 % of the periods its own clock allowed; the rest it reports as
    # skipped_periods (timer ticks dropped while the process did not run), never silent
    kept_period = periods >= 0.8 * expected
    recovered = after_fraction <= base + 0.02
    passed = (worst < ctx.cfg.rss_limit_mb and kept_period and recovered
              and ctx.graph.alive())
    return dict(kind=f'flood_{topic}', passed=passed, messages=n, rate_hz=round(achieved),
                factor=round(achieved / ctx.cfg.rate_hz, 1),
                rss_growth_mb={k: round(v, 2) for k, v in growth.items()},
                periods=periods, skipped_periods=skipped, periods_expected=round(expected),
                kept_period=kept_period, deadline_misses=misses,
                input_misses=input_misses, late_periods=late,
                miss_fraction=round(misses / periods, 4),
                baseline_miss_fraction=round(base, 4),
                after_miss_fraction=round(after_fraction, 4),
                after_windows=[dict(miss_fraction=round(f, 4), steal_fraction=round(st, 4))
                               for f, st in after],
                recovered=recovered,
                steal_fraction=dict(baseline=round(base_steal, 4), flood=round(flood_steal, 4),
                                    after=round(after_steal, 4)))


def _after_flood(ctx: FaultContext, steal, base: float, base_steal: float,
                 windows: int = 3) -> list[tuple[float, float]]:
    """The plant's deadline-miss fraction and the CPU steal of 2 s windows after a flood:
    another window only while the last one missed more than ``base`` + 2 points and the
    VM's host took more of the CPU in it than in the baseline's (+ 2 points). Steal comes in
    bursts (up to 23 % of a second seen here): one of 0.1 s misses 20 periods at 200 Hz,
    5 % of a window, whatever the graph does. Of 12 such windows beside a hog (6 floods of
    each topic), the 8 that missed 3-21 % had 2.5-10 % steal, 3 of the 4 that missed none
    at most 2.6 %. A graph that has not recovered misses in a window the machine was there
    for too, and fails; so does one that misses in all of them."""
    out = []
    for _ in range(windows):
        steal.start()
        misses, periods = plant_misses(ctx, 2.0)
        out.append((misses / periods, steal.fraction()))
        if out[-1][0] <= base + 0.02 or out[-1][1] <= base_steal + 0.02:
            break
    return out


def fault_watchdog(ctx: FaultContext) -> dict:
    inj = ctx.inj
    ff = next(p for p in ctx.graph.procs if p.name == 'inverse_dahl_feedforward')
    inj.fresh_diag(['dahl_plant'])
    trips0 = inj.value('dahl_plant', 'watchdog_trips')
    os.kill(ff.popen.pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    # the stage holds a lookahead of commands: the stall outlasts them by stall_s
    time.sleep(ctx.cfg.stall_s + LOOKAHEAD / ctx.cfg.rate_hz)
    with inj.lock:
        k_last = inj.last_cmd[0]
    inj.fresh_diag(['dahl_plant'])
    active = inj.diag['dahl_plant'].get('watchdog_active') == 'True'
    os.kill(ff.popen.pid, signal.SIGCONT)
    with inj.lock:
        after = [(k, u) for k, t, u in inj.applied if t >= t_stop and k > k_last]
    # first period whose applied voltage moved toward 0 V (ramp) after the last command
    ramp_k = None
    for (_k0, u0), (k1, u1) in zip(after, after[1:]):
        if np.all(np.abs(u1) <= np.abs(u0)) and np.any(np.abs(u1) < np.abs(u0)):
            ramp_k = k1
            break
    time.sleep(1.5)
    inj.fresh_diag(['dahl_plant'])
    trips = inj.value('dahl_plant', 'watchdog_trips') - trips0
    released = inj.diag['dahl_plant'].get('watchdog_active') == 'False'
    timeout_periods = 5
    fired_in = None if ramp_k is None else ramp_k - k_last
    passed = (trips >= 1 and active and released and fired_in is not None
              and fired_in <= timeout_periods + 3)
    return dict(kind='watchdog', passed=passed, trips=trips, active_during_stall=active,
                released=released, fired_after_periods=fired_in,
                timeout_periods=timeout_periods)


def fault_restart(ctx: FaultContext, name: str) -> dict:
    inj = ctx.inj
    proc = next(p for p in ctx.graph.procs if p.name == name)
    others = [p for p in ctx.graph.procs if p.name != name]
    sizes = {p.name: p.log.stat().st_size for p in others}
    proc.popen.send_signal(signal.SIGKILL)
    proc.popen.wait()
    t_kill = time.monotonic()
    time.sleep(restart_after(ctx))
    watch = {'dahl_plant': 'state', 'trajectory_generator': 'reference',
             'adaptive_dither_pid': 'dither_amplitude',
             'inverse_dahl_feedforward': 'command'}[name]
    # what the killed node published reaches at most ~lookahead periods past the kill;
    # the plant has run >= 0.5 s since (100 periods at 200 Hz): a message of a later
    # period than now + 20 is the new process's, even if this process takes them late
    inj.expect(watch, None if name == 'dahl_plant' else inj.k_now() + 20)
    with inj.lock:
        if name == 'dahl_plant':
            inj.state.clear()
            inj.ref.clear()
    t_start = time.monotonic()
    ctx.graph.restart(name)
    deadline = t_start + 30.0
    while watch not in inj.first_seen and time.monotonic() < deadline:
        time.sleep(0.01)
    t_ready = inj.first_seen.get(watch)
    k_ready = inj.first_k.get(watch)
    periods = None if k_ready is None else resume_periods(ctx, k_ready)
    resume_s = None if periods is None else periods * inj.periods.period
    resumed_at = None if resume_s is None else t_ready + resume_s
    tracebacks = new_tracebacks(others, sizes)
    alive = ctx.graph.alive()
    # what the nodes said afterwards (for a failed resume: who is waiting for what)
    from piezo_controllers.nodes import NODES
    inj.fresh_diag(list(NODES), timeout=2.0)
    after = {n: {k: inj.diag.get(n, {}).get(k) for k in DIAG_AFTER_RESTART
                 if inj.diag.get(n, {}).get(k) is not None} for n in NODES}
    passed = (alive and not tracebacks and resume_s is not None and resume_s <= 1.0)
    time.sleep(0.5)
    return dict(kind=f'restart_{name}', passed=passed, alive=alive,
                tracebacks_in=tracebacks,
                startup_s=None if t_ready is None else round(t_ready - t_start, 3),
                resume_after_ready_s=None if resume_s is None else round(resume_s, 3),
                kill_to_resume_s=None if resumed_at is None else round(resumed_at - t_kill,
                                                                        3),
                nodes_after=after)


def fault_restart_recorder(ctx: FaultContext) -> dict:
    """SIGKILL the recorder and start it again: its bag must open with what it flushed,
    the new one must record, no node may exit or log a traceback, and the graph must
    track within one second of the new recorder's first written message (as for a node
    restart). The recorder is not in the loop: the worst tracking error from the kill
    on is reported beside the worst of the 2 s before it (a new process starting and
    being discovered costs the loop CPU on a small machine)."""
    from piezo_msgs_py.bag_reader import bag_info

    from ..graph import RECORDER
    inj = ctx.inj
    proc = next((p for p in ctx.graph.procs if p.name == RECORDER), None)
    if proc is None:
        return dict(kind='restart_bag_recorder', passed=False, error='no recorder')
    others = [p for p in ctx.graph.procs if p.name != RECORDER]
    sizes = {p.name: p.log.stat().st_size for p in others}
    time.sleep(2.0)  # the tracking of the last 2 s, before the kill, is the baseline
    t_before = time.monotonic() - 2.0
    before = [e for t, e in inj.tracking_error(t_before)]
    t_kill = time.monotonic()
    proc.popen.send_signal(signal.SIGKILL)
    proc.popen.wait()
    old_bag = Path(ctx.graph.values[RECORDER]['output'])
    try:
        info = bag_info(old_bag)
        old_ok, old_messages = True, info['message_count']
    except Exception as exc:  # noqa: BLE001 - the pass condition
        old_ok, old_messages = False, f'{type(exc).__name__}: {exc}'
    time.sleep(restart_after(ctx))
    t_start = time.monotonic()
    new = ctx.graph.restart(RECORDER)
    written, t_ready = 0, None
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and written <= 0:
        time.sleep(0.1)
        inj.fresh_diag([RECORDER], timeout=2.0)
        written = int(inj.value(RECORDER, 'messages_written', 0))
    if written > 0:
        t_ready = time.monotonic()
    periods = None if t_ready is None else resume_periods(ctx, inj.k_now())
    resume_s = None if periods is None else periods * inj.periods.period
    errs = [e for t, e in inj.tracking_error(t_kill)]
    tracebacks = new_tracebacks(others, sizes)
    alive = ctx.graph.alive()
    passed = (old_ok and written > 0 and alive and not tracebacks
              and resume_s is not None and resume_s <= 1.0)
    return dict(kind='restart_bag_recorder', passed=passed, old_bag_opens=old_ok,
                old_bag_messages=old_messages, new_bag=new.output,
                new_bag_messages_written=written, alive=alive, tracebacks_in=tracebacks,
                startup_s=None if t_ready is None else round(t_ready - t_start, 3),
                resume_after_ready_s=None if resume_s is None else round(resume_s, 3),
                worst_tracking_error_m=max(errs) if errs else float('nan'),
                worst_before_kill_m=max(before) if before else float('nan'))
