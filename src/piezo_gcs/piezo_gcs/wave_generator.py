"""The emulated controller's wave generators and wave tables.

``WAV`` writes points into a table, ``WSL`` selects a generator's table, ``WTR`` sets its rate
(cycles per point) and interpolation, ``WGO`` starts it (looping over the table, or in stream
mode where every point must be rewritten before its output) or stops it; ``WSL?``, ``WTR?``,
``WGO?`` and ``WGI?`` read them back. Generators 1 and 2 drive the base of axes 1 and 2
(targets [um] with the servo on, voltages [V] with it off), 3 and 4 add a feedforward voltage
[V]. Each servo cycle advances every running generator (:meth:`WaveGenerators._tick`): a
stream point not written in time is an underrun (error 210), and an underrun longer than the
host timeout puts the device in its safe state. The state is the controller's
(``piezo_gcs.device``).
"""
from __future__ import annotations

from array import array
from dataclasses import replace

from .arguments import _groups, _ids, parse_float, parse_int
from .protocol import format_reply, GcsError

N_GENERATORS = 4
"""Wave generators 1, 2 (base of axes 1, 2) and 3, 4 (feedforward of axes 1, 2)."""
N_WAVE_TABLES = 8
MAX_TABLE_POINTS = 262144
"""Largest wave table [points]; a longer write is error 17."""
WGO_STOP, WGO_START, WGO_STREAM = 0, 0x1, 0x1001


class WaveTable:
    """Points of one wave table and, per point, the absolute output index its last write is
    for (stream mode) and whether its value was checked against the voltage limits."""

    __slots__ = ('tid', 'values', 'written_for', 'checked')

    def __init__(self, tid: int) -> None:
        self.tid = tid
        self.clear(0)

    def clear(self, length: int) -> None:
        """Empty the table, then ``length`` zero points, none written for any output."""
        self.values = array('d', bytes(8 * length))
        self.written_for = array('q', [-1]) * length
        self.checked = array('b', bytes(length))

    def extend(self, length: int) -> None:
        """Grow to ``length`` points (zeros, unwritten)."""
        n = length - len(self.values)
        if n > 0:
            self.values.extend(array('d', bytes(8 * n)))
            self.written_for.extend(array('q', [-1]) * n)
            self.checked.extend(array('b', bytes(n)))

    def unwrite(self) -> None:
        """Forget for which output each point was written (a stream run ended)."""
        self.written_for = array('q', [-1]) * len(self.values)


class WaveGenerator:
    """One wave generator: its table (``WSL``), rate (``WTR``), and run state.

    ``index`` is the absolute point being output (-1: started, no cycle run yet); ``left``
    the cycles the current point still has; ``value`` the value in effect (the last point,
    held over an underrun); ``underrun_since`` the cycle the current underrun began (-1:
    none).
    """

    __slots__ = ('gid', 'table', 'rate', 'mode', 'running', 'stream', 'index', 'left',
                 'value', 'underrun_since', 'voltage', 'interp', 'start', 'slope')

    def __init__(self, gid: int) -> None:
        self.gid = gid
        self.table = gid
        self.rate = 1
        self.mode = 0
        self.running = False
        self.stream = False
        self.index = -1
        self.left = 0
        self.value = 0.0
        self.underrun_since = -1
        self.voltage = True
        self.interp = 0  # WTR interpolation: 0 hold, 1 straight line to the next point
        self.start = 0.0  # interpolation 1: the point's value and its change per cycle
        self.slope = 0.0


class WaveGenerators:
    """The wave-generator and wave-table commands, queries and per-cycle advance of
    :class:`~piezo_gcs.device.EmulatedController` (a mixin: the state is the controller's)."""

    def _q_wsl(self, args):
        return format_reply((str(g), self.generators[g - 1].table)
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wtr(self, args):
        return format_reply((str(g), f'{self.generators[g - 1].rate} '
                                     f'{self.generators[g - 1].interp}')
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wgo(self, args):
        return format_reply((str(g), self.generators[g - 1].mode if
                             self.generators[g - 1].running else 0)
                            for g in _ids(args, N_GENERATORS, 212))

    def _q_wgi(self, args):
        return format_reply((str(g), max(self.generators[g - 1].index, 0))
                            for g in _ids(args, N_GENERATORS, 212))

    def _c_wav(self, args):
        if len(args) < 5 or args[2].upper() != 'PNT' or args[1] not in ('X', '&'):
            raise GcsError(1, 'WAV t X|& PNT start n v1 ... vn')
        table = self._table(args[0])
        start, n = parse_int(args[3]), parse_int(args[4])
        if len(args) != 5 + n:
            raise GcsError(1, f'{n} points announced, {len(args) - 5} given')
        if start < 1 or n < 1 or start - 1 + n > MAX_TABLE_POINTS:
            raise GcsError(17, f'points {start}..{start - 1 + n} (1..{MAX_TABLE_POINTS})')
        values = [parse_float(v) for v in args[5:]]
        runner = self._runner(table)
        end = start - 1 + n
        if args[1] == 'X':
            if runner is not None:
                raise GcsError(17, f'wave table {table.tid} is being output')
            table.clear(end)
        else:
            length = len(table.values)
            if start - 1 > length:
                raise GcsError(17, f'start {start} leaves a gap after point {length}')
            if end > length:
                if runner is not None:
                    raise GcsError(17, f'wave table {table.tid} is being output: its length '
                                       f'{length} is fixed')
                table.extend(end)
        table.values[start - 1:end] = array('d', values)
        checked, written = table.checked, table.written_for
        length = len(table.values)
        nxt = runner.index + 1 if runner is not None else 0
        for s in range(start - 1, end):
            checked[s] = 0
            written[s] = nxt + (s - nxt) % length    # the next time point s is output

    def _c_wsl(self, args):
        pairs = [(self._generator(g), self._table(t, allow_none=True))
                 for g, t in _groups(args, 2)]
        for g, _ in pairs:
            if g.running:
                raise GcsError(17, f'wave generator {g.gid} is running')
        for g, t in pairs:
            g.table = t.tid if t is not None else 0

    def _c_wtr(self, args):
        triples = []
        for g, rate, interp in _groups(args, 3):
            g, rate, interp = self._generator(g), parse_int(rate), parse_int(interp)
            if not 1 <= rate <= 1_000_000 or interp not in (0, 1):
                raise GcsError(17, 'rate in 1..1e6 cycles, interpolation 0 or 1')
            triples.append((g, rate, interp))
        for g, rate, interp in triples:
            g.rate, g.interp = rate, interp

    def _c_wgo(self, args):
        pairs = [(self._generator(g), parse_int(m)) for g, m in _groups(args, 2)]
        for g, mode in pairs:
            if mode not in (WGO_STOP, WGO_START, WGO_STREAM):
                raise GcsError(17, f'WGO mode {mode:#x}: 0, 0x1 or 0x1001')
            if mode and (g.table == 0 or not len(self.tables[g.table - 1].values)):
                raise GcsError(212, f'wave generator {g.gid} has no wave table with points')
        started = False
        for g, mode in pairs:
            if mode == WGO_STOP:
                self._stop_generator(g, hold=True)
            else:
                self._start_generator(g, mode)
                started = True
        if started:
            self.ramping = False
            self._restart_recording()
            self._arm_disturbance()

    def _arm_disturbance(self) -> None:
        """The profile's step disturbance (lab: 0.02 N at 2 s) counts from the first
        wave-generator start, as it counts from period 0 on the simulated stage: an
        experiment through the emulator meets it at the same time as on ``dahl_plant``."""
        d = self.stage.params.disturbance
        if self._disturbance_armed or d is None:
            return
        self._disturbance_armed = True
        self.stage.params = replace(self.stage.params, disturbance=replace(
            d, t_on=self.stage.time + self._disturbance_t_on))

    def _generator(self, text: str) -> WaveGenerator:
        g = parse_int(text)
        if not 1 <= g <= N_GENERATORS:
            raise GcsError(212, f'wave generator {text!r}')
        return self.generators[g - 1]

    def _table(self, text: str, allow_none: bool = False) -> WaveTable | None:
        t = parse_int(text)
        if allow_none and t == 0:
            return None
        if not 1 <= t <= N_WAVE_TABLES:
            raise GcsError(212, f'wave table {text!r}')
        return self.tables[t - 1]

    def _runner(self, table: WaveTable) -> WaveGenerator | None:
        """The first running generator that outputs ``table``."""
        for g in self._running:
            if g.table == table.tid:
                return g
        return None

    def _start_generator(self, g: WaveGenerator, mode: int) -> None:
        if g.running:
            self._stop_generator(g, hold=False)
        a = (g.gid - 1) % 2
        g.voltage = g.gid > 2 or not self.servo_on[a]
        if g.gid > 2:
            g.value = self.ff[a]
        else:
            g.value = self.sva[a] if g.voltage else self.target[a] * 1e6
        g.mode, g.running, g.stream = mode, True, mode == WGO_STREAM
        g.index, g.left, g.underrun_since = -1, 0, -1
        self._running.append(g)
        self._drive[g.gid - 1] = g

    def _stop_generator(self, g: WaveGenerator, hold: bool) -> None:
        """Stop ``g``; ``hold``: its last value stays in effect (target, SVA value or
        feedforward), so the output does not jump."""
        if not g.running:
            return
        g.running = False
        self._running.remove(g)
        self._drive[g.gid - 1] = None
        if g.stream:
            self.tables[g.table - 1].unwrite()
        if hold:
            a = (g.gid - 1) % 2
            if g.gid > 2:
                self.ff[a] = g.value
            elif g.voltage:
                self.sva[a] = min(max(g.value, self.v_min), self.v_max)
            else:
                self.target[a] = min(max(g.value * 1e-6, self.t_min), self.t_max)

    def _tick(self, g: WaveGenerator) -> None:
        """Advance generator ``g`` by one cycle: at a point boundary take the next point."""
        if g.underrun_since >= 0 and self.k - g.underrun_since >= self._timeout_cycles:
            self._safe_state()
            return
        if g.left > 1:
            g.left -= 1
            if g.interp:
                g.value = g.start + g.slope * (g.rate - g.left)
            return
        g.left = g.rate
        n = g.index = g.index + 1
        table = self.tables[g.table - 1]
        s = n % len(table.values)
        if g.stream:
            if table.written_for[s] != n:       # not rewritten since its last output
                self.counters['underrun_points'] += 1
                self.error = 210
                if g.underrun_since < 0:
                    g.underrun_since = self.k
                return
            g.underrun_since = -1
        v = table.values[s]
        if g.voltage and not table.checked[s]:
            table.checked[s] = 1
            if v < self.v_min or v > self.v_max:
                self.counters['out_of_limit_voltages'] += 1
        g.value = v
        if g.interp:  # a straight line to the next point (held if that is not written yet)
            s1 = (n + 1) % len(table.values)
            nxt = table.values[s1] if not g.stream or table.written_for[s1] == n + 1 else v
            g.start, g.slope = v, (nxt - v) / g.rate
