"""Bad input from issue 9's list, through the real CLI: one line, exit 2, no traceback, and
nothing already recorded is lost."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_cli_run import LAUNCH

ROOT = Path(__file__).resolve().parents[1]


def _hil(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the fixture study, from any folder
    return subprocess.run([sys.executable, "-c", LAUNCH, *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, env=env)


def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["a*b", "a#b", "a$b", "a?b", "/abs", "../up", "a/../../b"])
def test_unsafe_experiment_names(follow_yaml, tmp_path, name):
    path = follow_yaml(text=follow_yaml().read_text().replace("experiment: follow",
                                                              f"experiment: '{name}'"))
    line = _one_line(_hil("run", str(path), "--no-plots", cwd=tmp_path))
    assert f"{path}:1: experiment: '{name}' is not a safe name" in line
    assert not (tmp_path / "results").exists()


def test_out_is_a_file_or_cannot_be_written(follow_yaml, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    line = _one_line(_hil("run", str(follow_yaml()), "--out", str(afile), cwd=tmp_path))
    assert line == f"hil: error: --out {afile}: is a file, not a folder"
    assert afile.read_text() == "keep me"
    line = _one_line(_hil("run", str(follow_yaml()), "--out", "/proc/hil-test", cwd=tmp_path))
    assert line.startswith("hil: error: --out /proc/hil-test: cannot write there")


def test_an_earlier_result_is_kept_without_overwrite(follow_yaml, tmp_path):
    out = tmp_path / "o"
    first = _hil("run", str(follow_yaml()), "--no-plots", "--out", str(out), cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    before = (out / "summary.json").read_text()
    line = _one_line(_hil("run", str(follow_yaml()), "--no-plots", "--out", str(out),
                          cwd=tmp_path))
    assert "holds an earlier result; pass --overwrite" in line
    assert (out / "summary.json").read_text() == before
    again = _hil("run", str(follow_yaml()), "--no-plots", "--out", str(out), "--overwrite",
                 cwd=tmp_path)
    assert again.returncode == 0, again.stderr


def test_the_same_experiment_twice_is_refused(follow_yaml, tmp_path):
    path = follow_yaml()
    line = _one_line(_hil("run", str(path), str(path), "--out", str(tmp_path / "o"),
                          cwd=tmp_path))
    assert "experiment 'follow' is also" in line


@pytest.mark.parametrize(("args", "expected"), [
    (("--seed", "-1"), "argument --seed: -1 is not in 0"),
    (("--seed", "x"), "argument --seed: 'x' is not an integer"),
])
def test_cli_values_are_range_checked(follow_yaml, tmp_path, args, expected):
    proc = _hil("run", str(follow_yaml()), *args, cwd=tmp_path)
    assert proc.returncode == 2 and expected in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_absurd_period_is_refused_with_the_tick_count(follow_yaml, tmp_path):
    path = follow_yaml(text=follow_yaml().read_text().replace("period_s: 0.1",
                                                              "period_s: 1.0e-300"))
    line = _one_line(_hil("run", str(path), cwd=tmp_path))
    assert ":4: duration_s: 2 s at period_s 1e-300 s would give 2.00e+300 ticks" in line
