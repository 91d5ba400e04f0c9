"""An emulator process on a free port, for the GCS tests (real TCP, a real process)."""
from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import tempfile
import time

from piezo_gcs.client import GcsClient
from piezo_gcs.emulator import read_counters
from piezo_lab.graph import free_port


class Emulator:
    """``python -m piezo_gcs.emulator`` on ``port`` (default a free one) until :meth:`stop`."""

    def __init__(self, port: int | None = None, *args: str) -> None:
        self.port = free_port() if port is None else port
        self.args = args
        self.log = Path(tempfile.mkdtemp(prefix='gcs-emulator-')) / 'emulator.log'
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 30.0) -> 'Emulator':
        fh = open(self.log, 'ab')
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'piezo_gcs.emulator', '--port', str(self.port), *self.args],
            stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        fh.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if 'listening on' in self.log.read_text(errors='replace'):
                return self
            if self.proc.poll() is not None:
                raise RuntimeError(f'emulator exited {self.proc.returncode}: {self.output()}')
            time.sleep(0.05)
        raise RuntimeError(f'emulator not listening after {timeout} s: {self.output()}')

    def client(self, timeout: float = 2.0) -> GcsClient:
        return GcsClient('127.0.0.1', self.port, timeout).connect()

    def counters(self) -> dict[str, int]:
        """The emulator's own counters (``XCN?``, an emulator-only query)."""
        return read_counters(self.port)

    def output(self) -> str:
        return self.log.read_text(errors='replace')

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.wait()
