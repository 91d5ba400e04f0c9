"""A small client of the Foxglove WebSocket protocol (``websockets``), for tests and the bench.

It speaks what the Foxglove app speaks to a live view: the ``foxglove.sdk.v1`` (or
``foxglove.websocket.v1``) subprotocol, the server's ``serverInfo`` and ``advertise``, a
``subscribe`` op, and binary ``messageData`` frames (opcode 1, subscription id u32, log time
u64 ns, payload; little endian).
"""
from __future__ import annotations

import json
import struct
import time

SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
_MESSAGE_DATA = struct.Struct('<BIQ')


class LiveClient:
    """One client connection to ``url`` (``ws://host:port``); use as a context manager."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        from websockets.sync.client import connect
        # entered by hand: the connection lives until close() (websockets 17 warns otherwise)
        self.ws = connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=timeout,
                          max_size=None).__enter__()
        self.server_info: dict = {}
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self._sub_topic: dict[int, str] = {}
        self._next_sub = 1
        deadline = time.monotonic() + timeout
        while not self.server_info or not self.channels:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError('no serverInfo/advertise from the live view')
            self._handle(self.ws.recv(timeout=remaining))

    def _handle(self, frame):
        """A text frame updates serverInfo/channels (returns None); a messageData frame
        returns (topic, log_time_ns, decoded JSON)."""
        if isinstance(frame, str):
            op = json.loads(frame)
            if op.get('op') == 'serverInfo':
                self.server_info = op
            elif op.get('op') == 'advertise':
                for ch in op['channels']:
                    self.channels[ch['topic']] = ch
            elif op.get('op') == 'unadvertise':
                ids = set(op['channelIds'])
                self.channels = {t: c for t, c in self.channels.items() if c['id'] not in ids}
            return None
        opcode, sub, log_time = _MESSAGE_DATA.unpack_from(frame, 0)
        if opcode != 1 or sub not in self._sub_topic:
            return None
        return self._sub_topic[sub], log_time, json.loads(bytes(frame[_MESSAGE_DATA.size:]))

    def subscribe(self, *topics: str) -> None:
        """Subscribe to the channels of these topics (KeyError if one is not advertised)."""
        subs = []
        for topic in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._sub_topic[sid] = topic
            subs.append({'id': sid, 'channelId': self.channels[topic]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def receive(self, seconds: float, until=None) -> list[tuple[str, int, dict]]:
        """Messages (topic, log time [ns], message) received within ``seconds``, or until
        ``until(messages)`` is true."""
        out: list[tuple[str, int, dict]] = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until(out)):
            try:
                got = self._handle(self.ws.recv(timeout=max(0.0, deadline - time.monotonic())))
            except TimeoutError:
                break
            if got is not None:
                out.append(got)
        return out

    def drop(self) -> None:
        """Vanish without a closing handshake (a browser tab killed, a cable pulled)."""
        import socket
        sock = self.ws.socket
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        sock.close()

    def close(self) -> None:
        """Close cleanly."""
        self.ws.close()

    def __enter__(self) -> 'LiveClient':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
