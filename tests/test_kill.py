"""A result folder never lies, whatever kills the process. SIGKILL at 20 random ticks of a
wall-clock run: every folder's summary.json is valid and says 'interrupted', every recording
opens in the standard MCAP reader and holds the periods the tables hold (at most one period
lost). SIGINT and SIGTERM: the last recorded command of every robot is a stop."""

from __future__ import annotations

import csv
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.test_cli_run import LAUNCH


def _start(follow_yaml, tmp_path: Path, out: Path) -> subprocess.Popen[str]:
    text = follow_yaml().read_text().replace("duration_s: 2.0", "duration_s: 60") \
        .replace("period_s: 0.1", "period_s: 0.05")
    exp = tmp_path / "long.yaml"
    exp.write_text(text)
    return subprocess.Popen([sys.executable, "-c", LAUNCH, "run", str(exp), "--realtime",
                             "--out", str(out), "--no-plots"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _wait_rows(states: Path, rows: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if states.exists() and states.read_text().count("\n") > rows:
            return
        time.sleep(0.01)
    raise AssertionError(f"{states}: fewer than {rows} rows in {timeout_s} s")


def _last_tick_in_mcap(path: Path) -> int:
    with path.open("rb") as fh:
        ticks = [json.loads(m.data)["tick"] for _, ch, m in make_reader(fh).iter_messages()
                 if ch.topic.startswith("/state/")]
    return max(ticks, default=-1)


def test_sigkill_at_random_ticks_leaves_honest_folders(follow_yaml, tmp_path):
    rng = random.Random(2026)
    for i in range(20):
        out = tmp_path / f"k{i}"
        proc = _start(follow_yaml, tmp_path, out)
        _wait_rows(out / "C1-P" / "states.csv", 2 * rng.randint(1, 12))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10  # the guardian notices the pipe end at once
        summary: dict = {}
        while time.monotonic() < deadline:
            summary = json.loads((out / "summary.json").read_text())
            if summary["status"] != "running":
                break
            time.sleep(0.02)
        assert summary["status"] == "interrupted", (i, summary)
        assert "killed" in summary["detail"]
        with (out / "C1-P" / "states.csv").open() as fh:
            last_csv = max(int(r["tick"]) for r in csv.DictReader(fh))
        last_mcap = _last_tick_in_mcap(out / "C1-P" / "recording.mcap")
        assert last_csv - 1 <= last_mcap <= last_csv, (i, last_csv, last_mcap)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_the_last_command_of_every_robot_is_the_stop(follow_yaml, tmp_path, sig):
    out = tmp_path / "o"
    proc = _start(follow_yaml, tmp_path, out)
    _wait_rows(out / "C1-P" / "states.csv", 10)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    with (out / "C1-P" / "commands.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for robot in ("L", "F"):
        last = [r for r in rows if r["robot"] == robot][-1]
        assert last["stop"] == "1.0" and float(last["wheel_left_rad_s"]) == 0.0
    events = (out / "C1-P" / "events.csv").read_text()
    assert f"stopped by {signal.Signals(sig).name}" in events
    with (out / "C1-P" / "recording.mcap").open("rb") as fh:
        stops = [json.loads(m.data) for _, ch, m in make_reader(fh).iter_messages()
                 if ch.topic.startswith("/cmd/")]
    assert all(s.get("stop") == 1.0 for s in stops[-2:])
