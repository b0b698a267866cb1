"""The lab workflow, with fakes standing in for the robots: ``hil fake epuck`` serves e-pucks on
ptys (wall-clock time), a lab file names them, and ``hil run --backend hardware`` drives them
through the same driver, with poses from odometry."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def served_fakes():
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "fake", "epuck", "--count", "4",
                             "--pty"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    urls = [proc.stdout.readline().split()[-1] for _ in range(4)]
    yield urls
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)


def _ask(url: str, request: bytes) -> bytes:
    import termios
    import tty

    fd = os.open(url.removeprefix("epuck://"), os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        termios.tcflush(fd, termios.TCIOFLUSH)
        os.write(fd, request)
        deadline, out = time.monotonic() + 2, b""
        while not out.endswith(b"\r\n") and time.monotonic() < deadline:
            time.sleep(0.01)
            try:
                out += os.read(fd, 256)
            except BlockingIOError:
                pass
        return out
    finally:
        os.close(fd)


def _lab_files(tmp_path: Path, urls: list[str], duration_s: float) -> tuple[Path, Path]:
    """A lab file naming the served fakes, and P1 shortened to ``duration_s`` on odometry."""
    lab = tmp_path / "lab.yaml"
    lab.write_text("robots:\n" + "".join(
        f"  {name}: {{device: '{url}'}}\n"
        for name, url in zip(("F1", "F2", "F3", "L"), urls, strict=True)))
    exp = tmp_path / "p1_lab.yaml"
    exp.write_text(f"extends: {ROOT / 'experiments' / 'p1_formation.yaml'}\n"
                   f"experiment: p1_lab\nduration_s: {duration_s}\n"
                   "pose_source: {kind: odometry}\n")
    return lab, exp


def test_p1_on_served_fakes_through_a_lab_file(served_fakes, tmp_path):
    assert all(u.startswith("epuck:///dev/") for u in served_fakes)
    lab, exp = _lab_files(tmp_path, served_fakes, 1.0)
    out = tmp_path / "out"
    code = main(["run", str(exp), "--backend", "hardware", "--lab", str(lab), "--out", str(out),
                 "--no-plots", "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["backend"] == "hardware"
    assert code in (0, 1)  # 1 s is too short for the paper's ordering to be asked of it
    from hil.experiment import load_experiment

    assert len(summary["runs"]) == len(load_experiment(exp).study.runs())
    for run in summary["runs"]:
        stats = json.loads((out / run["folder"] / "link_stats.json").read_text())
        assert set(stats) == {"F1", "F2", "F3", "L"}
        assert all(s["exchanges"] >= 20 for s in stats.values())
        commands = (out / run["folder"] / "commands.csv").read_text().splitlines()
        assert len(commands) == 1 + 4 * 10 + 4  # ten ticks, then the stop sent to each
    # after the run every robot was left stopped: ask each fake its speeds as any client would
    for url in served_fakes:
        assert _ask(url, b"E\r") == b"e,0,0\r\n"


def test_interrupting_a_lab_run_leaves_every_robot_stopped(served_fakes, tmp_path):
    lab, exp = _lab_files(tmp_path, served_fakes, 60)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(exp), "--backend",
                             "hardware", "--lab", str(lab), "--out", str(out), "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    commands = out / "C1-CA" / "commands.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not commands.exists() or
                                           commands.read_text().count("\n") < 20):
        time.sleep(0.05)
    # the robots are moving now: the leader drives at 0.1 m/s
    assert _ask(served_fakes[3], b"E\r") != b"e,0,0\r\n"
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    for url in served_fakes:
        assert _ask(url, b"E\r") == b"e,0,0\r\n"
