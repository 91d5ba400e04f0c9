"""``dahl_plant``: the simulated two-axis stage (``DahlStage``) as a ROS node.

Per command period k (stamps t_k = k Ts, see ``piezo_msgs_py.node_base.Periods``)::

    publish /clock t_k (lockstep only), then state(t_k) = measure(), velocity, F_h
    wait for command(t_k) (u_ff, usually there already) and feedback_command(t_k) (u_fb)
    step(u_k = u_ff + u_fb) (hold over [t_k, t_k + Ts)); publish applied_command(t_k)

Commands of later periods are buffered by stamp (the feedforward runs ahead: it does not
depend on y_k). ``feedback_input = false``: command alone, no feedback_command.
Timing in /diagnostics (whole run): ``latency_*_us`` from publishing state(t_k) to holding
every input of period k (the graph's critical path plant -> adaptive_dither_pid -> plant),
``period_jitter_*_us`` (realtime) |tick interval - Ts|, ``skipped_periods`` (realtime) periods
whose tick the timer dropped because the process did not run for a whole period (the stage
time falls behind the wall clock by as many).

Modes (read-only parameter ``mode``):

- ``realtime``: a steady-clock timer at the command rate. Tick k+1 applies command(t_k) (+
  feedback_command(t_k)) if it has arrived; otherwise it counts a deadline miss and applies
  the latest complete command (hold). Simulated time advances one period per tick.
- ``lockstep``: the plant advances as soon as command(t_k) arrives, so the graph runs as fast
  as it can compute; it is the graph's clock (/clock). If no command for t_k arrives within
  ``lockstep_timeout`` of wall time, that is a counted fault and the latest command is held.

Safety (issue 5): every command passes ``piezo_msgs_py.validation.check_command`` (names,
lengths, finite, stamp not beyond ``STAMP_AHEAD_S`` in the future; refused ones are counted and
the last accepted command is held), then the stage's always-on ``CommandGuard`` (live
parameters ``safety.u_min``, ``safety.u_max``, ``safety.max_slew``, never wider than the
hardware). Realtime watchdog: after ``watchdog.timeout_periods`` consecutive periods whose
command did not arrive in time (each also a deadline miss; until then the last command is
held) the plant enters its safe state (``watchdog.action``: hold the last command, or ramp it
to 0 V at ``watchdog.ramp_slew``), counts ``watchdog_trips`` and reports ``watchdog_active``;
the next period whose command is complete ends it. Only complete commands count: a graph whose
feedforward died while the PID still sends ``feedback_command`` trips too. Lockstep keeps
waiting for commands as before (``lockstep_timeout``).

Inputs: in lockstep ``command`` and ``feedback_command`` wake the plant (a completed period
advances at once); in realtime the plant takes whatever arrived at each period boundary (one
poll, no wake-up per message; the latency is measured from the middleware's receive time).

Both modes wait before period 0 until ``start_subscribers`` subscriptions to ``state`` are
matched, the plant's own ``command`` / ``feedback_command`` readers are matched with
``start.command`` / ``start.feedback_command`` publishers (reported as
``matched_publishers.<topic>``: the graph can list a writer seconds before the reader is
matched with it, and a plant started then would sit in its watchdog's safe state) and the
graph shows the ``start.<topic>`` subscriptions of the other topics (so every node, and a
recorder, hears period 0), plus ``start_delay`` seconds for the rest of discovery.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.clock import Clock, ClockType

from piezo_msgs_py import topics as tp
from piezo_msgs_py.node_base import (GraphNode, Histogram, joint_state_bytes, Periods, run_node)
from piezo_msgs_py.params import ParameterSet, ParamSpec
from piezo_msgs_py.validation import check_command, check_feedback, STAMP_AHEAD_S

from .model import PROFILES
from .parameters import build_plant_config, plant_specs, PlantConfig
from .stage import DahlStage

APPLIED_BURST = 5
"""applied_command goes out in bursts of this many periods (its subscribers, recorders, wake
once per burst); the last, incomplete one when the run finishes."""
WATCHDOG_PERIOD = 0.01
"""Lockstep: how often the start gate and the timeout are checked [s]."""


class DahlPlantNode(GraphNode):
    """The plant: ``state`` and ``applied_command`` out, ``command`` in, /clock in lockstep."""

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
        self.periods = Periods(cfg.stage.command_period)
        self.lockstep = cfg.mode == 'lockstep'
        self.expire_inputs(not self.lockstep)  # commands published > 0.5 s ago: a backlog
        self.counters.update(lockstep_faults=0, stale_commands=0, skipped_periods=0,
                             dac_clips=0, adc_clips=0,
                             guard_voltage_clips=0, guard_slew_clips=0, watchdog_trips=0)
        self._ahead = max(10, int(STAMP_AHEAD_S / cfg.stage.command_period))
        self._missing = 0  # consecutive realtime periods without their command
        self.watchdog_active = False
        self._state_pub = self.topic_pub(tp.STATE)
        self._applied_pub = self.topic_pub(tp.APPLIED_COMMAND)
        self._clock_pub = self.topic_pub(tp.CLOCK) if self.lockstep else None
        # lockstep: commands wake the plant (it advances when one completes a period);
        # realtime: the plant takes them at each period boundary, as a DAC samples its input
        sub = (self.topic_sub if self.lockstep
               else lambda topic, cb: self.polled_sub(topic, cb, receive_time=True))
        self._cmd_sub = sub(tp.COMMAND, self._on_command)
        self._fb_sub = (sub(tp.FEEDBACK_COMMAND, self._on_feedback)
                        if cfg.feedback_input else None)
        self._ff: dict[int, np.ndarray] = {}  # command (u_ff) by period
        self._fb: dict[int, np.ndarray] = {}  # feedback_command (u_fb) by period
        self.latency = Histogram()
        self._applied_out: list[bytes] = []  # applied_command messages not yet published
        self._state_times = np.zeros(64)  # system time state(t_k) went out [s], by k mod 64
        self.jitter = Histogram()
        self.started = False
        self.finished = False
        self._gate_since: float | None = None
        self._latest: np.ndarray | None = None
        self._latest_k = -1
        self._wait_since = 0.0
        self._last_tick: float | None = None
        self.max_tick_gap = 0.0
        self._t_start = self._t_end = 0.0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = cfg.stage.command_period if not self.lockstep else WATCHDOG_PERIOD
        self._timer = self.create_timer(period, self._on_timer, clock=steady)
        self.get_logger().info(
            f'{cfg.mode} plant, profile {profile}, Ts = {cfg.stage.command_period:g} s; '
            f'waiting for {cfg.start_subscribers} state subscriber(s)')

    # parameters -------------------------------------------------------------------------

    def _apply(self, cfg: PlantConfig, changed: set[str]) -> None:
        self.cfg = cfg  # live: lockstep_timeout, safety.*, watchdog.*; the rest is read-only
        self._set_guard(cfg)

    def _set_guard(self, cfg: PlantConfig) -> None:
        try:
            self.stage.guard.narrow_to(cfg.guard)
        except ValueError as exc:  # empty intersection with this stage's DAC range
            self.get_logger().error(f'guard limits kept: {exc}')

    # period cycle -----------------------------------------------------------------------

    def _publish_period(self) -> None:
        """Sample the sensor and announce period k (/clock, then state)."""
        k = self.stage.k
        stamp = self.periods.stamp(k)
        if self._clock_pub is not None:
            self._clock_pub.publish(tp.message_type(tp.CLOCK)(clock=stamp))
        y = self.stage.measure()
        msg = joint_state_bytes(stamp, y, self.stage.velocity, self.stage.hysteresis_force())
        self._wait_since = time.monotonic()
        self._state_times[k % 64] = time.time()
        self._state_pub.publish(msg)

    def _advance(self, u) -> None:
        """Hold ``u`` over the current period, publish what was applied, announce the next."""
        k = self.stage.k
        applied = self.stage.step(u)
        c, g = self.stage.counters, self.stage.guard.counters
        self.counters.update(dac_clips=c.dac_clips, adc_clips=c.adc_clips,
                             guard_voltage_clips=g.voltage_clips,
                             guard_slew_clips=g.slew_clips,
                             clipped_commands=c.dac_clips + g.clips)
        self._applied_out.append(joint_state_bytes(self.periods.stamp(k), effort=applied))
        self.periods_done.tick()
        if self.cfg.max_steps and self.stage.k >= self.cfg.max_steps:
            self._flush_applied()
            self.finished = True
            self._t_end = time.monotonic()
            self.get_logger().info(f'finished after {self.stage.k} periods')
            self.publish_diagnostics()  # the final counters, at once
            return
        self._publish_period()
        if len(self._applied_out) >= APPLIED_BURST:  # after state: off the critical path
            self._flush_applied()

    def _flush_applied(self) -> None:
        out, self._applied_out = self._applied_out, []
        for raw in out:
            self._applied_pub.publish(raw)

    def _held(self) -> np.ndarray:
        return self._latest if self._latest is not None else self.stage.last_command

    def _complete(self, k: int) -> bool:
        """Every input of period k is there."""
        return k in self._ff and (self._fb_sub is None or k in self._fb)

    def _take_period(self) -> np.ndarray:
        """The command of the current period: u_ff + u_fb if complete (it becomes the held
        command), else the held one; drops the inputs of this and earlier periods."""
        k = self.stage.k
        if self._complete(k):
            u = self._ff[k] + self._fb[k] if self._fb_sub is not None else self._ff[k]
            self._latest, self._latest_k = u, k
        else:
            u = self._held()
        for store in (self._ff, self._fb):
            for j in [j for j in store if j <= k]:
                del store[j]
        return u

    def _input(self, store: dict, k: int, u: np.ndarray) -> None:
        """A command part of period k arrived (lockstep: advance when complete)."""
        store[k] = u
        if self.lockstep and k == self.stage.k and self._complete(k):
            self._advance(self._take_period())

    def _on_feedback(self, msg, rx_ns: int | None = None) -> None:
        self._command_in(msg, 'feedback_command', self._fb, rx_ns)

    def _on_command(self, msg, rx_ns: int | None = None) -> None:
        self._command_in(msg, 'command', None, rx_ns)

    def _command_in(self, msg, topic: str, store: dict | None, rx_ns: int | None) -> None:
        """A command part arrived (``rx_ns``: when the middleware received it, polled)."""
        u, reason = (check_command if store is None else check_feedback)(msg)
        if reason:
            self.refuse(topic, reason)
            return
        k = self.periods.index(msg.header.stamp)
        if (store is not None or self._fb_sub is None) and 0 <= self.stage.k - k < 64:
            now = time.time() if rx_ns is None else rx_ns * 1e-9
            self.latency.add(now - self._state_times[k % 64])  # late ones too
        if not self.started or self.finished or k < self.stage.k:
            self.counters['stale_commands'] += 1
            return
        if k > self.stage.k + self._ahead:
            self.refuse(topic, f'stamp period {k} beyond {self._ahead} periods ahead of '
                        f'the plant ({self.stage.k})')
            return
        self._input(self._ff if store is None else store, k, u)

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
        """Publishers matched to the plant's own ``command`` (and ``feedback_command``)
        readers."""
        out = {'command': self._cmd_sub.get_publisher_count()}
        out['feedback_command'] = (self._fb_sub.get_publisher_count()
                                   if self._fb_sub is not None else 0)
        return out

    def _on_timer(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self._gate_open():
                self.started = True
                self._t_start = time.monotonic()
                self.get_logger().info('period 0')
                self._publish_period()
            return
        if self.lockstep:
            if time.monotonic() - self._wait_since > self.cfg.lockstep_timeout:
                self.counters['lockstep_faults'] += 1
                self.get_logger().warning(
                    f'no command for t_k = {self.periods.t(self.stage.k):.6f} s within '
                    f'{self.cfg.lockstep_timeout:g} s: holding the last command')
                self._advance(self._take_period())
            return
        now = time.monotonic()
        if self._last_tick is not None:
            gap = now - self._last_tick
            self.max_tick_gap = max(self.max_tick_gap, gap)
            self.jitter.add(abs(gap - self.cfg.stage.command_period))
        self._last_tick = now
        self._cmd_sub.poll()  # every command part that came during the period
        if self._fb_sub is not None:
            self._fb_sub.poll()
        if self._complete(self.stage.k):
            self._missing = 0
            if self.watchdog_active:
                self.watchdog_active = False
                self.get_logger().info('commands are back: watchdog released')
            self._advance(self._take_period())
            return
        self.counters['deadline_misses'] += 1
        self._missing += 1
        if self._missing > self.cfg.watchdog_periods:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.counters['watchdog_trips'] += 1
                self.get_logger().warning(
                    f'watchdog: no command for {self._missing - 1} periods: safe state '
                    f'({self.cfg.watchdog_action})')
            self._take_period()  # drops what came for this period (incomplete)
            self._advance(self._safe_command())
            return
        self._advance(self._take_period())

    def _safe_command(self) -> np.ndarray:
        """Watchdog safe state: the last applied command, or it moved toward 0 V."""
        last = self.stage.last_command
        if self.cfg.watchdog_action == 'hold':
            return last
        step = self.cfg.watchdog_ramp_slew * self.cfg.stage.command_period
        safe = np.sign(last) * np.maximum(np.abs(last) - step, 0.0)
        self._latest = safe  # when commands stop for good, the ramp is what is held
        return safe

    def health(self):
        """Mode, plant time and the stage's refusals."""
        extra = dict(mode=self.cfg.mode, period_index=self.stage.k,
                     plant_time_s=f'{self.stage.time:.6f}', started=self.started,
                     finished=self.finished, watchdog_active=self.watchdog_active,
                     guard_limits=(f'[{self.stage.guard.limits.u_min:g}, '
                                   f'{self.stage.guard.limits.u_max:g}] V, '
                                   f'{self.stage.guard.limits.max_slew:g} V/s'),
                     stage_refused_commands=self.stage.counters.refused_commands,
                     max_tick_gap_ms=f'{1e3 * self.max_tick_gap:.3f}',
                     **{f'matched_publishers.{t}': n
                        for t, n in self._input_publishers().items()})
        if self.started:
            end = self._t_end if self.finished else time.monotonic()
            extra['run_wall_time_s'] = f'{end - self._t_start:.6f}'
            if not self.lockstep:  # ticks the timer dropped (rcl skips missed periods):
                # wall-clock periods since period 0 that were not stepped (derived here, not
                # counted in the period)
                self.counters['skipped_periods'] = max(
                    0, int((end - self._t_start) / self.cfg.stage.command_period)
                    - self.stage.k)
        extra.update(self.latency.summary('latency'))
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
