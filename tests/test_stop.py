"""``hil stop`` from a second process stops a running wall-clock run over its bus: every robot's
last command is a stop, the run ends 'interrupted', within two periods of the stop being sent."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

from tests.test_cli_run import start_long_run


def test_hil_stop_stops_a_running_run_within_two_periods(follow_yaml, tmp_path):
    run, out = start_long_run(follow_yaml, tmp_path)
    stop = subprocess.run([sys.executable, "-m", "hil.cli", "stop", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert stop.returncode == 0, stop.stderr
    assert "stop sent to follow-" in stop.stdout
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 130, stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    with (out / "C1-P" / "events.csv").open() as fh:
        events = list(csv.DictReader(fh))
    stopped = [e for e in events if e["kind"] == "interrupted"]
    assert len(stopped) == 1 and stopped[0]["detail"].startswith("stopped by hil stop (pid")
    assert float(stopped[0]["latency_s"]) < 2 * 0.1  # two periods
    with (out / "C1-P" / "commands.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for robot in ("L", "F"):
        last = [r for r in rows if r["robot"] == robot][-1]
        assert last["stop"] == "1.0" and float(last["wheel_left_rad_s"]) == 0.0
    assert not (out / ".hil-control.json").exists()  # the run's login is not left behind


def test_hil_stop_with_nothing_running_says_so(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "stop", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"hil: error: no running hil run found for '{tmp_path}'"
