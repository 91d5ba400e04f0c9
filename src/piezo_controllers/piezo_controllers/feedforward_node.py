"""``inverse_dahl_feedforward``: the command u_k = u_ff(r + A_eff w) + u_fb of each period.

For each period k it waits, matched by stamp, for ``reference`` (t_k), plus
``dither_amplitude`` (t_k) when ``adaptive_amplitude`` is on and ``feedback_command`` (t_k)
when ``feedback_enabled`` is on, then calls the core ``ControlStack`` as the batch loop does::

    u_k = stack.command(t_k, r, r', r'', A_eff, u_fb)

and publishes ``command`` stamped t_k. Without ``adaptive_amplitude`` A_eff is the constant
``dither_amplitude`` parameter; without ``feedback_enabled`` u_fb = 0 V.

Late inputs (realtime): when the reference of a later period arrives while period k still
lacks an input, k is computed with the latest values received (counted in
``late_inputs``), so the inverse model's Dahl state keeps following the reference path.
"""
from __future__ import annotations

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from piezo_msgs_py import topics as tp
from piezo_msgs_py.node_base import (axis_values, GraphNode, ignore_signals, interrupt_on_signals,
                                     joint_state, Periods, startup_error, stop_on_signals,
                                     trajectory_arrays)
from piezo_msgs_py.params import ParameterSet

from .closed_loop import ControlStack
from .dither import DitherGenerator
from .parameters import build_feedforward_config, FEEDFORWARD_SPECS, FeedforwardConfig


class FeedforwardNode(GraphNode):
    """``reference`` (+ ``dither_amplitude``, ``feedback_command``) in, ``command`` out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('inverse_dahl_feedforward', **kwargs)
        self.params = ParameterSet(self, FEEDFORWARD_SPECS, build_feedforward_config,
                                   self._apply)
        self.cfg: FeedforwardConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.stack = ControlStack(self.cfg.controller, self.cfg.period)
        self.counters.update(late_inputs=0)
        self.last_k = -1
        self._ref: dict[int, tuple] = {}
        self._amp: dict[int, np.ndarray] = {}
        self._fb: dict[int, np.ndarray] = {}
        self._latest_amp = np.zeros(2)
        self._latest_fb = np.zeros(2)
        self._latest_k = {'amp': -1, 'fb': -1}
        self._pub = self.topic_pub(tp.COMMAND)
        self._ref_sub = self.topic_sub(tp.REFERENCE, self._on_reference, depth=100)
        self._amp_sub = self.topic_sub(tp.DITHER_AMPLITUDE, self._on_amplitude, depth=100)
        self._fb_sub = self.topic_sub(tp.FEEDBACK_COMMAND, self._on_feedback, depth=100)

    def _apply(self, cfg: FeedforwardConfig, changed: set[str]) -> None:
        old = self.cfg.controller
        new = cfg.controller
        self.cfg = cfg
        self.stack.config = new
        if (new.model_x, new.model_y) != (old.model_x, old.model_y):
            self.stack.feedforward.set_models(new.model_x, new.model_y)
        if new.dither != old.dither:
            self.stack.dither = DitherGenerator(new.dither)

    # inputs --------------------------------------------------------------------------

    def _on_reference(self, msg) -> None:
        arrays = trajectory_arrays(msg)
        if arrays is None:
            self.counters['refused_inputs'] += 1
            return
        k = self.periods.index(msg.header.stamp)
        if k <= self.last_k:
            return
        for j in sorted(j for j in self._ref if j < k):
            self.counters['late_inputs'] += 1
            self._run(j, late=True)
        self._ref[k] = arrays
        self._try(k)

    def _on_amplitude(self, msg) -> None:
        self._side(msg, 'position', self._amp, 'amp')

    def _on_feedback(self, msg) -> None:
        self._side(msg, 'effort', self._fb, 'fb')

    def _side(self, msg, name: str, store: dict, key: str) -> None:
        v = axis_values(msg, name)
        if v is None:
            self.counters['refused_inputs'] += 1
            return
        k = self.periods.index(msg.header.stamp)
        if k > self._latest_k[key]:
            self._latest_k[key] = k
            if key == 'amp':
                self._latest_amp = v
            else:
                self._latest_fb = v
        if k <= self.last_k:
            return
        store[k] = v
        self._try(k)

    # one period ----------------------------------------------------------------------

    def _try(self, k: int) -> None:
        if k not in self._ref:
            return
        if self.cfg.adaptive_amplitude and k not in self._amp:
            return
        if self.cfg.feedback_enabled and k not in self._fb:
            return
        self._run(k)

    def _run(self, k: int, late: bool = False) -> None:
        r, rd, rdd = self._ref.pop(k)
        if self.cfg.adaptive_amplitude:
            a_eff = self._amp.get(k, self._latest_amp)
        else:
            _, a_eff = self.stack.dither_amplitude(np.zeros(2))  # the constant A_eff
        u_fb = self._fb.get(k, self._latest_fb) if self.cfg.feedback_enabled else np.zeros(2)
        for store in (self._amp, self._fb):
            for j in [j for j in store if j <= k]:
                del store[j]
        self.last_k = k
        u = self.stack.command(self.periods.t(k), r, rd, rdd, a_eff, u_fb)
        self._pub.publish(joint_state(self.periods.stamp(k), effort=u))
        self.periods_done.tick()
        if late:
            self.counters['deadline_misses'] += 1

    def health(self):
        """Which inputs the node waits for."""
        return 0, 'ok', dict(adaptive_amplitude=self.cfg.adaptive_amplitude,
                             feedback_enabled=self.cfg.feedback_enabled,
                             dither_waveform=self.cfg.controller.dither.waveform,
                             last_period=self.last_k)


def main(args=None) -> int:
    """Run the ``inverse_dahl_feedforward`` node until Ctrl-C or SIGTERM (exit status 0)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    interrupt_on_signals()
    node = None
    try:
        try:
            node = FeedforwardNode()
        except ValueError as exc:  # invalid start-up parameters: one line, status 2
            return startup_error('inverse_dahl_feedforward', exc)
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
