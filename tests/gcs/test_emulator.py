"""The emulated GCS controller: the device without sockets, then ``gcs_emulator`` processes
over real TCP (docs/gcs.md). Timing is judged by the device's own counters, never by tight
wall-clock bounds; waits are generous (a loaded 2-core machine)."""
from pathlib import Path
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time

from gcs_helpers import Emulator
import numpy as np
from numpy.testing import assert_allclose
import pytest
from ros_helpers import fifo_threads, may_use_fifo

from piezo_gcs import emulator
from piezo_gcs.device import EmulatedController, MAX_LINE
from piezo_gcs.protocol import parse_array, parse_items, ProtocolError, reply_complete
from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.servo import gains_for_rate, PidGains, PositionPid
from piezo_stage_sim.stage import DahlStage, quantize

LSB = 200.0 / (2 ** 16 - 1)
"""The lab DAC's step [V]."""


def wait_for(cond, timeout: float, every: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(every)
    return cond()


# ------------------------------------------------------------------ the device, no sockets

def _ok(d: EmulatedController, *lines: str) -> None:
    for line in lines:
        assert d.handle(line, 't') is None, line
        assert d.handle('ERR?', 't') == '0\n', line


def _refused(d: EmulatedController, line: str, code: int, client: str = 't') -> None:
    assert d.handle(line, client) is None, line
    assert d.handle('ERR?', client) == f'{code}\n', line
    assert d.handle('ERR?', client) == '0\n'


def _array(d: EmulatedController, line: str, columns: int) -> np.ndarray:
    return np.array(parse_array(d.handle(line, 't'), columns)[1]).reshape(-1, columns)


def _counter(d: EmulatedController, name: str) -> int:
    return int(parse_items(d.handle('XCN?', 't'))[name])


def test_the_servo_cycle_is_the_stage_model_with_its_servo():
    """Servo on, a step of the targets: the recorded positions and voltages are those of a
    DahlStage (same profile, command period 1 / cycle_hz, seed) driven by PositionPid."""
    d = EmulatedController('lab', 5000.0, seed=1)
    _ok(d, 'SVO 1 1 2 1', 'MOV 1 2 2 -1', 'DRC 1 1 2 2 2 2 3 1 7 4 2 7')
    d.run_cycles(1500)
    rows = _array(d, 'DRR? 1 1500 1 2 3 4', 4)
    stage = DahlStage(stage_profile('lab', command_period=2e-4, seed=1))
    pid = PositionPid(gains_for_rate(5000.0, PidGains()))
    r = np.array([2e-6, -1e-6])
    for k in range(1500):
        y = stage.measure()
        v = stage.step(pid.step(r, y, 2e-4))
        assert_allclose(rows[k], [y[0] * 1e6, y[1] * 1e6, v[0], v[1]], rtol=1e-8, atol=1e-9)
    assert abs(rows[-1, 0] - 2.0) < 0.05 and abs(rows[-1, 1] + 1.0) < 0.05


def test_default_servo_parameters_are_the_design_gains_in_gcs_units():
    d = EmulatedController('lab', 5000.0)
    items = parse_items(d.handle('SPA?', 't'))
    g = gains_for_rate(5000.0, PidGains())
    for axis in ('1', '2'):
        assert float(items[f'{axis} 0x07000300']) == pytest.approx(g.k_p * 1e-6)  # V/um
        assert float(items[f'{axis} 0x07000301']) == pytest.approx(g.k_i * 1e-6)  # V/(um s)
        assert float(items[f'{axis} 0x07000302']) == pytest.approx(g.k_d * 1e-6)
        assert float(items[f'{axis} 0x07000303']) == pytest.approx(g.tau_d)
        assert float(items[f'{axis} 0x07000304']) == g.u_min
        assert float(items[f'{axis} 0x07000305']) == g.u_max
        assert float(items[f'{axis} 0x0E000200']) == pytest.approx(2e-4)       # cycle [s]
    _ok(d, 'SPA 2 0x07000300 40 2 0x07000304 -20')
    assert d.servo[1].gains.k_p == pytest.approx(4e7) and d.servo[1].gains.u_min == -20.0
    assert d.servo[0].gains.k_p == pytest.approx(5e7)
    _refused(d, 'SPA 1 0x07000300 -1', 17)
    _refused(d, 'SPA 1 0x07000304 40', 17)          # low above high
    _refused(d, 'SPA 1 0x07000305 500', 17)         # beyond VMA
    _refused(d, 'SPA 1 0x0E000200 1e-3', 17)        # read-only
    _refused(d, 'SPA 1 0x07000399 1', 54)
    _refused(d, 'SPA? 1 0x07000399', 54)


def test_stream_mode_counts_each_point_output_before_it_was_rewritten():
    """Open loop, paper profile (no DAC, no noise): prefilled lap fresh, half a lap
    rewritten, then every point not rewritten is an underrun holding the last value, and
    host_timeout of underrun is the safe state: generators stop, servo off, the output
    ramps to 0 V at ramp_slew, error 73."""
    d = EmulatedController('paper', 5000.0, host_timeout=0.01, ramp_slew=1000.0)
    _ok(d, 'WAV 1 X PNT 1 10 ' + ' '.join(str(i) for i in range(10)), 'WSL 1 1',
        'WTR 1 1 0', 'DRC 1 1 7', 'WGO 1 0x1001')
    d.run_cycles(10)
    assert _counter(d, 'underrun_points') == 0
    assert parse_items(d.handle('WGI? 1', 't')) == {'1': '9'}
    _ok(d, 'WAV 1 & PNT 1 5 10 11 12 13 14')      # points 10..14 of the next lap
    d.run_cycles(10)
    assert _counter(d, 'underrun_points') == 5
    assert d.handle('ERR?', 't') == '210\n'
    v = _array(d, 'DRR? 1 20 1', 1)[:, 0]
    assert_allclose(v, list(range(15)) + [14] * 5)  # held over the underrun
    d.run_cycles(45)                                # 50 cycles since the first underrun
    assert _counter(d, 'safe_states') == 0
    d.run_cycles(1)
    assert _counter(d, 'safe_states') == 1 and _counter(d, 'underrun_points') == 50
    assert d.handle('ERR?', 't') == '73\n'
    assert parse_items(d.handle('WGO? 1', 't')) == {'1': '0'}
    assert parse_items(d.handle('SVO?', 't')) == {'1': '0', '2': '0'}
    d.run_cycles(100)
    v = _array(d, 'DRR? 66 100 1', 1)[:, 0]
    steps = np.diff(v)
    assert_allclose(steps[:60], -0.2, atol=1e-9)    # 1000 V/s at 5 kHz
    assert v[-1] == 0.0 and d.handle('VOL? 1', 't') == '1=0\n'


def test_a_write_to_the_point_being_output_lands_on_its_next_output():
    d = EmulatedController('paper', 5000.0)
    _ok(d, 'WAV 1 X PNT 1 4 1 2 3 4', 'WTR 1 3 0', 'DRC 1 1 7', 'RTR 3', 'WGO 1 0x1001')
    d.run_cycles(1)                                 # point 0 is being output (3 cycles)
    _ok(d, 'WAV 1 & PNT 1 1 9')                     # for point 4, not point 0
    d.run_cycles(3 * 5 - 1)
    assert_allclose(_array(d, 'DRR? 1 5 1', 1)[:, 0], [1, 2, 3, 4, 9])
    assert _counter(d, 'underrun_points') == 0
    _refused(d, 'WAV 1 & PNT 4 2 0 0', 17)          # a running ring keeps its length
    _refused(d, 'WAV 1 X PNT 1 4 0 0 0 0', 17)      # nor is it cleared


def test_recorder_points_follow_the_output_points_and_the_ring_keeps_the_last():
    d = EmulatedController('paper', 5000.0, recorder_points=50)
    _ok(d, 'WAV 2 X PNT 1 4 1 2 3 4', 'WSL 2 2', 'WTR 2 2 0', 'RTR 2',
        'DRC 1 2 7 2 2 2', 'WGO 2 1')
    d.run_cycles(2 * 12)
    header, rows = parse_array(d.handle('DRR? 1 12 1 2', 't'), 2)
    assert header['DIM'] == '2' and header['NDATA'] == '12'
    assert float(header['SAMPLE_TIME']) == pytest.approx(4e-4)
    assert 'output voltage' in header['NAME0'] and 'current position' in header['NAME1']
    v = np.array(rows)[:, 0]
    assert_allclose(v, [1, 2, 3, 4] * 3)            # point j: the cycle starting point j-1
    pos = np.array(rows)[:, 1]
    assert pos[0] == 0.0 and np.all(np.diff(pos[:4]) > 0)  # before that cycle's output
    d.run_cycles(2 * 108)
    assert parse_items(d.handle('DRL? 1 2', 't')) == {'1': '120', '2': '120'}
    assert len(_array(d, 'DRR? 71 50 1', 1)) == 50
    _refused(d, 'DRR? 70 1 1', 211)                 # overwritten
    _refused(d, 'DRR? 120 2 1', 211)                # not yet recorded
    _refused(d, 'DRR? 0 1 1', 17)
    _refused(d, 'DRR? 1 1 9', 17)
    _ok(d, 'WGO 2 0', 'WGO 2 1')                    # every start restarts the recording
    assert parse_items(d.handle('DRL? 1', 't')) == {'1': '0'}


def test_out_of_limit_voltages_are_counted_once_per_value_sent():
    d = EmulatedController('lab', 5000.0)
    _refused(d, 'SVA 1 150 2 -150', 17)
    assert _counter(d, 'out_of_limit_voltages') == 2
    _ok(d, 'WAV 3 X PNT 1 3 0 150 0', 'WSL 3 3', 'WGO 3 1')   # feedforward, looping
    d.run_cycles(30)
    assert _counter(d, 'out_of_limit_voltages') == 3
    rows = _array(d, 'DRR? 1 30 5 7', 2)
    assert rows[:, 1].max() == 150.0                       # the feedforward sent
    assert rows[:, 0].max() == pytest.approx(20.0, abs=LSB)  # the stage guard: 20 V/cycle
    _ok(d, 'WGO 3 0', 'WAV 3 X PNT 1 1 0', 'WGO 3 1', 'SVO 1 1',
        'WAV 1 X PNT 1 2 120 130', 'WGO 1 1')               # positions [um]: not voltages
    d.run_cycles(30)
    assert _counter(d, 'out_of_limit_voltages') == 3
    _refused(d, 'SVA 1 1', 79)                             # servo on
    _refused(d, 'SVO 1 0', 17)                             # wave generator 1 drives axis 1
    _refused(d, 'MOV 1 1', 17)


def test_faults_are_injected_into_other_clients_replies_only():
    d = EmulatedController('paper', 5000.0)
    assert d.handle('XFI GARBLE 2', 'inj') is None
    assert d.handle('ERR?', 'inj') == '0\n'
    for _ in range(2):
        with pytest.raises(ProtocolError):
            parse_items(d.handle('POS? 1', 'other'))
    assert parse_items(d.handle('POS? 1', 'other')) == {'1': '0'}
    d.handle('XFI TRUNCATE 1', 'inj')
    truncated = d.handle('SVO?', 'other')
    assert not reply_complete(truncated) and '1=0 \n2=0\n'.startswith(truncated)
    d.handle('XFI DELAY 1 0.3', 'inj')
    assert d.respond('SVO? 1', 'inj') == ('1=0\n', 0.0)
    assert d.respond('SVO? 1', 'other') == ('1=0\n', 0.3)
    assert d.respond('SVO? 1', 'other') == ('1=0\n', 0.0)
    d.handle('XFI ERROR 42', 'inj')
    assert d.handle('ERR?', 'other') == '42\n'
    # the next WGO of another client is refused (not run), the one after runs
    d.handle('XFI REFUSE 1 WGO 73', 'inj')
    assert d.handle('WGO 1 0', 'inj') is None and d.handle('ERR?', 'inj') == '0\n'
    assert d.handle('SVO? 1', 'other') == '1=0\n'     # another command: not refused
    _refused(d, 'WGO 1 0', 73, 'other')
    assert d.handle('WGO 1 0', 'other') is None and d.handle('ERR?', 'other') == '0\n'
    for bad, code in (('XFI', 1), ('XFI FOO 1', 1), ('XFI DELAY 1 100', 17),
                      ('XFI GARBLE -1', 17), ('XFI REFUSE 1 FOO 73', 17),
                      ('XFI REFUSE 1 WGO 0', 17), ('XFI REFUSE 1 WGO', 1)):
        _refused(d, bad, code)


FUZZ_WORDS = ['*IDN?', 'ERR?', 'SVO', 'SVO?', 'SVA', 'SVA?', 'VOL?', 'VMI?', 'VMA?', 'TMN?',
              'TMX?', 'MOV', 'MOV?', 'POS?', 'ONT?', 'SPA', 'SPA?', 'STP', 'WAV', 'WSL',
              'WSL?', 'WTR', 'WTR?', 'WGO', 'WGO?', 'WGI?', 'DRC', 'DRC?', 'RTR', 'RTR?',
              'DRL?', 'DRR?', 'XCN?', 'XFI', 'FOO', 'mov', '?', '']
FUZZ_ARGS = ['1', '2', '3', '0', '-1', 'x', '1.5', '-200', '1e3', '1e400', 'nan', 'inf', '-0',
             '0x1001', '0x07000300', '0x07000305', '0x0E000200', '4097', 'X', '&', 'PNT',
             'GARBLE', 'TRUNCATE', 'DELAY', 'ERROR', '99999999999999999999', '0x', '1_0',
             '#', '=', '\t', '\x00', '\u00e9']


def _fuzz_line(rng: random.Random) -> str:
    roll = rng.random()
    if roll < 0.15:
        return ''.join(chr(rng.randrange(0, 256)) for _ in range(rng.randrange(0, 40)))
    if roll < 0.3:
        n = rng.randrange(1, 30)
        return (f'WAV {rng.randrange(0, 10)} {rng.choice("X&")} PNT {rng.randrange(0, 40)} '
                f'{n} ' + ' '.join(f'{rng.uniform(-300, 300):.3f}' for _ in range(n)))
    words = [rng.choice(FUZZ_WORDS)] + [rng.choice(FUZZ_ARGS)
                                        for _ in range(rng.randrange(0, 8))]
    return ' '.join(words)


def test_fuzzed_lines_never_raise_and_leave_a_working_device():
    d = EmulatedController('lab', 5000.0, host_timeout=0.002, recorder_points=500)
    rng = random.Random(7)
    for i in range(4000):
        reply = d.handle(_fuzz_line(rng), 'fuzz')
        assert reply is None or reply_complete(reply) or reply.endswith('\n')
        if i % 40 == 0:
            d.run_cycles(5)
    assert _counter(d, 'internal_errors') == 0
    d.handle('XFI GARBLE 0', 'fuzz')
    assert d.handle('*IDN?', 'other').startswith('piezo_gcs')
    d.run_cycles(100)
    assert _counter(d, 'cycles') >= 100 + 5 * 100


def test_the_worst_case_cycle_runs_every_part():
    """Both servos on, four stream generators, the recorder every cycle: every cycle runs
    (its cost is a figure of ``piezo-lab bench``, section gcs, not asserted here)."""
    d = EmulatedController('lab', 5000.0, host_timeout=10.0)
    pts = ' '.join(['0'] * 1000)
    _ok(d, 'SVO 1 1 2 1', *(f'WAV {t} X PNT 1 1000 {pts}' for t in (1, 2, 3, 4)),
        'WGO 1 0x1001 2 0x1001 3 0x1001 4 0x1001')
    d.run_cycles(800)
    c = parse_items(d.handle('XCN?', 't'))
    assert int(c['cycles']) == 800 and int(c['internal_errors']) == 0
    assert int(c['underrun_points']) == 0  # 1000 points written, 800 output


def test_the_lab_disturbance_counts_from_the_first_generator_start():
    """0.02 N at 2 s of the stream, as at 2 s of an experiment on the simulated stage."""
    d = EmulatedController('lab', 1000.0)
    d.run_cycles(3000)  # 3 s powered on, nothing started
    assert d.stage.disturbance_force(d.stage.time)[0] == 0.0
    _ok(d, 'WAV 1 X PNT 1 10 ' + ' '.join(['0'] * 10), 'WGO 1 1')
    d.run_cycles(1990)
    assert d.stage.disturbance_force(d.stage.time)[0] == 0.0
    d.run_cycles(20)
    assert d.stage.disturbance_force(d.stage.time)[0] == 0.02


# ------------------------------------------------------------------ processes over TCP

class Raw:
    """A bare GCS connection: lines out, replies in (an LF not after a space ends one)."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection(('127.0.0.1', port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b''

    def __enter__(self) -> 'Raw':
        return self

    def __exit__(self, *exc) -> None:
        self.sock.close()

    def send(self, line: str) -> None:
        self.sock.sendall(line.encode('ascii') + b'\n')

    def raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def reply(self) -> str:
        while True:
            start = 0
            while (i := self.buf.find(b'\n', start)) >= 0:
                if i == 0 or self.buf[i - 1:i] != b' ':
                    out, self.buf = self.buf[:i + 1], self.buf[i + 1:]
                    return out.decode('ascii')
                start = i + 1
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError('closed')
            self.buf += chunk

    def query(self, line: str) -> str:
        self.send(line)
        return self.reply()

    def items(self, line: str) -> dict[str, str]:
        return parse_items(self.query(line))

    def num(self, line: str) -> dict[str, float]:
        return {k: float(v) for k, v in self.items(line).items()}

    def err(self) -> int:
        return int(self.query('ERR?'))

    def ok(self, *lines: str) -> None:
        for line in lines:
            self.send(line)
            assert self.err() == 0, line

    def pending(self, wait: float = 0.2) -> bytes:
        """Bytes that arrive within ``wait`` s (none expected after a command)."""
        if self.buf:
            return self.buf
        ready, _, _ = select.select([self.sock], [], [], wait)
        return self.sock.recv(65536) if ready else b''


@pytest.fixture(scope='module')
def emu():
    e = Emulator(None, '--profile', 'lab').start()
    yield e
    assert e.stop() == 0, e.output()           # SIGTERM: a clean exit


def _counters(port: int) -> dict[str, int]:
    with Raw(port) as c:
        return {k: int(v) for k, v in c.items('XCN?').items()}


def _others(port: int) -> int:
    """Clients the emulator counts besides the asking one. Its count lags a close (the
    handler sees the end of its stream later), so tests wait for the count they know."""
    return _counters(port)['clients'] - 1


def test_every_query_answers_in_gcs_format(emu):
    with Raw(emu.port) as c:
        idn = c.query('*IDN?')
        assert idn.count('\n') == 1 and 'gcs_emulator' in idn and not idn.endswith(' \n')
        expected = {'SVO?': 2, 'SVA?': 2, 'VOL?': 2, 'VMI?': 2, 'VMA?': 2, 'TMN?': 2,
                    'TMX?': 2, 'MOV?': 2, 'POS?': 2, 'ONT?': 2, 'SPA?': 14, 'WSL?': 4,
                    'WTR?': 4, 'WGO?': 4, 'WGI?': 4, 'DRC?': 8, 'DRL?': 8, 'XCN?': 13}
        for query, n in expected.items():
            text = c.query(query)
            lines = text.split('\n')[:-1]
            assert len(lines) == n, (query, text)
            assert all(line.endswith(' ') for line in lines[:-1]), (query, text)
            assert not lines[-1].endswith(' ') and len(parse_items(text)) == n
        assert c.items('SVO? 2') == {'2': '0'}
        assert c.items('POS? 2 1').keys() == {'1', '2'}
        assert c.num('VMI?') == {'1': -100.0, '2': -100.0}
        assert c.num('VMA? 1') == {'1': 100.0}
        assert c.num('TMN?') == {'1': -150.0, '2': -150.0}
        assert c.num('TMX? 2') == {'2': 150.0}
        assert c.items('WTR? 1') == {'1': '1 0'}
        assert c.items('DRC? 1 5') == {'1': '1 1', '5': '1 7'}
        assert c.query('RTR?') == '1\n' and c.query('ERR?') == '0\n'
        header, rows = parse_array(c.query('DRR? 1 5 1 2'), 2)
        assert header['TYPE'] == '1' and header['SEPARATOR'] == '32' and len(rows) == 5
        assert c.pending() == b''


def test_every_command_takes_effect(emu):
    with Raw(emu.port) as c:
        c.ok('WGO 1 0 2 0 3 0 4 0', 'SVO 1 0 2 0', 'SVA 1 5 2 -2.5')
        assert c.num('SVA?') == {'1': 5.0, '2': -2.5}
        assert wait_for(lambda: abs(c.num('VOL? 1')['1'] - 5.0) < 2 * LSB, 10)
        c.ok('SVO 1 1')
        assert c.items('SVO?') == {'1': '1', '2': '0'}
        c.ok('MOV 1 3')
        assert c.num('MOV? 1') == {'1': 3.0}
        assert wait_for(lambda: c.items('ONT? 1') == {'1': '1'}, 10)
        assert abs(c.num('POS? 1')['1'] - 3.0) < 0.05
        c.ok('SPA 1 0x07000300 40')
        assert c.num('SPA? 1 0x07000300') == {'1 0x07000300': 40.0}
        c.ok('SPA 1 0x07000300 50')
        c.ok('WAV 6 X PNT 1 4 1 2 3 4', 'WSL 2 6', 'WTR 2 10 0', 'DRC 8 2 7', 'RTR 2',
             'WGO 2 1')
        assert c.items('WSL? 2') == {'2': '6'} and c.items('WTR? 2') == {'2': '10 0'}
        assert c.items('WGO? 2') == {'2': '1'} and c.query('RTR?') == '2\n'
        assert wait_for(lambda: int(c.items('WGI? 2')['2']) > 8, 10)
        n = int(c.items('DRL? 8')['8'])
        v = np.array(parse_array(c.query(f'DRR? 1 {n} 8'), 1)[1])[:, 0]
        assert set(np.round(v).astype(int)) <= {1, 2, 3, 4} and len(set(np.round(v))) == 4
        assert_allclose(v, quantize(np.round(v), -100.0, 100.0, 16)[0], atol=1e-6)
        c.ok('WGO 2 0')
        assert c.items('WGO? 2') == {'2': '0'} and c.num('SVA? 2')['2'] in (1.0, 2.0, 3.0, 4.0)
        c.send('STP')
        assert c.err() == 10 and c.err() == 0
        c.ok('RTR 1', 'DRC 8 2 8', 'SVO 1 0', 'SVA 1 0 2 0')


@pytest.mark.parametrize('setup, line, code', [
    ((), 'FOO 1', 2),
    ((), 'FOO?', 2),
    ((), 'SVO 1', 1),
    ((), 'SVO 3 1', 15),
    ((), 'POS? 9', 15),
    ((), 'SVO 1 2', 17),
    ((), 'SVA 1 abc', 1),
    (('SVO 1 0',), 'MOV 1 1', 5),
    (('SVO 1 1',), 'MOV 1 1000', 7),
    (('SVO 1 1',), 'SVA 1 1', 79),
    ((), 'SVA 2 500', 17),
    ((), 'SPA 1 0x12345 1', 54),
    ((), 'SPA? 1 0x12345', 54),
    ((), 'WSL 9 1', 212),
    ((), 'WSL 1 99', 212),
    (('WAV 7 X PNT 1 1 0', 'WSL 4 0'), 'WGO 4 1', 212),
    ((), 'WGO 1 7', 17),
    ((), 'WAV 1 X PNT 1 3 1 2', 1),
    ((), 'WAV 1 Y PNT 1 1 1', 1),
    ((), 'DRR? 1 100000000 1', 211),
    ((), 'DRC 9 1 2', 17),
    ((), 'RTR 0', 17),
    ((), 'XFI ERROR 42', 42),
    ((), 'STP', 10),
])
def test_refusals_set_the_gcs_error_code_and_err_resets_it(emu, setup, line, code):
    with Raw(emu.port) as c:
        c.ok('WGO 1 0 2 0 3 0 4 0', *setup)
        c.send(line)
        assert c.err() == code                      # a refused query answers nothing
        assert c.err() == 0
        c.ok('SVO 1 0 2 0')
        assert c.pending() == b''


def test_an_over_long_line_is_dropped_with_error_3(emu):
    with Raw(emu.port) as c:
        c.raw(b'SVA 1 ' + b'1' * (MAX_LINE + 10) + b' 2 7\n')
        assert c.err() == 3
        assert c.num('SVA? 2') != {'2': 7.0}        # nothing of the line was executed
        assert c.query('*IDN?').startswith('piezo_gcs')


def test_several_commands_per_packet_and_one_across_packets(emu):
    with Raw(emu.port) as c:
        c.raw(b'SVA? 1\nSVO? 1\r\n*IDN?\nER')
        assert c.reply().startswith('1=') and c.reply() == '1=0\n'
        assert 'gcs_emulator' in c.reply()
        time.sleep(0.05)
        c.raw(b'R?\n')
        assert c.reply() == '0\n'


def test_several_clients_at_once(emu):
    assert wait_for(lambda: _others(emu.port) == 0, 10)    # earlier tests' clients released
    barrier = threading.Barrier(6)
    failures = []

    def client():
        try:
            with Raw(emu.port) as c:
                barrier.wait(20)
                for _ in range(100):
                    assert c.items('POS? 1 2').keys() == {'1', '2'}
                    assert c.items('SVO?').keys() == {'1', '2'}
                barrier.wait(20)
        except Exception as exc:  # noqa: BLE001 - reported by the main thread
            failures.append(repr(exc))
            barrier.abort()

    threads = [threading.Thread(target=client) for _ in range(5)]
    for t in threads:
        t.start()
    barrier.wait(20)
    assert wait_for(lambda: _others(emu.port) == 5, 10)
    barrier.wait(60)
    for t in threads:
        t.join(30)
    assert not failures, failures
    assert wait_for(lambda: _others(emu.port) == 0, 10)


def test_reply_times_are_counted_without_an_injected_delay(emu):
    """``XCN?`` ``max_reply_us`` / ``slow_replies``: from a line read to its reply sent."""
    with Raw(emu.port) as a, Raw(emu.port) as b:
        a.ok('XFI DELAY 1 0.3')                     # the next reply to another client: b
        assert a.query('*IDN?').startswith('piezo_gcs')
        t0 = time.monotonic()
        assert b.query('*IDN?').startswith('piezo_gcs')
        assert time.monotonic() - t0 >= 0.3         # b waited for the delay ...
        n = a.items('XCN?')
        assert 0 < int(n['max_reply_us']) < 300_000  # ... which is not the emulator's time
        assert 0 <= int(n['slow_replies']) < int(n['commands'])


def test_a_client_disconnecting_mid_command_affects_nobody(emu):
    with Raw(emu.port) as a:
        a.ok('SVO 2 1', 'MOV 2 1.5')
        assert wait_for(lambda: _others(emu.port) == 1, 10)  # a alone
        before = _counters(emu.port)
        with Raw(emu.port) as b:
            b.raw(b'MOV 2 -')                       # half a command, then gone
        with Raw(emu.port) as b:
            b.raw(b'WAV 1 X PNT 1 3 1')
        n = int(a.items('DRL? 1')['1'])
        with Raw(emu.port) as b:
            b.raw(f'DRR? 1 {n} 1 2 3 4 5 6 7 8\n'.encode())  # gone before its reply
        assert a.err() == 0 and a.num('MOV? 2') == {'2': 1.5}
        assert wait_for(lambda: _others(emu.port) == 1, 10)
        after = _counters(emu.port)
        assert after['internal_errors'] == 0 and after['cycles'] > before['cycles']
        assert a.query('*IDN?').startswith('piezo_gcs')
        a.ok('SVO 2 0')


def test_stop_byte_and_stp_stop_the_generators_and_hold_the_outputs(emu):
    with Raw(emu.port) as c:
        c.ok('WGO 1 0 2 0 3 0 4 0', 'SVO 1 1 2 0', 'MOV 1 0',
             'WAV 1 X PNT 1 4 1 2 3 4', 'WAV 2 X PNT 1 4 1 2 3 4', 'WSL 1 1 2 2',
             'WTR 1 50 0 2 50 0', 'WGO 1 1 2 1')
        assert wait_for(lambda: int(c.items('WGI? 1')['1']) > 5, 10)
        c.raw(bytes([24]))
        assert c.err() == 10
        assert c.items('WGO? 1 2') == {'1': '0', '2': '0'}
        target, pos = c.num('MOV? 1')['1'], c.num('POS? 1')['1']
        assert abs(target - pos) < 0.1                      # target := position
        held = c.num('SVA? 2')['2']
        assert held in (1.0, 2.0, 3.0, 4.0)                 # the last open-loop point
        time.sleep(0.1)
        assert abs(c.num('VOL? 2')['2'] - held) < 2 * LSB   # and the output holds it
        c.ok('WGO 1 1 2 1')
        c.raw(b'ERR?\nPOS?' + bytes([24]) + b' 1\n')        # the stop byte inside a line
        assert c.reply() == '0\n'
        assert c.reply().startswith('1=')
        assert c.err() == 10 and c.items('WGO? 1 2') == {'1': '0', '2': '0'}
        c.ok('WGO 1 1 2 1')
        c.send('STP')
        assert c.err() == 10 and c.items('WGO? 1 2') == {'1': '0', '2': '0'}
        c.ok('SVO 1 0', 'SVA 1 0 2 0')


def test_cpu_per_cycle_from_the_process_and_its_own_counters(emu):
    """CPU seconds of the emulator process per device cycle, idle (no client traffic but
    this one): printed; bounded only by the cycle period itself."""
    def cpu() -> float:
        fields = open(f'/proc/{emu.proc.pid}/stat').read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / 100.0   # utime + stime [s]

    c0, k0, t0 = cpu(), _counters(emu.port)['cycles'], time.monotonic()
    time.sleep(2.0)
    c1, k1, t1 = cpu(), _counters(emu.port)['cycles'], time.monotonic()
    per_cycle = (c1 - c0) / (k1 - k0)
    print(f'emulator idle: {per_cycle * 1e6:.1f} us CPU per cycle, '
          f'{(c1 - c0) / (t1 - t0) * 100:.0f} % of a core')
    assert k1 - k0 > 0.2 * 5000 * (t1 - t0)       # it runs (dropped cycles aside)
    assert per_cycle < 200e-6


def test_port_in_use_is_one_clear_line_and_exit_2(emu):
    proc = subprocess.run([sys.executable, '-m', 'piezo_gcs.emulator', '--port', str(emu.port)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr and proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'address already in use' in lines[0] and str(emu.port) in lines[0]


def test_the_cycle_loop_and_each_client_handler_run_on_sched_fifo(emu):
    """The controller's own processor, on a shared machine: the cycle loop and the handler of
    a connected client are SCHED_FIFO at --priority (default 20) where the process may."""
    with emu.client() as c:
        c.query('*IDN?')
        fifo = fifo_threads(emu.proc.pid)
    assert f'priority {emulator.DEFAULT_PRIORITY}' in emu.output()
    if not may_use_fifo():
        pytest.skip('this process may not use SCHED_FIFO: the emulator falls back')
    # the cycle loop and this client's handler (another test's may still be ending), at
    # --priority; not the main thread nor the accept loop
    threads = len(list(Path(f'/proc/{emu.proc.pid}/task').iterdir()))
    assert len(fifo) >= 2 and set(fifo) == {emulator.DEFAULT_PRIORITY}, fifo
    assert threads >= len(fifo) + 2, (threads, fifo)


@pytest.mark.parametrize('value', ['100', '-1'])
def test_a_priority_outside_0_to_99_is_one_clear_line_and_exit_2(value):
    proc = subprocess.run([sys.executable, '-m', 'piezo_gcs.emulator', '--port', '0',
                           '--priority', value], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and '--priority must be in 0..99' in lines[0], proc.stderr


# ------------------------------------------------------------------ streaming, safe state

RATE = 5                     # cycles per point: 1 kHz points at 5 kHz
L = 1000                     # ring length [points]


def _targets(i: np.ndarray) -> np.ndarray:
    return 3.0 * np.sin(2 * np.pi * 5.0 * i * 1e-3)                   # x target [um]


def _volts_y(i: np.ndarray) -> np.ndarray:
    return np.round(4.0 * np.sin(2 * np.pi * 3.0 * i * 1e-3), 4)     # y voltage [V]


def _ff_x(i: np.ndarray) -> np.ndarray:
    return np.round(0.5 + 0.25 * np.sin(2 * np.pi * 2.0 * i * 1e-3), 4)  # x ff [V]


def _write(c: Raw, first: int, last: int) -> None:
    """Points first..last (absolute) into their ring positions, 100 per WAV."""
    s = first
    while s <= last:
        e = min(s + 100, last + 1, (s // L + 1) * L)      # not across the ring's end
        i = np.arange(s, e)
        pos, s = s % L + 1, e
        for t, values in ((1, _targets(i)), (2, _volts_y(i)), (3, _ff_x(i))):
            c.send(f'WAV {t} & PNT {pos} {len(i)} ' + ' '.join(f'{v:.9g}' for v in values))
    assert c.err() == 0


def test_a_stream_written_ahead_is_followed_then_a_silent_host_is_the_safe_state():
    """x closed loop (targets streamed, feedforward streamed), y open loop (voltages
    streamed), one WGO for all three in stream mode; the host writes ahead by WGI? for 2.5
    laps, then goes silent: underruns, then after --host-timeout the safe state (error 73,
    servo off, generators stopped, outputs ramped to 0 V at --ramp-slew)."""
    e = Emulator(None, '--profile', 'lab', '--host-timeout', '0.2', '--ramp-slew', '100').start()
    try:
        with Raw(e.port) as c:
            zeros = ' '.join(['0'] * 100)
            c.ok('SVO 1 1 2 0', 'WSL 1 1 2 2 3 3', f'WTR 1 {RATE} 0 2 {RATE} 0 3 {RATE} 0',
                 f'RTR {RATE}', 'DRC 1 1 1 2 1 2 3 1 8 4 2 7 5 1 7 6 1 9')
            for t in (1, 2, 3):
                c.ok(f'WAV {t} X PNT 1 100 {zeros}',
                     *(f'WAV {t} & PNT {s} 100 {zeros}' for s in range(101, L, 100)))
            _write(c, 0, L - 1)                          # the first lap, before the start
            c.ok('WGO 1 0x1001 2 0x1001 3 0x1001')
            written, deadline = L - 1, time.monotonic() + 60
            while written < 2500:
                assert time.monotonic() < deadline, 'the device does not advance'
                now = int(c.items('WGI? 1')['1'])
                last = min(now + L - 50, 2500)           # within a lap ahead
                if last - written >= 100 or (last == 2500 and last > written):
                    _write(c, written + 1, last)
                    written = last
                time.sleep(0.02)
            assert _counters(e.port)['underrun_points'] == 0
            assert wait_for(lambda: _counters(e.port)['safe_states'] == 1, 20)
            counts = _counters(e.port)
            assert counts['underrun_points'] > 0 and counts['out_of_limit_voltages'] == 0
            assert c.err() == 73 and c.err() == 0
            assert c.items('SVO?') == {'1': '0', '2': '0'}
            assert c.items('WGO? 1 2 3 4') == {'1': '0', '2': '0', '3': '0', '4': '0'}
            assert wait_for(lambda: max(map(abs, c.num('VOL?').values())) < 2 * LSB, 20)
            # the record must reach past the ramp checked below: the outputs can be near 0 V
            # already when the safe state begins, and then VOL? is there before the record
            safe = written + 1 + int(0.2 * 1000) + 5              # underrun + host_timeout
            assert wait_for(lambda: int(c.items('DRL? 1')['1']) > safe + 50, 20)
            n = int(c.items('DRL? 1')['1'])
            rec = np.array(parse_array(c.query(f'DRR? 1 {n} 1 2 3 4 5 6'), 6)[1])
    finally:
        assert e.stop() == 0, e.output()
    i = np.arange(written + 1)
    fresh = rec[:written + 1]
    assert_allclose(fresh[:, 0], _targets(i), atol=1e-7)          # the targets written
    assert_allclose(fresh[:, 2], _ff_x(i), atol=1e-9)             # the feedforward written
    assert_allclose(fresh[:, 3], quantize(_volts_y(i), -100, 100, 16)[0], atol=1e-6)
    err = fresh[200:, 0] - fresh[200:, 1]
    assert np.sqrt(np.mean(err ** 2)) < 0.3, 'x does not follow its targets'
    assert_allclose(fresh[:, 4], fresh[:, 5] + fresh[:, 2], atol=LSB)  # u = servo + ff
    ramp = rec[safe:, [4, 3]]
    assert np.all(np.abs(np.diff(ramp, axis=0)) <= 100.0 * RATE / 5000 + 2 * LSB)
    assert np.all(np.abs(ramp[-1]) < 2 * LSB)
    assert np.all(np.diff(np.abs(ramp), axis=0) <= 2 * LSB)       # toward 0 V


def test_fuzzed_garbage_over_tcp_never_takes_the_emulator_down():
    e = Emulator(None, '--profile', 'paper', '--recorder-points', '2000').start()
    try:
        rng = random.Random(11)
        words = [w for w in FUZZ_WORDS if w != 'XFI']
        socks = [Raw(e.port) for _ in range(3)]
        drained = threading.Event()

        def drain(c: Raw) -> None:              # replies must not block the sender
            try:
                while not drained.is_set():
                    if select.select([c.sock], [], [], 0.1)[0] and not c.sock.recv(65536):
                        return
            except OSError:
                return

        readers = [threading.Thread(target=drain, args=(c,), daemon=True) for c in socks]
        for t in readers:
            t.start()
        for k in range(600):
            c = socks[k % 3]
            roll = rng.random()
            if roll < 0.3:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
            else:
                line = ' '.join([rng.choice(words)] + [rng.choice(FUZZ_ARGS[:-3])
                                                       for _ in range(rng.randrange(0, 7))])
                data = line.encode('ascii') + rng.choice([b'\n', b'\r\n', b'', b'\x18\n'])
            c.raw(data)
        socks[0].raw(b'X' * (MAX_LINE + 100))
        socks[1].raw(b'MOV 1 ')
        socks[1].sock.close()                   # gone mid-line
        drained.set()
        for t in readers:
            t.join(5)
        for c in socks[2:]:
            c.sock.close()
        socks[0].sock.close()
        with Raw(e.port) as c:
            assert c.query('*IDN?').startswith('piezo_gcs')
            assert int(c.items('XCN?')['internal_errors']) == 0
        assert e.proc.poll() is None
        e.proc.send_signal(signal.SIGINT)
        assert e.proc.wait(30) == 0, e.output()
    finally:
        e.stop()
