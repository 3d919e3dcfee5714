"""A small Foxglove WebSocket protocol client for tests (the `websockets` library, synchronous):
the handshake (subprotocol `foxglove.sdk.v1`, which the Foxglove SDK's server speaks, or the
original `foxglove.websocket.v1`), serverInfo and advertise, subscribe, and binary Message Data
frames (opcode 0x01, uint32 subscription id, uint64 log time in ns, payload), decoded with the
schema each channel advertised (a protobuf FileDescriptorSet, base64)."""

from __future__ import annotations

import base64
import contextlib
import json
import socket
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_DATA = struct.Struct("<BIQ")
OP_MESSAGE_DATA = 0x01


def message_class(schema_name: str, schema_b64: str):
    """The protobuf class of `schema_name` built from an advertised FileDescriptorSet alone."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    """One connection. `rcvbuf`: a small kernel receive buffer (a client that stalls fills it fast);
    `max_queue`: frames websockets buffers before it stops reading the socket."""

    def __init__(self, url: str, timeout_s: float = 10.0, rcvbuf: int | None = None, max_queue: int | None = 16):
        host, port = url.removeprefix("ws://").rsplit(":", 1)
        sock = socket.socket()
        if rcvbuf:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.settimeout(timeout_s)
        sock.connect((host, int(port)))
        sock.settimeout(None)
        # Entered as a context manager (websockets >= 17.1 warns otherwise); close() leaves it.
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(
                url,
                sock=sock,
                subprotocols=SUBPROTOCOLS,
                open_timeout=timeout_s,
                max_queue=max_queue,
                ping_interval=None,
            )
        )
        self.timeout_s = timeout_s
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.subscriptions: dict[int, str] = {}  # subscription id -> topic
        self._classes: dict[str, type] = {}
        self.closed = False  # the server closed the connection (it stopped)

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def wait_advertised(self, topics=(), timeout_s: float | None = None) -> dict[str, dict]:
        """Read control messages until serverInfo and an advertise of every topic in `topics`."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while self.server_info is None or not self.channels or not set(topics) <= set(self.channels):
            self._handle(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        return self.channels

    def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sid = len(self.subscriptions) + 1
            self.subscriptions[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def recv(self, timeout_s: float):
        """The next Message Data as (topic, log_ns, payload), or None (a control message or nothing)."""
        if self.closed:
            return None
        try:
            m = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        except ConnectionClosed:
            self.closed = True
            return None
        return self._handle(m)

    def decode(self, topic: str, payload: bytes):
        ch = self.channels[topic]
        cls = self._classes.get(topic)
        if cls is None:
            cls = self._classes[topic] = message_class(ch["schemaName"], ch["schema"])
        return cls.FromString(payload)

    def close(self) -> None:
        self._stack.close()

    def drop(self) -> None:
        """Vanish without a closing handshake (a killed app, a dropped network)."""
        self.ws.socket.shutdown(socket.SHUT_RDWR)
        self.ws.socket.close()

    def _handle(self, m):
        if isinstance(m, str):
            msg = json.loads(m)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for c in msg["channels"]:
                    self.channels[c["topic"]] = c
            return None
        op, sid, log_ns = _DATA.unpack_from(m)
        if op != OP_MESSAGE_DATA:
            return None
        return self.subscriptions[sid], log_ns, bytes(m[_DATA.size :])


def connect_when_listening(url: str, timeout_s: float = 60.0, alive=lambda: True) -> FoxgloveClient:
    """A client of a server that may not listen yet: retried every 50 ms until `timeout_s`, or until
    `alive()` says the server's process has ended (AssertionError then)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient(url)
        except OSError:
            assert alive(), f"the server of {url} ended before it listened"
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
