"""Agents as processes (``--agents process``): the same run as inline, a process killed
mid-run, an agent that misses its tick, and what an agent process's login may do."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from hil.bus import BusEndpoints, RunBus, decode, encode, free_port, zenoh_config
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions, prepare_folder

ROOT = Path(__file__).resolve().parents[1]


def _rows(folder: Path, table: str) -> list[dict[str, str]]:
    with (folder / f"{table}.csv").open() as fh:
        return list(csv.DictReader(fh))


def _one_run(path: Path, out: Path, label: str, **options) -> tuple[Runner, object]:
    exp = load_experiment(path)
    runner = Runner(exp, RunOptions(out=out, progress=False, **options))
    prepare_folder(out, overwrite=False)
    spec = next(s for s in exp.study.runs() if s.label == label)
    return runner, runner.run_one(spec)


def test_p1_with_four_agent_processes_gives_the_inline_metrics(tmp_path):
    """Lockstep across processes: the tick barrier over the bus gives the same commands,
    states and metrics as the agents stepped inline, for the same seed."""
    path = ROOT / "experiments" / "p1_formation.yaml"
    _, inline = _one_run(path, tmp_path / "inline", "C1-ANFFC")
    runner, proc = _one_run(path, tmp_path / "proc", "C1-ANFFC", agents="process")
    assert inline.status == proc.status == "completed"
    logs = sorted(p.name for p in (tmp_path / "proc" / "C1-ANFFC").glob("agent_*.log"))
    assert logs == ["agent_F1.log", "agent_F2.log", "agent_F3.log", "agent_L.log"]
    assert proc.metrics == inline.metrics and proc.metrics["ITSE"] > 0
    for table in ("commands", "states"):
        assert _rows(tmp_path / "proc" / "C1-ANFFC", table) == \
            _rows(tmp_path / "inline" / "C1-ANFFC", table)
    assert not (tmp_path / "inline" / "C1-ANFFC" / "agent_L.log").exists()


def test_a_killed_agent_process_is_detected_through_liveliness(follow_yaml, tmp_path):
    """SIGKILL the follower's process at tick 5: the runner sees its token go, records
    ``agent_lost`` (with when it saw it) and stops the robot for the rest of the run."""
    exp = load_experiment(follow_yaml())
    runner = Runner(exp, RunOptions(out=tmp_path / "o", progress=False, agents="process"))
    killed: dict[str, float] = {}

    def kill_at_5(spec, k: int) -> None:
        if k == 5:
            assert runner._procs is not None
            pid = runner._procs._procs["F"].pid
            killed["unix_s"] = time.time()
            os.kill(pid, signal.SIGKILL)

    runner.on_tick = kill_at_5
    summary = runner.run()
    assert summary["runs"][0]["status"] == "completed"
    folder = tmp_path / "o" / "C1-P"
    lost = [e for e in _rows(folder, "events") if e["kind"] == "agent_lost"]
    assert len(lost) == 1 and lost[0]["robot"] == "F"
    assert int(lost[0]["tick"]) in (5, 6)
    latency_s = float(lost[0]["detected_unix_s"]) - killed["unix_s"]
    print(f"killed agent detected after {latency_s * 1e3:.1f} ms")
    assert 0 < latency_s < 5.0  # seen through the router, not by a timeout (lockstep's 10 s)
    rows = [r for r in _rows(folder, "commands") if r["robot"] == "F" and r.get("stop") != "1.0"]
    assert all(r["agent_dead"] == "" for r in rows if int(r["tick"]) < 5)
    after = [r for r in rows if int(r["tick"]) > 6]
    assert after and all(r["agent_dead"] == "1.0" and
                         float(r["applied_wheel_left_rad_s"]) == 0.0 for r in after)
    assert summary["runs"][0]["verifier"]["agents_lost"] == 1
    # every answer carried its Zenoh timestamp: the offsets observed are in the summary
    clocks = summary["runs"][0]["agents"]
    assert clocks["L"]["answers"] == 20 and clocks["F"]["answers"] == 6  # ticks 0-5
    assert clocks["L"]["min_s"] <= clocks["L"]["median_s"] <= clocks["L"]["max_s"]
    # the leader's process went on to the end
    assert max(int(r["tick"]) for r in _rows(folder, "commands")
               if r["robot"] == "L" and r.get("stop") != "1.0") == 19


@pytest.mark.parametrize("agents", ["inline", "process"])
def test_an_agent_that_misses_its_tick_has_its_robot_stopped(follow_yaml, tmp_path, agents):
    """Wall clock: the follower's controller takes 0.3 s once (period 0.1 s, deadline 0.08 s):
    that tick's command is a stop and an ``agent_missed_tick`` event; the run goes on. (A
    loaded machine may make other ticks miss too: only the slow one is asserted.)"""
    path = follow_yaml("safety: {agent_deadline_s: 0.08}\n")
    text = path.read_text().replace("follow: {gain: 20}",
                                    "follow: {gain: 20, slow_from_s: 1.0, slow_s: 0.3}")
    path.write_text(text)
    runner = Runner(load_experiment(path), RunOptions(out=tmp_path / "o", progress=False,
                                                      realtime=True, agents=agents))
    summary = runner.run()
    assert summary["runs"][0]["status"] == "completed"
    folder = tmp_path / "o" / "C1-P"
    missed = [e for e in _rows(folder, "events") if e["kind"] == "agent_missed_tick"
              and e["robot"] == "F"]
    slow = [e for e in missed if abs(float(e["t"]) - 1.0) < 0.15]
    assert slow, missed
    cmd = {int(r["tick"]): r for r in _rows(folder, "commands")
           if r["robot"] == "F" and r.get("stop") != "1.0"}
    tick = int(slow[0]["tick"])
    assert cmd[tick]["agent_missed"] == "1.0"
    assert float(cmd[tick]["applied_wheel_left_rad_s"]) == 0.0
    # the other ticks drove the robot (a late first sample may give a no_state stop too)
    assert sum(r["agent_missed"] == "" and float(r["applied_wheel_left_rad_s"]) != 0.0
               for r in cmd.values()) >= 10


def test_an_agent_that_misses_its_tick_can_end_the_run(follow_yaml, tmp_path):
    path = follow_yaml("safety: {on_agent_late: abort}\n")
    path.write_text(path.read_text().replace(
        "follow: {gain: 20}", "follow: {gain: 20, slow_from_s: 0.5, slow_s: 0.2}"))
    summary = Runner(load_experiment(path), RunOptions(out=tmp_path / "o", progress=False,
                                                       realtime=True)).run()
    assert summary["runs"][0]["status"] == "failed"
    assert "agent F missed tick" in summary["runs"][0]["detail"]


def test_an_agent_process_login_puts_only_its_own_robots_keys(tmp_path):
    """Process F's login may put ``want/F``; ``want/L`` and ``state/L`` are refused by the
    router, and F's keys cannot sign as L."""
    with RunBus("hil/ap", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"]),
                agent_groups=[("F",), ("L",)]) as bus:
        got: list[tuple[str, str | None]] = []
        sub = bus.session.declare_subscriber("hil/ap/**",
                                             lambda s: got.append((str(s.key_expr),
                                                                   bus.check(s))))
        auth = bus.auth
        assert auth is not None
        user, password = auth.logins[auth.group_of("F") or ""]
        ep = BusEndpoints(connect=bus.peer_endpoints().connect, mode="client", user=user,
                          password=password, identity="agent_F",
                          own_keys={"agent_F": auth.signing_key("agent_F")})
        with zenoh.open(zenoh_config(ep)) as session:
            for key in ("hil/ap/want/F", "hil/ap/want/L", "hil/ap/state/L", "hil/ap/aux/L"):
                payload = encode({"robot": key[-1], "tick": 0, "t_s": 0.0})
                session.put(key, payload, attachment=ep.sign(key, payload))
            deadline = time.monotonic() + 2.0
            while not got and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
        sub.undeclare()
        assert got == [("hil/ap/want/F", None)]
        # signed with F's key for L's key: a receiver holding the run's secret refuses it
        payload = encode({"robot": "L", "tick": 0, "t_s": 0.0})
        assert not auth.valid("agent_L", "hil/ap/aux/L", payload,
                              ep.sign("hil/ap/aux/L", payload))
        assert decode(payload)["robot"] == "L"


def test_agents_started_by_hand_follow_every_run_of_an_external_run(follow_yaml, tmp_path):
    """``--agents external``: the runner waits; ``hil agent --run RUN --robot NAME`` (as a lab
    starts them, here as subprocesses) serves each of the run's runs in turn and exits when
    the run is over; the result is the inline one."""
    path = follow_yaml()
    path.write_text(path.read_text().replace("follow: {gain: 20}",
                                             "follow: {gain: 20, controllers: [P, Q]}"))
    inline = Runner(load_experiment(path), RunOptions(out=tmp_path / "i", progress=False)).run()
    runner = Runner(load_experiment(path), RunOptions(out=tmp_path / "e", progress=False,
                                                      agents="external"))
    done: dict[str, dict] = {}
    worker = threading.Thread(target=lambda: done.setdefault("summary", runner.run()))
    worker.start()
    agents = [subprocess.Popen([sys.executable, "-m", "hil.cli", "agent", "--run",
                                runner.run_id, "--robot", robot], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
              for robot in ("L", "F")]
    worker.join(timeout=120)
    outputs = [p.communicate(timeout=60)[0].decode() for p in agents]
    assert [p.returncode for p in agents] == [0, 0], outputs
    summary = done["summary"]
    assert [r["status"] for r in summary["runs"]] == ["completed", "completed"]
    assert [r["metrics"] for r in summary["runs"]] == [r["metrics"] for r in inline["runs"]]
    for label in ("C1-P", "C1-Q"):
        assert _rows(tmp_path / "e" / label, "commands") == \
            _rows(tmp_path / "i" / label, "commands")


_KILLED_RUNNER = """
import sys, time
from pathlib import Path
sys.path.insert(0, {root!r})
import tests.conftest  # the fixture study
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
runner = Runner(load_experiment({path!r}), RunOptions(out=Path({out!r}), progress=False,
                                                       realtime=True, agents="process"))
def tick(spec, k):
    if k == 3:
        print(" ".join(str(p.pid) for p in set(runner._procs._procs.values())), flush=True)
runner.on_tick = tick
runner.run()
"""


def test_agent_processes_end_when_their_runner_is_killed(follow_yaml, tmp_path):
    """SIGKILL of the runner: its agent processes (in sessions of their own) see its pid go
    and exit within about a second, rather than wait for ticks that never come."""
    path = follow_yaml()
    path.write_text(path.read_text().replace("duration_s: 2.0", "duration_s: 60.0"))
    script = _KILLED_RUNNER.format(root=str(ROOT), path=str(path), out=str(tmp_path / "o"))
    runner = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    assert runner.stdout is not None
    pids = [int(p) for p in runner.stdout.readline().split()]
    assert len(pids) == 2
    runner.kill()
    runner.wait()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    try:  # a zombie is gone (its new parent reaps it)
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def test_hil_run_agents_process_from_the_command_line(tmp_path, capsys):
    """``hil run --agents process --agent-processes 1``: one process runs both robots of the
    template experiment; the report equals the inline one."""
    from hil.cli import main

    path = str(ROOT / "experiments" / "example_follow.yaml")
    assert main(["run", path, "--out", str(tmp_path / "i"), "--no-plots"]) == 0
    inline = capsys.readouterr().out
    assert main(["run", path, "--out", str(tmp_path / "p"), "--no-plots", "--agents",
                 "process", "--agent-processes", "1"]) == 0
    proc = capsys.readouterr().out
    logs = sorted(p.name for p in (tmp_path / "p").glob("*/agent_*.log"))
    assert len(logs) == 2 and all(name.endswith("+2.log") for name in logs)  # 2 robots each
    assert _table_lines(proc) == _table_lines(inline)


def _table_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith(("  ", "|")) and "wall" not in ln
            and "results" not in ln]
