"""Feed a GCS controller ahead and read it back in blocks (ROS-free): the bridge's device side.

Why a stream of wave-table points and not a command per period: the controller runs its own
servo and output cycle; a host on TCP is late by milliseconds now and then (this machine's
p99.9 timer lateness is several ms), so a per-period ``MOV`` would make every such delay a
missed period on the stage. Instead the host writes each command period's point into a ring
of wave-table points ``write_ahead`` periods before the controller outputs it, and reads the
data recorder's points back in blocks: only a host silent for longer than the lead costs a
period, and then the controller's own safe state takes over (docs/gcs.md, stream mode).

Per command period k (device point p = k - k_base, table position p mod N + 1):

- servo on: wave generators 1, 2 play the axes' targets r_k [um]; 3, 4 the feedforward
  u_ff,k [V] (after the bridge's ``CommandGuard``);
- servo off: generators 1, 2 play u_ff,k [V] (guarded); 3, 4 stay at 0.

The data recorder takes one point per period: position [um], output voltage [V] and servo
output [V] of both axes (record tables 1-6).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .client import GcsClient
from .protocol import parse_array, parse_items, ProtocolError

RECORD = ((1, 0, 2), (2, 1, 2), (3, 0, 7), (4, 1, 7), (5, 0, 9), (6, 1, 9))
"""(record table, axis index, option): positions [um], output voltages [V], servo outputs
[V] of x and y."""
SERVO_IDS = {'k_p': '0x07000300', 'k_i': '0x07000301', 'k_d': '0x07000302',
             'tau_d': '0x07000303', 'u_min': '0x07000304', 'u_max': '0x07000305'}
"""``SPA`` identifiers of the servo's gains and limits (docs/gcs.md)."""
SERVO_UM = {'k_p': 1e-6, 'k_i': 1e-6, 'k_d': 1e-6, 'tau_d': 1.0, 'u_min': 1.0, 'u_max': 1.0}
"""SI value -> GCS value: gains per m become gains per um."""
CYCLE_TIME_ID = '0x0E000200'
CHUNK = 100
"""Most wave points per ``WAV`` command (a command line stays a few kB)."""
STREAM_START = '0x1001'


@dataclass(frozen=True)
class StreamConfig:
    """How the bridge uses the controller.

    Attributes
    ----------
    period : the command period Ts [s]; a whole number of the controller's servo cycles
    table_points : wave-table ring length [points = periods]
    write_ahead : periods before its output a point must be written (the bridge writes
        earlier where its inputs are in)
    axes : GCS axis identifiers of x and y
    """

    period: float = 1e-3
    table_points: int = 2000
    write_ahead: int = 30
    axes: tuple[str, str] = ('1', '2')

    def __post_init__(self) -> None:
        if not 0 < self.write_ahead < self.table_points // 2:
            raise ValueError(f'write_ahead ({self.write_ahead}) must be in (0, '
                             f'table_points / 2 = {self.table_points // 2})')


@dataclass(frozen=True)
class DeviceInfo:
    """What the controller said about itself when the stream opened."""

    idn: str
    cycle_s: float
    u_min: tuple[float, float]
    u_max: tuple[float, float]
    travel_um: tuple[tuple[float, float], tuple[float, float]]
    pending_error: int


class ControllerStream:
    """One session with a controller: configure, stream points ahead, read the recorder.

    Every method may raise ``ConnectionError``/``OSError``, ``GcsTimeout`` (a reply slower
    than the client's timeout), ``ProtocolError`` (garbled or truncated reply) or
    ``GcsError`` (a refused command); after any of them the connection is closed and the
    caller opens a new stream.
    """

    def __init__(self, client: GcsClient, cfg: StreamConfig) -> None:
        self.client = client
        self.cfg = cfg
        self.info: DeviceInfo | None = None
        self.k_base = 0  # period of device point 0
        self.written = -1  # last period written
        self.read = 0  # recorder points read
        self.closed_loop = False
        self.running = False

    # setup --------------------------------------------------------------------------------

    def open(self) -> DeviceInfo:
        """Connect and ask the controller what it is; nothing is changed on it."""
        c = self.client
        if not c.connected:
            c.connect()
        idn = c.query('*IDN?').strip()
        pending = c.error()  # an error from before (a previous host's session)
        ax = self.cfg.axes
        lo, hi = c.axes('VMI?', ax), c.axes('VMA?', ax)
        tmn, tmx = c.axes('TMN?', ax), c.axes('TMX?', ax)
        items = c.items(f'SPA? {ax[0]} {CYCLE_TIME_ID}')
        cycle = float(next(iter(items.values())))
        ratio = self.cfg.period / cycle
        if not (cycle > 0.0 and abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1):
            raise ProtocolError(f'command period {self.cfg.period:g} s is not a whole number '
                                f'of the controller servo cycle {cycle:g} s')
        self.info = DeviceInfo(idn, cycle, (lo[ax[0]], lo[ax[1]]), (hi[ax[0]], hi[ax[1]]),
                               ((tmn[ax[0]], tmx[ax[0]]), (tmn[ax[1]], tmx[ax[1]])), pending)
        return self.info

    def configure(self, closed_loop: bool, gains: dict[str, float] | None) -> None:
        """Stop the generators, set the servo, connect tables, set rates and the recorder,
        make the tables empty rings (the outputs stay where they are until :meth:`start`)."""
        c, ax = self.client, self.cfg.axes
        rate = int(round(self.cfg.period / self.info.cycle_s))
        c.command('WGO 1 0 2 0 3 0 4 0')
        self.running = False
        if gains is not None:
            self.set_gains(gains)
        c.command(f'SVO {ax[0]} {int(closed_loop)} {ax[1]} {int(closed_loop)}')
        self.closed_loop = closed_loop
        c.command('WSL 1 1 2 2 3 3 4 4')
        # targets move on a straight line to the next period's (the controller's servo
        # follows r(t), not a staircase lagging it by half a period); voltages are held over
        # their period, as the simulated stage holds its command
        i = int(closed_loop)
        c.command(f'WTR 1 {rate} {i} 2 {rate} {i} 3 {rate} 0 4 {rate} 0')
        c.command(' '.join(['DRC'] + [f'{rt} {ax[i]} {opt}' for rt, i, opt in RECORD]))
        c.command(f'RTR {rate}')
        # a ring of table_points points, none written but the last: a point the host has
        # not written by its output is an underrun (zeros written here would be output as if
        # the host had sent them, for a whole lap of a silent host)
        n = self.cfg.table_points
        for t in (1, 2, 3, 4):
            c.command(f'WAV {t} X PNT {n} 1 0')

    def set_gains(self, gains: dict[str, float]) -> None:
        """Servo gains and limits (SI: V/m ...) on both axes, as ``SPA``."""
        ax = self.cfg.axes
        args = [f'{a} {SERVO_IDS[k]} {v * SERVO_UM[k]:.9g}' for k, v in gains.items()
                for a in ax]
        self.client.command('SPA ' + ' '.join(args))

    # streaming ----------------------------------------------------------------------------

    def write(self, k0: int, base: np.ndarray, ff: np.ndarray) -> int:
        """Write periods k0 .. k0 + n - 1: ``base`` (n, 2) targets [m] (servo on) or voltages
        [V] (off), ``ff`` (n, 2) feedforward [V]. Periods must follow the last written.
        Returns the controller's error code after the writes (``ERR?``: 0 if accepted)."""
        if k0 != self.written + 1:
            raise ValueError(f'write of period {k0} after {self.written}')
        n = len(base)
        if n == 0:
            return 0
        for line in self._wave_lines(k0, base, ff):
            self.client.send(line)
        self.written = k0 + n - 1
        return self.client.error()  # one ERR? for the block's commands

    def _wave_lines(self, k0: int, base: np.ndarray, ff: np.ndarray) -> list[str]:
        n = len(base)
        lines = []
        scale = 1e6 if self.closed_loop else 1.0
        p0 = k0 - self.k_base
        tables = ((1, base[:, 0] * scale), (2, base[:, 1] * scale), (3, ff[:, 0]),
                  (4, ff[:, 1]))
        # the ring may wrap inside the block: one WAV per contiguous run of table positions
        pos = (p0 + np.arange(n)) % self.cfg.table_points
        cuts = [0] + [i for i in range(1, n) if pos[i] != pos[i - 1] + 1] + [n]
        for a, b in zip(cuts[:-1], cuts[1:]):
            for t, values in tables:
                for s in range(a, b, CHUNK):
                    e = min(b, s + CHUNK)
                    lines.append(f'WAV {t} & PNT {pos[s] + 1} {e - s} '
                                 + ' '.join(f'{v:.9g}' for v in values[s:e]))
        return lines

    def status(self) -> tuple[int, int]:
        """(the period the controller outputs now, points its recorder holds): ``WGI?`` and
        ``DRL?`` in one round trip."""
        wgi, drl = self.client.queries(['WGI? 1', 'DRL? 1'])
        try:
            return (self.k_base + int(parse_items(wgi)['1']), int(parse_items(drl)['1']))
        except (KeyError, ValueError, ProtocolError):
            self.client.close()
            raise ProtocolError(f'WGI?/DRL? replied {wgi!r} / {drl!r}') from None

    def exchange(self, k0: int, base: np.ndarray, ff: np.ndarray,
                 recorded: int) -> tuple[int, int, np.ndarray]:
        """One block in one round trip: write periods k0 .. k0 + len(base) - 1 (as
        :meth:`write`), ask ``ERR?``, and read the recorder's points up to ``recorded`` (from
        :meth:`status`). Returns (error code, first period of the rows, rows as
        :meth:`recorded`)."""
        if len(base) and k0 != self.written + 1:
            raise ValueError(f'write of period {k0} after {self.written}')
        sends = self._wave_lines(k0, base, ff) if len(base) else []
        n = recorded - self.read
        ask = ['ERR?'] + ([f'DRR? {self.read + 1} {n} '
                           + ' '.join(str(rt) for rt, _, _ in RECORD)] if n > 0 else [])
        for line in sends:
            self.client.send(line)
        replies = self.client.queries(ask)
        self.written += len(base)
        try:
            code = int(replies[0].strip())
        except ValueError:
            self.client.close()
            raise ProtocolError(f'ERR? replied {replies[0]!r}') from None
        k = self.k_base + self.read
        if n <= 0:
            return code, k, np.zeros((0, 6))
        try:
            _, rows = parse_array(replies[1], len(RECORD))
        except ProtocolError:
            self.client.close()
            raise
        data = np.asarray(rows, dtype=np.float64).reshape(-1, len(RECORD))
        data[:, :2] *= 1e-6
        self.read += len(data)
        return code, k, data

    def start(self) -> None:
        """Start the four generators in the same cycle, stream mode: device point 0 is period
        :attr:`k_base` (:meth:`prepare`; write its first points before)."""
        self.client.command(f'WGO 1 {STREAM_START} 2 {STREAM_START} 3 {STREAM_START} '
                            f'4 {STREAM_START}')
        self.running = True
        self.read = 0

    def prepare(self, k_base: int) -> None:
        """Before the first :meth:`write`: the next stream starts at period ``k_base``."""
        self.k_base = k_base
        self.written = k_base - 1
        self.read = 0

    def output_period(self) -> int:
        """The period the controller outputs now (``WGI?``)."""
        items = self.client.items('WGI? 1')
        try:
            return self.k_base + int(items['1'])
        except (KeyError, ValueError):
            self.client.close()
            raise ProtocolError(f'WGI? replied {items!r}') from None

    def recorded(self) -> tuple[int, np.ndarray]:
        """(first period, rows (n, 6)) the recorder took since the last call: position x, y
        [m], output voltage x, y [V], servo output x, y [V] per period."""
        items = self.client.items('DRL? 1')
        try:
            total = int(items['1'])
        except (KeyError, ValueError):
            self.client.close()
            raise ProtocolError(f'DRL? replied {items!r}') from None
        k = self.k_base + self.read
        n = total - self.read
        if n <= 0:
            return k, np.zeros((0, 6))
        tables = ' '.join(str(rt) for rt, _, _ in RECORD)
        _, rows = self.client.array(f'DRR? {self.read + 1} {n} {tables}', len(RECORD))
        data = np.asarray(rows, dtype=np.float64).reshape(-1, len(RECORD))
        data[:, :2] *= 1e-6
        self.read += len(data)
        return k, data

    def generators_running(self) -> bool:
        """``WGO?``: are all four generators still running (not stopped, no safe state)?"""
        running = self.client.items('WGO? 1 2 3 4')
        return len(running) == 4 and all(v.strip() not in ('0', '') for v in running.values())

    def stop(self) -> None:
        """Stop the generators (the outputs hold their last values)."""
        self.client.command('WGO 1 0 2 0 3 0 4 0')
        self.running = False
