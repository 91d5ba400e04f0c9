"""A small GCS 2.0 client over TCP (ROS-free): commands, queries, errors, arrays.

One connection, one request at a time. Any timeout, garbled or truncated reply leaves the
byte stream in an unknown state (a late reply would be read as the answer to the next
query), so the client closes the connection then and raises; the caller reconnects. Replies
are ASCII; a byte that is not is a garbled reply.

    with GcsClient('127.0.0.1', 50000) as c:
        c.command('SVO 1 1')          # sends, then asks ERR?: GcsError if refused
        c.axes('POS?')                # {'1': 12.5, '2': 0.0} [um]
"""
from __future__ import annotations

import socket
import time

from piezo_msgs_py.stats import Histogram

from .protocol import (
    DEFAULT_PORT,
    GcsError,
    parse_array,
    parse_items,
    parse_number,
    ProtocolError,
    reply_complete,
    STOP_BYTE,
)

MAX_REPLY_BYTES = 16 * 1024 * 1024
"""A reply longer than this is garbled (the largest DRR? the bridge asks is about 100 kB)."""


class GcsTimeout(TimeoutError):
    """No complete reply within the timeout."""


class GcsClient:
    """A connection to a GCS controller.

    Parameters
    ----------
    host, port : the controller's address (PI's default port 50000)
    timeout : seconds a connect or a reply may take before :class:`GcsTimeout`
    """

    def __init__(self, host: str = '127.0.0.1', port: int = DEFAULT_PORT,
                 timeout: float = 1.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout
        self.sock: socket.socket | None = None
        self._buf = b''
        self.round_trips = 0
        self.reply_time = Histogram(limit=1.0, resolution=1e-5)
        """Send to complete reply of each query (or batch of ``queries``) [s]."""

    # connection ---------------------------------------------------------------------------

    def connect(self) -> 'GcsClient':
        """Open the connection (ConnectionError / OSError if nobody listens)."""
        self.close()
        sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock, self._buf = sock, b''
        return self

    @property
    def connected(self) -> bool:
        return self.sock is not None

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            finally:
                self.sock = None
                self._buf = b''

    def __enter__(self) -> 'GcsClient':
        return self if self.connected else self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    # requests -----------------------------------------------------------------------------

    def send(self, line: str) -> None:
        """Send one command line (no reply is read)."""
        self._send((line + '\n').encode('ascii'))

    def stop(self) -> None:
        """Send the stop byte (#24): the controller stops everything."""
        self._send(STOP_BYTE)

    def query(self, line: str, timeout: float | None = None) -> str:
        """Send a query and return its whole reply (every line, LF-terminated)."""
        t0 = time.monotonic()
        self.send(line)
        reply = self._read_reply(line, self.timeout if timeout is None else timeout)
        self.reply_time.add(time.monotonic() - t0)
        return reply

    def queries(self, lines: list[str], timeout: float | None = None) -> list[str]:
        """Send several queries at once and return their replies in order (one round trip
        instead of one each: the controller answers in the order it was asked)."""
        if not lines:
            return []
        t0 = time.monotonic()
        self._send(''.join(line + '\n' for line in lines).encode('ascii'))
        t = self.timeout if timeout is None else timeout
        replies = [self._read_reply(line, t) for line in lines]
        self.reply_time.add(time.monotonic() - t0)
        return replies

    def error(self) -> int:
        """``ERR?``: the last error code (the controller resets it to 0)."""
        reply = self.query('ERR?').strip()
        try:
            return int(reply)
        except ValueError:
            self.close()
            raise ProtocolError(f'ERR? replied {reply!r}') from None

    def command(self, line: str) -> None:
        """Send a command, then ``ERR?``: :class:`GcsError` if the controller refused it."""
        self.send(line)
        code = self.error()
        if code:
            raise GcsError(code, line.split()[0])

    def items(self, line: str) -> dict[str, str]:
        """A query's reply as {item: value}."""
        reply = self.query(line)
        try:
            return parse_items(reply)
        except ProtocolError:
            self.close()
            raise

    def axes(self, line: str, axes=('1', '2')) -> dict[str, float]:
        """A per-axis query (``POS?``, ``VOL?`` ...) as {axis: number}; every axis asked for
        must be in the reply."""
        items = self.items(f'{line} {" ".join(axes)}')
        try:
            return {a: parse_number(items[a], f'{line} axis {a}') for a in axes}
        except KeyError as exc:
            self.close()
            raise ProtocolError(f'{line}: no item for axis {exc.args[0]}') from None
        except ProtocolError:
            self.close()
            raise

    def array(self, line: str, columns: int, timeout: float | None = None):
        """A query answered with a GCS array (``DRR?``): (header, rows)."""
        reply = self.query(line, timeout)
        try:
            return parse_array(reply, columns)
        except ProtocolError:
            self.close()
            raise

    # the byte stream ----------------------------------------------------------------------

    def _send(self, data: bytes) -> None:
        if self.sock is None:
            raise ConnectionError(f'not connected to {self.host}:{self.port}')
        try:
            self.sock.sendall(data)
        except OSError:
            self.close()
            raise

    def _read_reply(self, what: str, timeout: float) -> str:
        if self.sock is None:
            raise ConnectionError(f'not connected to {self.host}:{self.port}')
        deadline = time.monotonic() + timeout
        while True:
            end = _reply_end(self._buf)
            if end is not None:
                raw, self._buf = self._buf[:end], self._buf[end:]
                self.round_trips += 1
                try:
                    return raw.decode('ascii')
                except UnicodeDecodeError:
                    self.close()
                    raise ProtocolError(f'{what}: reply is not ASCII: {raw[:60]!r}') from None
            if len(self._buf) > MAX_REPLY_BYTES:
                self.close()
                raise ProtocolError(f'{what}: reply longer than {MAX_REPLY_BYTES} bytes')
            left = deadline - time.monotonic()
            if left <= 0:
                got = self._buf
                self.close()
                raise GcsTimeout(f'{what}: no complete reply within {timeout:g} s '
                                 f'({len(got)} bytes: {got[:60]!r})')
            try:
                self.sock.settimeout(left)
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                self.close()
                raise
            if not chunk:
                self.close()
                raise ConnectionError(f'{what}: the controller closed the connection')
            self._buf += chunk


def _reply_end(buf: bytes) -> int | None:
    """Index just past the first complete reply in ``buf`` (an LF not preceded by a space)."""
    start = 0
    while True:
        i = buf.find(b'\n', start)
        if i < 0:
            return None
        if i == 0 or buf[i - 1:i] != b' ':
            return i + 1
        start = i + 1


__all__ = ['GcsClient', 'GcsError', 'GcsTimeout', 'ProtocolError', 'reply_complete']
