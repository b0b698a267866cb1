"""Issue 14 (scale): one Zenoh session for a process's agents, a wall clock that starts when the
loop is ready, late states held stale, device exchanges overlapped, fakes that stop at once."""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path

import pytest

from drivers.base import Device, DeviceURL
from drivers.epuck_fake import FakeEPuck
from hil.bus import AgentPort, AgentSession, BusEndpoints, Inbox, RunBus, encode, free_port
from hil.clock import WallClock
from hil.device_io import DeviceIO
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.fixture
def bus():
    b = RunBus("hil/scale-test", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    yield b
    b.close()


def _hello(bus: RunBus, robots: list[str], ports: list[AgentPort]) -> None:
    for _ in range(2000):
        for r in robots:
            bus.put(bus.key("state", r), {"robot": r, "hello": True, "tick": -1, "t_s": 0})
        for p in ports:
            p.publish_aux({"robot": p.robot, "hello": True, "tick": -1, "t_s": 0})
        if all(p.states.joined() and p.aux.joined() for p in ports):
            return
        time.sleep(0.005)
    raise AssertionError("ports did not join")


def test_many_ports_share_one_session_and_get_only_their_inputs(bus):
    robots = [f"R{i}" for i in range(24)]
    shared = AgentSession(bus.peer_endpoints(), bus.prefix)
    before = _fds()
    ports = [AgentPort(r, bus.peer_endpoints(), bus.prefix, session=shared,
                       state_inputs=(r, robots[i - 1]), aux_inputs=(robots[i - 1],))
             for i, r in enumerate(robots)]
    try:
        assert _fds() - before <= 4  # no session, socket or mapping per agent
        assert {id(p.session) for p in ports} == {id(shared.session)}
        _hello(bus, robots, ports)
        for k in range(3):
            for r in robots:
                bus.put(bus.key("state", r), {"robot": r, "tick": k, "t_s": k * 0.1, "x_m": k})
            for p in ports:
                assert p.states.wait_tick(k, 5.0) == []
                got = p.states.delivered(k * 0.1)
                assert set(got) == set(p.states.schedules) and got[p.robot]["tick"] == k
                p.publish_aux({"robot": p.robot, "tick": k, "t_s": k * 0.1, "u": 1.0})
            for p in ports:
                assert p.aux.wait_tick(k, 5.0) == []
        for p in ports:  # each aux sample reached its reader once (not again via the router)
            (src,) = p.aux.schedules
            assert p.aux.schedules[src].received == 3
            assert p.rejected == {}
    finally:
        for p in ports:
            p.close()
        shared.close()


def test_shared_session_still_checks_each_publishers_signature(bus):
    shared = AgentSession(bus.peer_endpoints(), bus.prefix)
    f = AgentPort("F", bus.peer_endpoints(), bus.prefix, session=shared, state_inputs=("F",),
                  aux_inputs=("G",))
    g = AgentPort("G", bus.peer_endpoints(), bus.prefix, session=shared, state_inputs=("G",))
    try:
        _hello(bus, ["F", "G"], [f, g])
        # F's identity puts a sample on G's aux key: signed by the wrong publisher
        payload = encode({"robot": "G", "tick": 0, "t_s": 0.0, "u": 9.0})
        key = f"{bus.prefix}/aux/G"
        shared.session.put(key, payload, attachment=f.endpoints.sign(key, payload))
        g.publish_aux({"robot": "G", "tick": 0, "t_s": 0.0, "u": 1.0})
        assert f.aux.wait_tick(0, 5.0) == []
        deadline = time.monotonic() + 5
        while not f.rejected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert f.rejected == {"bus_unknown_publisher": 1}
        assert f.aux.delivered(0.0)["G"]["u"] == 1.0
    finally:
        f.close()
        g.close()
        shared.close()


def test_wall_clock_time_zero_is_when_the_loop_starts():
    clock = WallClock()
    time.sleep(0.05)
    assert clock.now() >= 0.05
    clock.start()
    assert clock.now() < 0.01
    assert clock.sleep_until(0.02) and clock.missed_deadlines == 0


class _SlowLink(Device):
    """A device whose exchange waits on its 'wire' until every link is in the middle of its
    own exchange (``wire``: a barrier): exchanges done one after another never all meet."""

    def __init__(self, name: str, wire: threading.Barrier, fail: bool = False) -> None:
        super().__init__(name)
        self.wire, self.fail = wire, fail

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: object) -> Device:
        raise NotImplementedError

    def _open(self) -> None: ...

    def _close(self) -> None: ...

    def stop(self) -> None: ...

    def apply(self, command):
        self.wire.wait()
        if self.fail:
            raise RuntimeError(f"{self.name} failed")
        return {"v": command["v"]}


def test_device_exchanges_overlap_and_come_back_in_order():
    wire = threading.Barrier(8, timeout=10.0)  # broken if the 8 exchanges do not overlap
    devs = {f"D{i}": _SlowLink(f"D{i}", wire, fail=(i == 3)) for i in range(8)}
    io = DeviceIO(devs)
    try:
        out = io.apply_all([(d, {"v": float(i)}) for i, d in enumerate(devs.values())])
    finally:
        io.close()
    assert not wire.broken  # all 8 were in flight at once: the tick costs the slowest link
    assert [o if isinstance(o, dict) else "error" for o in out] == \
        [{"v": 0.0}, {"v": 1.0}, {"v": 2.0}, "error", {"v": 4.0}, {"v": 5.0}, {"v": 6.0},
         {"v": 7.0}]


def test_fakes_stop_without_waiting_for_a_poll():
    fakes = [FakeEPuck(name=f"f{i}").start() for i in range(10)]
    time.sleep(0.05)
    t0 = time.perf_counter()
    for f in fakes:
        f.stop()
    assert time.perf_counter() - t0 < 0.1  # was up to 20 ms each
    assert all(f._thread is not None and not f._thread.is_alive() for f in fakes)


def test_a_late_state_is_held_stale_not_a_traceback(follow_yaml, tmp_path, monkeypatch):
    """Wall clock: F's own state is late at tick 0 (nothing to hold: a zero command) and L's at
    tick 5 (its last state, marked stale); the run completes with late_state events."""
    real_wait, real_delivered = Inbox.wait_tick, Inbox.delivered

    def wait_tick(self, tick, timeout_s, ignore=()):
        real_wait(self, tick, timeout_s, ignore)
        return {0: ["F", "L"], 5: ["L"]}.get(tick, []) if "L" in self.schedules else []

    first: set[int] = set()

    def delivered(self, now_s):  # tick 0 (its first call, whatever the clock says): nothing
        if "L" in self.schedules and id(self) not in first:
            first.add(id(self))
            return {}
        return real_delivered(self, now_s)

    monkeypatch.setattr(Inbox, "wait_tick", wait_tick)
    monkeypatch.setattr(Inbox, "delivered", delivered)
    exp = load_experiment(follow_yaml())
    summary = Runner(exp, RunOptions(out=tmp_path / "out", progress=False, realtime=True)).run()
    assert summary["status"] == "completed", summary
    folder = Path(tmp_path / "out" / summary["runs"][0]["folder"])
    with (folder / "events.csv").open() as fh:
        late = [r for r in csv.DictReader(fh) if r["kind"] == "late_state" and r["robot"] == "F"]
    assert [(r["tick"], r["detail"]) for r in late] == [("0", "F, L"), ("5", "L")]
    with (folder / "commands.csv").open() as fh:
        first = next(r for r in csv.DictReader(fh) if r["robot"] == "F")
    assert first["tick"] == "0" and float(first["no_state"]) == 2.0
