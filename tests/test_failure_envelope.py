"""Whatever goes wrong inside a run, the folder ends with a valid summary.json (``failed`` with a
one-line reason, the traceback in error.log beside it) or the input is refused with one line
and exit 2; NaN metrics are written as null. Each case below once ended in a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.config_variants import line_of, variant

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "experiments"


def _hil_run(path: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path), "--no-plots",
                           "--out", str(out)], capture_output=True, text=True, timeout=600,
                          cwd=ROOT)


def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _summary(out: Path) -> dict:
    text = (out / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    return json.loads(text)


def _child(base: Path, tmp_path: Path, extra: str) -> Path:
    """An experiment that extends ``base`` for one second with ``extra`` merged over it."""
    path = tmp_path / f"{base.stem}_child.yaml"
    path.write_text(f"extends: {base}\nduration_s: 1.0\n{extra}")
    return path


@pytest.mark.parametrize("base", ["p3_scara.yaml", "p5_containment.yaml"])
def test_odometry_for_robots_without_wheel_counters_is_refused(tmp_path, base):
    path = _child(EXP / base, tmp_path, "pose_source: {kind: odometry}\n")
    proc = _hil_run(path, tmp_path / "out")
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "pose_source.kind: odometry" in line, line


def test_device_pose_for_epucks_is_refused_with_the_reason(tmp_path):
    path = _child(EXP / "p1_formation.yaml", tmp_path, "pose_source: {kind: device}\n")
    proc = _hil_run(path, tmp_path / "out")
    assert proc.returncode == 2
    assert "measures wheel angles, not a pose: use kind: odometry" in _one_line(proc)
    assert _summary(tmp_path / "out")["status"] == "failed"


def test_an_absurd_duration_is_refused_with_the_tick_count(tmp_path):
    path, text = variant(EXP / "p1_formation.yaml", tmp_path, "duration_s: 10",
                         "duration_s: 1.0e+308")
    proc = _hil_run(path, tmp_path / "out")
    assert proc.returncode == 2
    line = _one_line(proc)
    at = line_of(text, "duration_s: 1.0e+308")
    assert (f"{path}:{at}: duration_s: 1e+308 s at period_s 0.1 s would give 1.00e+309 ticks "
            "(at most 10,000,000)") in line


def test_a_robot_far_away_gives_null_metrics_not_a_lost_summary(tmp_path):
    path = _child(EXP / "p1_formation.yaml", tmp_path,
                  "robots: {F1: {initial: {x_m: 1.0e+308}}}\n")
    proc = _hil_run(path, tmp_path / "out")
    assert proc.returncode == 1
    summary = _summary(tmp_path / "out")
    assert summary["status"] in ("completed", "failed")
    values = [v for r in summary["runs"] for v in r["metrics"].values()]
    assert None in values


def test_a_crash_inside_a_run_is_failed_with_the_traceback_beside_it(tmp_path, monkeypatch,
                                                                      follow_yaml):
    from hil.experiment import load_experiment
    from hil.runner import Runner, RunOptions
    from tests import study_fixture

    def broken(self, data):
        raise ZeroDivisionError("a bug in the metrics")

    monkeypatch.setattr(study_fixture.FollowStudy, "metrics", broken)
    out = tmp_path / "o"
    summary = Runner(load_experiment(follow_yaml()), RunOptions(out=out, progress=False)).run()
    assert summary["status"] == "failed"
    assert summary["runs"][0]["status"] == "failed"
    detail = summary["runs"][0]["detail"]
    assert detail == "ZeroDivisionError: a bug in the metrics (traceback in error.log)"
    assert "Traceback" in (out / "error.log").read_text()
    assert _summary(out)["status"] == "failed"
    # the recorded tables are kept: hil report can score them once the bug is fixed
    assert (out / "C1-P" / "states.csv").stat().st_size > 0


def test_a_link_that_drops_everything_fails_the_run_not_the_process(tmp_path):
    path = _child(EXP / "p4_leader_selection.yaml", tmp_path,
                  "bus: {links: {default: {drop: 1.0}}}\n")
    proc = _hil_run(path, tmp_path / "out")
    assert proc.returncode in (1, 2)
    assert "Traceback" not in proc.stderr + proc.stdout
    summary = _summary(tmp_path / "out")
    assert summary["status"] in ("completed", "failed")
    assert not all(c["passed"] for c in summary["checks"])
