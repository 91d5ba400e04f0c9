"""The emulated controller's per-axis commands and queries.

``SVO`` (servo on, bumpless, or off), ``SVA`` (open-loop voltage), ``MOV`` (closed-loop
target), ``SPA`` (servo parameters by their E-727 identifiers), ``STP`` (and what the stop
byte 24 does), and the read-backs ``SVO?``, ``SVA?``, ``VOL?``, ``VMI?``, ``VMA?``, ``TMN?``,
``TMX?``, ``MOV?``, ``POS?``, ``ONT?``, ``SPA?``. GCS units here (um, V; gains in V/um,
V/(um s), V s/um); the state is the controller's (``piezo_gcs.device``), in SI.
"""
from __future__ import annotations

from dataclasses import replace

from .arguments import _axes, _axis, _groups, _num, parse_float, parse_int
from .protocol import AXES, format_reply, GcsError

ON_TARGET_UM = 0.02
"""``ONT?`` window [um]."""

# SPA parameter identifiers (PI's on E-727) -> (PidGains field, GCS per SI factor)
SERVO_PARAMS = {
    0x07000300: ('k_p', 1e-6),     # P term [V/um]
    0x07000301: ('k_i', 1e-6),     # I term [V/(um s)]
    0x07000302: ('k_d', 1e-6),     # D term [V s/um]
    0x07000303: ('tau_d', 1.0),    # derivative filter time constant [s]
    0x07000304: ('u_min', 1.0),    # servo output low limit [V]
    0x07000305: ('u_max', 1.0),    # servo output high limit [V]
}

CYCLE_TIME_PARAM = 0x0E000200
"""Read-only ``SPA?`` parameter: the servo cycle time [s] (PI's "servo update time")."""


class AxisCommands:
    """The per-axis commands and queries of :class:`~piezo_gcs.device.EmulatedController`
    (a mixin: the state is the controller's)."""

    def _per_axis(self, args, value) -> str:
        return format_reply((AXES[a], value(a)) for a in _axes(args))

    def _q_svo(self, args):
        return self._per_axis(args, lambda a: int(self.servo_on[a]))

    def _q_sva(self, args):
        return self._per_axis(args, lambda a: _num(self.sva[a]))

    def _q_vol(self, args):
        return self._per_axis(args, lambda a: _num(self.output[a]))

    def _q_vmi(self, args):
        return self._per_axis(args, lambda a: _num(self.v_min))

    def _q_vma(self, args):
        return self._per_axis(args, lambda a: _num(self.v_max))

    def _q_tmn(self, args):
        return self._per_axis(args, lambda a: _num(self.t_min * 1e6))

    def _q_tmx(self, args):
        return self._per_axis(args, lambda a: _num(self.t_max * 1e6))

    def _q_mov(self, args):
        return self._per_axis(args, lambda a: _num(self.target[a] * 1e6))

    def _q_pos(self, args):
        return self._per_axis(args, lambda a: _num(self.position[a] * 1e6))

    def _q_ont(self, args):
        return self._per_axis(args, lambda a: int(
            self.servo_on[a] and abs(self.target[a] - self.position[a]) <= ON_TARGET_UM * 1e-6))

    def _q_spa(self, args):
        if args:
            pairs = [(_axis(a), parse_int(p)) for a, p in _groups(args, 2)]
        else:
            pairs = [(a, p) for a in range(len(AXES))
                     for p in (*SERVO_PARAMS, CYCLE_TIME_PARAM)]
        items = []
        for a, p in pairs:
            if p == CYCLE_TIME_PARAM:
                items.append((f'{AXES[a]} 0x{p:08X}', _num(self.dt)))
                continue
            if p not in SERVO_PARAMS:
                raise GcsError(54, f'parameter {p:#x}')
            name, scale = SERVO_PARAMS[p]
            items.append((f'{AXES[a]} 0x{p:08X}',
                          _num(getattr(self.servo[a].gains, name) * scale)))
        return format_reply(items)

    def _c_svo(self, args):
        pairs = [(_axis(a), parse_int(v)) for a, v in _groups(args, 2)]
        for a, v in pairs:
            if v not in (0, 1):
                raise GcsError(17, 'SVO state is 0 or 1')
            if self._drive[a] is not None and bool(v) != self.servo_on[a]:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            if v and not self.servo_on[a]:
                self.ramping = False
                self.target[a] = self.position[a]
                self.servo[a].reset(self.sva[a])
            elif not v and self.servo_on[a]:
                self.sva[a] = min(max(self.servo_out[a], self.v_min), self.v_max)
            self.servo_on[a] = bool(v)

    def _c_sva(self, args):
        pairs = [(_axis(a), parse_float(v)) for a, v in _groups(args, 2)]
        beyond = [v for a, v in pairs if not self.v_min <= v <= self.v_max]
        if beyond:
            self.counters['out_of_limit_voltages'] += len(beyond)
            raise GcsError(17, f'{beyond[0]} V beyond [{self.v_min}, {self.v_max}] V')
        for a, _ in pairs:
            if self.servo_on[a]:
                raise GcsError(79, 'SVA with the servo on')
            if self._drive[a] is not None:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            self.sva[a] = v
            self.ramping = False

    def _c_mov(self, args):
        pairs = [(_axis(a), parse_float(v) * 1e-6) for a, v in _groups(args, 2)]
        for a, v in pairs:
            if not self.servo_on[a]:
                raise GcsError(5, f'servo of axis {AXES[a]} is off')
            if not self.t_min <= v <= self.t_max:
                raise GcsError(7, f'{v * 1e6} um beyond the travel')
            if self._drive[a] is not None:
                raise GcsError(17, f'wave generator {a + 1} drives axis {AXES[a]}')
        for a, v in pairs:
            self.target[a] = v

    def _c_spa(self, args):
        new = [servo.gains for servo in self.servo]
        for a, p, v in _groups(args, 3):
            a, p, v = _axis(a), parse_int(p), parse_float(v)
            if p == CYCLE_TIME_PARAM:
                raise GcsError(17, 'the servo cycle time is read-only')
            if p not in SERVO_PARAMS:
                raise GcsError(54, f'parameter {p:#x}')
            name, scale = SERVO_PARAMS[p]
            try:
                new[a] = replace(new[a], **{name: v / scale})
            except ValueError as exc:
                raise GcsError(17, str(exc)) from None
        for g in new:
            if not self.v_min <= g.u_min < g.u_max <= self.v_max:
                raise GcsError(17, 'servo output limits must satisfy VMI <= low < high <= VMA')
        for servo, g in zip(self.servo, new):
            servo.set_gains(g)

    def _c_stp(self, args):
        if args:
            raise GcsError(1)
        self._stop_all()

    def _stop_all(self) -> None:
        """STP / #24: generators stop, targets := positions, outputs hold; error 10."""
        for g in list(self._running):
            self._stop_generator(g, hold=True)
        for a in range(len(AXES)):
            if self.servo_on[a]:
                self.target[a] = self.position[a]
        self.error = 10
