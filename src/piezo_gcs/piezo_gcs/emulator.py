"""``gcs_emulator``: the emulated GCS 2.0 controller (``piezo_gcs.device``) over TCP, in real
time (docs/gcs.md).

Threads: an accept loop (``socketserver``), one handler per client, and the cycle loop that
every ~1 ms runs the servo cycles due by the monotonic clock (never ahead of it). The device
takes its own lock per command and per block of cycles, so a client's command lands between
two cycles.

A handler reads lines ending in LF (several per packet, or one across packets; a CR before
the LF is dropped), executes them in order and sends each query's reply. The stop byte 24 is
executed where it falls in the byte stream (the lines before it first; a line around it
keeps its other bytes). A line longer than ``device.MAX_LINE`` is dropped (error 3). A client
that disconnects, even mid-line, changes nothing on the device (its partial line is
discarded).

Priority: a controller's firmware has its own processor; the emulator shares the host's. Its
cycle loop and client handlers run on SCHED_FIFO (``--priority``, above the bridge's block
loop; 0: normal scheduling), with the garbage collector frozen after start-up, so the host's
processes on the same cores cannot hold back the controller: a write the bridge sent in time
is taken in time. The cycle loop sleeps between its blocks (it uses about 40 % of one core at
5 kHz), so it does not starve the others.

Real time: a cycle run more than ``LATE_S`` after its due time is counted late (``XCN?``
``late_cycles``, ``late_blocks`` per block with any); a backlog beyond ``MAX_BACKLOG_S`` (the
process was stopped or starved) is dropped rather than run faster than real time
(``slipped_cycles``): the device's time then lags the wall clock by that much.
"""
from __future__ import annotations

import argparse
import errno
import itertools
import signal
import socket
import socketserver
import sys
import threading
import time

from piezo_msgs_py.realtime import fifo_priority, realtime_setup

from .device import EmulatedController, MAX_LINE
from .protocol import DEFAULT_PORT, STOP_BYTE

BLOCK_S = 1e-3
"""The cycle loop wakes every this many seconds [s]."""
LATE_S = 5e-3
"""A cycle run more than this after its due time is late [s]."""
DEFAULT_PRIORITY = 20
"""SCHED_FIFO priority of the cycle loop and client handlers (the bridge's block loop: 10)."""
MAX_BACKLOG_S = 0.2
"""A backlog of cycles beyond this is dropped, not run faster than real time [s]."""


class CycleLoop(threading.Thread):
    """Runs ``device``'s cycles in real time in blocks of about :data:`BLOCK_S` until
    ``stop`` is set."""

    def __init__(self, device: EmulatedController, stop: threading.Event,
                 priority: int = 0) -> None:
        super().__init__(name='gcs-cycles', daemon=True)
        self.device = device
        self.stop = stop
        self.priority = priority

    def run(self) -> None:
        # what it could do, in one line (a process that may not use SCHED_FIFO falls back)
        print(f'gcs_emulator: cycle loop: {realtime_setup(self.priority, -1)}', flush=True)
        dev, hz = self.device, self.device.cycle_hz
        per_block = max(1, round(hz * BLOCK_S))
        max_backlog = max(per_block, int(hz * MAX_BACKLOG_S))
        late_cycles = round(hz * LATE_S)
        t0 = time.monotonic()
        done = 0
        while not self.stop.is_set():
            now = time.monotonic()
            n = int((now - t0) * hz) - done
            if n > 0:
                late = max(0, min(n, int((now - t0) * hz) - late_cycles - done))
                slipped = 0
                if n > max_backlog:              # starved: drop the backlog, keep real time
                    slipped = n - per_block
                    t0 += slipped / hz
                    n = per_block
                dev.run_cycles(n)
                done += n
                if late or slipped:
                    dev.note_timing(late, 1 if late else 0, slipped)
            delay = t0 + (done + per_block) / hz - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)


class ClientHandler(socketserver.BaseRequestHandler):
    """One client connection: lines in, replies out (see the module docstring)."""

    _ids = itertools.count(1)

    def handle(self) -> None:
        dev: EmulatedController = self.server.device
        sock: socket.socket = self.request
        cid = next(self._ids)
        if self.server.priority > 0:
            fifo_priority(self.server.priority)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        dev.connect(cid)
        self._buf = b''
        self._skipping = False          # dropping an over-long line until its LF
        try:
            while True:
                data = sock.recv(65536)
                if not data:
                    return
                t_in = time.monotonic()
                segments = data.split(STOP_BYTE)
                for i, segment in enumerate(segments):
                    if i:
                        dev.stop(cid)
                    if segment:
                        self._feed(dev, sock, cid, segment, t_in)
        except OSError:
            return                      # reset, broken pipe: this client only
        except Exception as exc:  # noqa: BLE001 - one client's failure must not end the server
            print(f'gcs_emulator: client {cid}: {type(exc).__name__}: {exc}', file=sys.stderr,
                  flush=True)
        finally:
            dev.disconnect(cid)

    def _feed(self, dev: EmulatedController, sock: socket.socket, cid: int,
              data: bytes, t_in: float) -> None:
        if self._skipping:
            i = data.find(b'\n')
            if i < 0:
                return
            self._skipping = False
            data = data[i + 1:]
        lines = (self._buf + data).split(b'\n')
        self._buf = lines.pop()
        for raw in lines:
            reply, delay = dev.respond(raw.decode('ascii', 'replace').rstrip('\r'), cid)
            if reply is not None:
                if delay > 0.0:
                    time.sleep(delay)
                sock.sendall(reply.encode('ascii', 'replace'))
                dev.note_reply(time.monotonic() - t_in - delay)
        if len(self._buf) > MAX_LINE:
            self._buf = b''
            self._skipping = True
            dev.refuse(3)


def read_counters(port: int, host: str = '127.0.0.1', timeout: float = 2.0) -> dict[str, int]:
    """A running emulator's own counters (``XCN?``, an emulator-only query); raises what
    ``GcsClient`` raises (OSError for a refused or lost connection or a timeout)."""
    from .client import GcsClient
    with GcsClient(host, port, timeout).connect() as c:
        return {k: int(float(v)) for k, v in c.items('XCN?').items()}


class EmulatorServer(socketserver.ThreadingTCPServer):
    """The accept loop; one daemon thread per client."""

    allow_reuse_address = True          # a restart can bind while old sockets are TIME_WAIT
    daemon_threads = True
    block_on_close = False

    def __init__(self, address: tuple[str, int], device: EmulatedController,
                 priority: int = 0) -> None:
        self.device = device
        self.priority = priority        # SCHED_FIFO of each client's handler (0: normal)
        super().__init__(address, ClientHandler)


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``gcs_emulator``."""
    p = argparse.ArgumentParser(prog='gcs_emulator', description=__doc__.splitlines()[0])
    p.add_argument('--host', default='127.0.0.1', help='address to listen on')
    p.add_argument('--port', type=int, default=DEFAULT_PORT,
                   help='TCP port (PI: 50000; 0: any free port, printed)')
    p.add_argument('--profile', choices=('paper', 'lab'), default='lab',
                   help='stage model profile')
    p.add_argument('--cycle-hz', type=float, default=5000.0, help='servo cycle [Hz]')
    p.add_argument('--host-timeout', type=float, default=0.1,
                   help='underrun time before the safe state [s]')
    p.add_argument('--ramp-slew', type=float, default=200.0,
                   help='safe-state ramp of the outputs to 0 V [V/s]')
    p.add_argument('--recorder-points', type=int, default=100000,
                   help='points each record table keeps (ring)')
    p.add_argument('--seed', type=int, default=1, help='sensor-noise seed')
    p.add_argument('--priority', type=int, default=DEFAULT_PRIORITY,
                   help='SCHED_FIFO priority of the cycle loop and the client handlers '
                        '(1..99, where the process may; 0: normal scheduling)')
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM (exit 0); 2 if it cannot start."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if '--ros-args' in argv:  # started as a launch_ros Node: not a ROS node, none apply
        argv = argv[:argv.index('--ros-args')]
    args = build_parser().parse_args(argv)
    if not 0 <= args.priority <= 99:
        print(f'gcs_emulator: --priority must be in 0..99, got {args.priority}',
              file=sys.stderr, flush=True)
        return 2
    try:
        device = EmulatedController(args.profile, args.cycle_hz, args.host_timeout,
                                    args.ramp_slew, args.recorder_points, args.seed)
        # load the plant's compiled kernels now, not in the first real-time block
        EmulatedController(args.profile, args.cycle_hz, recorder_points=1).run_cycles(2)
    except ValueError as exc:
        print(f'gcs_emulator: {exc}', file=sys.stderr, flush=True)
        return 2
    try:
        server = EmulatorServer((args.host, args.port), device, args.priority)
    except OSError as exc:
        reason = ('address already in use' if exc.errno == errno.EADDRINUSE
                  else exc.strerror or str(exc))
        print(f'gcs_emulator: cannot listen on {args.host}:{args.port}: {reason}',
              file=sys.stderr, flush=True)
        return 2
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    sys.setswitchinterval(1e-3)        # a client thread yields the GIL to the cycles sooner
    loop = CycleLoop(device, stop, args.priority)
    loop.start()
    accept = threading.Thread(target=server.serve_forever, kwargs={'poll_interval': 0.2},
                              name='gcs-accept', daemon=True)
    accept.start()
    host, port = server.server_address[:2]
    print(f'gcs_emulator listening on {host}:{port} (profile {args.profile}, cycle '
          f'{args.cycle_hz:g} Hz, priority {args.priority or "normal"})', flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        # stopping already: a second SIGINT (Ctrl-C in a terminal reaches the whole process
        # group, and `ros2 launch` sends its own) must not kill the process while it exits;
        # Python's finalization puts the default handler back, which would end it as -2
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        server.shutdown()
        server.server_close()
        loop.join(2.0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
