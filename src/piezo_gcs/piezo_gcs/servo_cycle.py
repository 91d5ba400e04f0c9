"""The emulated controller's real-time servo cycle.

:class:`ServoCycle` is what :meth:`~piezo_gcs.device.EmulatedController.run_cycles` runs
once per cycle (``1 / cycle_hz`` of plant time): sample the sensor, advance the running wave
generators (``piezo_gcs.wave_generator``), ramp the open-loop voltages to 0 V in the safe
state, per axis the servo's output (servo on: ``piezo_stage_sim.servo.AxisPid``, the
stage's own law) or the wave point / ``SVA`` value (servo off) plus the
feedforward, clipped to VMI..VMA, the stage's step, and every ``RTR`` cycles one sample of the
data recorder (``piezo_gcs.data_recorder``); and the safe state a host that went silent
leaves the device in (error 73). The state it works on is the controller's
(``piezo_gcs.device``).
"""
from __future__ import annotations

from .protocol import AXES


class ServoCycle:
    """The servo cycle and the safe state of :class:`~piezo_gcs.device.EmulatedController`
    (a mixin: the state is the controller's)."""

    def _safe_state(self) -> None:
        """The host went silent: generators stop, servo off, outputs ramp to 0 V (73)."""
        for g in list(self._running):
            self._stop_generator(g, hold=False)
        for a in range(len(AXES)):
            self.servo_on[a] = False
            self.sva[a] = self.output[a]
            self.ff[a] = 0.0
        self.ramping = True
        self.counters['safe_states'] += 1
        self.error = 73

    def run_cycles(self, n: int) -> None:
        """Advance ``n`` servo cycles (each 1 / cycle_hz of plant time)."""
        with self._lock:
            for _ in range(int(n)):
                self._cycle()
            self.counters['cycles'] = self.k

    def _cycle(self) -> None:
        stage = self.stage
        y0, y1 = stage.measure_xy()
        self.position[0], self.position[1] = y0, y1
        if self._running:
            for g in tuple(self._running):
                if g.running:
                    self._tick(g)
        drive, target, servo_out, ff = self._drive, self.target, self.servo_out, self.ff
        lo, hi, u = self.v_min, self.v_max, self._u
        if self.ramping:
            step = self._ramp_step
            for a in (0, 1):
                v = self.sva[a]
                self.sva[a] = 0.0 if abs(v) <= step else (v - step if v > 0.0 else v + step)
        for a, y in ((0, y0), (1, y1)):
            g = drive[a]
            if self.servo_on[a]:
                if g is not None:
                    t = g.value * 1e-6
                    target[a] = self.t_min if t < self.t_min else (
                        self.t_max if t > self.t_max else t)
                base = servo_out[a] = self.servo[a].step(target[a], y, self.dt)
            else:
                servo_out[a] = 0.0
                base = g.value if g is not None else self.sva[a]
            gf = drive[a + 2]
            f = ff[a] = gf.value if gf is not None else ff[a]
            v = base + f
            u[a] = lo if v < lo else (hi if v > hi else v)
        a0, a1 = stage.step_xy(u[0], u[1])
        self.output[0], self.output[1] = a0, a1
        self.k += 1
        if self._rec_left > 1:
            self._rec_left -= 1
            return
        self._rec_left = self.rtr
        t0, t1 = target
        self._ring[self.recorded % len(self._ring)] = self._record_getter((
            t0 * 1e6, y0 * 1e6, (t0 - y0) * 1e6, a0, ff[0], servo_out[0],
            t1 * 1e6, y1 * 1e6, (t1 - y1) * 1e6, a1, ff[1], servo_out[1], 0.0))
        self.recorded += 1
