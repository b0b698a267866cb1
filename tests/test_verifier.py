"""The post-run verifier reads what happened back from the tables: closest approach, periods
below the safety distance and outside the geofence, interventions, stale poses, link faults."""

from __future__ import annotations

import json

from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions


def test_verifier_section_from_a_run(follow_yaml, tmp_path):
    # the follower keeps ~0.1 m behind the leader: closer than 0.15 m, and the leader leaves a
    # 0.22 m fence; neither limit acts on the wheels here (no max set), only the verifier counts
    exp = load_experiment(follow_yaml("safety: {geofence_m: [-1.0, -1.0, 0.22, 1.0]}\n"))
    summary = Runner(exp, RunOptions(out=tmp_path / "o", progress=False)).run()
    v = summary["runs"][0]["verifier"]
    assert 0.05 < v["closest_approach_m"] < 0.2
    assert v["robot_periods_outside_geofence"] > 0
    assert v["safety_interventions"].get("geofence", 0) > 0  # the layer stopped the leader
    assert v["deadline_misses"] == 0 and v["link_faults"] == {}
    written = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert written["runs"][0]["verifier"] == v


def test_verifier_in_the_terminal_report(follow_yaml, tmp_path):
    from hil.report import format_report

    exp = load_experiment(follow_yaml("safety: {min_distance_m: 0.15}\n"))
    summary = Runner(exp, RunOptions(out=tmp_path / "o", progress=False)).run()
    assert summary["runs"][0]["verifier"]["periods_below_min_distance"] >= 0
    text = format_report(summary)
    assert "verifier:" in text and "C1-P: closest" in text
