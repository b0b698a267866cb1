"""A small Foxglove WebSocket client, standard library only: what the live view's tests and
benchmark use to watch a run as Foxglove would.

The protocol is ``foxglove.websocket.v1``; foxglove-sdk 0.30's server knows it only under its new
name ``foxglove.sdk.v1`` (same messages) and refuses a handshake offering the old name alone
(HTTP 400 "Missing expected sec-websocket-protocol header"). So the client offers both, as
current Foxglove releases do; an old viewer that offers only ``foxglove.websocket.v1`` cannot
connect.

    client = LiveClient("127.0.0.1", port)
    client.wait_for_topics({"/poses"}, timeout_s=5)
    client.subscribe(["/poses"])
    for topic, t_ns, payload in client.messages(timeout_s=1): ...
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time
from collections.abc import Iterable, Iterator
from typing import Any

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")


class LiveClient:
    def __init__(self, host: str, port: int, timeout_s: float = 5.0,
                 subprotocols: tuple[str, ...] = SUBPROTOCOLS) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        offer = ", ".join(subprotocols)
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {offer}"
                           "\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        header, self._buf = head.split(b"\r\n\r\n", 1)
        lines = header.decode("latin-1").split("\r\n")
        if " 101 " not in lines[0] + " ":
            raise ConnectionError(f"handshake refused: {lines[0]}")
        self.protocol = next((ln.split(":", 1)[1].strip() for ln in lines
                              if ln.lower().startswith("sec-websocket-protocol:")), "")
        self.channels: dict[int, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self._subs: dict[int, int] = {}  # subscription id → channel id
        self._wanted: set[str] = set()  # topics subscribed by name: followed to new channels

    # frames ----------------------------------------------------------------------------------
    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed by the server")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _frame(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read(8))[0]
        mask = self._read(4) if b1 & 0x80 else b""
        data = self._read(n)
        if mask:
            data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
        return b0 & 0x0F, data

    def _send(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def _next(self) -> tuple[str, int, bytes] | None:
        """One frame: control messages update the state; a message returns its data."""
        opcode, data = self._frame()
        if opcode == 0x1:
            msg = json.loads(data)
            if msg.get("op") == "serverInfo":
                self.server_info = msg
            elif msg.get("op") == "advertise":
                for ch in msg.get("channels", []):
                    self.channels[int(ch["id"])] = ch
                # a subscribed topic advertised anew (the next run's channels): follow it, as
                # Foxglove's app does
                again = [ch["topic"] for ch in msg.get("channels", [])
                         if ch["topic"] in self._wanted and int(ch["id"]) not in
                         self._subs.values()]
                if again:
                    self._subscribe_ids({t: int(ch["id"]) for ch in msg["channels"]
                                         for t in again if ch["topic"] == t})
            elif msg.get("op") == "unadvertise":
                for cid in msg.get("channelIds", []):
                    self.channels.pop(int(cid), None)
        elif opcode == 0x2 and data[:1] == b"\x01":
            sub, t_ns = struct.unpack_from("<IQ", data, 1)
            cid = self._subs.get(sub)
            topic = self.channels.get(cid, {}).get("topic", "") if cid is not None else ""
            return topic, t_ns, data[13:]
        elif opcode == 0x9:
            self._send(0xA, data)
        elif opcode == 0x8:
            raise ConnectionError("closed by the server")
        return None

    # what a test does ------------------------------------------------------------------------
    def topics(self) -> dict[str, dict[str, Any]]:
        return {ch["topic"]: ch for ch in self.channels.values()}

    def wait_for_topics(self, topics: Iterable[str], timeout_s: float) -> bool:
        wanted = set(topics)
        deadline = time.monotonic() + timeout_s
        while not wanted <= set(self.topics()):
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.sock.settimeout(left)
            try:
                self._next()
            except TimeoutError:
                return False
        return True

    def subscribe(self, topics: Iterable[str]) -> None:
        """Subscribe to ``topics`` now, and to their channels advertised later (a new run)."""
        by_topic = {ch["topic"]: cid for cid, ch in self.channels.items()}
        wanted = list(topics)
        self._wanted.update(wanted)
        self._subscribe_ids({t: by_topic[t] for t in wanted})

    def _subscribe_ids(self, channels: dict[str, int]) -> None:
        subs = []
        for cid in channels.values():
            sid = len(self._subs) + 1
            self._subs[sid] = cid
            subs.append({"id": sid, "channelId": cid})
        self._send(0x1, json.dumps({"op": "subscribe", "subscriptions": subs}).encode())

    def messages(self, timeout_s: float) -> Iterator[tuple[str, int, bytes]]:
        """Messages on the subscribed channels until ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.sock.settimeout(left)
            try:
                got = self._next()
            except (TimeoutError, ConnectionError):
                return
            if got is not None:
                yield got

    def close(self) -> None:
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()
