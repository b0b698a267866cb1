"""Faults injected from the experiment file: each is detected, the robots do what the safety
layer says, and the recording shows it. One test per row of the README's fault table."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from hil.errors import ConfigError, HilError
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from tests.study_fixture import RECEIVED

EPUCK = "sim: {device: 'epuck+fake://?model=epuck1&timeout_s=0.05'}\n"


def _run(follow_yaml, tmp_path: Path, extra: str) -> tuple[dict, Path]:
    out = tmp_path / "o"
    summary = Runner(load_experiment(follow_yaml(extra)), RunOptions(out=out, progress=False)).run()
    return summary, out / "C1-P"


def _rows(folder: Path, table: str) -> list[dict[str, str]]:
    with (folder / f"{table}.csv").open() as fh:
        return list(csv.DictReader(fh))


def _events(folder: Path, kind: str) -> list[dict[str, str]]:
    return [e for e in _rows(folder, "events") if e["kind"] == kind]


def _fault(kind: str, at_s: float, robot: str | None = "F", duration_s: float | None = None,
           ) -> str:
    parts = [f"kind: {kind}", f"at_s: {at_s}"]
    if robot:
        parts.append(f"robot: {robot}")
    if duration_s:
        parts.append(f"duration_s: {duration_s}")
    return "{" + ", ".join(parts) + "}"


@pytest.mark.parametrize(("fault", "detected_as"), [
    ("link_drop", "reconnect"), ("dropped_bytes", "resync"), ("garbage", "desync"),
    ("stall", "timeout")])
def test_link_faults_in_the_e_puck_fake_are_detected_and_recovered(follow_yaml, tmp_path,
                                                                   fault, detected_as):
    summary, folder = _run(follow_yaml, tmp_path,
                           EPUCK + f"faults: [{_fault(fault, 0.5)}]\n")
    assert summary["runs"][0]["status"] == "completed"
    start = _events(folder, "fault_start")
    assert len(start) == 1 and start[0]["robot"] == "F" and start[0]["fault"] == fault
    seen = [e for e in _events(folder, detected_as) if e["robot"] == "F"]
    assert seen and float(seen[0]["t"]) >= 0.5
    assert summary["runs"][0]["verifier"]["link_faults"].get(detected_as, 0) >= 1
    # the link came back: the follower still got commands to the end of the run
    assert max(int(r["tick"]) for r in _rows(folder, "commands")
               if r["robot"] == "F" and r.get("stop") != "1.0") == 19


def test_a_frozen_camera_makes_poses_stale_and_the_robots_stop(follow_yaml, tmp_path):
    summary, folder = _run(follow_yaml, tmp_path, "safety: {stale_pose_s: 0.25}\n"
                           f"faults: [{_fault('camera_freeze', 1.0, robot=None)}]\n")
    stale = _events(folder, "safety_stale_pose")
    # detected once the frozen poses are older than 0.25 s: from t = 1.3 s on, every period
    assert min(float(e["t"]) for e in stale) == pytest.approx(1.3)
    applied = [(float(r["t"]), float(r["applied_wheel_left_rad_s"]))
               for r in _rows(folder, "commands") if r["robot"] == "L" and r.get("stop") != "1.0"]
    assert all(w == 0.0 for t, w in applied if t >= 1.3 - 1e-9)
    assert all(w != 0.0 for t, w in applied if t < 1.0)
    assert summary["runs"][0]["safety"]["L"]["stale_pose"] > 0


def test_an_occluded_marker_stops_that_robot_only(follow_yaml, tmp_path):
    summary, folder = _run(follow_yaml, tmp_path, "safety: {stale_pose_s: 0.05}\n"
                           f"faults: [{_fault('marker_occlusion', 1.0, 'L', 0.5)}]\n")
    stale = _events(folder, "safety_stale_pose")
    assert {e["robot"] for e in stale} == {"L"}
    assert [float(e["t"]) for e in stale] == pytest.approx([1.0, 1.1, 1.2, 1.3, 1.4])
    states = [r for r in _rows(folder, "states") if r["robot"] == "L"]
    assert [float(r["stale"]) for r in states if 1.0 <= float(r["t"]) < 1.5 - 1e-9] == [1.0] * 5
    assert len(_events(folder, "fault_end")) == 1


def test_a_killed_agent_leaves_its_robot_stopped(follow_yaml, tmp_path):
    """Its liveliness token goes (as when its process dies): the runner sees it at once and
    stops its robot (safety.on_agent_lost: stop_robot); the run goes on."""
    summary, folder = _run(follow_yaml, tmp_path, f"faults: [{_fault('killed_agent', 1.0)}]\n")
    lost = _events(folder, "agent_lost")
    assert len(lost) == 1 and lost[0]["robot"] == "F" and float(lost[0]["t"]) == 1.0
    rows = [r for r in _rows(folder, "commands") if r["robot"] == "F" and r.get("stop") != "1.0"]
    for r in rows:
        dead = float(r["t"]) >= 1.0 - 1e-9
        assert (r["agent_dead"] == "1.0") == dead
        if dead:
            assert float(r["applied_wheel_left_rad_s"]) == 0.0
    assert summary["runs"][0]["status"] == "completed"


def test_a_bus_partition_holds_the_last_sample(follow_yaml, tmp_path):
    RECEIVED.clear()
    _run(follow_yaml, tmp_path, f"faults: [{_fault('bus_partition', 0.5, 'L', 0.5)}]\n")
    ticks = [r["leader_tick"] for r in RECEIVED]
    assert ticks[:5] == [0, 1, 2, 3, 4]
    assert ticks[5:10] == [4] * 5            # cut off from 0.5 s to 1.0 s: tick 4 held
    assert ticks[10:] == list(range(10, 20))  # delivered again


def test_a_foreign_state_changes_nothing(follow_yaml, tmp_path):
    clean, clean_folder = _run(follow_yaml, tmp_path / "a", "")
    forged, folder = _run(follow_yaml, tmp_path / "b",
                          f"faults: [{_fault('foreign_state', 0.5, 'L')}]\n")
    assert _rows(folder, "commands") == _rows(clean_folder, "commands")
    assert _rows(folder, "states") == _rows(clean_folder, "states")
    assert len(_events(folder, "fault_start")) == 1


def test_a_lost_agent_can_end_the_run(follow_yaml, tmp_path):
    summary, folder = _run(follow_yaml, tmp_path, "safety: {on_agent_lost: abort}\n"
                           f"faults: [{_fault('killed_agent', 1.0)}]\n")
    assert summary["runs"][0]["status"] == "failed"
    assert "agent F lost (its liveliness token went) at t = 1.000 s" in \
        summary["runs"][0]["detail"]


def test_fault_errors_are_one_line(follow_yaml, tmp_path):
    with pytest.raises(ConfigError, match=r"follow.yaml:10: faults\[0\].robot: 'Q' is not a robot"):
        load_experiment(follow_yaml("faults: [{kind: stall, at_s: 1.0, robot: Q}]\n"))
    with pytest.raises(ConfigError, match=r"faults\[0\].kind: 'flood' is not one of"):
        load_experiment(follow_yaml("faults: [{kind: flood, at_s: 1.0, robot: F}]\n"))
    with pytest.raises(ConfigError, match=r"faults\[0\].robot: a stall fault names the robot"):
        load_experiment(follow_yaml("faults: [{kind: stall, at_s: 1.0}]\n"))
    runner = Runner(load_experiment(follow_yaml(f"faults: [{_fault('emcy', 1.0)}]\n")),
                    RunOptions(out=tmp_path / "o", progress=False))
    with pytest.raises(HilError, match="robot F: its device 'diffdrive' cannot take an injected "
                                       "emcy"):
        runner.run()


@pytest.mark.parametrize(("fault", "reason"), [("emcy", "EMCY"), ("heartbeat_loss", "heartbeat"),
                                               ("emcy_warning", None)])
def test_drive_faults_in_the_cia402_fake(tmp_path, fault, reason):
    root = Path(__file__).resolve().parent.parent / "experiments"
    exp = tmp_path / "p3_fault.yaml"
    exp.write_text(f"extends: {root / 'p3_scara.yaml'}\nexperiment: p3_fault\nduration_s: 1.0\n"
                   f"feedforward: {{path: {root / 'p3_ff.npz'}}}\n"
                   "controllers: {FLC: {enabled: false}, ANFC: {enabled: false}}\n"
                   # the fake's consumer time made short enough to lapse within the run
                   "sim: {device: 'scara+fake://?nodes=1,2&heartbeat_timeout_s=0.2'}\n"
                   f"faults: [{{kind: {fault}, at_s: 0.5, robot: arm}}]\n")
    # a lost heartbeat is timed by the drives' wall clock: pace the run by it too, so the
    # consumer time (0.2 s) surely runs out within the 0.5 s left however fast lockstep goes
    summary = Runner(load_experiment(exp), RunOptions(out=tmp_path / "o", progress=False,
                                                      realtime=fault == "heartbeat_loss")).run()
    run = summary["runs"][0]
    folder = tmp_path / "o" / run["folder"]
    if reason is None:  # a warning is an event; the arm keeps running
        assert run["status"] == "completed"
        assert _events(folder, "drive_warning")
        return
    assert run["status"] == "failed" and "safety stop" in run["detail"]
    assert reason.lower() in run["detail"].lower()
    stops = _events(folder, "safety_stop")
    assert stops and all(float(e["t"]) >= 0.5 for e in stops)


def test_a_duplicate_marker_is_resolved_by_the_tracker_and_recorded(tmp_path):
    """A second copy of F1's marker on the table: the tracker keeps the copy nearest F1's
    predicted pose (F1 stays measured, nothing is stopped) and every frame with the duplicate
    is an event."""
    root = Path(__file__).resolve().parent.parent / "experiments"
    exp = tmp_path / "p1_dup.yaml"
    exp.write_text(f"extends: {root / 'p1_formation_camera.yaml'}\nexperiment: p1_dup\n"
                   "duration_s: 1.5\n"
                   f"pose_source: {{arena: {root / 'arena.example.yaml'}, "
                   f"camera: {root / 'camera.example.yaml'}}}\n"
                   "safety: {stale_pose_s: 0.12}\n"
                   "faults: [{kind: duplicate_marker, at_s: 0.5, robot: F1, duration_s: 0.5}]\n")
    loaded = load_experiment(exp)
    first = loaded.study.runs()[:1]
    loaded.study.runs = lambda: first  # type: ignore[method-assign]  # one run is enough
    summary = Runner(loaded, RunOptions(out=tmp_path / "o", progress=False)).run()
    folder = tmp_path / "o" / summary["runs"][0]["folder"]
    seen = [float(e["t"]) for e in _events(folder, "tracker_duplicate_id")]
    assert seen and 0.5 <= min(seen) and max(seen) < 1.0 + 1e-9
    assert not _events(folder, "safety_stale_pose")
    measured = [float(r["measured"]) for r in _rows(folder, "states")
                if r["robot"] == "F1" and 0.5 <= float(r["t"]) < 1.0]
    assert measured and all(measured)
