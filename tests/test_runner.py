"""The one loop on a minimal study: result folder, determinism, delays, interrupt, safety stop."""

from __future__ import annotations

import csv
import json

from mcap.reader import make_reader

from drivers.factory import register_scheme
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from tests import spy_device
from tests.study_fixture import RECEIVED

register_scheme("spy+sim", "tests.spy_device:SpyRobot")
register_scheme("faulty+sim", "tests.spy_device:FaultyRobot")


def _run(path, out, **kw):
    runner = Runner(load_experiment(path), RunOptions(out=out, progress=False, **kw))
    return runner, runner.run()


def test_result_folder_and_summary_contract(follow_yaml, tmp_path):
    _, summary = _run(follow_yaml(), tmp_path / "out")
    assert summary["experiment"] == "follow" and summary["backend"] == "sim"
    assert summary["seed"] == 3 and summary["status"] == "completed"
    run = summary["runs"][0]
    assert (run["case"], run["controller"]) == ("C1", "P")
    assert set(run["metrics"]) == {"final_gap_m", "ticks"} and run["paper"] == {"final_gap_m": 0.1}
    assert summary["checks"] == [{"name": "ran", "passed": True, "detail": "1 runs"}]
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == summary
    folder = tmp_path / "out" / "C1-P"
    with (folder / "states.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:3] == ["t", "robot", "tick"]
    assert len(rows) == 2 * 21  # two robots, ticks 0..20 (the final state included)
    with (folder / "commands.csv").open() as fh:
        cmds = list(csv.DictReader(fh))
    assert len(cmds) == 2 * 20 + 2 and "applied_wheel_left_rad_s" in cmds[0]
    # the stop sent at the end is recorded: the last row of each robot, zeros, stop = 1
    for robot in ("L", "F"):
        last = [c for c in cmds if c["robot"] == robot][-1]
        assert last["stop"] == "1.0" and float(last["wheel_left_rad_s"]) == 0.0
    with (folder / "recording.mcap").open("rb") as fh:
        topics = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
    assert {"/state/L", "/state/F", "/cmd/L", "/cmd/F"} <= topics
    assert run["metrics"]["ticks"] == 21.0


def test_same_seed_same_tables(follow_yaml, tmp_path):
    path = follow_yaml()
    _, a = _run(path, tmp_path / "a")
    _, b = _run(path, tmp_path / "b")
    assert [r["metrics"] for r in a["runs"]] == [r["metrics"] for r in b["runs"]]
    for name in ("states.csv", "commands.csv", "events.csv"):
        assert (tmp_path / "a" / "C1-P" / name).read_bytes() == \
            (tmp_path / "b" / "C1-P" / name).read_bytes()


def test_link_delay_is_delivered_by_the_bus(follow_yaml, tmp_path):
    RECEIVED.clear()
    _run(follow_yaml("bus: {links: {'L->F': {delay_s: 0.5}}}\n"), tmp_path / "d")
    ticks = [r["leader_tick"] for r in RECEIVED]
    assert ticks[:6] == [0] * 6
    assert ticks[5:] == list(range(0, 15))


def test_interrupt_stops_every_robot_and_says_so(follow_yaml, tmp_path):
    spy_device.LOG.clear()
    runner = Runner(load_experiment(follow_yaml("sim: {device: 'spy+sim://'}\n")),
                    RunOptions(out=tmp_path / "i", progress=False))
    runner.on_tick = lambda spec, k: runner.interrupt.flag.set() if k == 5 else None
    summary = runner.run()
    assert summary["status"] == "interrupted"
    for name in ("L", "F"):
        assert spy_device.LOG[name][-1] == (0.0, 0.0)
    with (tmp_path / "i" / "C1-P" / "events.csv").open() as fh:
        kinds = [row["kind"] for row in csv.DictReader(fh)]
    assert "interrupted" in kinds
    with (tmp_path / "i" / "C1-P" / "states.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 2 * 6  # ticks 0..5 were kept


def test_safety_stop_ends_the_run_safely(follow_yaml, tmp_path):
    spy_device.LOG.clear()
    summary = _run(follow_yaml("sim: {device: 'faulty+sim://'}\n"), tmp_path / "s")[1]
    assert summary["status"] == "failed"
    assert any(not c["passed"] and "safety stop" in c["detail"] for c in summary["checks"])
    for name in ("L", "F"):
        assert spy_device.LOG[name][-1] == (0.0, 0.0)
    with (tmp_path / "s" / "C1-P" / "events.csv").open() as fh:
        kinds = [row["kind"] for row in csv.DictReader(fh)]
    assert "safety_stop" in kinds and "fault" in kinds


def test_a_device_that_cannot_open_fails_the_summary_not_a_traceback(follow_yaml, tmp_path):
    import pytest

    from hil.errors import HilError

    runner = Runner(load_experiment(follow_yaml("sim: {device: 'nosuch+sim://'}\n")),
                    RunOptions(out=tmp_path / "f", progress=False))
    with pytest.raises(HilError, match="robot L: cannot open device 'nosuch\\+sim://'"):
        runner.run()
    summary = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["runs"][0]["status"] == "failed"
    assert any(not c["passed"] and "cannot open device" in c["detail"]
               for c in summary["checks"])


def test_an_agent_that_does_not_command_what_its_device_needs_stops_before_anything_moves(
        follow_yaml, tmp_path, monkeypatch):
    import pytest

    from hil.errors import HilError
    from tests import study_fixture

    spy_device.LOG.clear()
    monkeypatch.setattr(study_fixture.Follower, "command_keys", ("vx_m_s", "vy_m_s"))
    runner = Runner(load_experiment(follow_yaml("sim: {device: 'spy+sim://'}\n")),
                    RunOptions(out=tmp_path / "c", progress=False))
    with pytest.raises(HilError, match=r"robot F: Follower commands vx_m_s, vy_m_s, but its "
                                       r"device 'diffdrive' needs wheel_left_rad_s, "
                                       r"wheel_right_rad_s"):
        runner.run()
    # nothing moved: the only wheel speeds any device got are the stops of closing
    assert all(speeds == (0.0, 0.0) for log in spy_device.LOG.values() for speeds in log)
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["status"] == "failed"


def test_samples_the_bus_refused_are_events(follow_yaml, tmp_path, monkeypatch):
    from hil import bus as hil_bus

    calls = {"n": 0}

    def one_forgery(self):
        calls["n"] += 1
        return [("bus_unknown_publisher", "aux/F signed by agent_L")] if calls["n"] == 3 else []

    monkeypatch.setattr(hil_bus.AgentPort, "drain_rejections", one_forgery)
    _run(follow_yaml(), tmp_path / "r")
    with (tmp_path / "r" / "C1-P" / "events.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["kind"] == "bus_unknown_publisher"]
    assert len(rows) == 1 and rows[0]["detail"] == "aux/F signed by agent_L"
