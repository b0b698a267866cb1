"""The bus: per-link delivery schedules, and agents in separate Zenoh sessions on loopback."""

from __future__ import annotations

import pytest

from hil.bus import AgentPort, BusEndpoints, LinkSchedule, RunBus, free_port
from hil.clock import SimClock
from tests.study_fixture import Follower


def _msg(tick: int, dt: float = 0.1, **q: float) -> dict:
    return {"robot": "L", "tick": tick, "t_s": tick * dt, **q}


def test_delayed_sample_arrives_exactly_tau_later():
    link = LinkSchedule("L", "F", delay_s=1.0)
    clock = SimClock()
    seen = []
    for k in range(40):
        link.push(_msg(k, x_m=float(k)))
        seen.append(link.delivered(clock.now())["tick"])
        clock.sleep_until((k + 1) * 0.1)
    # before τ the initial sample stands in; from τ on, tick k sees tick k - 10 exactly
    assert seen[:11] == [0] * 11
    assert seen[10:] == list(range(0, 30))


def test_jitter_and_drop_are_seeded():
    def run(seed: int) -> list[int]:
        link = LinkSchedule("L", "F", delay_s=0.2, jitter_s=0.3, drop=0.2, seed=seed)
        out = []
        for k in range(200):
            link.push(_msg(k))
            m = link.delivered(k * 0.1)
            out.append(-1 if m is None else m["tick"])
        return out

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    link = LinkSchedule("L", "F", drop=0.25, seed=5)
    for k in range(2000):
        link.push(_msg(k))
    assert 0.2 < link.dropped / link.received < 0.3
    # delivered ticks never go backwards even when jitter reorders samples
    assert all(x <= y for x, y in zip(a, a[1:], strict=False))


@pytest.fixture
def bus():
    port = free_port()
    b = RunBus("hil/test-run", BusEndpoints(listen=[f"tcp/127.0.0.1:{port}"]))
    yield b
    b.close()


def _join(bus: RunBus, port: AgentPort, robots: list[str]) -> None:
    import time

    for _ in range(2000):
        for r in robots:
            bus.put(bus.key("state", r), {"robot": r, "hello": True, "tick": -1, "t_s": 0})
        if port.states.joined():
            return
        time.sleep(0.005)
    raise AssertionError("agent did not join")


def test_follower_command_depends_only_on_what_its_neighbour_published(bus):
    # the follower runs in its own Zenoh session and subscribes to F and L only
    agent = Follower("F", "L", gain=2.0)
    port = AgentPort("F", bus.peer_endpoints(), bus.prefix, state_inputs=agent.state_inputs)
    try:
        _join(bus, port, ["F", "L"])
        commands = []
        for k, leader_x in enumerate([0.5, 0.9, 0.9]):
            bus.put(bus.key("state", "F"), {"robot": "F", "tick": k, "t_s": k * 0.1, "x_m": 0.0})
            bus.put(bus.key("state", "L"), {"robot": "L", "tick": k, "t_s": k * 0.1,
                                            "x_m": leader_x})
            # a robot that is not a neighbour publishes wild values: they must not matter
            bus.put(bus.key("state", "Z"), {"robot": "Z", "tick": k, "t_s": k * 0.1,
                                            "x_m": 1e6 * (k + 1)})
            assert port.states.wait_tick(k, 5.0) == []
            delivered = port.states.delivered(k * 0.1)
            assert set(delivered) == {"F", "L"}
            commands.append(agent.command(k * 0.1, delivered, {})["wheel_left_rad_s"])
        assert commands[0] == pytest.approx(2.0 * (0.5 - 0.1))
        assert commands[1] == pytest.approx(2.0 * (0.9 - 0.1))
        assert commands[1] == commands[2]  # Z changed, the neighbour did not: same command
    finally:
        port.close()


def test_delay_through_two_sessions(bus):
    port = AgentPort("F", bus.peer_endpoints(), bus.prefix, state_inputs=("F", "L"),
                     links={"L": {"delay_s": 0.5}})
    try:
        _join(bus, port, ["F", "L"])
        clock = SimClock()
        got = []
        for k in range(20):
            t = clock.now()
            for r in ("F", "L"):
                bus.put(bus.key("state", r), {"robot": r, "tick": k, "t_s": t, "x_m": float(k)})
            assert port.states.wait_tick(k, 5.0) == []
            d = port.states.delivered(t)
            got.append((d["F"]["tick"], d["L"]["tick"]))
            clock.sleep_until((k + 1) * 0.1)
        assert [f for f, _ in got] == list(range(20))  # own state undelayed
        assert [lt for _, lt in got][5:] == list(range(15))  # L arrives 0.5 s = 5 ticks later
    finally:
        port.close()


def test_update_instants_hold_samples_between_updates():
    link = LinkSchedule("L", "F", update_s=2.0)
    seen = []
    for k in range(60):
        link.push(_msg(k))
        seen.append(link.delivered(k * 0.1)["tick"])
    # a new sample at t = 0, 2, 4 s; held in between
    assert seen[:20] == [0] * 20 and seen[20:40] == [20] * 20 and seen[40:] == [40] * 20
    assert link.updates == [0.0, 2.0, 4.0]


def test_random_update_times_are_seeded_and_positive():
    def instants(seed: int) -> list[float]:
        link = LinkSchedule("L", "F", update_s=2.0, update_std_s=0.5, seed=seed)
        for k in range(1000):
            link.push(_msg(k))
            link.delivered(k * 0.1)
        return link.updates

    a, b, c = instants(4), instants(4), instants(5)
    assert a == b and a != c
    gaps = [y - x for x, y in zip(a, a[1:], strict=False)]
    assert all(g > 0 for g in gaps)
    assert 1.6 < sum(gaps) / len(gaps) < 2.6  # mean 2 s, quantised to the 0.1 s period


def test_a_port_taken_between_its_choice_and_the_bind_is_chosen_again(monkeypatch):
    """Two runs starting at once (hil run --jobs) may pick the same free port: the second
    takes another instead of failing."""
    import socket

    import hil.bus as bus_module

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    second = bus_module.free_port()
    ports = [taken.getsockname()[1], second]
    monkeypatch.setattr(bus_module, "free_port", lambda: ports.pop(0))
    try:
        with bus_module.RunBus("hil/port-race") as b:
            assert b.endpoints.listen == [f"tcp/127.0.0.1:{second}"]
    finally:
        taken.close()
