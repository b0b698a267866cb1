"""What the run's Zenoh router refuses, as events: logins it turns away, messages its ACL drops.

A client without the run's credentials never joins and an agent's put on a key the ACL denies
never reaches anyone (hil/bus.py), but Zenoh reports neither to the application: zenoh-python
1.10 has no callback for a refused handshake or an ACL drop, its admin space (off by default)
lists only established sessions, and its drop statistics are not built into the PyPI wheel
(the ``stats`` cargo feature). What it does have is its Rust log, and the router writes both
refusals there:

* a refused login, on target ``zenoh_transport::unicast::establishment::accept``: a DEBUG line
  with the reason (``UsrPwd extension - Recv OpenSyn. Invalid password.``, ``... Recv InitSyn.
  Expected extension.`` for no credentials), after TRACE lines that name the link
  (``tcp/<router> => tcp/<remote>``) and the remote's zid. Only handshakes log there.
* an ACL denial, on target ``zenoh::net::routing::interceptor::access_control``, at TRACE only
  (``<zid> on ...Username(<user>)... is unauthorized to Put (ingress) on <key>``). That target
  logs *every* message it checks (``... is authorized to ...``), so watching ACL denials costs a
  formatted log line per message per direction in the router (measured: see BusWatch).

zenoh-python can only send that log to the process's standard output (``try_init_log_from_env``
installs Rust's ``tracing`` fmt subscriber on fd 1; the bridge to Python's ``logging`` in its
source, ``src/logging.rs``, is not compiled in), once per process, with a filter that cannot
change afterwards. So ``BusWatch`` installs that subscriber with only the two targets above and,
while a watch is open, points fd 1 at a pipe read by a thread of its own: zenoh's lines are parsed
and never shown, everything else written to fd 1 (Python's prints, a child's output) is passed on
to the real standard output unchanged. When the last watch closes, fd 1 is put back. A user's own
``RUST_LOG`` is kept (combined with ours) and its lines are passed on, except our TRACE lines.
"""

from __future__ import annotations

import os
import re
import select
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

if TYPE_CHECKING:
    from hil.bus import RunBus

AUTH_REFUSED = "bus_auth_refused"
ACL_DENIED = "bus_acl_denied"
ACCEPT_TARGET = "zenoh_transport::unicast::establishment::accept"
ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
#: Distinct refusals itemized per watch (a flood of new ones beyond is only counted).
MAX_SIGNATURES = 256
#: Repeats of one refusal are reported at most this often (and all at the end).
REPEAT_INTERVAL_S = 5.0
#: Handshakes remembered while in progress (their link and zid name a refusal).
MAX_HANDSHAKES = 1024

_ANSI = re.compile(rb"\x1b\[[0-9;]*m")
_RECORD = re.compile(r"^\d{4}-\d\d-\d\dT\S+Z\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:(\S+)\s+)?"
                     r"ThreadId\((\d+)\)\s+([\w:]+):\s(.*)$")
# one whole zenoh log line in the raw stream, ANSI-coloured or not
_ZENOH_LINE = re.compile(rb"(?m)^(?:\x1b\[[0-9;]*m)?\d{4}-\d\d-\d\dT[0-9:.]+Z(?:\x1b\[0m)? "
                         rb"[^\n]*?ThreadId\(\d+\) (?:\x1b\[[0-9;]*m)?zenoh[^\n]*\n")
_OUR_TRACE = re.compile(rb"(?m)^[^\n]*TRACE[^\n]*?(?:establishment::accept|access_control)"
                        rb"[^\n]*\n")
_KEYWORDS = (b"establishment::accept", b"is unauthorized to", b"has an authorization error",
             b"did not match any configured ACL subject", b"(ingress): caching permissions")
_HANDSHAKE = re.compile(r"^Establishment Accept (\w+): (\S+) => (\S+)\.")
_ZID = re.compile(r"\bzid: ([0-9a-f]+)")
_DENIED = re.compile(r"^(?:Using cached result: )?([0-9a-f]+)(?: on (.*?))? "
                     r"(?:is unauthorized to|has an authorization error to) (.+?) "
                     r"\((ingress|egress)\) on (\S+?)(?::\s(.*))?$")
_NO_SUBJECT = re.compile(r"^([0-9a-f]+) did not match any configured ACL subject\. "
                         r"Default permission `Deny`")
_CACHING = re.compile(r"^ACL \(ingress\): caching permissions for `(.*)`")
# the order in which the ACL computes a key's cache (hil/bus_watch.py's docstring: not attempts)
_CACHE_ORDER = {a: i for i, a in enumerate((
    "Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber",
    "Declare/Undeclare Queryable", "Declare/Undeclare Liveliness Token", "Liveliness Query",
    "Declare Liveliness Subscriber"))}
_USER = re.compile(r"Username\(([^)]*)\)")
_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?$")


@dataclass
class Refusal:
    """One refusal as parsed from the router's log."""

    kind: str  # AUTH_REFUSED or ACL_DENIED
    signature: tuple[str, ...]  # what makes two refusals "the same" (repeats are counted)
    detail: str
    local: str | None = None  # the router's end of the link (auth), to tell routers apart
    zid: str | None = None  # the remote's zid
    key: str | None = None  # the key expression refused (ACL)


@dataclass
class _Seen:
    kind: str
    detail: str
    zid: str | None
    repeats: int = 0  # since last reported
    reported_s: float = 0.0


def _endpoint(locator: str) -> tuple[str, str, str]:
    """``tcp/127.0.0.1:7447#iface=lo`` → (``tcp``, ``127.0.0.1``, ``7447``)."""
    proto, _, rest = locator.partition("/")
    host, _, port = rest.split("#", 1)[0].rpartition(":")
    return proto, host.strip("[]"), port


class _Parser:
    """Turns the router's log lines into refusals (one thread at a time: the tap's reader)."""

    def __init__(self) -> None:
        self._handshakes: OrderedDict[str, tuple[str, str, str | None]] = OrderedDict()
        self._caching: dict[str, tuple[str, int]] = {}  # thread → (key, last action's index)

    def line(self, raw: bytes) -> Refusal | None:
        m = _RECORD.match(_ANSI.sub(b"", raw).decode("utf-8", "replace").rstrip("\r\n"))
        if m is None:
            return None
        level, thread, tid, target, msg = m.groups()
        if target.startswith(ACCEPT_TARGET):
            return self._accept(level, thread or tid, msg)
        if target.startswith(ACL_TARGET):
            return self._acl(thread or tid, msg)
        return None

    def _accept(self, level: str, thread: str, msg: str) -> Refusal | None:
        hs = _HANDSHAKE.match(msg)
        if hs is not None:
            found = _ZID.search(msg)
            old = self._handshakes.pop(thread, None)
            self._handshakes[thread] = (hs.group(2), hs.group(3),
                                        found.group(1) if found else old[2] if old else None)
            while len(self._handshakes) > MAX_HANDSHAKES:
                self._handshakes.popitem(last=False)
            return None
        if level != "DEBUG":
            return None
        link = self._handshakes.pop(thread, None)
        if link is None and len(self._handshakes) == 1:  # the one handshake under way
            link = self._handshakes.popitem()[1]
        if msg.startswith("New transport link accepted"):
            return None
        reason = _SOURCE.sub("", msg)
        local, remote, zid = link if link is not None else (None, None, None)
        host = _endpoint(remote)[1] if remote else "?"
        where = [f"from {remote}" if remote else "remote address not logged"] + \
            ([f"zid {zid}"] if zid else [])
        return Refusal(AUTH_REFUSED, (AUTH_REFUSED, host, reason),
                       f"login refused by the router: {reason} ({', '.join(where)})",
                       local=local, zid=zid)

    def _cache_line(self, thread: str, msg: str, action: str, key: str) -> bool:
        """Whether this line is the ACL computing a newly declared key's permissions (each
        message kind in turn, logged like a denial) rather than a message it refused."""
        block = self._caching.get(thread)
        index = _CACHE_ORDER.get(action, -1)
        if block is None or block[0] != key or index < block[1] or \
                msg.startswith("Using cached result"):
            self._caching.pop(thread, None)
            return False
        self._caching[thread] = (key, index)
        return True

    def _acl(self, thread: str, msg: str) -> Refusal | None:
        caching = _CACHING.match(msg)
        if caching is not None:
            self._caching[thread] = (caching.group(1), -1)
            return None
        m = _DENIED.match(msg)
        if m is not None:
            zid, subject, action, flow, key, error = m.groups()
            if flow != "ingress" or self._cache_line(thread, msg, action, key):
                return None  # egress: the router withholding a message is not an attempt
            user = _USER.search(subject or "")
            who = ([f"login {user.group(1)}"] if user else []) + [f"zid {zid}"]
            why = f": {error}" if error else ""
            return Refusal(ACL_DENIED, (ACL_DENIED, zid, action, key),
                           f"{action.lower()} on {key} refused by the router's ACL{why} "
                           f"({', '.join(who)})", zid=zid, key=key)
        m = _NO_SUBJECT.match(msg)
        if m is not None:
            zid = m.group(1)
            return Refusal(ACL_DENIED, (ACL_DENIED, zid, "*", "*"),
                           f"every message refused by the router's ACL: the login matches no "
                           f"subject (zid {zid})", zid=zid)
        return None


class _Tap:
    """The process's one zenoh log subscriber and, while a watch is open, fd 1 through a pipe."""

    _lock = threading.Lock()
    _instance: _Tap | None = None

    def __init__(self) -> None:
        self.watches: set[BusWatch] = set()
        self.acl = False
        self.installed = False
        self.forward_zenoh = False  # the user asked for zenoh's log (RUST_LOG): pass it on
        self._reader: threading.Thread | None = None
        self._saved: int | None = None
        self._pipe: tuple[int, int] = (-1, -1)

    @classmethod
    def get(cls) -> _Tap:
        with cls._lock:
            if cls._instance is None:
                cls._instance = _Tap()
            return cls._instance

    def acquire(self, watch: BusWatch, acl: bool) -> None:
        with self._lock:
            if not self.watches:
                self._redirect()
            if not self.installed:
                self._install(acl)
            self.watches.add(watch)

    def release(self, watch: BusWatch) -> None:
        with self._lock:
            if watch not in self.watches:
                return
            self.watches.discard(watch)
            reader = self._restore() if not self.watches else None
        if reader is not None:  # outside the lock: the reader may be dispatching
            reader.join(timeout=2.0)  # a child still holding the pipe keeps it going

    def _install(self, acl: bool) -> None:
        ours = [f"{ACCEPT_TARGET}=trace"] + ([f"{ACL_TARGET}=trace"] if acl else [])
        user = os.environ.get("RUST_LOG")
        self.forward_zenoh = bool(user)
        os.environ["RUST_LOG"] = ",".join(([user] if user else []) + ours)
        try:
            zenoh.try_init_log_from_env()  # once per process; a no-op if one is installed
        finally:
            if user is None:
                del os.environ["RUST_LOG"]
            else:
                os.environ["RUST_LOG"] = user
        self.installed, self.acl = True, acl

    def _redirect(self) -> None:
        """fd 1 → a pipe; what it held (the terminal, a file, pytest's capture) is where the
        reader passes everything but zenoh's lines."""
        _flush_stdout()
        target = os.dup(1)
        r, w = os.pipe()
        try:
            import fcntl
            fcntl.fcntl(w, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)  # room for bursts
        except OSError:
            pass
        st = os.fstat(w)
        self._pipe = (st.st_dev, st.st_ino)
        os.dup2(w, 1)
        os.close(w)
        self._saved = target
        self._reader = threading.Thread(target=self._read, args=(r, os.dup(target)),
                                        daemon=True, name="hil-bus-watch")
        self._reader.start()

    def _ours(self) -> bool:
        """Whether fd 1 is still our pipe (someone else may have pointed it elsewhere since)."""
        try:
            st = os.fstat(1)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == self._pipe

    def _restore(self) -> threading.Thread | None:
        _flush_stdout()
        saved, self._saved = self._saved, None
        if saved is not None:
            if self._ours():  # else leave fd 1 to whoever set it
                os.dup2(saved, 1)  # the pipe's write end goes: the reader sees its end
            os.close(saved)
        reader, self._reader = self._reader, None
        return reader

    def _lost(self) -> None:
        """The reader saw the pipe's end while watches are open: someone pointed fd 1 elsewhere
        (pytest does between a test's phases). Take it again, passing on to its new target."""
        with self._lock:
            if self.watches and self._reader is threading.current_thread():
                if self._saved is not None:
                    os.close(self._saved)
                self._redirect()

    def _read(self, r: int, out: int) -> None:
        """Pass fd 1's bytes on, less zenoh's lines (parsed); a partial line that may start a
        log line waits for its end (0.2 s at most), any other is passed on at once."""
        parser, pending, since = _Parser(), b"", 0.0
        try:
            while True:
                chunk = b""
                if select.select([r], [], [], 0.2)[0]:
                    chunk = os.read(r, 1 << 16)
                    if not chunk:
                        break
                data = pending + chunk
                cut = data.rfind(b"\n") + 1
                done, pending = data[:cut], data[cut:]
                if pending:
                    if cut or not since:
                        since = time.monotonic()
                    if pending[:1] not in b"\x1b0123456789" or time.monotonic() - since > 0.2:
                        done, pending = data, b""
                if not pending:
                    since = 0.0
                if done:
                    self._handle(parser, done, out)
            if pending:
                self._handle(parser, pending, out)
        finally:
            os.close(r)
            os.close(out)
        self._lost()

    def _handle(self, parser: _Parser, data: bytes, out: int) -> None:
        if any(k in data for k in _KEYWORDS):
            for line in _lines_with(data, _KEYWORDS):
                refusal = parser.line(line)
                if refusal is not None:
                    self._dispatch(refusal)
        if b"ThreadId(" in data:
            data = (_OUR_TRACE if self.forward_zenoh else _ZENOH_LINE).sub(b"", data)
        while data:
            try:
                n = os.write(out, data)
            except OSError:
                return  # the real stdout is gone: nothing to pass on to
            data = data[n:]

    def _dispatch(self, refusal: Refusal) -> None:
        watches = list(self.watches.copy())  # not under the lock: release() may hold it
        mine = [w for w in watches if w.owns(refusal)]
        for w in mine or watches:  # nobody's for sure: everyone's, rather than no one's
            w.offer(refusal)


def _lines_with(data: bytes, keywords: tuple[bytes, ...]) -> list[bytes]:
    """The lines of ``data`` holding any of ``keywords``, in order, each once."""
    starts: dict[int, bytes] = {}
    for kw in keywords:
        i = data.find(kw)
        while i >= 0:
            start = data.rfind(b"\n", 0, i) + 1
            end = data.find(b"\n", i)
            end = len(data) if end < 0 else end
            starts.setdefault(start, data[start:end])
            i = data.find(kw, end)
    return [starts[s] for s in sorted(starts)]


def _flush_stdout() -> None:
    for stream in (sys.stdout, sys.__stdout__):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass


class BusWatch:
    """The refusals of one run's router, as (event kind, detail) for the run's events.

    Open it before the ``RunBus`` (so it outlives the router) and ``attach`` the bus, or give
    the bus at once. Each distinct refusal (a login reason from one host; an ACL denial of one
    message kind on one key by one zid) is reported once when first seen; repeats are counted
    and reported at most every ``repeat_interval_s`` and at the end (a ``drain`` after
    ``close``). Beyond ``max_signatures`` distinct refusals, new ones are only counted. Thread
    safe: the tap's reader offers, the runner drains.

    ``acl=False`` watches logins only. Watching ACL denials turns on zenoh's TRACE log of the
    ACL, which formats one line per message the router checks (each sample in, and out to each
    subscriber): a cost in the router's threads, not the runner's. The subscriber is installed
    once per process, so the first watch's choice holds for the process.
    """

    def __init__(self, bus: RunBus | None = None, *, acl: bool = True,
                 max_signatures: int = MAX_SIGNATURES,
                 repeat_interval_s: float = REPEAT_INTERVAL_S) -> None:
        self._lock = threading.Lock()
        self._seen: dict[tuple[str, ...], _Seen] = {}
        self._new: list[_Seen] = []
        self._overflow: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.max_signatures, self.repeat_interval_s = max_signatures, repeat_interval_s
        self._bus: RunBus | None = None
        self._ports: set[tuple[str, str, str]] = set()
        self._closed = False
        self._tap = _Tap.get()
        self._tap.acquire(self, acl)
        #: whether ACL denials are watched (False if an earlier watch installed logins only)
        self.acl = self._tap.acl
        if bus is not None:
            self.attach(bus)

    def attach(self, bus: RunBus) -> None:
        """The run's bus: its listen endpoints and prefix tell its refusals from another's."""
        with self._lock:
            self._bus = bus
            self._ports = {_endpoint(e) for e in bus.endpoints.listen}

    def owns(self, refusal: Refusal) -> bool:
        with self._lock:
            if refusal.local is not None:
                proto, host, port = _endpoint(refusal.local)
                return any(p == proto and pt == port and h in (host, "0.0.0.0", "::", "")
                           for p, h, pt in self._ports)
            bus = self._bus
        return bus is not None and refusal.key is not None and \
            (refusal.key + "/").startswith(bus.prefix + "/")

    def offer(self, refusal: Refusal) -> None:
        with self._lock:
            self.counts[refusal.kind] = self.counts.get(refusal.kind, 0) + 1
            seen = self._seen.get(refusal.signature)
            if seen is not None:
                seen.repeats += 1
            elif len(self._seen) >= self.max_signatures:
                self._overflow[refusal.kind] = self._overflow.get(refusal.kind, 0) + 1
            else:
                seen = _Seen(refusal.kind, refusal.detail, refusal.zid)
                self._seen[refusal.signature] = seen
                self._new.append(seen)

    def drain(self) -> list[tuple[str, str]]:
        """Refusals since the last call, as (event kind, detail): each new one, then repeats
        due (all of them once the watch is closed), then those only counted."""
        links = self._links() if any(s.kind == ACL_DENIED for s in list(self._new)) else {}
        with self._lock:
            new, self._new = self._new, []
            now = time.monotonic()
            for s in new:
                s.reported_s = now
                if s.kind == ACL_DENIED:  # an ACL line gives only the zid: add its address
                    s.detail = _add_address(s.detail, links)
            out = [(s.kind, s.detail) for s in new]
            for s in self._seen.values():
                if s.repeats and (self._closed or now - s.reported_s >= self.repeat_interval_s):
                    out.append((s.kind, f"{s.detail} (again, {s.repeats} more times)"))
                    s.repeats, s.reported_s = 0, now
            for kind, n in sorted(self._overflow.items()):
                out.append((kind, f"{n} more refusals, not itemized (over "
                                  f"{self.max_signatures} distinct ones)"))
            self._overflow.clear()
        return out

    def _links(self) -> dict[str, str]:
        """The router's links now, by remote zid (called by ``drain``, never by the reader)."""
        bus = self._bus
        if bus is None or self._closed:
            return {}
        try:
            return {str(link.zid): link.dst for link in bus.session.info.links()}
        except Exception:  # the session is closing: the zid alone will do
            return {}

    def close(self) -> None:
        """Stop watching (fd 1 is restored when the last watch closes); a ``drain`` after
        this reports every repeat still counted."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._tap.release(self)

    def __enter__(self) -> BusWatch:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _add_address(detail: str, links: dict[str, str]) -> str:
    m = re.search(r"zid ([0-9a-f]+)", detail)
    if m is not None and m.group(1) in links:
        return detail.replace(m.group(0), f"{m.group(0)}, from {links[m.group(1)]}", 1)
    return detail
