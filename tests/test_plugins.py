"""A lab's own package adds a device, a study and a pose source through entry points, and
``hil run`` uses all three without any edit to hil (tests/plugin_site holds that package with
its dist-info, found on PYTHONPATH as an installed distribution would be)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hil.plugins import PluginError, Registry

SITE = Path(__file__).resolve().parent / "plugin_site"

EXPERIMENT = """\
experiment: race
study: crawl_race
period_s: 0.1
duration_s: 4.0
robots:
  A: {role: racer, model: crawler, initial: {x_m: 0.0}}
  B: {role: racer, model: crawler, initial: {x_m: 0.5}}
sim: {device: 'crawler+sim://'}
pose_source: {kind: beacon, offset_m: 0.0}
race: {finish_m: 1.0, gain_per_s: 2.0}
"""


def _run(tmp_path: Path, text: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "race.yaml"
    path.write_text(text)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SITE), os.environ.get(
        "PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path), "--no-plots",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True,
                          timeout=300, env=env, cwd=tmp_path)


def test_hil_run_uses_a_plugin_device_study_and_pose_source(tmp_path):
    proc = _run(tmp_path, EXPERIMENT)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert [c["passed"] for c in summary["checks"]] == [True, True]
    states = (tmp_path / "out" / "race-proportional" / "states.csv").read_text()
    assert "beacon" in states.splitlines()[0]  # the plug-in pose source made the readings


def test_the_plugin_pose_source_makes_the_readings(tmp_path):
    # a biased beacon: the recorded states are the beacon's, not the plants' truth
    proc = _run(tmp_path, EXPERIMENT.replace("offset_m: 0.0", "offset_m: 0.2"))
    assert proc.returncode == 0, proc.stderr
    import csv

    with (tmp_path / "out" / "race-proportional" / "states.csv").open() as fh:
        first = {r["robot"]: float(r["x_m"]) for r in csv.DictReader(fh) if r["tick"] == "0"}
    assert first == pytest.approx({"A": 0.2, "B": 0.7})


def test_plugin_sections_are_typed_like_builtin_ones(tmp_path):
    proc = _run(tmp_path, EXPERIMENT.replace("gain_per_s: 2.0", "gain_per_s: -2.0"))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"hil: error: {tmp_path / 'race.yaml'}:10: race.gain_per_s: "
                                   "must be > 0, got -2")
    proc = _run(tmp_path, EXPERIMENT.replace("offset_m: 0.0", "ofset_m: 0.0"))
    assert proc.returncode == 2
    assert "pose_source.ofset_m: unknown key (did you mean 'offset_m'?)" in proc.stderr


def test_registry_errors_name_the_plugin():
    reg = Registry("widget", "hil.no_such_group", {"w": "no_such_module:Widget"})
    with pytest.raises(PluginError, match="unknown widget 'x'; known: w"):
        reg.load("x")
    with pytest.raises(PluginError, match="widget 'w' needs no_such_module:Widget"):
        reg.load("w")
