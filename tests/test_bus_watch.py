"""Issue 9: what the run's router refuses is an event. A client with a wrong password, an agent
login putting a key the ACL denies, a clean run (nothing), and a flood (bounded)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from hil.bus import BusEndpoints, RunBus, free_port, zenoh_config
from hil.bus_watch import ACL_DENIED, AUTH_REFUSED, BusWatch, Refusal, _Parser
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def _watched() -> Iterator[tuple[RunBus, BusWatch]]:
    """A router and its watch, opened in the test's body (pytest points fd 1 elsewhere
    between a fixture's setup and the test: a refusal right then would go to its capture)."""
    with BusWatch() as watch:  # before the router: it outlives it
        with RunBus("hil/watch-run",
                    BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"])) as bus:
            watch.attach(bus)
            yield bus, watch


def _wait(watch: BusWatch, n: int, timeout_s: float = 3.0) -> list[tuple[str, str]]:
    got: list[tuple[str, str]] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += watch.drain()
        time.sleep(0.02)
    time.sleep(0.1)  # and nothing more arrives
    return got + watch.drain()


def test_a_wrong_password_is_one_auth_refused_event():
    with _watched() as (bus, watch):
        _wrong_password(bus, watch)


def _wrong_password(bus: RunBus, watch: BusWatch) -> None:
    peer = bus.peer_endpoints()
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(BusEndpoints(connect=peer.connect, mode="client",
                                             user=peer.user, password="guess")))
    ((kind, detail),) = _wait(watch, 1)
    assert kind == AUTH_REFUSED
    assert "Invalid password" in detail and "from tcp/127.0.0.1:" in detail and "zid " in detail
    assert watch.counts == {AUTH_REFUSED: 1}


def test_no_credentials_is_refused_and_joining_is_not():
    with _watched() as (bus, watch):
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(BusEndpoints(connect=bus.peer_endpoints().connect,
                                                 mode="client")))
        zenoh.open(zenoh_config(bus.peer_endpoints())).close()  # the recorder: no event
        ((kind, detail),) = _wait(watch, 1)
    assert kind == AUTH_REFUSED and "Expected extension" in detail


def test_an_agent_putting_a_state_or_a_command_is_acl_denied():
    """In a fresh process: zenoh's log filter is set once per process, and the runs of other
    tests have set it to logins only (``--bus-watch logins``, the default)."""
    out = subprocess.run([sys.executable, "-c", "from tests.test_bus_watch import _acl_scenario;"
                          " _acl_scenario(); print('ok')"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=False)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def _acl_scenario() -> None:
    with _watched() as (bus, watch):
        assert watch.acl
        _agent_puts(bus, watch)


def _agent_puts(bus: RunBus, watch: BusWatch) -> None:
    agent = bus.peer_endpoints().for_user("agent_L")
    with zenoh.open(zenoh_config(agent)) as s:
        cmd = s.declare_publisher(f"{bus.prefix}/cmd/F1")  # declared: the ACL caches it
        for _ in range(20):
            s.put(f"{bus.prefix}/state/L", b"{}")
            cmd.put(b"{}")
            s.put(f"{bus.prefix}/aux/L", b"{}")  # allowed: not an event
        got = _wait(watch, 2, timeout_s=10.0)  # the router's trace may lag on a loaded machine
    assert {k for k, _ in got} == {ACL_DENIED}, got
    first = [e for e in got if "again" not in e[1]]  # each refusal once; repeats only counted
    state = [e for e in first if f"put on {bus.prefix}/state/L refused" in e[1]]
    assert len(state) == 1, got
    assert agent.user in state[0][1] and "from tcp/127.0.0.1:" in state[0][1]
    # A declared publisher's puts are checked against zenoh's ACL cache: its denial was
    # reported in every run in the working tree but missing in two runs on a fresh clone, so
    # it is checked when seen, not promised (README, --bus-watch acl).
    assert all(f"put on {bus.prefix}/cmd/F1 refused" in e[1] for e in first if e not in state)
    watch.close()
    again = watch.drain()  # the repeats, counted, once the watch is closed
    assert any("(again, 19 more times)" in d and "state/L" in d for _, d in again + got), \
        (got, again)
    assert watch.counts.get(ACL_DENIED, 0) >= 20


def test_a_clean_run_has_no_refusal_and_its_output_passes(follow_yaml, tmp_path, capfd):
    with BusWatch() as watch:  # attached to no bus: it takes every router's refusals
        print("before the run", flush=True)
        runner = Runner(load_experiment(follow_yaml()),
                        RunOptions(out=tmp_path / "out", progress=False,
                                   endpoints=BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"])))
        assert runner.run()["status"] == "completed"
        os.write(1, b"a partial line without its end")
        time.sleep(0.5)
        assert watch.drain() == [] and watch.counts == {}
    out = capfd.readouterr().out
    assert "before the run" in out and out.endswith("a partial line without its end")
    assert "zenoh" not in out and "ThreadId" not in out


LINES = [
    "\x1b[2m2026-12-15T05:12:15.847111Z\x1b[0m \x1b[35mTRACE\x1b[0m acc-0 ThreadId(05) "
    "\x1b[2mzenoh_transport::unicast::establishment::accept\x1b[0m\x1b[2m:\x1b[0m Establishment "
    "Accept InitSyn: tcp/127.0.0.1:7447 => tcp/10.0.0.9:5000. Received: TransportMessage { body: "
    "InitSyn(InitSyn { version: 9, whatami: Client, zid: 83764af12dea66b5, resolution: 10 }) }",
    "2026-12-15T05:12:15.848984Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::establishment"
    "::accept: UsrPwd extension - Recv OpenSyn. Invalid password. at /x/usrpwd.rs:424.",
    "2026-12-15T05:10:35.424868Z TRACE  rx-0 ThreadId(08) zenoh::net::routing::interceptor::"
    "access_control: b1e0 on Interface(lo)+Username(hil-agent-f3)+Transport(Tcp)+b1e0 is "
    "unauthorized to Put (ingress) on hil/r/state/L",
    "2026-12-15T05:10:35.424868Z TRACE  rx-0 ThreadId(08) zenoh::net::routing::interceptor::"
    "access_control: b1e0 on Username(hil-agent-f3) is unauthorized to Put (egress) on hil/r/x",
]


def test_the_parser_reads_the_routers_lines():
    p = _Parser()
    assert p.line(LINES[0].encode()) is None  # a handshake begins: remembered
    auth = p.line(LINES[1].encode())
    assert isinstance(auth, Refusal) and auth.kind == AUTH_REFUSED
    assert auth.local == "tcp/127.0.0.1:7447" and auth.zid == "83764af12dea66b5"
    assert "from tcp/10.0.0.9:5000" in auth.detail and "usrpwd.rs" not in auth.detail
    acl = p.line(LINES[2].encode())
    assert acl is not None and acl.kind == ACL_DENIED and acl.key == "hil/r/state/L"
    assert "login hil-agent-f3" in acl.detail
    assert p.line(LINES[3].encode()) is None  # egress: the router withholding, not an attempt


def test_a_flood_is_bounded_and_counted():
    with BusWatch(max_signatures=3, repeat_interval_s=0.0) as watch:
        for i in range(10_000):
            watch.offer(Refusal(ACL_DENIED, (ACL_DENIED, str(i % 50)), f"put on k/{i % 50}"))
        first = watch.drain()
        assert [d for _, d in first[:3]] == ["put on k/0", "put on k/1", "put on k/2"]
        assert first[3:] == [(ACL_DENIED, f"{d} (again, 199 more times)")
                             for d in ("put on k/0", "put on k/1", "put on k/2")] + \
            [(ACL_DENIED, "9400 more refusals, not itemized (over 3 distinct ones)")]
        assert watch.drain() == [] and watch.counts == {ACL_DENIED: 10_000}
