"""P3 on the hardware path: the real CiA 402 driver (``scara+canopen://virtual/...``, wall
clock, timer SYNC) against standard-behaving simulated drives that step their own arm — as a
lab's drives would. Every controller's run starts from the case's start pose: the arm is moved
there first, not left where the previous controller ended; a CAN log is kept beside each run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from drivers.scara_drive_sim import DriveRack
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from sim_backends.scara import ScaraPlant

ROOT = Path(__file__).resolve().parent.parent


def test_each_p3_controller_starts_from_the_start_pose(tmp_path):
    exp_file = tmp_path / "p3_lab.yaml"
    exp_file.write_text(f"extends: {ROOT / 'experiments' / 'p3_scara.yaml'}\n"
                        "experiment: p3_lab\nduration_s: 1.0\n"
                        f"feedforward: {{path: {ROOT / 'experiments' / 'p3_ff.npz'}}}\n")
    exp = load_experiment(exp_file)
    start = exp.study.start_pose(exp.study.runs()[0], "arm")
    assert start is not None
    plant = ScaraPlant(q1_rad=start[0] + 0.3, q2_rad=start[1] - 0.2)  # the arm is elsewhere
    rack = DriveRack("p3-lab-arm", plant, [1, 2], plant_step_s=0.005)
    lab = tmp_path / "lab.yaml"
    lab.write_text("robots:\n  arm: {device: 'scara+canopen://virtual/p3-lab-arm?nodes=1,2"
                   "&tpdo_timeout_s=3&heartbeat_timeout_s=3'}\n")
    rack.start()
    try:
        summary = Runner(exp, RunOptions(backend="hardware", lab=lab, out=tmp_path / "o",
                                         progress=False)).run()
    finally:
        rack.stop()
    assert [r["controller"] for r in summary["runs"]] == ["PD", "FLC", "ANFC"]
    for run in summary["runs"]:
        folder = tmp_path / "o" / run["folder"]
        with (folder / "states.csv").open() as fh:
            first = next(csv.DictReader(fh))
        assert float(first["q1_rad"]) == pytest.approx(start[0], abs=0.011), run["controller"]
        assert float(first["q2_rad"]) == pytest.approx(start[1], abs=0.011), run["controller"]
        events = (folder / "events.csv").read_text()
        assert "start_pose" in events
        assert (folder / "can_arm.asc").stat().st_size > 0
    written = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert written["backend"] == "hardware"
