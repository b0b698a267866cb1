"""The lab walkthrough, with fakes standing in for the robots and a video file for the webcam:
``hil fake epuck --robots … --lab-out`` writes the lab, ``hil lab check`` says what is ready,
and the README's hardware command runs P1 on the fakes to the end."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"


def _serve(names: str, lab: Path) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "fake", "epuck", "--pty",
                             "--robots", names, "--lab-out", str(lab)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not lab.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert lab.exists(), "hil fake epuck wrote no lab file"
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)


def _video(tmp_path: Path) -> Path:
    """Three frames of the arena with the four robots, as a webcam would give them."""
    import cv2

    from sim_backends.base import World
    from sim_backends.diffdrive import P1_GEOMETRY, DiffDrive
    from vision.arena import load_arena
    from vision.camera_model import load_camera
    from vision.synthetic import SyntheticCamera

    arena = load_arena(EXPERIMENTS / "arena.example.yaml")
    model = load_camera(EXPERIMENTS / "camera.example.yaml")
    cam = SyntheticCamera.looking_at(model, [0.33, 0.35, 1.75], [0.33, 0.75, 0.0])
    world = World()
    for name, (x, y) in {"F1": (0.0, 1.1), "F2": (0.0, 0.8), "F3": (0.0, 0.3),
                         "L": (0.0, 0.6)}.items():
        world.add(name, DiffDrive(P1_GEOMETRY, x, y, 0.0))
    video = tmp_path / "webcam.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, model.size)
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for _ in range(3):
        writer.write(cv2.cvtColor(cam.render_world(arena, world), cv2.COLOR_GRAY2BGR))
    writer.release()
    return video


def _with_camera(lab: Path, video: Path) -> None:
    lab.write_text(lab.read_text() +
                   f"camera: {{file: {EXPERIMENTS / 'camera.example.yaml'}, device: {video}}}\n"
                   f"arena: {EXPERIMENTS / 'arena.example.yaml'}\n")


def _check(lab: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", "lab", "check", str(lab)],
                          capture_output=True, text=True, timeout=120)


def test_lab_check_on_fakes_and_a_video_says_ready(tmp_path):
    lab = tmp_path / "lab.yaml"
    proc = _serve("F1,F2,F3,L", lab)
    try:
        _with_camera(lab, _video(tmp_path))
        out = _check(lab)
    finally:
        _stop(proc)
    assert out.returncode == 0, out.stdout + out.stderr
    for what in ("F1", "F2", "F3", "L", "camera", "corner markers", "marker of F1",
                 "marker of L"):
        assert re.search(rf"^{what}\s.*\sready", out.stdout, re.M), out.stdout
    assert out.stdout.rstrip().endswith("the lab is ready")


def test_lab_check_names_a_robot_that_does_not_answer(tmp_path):
    three, one = tmp_path / "three.yaml", tmp_path / "one.yaml"
    proc3 = _serve("F1,F2,F3", three)
    proc1 = _serve("L", one)
    _stop(proc1)  # L's fake is gone: its pty no longer exists
    lab = tmp_path / "lab.yaml"
    lab.write_text(three.read_text() + one.read_text().split("robots:\n", 1)[1])
    try:
        out = _check(lab)
    finally:
        _stop(proc3)
    assert out.returncode == 1
    assert re.search(r"^L\s.*NOT READY", out.stdout, re.M), out.stdout
    assert out.stdout.rstrip().endswith("not ready: L")


def test_the_readme_hardware_command_runs_on_fakes(tmp_path):
    """The README's 'Running in the lab' commands, as written, on fakes (wall clock, 60 s)."""
    readme = (ROOT / "README.md").read_text()
    serve = re.search(r"^hil fake epuck .*--lab-out (\S+) &$", readme, re.M)
    run = re.search(r"^hil run experiments/p1_formation\.yaml --backend hardware --lab (\S+)"
                    r"(.*)$", readme, re.M)
    assert serve and run and serve.group(1) == run.group(1)
    lab = tmp_path / "fakes.lab.yaml"
    proc = _serve("F1,F2,F3,L", lab)
    try:
        done = subprocess.run([sys.executable, "-m", "hil.cli", "run",
                               str(EXPERIMENTS / "p1_formation.yaml"), "--backend", "hardware",
                               "--lab", str(lab), *run.group(2).split(), "--no-plots",
                               "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, timeout=600, cwd=ROOT)
    finally:
        _stop(proc)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed", \
        [(r["controller"], r.get("detail")) for r in summary["runs"]]
    from hil.experiment import load_experiment

    runs = load_experiment(EXPERIMENTS / "p1_formation.yaml").study.runs()
    assert summary["backend"] == "hardware" and len(summary["runs"]) == len(runs)
    assert done.returncode in (0, 1)  # the paper's ordering on odometry is reported, not assumed
