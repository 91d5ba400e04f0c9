"""``adaptive_dither_pid``: the seed's adaptive dither law (eqs (8)-(10)), a slow loop.

For each period k whose ``state`` (y_k) and ``reference`` (r(t_k)) have both arrived,
matched by stamp, it calls the core ``ControlStack`` exactly as the batch loop does::

    a, a_eff = stack.dither_amplitude(r_k - y_k)      # eqs (8)-(10), both axes

and publishes ``dither_amplitude`` (position A_eff [m], velocity e_t [m], effort A) stamped
t_k. The law works on a sliding 1 s RMS; the feedforward uses the amplitude of period k for
period k + d (``amplitude_delay``), so nothing here is needed within the period it is for:
``state`` is taken in blocks of ``publish_burst`` periods (a poll, one wake-up per block,
not per sample) and the amplitudes go out in one burst per block. The position servo (spec
section 5) is not here: it runs in the stage's own period step (``dahl_plant``, ``servo.*``).

The periods of a block whose state and reference are both in go through the law in one
call, in order (``ControlStack.dither_amplitudes``). Late inputs: if period k+1 is complete
while period k still lacks its reference, k is dropped (counted as a deadline miss); the law
then steps once for k+1.
"""
from __future__ import annotations

import time

import numpy as np

from piezo_controllers.closed_loop import ControlStack
from piezo_controllers.parameters import ADAPTIVE_SPECS, AdaptiveConfig, build_adaptive_config
from piezo_msgs_py import topics as tp
from piezo_msgs_py.graph_node import GraphNode
from piezo_msgs_py.packing import publish_blocks, SampleBlock
from piezo_msgs_py.params import ParameterSet
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.runner import run_node
from piezo_msgs_py.validation import (
    check_reference,
    prune_periods,
    reference_rows,
    StampWindow,
)

FLUSH_PERIOD = 0.02
"""An incomplete burst of dither_amplitude is published after this wall time [s]."""


class AdaptiveDitherNode(GraphNode):
    """``state`` (in blocks) + ``reference`` in, ``dither_amplitude`` out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('adaptive_dither_pid', **kwargs)
        self.params = ParameterSet(self, ADAPTIVE_SPECS, build_adaptive_config, self._apply)
        self.cfg: AdaptiveConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.expire_inputs(self.cfg.mode == 'realtime')  # a restart's backlog is dropped
        if self.cfg.mode == 'realtime':  # on SCHED_FIFO below the stage (runner.spin)
            self.executor_priority = int(self.params.values['realtime.priority'])
        self.stack = ControlStack(self.cfg.controller, self.cfg.period)
        self.counters.update(dropped_periods=0)
        self.last_k = -1
        self._y: dict[int, np.ndarray] = {}
        self._r: dict[int, np.ndarray] = {}
        self.window = StampWindow.for_period(self.cfg.period,
                                             realtime=self.cfg.mode == 'realtime')
        self._amp_pub = self.topic_pub(tp.DITHER_AMPLITUDE)
        # lockstep: every state wakes it (the plant's clock says what is current); realtime:
        # taken in blocks by a poll every publish_burst periods
        if self.cfg.mode == 'lockstep':
            self._state_sub = self.topic_sub(tp.STATE, self._on_states, rows=True)
            self._ref_sub = self.topic_sub(tp.REFERENCE, self._on_reference,
                                           skip=self._already_used)
        else:
            self._ref_sub = self.polled_sub(tp.REFERENCE, self._on_reference,
                                            skip=self._already_used)
            self._state_sub = self.polled_sub(tp.STATE, self._on_states, rows=True)
            self.paced(self.cfg.period * self.cfg.publish_burst, self._poll)
        self._amp_out = SampleBlock()  # dither_amplitude samples not yet published
        self._amp_since = 0.0
        if self.cfg.mode == 'lockstep':  # realtime: the poll sees to it
            from rclpy.clock import Clock, ClockType
            self.create_timer(FLUSH_PERIOD, self._flush_stale,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _poll(self) -> None:
        """Realtime: take the references, then the states, that came (one block); a burst
        left incomplete for FLUSH_PERIOD goes out."""
        self._ref_sub.poll()
        self._state_sub.poll()
        self._flush_stale()

    def _apply(self, cfg: AdaptiveConfig, changed: set[str]) -> None:
        old = self.cfg
        self.cfg = cfg
        self.stack.config = cfg.controller
        if cfg.controller.adaptive != old.controller.adaptive:
            for law in self.stack.adaptive:
                law.set_params(cfg.controller.adaptive)

    def _on_states(self, stamps: list[int], ys: np.ndarray) -> None:
        """A block's valid state samples (``validation.sample_rows``), in order."""
        for ns, y in zip(stamps, ys):
            k = self.periods.index_ns(ns)
            if self._admit(k, 'state') and k > self.last_k:
                self._y[k] = y
        self._run_ready()

    def _already_used(self, stamp_ns: int, periods: int) -> bool:
        """A reference of periods already computed, or older than the window: dropped
        unparsed (``StampWindow.stale``; reference is not this node's clock)."""
        return self.window.stale(self.periods.index_ns(stamp_ns), self.last_k, periods,
                                 clock=False)

    def _on_reference(self, msg) -> None:
        arrays, reason = check_reference(msg, period=self.periods.period)
        if reason:
            self.refuse('reference', reason)
            return
        k = self.periods.index(msg.header.stamp)
        if self._admit(k, 'reference'):  # the message's stamp (its first period) is judged
            for m, (r, _, _) in reference_rows(arrays):
                if k + m > self.last_k:
                    self._r[k + m] = r[0]
            self._run_ready()

    def _admit(self, k: int, topic: str) -> bool:
        """Judge a message's stamp period k (:class:`StampWindow`); follow a new time line."""
        ok, reason, resync = self.window.check(k, clock=topic == 'state')
        if not ok:
            self.refuse(topic, reason)
            return False
        if resync:  # a restarted plant: a clean start on its new time line
            self.log_time_line(k)
            self._y.clear()
            self._r.clear()
            self.last_k = -1
        return True

    def _run_ready(self) -> None:
        """Run, in order and in one call of the law, every period whose y_k and r_k are
        both in; a period before the last of them that still lacks one is dropped (counted
        as a deadline miss). Nothing ready: memory stays bounded if a partner is down."""
        ready = sorted(k for k in self._y if k in self._r)
        if not ready:
            for store in (self._y, self._r):
                if len(store) > self.window.span:
                    n = prune_periods((self._y, self._r), max(store) - self.window.behind)
                    self.counters['dropped_periods'] += n
                    self.counters['deadline_misses'] += n
            return
        errors = np.array([self._r.pop(k) for k in ready]) - np.array(
            [self._y.pop(k) for k in ready])
        n = prune_periods((self._y, self._r), ready[-1])
        self.counters['dropped_periods'] += n
        self.counters['deadline_misses'] += n
        self.last_k = ready[-1]
        a, a_eff, e_t = self.stack.dither_amplitudes(errors)
        if not self._amp_out:
            self._amp_since = time.monotonic()
        burst = self.cfg.publish_burst
        for k, a_k, a_eff_k, e_t_k in zip(ready, a.tolist(), a_eff.tolist(), e_t.tolist()):
            self._amp_out.add(self.periods.stamp_fields(k), a_eff_k, e_t_k, a_k)
            if (k + 1) % burst == 0:
                self._flush()
        self.periods_done.tick(len(ready))

    def _flush(self) -> None:
        """Publish the buffered dither_amplitude samples, one sample block."""
        publish_blocks(((self._amp_out, self._amp_pub),))

    def _flush_stale(self) -> None:
        """A burst left incomplete (the plant stopped) goes out after FLUSH_PERIOD."""
        if self._amp_out and time.monotonic() - self._amp_since >= FLUSH_PERIOD:
            self._flush()

    def health(self):
        """Current A and e_t of x."""
        law = self.stack.adaptive[0]
        return 0, 'ok', dict(dither_level_x=f'{law.a:.4g}', e_t_x_m=f'{law.e_t:.4g}',
                             last_period=self.last_k)


def main(args=None) -> int:
    """Run the ``adaptive_dither_pid`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('adaptive_dither_pid', AdaptiveDitherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
