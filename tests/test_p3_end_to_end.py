"""Paper P3 as a user runs it: ``hil run experiments/p3_scara.yaml`` through the virtual CAN bus
(CiA 402 frames every period) orders PD > FLC > ANFC on RMS and e_max for both joints."""

from __future__ import annotations

import json
from pathlib import Path

from hil.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_p3_ordering_through_the_can_arm(tmp_path):
    out = tmp_path / "p3"
    assert main(["run", str(ROOT / "experiments" / "p3_scara.yaml"), "--backend", "sim",
                 "--out", str(out), "--no-progress", "--no-plots"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    by = {r["controller"]: r["metrics"] for r in summary["runs"]}
    assert set(by) == {"PD", "FLC", "ANFC"}
    for metric in ("RMS_joint1_rad", "RMS_joint2_rad", "emax_joint1_rad", "emax_joint2_rad"):
        assert by["PD"][metric] > by["FLC"][metric] > by["ANFC"][metric], metric
    assert all(c["passed"] for c in summary["checks"]) and len(summary["checks"]) >= 4
    events = (out / "paper-ANFC" / "events.csv").read_text()
    assert "safety_stop" not in events
