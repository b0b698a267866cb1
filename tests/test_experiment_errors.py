"""Malformed experiment files: each gives one line naming the file, line and field."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil.errors import ConfigError
from hil.experiment import load_experiment
from tests.conftest import FOLLOW_YAML

CASES = [
    # (description, edit of the good file, expected "line: field: message" fragment)
    ("unknown top-level key", lambda s: s + "perod_s: 0.1\n",
     r":10: perod_s: unknown key \(did you mean 'period_s'\?\)"),
    ("wrong type", lambda s: s.replace("period_s: 0.1", "period_s: fast"),
     r":3: period_s: expected a number, got a string \('fast'\)"),
    ("non-positive period", lambda s: s.replace("period_s: 0.1", "period_s: -1"),
     r":3: period_s: must be > 0"),
    ("missing robots", lambda s: s.split("robots:")[0] + "follow: {gain: 20}\n",
     r":1: robots: missing required field"),
    ("unknown study", lambda s: s.replace("study: follow_fixture", "study: p9"),
     r":2: study: unknown study 'p9'"),
    ("robot without initial", lambda s: s.replace(", initial: {x_m: 0.0}", ""),
     r":8: robots.F.initial: missing required field"),
    ("bad link name", lambda s: s + "bus: {links: {'L->X': {delay_s: 1}}}\n",
     r":10: bus.links.L->X: a link is named 'SRC->DST'"),
    ("drop probability above 1", lambda s: s + "bus: {links: {default: {drop: 2}}}\n",
     r":10: bus.links.default.drop: must be <= 1"),
    ("duration shorter than a period", lambda s: s.replace("duration_s: 2.0", "duration_s: 0.01"),
     r":4: duration_s: shorter than one period"),
    ("unknown pose source", lambda s: s + "pose_source: {kind: sonar}\n",
     r":10: pose_source.kind: 'sonar' is not one of camera, device, odometry, truth"),
    ("study field of the wrong type", lambda s: s.replace("gain: 20", "gain: [1]"),
     r":9: follow.gain: expected a number, got a list"),
    ("negative seed", lambda s: s.replace("seed: 3", "seed: -3"), r":5: seed: must be >= 0"),
    ("YAML syntax", lambda s: s.replace("follow: {gain: 20}", "follow: {gain: 20"),
     r":10: YAML syntax"),
    ("missing base file", lambda s: "extends: nowhere.yaml\n" + s,
     r":1: extends: base experiment 'nowhere.yaml' not found"),
]


@pytest.mark.parametrize("desc, edit, expected", CASES, ids=[c[0] for c in CASES])
def test_malformed_file_gives_one_line(desc, edit, expected, follow_yaml):
    path = follow_yaml(text=edit(FOLLOW_YAML))
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert __import__("re").search(expected, message), message


def test_cli_prints_one_line_and_no_traceback(follow_yaml, tmp_path):
    # the subprocess does not know the fixture study: the first error is the study's name
    path = follow_yaml(text=FOLLOW_YAML.replace("study: follow_fixture", "study: p9"))
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path), "--out",
                           str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert proc.stderr.startswith(f"hil: error: {path}:2: study: unknown study 'p9'")
    assert "Traceback" not in proc.stderr + proc.stdout


def test_extends_merges_and_keeps_lines(follow_yaml, tmp_path):
    base = follow_yaml()
    child = tmp_path / "child.yaml"
    child.write_text("extends: follow.yaml\nexperiment: child\nfollow: {gain: x}\n")
    with pytest.raises(ConfigError, match=r"child.yaml:3: follow.gain: expected a number"):
        load_experiment(child)
    child.write_text("extends: follow.yaml\nexperiment: child\nduration_s: 1.0\n")
    exp = load_experiment(child)
    assert exp.name == "child" and exp.duration_s == 1.0 and exp.study.gain == 20
    assert base.exists()


def test_a_base_files_relative_paths_start_at_the_base(tmp_path):
    """P3's `feedforward.path: p3_ff.npz` is written in experiments/: a file extending it from
    another folder still finds the network there (and a path the child writes starts at the
    child)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "experiments"
    child = tmp_path / "p3_child.yaml"
    child.write_text(f"extends: {root / 'p3_scara.yaml'}\nexperiment: p3_child\n")
    exp = load_experiment(child)
    assert Path(exp.study.config.feedforward.path) == (root / "p3_ff.npz").resolve()
    child.write_text(f"extends: {root / 'p3_scara.yaml'}\nexperiment: p3_child\n"
                     "feedforward: {path: nowhere.npz}\n")
    with pytest.raises(ConfigError, match=r"p3_child.yaml:3: feedforward.path: no feed-forward"):
        load_experiment(child)
