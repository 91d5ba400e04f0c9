"""``trajectory_generator``: the reference r, r', r'' of each command period, published ahead.

Driven by the plant's ``state`` stamps in both modes (reliable QoS, unlike the best-effort
/clock, so no period is skipped), taken by a poll every burst of periods of wall time
(one wake-up per poll, not per sample): on state(t_k), when fewer than ``lookahead`` minus
one burst (a quarter of it, at most ``topics.burst_periods``) periods ahead are out, it publishes
``reference`` for every period up to k + ``lookahead``
not yet published (at period 0: periods 0 .. lookahead) in one message: stamped with the first
period t_j, with 2B + 1 points at t_j, t_j + Ts/2, t_{j+1}, ..., t_{j+B} for its B periods
(start, middle and end of each; one period's end is the next one's start). One message per
burst instead of one per period: on this machine each DDS message costs more than the
numbers in it. The values are evaluated by the core trajectory object
(``trajectories.make_trajectory``) at the same float64 times as the batch loop. The reference
is a pure function of time, so publishing it ahead takes this node off the per-period critical
path (plant -> adaptive_dither_pid -> plant): its consumers buffer it by period.

``enabled = false`` holds the reference at its last position with zero rate and stops the
trajectory time; ``true`` resumes it where it stopped. Shape, amplitude, frequency, phase
and offset are live (the next period uses them; the trajectory time is kept, so a change of
frequency or amplitude may jump r). A change takes effect on the first period published after
it, i.e. ``lookahead`` periods after the plant's current one.
"""
from __future__ import annotations

import numpy as np

from piezo_controllers.parameters import (
    build_trajectory_config,
    TRAJECTORY_SPECS,
    TrajectoryConfig,
)
from piezo_controllers.trajectories import period_sample_times
from piezo_msgs_py import topics as tp
from piezo_msgs_py.graph_node import GraphNode
from piezo_msgs_py.packing import trajectory_bytes
from piezo_msgs_py.params import ParameterSet
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.runner import run_node
from piezo_msgs_py.validation import MAX_REFERENCE_PERIODS, StampWindow


class TrajectoryNode(GraphNode):
    """``state`` stamps in, ``reference`` out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory_generator', **kwargs)
        self.params = ParameterSet(self, TRAJECTORY_SPECS, build_trajectory_config,
                                   self._apply)
        self.cfg: TrajectoryConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.expire_inputs(self.cfg.mode == 'realtime')  # a restart's backlog is dropped
        if self.cfg.mode == 'realtime':  # on SCHED_FIFO below the stage (runner.spin)
            self.executor_priority = int(self.params.values['realtime.priority'])
        self.counters.update(duplicate_periods=0, paused_periods=0)
        self.last_k = -1
        self.published = -1  # last period whose reference is out
        self.paused = 0  # periods spent disabled: trajectory time = (k - paused) Ts
        self.hold: np.ndarray | None = None
        self.window = StampWindow.for_period(self.cfg.period,
                                             realtime=self.cfg.mode == 'realtime')
        self._pub = self.topic_pub(tp.REFERENCE)
        # state is polled (every lookahead/4 periods, at least every period): the node only
        # has to stay ahead of the plant, not to wake for each of its samples
        # (its consumers check a message in one go: about 13 us per period it carries)
        self._burst = max(1, min(self.cfg.lookahead // 4, tp.burst_periods(self.cfg.period)))
        # lockstep runs faster than real time: poll 4 times per burst of its wall time
        poll = self._burst if self.cfg.mode == 'realtime' else max(1, self._burst // 4)
        self._sub = self.polled_sub(tp.STATE, self._on_states, period=self.cfg.period * poll,
                                    rows=True)

    def _apply(self, cfg: TrajectoryConfig, changed: set[str]) -> None:
        self.cfg = cfg

    def _on_states(self, stamps: list[int], _positions) -> None:
        """A block's valid state samples (``validation.sample_rows``): the plant's periods."""
        for ns in stamps:
            self._on_period(self.periods.index_ns(ns))

    def _on_period(self, k: int) -> None:
        ok, reason, resync = self.window.check(k)
        if not ok:
            self.refuse('state', reason)
            return
        if resync:  # a restarted plant: follow its new time line
            self.log_time_line(k)
            self.last_k = self.published = -1
        if k <= self.last_k:
            self.counters['duplicate_periods'] += 1
            return
        self.last_k = k
        # in bursts of a quarter of the lookahead (at most burst_periods; one per poll): what
        # is out stays within a burst of the whole lookahead ahead of the plant
        if self.published - k < self.cfg.lookahead - self._burst:
            self._publish(range(max(self.published + 1, k), k + self.cfg.lookahead + 1))
            self.published = max(self.published, k + self.cfg.lookahead)
        self.periods_done.tick()

    def _publish(self, periods: range) -> None:
        """Publish the references of ``periods`` (consecutive), up to
        ``MAX_REFERENCE_PERIODS`` per message."""
        for j0 in range(periods.start, periods.stop, MAX_REFERENCE_PERIODS):
            self._send(range(j0, min(j0 + MAX_REFERENCE_PERIODS, periods.stop)))

    def _send(self, periods: range) -> None:
        """One ``reference`` message for ``periods``: 2B + 1 points, period m's start, middle
        and end at rows 2m, 2m + 1, 2m + 2, all evaluated in one call."""
        ts = self.periods.period
        b = len(periods)
        if self.cfg.enabled:
            r, rd, rdd = self.cfg.trajectory.evaluate(
                period_sample_times(periods.start - self.paused, b, ts))
            self.hold = r[2 * b - 2]  # the last period's start: held if disabled next
        else:
            if self.hold is None:
                self.hold = self.cfg.trajectory.evaluate(np.array([0.0]))[0][0]
            self.paused += b
            self.counters['paused_periods'] = self.paused
            r = np.tile(self.hold, (2 * b + 1, 1))
            rd = rdd = np.zeros((2 * b + 1, 2))
        rel = [i * ts / 2 for i in range(2 * b + 1)]
        self._pub.publish(trajectory_bytes(self.periods.stamp(periods.start), rel, r, rd, rdd))

    def health(self):
        """Shape and whether the reference moves."""
        return 0, 'ok', dict(shape=self.params.values['shape'], enabled=self.cfg.enabled,
                             last_period=self.last_k)


def main(args=None) -> int:
    """Run the ``trajectory_generator`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('trajectory_generator', TrajectoryNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
