"""Issue 9: a closed bus. The injection of the issue replayed against a run, sessions with the
run's login but the wrong robot, ticks ahead of the clock, and mutual TLS with the run's login."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from hil.bus import AgentPort, BusEndpoints, RunBus, encode, free_port, zenoh_config
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions

INJECTED_TICK = 10**6


def _intruder_config(endpoint: str, mode: str = "peer") -> zenoh.Config:
    """A session as the issue's intruder had it: the run's port, no credentials."""
    return zenoh_config(BusEndpoints(listen=[] if mode == "client" else ["tcp/127.0.0.1:0"],
                                     connect=[endpoint], mode=mode))


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _run_follow(follow_yaml, out: Path, on_tick=None) -> tuple[Runner, dict]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    runner = Runner(load_experiment(follow_yaml()),
                    RunOptions(out=out, progress=False,
                               endpoints=BusEndpoints(listen=[endpoint])))
    if on_tick is not None:
        runner.on_tick = lambda spec, k: on_tick(runner, endpoint, spec, k)
    return runner, runner.run()


def test_injection_of_the_issue_reaches_nothing(follow_yaml, tmp_path):
    """A local session without the run's credentials subscribes to hil/** and publishes 30
    leader states with tick 10**6 during the run: it sees nothing, and nothing changes."""
    seen: list[int] = []
    attempt: dict[str, object] = {}

    def intrude(runner: Runner, endpoint: str, spec, k: int) -> None:
        if k != 3:
            return
        key = f"hil/{runner.run_id}/{spec.label}/state/L"
        with zenoh.open(_intruder_config(endpoint)) as s:
            s.declare_subscriber("hil/**", lambda smp: seen.append(
                json.loads(smp.payload.to_bytes())["tick"]))
            for i in range(30):
                s.put(key, encode({"robot": "L", "tick": INJECTED_TICK + i, "t_s": 1e5,
                                   "x_m": 50.0}))
            time.sleep(0.2)  # the run's next states would be seen by now
            attempt["peers"] = len(list(s.info.peers_zid())) + len(list(s.info.routers_zid()))
        try:  # as a client it cannot even open
            zenoh.open(_intruder_config(endpoint, mode="client")).close()
            attempt["client"] = "opened"
        except zenoh.ZError:
            attempt["client"] = "refused"

    _, clean = _run_follow(follow_yaml, tmp_path / "clean")
    _, attacked = _run_follow(follow_yaml, tmp_path / "attacked", intrude)
    assert clean["status"] == attacked["status"] == "completed"
    assert attempt == {"peers": 0, "client": "refused"}  # never joined the run
    assert seen and min(seen) >= INJECTED_TICK  # only its own samples, none of the run's
    a, b = tmp_path / "clean" / "C1-P", tmp_path / "attacked" / "C1-P"
    assert (a / "commands.csv").read_bytes() == (b / "commands.csv").read_bytes()
    assert (a / "states.csv").read_bytes() == (b / "states.csv").read_bytes()
    assert max(int(r["tick"]) for r in _rows(b / "states.csv")) == 20
    assert clean["runs"][0]["metrics"] == attacked["runs"][0]["metrics"]
    # the attempt is an event (the router turned the sessions away: hil/bus_watch.py)
    refused = [e for e in _rows(b / "events.csv") if e["kind"] == "bus_auth_refused"]
    assert refused and all(int(e["tick"]) >= 3 for e in refused)
    assert "127.0.0.1" in refused[0]["detail"]
    assert not [e for e in _rows(a / "events.csv") if e["kind"].startswith("bus_")]
    assert attacked["runs"][0]["verifier"]["bus_refusals"]["bus_auth_refused"] == len(refused)


@pytest.fixture
def bus():
    b = RunBus("hil/sec-run", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    yield b
    b.close()


def _tap(bus: RunBus, got: list[tuple[str, dict]]) -> zenoh.Session:
    s = zenoh.open(zenoh_config(bus.peer_endpoints()))
    s.declare_subscriber(f"{bus.prefix}/**", lambda smp: got.append(
        (str(smp.key_expr)[len(bus.prefix) + 1:], json.loads(smp.payload.to_bytes()))))
    return s


def _join(bus: RunBus, ports: list[AgentPort], robots: list[str]) -> None:
    for _ in range(400):
        for r in robots:
            bus.put(bus.key("state", r), {"robot": r, "hello": True, "tick": -1, "t_s": 0})
        for p in ports:
            p.publish_aux({"robot": p.robot, "hello": True, "tick": -1, "t_s": 0})
        if all(p.states.joined() and p.aux.joined() for p in ports):
            return
        time.sleep(0.005)
    raise AssertionError("ports did not join")


def test_the_dictionary_does_not_stay_on_disk(bus):
    assert bus.endpoints.dictionary_file is not None
    assert not Path(bus.endpoints.dictionary_file).exists()
    assert bus.endpoints.mode == "router" and bus.peer_endpoints().mode == "client"
    users = {u for u, _ in bus.auth.logins.values()}
    assert len(users) == 3 and all(u.startswith("hil-") for u in users)  # agent, recorder, control
    assert RunBus("hil/other", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"])) \
        .auth.secret != bus.auth.secret


def test_a_wrong_password_does_not_join(bus):
    peer = bus.peer_endpoints()
    bad = BusEndpoints(connect=peer.connect, mode="client", user=peer.user, password="guess")
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(bad))


def test_the_wrong_robot_cannot_publish_commands_states_or_aux(bus):
    """A session with the run's agent login but signing as L: Zenoh's ACL refuses its commands,
    states and events; its aux under F's name and its unsigned aux are dropped and counted."""
    got: list[tuple[str, dict]] = []
    tap = _tap(bus, got)
    f = AgentPort("F", bus.peer_endpoints(), bus.prefix, state_inputs=("F", "L"),
                  aux_inputs=("L",))
    g = AgentPort("G", bus.peer_endpoints(), bus.prefix, state_inputs=("G",),
                  aux_inputs=("F", "L"))
    lead = AgentPort("L", bus.peer_endpoints(), bus.prefix, state_inputs=("L",))
    wrong = bus.peer_endpoints().for_user("agent_L")
    try:
        with zenoh.open(zenoh_config(wrong)) as s:
            _join(bus, [f, g, lead], ["F", "L", "G"])
            for key in ("cmd/F", "state/L", "event", "link_stats/F"):
                payload = encode({"robot": "F", "tick": 0, "t_s": 0.0, "wheel_left_rad_s": 9.0})
                full = f"{bus.prefix}/{key}"
                s.put(full, payload, attachment=wrong.sign(full, payload))
            forged = encode({"robot": "F", "tick": 0, "t_s": 0.0, "u": 9.0})
            s.put(f"{bus.prefix}/aux/F", forged,
                  attachment=wrong.sign(f"{bus.prefix}/aux/F", forged))  # signed as L
            s.put(f"{bus.prefix}/aux/L", encode({"robot": "L", "tick": 0, "t_s": 0.0}))
            for r in ("F", "L", "G"):
                bus.put(bus.key("state", r), {"robot": r, "tick": 0, "t_s": 0.0, "x_m": 1.0})
            assert f.states.wait_tick(0, 5.0) == [] and g.states.wait_tick(0, 5.0) == []
            deadline = time.monotonic() + 5
            while sum(g.rejected.values()) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.1)
        assert f.states.delivered(0.0)["L"]["x_m"] == 1.0
        assert g.aux.delivered(0.0) == {}  # neither aux sample was taken
        assert g.rejected == {"bus_unknown_publisher": 2}
        kinds = g.drain_rejections()
        assert sorted(d.split(":")[0].rsplit("/", 1)[-1] for _, d in kinds) == ["F", "L"]
        assert g.drain_rejections() == []  # drained once
        assert f.rejected == {"bus_unknown_publisher": 1}  # the unsigned aux/L
        keys = {k for k, m in got if not m.get("hello")}
        assert keys <= {"state/F", "state/L", "state/G", "aux/F", "aux/L"}
        assert "cmd/F" not in keys and "event" not in keys and "link_stats/F" not in keys
        assert not any(k == "state/L" and m.get("wheel_left_rad_s") for k, m in got)
    finally:
        for p in (f, g, lead):
            p.close()
        tap.close()


def test_ticks_ahead_of_the_clock_are_dropped(bus):
    """Even signed by the run (a stolen key), tick 10**6 is outside the window: dropped."""
    port = AgentPort("F", bus.peer_endpoints(), bus.prefix, state_inputs=("F", "L"))
    try:
        _join(bus, [port], ["F", "L"])
        for k in range(3):
            for r in ("F", "L"):
                bus.put(bus.key("state", r), {"robot": r, "tick": k, "t_s": 0.1 * k,
                                              "x_m": float(k)})
            if k == 1:  # published before tick 1 is waited for: tick 2 held, 10**6 dropped
                bus.put(bus.key("state", "L"), {"robot": "L", "tick": INJECTED_TICK,
                                                "t_s": 1e5, "x_m": 50.0})
            assert port.states.wait_tick(k, 5.0) == []
            assert port.states.delivered(0.1 * k)["L"]["tick"] == k
        assert port.rejected == {"bus_tick_window": 1}
        ((kind, detail),) = port.drain_rejections()
        assert kind == "bus_tick_window" and str(INJECTED_TICK) in detail
    finally:
        port.close()


def test_a_sample_of_the_next_tick_waits_for_it():
    from hil.bus import Inbox, LinkSchedule

    inbox = Inbox({"L": LinkSchedule("L", "F")})
    inbox.on_sample("L", encode({"robot": "L", "tick": 0, "t_s": 0.0}))
    assert inbox.delivered(0.0) == {}  # tick 0 before anyone waited for it: held
    assert inbox.wait_tick(0, 1.0) == []
    assert inbox.delivered(0.0)["L"]["tick"] == 0
    inbox.on_sample("L", b"{not json")
    inbox.on_sample("L", encode({"robot": "L", "tick": "7", "t_s": 0.0}))
    inbox.on_sample("L", encode({"robot": "L", "tick": 2, "t_s": 0.0}))
    assert inbox.rejections.counts == {"bus_bad_sample": 2, "bus_tick_window": 1}


def _make_certs(folder: Path) -> dict[str, str]:
    def ossl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True,
                       timeout=30)

    ossl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
         "ca.pem", "-days", "2", "-subj", "/CN=hil-test-ca")
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for name in ("router", "client"):
        ossl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out",
             f"{name}.csr", "-subj", f"/CN={name}")
        ossl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "ext.cnf")
    return {n: str(folder / n) for n in ("ca.pem", "router.pem", "router.key", "client.pem",
                                         "client.key")}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl for certificates")
def test_mutual_tls_from_the_lab_combines_with_the_run_login(tmp_path):
    files = _make_certs(tmp_path)
    tls = "transport/link/tls/"
    lab = {tls + "root_ca_certificate": json.dumps(files["ca.pem"]),
           tls + "listen_certificate": json.dumps(files["router.pem"]),
           tls + "listen_private_key": json.dumps(files["router.key"]),
           tls + "connect_certificate": json.dumps(files["client.pem"]),
           tls + "connect_private_key": json.dumps(files["client.key"]),
           tls + "enable_mtls": "true"}
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with RunBus("hil/tls-run", BusEndpoints(listen=[endpoint], extra_json5=lab)) as bus:
        peer = bus.peer_endpoints()
        assert peer.connect == [endpoint]
        port = AgentPort("F", peer, bus.prefix, state_inputs=("F",))
        try:
            _join(bus, [port], ["F"])  # certificates and login: joined
        finally:
            port.close()
        no_cert = {k: v for k, v in lab.items() if "connect_" not in k}
        for denied in (BusEndpoints(connect=[endpoint], mode="client", extra_json5=lab),
                       BusEndpoints(connect=[endpoint], mode="client", extra_json5=no_cert,
                                    user=peer.user, password=peer.password)):
            with pytest.raises(zenoh.ZError):
                zenoh.open(zenoh_config(denied))
