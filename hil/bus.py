"""The Zenoh bus: each robot's state every period, under a per-run key prefix.

Keys: ``<prefix>/state/<robot>``, ``<prefix>/aux/<robot>`` (phase-1 messages of coupled
controllers), ``<prefix>/cmd/<robot>``, ``<prefix>/event``. Payloads are JSON objects carrying
``robot``, ``tick`` and ``t_s`` beside the quantities (Python floats round-trip exactly in JSON,
so the bus does not perturb a seeded run).

Each agent has its own session and subscribes only to the robots it reads. What it *receives*
goes through a per-link schedule kept by the run's clock (delay, jitter, drop), so P2's τ and
P4's random update times are delivered by the bus, never faked inside a controller.
Callbacks run on Zenoh's threads: they only append to a buffer under a lock and notify.
"""

from __future__ import annotations

import json
import socket
import threading
import zlib
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from hil.errors import HilError

Message = dict[str, Any]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for the run's listening session)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class BusEndpoints:
    """Where sessions listen and connect. Defaults: loopback only, multicast scouting off."""

    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    extra_json5: dict[str, str] = field(default_factory=dict)


def zenoh_config(endpoints: BusEndpoints) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled",
                      "true" if endpoints.multicast_scouting else "false")
    conf.insert_json5("listen/endpoints", json.dumps(endpoints.listen))
    conf.insert_json5("connect/endpoints", json.dumps(endpoints.connect))
    # endpoints are explicit: do not spend the default 500 ms scouting at start-up
    conf.insert_json5("scouting/delay", "0")
    for key, value in endpoints.extra_json5.items():
        conf.insert_json5(key, value)
    return conf


def _host_of(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` → ``127.0.0.1`` (an unspecified host stays loopback)."""
    hostport = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = hostport.rsplit(":", 1)[0]
    return "127.0.0.1" if host in ("", "0.0.0.0", "[::]") else host


def encode(msg: Mapping[str, Any]) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=True).encode()


def decode(payload: bytes) -> Message:
    msg: Message = json.loads(payload)
    return msg


class LinkSchedule:
    """Delivery of one directed link (src → dst): when each received sample becomes visible.

    A sample published at ``t_s`` is due at ``t_s + delay_s + U(0, jitter_s)`` unless dropped
    (probability ``drop``). With ``update_s`` > 0 the receiver takes a new sample only at update
    instants spaced ``N(update_s, update_std_s)`` apart (truncated to positive values; the first
    at t = 0) and holds it in between — paper P4's random update times. The random draws come
    from a generator seeded by the run's seed and the link's name: same seed, same deliveries.
    """

    def __init__(self, src: str, dst: str, *, delay_s: float = 0.0, jitter_s: float = 0.0,
                 drop: float = 0.0, update_s: float = 0.0, update_std_s: float = 0.0,
                 seed: int = 0) -> None:
        self.src, self.dst = src, dst
        self.delay_s, self.jitter_s, self.drop = delay_s, jitter_s, drop
        self.update_s, self.update_std_s = update_s, update_std_s
        self._rng = np.random.default_rng([seed, zlib.crc32(f"{src}->{dst}".encode())])
        # a stream of its own for update instants, so they do not depend on drops or jitter
        self._update_rng = np.random.default_rng([seed, zlib.crc32(f"{src}=>{dst}".encode())])
        self._next_update_s = 0.0
        self.updates: list[float] = []
        self._pending: deque[tuple[float, Message]] = deque()
        self._current: Message | None = None
        self.received = 0
        self.dropped = 0
        self.last_tick = -1

    def push(self, msg: Message) -> None:
        self.received += 1
        self.last_tick = max(self.last_tick, int(msg.get("tick", -1)))
        if self.drop > 0 and self._rng.random() < self.drop:
            self.dropped += 1
            return
        due = float(msg["t_s"]) + self.delay_s
        if self.jitter_s > 0:
            due += float(self._rng.uniform(0.0, self.jitter_s))
        # jitter may reorder samples; keep them ordered by due time, newest tick wins on ties
        self._pending.append((due, msg))
        if self.jitter_s > 0:
            self._pending = deque(sorted(self._pending, key=lambda p: (p[0], p[1]["tick"])))

    def _interval_s(self) -> float:
        if self.update_std_s <= 0:
            return self.update_s
        while True:  # a normal truncated to positive values
            dt = float(self._update_rng.normal(self.update_s, self.update_std_s))
            if dt > 1e-6:
                return dt

    def delivered(self, now_s: float, eps: float = 1e-9) -> Message | None:
        """The newest sample due by ``now_s``; before the first is due, the oldest held sample
        stands in (constant initial history, as for delay-differential equations)."""
        if self.update_s > 0:
            if now_s + eps < self._next_update_s:
                if self._current is not None:
                    return self._current  # hold between update instants
            else:
                self.updates.append(self._next_update_s)
                while self._next_update_s <= now_s + eps:
                    self._next_update_s += self._interval_s()
        while self._pending and self._pending[0][0] <= now_s + eps:
            _, msg = self._pending.popleft()
            if self._current is None or msg["tick"] >= self._current["tick"]:
                self._current = msg
        if self._current is not None:
            return self._current
        return self._pending[0][1] if self._pending else None


class Inbox:
    """Samples of one kind (state or aux) from several sources, through their link schedules."""

    def __init__(self, schedules: Mapping[str, LinkSchedule]) -> None:
        self.schedules = dict(schedules)
        self._cond = threading.Condition()
        self._hello: set[str] = set()

    def on_sample(self, src: str, payload: bytes) -> None:
        msg = decode(payload)  # decode on the Zenoh thread: cheap and keeps the lock short
        with self._cond:
            if msg.get("hello"):
                self._hello.add(src)  # join handshake, not a sample
            else:
                self.schedules[src].push(msg)
            self._cond.notify_all()

    def joined(self) -> bool:
        """True once a hello from every source arrived (its subscription is live)."""
        with self._cond:
            return self._hello >= set(self.schedules)

    def wait_tick(self, tick: int, timeout_s: float | None) -> list[str]:
        """Block until every source has *received* ``tick`` (lockstep); return the late ones."""
        def missing() -> list[str]:
            return [s for s, sch in self.schedules.items() if sch.last_tick < tick]

        with self._cond:
            self._cond.wait_for(lambda: not missing(), timeout=timeout_s)
            return missing()

    def delivered(self, now_s: float) -> dict[str, Message]:
        with self._cond:
            out = {}
            for src, sch in self.schedules.items():
                msg = sch.delivered(now_s)
                if msg is not None:
                    out[src] = msg
            return out


class RunBus:
    """The bus of one run: the runner's listening session, publishers, and the recorder tap."""

    def __init__(self, prefix: str, endpoints: BusEndpoints | None = None) -> None:
        self.prefix = prefix.rstrip("/")
        if endpoints is None:
            port = free_port()
            endpoints = BusEndpoints(listen=[f"tcp/127.0.0.1:{port}"])
        self.endpoints = endpoints
        self.session = zenoh.open(zenoh_config(endpoints))
        self._publishers: dict[str, Any] = {}
        self._closed = False

    def peer_endpoints(self) -> BusEndpoints:
        """Endpoints for another session (agent, recorder) to join this run's bus."""
        connect = [e for e in self.endpoints.listen] + list(self.endpoints.connect)
        # zenoh peers do not forward for each other: each session listens too (ephemeral port on
        # the run's host) so that gossip connects agents, recorder and runner directly
        host = _host_of(self.endpoints.listen[0]) if self.endpoints.listen else "127.0.0.1"
        return BusEndpoints(listen=[f"tcp/{host}:0"], connect=connect,
                            multicast_scouting=self.endpoints.multicast_scouting,
                            extra_json5=self.endpoints.extra_json5)

    def key(self, kind: str, robot: str | None = None) -> str:
        return f"{self.prefix}/{kind}" + (f"/{robot}" if robot else "")

    def publisher(self, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            # BLOCK, not the default DROP: a slow recorder must not lose samples silently
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = pub
        return pub

    def put(self, key: str, msg: Mapping[str, Any]) -> None:
        self.publisher(key).put(encode(msg))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for pub in self._publishers.values():
            pub.undeclare()
        self.session.close()

    def __enter__(self) -> RunBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AgentPort:
    """One agent's bus connection: its own session, subscribed only to the robots it reads."""

    def __init__(self, robot: str, endpoints: BusEndpoints, prefix: str, *,
                 state_inputs: Iterable[str], aux_inputs: Iterable[str] = (),
                 links: Mapping[str, Mapping[str, float]] | None = None, seed: int = 0) -> None:
        self.robot = robot
        self.prefix = prefix
        links = links or {}
        self.session = zenoh.open(zenoh_config(endpoints))
        self._subs: list[Any] = []

        def schedules(srcs: Iterable[str]) -> dict[str, LinkSchedule]:
            return {s: LinkSchedule(s, robot, seed=seed, **dict(links.get(s, {})))
                    for s in srcs}

        self.states = Inbox(schedules(state_inputs))
        # aux messages belong to the same tick: they take the link's drop but no delay
        self.aux = Inbox({s: LinkSchedule(s, robot, seed=seed) for s in aux_inputs})
        for kind, inbox in (("state", self.states), ("aux", self.aux)):
            for src in inbox.schedules:
                self._subs.append(self.session.declare_subscriber(
                    f"{prefix}/{kind}/{src}", _bind(inbox, src)))
        self._pub_aux = self.session.declare_publisher(
            f"{prefix}/aux/{robot}", congestion_control=zenoh.CongestionControl.BLOCK)

    def publish_aux(self, msg: Mapping[str, Any]) -> None:
        self._pub_aux.put(encode(msg))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._pub_aux.undeclare()
        self.session.close()


def _bind(inbox: Inbox, src: str) -> Any:
    def callback(sample: zenoh.Sample) -> None:
        inbox.on_sample(src, sample.payload.to_bytes())
    return callback


class BusTimeoutError(HilError):
    """Lockstep waited too long for a sample: a peer is gone."""
