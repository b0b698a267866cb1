"""``hil run --live``: a Foxglove WebSocket client watches a run while it goes (loopback)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

from hil.errors import HilError
from hil.foxglove_channels import LiveServer, parse_live
from hil.live_client import LiveClient
from tests.test_recording_schemas import poses_xy

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ("F1", "F2", "F3", "L")


def test_live_addresses():
    assert parse_live(None) == ("127.0.0.1", 8765)  # loopback unless asked
    assert parse_live("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_live(":9000") == ("127.0.0.1", 9000)
    assert parse_live("192.168.1.20:8765") == ("192.168.1.20", 8765)
    assert parse_live("[::1]:8765") == ("::1", 8765)
    for bad in ("host:http", "127.0.0.1:70000"):
        with pytest.raises(HilError, match="--live"):
            parse_live(bad)


def test_a_bad_live_address_is_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run",
                           str(ROOT / "experiments/p1_formation.yaml"), "--out",
                           str(tmp_path / "out"), "--live", "127.0.0.1:99999"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and "--live 127.0.0.1:99999" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_the_sdk_server_speaks_the_protocol_under_its_new_name():
    """foxglove-sdk 0.30 answers ``foxglove.websocket.v1`` offered beside ``foxglove.sdk.v1``
    (what Foxglove sends) and refuses the old name alone: a fact of the SDK, kept in view."""
    server = LiveServer("127.0.0.1", 0)
    try:
        client = LiveClient("127.0.0.1", server.port)
        assert client.protocol == "foxglove.sdk.v1"
        client.close()
        with pytest.raises(ConnectionError, match="400"):
            LiveClient("127.0.0.1", server.port, subprotocols=("foxglove.websocket.v1",))
    finally:
        server.stop()


def _start_live_run(tmp_path: Path) -> tuple[subprocess.Popen[str], int]:
    # runs of 60 s: the tests' few seconds of messages stay within the first run (each run has
    # channels of its own; on a loaded machine a 10 s run could end inside the window)
    exp = tmp_path / "p1_live.yaml"
    exp.write_text(f"extends: {ROOT / 'experiments/p1_formation.yaml'}\nduration_s: 60\n",
                   encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run",
                             str(exp), "--realtime",
                             "--no-plots", "--out", str(tmp_path / "out"), "--live",
                             "127.0.0.1:0"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    found = re.search(r"live view: ws://127\.0\.0\.1:(\d+)", line)
    if found is None:
        proc.kill()
        raise AssertionError(f"no live address printed: {line!r}")
    return proc, int(found.group(1))


def test_a_client_receives_every_robot_every_period(tmp_path):
    proc, port = _start_live_run(tmp_path)
    try:
        client = LiveClient("127.0.0.1", port)
        topics = {"/poses", *(f"/state/{r}" for r in ROBOTS)}
        assert client.wait_for_topics(topics, timeout_s=15), sorted(client.topics())
        channels = client.topics()
        assert channels["/poses"]["schemaName"] == "foxglove.PosesInFrame"
        assert channels["/poses"]["encoding"] == "protobuf"
        client.subscribe(sorted(topics))
        poses: dict[int, list[tuple[float, float]]] = {}
        states: dict[int, set[str]] = defaultdict(set)  # tick → robots
        tick_ns: dict[int, int] = {}
        for topic, t_ns, data in client.messages(timeout_s=2.0):
            if topic == "/poses":
                assert t_ns not in poses  # one message per period
                poses[t_ns] = poses_xy(data)
            else:
                msg = json.loads(data)
                states[msg["tick"]].add(msg["robot"])
                tick_ns[msg["tick"]] = t_ns
        client.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    ticks = sorted(states)
    assert len(ticks) >= 10  # 2 s of a 100 ms loop, less the time to subscribe
    assert ticks == list(range(ticks[0], ticks[-1] + 1))  # no period skipped
    inner = ticks[1:-1]  # the first and last may straddle the subscription
    assert all(states[k] == set(ROBOTS) for k in inner), {k: states[k] for k in inner}
    assert all(len(p) == len(ROBOTS) for p in poses.values())  # every robot in each
    # one poses message per period; a tick whose states all reach the recorder only after the
    # next tick's (a loaded machine) is folded into that tick's scene, so allow a few
    missing = [k for k in inner if tick_ns[k] not in poses]
    assert len(missing) <= len(inner) // 10, (missing, sorted(poses), tick_ns)
    assert len(poses) <= len(ticks) + 1
