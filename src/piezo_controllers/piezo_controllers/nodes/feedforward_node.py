"""``inverse_dahl_feedforward``: the feedforward u_ff,k = u_ff(r + A_eff w) of each period.

For each period k, in order, it waits, matched by stamp, for ``reference`` (t_k), plus
``dither_amplitude`` of period k - d (d = ``amplitude_delay``) when ``adaptive_amplitude`` is
on, then calls the core ``ControlStack`` as the batch loop does::

    u_ff,k = stack.command(t_k, r, r', r'', A_eff,k-d)

and publishes ``command`` stamped t_k. Without ``adaptive_amplitude`` A_eff is the constant
``dither_amplitude`` parameter; periods k < d use it too. Its inputs come in bursts
(references, amplitudes), so its commands go out in bursts, ahead of the plant. The PID's
u_fb,k (``feedback_command``) is added at the plant, so nothing here waits for y_k: with the
reference published ahead, command(t_k) is out before the plant publishes state(t_k), and the
per-period critical path is plant -> adaptive_dither_pid -> plant.

Realtime: the inputs are polled every ``topics.burst_periods`` periods (20 at 1 kHz; they
come ahead, the reference ``lookahead`` periods before the plant needs the command; one
wake-up for all that came, a stale duplicate dropped unparsed); lockstep: every message
wakes the node.

New time line (a restarted trajectory generator or plant): the references that count toward
it (``StampWindow``, ``RESYNC_AFTER`` messages) are refused at first but held, and used once the
new line is followed. They cover the whole ``lookahead``; dropped, the stage would get no
command for that long after a restart and stay in its safe state (0.4-0.7 s at 200 Hz, the
restart faults measured).

The adaptive amplitude in realtime: A_eff of period k is the newest ``dither_amplitude``
received of a period at or before k - d, never waited for. The amplitude of period k - d comes
only after the stage has run that period (its state block, the adaptive node's poll and burst:
about three bursts), while the command of period k must be at the stage before k: waiting for
it, every command would come late. The delay actually used, k - j, is ``amplitude_age`` in the
node's diagnostics: about the trajectory's ``lookahead`` (115-120 periods at 200 Hz here, so
0.12 s at 1 kHz), against the adaptive law's 1 s window. Lockstep waits for A_eff,k-d exactly,
as the batch loop uses it.

Late inputs (lockstep): when the amplitude of a later period arrives while period k still
waits for A_eff,k-d, k is computed with the latest amplitude received (counted in
``late_inputs``); a reference that never came is skipped (counted too, in both modes), so the
inverse model's Dahl state keeps following the reference path.
"""
from __future__ import annotations

import numpy as np

from piezo_controllers.closed_loop import ControlStack
from piezo_controllers.dither import DitherGenerator
from piezo_controllers.parameters import (
    build_feedforward_config,
    FEEDFORWARD_SPECS,
    FeedforwardConfig,
)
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


class FeedforwardNode(GraphNode):
    """``reference`` (+ ``dither_amplitude`` of the previous period) in, ``command`` out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('inverse_dahl_feedforward', **kwargs)
        self.params = ParameterSet(self, FEEDFORWARD_SPECS, build_feedforward_config,
                                   self._apply)
        self.cfg: FeedforwardConfig = self.params.config
        self.periods = Periods(self.cfg.period)
        self.expire_inputs(self.cfg.mode == 'realtime')  # a restart's backlog is dropped
        if self.cfg.mode == 'realtime':  # on SCHED_FIFO below the stage (runner.spin)
            self.executor_priority = int(self.params.values['realtime.priority'])
        self.stack = ControlStack(self.cfg.controller, self.cfg.period)
        self.counters.update(late_inputs=0)
        self.last_k = -1
        self._ref: dict[int, tuple] = {}
        self._amp: dict[int, np.ndarray] = {}
        self._latest_amp = np.zeros(2)
        self._latest_amp_k = -1
        self._held_amp: tuple[int, np.ndarray] | None = None  # realtime: (j, A_eff,j) in use
        self.window = StampWindow.for_period(self.cfg.period,
                                             realtime=self.cfg.mode == 'realtime')
        self._pub = self.topic_pub(tp.COMMAND)
        self._out = SampleBlock()  # commands computed, not yet published (one block)
        self._pending: list[tuple] = []  # periods taken, their commands not yet computed
        # numba loads the inverse model's kernels now (~0.4 s), not on the first reference
        z = np.zeros((3, 2))
        ControlStack(self.cfg.controller, self.cfg.period).command(0.0, z, z, z, np.zeros(2))
        if self.cfg.mode == 'lockstep':  # every input wakes it: the plant waits for it
            self._ref_sub = self.topic_sub(tp.REFERENCE, self._on_reference,
                                           skip=self._already_used)
            self._amp_sub = self.topic_sub(tp.DITHER_AMPLITUDE, self._on_amplitudes, rows=True)
        else:  # realtime: its inputs come ahead; taken every burst_periods in one wake-up
            self._amp_sub = self.polled_sub(tp.DITHER_AMPLITUDE, self._on_amplitudes, rows=True)
            self._ref_sub = self.polled_sub(tp.REFERENCE, self._on_reference,
                                            skip=self._already_used)
            self.paced(self.cfg.period * tp.burst_periods(self.cfg.period), self._poll)

    def _poll(self) -> None:
        """Realtime: take every amplitude, then every reference, that came; the commands
        they complete go out as one block."""
        self._amp_sub.poll()
        self._ref_sub.poll()
        self._flush()

    def _flush(self) -> None:
        """Publish the commands computed since the last flush, one sample block."""
        publish_blocks(((self._out, self._pub),))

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

    def _stamp_ok(self, topic: str, k: int, arrays=None) -> bool:
        """Judge a message's stamp period k; ``arrays``: a reference's, held by the window
        while its stamp counts toward a new time line."""
        ok, reason, resync = self.window.check(k, clock=topic == 'reference', payload=arrays)
        if not ok:
            self.refuse(topic, reason)
            return False
        if resync:  # a restarted plant or trajectory: follow its new time line
            self.log_time_line(k)
            for store in (self._ref, self._amp):
                store.clear()
            self.last_k = self._latest_amp_k = -1
            self._held_amp = None
            # a new stage starts at rest: so do the inverse model and the dither (as at start)
            self.stack = ControlStack(self.cfg.controller, self.cfg.period)
            for j, held in self.window.joined[:-1]:  # what started the line (this message
                for m, rows in reference_rows(held):  # aside): its periods are not lost
                    self._ref[j + m] = rows
        return True

    def _already_used(self, stamp_ns: int, periods: int) -> bool:
        """A reference of periods already computed, or older than the window and unable to
        start a new time line: dropped unparsed (``StampWindow.stale``)."""
        return self.window.stale(self.periods.index_ns(stamp_ns), self.last_k, periods)

    def _on_reference(self, msg) -> None:
        arrays, reason = check_reference(msg, period=self.periods.period)
        if reason:
            self.refuse('reference', reason)
            return
        k = self.periods.index(msg.header.stamp)
        if not self._stamp_ok('reference', k, arrays):  # the message's stamp (its first period)
            return
        for m, rows in reference_rows(arrays):
            if k + m > self.last_k:
                self._ref[k + m] = rows
        self._next()
        if len(self._ref) > self.window.span:  # waiting for amplitudes that do not come
            self.counters['late_inputs'] += prune_periods((self._ref,),
                                                          k - self.window.behind)

    def _on_amplitudes(self, stamps: list[int], values: np.ndarray) -> None:
        """A block's valid dither_amplitude samples (``validation.sample_rows``), in order;
        then every period they complete is computed."""
        for ns, v in zip(stamps, values):
            k = self.periods.index_ns(ns)
            if not self._stamp_ok('dither_amplitude', k):
                continue
            if k > self._latest_amp_k:
                self._latest_amp_k, self._latest_amp = k, v
            # realtime keeps every one: a late amplitude is still the newest for what comes
            if self.cfg.mode == 'realtime' or k + self.stack.config.amplitude_delay > self.last_k:
                self._amp[k] = v
        self._next()

    # one period ----------------------------------------------------------------------

    def _next(self) -> None:
        """Compute every period, in order, whose inputs are there: the periods are taken
        in order here, and their commands computed in one call (:meth:`_compute`)."""
        try:
            self._take()
        finally:
            self._compute()

    def _take(self) -> None:
        """Take every period whose inputs are there, in order (:meth:`_run` each)."""
        d = self.stack.config.amplitude_delay
        waits = self.cfg.adaptive_amplitude and self.cfg.mode == 'lockstep'
        while self._ref:
            k = self.last_k + 1
            if k not in self._ref:
                later = min(self._ref)
                if later < k:
                    del self._ref[later]  # stale
                    continue
                if self.last_k < 0:
                    k = later  # the first period this node hears
                elif not waits or self._latest_amp_k >= later - d:
                    self.counters['late_inputs'] += later - k  # references that never came
                    k = later
                else:
                    return
            late = False
            if not self.cfg.adaptive_amplitude:
                a_eff = self.stack.initial_amplitude()  # the constant A_eff
            elif not waits:
                a_eff = self._newest_amplitude(k - d)
            elif k < d or (self.last_k < 0 and k - d not in self._amp):
                a_eff = self.stack.initial_amplitude()  # before period 0 (or before us)
            elif k - d in self._amp:
                a_eff = self._amp[k - d]
            elif self._latest_amp_k >= k - d:
                a_eff, late = self._latest_amp, True  # A_eff,k-d never came
            else:
                return  # wait for A_eff,k-d
            self._run(k, a_eff, late)

    def _newest_amplitude(self, j: int) -> np.ndarray:
        """Realtime: the newest amplitude received of a period at or before ``j`` (held
        until a newer one comes); the initial A_eff before the first."""
        i = max((i for i in self._amp if i <= j), default=-1)
        if i >= 0 and (self._held_amp is None or i > self._held_amp[0]):
            self._held_amp = (i, self._amp[i])
        if self._held_amp is None:
            return self.stack.initial_amplitude()
        return self._held_amp[1]

    def _run(self, k: int, a_eff: np.ndarray, late: bool) -> None:
        """Take period k (its inputs leave the stores); its command is computed with the
        others taken in the same :meth:`_next`."""
        self._pending.append((k, self._ref.pop(k), a_eff))
        for j in [j for j in self._amp if j <= k - self.stack.config.amplitude_delay]:
            del self._amp[j]
        self.last_k = k
        if late:
            self.counters['late_inputs'] += 1
            self.counters['deadline_misses'] += 1

    def _compute(self) -> None:
        """The commands of the periods taken (consecutive runs of them: one
        ``ControlStack.commands`` call each), into the outgoing block."""
        pending, self._pending = self._pending, []
        start = 0
        for i in range(1, len(pending) + 1):
            if i < len(pending) and pending[i][0] == pending[i - 1][0] + 1:
                continue
            run = pending[start:i]
            start = i
            ks = [k for k, _, _ in run]
            u = self.stack.commands(np.array([self.periods.t(k) for k in ks]),
                                    np.array([rows[0] for _, rows, _ in run]),
                                    np.array([rows[1] for _, rows, _ in run]),
                                    np.array([rows[2] for _, rows, _ in run]),
                                    np.array([a for _, _, a in run]))
            for k, u_k in zip(ks, u):
                self._out.add(self.periods.stamp_fields(k), effort=u_k)
                self.periods_done.tick()
                if self.cfg.mode == 'lockstep' or len(self._out) >= tp.MAX_SAMPLE_POINTS:
                    self._flush()  # lockstep: the plant waits for this period's command

    def health(self):
        """Which inputs the node waits for."""
        held = self._held_amp
        return 0, 'ok', dict(adaptive_amplitude=self.cfg.adaptive_amplitude,
                             dither_waveform=self.cfg.controller.dither.waveform,
                             last_period=self.last_k,
                             # realtime: periods between the amplitude in use and the last
                             # period computed (-1: none received yet, or lockstep)
                             amplitude_age=self.last_k - held[0] if held else -1)


def main(args=None) -> int:
    """Run the ``inverse_dahl_feedforward`` node until Ctrl-C or SIGTERM (exit status 0)."""
    return run_node('inverse_dahl_feedforward', FeedforwardNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
