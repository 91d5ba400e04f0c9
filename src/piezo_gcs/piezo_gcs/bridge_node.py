"""``gcs_bridge``: a GCS controller (or ``gcs_emulator``) as the graph's stage.

The same contract as ``dahl_plant``: ``command`` (u_ff) and ``reference`` (r) in, stamped
for future periods; ``state``, ``applied_command`` and ``feedback_command`` out, stamped
t_k = k Ts; ``servo.*``, ``safety.*``, ``watchdog.*``, the start gate and ``/diagnostics``.
What differs is where the fast loop runs: in the controller, at its own servo cycle. The
bridge feeds it ahead and reads it back in blocks (``piezo_gcs.stream``)::

    every device.block_periods periods (its own thread):
        take the inputs that came (one poll)
        k = the period the controller outputs now (WGI?)
        write every period whose inputs are in (as far as they reach, at least up to
            k + device.write_ahead): servo on, the targets r and the feedforward
            guard(u_ff); servo off, guard(u_ff)                      (WAV, one ERR?)
        read the recorder's new points (DRR?): publish state, applied_command and
            feedback_command of each of their periods

Voltage and slew limits are the bridge's own ``CommandGuard`` (``safety.*``) before the
wire, never only the controller's. A period whose inputs are not queued when it must be
written (``device.write_ahead`` periods before its output) is an input miss (its
feedforward held, the last target kept); after ``watchdog.timeout_periods`` of them the
feedforward goes to its safe state (hold, or a ramp to 0 V; with the servo on the
controller keeps the last target). State comes back a block or two after its period (the
recorder read in blocks): the graph's consumers work ahead, so that delay costs nothing.
Written ahead as far as the inputs reach (about the trajectory's lookahead), the controller
rides out a stall of the bridge process as long as that lead.

Faults: a controller that does not answer at start is tried again with a doubling wait
(``device.retry_min`` .. ``device.retry_max``); a lost connection, a reply slower than
``device.reply_timeout``, a garbled or truncated reply or a refused command drops the
connection (counted, the reason in ``last_fault``) and the bridge connects again. If the
controller still streams (back within the write-ahead), the stream goes on; otherwise (it
went to its safe state after the host went silent, or it restarted) the bridge reports its
error code (``last_device_error``: number and meaning; ``device_error_codes``: every code
so far, with its count) and starts a new stream after the current period and every period
published (a fault during that start: the next block tries again). Periods the controller
did not output as commanded are ``lost_periods`` (and deadline misses). A change of
``servo.enabled`` restarts the stream at the next block (the points change their unit);
gains go to the controller (``SPA``) at the next block.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.clock import Clock, ClockType

from piezo_msgs_py import topics as tp
from piezo_msgs_py.graph_node import GraphNode
from piezo_msgs_py.packing import publish_blocks, sample_block_bytes, SampleBlock
from piezo_msgs_py.params import ParameterSet
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.realtime import executor_setup, realtime_setup
from piezo_msgs_py.runner import run_node
from piezo_msgs_py.stats import Histogram
from piezo_msgs_py.validation import check_command, check_reference, reference_rows
from piezo_stage_sim.safety import CommandGuard, GuardLimits

from .client import GcsClient, GcsTimeout
from .parameters import bridge_specs, BridgeConfig, build_bridge_config
from .protocol import error_text, GcsError, ProtocolError
from .stream import ControllerStream

FAULTS = (OSError, ConnectionError, GcsTimeout, ProtocolError, GcsError)
"""What drops the connection (and is counted)."""
GATE_PERIOD = 0.01
UNDERRUN = 210
"""The controller's code for a wave point output before the host's write reached it."""


class GcsBridgeNode(GraphNode):
    """The stage contract over a GCS controller (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('gcs_bridge', **kwargs)
        self.params = ParameterSet(self, bridge_specs(), build_bridge_config, self._apply)
        cfg: BridgeConfig = self.params.config
        self.cfg = cfg
        self.periods = Periods(cfg.period)
        self.guard = CommandGuard(cfg.hardware, cfg.guard)
        self.client = GcsClient(cfg.host, cfg.port, cfg.reply_timeout)
        self.stream = ControllerStream(self.client, cfg.stream)
        self.expire_inputs(True)
        self.counters.update(input_misses=0, lost_periods=0, watchdog_trips=0,
                             guard_voltage_clips=0, guard_slew_clips=0, target_clips=0,
                             connect_failures=0, connection_faults=0, reconnects=0,
                             streams=0, device_errors=0, stale_commands=0,
                             device_underruns=0)
        self._state_pub = self.topic_pub(tp.STATE)
        self._applied_pub = self.topic_pub(tp.APPLIED_COMMAND)
        self._fb_pub = self.topic_pub(tp.FEEDBACK_COMMAND)
        # a stale duplicate (every period it spans written already) is dropped unparsed
        self._cmd_sub = self.polled_sub(tp.COMMAND, self._on_command, skip=self._stale_input)
        self._ref_sub = self.polled_sub(tp.REFERENCE, self._on_reference,
                                        skip=self._stale_input)
        self._ff: dict[int, np.ndarray] = {}
        self._ref: dict[int, np.ndarray] = {}
        self._u_ff = np.zeros(2)  # the last complete feedforward (held on a miss)
        self._r_last: np.ndarray | None = None
        self._missing = 0
        self.watchdog_active = False
        self.k = 0  # the period the controller outputs (last known)
        self._k_time = time.monotonic()  # when self.k was known
        self._announced = -1  # last period whose state is out
        self._published = -1  # last period whose recorder point is out
        # period 0 announced; a stream running; none started yet (the first starts at 0)
        self.gate_open = self.started = self.streaming = self.finished = False
        self._first_stream = True
        self._gate_since: float | None = None
        self._t_start = self._retry_at = 0.0
        self._backoff = cfg.retry_min
        self._new_gains = self._restream = False
        self.last_fault = self.last_device_error = ''
        self.device_codes: dict[int, int] = {}  # every error code the controller gave: count
        self.device = None  # DeviceInfo once connected
        self.write_lead = Histogram(limit=10.0, resolution=1e-3)  # s written ahead, per block
        self.block_time = Histogram(limit=1.0, resolution=1e-5)  # wall time of a block [s]
        # from one streaming block's start to the next [s]: over write_ahead - block_periods
        # periods, the controller outputs points before they are written (an underrun)
        self.block_gap = Histogram(limit=1.0, resolution=1e-5)
        self._block_t0: float | None = None
        self._block_s = cfg.block_periods * cfg.period
        self._next = time.monotonic()
        self.fast_loop, self.spin_tail = self, 0.0
        self.realtime_setup = self.executor_setup = ''
        self._timer = self.create_timer(GATE_PERIOD, self._on_timer,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'GCS bridge to {cfg.host}:{cfg.port}, Ts = {cfg.period:g} s, servo '
            f'{"on" if cfg.servo_enabled else "off"}, writing at least {cfg.stream.write_ahead} '
            f'periods ahead in blocks of {cfg.block_periods}')

    # parameters ---------------------------------------------------------------------------

    def _apply(self, cfg: BridgeConfig, changed: set[str]) -> None:
        old = self.cfg
        self.cfg = cfg
        self.guard.narrow_to(cfg.guard)
        self.client.timeout = cfg.reply_timeout
        if cfg.servo != old.servo:
            self._new_gains = True
        if cfg.servo_enabled != old.servo_enabled:
            self._restream = True

    # inputs -------------------------------------------------------------------------------

    def _on_command(self, msg) -> bool:
        u, reason = check_command(msg)
        if reason:
            self.refuse('command', reason)
            return False
        k = self.periods.index(msg.header.stamp)
        if not self._admit('command', k):
            return False
        self._ff[k] = u
        return True

    def _on_reference(self, msg) -> bool:
        arrays, reason = check_reference(msg, period=self.periods.period)
        if reason:
            self.refuse('reference', reason)
            return False
        k = self.periods.index(msg.header.stamp)
        if not self._admit('reference', k):
            return False
        floor = self.stream.written + 1 if self.streaming else 0
        for m, (r, _, _) in reference_rows(arrays):
            if k + m >= floor:
                self._ref[k + m] = r[0]
        return True

    def _stale_input(self, stamp_ns: int, periods: int) -> bool:
        k = self.periods.index_ns(stamp_ns)
        return self.streaming and k + periods - 1 <= self.stream.written

    def _admit(self, topic: str, k: int) -> bool:
        if not self.started or self.finished:
            self.counters['stale_commands'] += 1
            return False
        ahead = self._now_period() + int(2.0 / self.periods.period)
        if k > ahead:
            self.refuse(topic, f'stamp period {k} more than 2 s ahead of the stage '
                        f'({self._now_period()})')
            return False
        if topic == 'command' and self.streaming and k <= self.stream.written:
            self.counters['stale_commands'] += 1  # a sample written already (a block's
            return False  # whole, stale.command: dropped unparsed, _stale_input)
        return True

    def _now_period(self) -> int:
        """The period the controller outputs now, from the last one known and the time since."""
        return self.k + int((time.monotonic() - self._k_time) / self.periods.period)

    # the start gate (executor thread) ----------------------------------------------------

    def _on_timer(self) -> None:
        if self.gate_open or self.finished:
            return
        ready = self._state_pub.get_subscription_count() >= self.cfg.start_subscribers
        own = {'command': self._cmd_sub.get_publisher_count(),
               'reference_publishers': self._ref_sub.get_publisher_count()}
        for topic, count in self.cfg.start_counts:
            have = own[topic] if topic in own else self.count_subscribers(
                self.resolve_topic_name(topic))
            ready = ready and have >= count
        if not ready:
            self._gate_since = None
            return
        if self._gate_since is None:
            self._gate_since = time.monotonic()
        if time.monotonic() - self._gate_since >= self.cfg.start_delay:
            self.gate_open = True
            self._timer.cancel()

    # the block loop (its own thread: runner.spin) ----------------------------------------

    def due(self) -> float | None:
        return None if self.finished else self._next

    def prepare(self) -> None:
        """Runs once on the loop's thread: SCHED_FIFO and a CPU where the process may
        (``realtime.*``): the controller keeps time, but this loop must come back within the
        write-ahead however busy the machine is."""
        self.realtime_setup = realtime_setup(self.cfg.rt_priority, self.cfg.rt_cpu)
        self.get_logger().info(f'block loop: {self.realtime_setup}')

    def prepare_executor(self) -> None:
        """Runs once on the executor's thread (``runner.spin``): SCHED_FIFO below the loop
        where the process may (``realtime.executor_setup``)."""
        self.executor_setup = executor_setup(self.cfg.rt_priority)
        self.get_logger().info(self.executor_setup)

    def step(self) -> None:
        t0 = time.monotonic()
        self._next = max(self._next + self._block_s, t0 - self._block_s)
        try:
            if not self.client.connected:
                if t0 >= self._retry_at:
                    self._connect()
                return
            if not self.started:
                if self.gate_open:
                    self._announce_first()
                return
            self._take_inputs()
            if not self.streaming:
                if not self._first_stream:  # a new stream a fault or a reconnect left due
                    self._start_stream(self._restart_period())
                elif self._complete_until(self.cfg.stream.write_ahead - 1) or \
                        t0 - self._t_start >= self.cfg.start_lead:
                    self._start_stream(0)
                return
            self._block()
        except FAULTS as exc:
            self._fault(exc)
        finally:
            if self.client.connected and self.streaming:
                self.block_time.add(time.monotonic() - t0)
                if self._block_t0 is not None:
                    self.block_gap.add(t0 - self._block_t0)
                self._block_t0 = t0
            else:
                self._block_t0 = None

    def _connect(self) -> None:
        """Open and configure the controller; on failure wait and try again (backoff)."""
        try:
            info = self.stream.open()
        except FAULTS as exc:
            self.client.close()
            self.counters['connect_failures'] += 1
            self.last_fault = f'connect: {exc}'
            self.get_logger().warning(
                f'controller {self.cfg.host}:{self.cfg.port} not reachable ({exc}); trying '
                f'again in {self._backoff:g} s', throttle_duration_sec=5.0)
            self._retry_at = time.monotonic() + self._backoff
            self._backoff = min(2.0 * self._backoff, self.cfg.retry_max)
            return
        self._backoff = self.cfg.retry_min
        self.device = info
        if info.pending_error:
            self._device_error(info.pending_error)
        hw = GuardLimits(max(self.cfg.hardware.u_min, *info.u_min),
                         min(self.cfg.hardware.u_max, *info.u_max), self.cfg.hardware.max_slew)
        if (hw.u_min, hw.u_max) != (self.guard.hardware.u_min, self.guard.hardware.u_max):
            self.get_logger().info(f'guard range narrowed to the controller: '
                                   f'[{hw.u_min:g}, {hw.u_max:g}] V')
            self.guard.hardware = hw
            self.guard.narrow_to(self.cfg.guard)
        self.get_logger().info(f'connected: {info.idn}, servo cycle {info.cycle_s * 1e6:g} us')
        self.counters['reconnects'] += int(self.started)
        if self.streaming and self._still_streaming():
            self.get_logger().info(f'stream goes on from period {self.k}')
            return
        # it stopped (its safe state) or restarted: the next block starts a new stream (step)
        self.streaming = False

    def _still_streaming(self) -> bool:
        """After a reconnect: is the controller still outputting this stream's points?"""
        if not self.stream.generators_running():
            return False
        k = self.stream.output_period()
        if k < self.k or self.client.error():
            return False
        if k > self.stream.written:
            return False  # it underran (output before we wrote them): those are not ours
        self._set_now(k)
        self.stream.written = k  # rewrite everything not yet output
        return True

    def _announce_first(self) -> None:
        """Period 0's state: the controller's position before the stream starts."""
        ax = self.cfg.stream.axes
        pos = self.client.axes('POS?', ax)
        y = np.array([pos[ax[0]], pos[ax[1]]]) * 1e-6
        self._state_pub.publish(sample_block_bytes(self.periods.stamp(0), y))
        self._announced = 0
        self.started = True
        self._t_start = time.monotonic()
        self._set_now(0)
        self.get_logger().info('period 0')

    def _restart_period(self) -> int:
        """A later stream's first period: after the controller's now and every period
        published (one before would publish nothing until it passed them)."""
        return max(self._now_period(), self._published) + 1

    def _start_stream(self, k0: int) -> None:
        """Configure the controller and start a stream whose first point is period k0 (a
        fault on the way leaves the next block to start one: :meth:`_restart_period`)."""
        if k0 > 0:  # periods between the last one recorded and this stream: not output
            lost = max(0, k0 - 1 - self._published)
            self.counters['lost_periods'] += lost
            self.counters['deadline_misses'] += lost
        self._published = max(self._published, k0 - 1)  # counted once, whatever comes
        self.stream.configure(self.cfg.servo_enabled, self._gains())
        self._new_gains = self._restream = False
        self.stream.prepare(k0)
        self.guard.reset(self.guard.last)
        self._write_until(k0 + self.cfg.stream.write_ahead)
        self.stream.start()
        self._first_stream = False
        self.streaming = True
        self.counters['streams'] += 1
        self._set_now(k0)
        self.get_logger().info(f'stream {self.counters["streams"]} starts at period {k0}, '
                               f'{len(self._ff)} commands queued')

    def _gains(self) -> dict[str, float]:
        g = self.cfg.servo
        return dict(k_p=g.k_p, k_i=g.k_i, k_d=g.k_d, tau_d=g.tau_d, u_min=g.u_min,
                    u_max=g.u_max)

    def _block(self) -> None:
        if self._restream:  # servo on <-> off: the points' unit changes, a new stream
            self.stream.stop()
            self._publish(*self.stream.recorded())
            self.streaming = False
            if not self.finished:
                self._start_stream(self._restart_period())
            return
        if self._new_gains:
            self.stream.set_gains(self._gains())
            self._new_gains = False
        k, recorded = self.stream.status()
        self._set_now(k)
        self.write_lead.add(max(0, self.stream.written - k) * self.periods.period)
        self._output_until(k)
        k0, base, ff = self._rows_until(self._write_target(k))
        code, k_rec, rows = self.stream.exchange(k0, base, ff, recorded)
        self._publish(k_rec, rows)
        if code:
            self._on_device_code(code)

    def _output_until(self, k: int) -> None:
        """The controller output periods up to k (``WGI?``, its recorder): any after the last
        written were not ours (an underrun, then its safe state): lost, counted once. The
        recorder runs on after a safe state, where WGI? stops: k is also the newest now."""
        if k > self.k:
            self._set_now(k)
        if self.cfg.max_steps:
            k = min(k, self.cfg.max_steps - 1)
        if k > self.stream.written:
            self.counters['lost_periods'] += k - self.stream.written
            self.counters['deadline_misses'] += k - self.stream.written
            self.stream.written = k

    def _on_device_code(self, code: int) -> None:
        """An error code from the controller: reported; if its stream stopped (its safe
        state, a stop) before max_steps, a new one starts (:meth:`_restart_period`)."""
        self._device_error(code)
        if self.streaming and not self.finished and not self.stream.generators_running():
            self.get_logger().warning('the controller stopped streaming: a new stream')
            self._publish(*self.stream.recorded())
            self.streaming = False
            self._take_inputs()
            self._start_stream(self._restart_period())

    def _write_target(self, k: int) -> int:
        """The last period to write with the controller at k: every period whose inputs are
        in, as far as they reach without a gap (at most half the table ahead), and at least
        k + write_ahead, where a period still without its inputs is a miss. The controller
        then holds what the graph sent ahead, as the simulated stage's queue does, and rides
        out a stall of the bridge as long as the inputs' own lead; a miss is still judged
        only write_ahead periods before its output."""
        last = self.stream.written
        limit = k + self.cfg.stream.table_points // 2 - 1
        while last < limit and self._complete(last + 1):
            last += 1
        return max(last, k + self.cfg.stream.write_ahead)

    def _set_now(self, k: int) -> None:
        self.k, self._k_time = k, time.monotonic()

    def _take_inputs(self) -> None:
        self._cmd_sub.poll()
        self._ref_sub.poll()

    def _complete(self, k: int) -> bool:
        return k in self._ff and (not self.cfg.servo_enabled or k in self._ref)

    def _complete_until(self, k_last: int) -> bool:
        return all(self._complete(k) for k in range(0, k_last + 1))

    def _rows_until(self, k_last: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(k0, base, ff) of periods written + 1 .. k_last (inputs taken, misses held,
        guarded): servo on, base = targets [m] and ff = u_ff [V]; off, base = u_ff."""
        k0 = self.stream.written + 1
        if self.cfg.max_steps:
            k_last = min(k_last, self.cfg.max_steps + self.cfg.stream.write_ahead)
        n = max(0, k_last - k0 + 1)
        # inputs of periods output (or never written: an outage); the written ones not yet
        # output stay, for a rewrite after a reconnect or a new stream
        keep = min(k0, self.k + 1)
        for queue in (self._ff, self._ref):
            for old in [j for j in queue if j < keep]:
                del queue[old]
        base, ff = np.zeros((n, 2)), np.zeros((n, 2))
        closed = self.stream.closed_loop
        for i in range(n):
            u_ff, r = self._period_inputs(k0 + i)
            base[i] = r if closed else u_ff
            ff[i] = u_ff if closed else 0.0
        c = self.guard.counters
        self.counters.update(guard_voltage_clips=c.voltage_clips, guard_slew_clips=c.slew_clips,
                             clipped_commands=c.clips)
        return k0, base, ff

    def _write_until(self, k_last: int) -> None:
        """Write periods written + 1 .. k_last (the first points of a stream)."""
        code = self.stream.write(*self._rows_until(k_last))
        if code:
            self._on_device_code(code)

    def _period_inputs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(guarded u_ff [V], target [m]) of period k (its inputs stay queued until the
        controller output it: ``_rows_until``)."""
        if self._complete(k):
            self._u_ff = self._ff[k]
            self._missing = 0
            if self.watchdog_active:
                self.watchdog_active = False
                self.get_logger().info('commands are back: watchdog released')
        elif not (self.cfg.max_steps and k >= self.cfg.max_steps):
            self._missing += 1
            self.counters['input_misses'] += 1
            self.counters['deadline_misses'] += 1
            # as the plant says it: which input, how far the queues reach (late or none)
            self.get_logger().warning(
                f'period {k}: {"command" if k not in self._ff else "reference"} not there '
                f'when written (the controller at {self.k}; queued: {len(self._ff)} commands, '
                f'{len(self._ref)} references, up to {max(self._ff, default=None)} / '
                f'{max(self._ref, default=None)})', throttle_duration_sec=1.0)
        if k in self._ref:
            self._r_last = self._ref[k]
        u = self._u_ff
        if self._missing > self.cfg.watchdog_periods:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.counters['watchdog_trips'] += 1
                self.get_logger().warning(f'watchdog: no command for {self._missing - 1} '
                                          f'periods: safe state ({self.cfg.watchdog_action})')
            u = self._safe_command()
            self._u_ff = u
        r = self._r_last if self._r_last is not None else np.zeros(2)
        travel = self.device.travel_um if self.device else ((-np.inf, np.inf),) * 2
        lo, hi = (np.array([travel[0][j], travel[1][j]]) * 1e-6 for j in (0, 1))
        r_safe = np.clip(r, lo, hi)
        self.counters['target_clips'] += int(np.count_nonzero(r_safe != r))
        return self.guard.apply(u, self.periods.period), r_safe

    def _safe_command(self) -> np.ndarray:
        last = self.guard.last
        if self.cfg.watchdog_action == 'hold':
            return last.copy()
        step = self.cfg.watchdog_ramp_slew * self.periods.period
        return np.sign(last) * np.maximum(np.abs(last) - step, 0.0)

    def _publish(self, k0: int, rows: np.ndarray) -> None:
        """state, applied_command and feedback_command of the recorder's rows from period
        k0 on, one sample block each."""
        if len(rows):  # recorded past its points (WGI? read before a stall of this process)
            self._output_until(k0 + len(rows) - 1)
        state, applied, fb = SampleBlock(), SampleBlock(), SampleBlock()
        blocks = ((state, self._state_pub), (applied, self._applied_pub),
                  (fb, self._fb_pub))
        for i, row in enumerate(rows):
            if len(applied) >= tp.MAX_SAMPLE_POINTS:
                publish_blocks(blocks)
            k = k0 + i
            if k <= self._published:
                continue
            if self.cfg.max_steps and k >= self.cfg.max_steps:
                self._finish()
                break
            stamp = self.periods.stamp(k)
            if k > self._announced:
                state.add(stamp, row[0:2])
                self._announced = k
            applied.add(stamp, effort=row[2:4])
            fb.add(stamp, effort=row[4:6])
            self._published = k
            self.periods_done.tick()
        publish_blocks(blocks)

    def _finish(self) -> None:
        self.finished = True
        self.stream.stop()
        self.get_logger().info(f'finished after {self.cfg.max_steps} periods')
        self.publish_diagnostics()

    def _fault(self, exc: Exception) -> None:
        self.counters['connection_faults'] += 1
        self.last_fault = f'{type(exc).__name__}: {exc}'
        if isinstance(exc, GcsError):
            self._device_error(exc.code)
        self.get_logger().warning(f'controller fault: {self.last_fault}; connecting again',
                                  throttle_duration_sec=1.0)
        self.client.close()
        self._retry_at = time.monotonic() + self.cfg.retry_min

    def _device_error(self, code: int) -> None:
        self.counters['device_errors'] += 1
        if code == UNDERRUN:  # points reached it after their output time: held meanwhile
            self.counters['device_underruns'] += 1
            self.counters['deadline_misses'] += 1
        self.last_device_error = error_text(code)
        self.device_codes[code] = self.device_codes.get(code, 0) + 1
        self.get_logger().warning(f'controller error {self.last_device_error}')

    def health(self):
        extra = dict(mode='realtime', period_index=self._published + 1,
                     connected=self.client.connected, streaming=self.streaming,
                     started=self.started, finished=self.finished,
                     watchdog_active=self.watchdog_active,
                     servo_enabled=self.cfg.servo_enabled,
                     controller=f'{self.cfg.host}:{self.cfg.port}',
                     guard_limits=(f'[{self.guard.limits.u_min:g}, '
                                   f'{self.guard.limits.u_max:g}] V, '
                                   f'{self.guard.limits.max_slew:g} V/s'),
                     queued_commands=len(self._ff), queued_references=len(self._ref),
                     realtime_factor=f'{self.rate_hz * self.periods.period:.4f}',
                     realtime_setup=f'{self.realtime_setup}; {self.executor_setup}')
        if self.device is not None:
            extra.update(device=self.device.idn,
                         device_cycle_hz=f'{1.0 / self.device.cycle_s:g}')
        if self.last_fault:
            extra['last_fault'] = self.last_fault
        if self.last_device_error:
            extra['last_device_error'] = self.last_device_error
            # a later code (an underrun's 210) must not hide an earlier one
            extra['device_error_codes'] = '; '.join(
                f'{error_text(c)} (x{n})' for c, n in sorted(self.device_codes.items()))
        for name, h in (('write_lead', self.write_lead), ('block_time', self.block_time),
                        ('block_gap', self.block_gap), ('reply_time', self.client.reply_time)):
            extra.update(h.summary(name))
        if not self.client.connected:
            return 2, 'controller not connected', extra
        if self.watchdog_active:
            return 2, 'watchdog: no commands, safe state', extra
        return 0, 'ok', extra

    def destroy_node(self) -> None:
        """Stop the controller's generators (its outputs hold) and close the connection."""
        try:
            if self.client.connected and self.streaming:
                self.stream.stop()
        except FAULTS:
            pass
        self.client.close()
        super().destroy_node()


def main(args=None) -> int:
    """Run the ``gcs_bridge`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('gcs_bridge', GcsBridgeNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
