"""The live view's Foxglove WebSocket server (``foxglove-sdk``), without ROS.

:class:`LiveServer` starts the SDK's server on ``host:port`` with a context of its own and one
JSON channel per entry of :data:`piezo_lab.live_feed.CHANNELS`; :meth:`LiveServer.log` sends a
dict to the clients subscribed to that channel, and does nothing (not even the JSON encoding)
while none is. The SDK's server runs on its own threads (Rust), queues at most
``backlog`` messages per client (a slow client loses the oldest data messages, never blocks
the caller) and survives clients that vanish without closing.
"""
from __future__ import annotations

import json
import threading

from .live_feed import CHANNELS

DEFAULT_PORT = 8765
"""The Foxglove app's default WebSocket port."""


class PortInUse(ValueError):
    """The server's port is taken (one error line, exit status 2)."""


class LiveServer:
    """A Foxglove WebSocket server with the live view's channels.

    Parameters
    ----------
    host, port : where to listen (port 0: a free one, see ``port``)
    names : channel name -> topic as served (default: the names of CHANNELS, made absolute)
    name : the server's name shown by the Foxglove app
    backlog : messages queued per client before the oldest data message is dropped
    """

    def __init__(self, host: str = '127.0.0.1', port: int = DEFAULT_PORT,
                 names: dict[str, str] | None = None, name: str = 'piezo live view',
                 backlog: int = 1024) -> None:
        import foxglove
        from foxglove.websocket import ServerListener
        names = names or {}
        self.context = foxglove.Context()
        self.channels = {}
        for ch, schema in CHANNELS:
            topic = names.get(ch, ch if ch.startswith('/') else '/' + ch)
            self.channels[ch] = foxglove.Channel(
                topic, message_encoding='json', context=self.context,
                schema=foxglove.Schema(name=schema['title'], encoding='jsonschema',
                                       data=json.dumps(schema).encode()))
        self.lock = threading.Lock()
        self.subscriptions = 0  # (client, channel) pairs now
        self.subscribed_ever = 0
        self.sent = 0
        server = self

        class _Listener(ServerListener):
            def on_subscribe(self, client, channel) -> None:
                with server.lock:
                    server.subscriptions += 1
                    server.subscribed_ever += 1

            def on_unsubscribe(self, client, channel) -> None:
                with server.lock:
                    server.subscriptions -= 1

        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context,
                server_listener=_Listener(), message_backlog_size=backlog)
        except RuntimeError as exc:
            if 'in use' in str(exc):
                raise PortInUse(f'port {port} on {host} is already in use (another live view '
                                'or foxglove_bridge?); choose another port') from None
            raise
        self.port = self.server.port
        self.host = host

    def wanted(self, channel: str) -> bool:
        """True if a client is subscribed to ``channel``."""
        return self.channels[channel].has_sinks()

    def log(self, channel: str, msg: dict, log_time_ns: int) -> bool:
        """Send ``msg`` on ``channel`` stamped ``log_time_ns`` [ns since the epoch] if a client
        is subscribed to it; True if it was sent."""
        ch = self.channels[channel]
        if not ch.has_sinks():
            return False
        ch.log(json.dumps(msg, separators=(',', ':')).encode(), log_time=int(log_time_ns))
        self.sent += 1
        return True

    def url(self) -> str:
        """``ws://host:port`` of the server."""
        return f'ws://{self.host}:{self.port}'

    def stop(self) -> None:
        """Stop the server (its clients are disconnected)."""
        self.server.stop()


def port_free(host: str, port: int) -> bool:
    """True if nothing listens on ``host:port`` now (a bind test)."""
    import socket
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True
