"""``trajectory_generator``: the reference r, r', r'' of each command period, published ahead.

Driven by the plant's ``state`` stamps in both modes (reliable QoS, unlike the best-effort
/clock, so no period is skipped), taken by a poll every ``lookahead // 4`` periods of wall time
(one wake-up per poll, not per sample): on state(t_k), when fewer than half of ``lookahead``
periods ahead are out, it publishes ``reference`` for every period up to k + ``lookahead``
not yet published (at period 0: periods 0 .. lookahead), in one burst (one wake-up of each
subscriber per burst instead of per period: on this machine a DDS wake-up costs more than
the message), each stamped
t_j with three points at t_j, t_j + Ts/2 and t_j + Ts (the coming period, for the
feedforward's average), evaluated by the core trajectory object
(``trajectories.make_trajectory``) at the same float64 times as the batch loop. The reference
is a pure function of time, so publishing it ahead takes this node off the per-period critical
path (plant -> adaptive_dither_pid -> plant): its consumers buffer it by stamp.

``enabled = false`` holds the reference at its last position with zero rate and stops the
trajectory time; ``true`` resumes it where it stopped. Shape, amplitude, frequency, phase
and offset are live (the next period uses them; the trajectory time is kept, so a change of
frequency or amplitude may jump r). A change takes effect on the first period published after
it, i.e. ``lookahead`` periods after the plant's current one.
"""
from __future__ import annotations

import numpy as np

from piezo_msgs_py import topics as tp
from piezo_msgs_py.node_base import (GraphNode, Periods, run_node, trajectory_bytes)
from piezo_msgs_py.params import ParameterSet
from piezo_msgs_py.validation import check_state, StampWindow

from .parameters import build_trajectory_config, TRAJECTORY_SPECS, TrajectoryConfig


class TrajectoryNode(GraphNode):
    """``state`` stamps in, ``reference`` out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory_generator', **kwargs)
        self.params = ParameterSet(self, TRAJECTORY_SPECS, build_trajectory_config,
                                   self._apply)
        self.cfg: TrajectoryConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.counters.update(duplicate_periods=0, paused_periods=0)
        self.last_k = -1
        self.published = -1  # last period whose reference is out
        self.paused = 0  # periods spent disabled: trajectory time = (k - paused) Ts
        self.hold: np.ndarray | None = None
        self.window = StampWindow.for_period(self.cfg.period)
        self._times = (0.0, self.cfg.period / 2, self.cfg.period)
        self._pub = self.topic_pub(tp.REFERENCE)
        # state is polled (every lookahead/4 periods, at least every period): the node only
        # has to stay ahead of the plant, not to wake for each of its samples
        self._sub = self.polled_sub(tp.STATE, self._on_state,
                                    period=self.cfg.period * max(1, self.cfg.lookahead // 4))

    def _apply(self, cfg: TrajectoryConfig, changed: set[str]) -> None:
        self.cfg = cfg

    def _on_state(self, msg) -> None:
        _, reason = check_state(msg)
        if reason:
            self.refuse('state', reason)
            return
        k = self.periods.index(msg.header.stamp)
        ok, reason, resync = self.window.check(k)
        if not ok:
            self.refuse('state', reason)
            return
        if resync:  # a restarted plant: follow its new time line
            self.get_logger().warning(f'plant time line restarted at period {k}')
            self.last_k = self.published = -1
        if k <= self.last_k:
            self.counters['duplicate_periods'] += 1
            return
        self.last_k = k
        if self.published - k < (self.cfg.lookahead + 1) // 2:  # in bursts: fewer wake-ups
            for j in range(max(self.published + 1, k), k + self.cfg.lookahead + 1):
                self._publish(j)
            self.published = max(self.published, k + self.cfg.lookahead)
        self.periods_done.tick()

    def _publish(self, j: int) -> None:
        """Publish the reference of period j."""
        ts = self.periods.period
        if self.cfg.enabled:
            t = self.periods.t(j - self.paused)
            r, rd, rdd = self.cfg.trajectory.evaluate(np.array([t, t + ts / 2, t + ts]))
            self.hold = r[0]
        else:
            if self.hold is None:
                self.hold = self.cfg.trajectory.evaluate(np.array([0.0]))[0][0]
            self.paused += 1
            self.counters['paused_periods'] = self.paused
            r = np.tile(self.hold, (3, 1))
            rd = rdd = np.zeros((3, 2))
        self._pub.publish(trajectory_bytes(self.periods.stamp(j), self._times, r, rd, rdd))

    def health(self):
        """Shape and whether the reference moves."""
        return 0, 'ok', dict(shape=self.params.values['shape'], enabled=self.cfg.enabled,
                             last_period=self.last_k)


def main(args=None) -> int:
    """Run the ``trajectory_generator`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('trajectory_generator', TrajectoryNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
