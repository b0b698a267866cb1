"""The Zenoh bus: each robot's state every period, under a per-run key prefix.

Keys: ``<prefix>/state/<robot>``, ``<prefix>/aux/<robot>`` (phase-1 messages of coupled
controllers), ``<prefix>/cmd/<robot>``, ``<prefix>/event``, ``<prefix>/link_stats/<robot>``.
Payloads are JSON objects carrying ``robot``, ``tick`` and ``t_s`` beside the quantities
(Python floats round-trip exactly in JSON, so the bus does not perturb a seeded run).

One Zenoh session per process. In ``hil run`` the runner's own (its router) carries its inline
agents' subscriptions and the recorder's tap as pulled channels (``Pulled``): what the runner
puts is in them when the put returns, and the runner's thread reads them, with no callback
thread between. An agent process (``hil agent``) has one client session for all its agents,
whose callbacks (on Zenoh's threads) only take a sample under a lock and wake the waiting agent
once its tick is complete. Each agent subscribes only to the robots it reads, and what it
*receives* goes through a per-link schedule kept by the run's clock (delay, jitter, drop), so
P2's τ and P4's random update times are delivered by the bus, never faked inside a controller.

A closed bus
------------
Every run makes its own credentials; nothing without them joins. What Zenoh 1.10 enforces was
tried on loopback (tests/test_bus_security.py):

* The runner's session is a Zenoh *router* listening on the run's endpoint; every other session
  of the run (agents, the recorder) is a *client* of it. Each client authenticates with
  user/password (``transport/auth/usrpwd``); the router holds the dictionary (a ``user:password``
  file written 0600 into a private 0700 temp dir, deleted once the router has read it and again
  on close). A session without the run's credentials, or with a wrong password, does not join:
  ``zenoh.open`` of a client fails, a peer stays alone.
* The router applies an ``access_control`` list, default deny. Zenoh knows a remote's user name
  only on the *accepting* side of a link (a connecting peer cannot tell who it connected to, so
  in peer mode with gossip an ACL by user name cannot hold; hence router + clients). The router
  lets the *recorder* user subscribe to ``<prefix>/**`` and put nothing; the *agent* user
  subscribe to ``<prefix>/state/*`` and ``<prefix>/aux/*`` and put only ``<prefix>/aux/*``.
  States, commands, events and link statistics are put by the router's own session only.
* The router's own keys (states, commands, events, link statistics, the tick barrier) need
  nothing more: no client may put them, so what arrives on them came from the router's own
  session (an agent process trusts the same). But robot names are not known when the router
  opens, and an ACL cannot change at run time, so "an agent publishes only its own robot's
  aux" is enforced in the receiving port: every aux sample (and an agent process's answer)
  carries a MAC in its Zenoh attachment: keyed BLAKE2b, 128 bits, with a key per run and
  publisher (``agent_<robot>``). BLAKE2b's keyed mode is a MAC by design (RFC 7693) and costs a
  third of HMAC-SHA256 through OpenSSL here (11 µs against 34 µs a sample, cold cache).
  ``AgentPort`` drops a sample whose signature is missing or wrong, a sample that is not JSON,
  and a sample whose tick is ahead of the tick the run's clock allows; each is counted and
  kept for ``AgentPort.drain_rejections()``.

Several hosts: mutual TLS from the lab file
-------------------------------------------
A lab whose bus spans hosts names its certificates in the lab file; they reach every session of
the run (the router and its clients) and combine with the per-run user/password::

    bus:
      listen: ["tls/lab-pc.local:7447"]        # a name (or IP) the listen certificate carries
      zenoh:
        transport/link/tls/root_ca_certificate: '"/etc/hil/ca.pem"'
        transport/link/tls/listen_certificate: '"/etc/hil/lab-pc.pem"'
        transport/link/tls/listen_private_key: '"/etc/hil/lab-pc.key"'
        transport/link/tls/connect_certificate: '"/etc/hil/client.pem"'
        transport/link/tls/connect_private_key: '"/etc/hil/client.key"'
        transport/link/tls/enable_mtls: "true"

Values are JSON5 text (strings in inner quotes). The run's ``transport/auth/usrpwd`` and
``access_control`` are set after the lab's settings and replace any the lab gives.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import json
import os
import secrets
import shutil
import socket
import tempfile
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from hil.errors import HilError

Message = dict[str, Any]

#: The runner's own session (states, commands, events, stats): unsigned, as no client may put
#: those keys.
RUNNER = "runner"
#: Kept rejection details per port (beyond, only counted).
MAX_REJECTION_DETAILS = 256
#: Keys whose check the recorder's tap keeps (the run's own keys: states, commands, … per robot).
MAX_CACHED_CHECKS = 4096
#: Samples of the next tick held per source before the run reaches it.
MAX_HELD_PER_SOURCE = 8
#: A pulled subscription's channel (samples per key between two pulls; a ring: an agent that
#: is no longer read loses its oldest, never blocks the runner's put).
PULLED_CAPACITY = 1024
#: How often a pulled wait looks again for samples from other processes [s].
POLL_S = 0.0002


class Pulled:
    """A subscription drained by its reader's own thread (``pump``), not by a callback.

    On the runner's own session a local put is in the channel when ``put`` returns (no Zenoh
    or Python thread between them), so the runner's inline agents and its recorder read what
    it put without a thread hand-off, and the put costs a microsecond instead of waking a
    callback thread that then competes for the GIL. Samples from other processes land in the
    channel from Zenoh's receiving thread; ``poll_until`` waits for them.
    """

    def __init__(self, session: Any, key: str, capacity: int, *, lossless: bool) -> None:
        handler: Any = zenoh.handlers.FifoChannel(capacity) if lossless else \
            zenoh.handlers.RingChannel(capacity)
        self._sub = session.declare_subscriber(key, handler)

    def pump(self, deliver: Callable[[zenoh.Sample], None]) -> None:
        try_recv = self._sub.try_recv
        sample = try_recv()
        while sample is not None:
            deliver(sample)
            sample = try_recv()

    def undeclare(self) -> None:
        self._sub.undeclare()


def poll_until(pump: Callable[[], None], done: Callable[[], bool],
               timeout_s: float | None) -> bool:
    """Pump until ``done()`` or the timeout; whether it is done."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        pump()
        if done():
            return True
        if deadline is not None and time.monotonic() >= deadline:
            return False
        time.sleep(POLL_S)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for the run's listening session)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@functools.lru_cache(maxsize=4096)
def _signing_key(secret: bytes, identity: str) -> bytes:
    """One publisher's key, derived once per run and identity (not per sample)."""
    return hmac.new(secret, identity.encode(), hashlib.sha256).digest()


def _bound_mac(key: bytes, key_expr: str) -> Callable[[bytes], bytes]:
    """The MAC of a payload put on ``key_expr``, key and key expression bound once."""
    head = key_expr.encode() + b"\0"
    blake2b = hashlib.blake2b
    return lambda payload: blake2b(head + payload, key=key, digest_size=16).digest()


def _mac(key: bytes, key_expr: str, payload: bytes) -> bytes:
    return _bound_mac(key, key_expr)(payload)


Signer = Callable[[bytes], bytes | None]


def _signer(key: bytes | None, key_expr: str) -> Signer:
    """A publisher's attachments (None: the router's own keys, or an open run)."""
    return (lambda payload: None) if key is None else _bound_mac(key, key_expr)


@dataclass(frozen=True)
class RunAuth:
    """One run's secrets: Zenoh logins by role and the key its samples are signed with.

    Roles: ``agent`` (the runner's own agents, one session), ``recorder``, ``control``, and
    one ``agents@<i>`` per agent process (``groups``: the robots each process runs), whose
    login may put only its own robots' keys and which gets only its own robots' signing keys.
    """

    logins: Mapping[str, tuple[str, str]]  # role → (user, password)
    secret: bytes
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # agents@<i> → robots

    @classmethod
    def generate(cls, groups: Iterable[Iterable[str]] = ()) -> RunAuth:
        by_role = {f"agents@{i}": tuple(g) for i, g in enumerate(groups)}
        roles = ("agent", "recorder", "control", *by_role)
        logins = {role: (f"hil-{role.replace('@', '-')}-{secrets.token_hex(4)}",
                         secrets.token_urlsafe(24)) for role in roles}
        return cls(logins=logins, secret=secrets.token_bytes(32), groups=by_role)

    def signing_key(self, identity: str) -> bytes:
        return _signing_key(self.secret, identity)

    def sign(self, identity: str, key_expr: str, payload: bytes) -> bytes:
        return _mac(self.signing_key(identity), key_expr, payload)

    def valid(self, identity: str, key_expr: str, payload: bytes,
              attachment: bytes | None) -> bool:
        if attachment is None:
            return False
        return hmac.compare_digest(attachment, self.sign(identity, key_expr, payload))

    def group_of(self, robot: str) -> str | None:
        """The ``agents@<i>`` role whose process runs ``robot`` (None: run inline)."""
        return next((role for role, robots in self.groups.items() if robot in robots), None)


@dataclass
class BusEndpoints:
    """Where sessions listen and connect, and (given by ``RunBus``) the run's credentials.

    Defaults: loopback only, multicast scouting off, peer mode, no authentication. The lab file
    gives ``listen``, ``connect``, ``multicast_scouting`` and ``extra_json5``; the rest is filled
    in by ``RunBus.peer_endpoints()`` and ``for_user``.
    """

    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    extra_json5: dict[str, str] = field(default_factory=dict)
    mode: str = "peer"
    #: The Zenoh login of this session, if the run has credentials.
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    #: Who this session signs as (``runner``, ``recorder``, ``agent_<robot>``).
    identity: str | None = None
    auth: RunAuth | None = field(default=None, repr=False)
    #: The router's side of authentication and access control (RunBus's own session only).
    dictionary_file: str | None = None
    access_control: dict[str, Any] | None = field(default=None, repr=False)
    #: An agent process's signing keys (identity → key) when it does not hold the run's
    #: secret: it signs as its own robots only, and trusts the router's ACL for what it reads.
    own_keys: dict[str, bytes] = field(default_factory=dict, repr=False)

    def for_user(self, identity: str) -> BusEndpoints:
        """These endpoints for a session signing as ``identity`` (``agent_F1``, ``recorder``):
        it logs in with its role's Zenoh user (agents share one: the ACL cannot know robot
        names when the router opens) and signs its samples with its own key."""
        if self.auth is None:
            return replace(self, identity=identity)
        role = identity
        if identity.startswith("agent_"):
            role = self.auth.group_of(identity[len("agent_"):]) or "agent"
        if role not in self.auth.logins:
            raise HilError(f"bus: no login for '{identity}' on this run")
        user, password = self.auth.logins[role]
        return replace(self, user=user, password=password, identity=identity)

    def _key(self) -> bytes | None:
        if self.identity in (None, RUNNER):  # the router's own keys: its ACL vouches for them
            return None
        if self.auth is None:
            return self.own_keys.get(self.identity)
        return self.auth.signing_key(self.identity)

    def sign(self, key_expr: str, payload: bytes) -> bytes | None:
        """The attachment for a sample this session puts (None without run credentials)."""
        key = self._key()
        return None if key is None else _mac(key, key_expr, payload)

    def signer(self, key_expr: str) -> Signer:
        """``sign`` for one key expression, its key looked up once (for a publisher)."""
        return _signer(self._key(), key_expr)


def expected_publisher(prefix: str, key_expr: str) -> str | None:
    """Who may publish ``key_expr`` of the run: the runner, ``agent_<robot>``, or None."""
    rest = key_expr[len(prefix) + 1:] if key_expr.startswith(prefix + "/") else None
    if rest is None:
        return None
    kind, _, robot = rest.partition("/")
    if kind in ("aux", "want") and robot and "/" not in robot:
        return f"agent_{robot}"
    if kind in ("state", "cmd", "event", "link_stats", "tick"):
        return RUNNER
    return None


Check = Callable[[bytes, bytes | None], str | None]


def sample_check(endpoints: BusEndpoints, prefix: str, key_expr: str) -> Check | None:
    """Why a sample of ``key_expr`` is not the run's (``None`` when it is), its publisher and
    key found once (for a subscriber of one key); no check at all (None) when the run is open
    or the key is the router's own (no client may put it: the router's ACL)."""
    if endpoints.auth is None:
        return None
    who = expected_publisher(prefix, key_expr)
    if who is None:
        return lambda payload, attachment: f"{key_expr}: not a key of this run"
    if who == RUNNER:
        return None
    sign = _bound_mac(endpoints.auth.signing_key(who), key_expr)
    compare = hmac.compare_digest

    def check(payload: bytes, attachment: bytes | None) -> str | None:
        if attachment is None:
            return f"{key_expr}: not signed by {who} (no signature)"
        return None if compare(attachment, sign(payload)) else f"{key_expr}: not signed by {who}"
    return check


def check_sample(endpoints: BusEndpoints, prefix: str, key_expr: str, payload: bytes,
                 attachment: bytes | None) -> str | None:
    """``sample_check`` of one sample (a subscriber of many keys: the recorder's tap)."""
    check = sample_check(endpoints, prefix, key_expr)
    return None if check is None else check(payload, attachment)


def zenoh_config(endpoints: BusEndpoints) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled",
                      "true" if endpoints.multicast_scouting else "false")
    conf.insert_json5("listen/endpoints", json.dumps(endpoints.listen))
    conf.insert_json5("connect/endpoints", json.dumps(endpoints.connect))
    # endpoints are explicit: do not spend the default 500 ms scouting at start-up
    conf.insert_json5("scouting/delay", "0")
    for key, value in endpoints.extra_json5.items():
        conf.insert_json5(key, value)
    # the run's mode, login and ACL come last: a lab setting cannot open a closed bus
    conf.insert_json5("mode", json.dumps(endpoints.mode))
    usrpwd: dict[str, str] = {}
    if endpoints.user is not None and endpoints.password is not None:
        usrpwd.update(user=endpoints.user, password=endpoints.password)
    if endpoints.dictionary_file is not None:
        usrpwd["dictionary_file"] = endpoints.dictionary_file
    if usrpwd:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if endpoints.access_control is not None:
        conf.insert_json5("access_control", json.dumps(endpoints.access_control))
    return conf


def run_access_control(prefix: str, auth: RunAuth) -> dict[str, Any]:
    """The router's ACL: default deny; the runner's own agents put aux and answers, an agent
    process only its own robots' (``auth.groups``), the recorder only subscribes, the control
    login (``hil stop``) puts only ``<prefix>/control/stop``."""
    p = prefix
    agent_user, recorder_user = auth.logins["agent"][0], auth.logins["recorder"][0]
    reads = [f"{p}/state/*", f"{p}/aux/*", f"{p}/tick"]
    rules: list[dict[str, Any]] = [
        {"id": "agent_put", "permission": "allow", "messages": ["put"], "flows": ["ingress"],
         "key_exprs": [f"{p}/aux/*", f"{p}/want/*"]},
        {"id": "agent_alive", "permission": "allow", "messages": ["liveliness_token"],
         "flows": ["ingress"], "key_exprs": [f"{p}/alive/*"]},
        {"id": "agent_sub", "permission": "allow", "messages": ["declare_subscriber"],
         "flows": ["ingress"], "key_exprs": reads},
        {"id": "recorder_sub", "permission": "allow", "messages": ["declare_subscriber"],
         "flows": ["ingress"], "key_exprs": [f"{p}/**"]},
        {"id": "control_put", "permission": "allow", "messages": ["put"],
         "flows": ["ingress"], "key_exprs": [f"{p}/control/stop"]},
        {"id": "deliver", "permission": "allow", "messages": ["put", "declare_subscriber"],
         "flows": ["egress"], "key_exprs": [f"{p}/**"]},
    ]
    subjects = [{"id": "agents", "usernames": [agent_user]},
                {"id": "recorder", "usernames": [recorder_user]},
                {"id": "control", "usernames": [auth.logins["control"][0]]}]
    policies = [{"rules": ["agent_put", "agent_alive", "agent_sub", "deliver"],
                 "subjects": ["agents"]},
                {"rules": ["recorder_sub", "deliver"], "subjects": ["recorder"]},
                {"rules": ["control_put"], "subjects": ["control"]}]
    for role, robots in auth.groups.items():  # an agent process: its own robots' keys only
        rid = role.replace("@", "_")
        rules += [
            {"id": f"{rid}_put", "permission": "allow", "messages": ["put"],
             "flows": ["ingress"],
             "key_exprs": [f"{p}/{kind}/{r}" for r in robots for kind in ("aux", "want")]},
            {"id": f"{rid}_alive", "permission": "allow", "messages": ["liveliness_token"],
             "flows": ["ingress"], "key_exprs": [f"{p}/alive/{r}" for r in robots]}]
        subjects.append({"id": rid, "usernames": [auth.logins[role][0]]})
        policies.append({"rules": [f"{rid}_put", f"{rid}_alive", "agent_sub", "deliver"],
                         "subjects": [rid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _host_of(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` → ``127.0.0.1`` (an unspecified host stays loopback)."""
    hostport = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = hostport.rsplit(":", 1)[0]
    return "127.0.0.1" if host in ("", "0.0.0.0", "[::]") else host


def _connectable(endpoint: str) -> str:
    """A listen endpoint as a client connects to it (an unspecified host → loopback)."""
    proto, _, rest = endpoint.partition("/")
    hostport = rest.split("#", 1)[0]
    port = hostport.rsplit(":", 1)[-1]
    return f"{proto}/{_host_of(endpoint)}:{port}"


_encode = json.JSONEncoder(separators=(",", ":"), allow_nan=True).encode  # built once


def encode(msg: Mapping[str, Any]) -> bytes:
    return _encode(msg).encode()


_decode = json.JSONDecoder().decode  # built once


def decode(payload: bytes) -> Message:
    """A payload of the run (UTF-8 JSON, as ``encode`` writes it)."""
    msg: Message = _decode(payload.decode())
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
        tick = msg["tick"]  # an int: vetted on arrival
        if tick > self.last_tick:
            self.last_tick = tick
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


class Rejections:
    """Samples a port dropped, by kind, with their details kept for the run's events."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._pending: list[tuple[str, str]] = []
        self._untold = 0

    def add(self, kind: str, detail: str) -> None:  # called under the inbox's lock
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if len(self._pending) < MAX_REJECTION_DETAILS:
            self._pending.append((kind, detail))
        else:
            self._untold += 1

    def drain(self) -> list[tuple[str, str]]:
        out, self._pending = self._pending, []
        if self._untold:
            out.append(("bus_rejected", f"{self._untold} more samples rejected"))
            self._untold = 0
        return out


Guard = Callable[[str, bytes, bytes | None], str | None]


def vet(src: str, payload: bytes, key_expr: str, why: str | None) -> tuple[
        Message | None, str | None, str]:
    """A received sample checked once (signature verdict ``why`` from the guard), decoded:
    (message, why it is refused, event kind of the refusal)."""
    if why is not None:
        return None, why, "bus_unknown_publisher"
    try:  # decode on the Zenoh thread: cheap and keeps the lock short
        msg = decode(payload)
        if not isinstance(msg, dict):
            raise ValueError("not a JSON object")
        tick = msg.get("tick", -1)
        if type(tick) is not int:  # noqa: E721 - a bool is not a tick
            raise ValueError(f"tick {tick!r} is not an integer")
        msg["tick"] = tick
        if not msg.get("hello"):
            float(msg["t_s"])
    except (ValueError, KeyError, TypeError) as exc:
        return None, f"{key_expr or src}: bad sample ({str(exc)[:80]})", "bus_bad_sample"
    return msg, None, ""


class _Waiter:
    """An agent waiting for tick ``tick`` from the sources in ``need`` (emptied as they come)."""

    __slots__ = ("tick", "need", "wake")

    def __init__(self, tick: int, need: set[str]) -> None:
        self.tick, self.need = tick, need
        self.wake = threading.Lock()
        self.wake.acquire()


class Inbox:
    """Samples of one kind (state or aux) from several sources, through their link schedules.

    A sample is taken only if ``guard`` accepts it (the run's signature) and its tick is within
    the window the clock allows: at most the tick last waited for. A sample of the next tick
    (published before its wait began) is held until then; one further ahead is dropped.

    One agent waits at a time (``wait_tick``); the receiving thread wakes it once, with the
    last source it waited for, after leaving the lock (a ``threading.Condition`` would wake it
    on every sample, only for it to block again on the lock the notifier still holds).
    """

    def __init__(self, schedules: Mapping[str, LinkSchedule], *, guard: Guard | None = None,
                 rejections: Rejections | None = None, lock: threading.Lock | None = None,
                 ) -> None:
        self.schedules = dict(schedules)
        self._lock = lock or threading.Lock()
        self._waiter: _Waiter | None = None
        self._hello: set[str] = set()
        self._guard = guard
        self.rejections = rejections if rejections is not None else Rejections()
        self._window = -1  # the tick last waited for
        self._held: dict[str, list[Message]] = {s: [] for s in self.schedules}
        self._feeds: list[Callable[[], None]] = []  # pulled subscriptions of its sources

    def feed(self, pump: Callable[[], None]) -> None:
        """Pull ``pump`` before looking (a source's pulled subscription)."""
        self._feeds.append(pump)

    def _pull(self) -> None:
        for pump in self._feeds:
            pump()

    def on_sample(self, src: str, payload: bytes, key_expr: str = "",
                  attachment: bytes | None = None) -> None:
        why = self._guard(key_expr, payload, attachment) if self._guard is not None else None
        msg, why, kind = vet(src, payload, key_expr, why)
        self.take(src, msg, why, kind)

    def take(self, src: str, msg: Message | None, why: str | None, kind: str) -> None:
        """A vetted sample (``vet``): rejected with ``why``, a hello, held, or scheduled."""
        wake = None
        with self._lock:
            if why is not None or msg is None:
                self.rejections.add(kind, why or "")
            elif msg.get("hello"):
                self._hello.add(src)  # join handshake, not a sample
            else:
                self._window_take(src, msg)
                w = self._waiter
                if w is not None and src in w.need and \
                        self.schedules[src].last_tick >= w.tick:
                    w.need.discard(src)
                    if not w.need:
                        self._waiter, wake = None, w.wake
        if wake is not None:
            wake.release()

    def _window_take(self, src: str, msg: Message) -> None:
        tick = msg["tick"]
        if tick > self._window + 1:
            self.rejections.add("bus_tick_window", f"{src}: tick {tick} is ahead of the "
                                f"run's clock (tick {self._window + 1} at most)")
        elif tick == self._window + 1:
            held = self._held[src]
            if len(held) >= MAX_HELD_PER_SOURCE:
                self.rejections.add("bus_tick_window",
                                    f"{src}: more than {MAX_HELD_PER_SOURCE} samples "
                                    f"of tick {tick} before the run reached it")
            else:
                held.append(msg)
        else:
            self.schedules[src].push(msg)

    def joined(self) -> bool:
        """True once a hello from every source arrived (its subscription is live)."""
        self._pull()
        with self._lock:
            return self._hello >= set(self.schedules)

    def _open_window(self, tick: int) -> None:
        if tick <= self._window:
            return
        self._window = tick
        for src, held in self._held.items():
            for msg in held:
                self.schedules[src].push(msg)
            held.clear()

    def wait_tick(self, tick: int, timeout_s: float | None,
                  ignore: Iterable[str] = ()) -> list[str]:
        """Block until every source (but ``ignore``: agents known dead) has *received* ``tick``
        (lockstep); return the late ones."""
        skip = set(ignore)
        with self._lock:
            self._open_window(tick)
        if self._feeds:
            return self._pulled_wait(tick, timeout_s, skip)
        with self._lock:
            need = {s for s, sch in self.schedules.items()
                    if sch.last_tick < tick and s not in skip}
            if not need:
                return []
            w = self._waiter = _Waiter(tick, need)
        if w.wake.acquire(timeout=-1 if timeout_s is None else max(0.0, timeout_s)):
            return []
        with self._lock:
            if self._waiter is w:
                self._waiter = None
            return [s for s in self.schedules if s in w.need]

    def _pulled_wait(self, tick: int, timeout_s: float | None, skip: set[str]) -> list[str]:
        late: list[str] = []

        def arrived() -> bool:
            nonlocal late
            with self._lock:
                late = [s for s, sch in self.schedules.items()
                        if sch.last_tick < tick and s not in skip]
            return not late

        poll_until(self._pull, arrived, timeout_s)
        return late

    def delivered(self, now_s: float) -> dict[str, Message]:
        with self._lock:
            out = {}
            for src, sch in self.schedules.items():
                msg = sch.delivered(now_s)
                if msg is not None:
                    out[src] = msg
            return out


class RunBus:
    """The bus of one run: the runner's session (a router when the run has credentials, the
    default), its publishers, and the endpoints for the run's other sessions."""

    def __init__(self, prefix: str, endpoints: BusEndpoints | None = None, *,
                 closed: bool = True, agent_groups: Iterable[Iterable[str]] = ()) -> None:
        self.prefix = prefix.rstrip("/")
        chosen = endpoints is None or not endpoints.listen  # a free port: retried if taken
        if endpoints is None or not endpoints.listen:
            endpoints = replace(endpoints or BusEndpoints(),
                                listen=[f"tcp/127.0.0.1:{free_port()}"])
        self.auth: RunAuth | None = RunAuth.generate(agent_groups) if closed else None
        self._dir: str | None = None
        self._closed = False
        if self.auth is not None:
            self._dir = tempfile.mkdtemp(prefix="hil-bus-")  # 0700
            dictionary = Path(self._dir) / "users"
            fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.writelines(f"{u}:{pw}\n" for u, pw in self.auth.logins.values())
            endpoints = replace(endpoints, mode="router", dictionary_file=str(dictionary),
                                access_control=run_access_control(self.prefix, self.auth),
                                auth=self.auth, identity=RUNNER)
        self.endpoints = endpoints
        try:
            self.session = self._open(chosen)
        finally:
            self._remove_dictionary()  # read at open; no need to leave it on disk
        self._publishers: dict[str, Any] = {}
        self._checks: dict[str, Check | None] = {}

    def _open(self, chosen: bool) -> Any:
        """The router's session. A port this bus chose may be taken between ``free_port`` and
        the bind (another run starting at the same moment, ``hil run --jobs``): then another."""
        for _ in range(4):
            try:
                return zenoh.open(zenoh_config(self.endpoints))
            except zenoh.ZError as exc:
                if not chosen or "Address already in use" not in str(exc):
                    raise
                self.endpoints = replace(self.endpoints,
                                         listen=[f"tcp/127.0.0.1:{free_port()}"])
        return zenoh.open(zenoh_config(self.endpoints))  # the fifth try: its error is the one

    def _remove_dictionary(self) -> None:
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def peer_endpoints(self) -> BusEndpoints:
        """Endpoints for another session (agent, recorder) to join this run's bus: a client of
        the run's router with the recorder's login (``for_user`` gives an agent's)."""
        connect = [_connectable(e) for e in self.endpoints.listen]
        if self.auth is None:
            # zenoh peers do not forward for each other: each session listens too (ephemeral
            # port on the run's host) so that gossip connects agents, recorder and runner
            host = _host_of(self.endpoints.listen[0])
            return BusEndpoints(listen=[f"tcp/{host}:0"],
                                connect=connect + list(self.endpoints.connect),
                                multicast_scouting=self.endpoints.multicast_scouting,
                                extra_json5=dict(self.endpoints.extra_json5))
        base = BusEndpoints(listen=[], connect=connect, multicast_scouting=False,
                            extra_json5=dict(self.endpoints.extra_json5), mode="client",
                            auth=self.auth)
        return base.for_user("recorder")

    def control_endpoints(self) -> BusEndpoints:
        """Endpoints for ``hil stop``: a client with the control login (put the stop only)."""
        return self.peer_endpoints().for_user("control")

    def watch_liveliness(self) -> set[str]:
        """The robots whose agents' liveliness tokens are alive now; kept current (a token that
        goes — a dead agent process, a killed agent — leaves the set)."""
        alive: set[str] = set()
        self._alive_cond = threading.Condition()

        def handler(sample: zenoh.Sample) -> None:
            robot = str(sample.key_expr).rsplit("/", 1)[-1]
            with self._alive_cond:
                if sample.kind == zenoh.SampleKind.DELETE:
                    alive.discard(robot)
                else:
                    alive.add(robot)
                self._alive_cond.notify_all()

        self._alive_sub = self.session.liveliness().declare_subscriber(
            self.key("alive", "*"), handler, history=True)
        self.alive = alive
        return alive

    def wait_liveliness(self, robot: str, present: bool, timeout_s: float) -> bool:
        """Wait until ``robot``'s agent is (or is no longer) alive; False on timeout."""
        with self._alive_cond:
            return self._alive_cond.wait_for(lambda: (robot in self.alive) == present,
                                             timeout=timeout_s)

    def on_stop(self, callback: Callable[[dict[str, Any]], None]) -> None:
        """Call ``callback(message)`` when a stop is put on ``<prefix>/control/stop``."""
        def handler(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except ValueError:
                msg = {}
            callback(msg)

        self._stop_sub = self.session.declare_subscriber(self.key("control", "stop"), handler)

    def key(self, kind: str, robot: str | None = None) -> str:
        return f"{self.prefix}/{kind}" + (f"/{robot}" if robot else "")

    def _publisher(self, key: str) -> tuple[Any, Signer]:
        entry = self._publishers.get(key)
        if entry is None:
            # BLOCK, not the default DROP: a slow recorder must not lose samples silently
            entry = self._publishers[key] = (self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK),
                self.endpoints.signer(key))
        return entry

    def put(self, key: str, msg: Mapping[str, Any]) -> None:
        pub, sign = self._publisher(key)
        payload = encode(msg)
        pub.put(payload, attachment=sign(payload))

    def check(self, sample: zenoh.Sample) -> str | None:
        """Why ``sample`` is not one of this run's (None when it is): for the recorder's tap
        (its check per key found once: the tap sees the same few keys every tick)."""
        key_expr = str(sample.key_expr)
        if key_expr in self._checks:
            check = self._checks[key_expr]
        else:
            check = sample_check(self.endpoints, self.prefix, key_expr)
            if len(self._checks) < MAX_CACHED_CHECKS:  # a client inventing keys grows no cache
                self._checks[key_expr] = check
        return None if check is None else check(sample.payload.to_bytes(), _attachment(sample))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            for pub, _ in self._publishers.values():
                pub.undeclare()
            self.session.close()
        finally:
            self._remove_dictionary()

    def __enter__(self) -> RunBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AgentSession:
    """The Zenoh session of every agent in one process (an agent process's client, with its
    login; in ``hil run``, the runner's own session).

    One subscriber per key read by any of its agents: a sample is checked (signature) and
    decoded once, then each reading port's inbox takes its own copy. Each port keeps its own
    link schedules, its own tick window and signs its aux samples as ``agent_<robot>``. The
    process holds one session whatever the number of agents, so its descriptors and memory
    grow with the keys, not with the square of the sessions.
    """

    def __init__(self, endpoints: BusEndpoints, prefix: str, *,
                 session: Any | None = None) -> None:
        self.prefix = prefix.rstrip("/")
        self.endpoints = endpoints.for_user("agent_session") if endpoints.auth else endpoints
        self._readers: dict[str, tuple[tuple[Inbox, str], ...]] = {}
        self._subs: list[Any] = []
        self._pumps: dict[str, Callable[[], None]] = {}
        self._lock = threading.Lock()
        self._closed = False
        # the runner's own session for its inline agents (one session per process: what the
        # runner puts is in their pulled channels at once); that session is not closed here
        self._own = session is None
        self.session = zenoh.open(zenoh_config(self.endpoints)) if session is None \
            else session

    def read(self, kind: str, src: str, inbox: Inbox) -> None:
        """Deliver ``<prefix>/<kind>/<src>`` to ``inbox`` (as source ``src``)."""
        key = f"{self.prefix}/{kind}/{src}"
        with self._lock:
            readers = self._readers.get(key)
            self._readers[key] = (*(readers or ()), (inbox, src))
            if readers is None and self._own:
                self._subs.append(self.session.declare_subscriber(key, self._fan_out(key)))
            elif readers is None:
                sub = Pulled(self.session, key, PULLED_CAPACITY, lossless=False)
                self._subs.append(sub)
                deliver = self._fan_out(key)
                self._pumps[key] = functools.partial(sub.pump, deliver)
        if not self._own:
            inbox.feed(self._pumps[key])

    def _fan_out(self, key: str) -> Callable[[zenoh.Sample], None]:
        # a subscription of one key: its samples' key is that key, and so is their publisher
        check = sample_check(self.endpoints, self.prefix, key)
        readers = self._readers

        def callback(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            why = None if check is None else check(payload, _attachment(sample))
            msg, why, kind = vet(key, payload, key, why)
            for i, (inbox, src) in enumerate(readers.get(key, ())):
                # each reading port its own copy (the first takes the decoded one)
                inbox.take(src, msg if i == 0 or msg is None else dict(msg), why, kind)
        return callback

    def publisher(self, key: str) -> Any:
        return self.session.declare_publisher(key,
                                              congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.undeclare()
        if self._own:
            self.session.close()

    def __enter__(self) -> AgentSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AgentPort:
    """One agent's bus connection, subscribed only to the robots it reads.

    Ports of one process share an ``AgentSession`` (``session=``); without one the port opens
    its own (an agent alone in its process). With the run's credentials it signs its aux
    samples as ``agent_<robot>``, and keeps only samples signed by their publisher and within
    the clock's tick window; the others are counted in ``rejected`` and returned once by
    ``drain_rejections()``.
    """

    def __init__(self, robot: str, endpoints: BusEndpoints, prefix: str, *,
                 state_inputs: Iterable[str], aux_inputs: Iterable[str] = (),
                 links: Mapping[str, Mapping[str, float]] | None = None, seed: int = 0,
                 session: AgentSession | None = None) -> None:
        self.robot = robot
        self.prefix = prefix.rstrip("/")
        self.endpoints = endpoints.for_user(f"agent_{robot}")
        links = links or {}
        self._rejections = Rejections()
        lock = threading.Lock()  # one lock for both inboxes: rejections are shared

        def schedules(srcs: Iterable[str]) -> dict[str, LinkSchedule]:
            return {s: LinkSchedule(s, robot, seed=seed, **dict(links.get(s, {})))
                    for s in srcs}

        self.states = Inbox(schedules(state_inputs), rejections=self._rejections, lock=lock)
        # aux messages belong to the same tick: they take the link's drop but no delay
        self.aux = Inbox({s: LinkSchedule(s, robot, seed=seed) for s in aux_inputs},
                         rejections=self._rejections, lock=lock)
        self._lock = lock
        self._own = session is None
        self.shared = session if session is not None else AgentSession(endpoints, prefix)
        try:
            for kind, inbox in (("state", self.states), ("aux", self.aux)):
                for src in inbox.schedules:
                    self.shared.read(kind, src, inbox)
            self._aux_key = f"{self.prefix}/aux/{robot}"
            self._pub_aux = self.shared.publisher(self._aux_key)
            self._sign_aux = self.endpoints.signer(self._aux_key)
            # the agent's liveliness: gone when its process dies (or the agent is killed)
            self._token: Any = self.shared.session.liveliness().declare_token(
                f"{self.prefix}/alive/{robot}")
        except BaseException:
            if self._own:
                self.shared.close()
            raise

    @property
    def session(self) -> Any:
        """The Zenoh session this port uses (shared with the process's other agents)."""
        return self.shared.session

    @property
    def rejected(self) -> dict[str, int]:
        """Samples dropped so far, by kind (bus_unknown_publisher, bus_tick_window, …)."""
        with self._lock:
            return dict(self._rejections.counts)

    def drain_rejections(self) -> list[tuple[str, str]]:
        """Samples dropped since the last call, as (event kind, detail), in arrival order."""
        with self._lock:
            return self._rejections.drain()

    def publish_aux(self, msg: Mapping[str, Any]) -> None:
        payload = encode(msg)
        self._pub_aux.put(payload, attachment=self._sign_aux(payload))

    def restore_liveliness(self) -> None:
        """The agent is back (the end of a ``killed_agent`` fault): its token again."""
        if self._token is None:
            self._token = self.shared.session.liveliness().declare_token(
                f"{self.prefix}/alive/{self.robot}")

    def drop_liveliness(self) -> None:
        """The agent is gone: its liveliness token goes (what the router sees when an agent's
        process dies; the ``killed_agent`` fault calls it)."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def close(self) -> None:
        self.drop_liveliness()
        self._pub_aux.undeclare()
        if self._own:
            self.shared.close()


def _attachment(sample: zenoh.Sample) -> bytes | None:
    att = sample.attachment
    return None if att is None else att.to_bytes()


class BusTimeoutError(HilError):
    """Lockstep waited too long for a sample: a peer is gone."""
