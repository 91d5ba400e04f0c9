"""``piezo-lab bench`` section ``gcs``: the GCS link and the bridge, against same-run floors.

- ``device_cycle_us``: one servo cycle of the emulated controller in this process, worst
  case (both servos on, four stream generators, the recorder every cycle), against the 200 us
  of its 5 kHz cycle.
- ``tcp_floor``: a bare TCP request/reply on loopback (a one-line echo server process, the
  same socket options as the client): the round trip no GCS exchange can beat.
- ``query``: ``POS?`` round trips to a ``gcs_emulator`` process, idle and while it streams
  (its servo cycle running, a host writing 1 kHz of points).
- ``stream``: wave points per second the link takes (``WAV`` of 100 points then one
  ``ERR?``, back to back) against the 4 x 1000 points per second a 1 kHz stream needs.
- ``recorder``: ``DRR?`` blocks of 10 periods (6 record tables) read per second.
- ``bridge``: the realtime graph through ``gcs_bridge`` + ``gcs_emulator`` (the graph
  section's experiment: lab, feedback, tracking), its deadline misses, RMS error and CPU
  per period of each process, beside the simulated stage's run of the same bench.
"""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from .bench_realtime import realtime_run

ECHO = r'''
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("127.0.0.1", 0)); s.listen(1); print(s.getsockname()[1], flush=True)
c, _ = s.accept(); c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
buf = b""
while True:
    d = c.recv(65536)
    if not d:
        break
    buf += d
    while b"\n" in buf:
        line, buf = buf.split(b"\n", 1)
        c.sendall(b"1=0.000000\n")
'''


def _percentiles(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1e6
    return dict(p50_us=float(np.percentile(a, 50)), p99_us=float(np.percentile(a, 99)),
                max_us=float(a.max()), n=len(a))


def tcp_floor(n: int) -> dict:
    """Round trips of one short line to an echo server process on loopback."""
    import socket
    proc = subprocess.Popen([sys.executable, '-c', ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        with socket.create_connection(('127.0.0.1', port), timeout=5.0) as s:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            out = []
            for _ in range(n):
                t0 = time.perf_counter()
                s.sendall(b'POS? 1\n')
                buf = b''
                while not buf.endswith(b'\n'):
                    buf += s.recv(65536)
                out.append(time.perf_counter() - t0)
        return _percentiles(out)
    finally:
        proc.kill()
        proc.wait()


def _queries(client, n: int) -> dict:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        client.query('POS? 1')
        out.append(time.perf_counter() - t0)
    return _percentiles(out)


def device_cycle(cycles: int) -> dict:
    """Cost of one emulated servo cycle, worst case, in this process."""
    from piezo_gcs.device import EmulatedController
    d = EmulatedController('lab', 5000.0, host_timeout=10.0)
    pts = ' '.join(['0'] * 1000)
    for line in ('SVO 1 1 2 1', *(f'WAV {t} X PNT 1 1000 {pts}' for t in (1, 2, 3, 4)),
                 'WGO 1 0x1001 2 0x1001 3 0x1001 4 0x1001'):
        d.handle(line, 'bench')
    d.run_cycles(100)
    out = []
    for _ in range(min(cycles, 900)):
        t0 = time.perf_counter()
        d.run_cycles(1)
        out.append(time.perf_counter() - t0)
    return dict(**_percentiles(out), cycle_period_us=200.0)


def link(seconds: float) -> dict:
    """The ``tcp_floor``, ``query``, ``stream`` and ``recorder`` figures on a fresh emulator."""
    from piezo_gcs.client import GcsClient
    from piezo_gcs.stream import ControllerStream, StreamConfig

    from .graph import free_port
    n = int(200 * seconds)
    port = free_port()
    emu = subprocess.Popen([sys.executable, '-m', 'piezo_gcs.emulator', '--port', str(port),
                            '--profile', 'lab'], stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(600):
            if 'listening on' in (emu.stdout.readline() or ''):
                break
        # the floor with the emulator running too: the machine in the same state (a lone
        # echo pair on an otherwise idle VM pays the CPUs' wake-up from idle instead)
        floor = tcp_floor(n)
        client = GcsClient('127.0.0.1', port, 2.0).connect()
        idle = _queries(client, n)
        cfg = StreamConfig(period=1e-3, table_points=2000, write_ahead=50)
        stream = ControllerStream(client, cfg)
        stream.open()
        stream.configure(closed_loop=False, gains=None)
        stream.prepare(0)
        stream.write(0, np.zeros((51, 2)), np.zeros((51, 2)))
        stream.start()
        # the link's rate: points of 4 tables written back to back within the write-ahead
        t0 = time.perf_counter()
        points = 0
        while time.perf_counter() - t0 < seconds:
            k = stream.output_period()
            last = k + cfg.write_ahead
            m = last - stream.written
            if m > 0:
                stream.write(stream.written + 1, np.zeros((m, 2)), np.zeros((m, 2)))
            # and a full block of 100 points rewritten (the rate the link could carry)
            t = (k + 1) % (cfg.table_points - 100) + 1
            for table in (1, 2, 3, 4):
                client.send(f'WAV {table} & PNT {t} 100 ' + ' '.join(['0'] * 100))
            if client.error() == 0:
                points += 400
        rate = points / (time.perf_counter() - t0)
        busy = _queries(client, n)
        stream.stop()  # the recorder goes on recording
        # recorder blocks of 10 periods
        blocks, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            total = int(client.items('DRL? 1')['1'])
            client.array(f'DRR? {max(1, total - 9)} 10 1 2 3 4 5 6', 6)
            blocks += 1
        block_rate = blocks / (time.perf_counter() - t0)
        client.close()
    finally:
        emu.terminate()
        emu.wait(10)
    return dict(device_cycle=device_cycle(900), tcp_floor=floor, query_idle=idle,
                query_streaming=busy,
                stream_points_per_s=rate, stream_needed_points_per_s=4000.0,
                recorder_blocks_per_s=block_rate, recorder_block_periods=10)


def bench_gcs(quick: bool, domain_id: int, sim_run: dict | None) -> dict:
    """The ``gcs`` section; ``sim_run``: the graph section's realtime run of the simulated
    stage (the same experiment), for the bridge's figures beside it."""
    out = link(2.0 if quick else 5.0)
    run = realtime_run(10.0 if quick else 60.0, domain_id, profile='lab',
                       controller='feedback', stage='emulator')
    out['bridge'] = run
    if sim_run is not None:
        out['sim'] = {k: sim_run[k] for k in ('deadline_miss_fraction', 'rms_error_nm',
                                              'cpu_us_per_period')}
        out['rms_ratio_vs_sim'] = run['rms_error_nm'] / sim_run['rms_error_nm']
        out['bridge_adds_cpu_us_per_period'] = (
            run['cpu_us_per_period'].get('gcs_bridge', float('nan'))
            + run['cpu_us_per_period'].get('gcs_emulator', float('nan'))
            - sim_run['cpu_us_per_period'].get('dahl_plant', float('nan')))
    return out


def markdown(g: dict) -> list[str]:
    """Rows of the ``gcs`` section for the bench's table."""
    f, i, b = g['tcp_floor'], g['query_idle'], g['query_streaming']
    c = g['device_cycle']
    rows = ['', 'GCS link (loopback, `gcs_emulator` process):', '',
            '| figure | p50 [us] | p99 [us] |', '|---|---|---|',
            f'| emulated servo cycle, worst case (of {c["cycle_period_us"]:.0f}) | '
            f'{c["p50_us"]:.0f} | {c["p99_us"]:.0f} |',
            f'| bare TCP request/reply (floor) | {f["p50_us"]:.0f} | {f["p99_us"]:.0f} |',
            f'| `POS?` round trip, emulator idle | {i["p50_us"]:.0f} | {i["p99_us"]:.0f} |',
            f'| `POS?` round trip, emulator streaming | {b["p50_us"]:.0f} | '
            f'{b["p99_us"]:.0f} |', '',
            f'Stream: {g["stream_points_per_s"]:.0f} wave points/s taken (a 1 kHz stream needs '
            f'{g["stream_needed_points_per_s"]:.0f}); recorder: '
            f'{g["recorder_blocks_per_s"]:.0f} blocks of {g["recorder_block_periods"]} '
            'periods read per second (a 1 kHz stream needs 100).']
    r = g['bridge']
    rows += ['', 'The realtime graph through gcs_bridge + gcs_emulator (lab, feedback, tracking, '
             f'{r["duration_s"]:g} s): deadline misses {100 * r["deadline_miss_fraction"]:.2f} %'
             f', lost periods {r.get("lost_periods", 0)}, CPU steal '
             f'{100 * r.get("cpu_steal_fraction", float("nan")):.2f} % (at most '
             f'{r.get("cpu_steal_max_ms_per_50ms", float("nan")):.0f} ms within 50 ms), '
             'RMS tracking error '
             f'{r["rms_error_nm"]:.2f} nm'
             + (f' ({g["rms_ratio_vs_sim"]:.2f} x the simulated stage\'s '
                f'{g["sim"]["rms_error_nm"]:.2f} nm in the same bench; target <= 1.5 x)'
                if 'sim' in g else '')
             + '; CPU per period: ' + ', '.join(f'{n} {v:.0f} us'
                                                for n, v in r['cpu_us_per_period'].items())
             + (f'; the bridge and emulator together cost '
                f'{g["bridge_adds_cpu_us_per_period"]:+.0f} us per period against dahl_plant'
                if 'bridge_adds_cpu_us_per_period' in g else '') + '.']
    t = r.get('block_timing') or {}
    if 'block_gap_max_us' in t:
        rows += ['', f'The bridge\'s blocks: from one block\'s start to the next p50 '
                 f'{t["block_gap_p50_us"]:.0f} / p99 {t["block_gap_p99_us"]:.0f} / max '
                 f'{t["block_gap_max_us"]:.0f} us; a block (its round trips) p50 '
                 f'{t.get("block_time_p50_us", float("nan")):.0f} / max '
                 f'{t.get("block_time_max_us", float("nan")):.0f} us; written ahead p50 '
                 f'{t.get("write_lead_p50_us", float("nan")) / 1e3:.1f} ms (a gap beyond the '
                 'write-ahead less one block lets the controller output unwritten points).']
    if 'reply_time_max_us' in t:
        e = r.get('emulator_counters') or {}
        rows[-1] += (f' A reply, sent to received by the bridge: p50 '
                     f'{t["reply_time_p50_us"]:.0f} / p99 {t["reply_time_p99_us"]:.0f} / max '
                     f'{t["reply_time_max_us"]:.0f} us'
                     + (f'; in the emulator, line read to reply sent: max '
                        f'{e["max_reply_us"]} us, {e["slow_replies"]} of {e["commands"]} '
                        'commands over 1 ms' if 'max_reply_us' in e else '') + '.')
    return rows
