"""``hil run`` as a user runs it: help, wall-clock pacing, and a real Ctrl-C (SIGINT)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from hil.cli import main
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions

LAUNCH = ("from hil.studies import register_study; "
          "register_study('follow_fixture', 'tests.study_fixture:FollowStudy'); "
          "from hil.cli import main; import sys; sys.exit(main(sys.argv[1:]))")


def test_help_lists_the_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "run" in out and "report" in out


def test_realtime_paces_by_the_wall_clock(follow_yaml, tmp_path):
    path = follow_yaml().read_text().replace("duration_s: 2.0", "duration_s: 0.5")
    (tmp_path / "rt.yaml").write_text(path)
    runner = Runner(load_experiment(tmp_path / "rt.yaml"),
                    RunOptions(out=tmp_path / "o", realtime=True, progress=False))
    t0 = time.monotonic()
    summary = runner.run()
    assert summary["status"] == "completed"
    assert time.monotonic() - t0 >= 0.5  # five 100 ms periods really elapsed
    assert summary["runs"][0]["metrics"]["ticks"] == 6.0


def start_long_run(follow_yaml, tmp_path) -> tuple[subprocess.Popen[str], Path]:
    """The fixture study for 60 s on the wall clock in a child ``hil run``, once its first
    ticks are recorded; returns the process and its result folder."""
    path = follow_yaml().read_text().replace("duration_s: 2.0", "duration_s: 60")
    (tmp_path / "long.yaml").write_text(path)
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, "run", str(tmp_path / "long.yaml"),
                             "--realtime", "--out", str(out), "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    states = out / "C1-P" / "states.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not states.exists() or
                                           states.read_text().count("\n") < 6):
        time.sleep(0.05)
    return proc, out


def test_sigint_stops_cleanly(follow_yaml, tmp_path):
    proc, out = start_long_run(follow_yaml, tmp_path)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    events = (out / "C1-P" / "events.csv").read_text()
    assert "interrupted" in events
    # the last command each robot got on the bus came before the stop; the device got zero
    assert "interrupted" in stdout
