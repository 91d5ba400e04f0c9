"""``dahl_plant``: the simulated two-axis stage (``DahlStage``) and its servo, as a ROS node.

The stage's fast loop lives here, as in a digital piezo controller: per command period k
(stamps t_k = k Ts, see ``piezo_msgs_py.periods.Periods``)::

    y_k = measure(); publish state(t_k) (and /clock t_k in lockstep)
    u_k = u_ff,k + servo(r_k, y_k)          u_ff,k: command(t_k), r_k: reference(t_k)
    step(u_k) (hold over [t_k, t_k + Ts)); publish applied_command(t_k), feedback_command(t_k)

Nothing that crosses a process boundary is needed within the period it is for: the
feedforward's ``command`` and the trajectory's ``reference`` are stamped for future periods
and arrive in bursts, ahead; the plant keeps them in a bounded queue by period (at most
``STAMP_AHEAD_S`` ahead). The position servo (spec section 5, ``servo.*``, live) runs in the
same step on the stage's own measurement, as a controller's servo does; its output u_fb is
published on ``feedback_command`` (in bursts, for the record).

Modes (read-only parameter ``mode``):

- ``realtime``: the fast loop keeps absolute deadlines t_start + k Ts of the monotonic
  clock (``piezo_msgs_py.realtime.DeadlineClock``; the spin loop sleeps in the executor, then
  busy-waits the last ``SPIN_TAIL_S``), with the garbage collector frozen and, where the
  process may, SCHED_FIFO and a CPU (``realtime.priority``, ``realtime.cpu``). It wakes
  once per block of ``realtime.block_periods`` periods (default: those of 10 ms), at the
  deadline of the block's last period, takes the inputs that arrived (one poll per input,
  no wake-up per message) and steps the block's periods in order; their samples go out in
  blocks of ``topics.burst_periods`` (20 at 1 kHz; the last, incomplete one when the run
  ends), as they would from a period-by-period loop. A simulated stage
  loses nothing by it (its time is the model's), and the wake's fixed cost is paid once per
  block instead of per period.
  A period's input counts only if it arrived (DDS receive time) before the period's own
  deadline, as if each period were stepped at its deadline. A period whose command (or,
  servo on, reference) is not there is an input miss: the last feedforward is held and the
  servo follows the last reference. The periods of a wake more than Ts/2 after its block's
  deadline are late; periods the loop had to skip (it did not run for ``MAX_LAG_PERIODS``)
  are skipped. ``deadline_misses`` counts all three; ``realtime_factor`` (periods stepped per
  period of wall time, last report window) shows a stage that runs slower than real time.
- ``lockstep``: the plant advances as soon as period k's inputs are there, so the graph runs
  as fast as it can compute; it is the graph's clock (/clock). If they do not arrive within
  ``lockstep_timeout`` of wall time, that is a counted fault and the last command is held.

Safety (issue 5): every input passes ``piezo_msgs_py.validation`` (refused ones are counted),
then the stage's always-on ``CommandGuard`` (live ``safety.u_min``, ``safety.u_max``,
``safety.max_slew``, never wider than the hardware). Realtime watchdog: after
``watchdog.timeout_periods`` consecutive input misses the plant enters its safe state
(``watchdog.action``: hold the last command, or ramp it to 0 V at ``watchdog.ramp_slew``;
the servo is paused), counts ``watchdog_trips`` and reports ``watchdog_active``; the next
complete period ends it (the servo restarts from rest).

Both modes wait before period 0 until ``start_subscribers`` subscriptions to ``state`` are
matched, the plant's own ``command`` and ``reference`` readers are matched with
``start.command`` / ``start.reference_publishers`` publishers (reported as
``matched_publishers.<topic>``), the graph shows the ``start.<topic>`` subscriptions of the
other topics (so every node, and a recorder, hears period 0), plus ``start_delay`` seconds.
Realtime: period 0's state goes out then; the fast loop starts (period 0 due at once) when
period 0's inputs and 10 periods of commands are queued (the first inputs travel the graph
once), or ``start_lead`` seconds later at the latest.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration

from piezo_msgs_py import topics as tp
from piezo_msgs_py.graph_node import GraphNode
from piezo_msgs_py.packing import publish_blocks, SampleBlock
from piezo_msgs_py.params import ParameterSet, ParamSpec
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.realtime import DeadlineClock, executor_setup, realtime_setup
from piezo_msgs_py.runner import run_node
from piezo_msgs_py.stats import Histogram
from piezo_msgs_py.validation import check_reference, reference_rows, STAMP_AHEAD_S

from .model import PROFILES
from .parameters import build_plant_config, plant_specs, PlantConfig
from .servo import PositionPid
from .stage import DahlStage

LOCKSTEP_SLACK = 200
"""Lockstep: period k is stepped only once ``dither_amplitude`` has reached period
k - LOCKSTEP_SLACK, while it has a publisher. Nothing in the loop waits for it with the
feedback controller, and a fast lockstep graph outran adaptive_dither_pid by more than its
1000-period stamp window: the amplitudes of those periods were lost from the record."""
LOCKSTEP_ACK_PERIODS = 5000
"""Lockstep: every this many periods the plant waits until every reliable reader of
``state`` (a recorder above all) has acknowledged all of it (``wait_for_all_acked``, at
most ``lockstep_timeout``; 30-50 ms, a heartbeat's round). Nothing else in lockstep waits
for a recorder: at 2000-3000 periods per second, a reader starved for half a second falls
more than the writer's default 1000 samples behind and loses them (the likely cause of the
main job's repeated runs at d436c30; not reproduced). Lockstep's ``state`` writer keeps
``LOCKSTEP_STATE_DEPTH`` samples, so a reader within this many periods at every wait cannot
lose one."""
LOCKSTEP_STATE_DEPTH = 4 * LOCKSTEP_ACK_PERIODS
POLL_COMMANDS = 8
POLL_REFERENCES = 1
"""Realtime: most ``command`` / ``reference`` messages taken per period step (a reference
message of B periods costs about 13 us per period to check; the inputs come a lookahead
ahead, so a burst is taken over a few periods instead of making one period late)."""
GATE_PERIOD = 0.01
"""How often the start gate (both modes) and the lockstep timeout are checked [s]."""


class DahlPlantNode(GraphNode):
    """The stage: ``command`` and ``reference`` in (ahead); ``state``, ``applied_command``,
    ``feedback_command`` out, /clock in lockstep; the servo inside the period step."""

    def __init__(self, **kwargs) -> None:
        super().__init__('dahl_plant', **kwargs)
        profile = self.declare_parameter(
            'profile', 'paper', ParamSpec('profile', 'paper', 'plant profile',
                                          read_only=True, choices=PROFILES).descriptor()
        ).value
        if profile not in PROFILES:
            raise ValueError(f'profile must be one of {PROFILES}, got {profile!r}')
        self.params = ParameterSet(self, plant_specs(profile), build_plant_config,
                                   self._apply)
        cfg: PlantConfig = self.params.config
        self.cfg = cfg
        self.stage = DahlStage(cfg.stage)
        DahlStage(cfg.stage).step(np.zeros(2))  # numba loads the kernel now, not in period 0
        self._set_guard(cfg)
        self.servo = PositionPid(cfg.servo)
        self.periods = Periods(cfg.stage.command_period)
        self.lockstep = cfg.mode == 'lockstep'
        self.expire_inputs(not self.lockstep)  # inputs published > 0.5 s ago: a backlog
        self.counters.update(lockstep_faults=0, lockstep_ack_timeouts=0, stale_commands=0,
                             input_misses=0,
                             late_periods=0, skipped_periods=0, dac_clips=0, adc_clips=0,
                             guard_voltage_clips=0, guard_slew_clips=0, watchdog_trips=0,
                             servo_clips=0)
        self._ahead = max(10, int(STAMP_AHEAD_S / cfg.stage.command_period))
        self._missing = 0  # consecutive periods without their inputs
        self._ack_wait_s = 0.0  # lockstep: wall time spent in _wait_acked [s]
        self.watchdog_active = False
        self._state_pub = self.topic_pub(tp.STATE, LOCKSTEP_STATE_DEPTH if self.lockstep
                                         else None)
        self._applied_pub = self.topic_pub(tp.APPLIED_COMMAND)
        self._fb_pub = self.topic_pub(tp.FEEDBACK_COMMAND)
        self._clock_pub = self.topic_pub(tp.CLOCK) if self.lockstep else None
        # lockstep: inputs wake the plant (it advances when they complete a period);
        # realtime: the period step takes what came, as a DAC samples its input
        sub = (self.topic_sub if self.lockstep
               else lambda topic, cb, **kw: self.polled_sub(topic, cb, receive_time=True, **kw))
        # a stale duplicate (every period it spans stepped already) is dropped unparsed: a
        # flood of them costs the fast loop a take each, not a parse (10x as much)
        self._cmd_sub = sub(tp.COMMAND, self._on_commands, rows=True, skip=self._stale_input)
        self._ref_sub = sub(tp.REFERENCE, self._on_reference, skip=self._stale_input)
        self._amp_k = -1  # lockstep: the newest dither_amplitude period heard
        self._amp_sub = (self.topic_sub(tp.DITHER_AMPLITUDE, self._on_amplitudes, rows=True)
                         if self.lockstep else None)
        self._ff: dict[int, np.ndarray] = {}  # command (u_ff) by period
        self._ref: dict[int, np.ndarray] = {}  # reference r(t_k) by period
        self.lead = Histogram(limit=1.0, resolution=1e-4)  # a command's lead on its deadline
        self.jitter = Histogram()  # realtime: how late each block's wake started
        self._state_out = SampleBlock()  # realtime: state samples not yet published
        self._applied_out = SampleBlock()  # applied_command samples not yet published
        self._fb_out = SampleBlock()  # feedback_command samples not yet published
        # applied_command, feedback_command (and realtime state) per message; lockstep
        # state goes out one sample per period, at once (the graph waits for it)
        self._out_burst = tp.burst_periods(self.periods.period)
        self.started = False
        self.finished = False
        self._gate_since: float | None = None
        self._u_ff: np.ndarray | None = None  # the last complete feedforward (held)
        self._r_last: np.ndarray | None = None  # the last reference the servo had
        self._y = (0.0, 0.0)  # y_k [m], measured when state(t_k) went out
        self._stamp = self.periods.stamp_fields(0)  # t_k of the period announced last
        self._announced = -1  # last period whose state is out
        self._wait_since = 0.0
        self._mono_offset = 0.0
        self._t_start = self._t_end = 0.0
        self.clock = DeadlineClock(cfg.stage.command_period)
        self._start_queue = 10  # realtime: periods of commands queued before period 0
        self.realtime_setup = ''
        self.executor_setup = ''
        self.fast_loop = None if self.lockstep else self  # runner.spin keeps its pace
        self.spin_tail = self.clock.spin_tail
        self._timer = self.create_timer(GATE_PERIOD, self._on_timer,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'{cfg.mode} plant, profile {profile}, Ts = {cfg.stage.command_period:g} s, '
            f'servo {"on" if cfg.servo_enabled else "off"}; '
            f'waiting for {cfg.start_subscribers} state subscriber(s)')

    # parameters -------------------------------------------------------------------------

    def _apply(self, cfg: PlantConfig, changed: set[str]) -> None:
        old = self.cfg
        self.cfg = cfg  # live: lockstep_timeout, safety.*, watchdog.*, servo.*
        self._set_guard(cfg)
        if cfg.servo != old.servo:
            self.servo.set_gains(cfg.servo)
        if cfg.servo_enabled and not old.servo_enabled:
            self.servo.reset()  # a clean start of the loop

    def _set_guard(self, cfg: PlantConfig) -> None:
        try:
            self.stage.guard.narrow_to(cfg.guard)
        except ValueError as exc:  # empty intersection with this stage's DAC range
            self.get_logger().error(f'guard limits kept: {exc}')

    # inputs -----------------------------------------------------------------------------

    def _on_commands(self, stamps: list[int], us: np.ndarray, rx_ns: int | None = None) -> bool:
        """A block's valid commands (``validation.sample_rows``); False if none was kept
        (stale: a poll does not count it against its per-period budget)."""
        kept = False
        for ns, u in zip(stamps, us):
            k = self.periods.index_ns(ns)
            if not self._admit('command', k):
                continue
            if rx_ns is not None and self.clock.running:  # realtime: its lead on the deadline
                lead = self._deadline(k) - self._received_at(rx_ns)
                if lead < 0.0:  # it came after its period's deadline: as if stepped already
                    self.counters['stale_commands'] += 1
                    continue
                self.lead.add(lead)
            self._ff[k] = u
            kept = True
            self._maybe_advance(k)
        return kept

    def _on_reference(self, msg, rx_ns: int | None = None) -> bool:
        """A reference block; False if it was not kept (refused or not admitted: a poll
        does not count it against its per-period budget, so a flood of bad references is
        taken in one period and the good ones behind it are not delayed)."""
        arrays, reason = check_reference(msg, period=self.periods.period)
        if reason:
            self.refuse('reference', reason)
            return False
        k = self.periods.index(msg.header.stamp)
        if not self._admit('reference', k):
            return False
        first = self.stage.k
        if rx_ns is not None and self.clock.running:  # realtime: periods not yet due
            late = self._received_at(rx_ns) - self._deadline(self.stage.k)
            first = max(first, self.stage.k + int(np.ceil(late / self.periods.period)))
        for m, (r, _, _) in reference_rows(arrays):
            if k + m >= first:
                self._ref[k + m] = r[0]
        self._maybe_advance(self.stage.k)
        return True

    def _received_at(self, rx_ns: int) -> float:
        """The monotonic time [s] of a DDS receive time ``rx_ns`` [ns, system clock]."""
        return rx_ns * 1e-9 + self._mono_offset

    def _stale_input(self, stamp_ns: int, periods: int) -> bool:
        """A command or reference whose periods were all stepped already (recently: an old
        stamp is judged, not dropped)."""
        k = self.periods.index_ns(stamp_ns)
        return self.started and self.stage.k - self._ahead <= k and \
            k + periods - 1 < self.stage.k

    def _admit(self, topic: str, k: int) -> bool:
        """An input of period k: stale (already stepped), too far ahead, or kept."""
        if not self.started or self.finished:
            self.counters['stale_commands'] += 1
            return False
        if k > self.stage.k + self._ahead:
            self.refuse(topic, f'stamp period {k} beyond {self._ahead} periods ahead of '
                        f'the plant ({self.stage.k})')
            return False
        if k < self.stage.k and topic == 'command':
            self.counters['stale_commands'] += 1
            return False
        return True

    def _maybe_advance(self, k: int) -> None:
        """Lockstep: advance when period k, the current one, is complete (never past
        ``max_steps``: inputs queued ahead of the last period may still complete one)."""
        if self.lockstep and not self.finished and k == self.stage.k and self._complete(k):
            self._advance()

    def _complete(self, k: int) -> bool:
        """Every input of period k is there (lockstep: and the record keeps up,
        ``LOCKSTEP_SLACK``)."""
        return k in self._ff and (not self.cfg.servo_enabled or k in self._ref) and (
            self._amp_sub is None or self._amp_k >= k - LOCKSTEP_SLACK
            or self._amp_sub.get_publisher_count() == 0)

    def _on_amplitudes(self, stamps: list[int], _values) -> None:
        """Lockstep: how far ``dither_amplitude`` has come (its values are not used here;
        a block's stamps increase)."""
        k = self.periods.index_ns(stamps[-1])
        if k > self._amp_k:
            self._amp_k = k
            self._maybe_advance(self.stage.k)

    # the period step --------------------------------------------------------------------

    def _announce(self) -> None:
        """Sample the sensor and announce period k (/clock, then state)."""
        k = self.stage.k
        self._stamp = stamp = self.periods.stamp_fields(k)
        if self._clock_pub is not None:
            self._clock_pub.publish(tp.message_type(tp.CLOCK)(clock=self.periods.stamp(k)))
        self._y = self.stage.measure_xy()
        self._wait_since = time.monotonic()
        self._state_out.add(stamp, self._y, self.stage.state[:, 1],
                            self.stage.hysteresis_force())
        if self.lockstep:
            self._state_pub.publish(self._state_out.take())
            if k and k % LOCKSTEP_ACK_PERIODS == 0:
                self._wait_acked()
        self._announced = k

    def _wait_acked(self) -> None:
        """Lockstep: wait until every reader has all of ``state`` (``LOCKSTEP_ACK_PERIODS``);
        a reader that does not within ``lockstep_timeout`` is counted and warned of."""
        t0 = time.monotonic()
        if not self._state_pub.wait_for_all_acked(Duration(seconds=self.cfg.lockstep_timeout)):
            self.counters['lockstep_ack_timeouts'] += 1
            self.get_logger().warning(
                f'period {self.stage.k}: a reader of state has not acknowledged it within '
                f'{self.cfg.lockstep_timeout:g} s: it may lose samples',
                throttle_duration_sec=1.0)
        self._ack_wait_s += time.monotonic() - t0

    def _period_command(self) -> tuple[tuple[float, float], tuple[float, float], bool]:
        """(u_k, u_fb,k, complete) for the current period [V]; drops its and older inputs.
        On Python floats: a period's two values cost less so than numpy's calls."""
        k = self.stage.k
        complete = self._complete(k)
        if complete:
            self._u_ff = self._ff[k]
            self._missing = 0
        else:
            self._missing += 1
            self.get_logger().warning(
                f'period {k}: {"command" if k not in self._ff else "reference"} not there '
                f'(queued: {len(self._ff)} commands, {len(self._ref)} references, up to '
                f'{max(self._ff, default=None)} / {max(self._ref, default=None)})',
                throttle_duration_sec=1.0)
        if k in self._ref:
            self._r_last = self._ref[k]
        self._ff.pop(k, None)  # older periods never enter (``_admit``, ``_on_reference``)
        self._ref.pop(k, None)
        if not self.lockstep and self._missing > self.cfg.watchdog_periods:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.counters['watchdog_trips'] += 1
                self.get_logger().warning(
                    f'watchdog: no command for {self._missing - 1} periods: safe state '
                    f'({self.cfg.watchdog_action})')
            safe = self._safe_command()
            return (float(safe[0]), float(safe[1])), (0.0, 0.0), False
        if self.watchdog_active:
            self.watchdog_active = False
            self.servo.reset()
            self.get_logger().info('commands are back: watchdog released')
        u_ff = self._u_ff if self._u_ff is not None else self.stage.last_command
        u0, u1 = float(u_ff[0]), float(u_ff[1])
        if not (self.cfg.servo_enabled and self._r_last is not None):
            return (u0, u1), (0.0, 0.0), complete
        r = self._r_last
        f0, f1 = self.servo.step_xy(float(r[0]), float(r[1]), *self._y, self.periods.period)
        g = self.cfg.servo
        self.counters['servo_clips'] += ((f0 <= g.u_min or f0 >= g.u_max)
                                         + (f1 <= g.u_min or f1 >= g.u_max))
        return (u0 + f0, u1 + f1), (f0, f1), complete

    def _step(self) -> bool:
        """Step the current period; False if it was incomplete."""
        u, u_fb, complete = self._period_command()
        applied = self.stage.step_xy(*u)
        self._applied_out.add(self._stamp, effort=applied)
        self._fb_out.add(self._stamp, effort=u_fb)
        self.periods_done.tick()
        if not complete:
            self.counters['input_misses'] += 1
        if self.cfg.max_steps and self.stage.k >= self.cfg.max_steps:
            self._flush_out()
            self.finished = True
            self.fast_loop = None
            self._t_end = time.monotonic()
            self.get_logger().info(f'finished after {self.stage.k} periods')
            self.publish_diagnostics()  # the final counters, at once
        elif len(self._applied_out) >= self._out_burst:
            self._flush_out()
        return complete

    def _advance(self) -> None:
        """Lockstep: step the current period, then announce the next."""
        self._step()
        if not self.finished:
            self._announce()
            self._maybe_advance(self.stage.k)  # its inputs may all be here already

    def _deadline(self, k: int) -> float:
        """Realtime: monotonic deadline of period k (after the periods skipped so far)."""
        return self.clock.t0 + (k + self.counters['skipped_periods']) * self.periods.period

    def _block_periods(self) -> int:
        """Periods the next wake steps: ``realtime.block_periods``, fewer at ``max_steps``."""
        n = self.cfg.rt_block
        return min(n, self.cfg.max_steps - self.stage.k) if self.cfg.max_steps else n

    def due(self) -> float | None:
        """Realtime: monotonic time the next block is due, its last period's deadline
        (``runner.spin``)."""
        return (self.clock.due(self._block_periods())
                if self.clock.running and not self.finished else None)

    def step(self) -> None:
        """Realtime: step the block of periods due (``runner.spin`` calls it at the
        deadline of its last period)."""
        n = self._block_periods()
        now = time.monotonic()
        late = now - self.clock.due(n)
        skipped = self.clock.take(now, n)
        if skipped:  # the process did not run for a long time: those periods are lost
            self.counters['skipped_periods'] += skipped
            self.counters['deadline_misses'] += skipped
            self.get_logger().warning(f'{skipped} periods skipped (the process did not run '
                                      f'for {skipped * self.periods.period:.3f} s)')
        self.jitter.add(max(0.0, late) if not skipped else 0.0)
        # what came meanwhile, a bounded amount per period: a burst is spread over the next
        # blocks (it came a lookahead ahead), not paid for in one
        self._cmd_sub.poll(POLL_COMMANDS * n)
        self._ref_sub.poll(POLL_REFERENCES * n)
        is_late = late > 0.5 * self.periods.period and not skipped
        for _ in range(n):
            if self._announced < self.stage.k:
                self._announce()
            complete = self._step()
            if is_late:
                self.counters['late_periods'] += 1
            if is_late or not complete:
                self.counters['deadline_misses'] += 1
            if self.finished:
                break

    def _flush_out(self) -> None:
        """Publish the sample blocks gathered (state first)."""
        publish_blocks(((self._state_out, self._state_pub),
                        (self._applied_out, self._applied_pub),
                        (self._fb_out, self._fb_pub)))

    def _gate_open(self) -> bool:
        ready = self._state_pub.get_subscription_count() >= self.cfg.start_subscribers
        inputs = self._input_publishers()
        for topic, count in self.cfg.start_counts:
            # its own inputs: publishers matched to the plant's readers (the graph view can
            # show a writer seconds before the reader is matched with it); others: the graph
            have = (inputs[topic] if topic in inputs
                    else self.count_subscribers(self.resolve_topic_name(topic)))
            ready = ready and have >= count
        if not ready:
            self._gate_since = None
            return False
        now = time.monotonic()
        if self._gate_since is None:
            self._gate_since = now
        return now - self._gate_since >= self.cfg.start_delay

    def _input_publishers(self) -> dict[str, int]:
        """Publishers matched to the plant's own ``command`` and ``reference`` readers."""
        return {'command': self._cmd_sub.get_publisher_count(),
                'reference_publishers': self._ref_sub.get_publisher_count()}

    def _on_timer(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self._gate_open():
                self._start()
            return
        if not self.lockstep:
            if not self.clock.running:  # the first inputs travel the graph once
                self._cmd_sub.poll()
                self._ref_sub.poll()
                if (self._complete(0) and len(self._ff) >= self._start_queue) or \
                        time.monotonic() - self._t_start >= self.cfg.start_lead:
                    self._start_clock()
            return
        if self.lockstep and time.monotonic() - self._wait_since > self.cfg.lockstep_timeout:
            self.counters['lockstep_faults'] += 1
            self.get_logger().warning(
                f'no inputs for t_k = {self.periods.t(self.stage.k):.6f} s within '
                f'{self.cfg.lockstep_timeout:g} s: holding the last command')
            self._advance()

    def _start(self) -> None:
        self.started = True
        self._t_start = time.monotonic()
        self._mono_offset = time.monotonic() - time.time()  # system -> monotonic clock [s]
        self.get_logger().info('period 0')
        self._announce()
        publish_blocks(((self._state_out, self._state_pub),))  # period 0 out now: it starts
        # the graph's time line, and the fast loop waits for the commands that follow it

    def _start_clock(self) -> None:
        """Realtime: period 0's inputs are queued (or ``start_lead`` has passed): the fast
        loop starts, period 0 due now."""
        self.get_logger().info(f'fast loop starts, {len(self._ff)} commands queued')
        self._timer.cancel()  # the fast loop keeps time from here on
        self.clock.start(time.monotonic())

    def prepare(self) -> None:
        """Realtime, on the fast loop's thread when it starts (``runner.spin``)."""
        self.realtime_setup = realtime_setup(self.cfg.rt_priority, self.cfg.rt_cpu)
        self.get_logger().info(f'fast loop: {self.realtime_setup}')

    def prepare_executor(self) -> None:
        """Runs once on the executor's thread (``runner.spin``): realtime, SCHED_FIFO below
        the loop where the process may (``realtime.executor_setup``). Lockstep: normal
        scheduling (no deadline to keep; on SCHED_FIFO the plant's work starved the
        recorder, which nothing waits for)."""
        self.executor_setup = executor_setup(0 if self.lockstep else self.cfg.rt_priority)
        self.get_logger().info(self.executor_setup)

    def _safe_command(self) -> np.ndarray:
        """Watchdog safe state: the last applied command, or it moved toward 0 V."""
        last = self.stage.last_command
        if self.cfg.watchdog_action == 'hold':
            return last
        step = self.cfg.watchdog_ramp_slew * self.cfg.stage.command_period
        return np.sign(last) * np.maximum(np.abs(last) - step, 0.0)

    def health(self):
        """Mode, plant time, real-time factor, the stage's refusals."""
        c, g = self.stage.counters, self.stage.guard.counters  # the stage's, as of now
        self.counters.update(dac_clips=c.dac_clips, adc_clips=c.adc_clips,
                             guard_voltage_clips=g.voltage_clips,
                             guard_slew_clips=g.slew_clips,
                             clipped_commands=c.dac_clips + g.clips)
        extra = dict(mode=self.cfg.mode, period_index=self.stage.k,
                     plant_time_s=f'{self.stage.time:.6f}', started=self.started,
                     finished=self.finished, watchdog_active=self.watchdog_active,
                     servo_enabled=self.cfg.servo_enabled,
                     guard_limits=(f'[{self.stage.guard.limits.u_min:g}, '
                                   f'{self.stage.guard.limits.u_max:g}] V, '
                                   f'{self.stage.guard.limits.max_slew:g} V/s'),
                     stage_refused_commands=self.stage.counters.refused_commands,
                     queued_commands=len(self._ff), queued_references=len(self._ref),
                     **{f'matched_publishers.{t}': n
                        for t, n in self._input_publishers().items()})
        if self.started:
            end = self._t_end if self.finished else time.monotonic()
            extra['run_wall_time_s'] = f'{end - self._t_start:.6f}'
            if self.lockstep:
                extra['lockstep_ack_wait_s'] = f'{self._ack_wait_s:.6f}'
            else:
                # periods stepped per period of wall time, this report's window
                extra['realtime_factor'] = f'{self.rate_hz * self.periods.period:.4f}'
                wall = self.clock.wall_periods(end)
                extra['realtime_factor_run'] = (f'{self.stage.k / wall:.4f}' if wall > 0
                                                else 'nan')
                extra['realtime_setup'] = f'{self.realtime_setup}; {self.executor_setup}'
                extra['max_late_ms'] = f'{1e3 * self.clock.counters.max_late_s:.3f}'
                extra['block_periods'] = self.cfg.rt_block
        extra.update(self.lead.summary('command_lead'))
        extra.update(self.jitter.summary('period_jitter'))
        if self.watchdog_active:
            return 2, 'watchdog: no commands, safe state', extra
        level = 1 if self.counters['lockstep_faults'] else 0
        return level, ('lockstep faults' if level else 'ok'), extra


def main(args=None) -> int:
    """Run the ``dahl_plant`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('dahl_plant', DahlPlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
