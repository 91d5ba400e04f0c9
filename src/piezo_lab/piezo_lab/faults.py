"""``piezo-lab faults``: inject every fault into the real node graph and judge each one.

One realtime graph (profile ``lab``: feedforward + position PID, the four nodes and
``bag_recorder`` as separate processes) runs at ``rate_hz`` (200 Hz by default: what this
machine sustains). An injector node in this process publishes hostile messages on every input
topic, calls SetParameters with hostile values, floods a topic, stops and kills processes.
Each fault has a pass condition that can fail:

- ``bad_<topic>``: N malformed messages (NaN, inf, wrong length, unknown/missing/reordered
  names, negative stamps, stamps far in the past/future, references beyond the travel,
  voltages/amplitudes out of range) on each input topic; every subscriber must count each one
  as refused (``refused.<topic>`` in /diagnostics; the plant also counts far-past commands as
  ``stale_commands``), the nodes keep running, and every applied voltage stays inside the
  guard's limits. ``invalid_accepted`` = refusals expected - refusals counted.
- ``overvoltage``: valid-looking commands of +-1000 V: the applied voltage stays in
  [u_min, u_max] with slew <= max_slew, and the guard counts the clips.
- ``parameters``: hostile SetParameters calls (wrong types, NaN, inf, huge, contradictory
  pairs, unknown names, read-only) on every node; any accepted call must be valid by the pure
  layer (``ParamSpec.check`` + the node's builder) and the stored values afterwards too; then
  every value a hostile but valid call changed is set back (``restored``), so the faults after
  it are judged on the normal graph.
- ``flood_<topic>``: ``flood_factor`` times the command rate on ``reference`` and on
  ``command`` (stale duplicates of a period already used): the nodes' RSS grows by less than
  ``rss_limit_mb``, the plant steps >= 80 % of its periods (the dropped ticks reported as
  skipped periods) and the deadline-miss fraction after the flood is back within 2 points of the
  baseline measured just before it (see ``fault_flood``).
- ``watchdog``: the feedforward is stopped (SIGSTOP) for ``stall_s``: the plant's watchdog
  must fire within timeout_periods + 3 periods of the last command (the applied voltage starts
  ramping toward 0 V), then release by itself when the feedforward continues (SIGCONT).
- ``restart_<node>``: each node is killed with SIGKILL and started again (after
  ``restart_after_s``, by default the dead participant's lease + 0.5 s): the other processes
  keep running with no traceback in their logs, and the tracking error (reference vs state,
  by stamp) is back under ``track_limit_m`` within 1 s of the restarted node's first message.
- ``restart_bag_recorder`` (last): the recorder is killed with SIGKILL and started again: its
  bag opens with what it had flushed, the new recorder (``<output>_restart1``) writes, and the
  control nodes do not notice (no exit, no traceback; the worst tracking error until the new
  recorder writes stays within ``track_limit_m`` or twice the worst of the 2 s before).

Gaps: the recorder writes every topic and marks each gap itself (``/bag_recorder/gaps``:
'publisher restarted' when a topic's sequence numbers start again, 'gap' after a long
silence); faults.json lists those markers (``recorder_markers``) and, per restarted node,
whether its output topic was marked (``recorder_marked_restarts``). The runner also finds the
stamp gaps of ``state`` and ``command`` in the bag (``gaps``).
``messages_lost`` is the recorder's ``piezo.dropped_messages`` (bag custom_data; its
/diagnostics ``messages_dropped`` if the bag cannot be read), summed over the bags; stricter
than "received but not written": it also counts what the middleware never delivered
(publisher sequence gaps, lost-sample events). ``teardown_hangs``: processes that exited
non-zero at the final stop only because their middleware teardown hung after their work was
done (``Graph.teardown_hangs``; reported, as the ros engine does). ``shm_cleaned``: the Fast
DDS shared-memory files left behind (by the killed processes, or anyone's) that the run
removed at its end (``piezo_msgs_py.shm``). ``messages_lost_by_topic`` sums the bags'
``piezo.dropped_by_topic``; ``messages_lost_causes_last_recorder`` splits the last
recorder's count (its /diagnostics) into writer-queue overflow and middleware loss.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
import json
import math
import os
from pathlib import Path
import random
import signal
import sys
import time

import numpy as np

from piezo_msgs_py import topics as tp
from piezo_msgs_py.ros_util import BackgroundNode
from piezo_msgs_py.validation import (check_command, check_reference, check_state,
                                      reference_rows)

FAULT_DOMAIN = 151
def _lookahead() -> int:
    from piezo_controllers.parameters import TRAJECTORY_SPECS
    return next(s.default for s in TRAJECTORY_SPECS if s.name == 'lookahead')


LOOKAHEAD = _lookahead()
"""Periods the graph's inputs run ahead of the stage (the trajectory's ``lookahead``)."""
BAD_AHEAD = LOOKAHEAD + 30
"""Bad references are stamped this many periods after the plant's current one: later than any
period a consumer has computed (the reference is published ``lookahead`` periods ahead), so
they are validated and refused, not dropped unparsed as already used (and inside every
node's stamp window)."""


@dataclass
class FaultConfig:
    """How hard to push. The test uses fewer messages and a shorter settle."""

    rate_hz: float = 200.0
    bad_per_topic: int = 220
    param_calls: int = 60
    flood_factor: int = 20
    flood_s: float = 2.0
    stall_s: float = 0.5
    """How long the feedforward is stopped beyond the lookahead of commands the stage holds
    [s]."""
    settle_s: float = 3.0
    track_limit_m: float = 10e-6
    rss_limit_mb: float = 30.0
    restarts: tuple[str, ...] = ('trajectory_generator', 'adaptive_dither_pid',
                                 'inverse_dahl_feedforward', 'dahl_plant')
    domain_id: int = FAULT_DOMAIN
    seed: int = 5
    restart_after_s: float | None = None
    """Wall time between a SIGKILL and starting the process again [s]; None:
    ``ros_util.restart_delay()`` (the dead participant's lease + 0.5 s, as ``piezo-lab up
    --restart`` waits)."""


# hostile messages -------------------------------------------------------------------------

def _bad_arrays(rng: random.Random) -> tuple[list, str]:
    kind = rng.choice(['nan', 'inf', 'short', 'long', 'empty', '-inf'])
    good = [rng.uniform(-1, 1) * 1e-6, rng.uniform(-1, 1) * 1e-6]
    if kind == 'nan':
        good[rng.randrange(2)] = math.nan
    elif kind in ('inf', '-inf'):
        good[rng.randrange(2)] = math.inf if kind == 'inf' else -math.inf
    elif kind == 'short':
        good = good[:1]
    elif kind == 'long':
        good = good + [0.0]
    else:
        good = []
    return good, kind


def bad_joint_state(rng: random.Random, field: str, k_now: int, periods,
                    ranged: bool = True) -> tuple[object, str]:
    """A JointState that every consumer must refuse, and what is wrong with it (``ranged``:
    the field has a range to violate; a command's voltage has none: the guard clips it)."""
    from builtin_interfaces.msg import Time
    from piezo_msgs_py.packing import joint_state
    msg = joint_state(periods.stamp(k_now + 1), **{field: [1e-7, 1e-7]})
    what = rng.choice(['values', 'names', 'future', 'past', 'other_field']
                      + (['range'] if ranged else []))
    if what == 'values':
        values, kind = _bad_arrays(rng)
        setattr(msg, field, values)
        what = f'values:{kind}'
    elif what == 'names':
        msg.name = rng.choice([['x'], ['y', 'x'], ['x', 'z'], [], ['x', 'y', 'z'], ['a', 'b']])
    elif what == 'future':
        msg.header.stamp = periods.stamp(k_now + rng.randint(10**5, 10**9))
    elif what == 'past':
        msg.header.stamp = (periods.stamp(max(0, k_now - rng.randint(10**5, 10**7)))
                            if k_now > 10**5 else Time(sec=0, nanosec=2 * 10**9))  # invalid
    elif what == 'other_field':
        other = 'velocity' if field != 'velocity' else 'effort'
        setattr(msg, other, [math.nan, 0.0])
    else:  # out of range: feedback voltage, dither amplitude, measured position
        setattr(msg, field, [1e6, -1e6] if field == 'effort' else [-1.0, 5.0])
    return msg, what


def bad_reference(rng: random.Random, k_now: int, periods) -> tuple[object, str]:
    """A reference every consumer must refuse."""
    from piezo_msgs_py.packing import trajectory_msg
    ts = periods.period
    r = np.full((3, 2), 1e-6)
    z = np.zeros((3, 2))
    what = rng.choice(['travel', 'nan', 'names', 'points', 'future', 'times'])
    if what == 'travel':
        r[rng.randrange(3), rng.randrange(2)] = rng.choice([1, -1]) * rng.uniform(151e-6, 1.0)
    msg = trajectory_msg(periods.stamp(k_now + BAD_AHEAD), (0.0, ts / 2, ts), r, z, z)
    if what == 'nan':
        msg.points[rng.randrange(3)].velocities = [math.nan, 0.0]
    elif what == 'names':
        msg.joint_names = rng.choice([['x'], ['y', 'x'], ['q', 'y']])
    elif what == 'points':
        msg.points = msg.points[:rng.randrange(3)]
    elif what == 'future':
        msg.header.stamp = periods.stamp(k_now + rng.randint(10**5, 10**9))
    elif what == 'times':
        msg.points[2].time_from_start = msg.points[0].time_from_start
    return msg, what


RESTART_TOPICS = {'dahl_plant': '/state', 'trajectory_generator': '/reference',
                  'adaptive_dither_pid': '/dither_amplitude',
                  'inverse_dahl_feedforward': '/command'}
"""What each restarted node publishes, where the recorder must mark the restart."""

DIAG_AFTER_RESTART = ('periods', 'deadline_misses', 'watchdog_active', 'stale_commands',
                      'expired_inputs', 'matched_publishers.command',
                      'matched_publishers.reference_publishers', 'input_misses',
                      'late_periods', 'realtime_factor', 'refused_inputs',
                      'last_refused_input', 'late_inputs', 'last_period', 'period_index')

INPUTS = {  # topic -> (subscribers, how to build a bad message)
    'command': (('dahl_plant',), 'effort'),
    'state': (('trajectory_generator', 'adaptive_dither_pid'), 'position'),
    'reference': (('dahl_plant', 'adaptive_dither_pid', 'inverse_dahl_feedforward'), None),
    'dither_amplitude': (('inverse_dahl_feedforward',), 'position'),
}


def hostile_parameter(rng: random.Random, specs) -> tuple[str, object]:
    """A (name, value) that is probably invalid: wrong type, NaN, inf, huge, unknown name,
    read-only, out of range, contradictory."""
    spec = rng.choice(specs)
    kind = rng.choice(['nan', 'inf', 'huge', 'type', 'unknown', 'range', 'string', 'edge'])
    if kind == 'unknown':
        return rng.choice(['no_such', 'safety.u_mx', 'k_pp', 'x.Q']), 1.0
    if kind == 'nan':
        return spec.name, math.nan
    if kind == 'inf':
        return spec.name, rng.choice([math.inf, -math.inf])
    if kind == 'huge':
        return spec.name, rng.choice([1e300, -1e300, 2**62, -2**62])
    if kind == 'type':
        return spec.name, rng.choice([True, 'fast', 3, 2.5])
    if kind == 'string':
        return spec.name, rng.choice(['', 'sawtooth', 'ramp', 'hold', 'zigzag', 'lab'])
    if kind == 'range' and spec.high is not None:
        return spec.name, float(spec.high) * 2 + 1
    if spec.low is not None:
        return spec.name, float(spec.low) - 1.0
    return spec.name, -1.0


# the runner -------------------------------------------------------------------------------

class _PeriodStore(dict):
    """period k -> value, keeping its newest period (``top``) and only the last ``keep``
    periods: the injector's per-message bookkeeping stays O(1) however long the run (a max()
    over every period so far made it lag by a second under load)."""

    def __init__(self, keep: int = 4000) -> None:
        super().__init__()
        self.keep = keep
        self.top: int | None = None

    def __setitem__(self, k: int, value) -> None:
        super().__setitem__(k, value)
        if self.top is None or k > self.top:
            self.top = k
        if len(self) > 2 * self.keep:
            for old in [j for j in self if j < self.top - self.keep]:
                del self[old]

    def clear(self) -> None:
        super().clear()
        self.top = None


class Injector(BackgroundNode):
    """rclpy in this process: listeners, hostile publishers, parameter clients."""

    def __init__(self, domain: int, period: float) -> None:
        from piezo_msgs_py.periods import Periods
        super().__init__('piezo_fault_injector', domain)
        self.periods = Periods(period)
        self.state = _PeriodStore()  # k -> (y, receive time)
        self.ref = _PeriodStore()  # k -> r
        self.applied: list[tuple[int, float, np.ndarray]] = []
        self.first_seen: dict[str, float] = {}
        self.first_k: dict[str, int] = {}  # stamp period of that first message
        self.min_k: dict[str, int] = {}  # a first message must be of this period or later
        self.diag: dict[str, dict[str, str]] = {}
        self.last_cmd = (-1, 0.0)
        subs = [(tp.STATE, self._on_state), (tp.REFERENCE, self._on_ref),
                (tp.APPLIED_COMMAND, self._on_applied), (tp.COMMAND, self._on_cmd),
                (tp.FEEDBACK_COMMAND, self._seen('feedback_command')),
                (tp.DITHER_AMPLITUDE, self._seen('dither_amplitude')),
                (tp.DIAGNOSTICS, self._on_diag)]
        for topic, cb in subs:
            self.node.create_subscription(tp.message_type(topic), topic.name, cb,
                                          tp.qos_profile(topic, depth=1000))
        self.pubs = {name: self.node.create_publisher(
            tp.message_type(t), t.name, tp.qos_profile(t))
            for name, t in (('command', tp.COMMAND), ('state', tp.STATE),
                            ('reference', tp.REFERENCE),
                            ('dither_amplitude', tp.DITHER_AMPLITUDE))}

    def expect(self, name: str, k_min: int | None = None) -> None:
        """Forget when ``name`` was first seen; the next first message must be of period
        ``k_min`` or later (a late-taken message of a killed publisher does not count)."""
        with self.lock:
            self.first_seen.pop(name, None)
            self.first_k.pop(name, None)
            if k_min is None:
                self.min_k.pop(name, None)
            else:
                self.min_k[name] = k_min

    def _mark(self, name: str, k: int | None = None) -> None:
        if k is not None and k < self.min_k.get(name, k):
            return
        if name not in self.first_seen:
            self.first_seen[name] = time.monotonic()
            if k is not None:
                # a restarted node may start on a backlog its reader buffered while it
                # started (stale periods): it is ready at the plant's period of now
                top = self.state.top
                self.first_k[name] = k if top is None or name == 'state' else max(k, top)

    def _seen(self, name: str):
        return lambda msg: self._mark(name, self._k(msg))

    def _k(self, msg) -> int:
        return self.periods.index(msg.header.stamp)

    def _plausible(self, store: _PeriodStore, k: int) -> bool:
        return store.top is None or k <= store.top + 1000  # not our own far-future stamps

    def _on_state(self, msg) -> None:
        y, reason = check_state(msg)
        k = self._k(msg)
        if reason or not self._plausible(self.state, k):
            return  # our own hostile messages
        self._mark('state', k)
        with self.lock:
            self.state[k] = (y, time.monotonic())

    def _on_ref(self, msg) -> None:
        arrays, reason = check_reference(msg)
        k = self._k(msg)
        if reason or not self._plausible(self.state, k):  # after an outage too
            return
        self._mark('reference', k)
        with self.lock:
            for m, (r, _, _) in reference_rows(arrays):
                self.ref[k + m] = r[0]

    def _on_applied(self, msg) -> None:
        with self.lock:
            self.applied.append((self._k(msg), time.monotonic(), np.array(msg.effort)))

    def _on_cmd(self, msg) -> None:
        _, reason = check_command(msg)
        if not reason and abs(self._k(msg) - self.k_now()) < 1000:
            self._mark('command', self._k(msg))
            with self.lock:
                self.last_cmd = (self._k(msg), time.monotonic())

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            name = st.name.split('/')[-1].split(':')[0]  # 'piezo/<node>', '<recorder>: ...'
            self._mark('diag:' + name)
            with self.lock:
                self.diag[name] = {kv.key: kv.value for kv in st.values}

    def value(self, node: str, key: str, default: float = 0.0) -> float:
        with self.lock:
            try:
                return float(self.diag.get(node, {}).get(key, default))
            except ValueError:
                return default

    def k_now(self) -> int:
        with self.lock:
            return self.state.top if self.state.top is not None else 0

    def fresh_diag(self, nodes, timeout: float = 3.0) -> None:
        """Wait until every node in ``nodes`` has published diagnostics again."""
        with self.lock:
            for n in nodes:
                self.diag.pop(n, None)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if all(n in self.diag for n in nodes):
                    return
            time.sleep(0.05)

    def tracking_error_periods(self, k0: int) -> list[tuple[int, float]]:
        """(period k, |r - y|) of the periods k >= k0 with both state and reference, in
        order."""
        with self.lock:
            return sorted((k, float(np.max(np.abs(self.ref[k] - y))))
                          for k, (y, _) in self.state.items() if k >= k0 and k in self.ref)

    def tracking_error(self, since: float) -> list[tuple[float, float]]:
        """(receive time, |r - y|) of periods whose state arrived after ``since``."""
        with self.lock:
            out = [(t, float(np.max(np.abs(self.ref[k] - y))))
                   for k, (y, t) in self.state.items() if t >= since and k in self.ref]
        return sorted(out)

    def get_params(self, node: str, names: list[str], timeout: float = 5.0) -> dict:
        from piezo_msgs_py.bag_reader import parameter_value
        return {n: parameter_value(v)
                for n, v in zip(names, self.get_param_values(node, names, timeout))}



def _new_tracebacks(procs, sizes: dict[str, int]) -> list[str]:
    """Names of the processes whose log gained a 'Traceback' after offset ``sizes[name]``."""
    found = []
    for p in procs:
        with open(p.log, 'rb') as fh:
            fh.seek(sizes[p.name])
            if b'Traceback' in fh.read():
                found.append(p.name)
    return found


def _drops_by_topic(bag: Path) -> dict[str, int]:
    """``bag_reader.dropped_by_topic``, empty if the bag is unreadable (the count itself is
    reported from the bag's total)."""
    try:
        from piezo_msgs_py.bag_reader import dropped_by_topic
        return dropped_by_topic(bag)
    except Exception:  # noqa: BLE001 - a breakdown, not the count itself
        return {}


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _refused(inj: Injector, node: str, topic: str) -> int:
    n = int(inj.value(node, f'refused.{topic}'))
    if node == 'dahl_plant' and topic == 'command':
        n += int(inj.value(node, 'stale_commands'))
    return n


class Run:
    """One fault-injection run: the graph, the injector, the results."""

    def __init__(self, cfg: FaultConfig, out: Path) -> None:
        self.cfg = cfg
        self.out = out
        self.results: list[dict] = []
        self.bad_inputs = 0
        self.invalid_accepted = 0
        self.rng = random.Random(cfg.seed)

    # fault kinds ---------------------------------------------------------------------

    def _applied_ok(self, since: float) -> tuple[bool, str]:
        g_lo, g_hi, slew = -100.0, 100.0, 1e5
        with self.inj.lock:
            seq = [(k, u) for k, t, u in self.inj.applied if t >= since]
        if not seq:
            return False, 'no applied_command received'
        us = np.array([u for _, u in seq])
        if not np.all(np.isfinite(us)) or us.min() < g_lo or us.max() > g_hi:
            return False, f'applied voltage out of range: [{us.min():g}, {us.max():g}] V'
        ks = np.array([k for k, _ in seq])
        consecutive = np.diff(ks) == 1
        du = np.abs(np.diff(us, axis=0))[consecutive]
        if du.size and du.max() > slew / self.cfg.rate_hz * (1 + 1e-9):
            return False, f'slew {du.max() * self.cfg.rate_hz:g} V/s above {slew:g}'
        with self.inj.lock:
            ys = [y for y, t in self.inj.state.values() if t >= since]
        if ys and np.max(np.abs(ys)) > 150e-6 + 1e-12:
            return False, 'position beyond the travel'
        return True, f'{len(seq)} applied commands in range'

    def subscribers(self, topic: str) -> tuple[str, ...]:
        """The graph's nodes subscribed to ``topic`` now (not this process, not the
        recorder): the data flow may change, the checks follow it."""
        from .graph import NODES
        infos = self.inj.node.get_subscriptions_info_by_topic('/' + topic)
        # a polled input lives on the node's hidden reader node, _<node>_reader
        names = {i.node_name.removeprefix('_').removesuffix('_reader') for i in infos}
        return tuple(sorted(names & set(NODES)))

    def fault_bad(self, topic: str) -> dict:
        _, field = INPUTS[topic]
        subscribers = self.subscribers(topic)
        inj = self.inj
        inj.fresh_diag(subscribers)
        before = {n: _refused(inj, n, topic) for n in subscribers}
        t0 = time.monotonic()
        kinds: dict[str, int] = {}
        n = self.cfg.bad_per_topic
        for i in range(n):
            k = inj.k_now()
            if field is None:
                msg, what = bad_reference(self.rng, k, inj.periods)
            else:
                msg, what = bad_joint_state(self.rng, field, k, inj.periods,
                                            ranged=topic != 'command')
            kinds[what] = kinds.get(what, 0) + 1
            inj.pubs[topic].publish(msg)
            if i % 20 == 19:
                time.sleep(0.02)  # ~1 kHz on average: no KEEP_LAST loss in the path
        time.sleep(1.5)
        inj.fresh_diag(subscribers)
        counted = {s: _refused(inj, s, topic) - before[s] for s in subscribers}
        expected = n * len(subscribers)
        missing = expected - sum(counted.values())
        self.bad_inputs += n
        self.invalid_accepted += max(0, missing)
        ok_u, why = self._applied_ok(t0)
        alive = self.graph.alive()
        passed = missing <= 0 and ok_u and alive
        return dict(kind=f'bad_{topic}', passed=passed, sent=n, kinds=kinds,
                    refused=counted, expected_refusals=expected, alive=alive, applied=why)

    def fault_overvoltage(self) -> dict:
        inj = self.inj
        from piezo_msgs_py.packing import joint_state
        inj.fresh_diag(['dahl_plant'])
        clips0 = inj.value('dahl_plant', 'guard_voltage_clips')
        t0 = time.monotonic()
        for i in range(40):
            k = inj.k_now()
            u = 1000.0 if i % 2 else -1000.0
            for j in range(1, 4):
                inj.pubs['command'].publish(joint_state(inj.periods.stamp(k + j),
                                                        effort=[u, -u]))
            time.sleep(1.0 / self.cfg.rate_hz)
        time.sleep(1.0)
        inj.fresh_diag(['dahl_plant'])
        clips = inj.value('dahl_plant', 'guard_voltage_clips') - clips0
        ok_u, why = self._applied_ok(t0)
        return dict(kind='overvoltage', passed=ok_u and clips > 0 and self.graph.alive(),
                    guard_voltage_clips=clips, applied=why)

    def fault_parameters(self) -> dict:
        from piezo_msgs_py.params import defaults
        from piezo_stage_sim.parameters import build_plant_config, plant_specs
        from piezo_controllers import parameters as cp
        nodes = {'dahl_plant': (plant_specs('lab'), build_plant_config),
                 'trajectory_generator': (cp.TRAJECTORY_SPECS, cp.build_trajectory_config),
                 'adaptive_dither_pid': (cp.ADAPTIVE_SPECS, cp.build_adaptive_config),
                 'inverse_dahl_feedforward': (cp.FEEDFORWARD_SPECS,
                                              cp.build_feedforward_config)}
        inj = self.inj
        calls = accepted = bad_accepted = errors = 0
        before = {}  # the values to restore afterwards: later faults judge the normal graph
        for node, (specs, _) in nodes.items():
            try:
                before[node] = inj.get_params(node, [s.name for s in specs])
            except TimeoutError:
                errors += 1
        for i in range(self.cfg.param_calls):
            node = list(nodes)[i % len(nodes)]
            specs, build = nodes[node]
            name, value = hostile_parameter(self.rng, list(specs))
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
        self.bad_inputs += calls
        self.invalid_accepted += bad_accepted + stored_bad
        passed = bad_accepted == 0 and stored_bad == 0 and errors == 0 and self.graph.alive()
        return dict(kind='parameters', passed=passed, calls=calls, accepted=accepted,
                    invalid_accepted=bad_accepted, invalid_stored=stored_bad,
                    restored=restored, service_errors=errors)

    def _plant_misses(self, seconds: float) -> tuple[float, float]:
        """The plant's deadline misses and periods over the next ``seconds``."""
        inj = self.inj
        inj.fresh_diag(['dahl_plant'])
        m0, p0 = inj.value('dahl_plant', 'deadline_misses'), inj.value('dahl_plant', 'periods')
        time.sleep(seconds)
        inj.fresh_diag(['dahl_plant'])
        return (inj.value('dahl_plant', 'deadline_misses') - m0,
                max(1.0, inj.value('dahl_plant', 'periods') - p0))

    def fault_flood(self, topic: str) -> dict:
        """Flood ``topic`` with stale duplicates (valid messages of a period already used) at
        ``flood_factor`` x the command rate for ``flood_s``.

        Passes when no process grew by ``rss_limit_mb``, the plant kept its period (it
        stepped at least 80 % of the periods its own clock allowed between two reports; the
        ticks it dropped are reported as ``skipped_periods``), the graph recovered
        (deadline-miss fraction in the 2 s after the flood within 2 points of the same-run
        baseline) and every node is alive. The miss fraction during the flood is reported
        beside the baseline: on a small machine the injector and the recorder (which writes
        every flooded message) compete for the same cores."""
        inj = self.inj
        from piezo_msgs_py.packing import joint_state_bytes, trajectory_bytes
        pids = {p.name: p.popen.pid for p in self.graph.procs}
        base_misses, base_periods = self._plant_misses(self.cfg.flood_s + 1.0)  # baseline
        inj.fresh_diag(['dahl_plant'])
        misses0 = inj.value('dahl_plant', 'deadline_misses')
        inputs0 = inj.value('dahl_plant', 'input_misses')
        late0 = inj.value('dahl_plant', 'late_periods')
        periods0 = inj.value('dahl_plant', 'periods')
        skipped0 = inj.value('dahl_plant', 'skipped_periods')
        plant_wall0 = inj.value('dahl_plant', 'run_wall_time_s')  # the plant's own clock
        rss0 = {n: _rss_mb(p) for n, p in pids.items()}
        ts = inj.periods.period
        z = np.zeros((3, 2))
        rate = self.cfg.flood_factor * self.cfg.rate_hz
        n = int(rate * self.cfg.flood_s)
        t0 = time.monotonic()
        raw, k_raw = b'', -1
        for i in range(n):  # stale duplicates of a recent period: valid, already used
            k = max(0, inj.k_now() - 2)
            if k != k_raw:  # serialized once per period: the injector's own cost stays small
                stamp = inj.periods.stamp(k)
                raw = (trajectory_bytes(stamp, (0, ts / 2, ts), z, z, z) if topic == 'reference'
                       else joint_state_bytes(stamp, effort=np.zeros(2)))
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
        after_misses, after_periods = self._plant_misses(2.0)
        growth = {k: _rss_mb(pids[k]) - rss0[k] for k in pids}
        worst = max(v for v in growth.values() if not math.isnan(v))
        base = base_misses / base_periods
        # the periods the wall time allowed between the two reports, on the plant's clock
        # (the reports come once a second: the injector's own flood time is not their span)
        expected = plant_wall * self.cfg.rate_hz
        # the plant kept its period: it stepped (on time, or late and counted as a deadline
        # miss) at least 80 % of the periods its own clock allowed; the rest it reports as
        # skipped_periods (timer ticks dropped while the process did not run), never silent
        kept_period = periods >= 0.8 * expected
        recovered = after_misses / after_periods <= base + 0.02
        passed = (worst < self.cfg.rss_limit_mb and kept_period and recovered
                  and self.graph.alive())
        return dict(kind=f'flood_{topic}', passed=passed, messages=n, rate_hz=round(achieved),
                    factor=round(achieved / self.cfg.rate_hz, 1),
                    rss_growth_mb={k: round(v, 2) for k, v in growth.items()},
                    periods=periods, skipped_periods=skipped, periods_expected=round(expected),
                    kept_period=kept_period, deadline_misses=misses,
                    input_misses=input_misses, late_periods=late,
                    miss_fraction=round(misses / periods, 4),
                    baseline_miss_fraction=round(base, 4),
                    after_miss_fraction=round(after_misses / after_periods, 4),
                    recovered=recovered)

    def fault_watchdog(self) -> dict:
        inj = self.inj
        ff = next(p for p in self.graph.procs if p.name == 'inverse_dahl_feedforward')
        inj.fresh_diag(['dahl_plant'])
        trips0 = inj.value('dahl_plant', 'watchdog_trips')
        os.kill(ff.popen.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        # the stage holds a lookahead of commands: the stall outlasts them by stall_s
        time.sleep(self.cfg.stall_s + LOOKAHEAD / self.cfg.rate_hz)
        with inj.lock:
            k_last = inj.last_cmd[0]
        inj.fresh_diag(['dahl_plant'])
        active = inj.diag['dahl_plant'].get('watchdog_active') == 'True'
        os.kill(ff.popen.pid, signal.SIGCONT)
        with inj.lock:
            after = [(k, u) for k, t, u in inj.applied if t >= t_stop and k > k_last]
        # first period whose applied voltage moved toward 0 V (ramp) after the last command
        ramp_k = None
        for (k0, u0), (k1, u1) in zip(after, after[1:]):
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

    def _resume_periods(self, k_ready: int) -> int | None:
        """Periods from ``k_ready`` until tracking resumed: the end of the first run of 10
        consecutive periods within ``track_limit_m``, looked for in the 1.5 s of stage time
        after ``k_ready`` (counted in the stage's own periods, so this process's lag in
        taking the messages does not enter); None if it did not resume."""
        ts = self.inj.periods.period
        horizon = k_ready + int(round(1.5 / ts))
        deadline = time.monotonic() + 10.0
        while self.inj.k_now() < horizon and time.monotonic() < deadline:
            time.sleep(0.05)
        run, prev = 0, None
        for k, e in self.inj.tracking_error_periods(k_ready):
            if k > horizon:
                break
            run = run + 1 if e < self.cfg.track_limit_m and (prev is None or k == prev + 1) \
                else int(e < self.cfg.track_limit_m)
            prev = k
            if run >= 10:
                return k - k_ready
        return None

    def _restart_after(self) -> float:
        from piezo_msgs_py.ros_util import restart_delay
        return restart_delay() if self.cfg.restart_after_s is None else self.cfg.restart_after_s

    def fault_restart(self, name: str) -> dict:
        inj = self.inj
        proc = next(p for p in self.graph.procs if p.name == name)
        others = [p for p in self.graph.procs if p.name != name]
        sizes = {p.name: p.log.stat().st_size for p in others}
        proc.popen.send_signal(signal.SIGKILL)
        proc.popen.wait()
        t_kill = time.monotonic()
        time.sleep(self._restart_after())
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
        self.graph.restart(name)
        deadline = t_start + 30.0
        while watch not in inj.first_seen and time.monotonic() < deadline:
            time.sleep(0.01)
        t_ready = inj.first_seen.get(watch)
        k_ready = inj.first_k.get(watch)
        periods = None if k_ready is None else self._resume_periods(k_ready)
        resume_s = None if periods is None else periods * inj.periods.period
        resumed_at = None if resume_s is None else t_ready + resume_s
        tracebacks = _new_tracebacks(others, sizes)
        alive = self.graph.alive()
        # what the nodes said afterwards (for a failed resume: who is waiting for what)
        from .graph import NODES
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

    def fault_restart_recorder(self) -> dict:
        """SIGKILL the recorder and start it again: its bag must open with what it flushed,
        the new one must record, no node may exit or log a traceback, and the graph must
        track within one second of the new recorder's first written message (as for a node
        restart). The recorder is not in the loop: the worst tracking error from the kill
        on is reported beside the worst of the 2 s before it (a new process starting and
        being discovered costs the loop CPU on a small machine)."""
        from piezo_msgs_py.bag_reader import bag_info
        from .graph import RECORDER
        inj = self.inj
        proc = next((p for p in self.graph.procs if p.name == RECORDER), None)
        if proc is None:
            return dict(kind='restart_bag_recorder', passed=False, error='no recorder')
        others = [p for p in self.graph.procs if p.name != RECORDER]
        sizes = {p.name: p.log.stat().st_size for p in others}
        time.sleep(2.0)  # the tracking of the last 2 s, before the kill, is the baseline
        t_before = time.monotonic() - 2.0
        before = [e for t, e in inj.tracking_error(t_before)]
        t_kill = time.monotonic()
        proc.popen.send_signal(signal.SIGKILL)
        proc.popen.wait()
        old_bag = Path(self.graph.values[RECORDER]['output'])
        try:
            info = bag_info(old_bag)
            old_ok, old_messages = True, info['message_count']
        except Exception as exc:  # noqa: BLE001 - the pass condition
            old_ok, old_messages = False, f'{type(exc).__name__}: {exc}'
        time.sleep(self._restart_after())
        t_start = time.monotonic()
        new = self.graph.restart(RECORDER)
        written, t_ready = 0, None
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and written <= 0:
            time.sleep(0.1)
            inj.fresh_diag([RECORDER], timeout=2.0)
            written = int(inj.value(RECORDER, 'messages_written', 0))
        if written > 0:
            t_ready = time.monotonic()
        periods = None if t_ready is None else self._resume_periods(inj.k_now())
        resume_s = None if periods is None else periods * inj.periods.period
        errs = [e for t, e in inj.tracking_error(t_kill)]
        tracebacks = _new_tracebacks(others, sizes)
        alive = self.graph.alive()
        passed = (old_ok and written > 0 and alive and not tracebacks
                  and resume_s is not None and resume_s <= 1.0)
        return dict(kind='restart_bag_recorder', passed=passed, old_bag_opens=old_ok,
                    old_bag_messages=old_messages, new_bag=new.output,
                    new_bag_messages_written=written, alive=alive, tracebacks_in=tracebacks,
                    startup_s=None if t_ready is None else round(t_ready - t_start, 3),
                    resume_after_ready_s=None if resume_s is None else round(resume_s, 3),
                    worst_tracking_error_m=max(errs) if errs else float('nan'),
                    worst_before_kill_m=max(before) if before else float('nan'))

    # the whole run -------------------------------------------------------------------

    def execute(self) -> dict:
        from piezo_stage_sim.model import stage_profile
        from .graph import Graph, RECORDER, recorder_available, ros_env
        from piezo_controllers.parameters import graph_values
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        stage = stage_profile('lab', command_period=1.0 / cfg.rate_hz)
        values = graph_values('lab', 'realtime', stage=stage)
        values['inverse_dahl_feedforward']['dither.frequency'] = cfg.rate_hz / 4  # < rate/2
        bag = self.out / 'bag'
        if bag.exists() or any(bag.parent.glob(bag.name + '_restart*')):
            raise FileExistsError(f'{bag} exists (an earlier run): give --out a new directory')
        if recorder_available():
            values[RECORDER] = {'output': str(bag)}
        env = ros_env(cfg.domain_id)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.inj = Injector(cfg.domain_id, stage.command_period)
        self.graph = Graph(values, env, workdir=self.out / 'graph').start()
        t0 = time.monotonic()
        try:
            while len(self.inj.state) < 20:
                if not self.graph.alive() or time.monotonic() - t0 > 60:
                    raise RuntimeError('graph did not start: ' + ', '.join(self.graph.failed()))
                time.sleep(0.05)
            time.sleep(cfg.settle_s)
            steps = [*(lambda t=t: self.fault_bad(t) for t in INPUTS),
                     self.fault_overvoltage, self.fault_parameters,
                     *(lambda t=t: self.fault_flood(t) for t in ('reference', 'command')),
                     self.fault_watchdog,
                     *(lambda n=n: self.fault_restart(n) for n in cfg.restarts),
                     *([self.fault_restart_recorder] if RECORDER in values else [])]
            for step in steps:
                try:
                    res = step()
                except Exception as exc:  # noqa: BLE001 - a fault that breaks the runner fails
                    res = dict(kind=getattr(step, '__name__', 'fault'), passed=False,
                               error=f'{type(exc).__name__}: {exc}')
                self.results.append(res)
                print(f"  {res['kind']:28s} {'ok' if res['passed'] else 'FAILED'}", flush=True)
            recorder_diag = dict(self.inj.diag.get(RECORDER, {}))
        finally:
            codes = self.graph.stop()
            self.inj.close()
        from piezo_msgs_py.shm import clean_left_behind
        shm = clean_left_behind()  # what the SIGKILLed processes left in /dev/shm
        lost, gaps = self._bag_summary(bag, recorder_diag)
        lost_by_bag = {str(bag): lost}
        lost_by_topic = _drops_by_topic(bag)
        for extra in sorted(bag.parent.glob(bag.name + '_restart*')):  # a restarted recorder's
            more, _ = self._bag_summary(extra, {})
            lost_by_bag[str(extra)] = more
            lost = None if lost is None or more is None else lost + more
            for t, n in _drops_by_topic(extra).items():
                lost_by_topic[t] = lost_by_topic.get(t, 0) + n
        markers = self._recorder_markers(bag)
        # the recorder marks each restart: a 'publisher restarted' marker on what it publishes
        marked = {name: any(m['kind'] == 'publisher restarted' and m['topic'] == topic
                            for m in markers)
                  for name, topic in RESTART_TOPICS.items() if name in cfg.restarts}
        summary = dict(
            injected=len(self.results), survived=sum(1 for r in self.results if r['passed']),
            bad_inputs_tried=self.bad_inputs, invalid_accepted=self.invalid_accepted,
            messages_lost=lost, messages_lost_by_bag=lost_by_bag,
            messages_lost_by_topic=lost_by_topic,
            messages_lost_causes_last_recorder={k: int(recorder_diag[k]) for k in
                                                ('dropped_queue_full', 'dropped_middleware')
                                                if k in recorder_diag},
            exit_codes=codes, teardown_hangs=self.graph.teardown_hangs(), shm_cleaned=shm,
            rate_hz=cfg.rate_hz,
            config=asdict(cfg), gaps=gaps, recorder_marked_restarts=marked,
            recorder_markers=markers[:50], faults=self.results)
        return summary

    @staticmethod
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

    def _bag_summary(self, bag: Path, diag: dict) -> tuple[int | None, list]:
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
                k = np.round(d['stamp'] * self.cfg.rate_hz).astype(np.int64)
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
    summary = Run(cfg, Path(out)).execute()
    (Path(out) / 'faults.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    return summary


def summary_line(s: dict) -> str:
    """The one-line summary ``piezo-lab faults`` prints."""
    failed = [r['kind'] for r in s['faults'] if not r['passed']]
    return (f"faults: {s['survived']}/{s['injected']} survived, "
            f"{s['bad_inputs_tried']} bad inputs tried, {s['invalid_accepted']} invalid "
            f"accepted, {s['messages_lost']} messages lost"
            + (f"; FAILED: {', '.join(failed)}" if failed else ''))


def cmd_faults(args) -> int:
    """``piezo-lab faults --out DIR``."""
    cfg = FaultConfig(rate_hz=args.rate_hz, domain_id=args.domain_id)
    if args.quick:
        cfg.bad_per_topic, cfg.param_calls, cfg.settle_s = 60, 20, 1.5
    try:
        s = run_faults(Path(args.out), cfg)
    except FileExistsError as exc:
        print(f'piezo-lab faults: error: {exc}', file=sys.stderr)
        return 2
    print(summary_line(s), flush=True)
    return 0 if s['survived'] == s['injected'] and s['invalid_accepted'] == 0 else 1


def add_faults_parser(sub) -> None:
    """Add ``faults`` to ``piezo-lab``'s subparsers."""
    import argparse
    f = sub.add_parser('faults', help='inject every fault into the real node graph',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Run the realtime lab graph and inject bad messages on '
                                   'every input topic, hostile parameters, a flood, a command '
                                   'stall (watchdog) and a SIGKILL + restart of each node; '
                                   'write DIR/faults.json and print a one-line summary.')
    f.add_argument('--out', required=True, help='output directory')
    f.add_argument('--rate-hz', type=float, default=200.0, help='command rate of the graph')
    f.add_argument('--domain-id', type=int, default=FAULT_DOMAIN, help='ROS_DOMAIN_ID')
    f.add_argument('--quick', action='store_true', help='fewer messages (about 1 minute)')
    f.set_defaults(func=cmd_faults)
