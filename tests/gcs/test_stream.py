"""The bridge's device side without ROS: a stream of wave points written ahead of a real
emulator process over TCP, and its data recorder read back in blocks."""
import time

from gcs_helpers import Emulator
import numpy as np
import pytest

from piezo_gcs.client import GcsClient
from piezo_gcs.protocol import GcsError
from piezo_gcs.stream import ControllerStream, StreamConfig

TS = 1e-3


@pytest.fixture
def emulator():
    """A fresh emulator per test: one test's stream (an underrun, an error code) must not
    be the next one's."""
    emu = Emulator(None, '--profile', 'paper').start()
    yield emu
    assert emu.stop() == 0, emu.output()


def _run(stream: ControllerStream, target, seconds: float, block: float = 0.01):
    """Write ``target(k)`` [m] ahead as the bridge does and collect the recorder's rows."""
    rows = {}
    k_end = int(seconds / TS)
    while True:
        k = stream.output_period()
        last = min(k + stream.cfg.write_ahead, k_end + stream.cfg.write_ahead)
        n = last - stream.written
        if n > 0:
            ks = np.arange(stream.written + 1, last + 1)
            assert stream.write(ks[0], np.array([target(j) for j in ks]), np.zeros((n, 2))) == 0
        k0, data = stream.recorded()
        rows.update({k0 + i: row for i, row in enumerate(data)})
        if k >= k_end:
            return rows
        time.sleep(block)


def test_a_stream_written_ahead_is_output_and_recorded_once_per_period(emulator):
    """Closed loop on the controller's own servo: the ring (400 points) wraps several times,
    the recorder has one row per period, and the position follows the targets written.
    Written 150 periods (0.15 s) ahead: this process is not prioritised, and beside a
    CPU-bound one the scheduler may hold it for tens of ms."""
    client = GcsClient('127.0.0.1', emulator.port, 1.0)
    stream = ControllerStream(client, StreamConfig(period=TS, table_points=400,
                                                   write_ahead=150))
    info = stream.open()
    assert info.cycle_s > 0 and info.u_min[0] < 0 < info.u_max[0]
    stream.configure(closed_loop=True, gains=None)
    stream.prepare(0)

    def target(k):  # a 20 um, 2 Hz sine on x, 10 um on y
        t = k * TS
        return np.array([20e-6 * np.sin(2 * np.pi * 2 * t), 10e-6 * np.sin(2 * np.pi * t)])

    n0 = stream.cfg.write_ahead + 1
    stream.write(0, np.array([target(k) for k in range(n0)]), np.zeros((n0, 2)))
    stream.start()
    rows = _run(stream, target, 1.5)
    ks = sorted(rows)
    assert ks[0] == 0 and ks == list(range(ks[0], ks[-1] + 1)), 'a period is missing'
    assert len(ks) >= 1500
    y = np.array([rows[k][:2] for k in ks])
    r = np.array([target(k) for k in ks])
    late = slice(300, None)  # after the servo's transient
    err = np.sqrt(np.mean((y[late] - r[late]) ** 2, axis=0))
    assert np.all(err < 0.3e-6), err  # the servo alone, no feedforward (seen: 0.09 um)
    u = np.array([rows[k][2:4] for k in ks])
    assert np.all(u >= info.u_min[0]) and np.all(u <= info.u_max[0])
    stream.stop()  # before anything else: the points written run out a write-ahead later
    assert emulator.counters()['underrun_points'] == 0
    client.close()


def test_a_write_out_of_order_is_refused_before_the_wire(emulator):
    client = GcsClient('127.0.0.1', emulator.port, 1.0)
    stream = ControllerStream(client, StreamConfig(period=TS))
    stream.open()
    stream.configure(closed_loop=False, gains=None)
    stream.prepare(100)
    with pytest.raises(ValueError, match='after 99'):
        stream.write(105, np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(GcsError) as err:  # a refused command raises with its code
        client.command('SVO 7 1')
    assert err.value.code == 15
    client.close()
