"""``trajectory_generator``: the reference r, r', r'' of each command period.

Driven by the plant's ``state`` stamps in both modes: for each period t_k the plant announces
(reliable QoS, unlike the best-effort /clock, so no period is skipped) it publishes
``reference`` stamped t_k with three points at t_k, t_k + Ts/2 and t_k + Ts (the coming
period, for the feedforward's average), evaluated by the core trajectory object
(``trajectories.make_trajectory``) at the same float64 times as the batch loop.

``enabled = false`` holds the reference at its last position with zero rate and stops the
trajectory time; ``true`` resumes it where it stopped. Shape, amplitude, frequency, phase
and offset are live (the next period uses them; the trajectory time is kept, so a change of
frequency or amplitude may jump r).
"""
from __future__ import annotations

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from piezo_msgs_py import topics as tp
from piezo_msgs_py.node_base import (GraphNode, ignore_signals, interrupt_on_signals, Periods,
                                     startup_error, stop_on_signals, trajectory_msg)
from piezo_msgs_py.params import ParameterSet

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
        self.paused = 0  # periods spent disabled: trajectory time = (k - paused) Ts
        self.hold: np.ndarray | None = None
        self._pub = self.topic_pub(tp.REFERENCE)
        self._sub = self.topic_sub(tp.STATE, self._on_state, depth=100)

    def _apply(self, cfg: TrajectoryConfig, changed: set[str]) -> None:
        self.cfg = cfg

    def _on_state(self, msg) -> None:
        k = self.periods.index(msg.header.stamp)
        if k <= self.last_k:
            self.counters['duplicate_periods'] += 1
            return
        self.last_k = k
        ts = self.periods.period
        if self.cfg.enabled:
            t = self.periods.t(k - self.paused)
            r, rd, rdd = self.cfg.trajectory.evaluate(np.array([t, t + ts / 2, t + ts]))
            self.hold = r[0]
        else:
            if self.hold is None:
                self.hold = self.cfg.trajectory.evaluate(np.array([0.0]))[0][0]
            self.paused += 1
            self.counters['paused_periods'] = self.paused
            r = np.tile(self.hold, (3, 1))
            rd = rdd = np.zeros((3, 2))
        self._pub.publish(trajectory_msg(msg.header.stamp, (0.0, ts / 2, ts), r, rd, rdd))
        self.periods_done.tick()

    def health(self):
        """Shape and whether the reference moves."""
        return 0, 'ok', dict(shape=self.params.values['shape'], enabled=self.cfg.enabled,
                             last_period=self.last_k)


def main(args=None) -> int:
    """Run the ``trajectory_generator`` node until Ctrl-C or SIGTERM (exit status 0)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    interrupt_on_signals()
    node = None
    try:
        try:
            node = TrajectoryNode()
        except ValueError as exc:  # invalid start-up parameters: one line, status 2
            return startup_error('trajectory_generator', exc)
        stop_on_signals(node)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
