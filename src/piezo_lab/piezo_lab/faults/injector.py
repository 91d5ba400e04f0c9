"""The fault injector: the run's own node, listening to the graph and publishing into it."""
from __future__ import annotations

import time

import numpy as np

from piezo_msgs_py import topics as tp
from piezo_msgs_py.validation import check_command, check_reference, check_state, reference_rows

from ..listener import GraphListener, PeriodStore


class Injector(GraphListener):
    """rclpy in this process: listeners (the per-period state, reference and applied commands,
    /diagnostics), hostile publishers, parameter clients."""

    def __init__(self, domain: int, period: float) -> None:
        super().__init__('piezo_fault_injector', domain, period)
        self.state = PeriodStore(keep=4000)  # k -> (y, receive time)
        self.ref = PeriodStore(keep=4000)  # k -> r
        self.applied: list[tuple[int, float, np.ndarray]] = []
        self.first_seen: dict[str, float] = {}
        self.first_k: dict[str, int] = {}  # stamp period of that first message
        self.min_k: dict[str, int] = {}  # a first message must be of this period or later
        self.last_cmd = (-1, 0.0)
        self._state_written: tuple[int, int] | None = None  # (top, source time [ns])
        self.listen(tp.STATE, self._on_state, on_info=self._on_state_info)
        subs = [(tp.REFERENCE, self._on_ref),
                (tp.APPLIED_COMMAND, self._on_applied), (tp.COMMAND, self._on_cmd),
                (tp.FEEDBACK_COMMAND, self._seen('feedback_command')),
                (tp.DITHER_AMPLITUDE, self._seen('dither_amplitude'))]
        for topic, cb in subs:
            self.listen(topic, cb)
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
        return lambda msg: self._mark(name, self.k(msg))

    def _plausible(self, store: PeriodStore, k: int) -> bool:
        return store.top is None or k <= store.top + 1000  # not our own far-future stamps

    def _on_state(self, msg) -> None:
        y, reason = check_state(msg)
        k = self.k(msg)
        if reason or not self._plausible(self.state, k):
            return  # our own hostile messages
        self._mark('state', k)
        with self.lock:
            self.state[k] = (y, time.monotonic())

    def _on_ref(self, msg) -> None:
        arrays, reason = check_reference(msg)
        k = self.k(msg)
        if reason or not self._plausible(self.state, k):  # after an outage too
            return
        self._mark('reference', k)
        with self.lock:
            for m, (r, _, _) in reference_rows(arrays):
                self.ref[k + m] = r[0]

    def _on_applied(self, msg) -> None:
        with self.lock:
            self.applied.append((self.k(msg), time.monotonic(), np.array(msg.effort)))

    def _on_cmd(self, msg) -> None:
        _, reason = check_command(msg)
        if not reason and abs(self.k(msg) - self.k_now()) < 1000:
            self._mark('command', self.k(msg))
            with self.lock:
                self.last_cmd = (self.k(msg), time.monotonic())

    def k_now(self) -> int:
        """The newest period of the plant's state this process has taken (0 before any)."""
        with self.lock:
            return self.state.top if self.state.top is not None else 0

    def k_live(self) -> int:
        """The plant's period now, by the wall clock: the newest state period plus the
        periods since the plant wrote it (its source timestamp; at most 2 s of them).
        :meth:`k_now` lags the plant by however late this process takes its state: under
        load, hundreds of periods (230 seen), so that messages stamped relative to it
        landed among periods the consumers had already computed and were dropped as stale
        duplicates instead of being checked."""
        with self.lock:
            written = self._state_written
        if written is None:
            return self.k_now()
        top, source_ns = written
        since = min(2.0, max(0.0, (time.time_ns() - source_ns) * 1e-9))
        return top + int(since / self.periods.period)

    def _on_state_info(self, info: dict) -> None:
        """After each state message: if its samples moved the newest period, keep when the
        plant wrote it (our own hostile state messages do not move it)."""
        with self.lock:
            top, written = self.state.top, self._state_written
            if top is not None and (written is None or top != written[0]):
                self._state_written = (top, int(info['source_timestamp']))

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
