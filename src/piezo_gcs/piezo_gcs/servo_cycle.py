"""The emulated controller's real-time servo cycle.

:class:`AxisServo` is one axis's position PID. :class:`ServoCycle` is what
:meth:`~piezo_gcs.device.EmulatedController.run_cycles` runs once per cycle (``1 / cycle_hz``
of plant time): sample the sensor, advance the running wave generators
(``piezo_gcs.wave_generator``), ramp the open-loop voltages to 0 V in the safe state, per axis
the servo's output (servo on) or the wave point / ``SVA`` value (servo off) plus the
feedforward, clipped to VMI..VMA, the stage's step, and every ``RTR`` cycles one sample of the
data recorder (``piezo_gcs.data_recorder``); and the safe state a host that went silent
leaves the device in (error 73). The state it works on is the controller's
(``piezo_gcs.device``).
"""
from __future__ import annotations

from piezo_stage_sim.servo import PidGains

from .protocol import AXES


class AxisServo:
    """The position PID of one axis: the law of :class:`piezo_stage_sim.servo.PositionPid`
    (parallel form, filtered derivative on the measurement, output limits, conditional
    integration) on plain floats, so each axis has its own gains (``SPA``) and a cycle costs
    about a microsecond instead of a vectorised call's fifteen. SI: error [m], output [V].
    """

    __slots__ = ('gains', 'k_p', 'k_i', 'k_d', 'tau_d', 'u_min', 'u_max', 'integral',
                 'd_term', 'y_last', 'output')

    def __init__(self, gains: PidGains) -> None:
        self.set_gains(gains)
        self.reset()

    def set_gains(self, gains: PidGains) -> None:
        """Take new gains from the next cycle on (the integral is clipped to the limits)."""
        self.gains = gains
        self.k_p, self.k_i, self.k_d = gains.k_p, gains.k_i, gains.k_d
        self.tau_d, self.u_min, self.u_max = gains.tau_d, gains.u_min, gains.u_max
        if hasattr(self, 'integral'):
            self.integral = min(max(self.integral, self.u_min), self.u_max)

    def reset(self, integral: float = 0.0) -> None:
        """Clear the derivative state; start the integral at ``integral`` [V] (bumpless
        switch-on: the voltage the axis had)."""
        self.integral = min(max(integral, self.u_min), self.u_max)
        self.d_term = 0.0
        self.y_last = None
        self.output = self.integral

    def step(self, reference: float, measured: float, dt: float) -> float:
        """The PID voltage [V] for ``reference - measured`` [m] over ``dt`` [s] (> 0)."""
        e = reference - measured
        if self.y_last is not None and self.k_d > 0.0:
            tau = self.tau_d
            self.d_term = (tau / (tau + dt) * self.d_term
                           - self.k_d * (measured - self.y_last) / (tau + dt))
        self.y_last = measured
        candidate = self.integral + self.k_i * e * dt
        unsat = self.k_p * e + candidate + self.d_term
        u_min, u_max = self.u_min, self.u_max
        out = u_max if unsat > u_max else (u_min if unsat < u_min else unsat)
        if not ((unsat > u_max and e > 0.0) or (unsat < u_min and e < 0.0)):
            self.integral = candidate
        self.output = out
        return out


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
