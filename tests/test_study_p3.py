"""P3 end to end without the runner: the study's agents drive the CAN arm (simulated CiA 402
drives on a virtual bus) in a small lockstep loop; PD > FLC > ANFC on RMS and e_max, repeatably.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from drivers.factory import open_device
from hil.errors import ConfigError
from hil.experiment import load_experiment
from hil.studies import get_study
from hil.studies.base import RunData, RunResult
from hil.studies.p3_scara import P3Scara
from hil.studies.p3_scara.agents import ScaraAgent
from tests.config_variants import expect_error, line_of, variant

EXPERIMENT = Path(__file__).resolve().parents[1] / "experiments" / "p3_scara.yaml"
FEEDFORWARD = EXPERIMENT.parent / "p3_ff.npz"


def _study(path: Path = EXPERIMENT) -> P3Scara:
    study = load_experiment(path).study
    assert isinstance(study, P3Scara)
    return study


def _variant(tmp_path: Path, old: str, new: str) -> tuple[Path, str]:
    """The experiment with one edit, beside a copy of its feed-forward file."""
    shutil.copy(FEEDFORWARD, tmp_path / FEEDFORWARD.name)
    return variant(EXPERIMENT, tmp_path, old, new)


def test_registered_under_its_name():
    assert isinstance(get_study("p3_scara"), P3Scara)
    assert ScaraAgent.command_keys == ("tau1_nm", "tau2_nm")


def _run(study: P3Scara, spec, duration_s: float, period_s: float) -> RunData:
    """What the runner does per tick: device.read → state → agent → device.apply → world.step."""
    world = study.build_world(spec, np.random.default_rng(0))
    plant = world.plants["arm"]
    agent = study.agents(spec)[0]
    states: list[dict[str, float]] = []
    cmds: list[dict[str, float]] = []
    prev = None
    with open_device("scara+fake://?nodes=1,2", name="arm", plant=plant) as dev:
        for k in range(int(round(duration_s / period_s)) + 1):
            t = k * period_s
            state = study.state_from_reading("arm", dev.read(), prev, period_s)
            prev = state
            states.append({"t": t, **state})
            cmd = agent.command(t, {"arm": {"t_s": t, "tick": k, **state}}, {})
            applied = dev.apply(cmd)
            cmds.append({"t": t, **cmd, **{f"applied_{a}": v for a, v in applied.items()}})
            world.step(period_s)
        assert not dev.drain_events()

    def table(rows):
        return {key: np.array([r[key] for r in rows]) for key in rows[0]}

    return RunData(spec, states={"arm": table(states)}, commands={"arm": table(cmds)})


def test_pd_flc_anfc_ordering_through_the_can_arm():
    study = _study()
    assert [s.controller for s in study.runs()] == ["PD", "FLC", "ANFC"]
    data = {s.controller: _run(study, s, 15.0, 0.005) for s in study.runs()}
    results = [RunResult(d.spec, study.metrics(d), study.paper_values(d.spec))
               for d in data.values()]
    for r in results:
        assert set(r.metrics) == {"RMS_joint1_rad", "RMS_joint2_rad", "emax_joint1_rad",
                                  "emax_joint2_rad"}
        assert r.paper == {}
    checks = study.checks(results)
    assert len(checks) == 4
    assert all(c.passed for c in checks), [c.as_dict() for c in checks]
    m = {r.spec.controller: r.metrics for r in results}
    # the paper's "dramatic drop" from PD in e_max
    assert m["PD"]["emax_joint1_rad"] > 2 * m["FLC"]["emax_joint1_rad"]
    # the ANFC's gain grew and its feed-forward carried most of the torque
    c = data["ANFC"].commands["arm"]
    assert c["k1_nm"][-1] > c["k1_nm"][0]
    late = c["t"] > 3.0
    assert np.mean(np.abs(c["tau_ff1_nm"][late])) > np.mean(np.abs(c["tau_fb1_nm"][late]))


def test_lockstep_runs_are_bit_for_bit_repeatable():
    study = _study()
    spec = study.runs()[2]
    a, b = _run(study, spec, 1.0, 0.005), _run(study, spec, 1.0, 0.005)
    for key in ("q1_rad", "q2_rad", "dq1_rad_s"):
        assert np.array_equal(a.states["arm"][key], b.states["arm"][key])
    assert np.array_equal(a.commands["arm"]["tau1_nm"], b.commands["arm"]["tau1_nm"])


def test_metrics_follow_the_paper_definitions():
    study = _study()
    spec = study.runs()[0]
    t = np.arange(0, 5.0, 0.01)
    qd, _, _ = study.ref.at(t)
    err = np.where(t < 2.0, 0.3, 0.01)
    data = RunData(spec, states={"arm": {"t": t, "q1_rad": qd[0] - err, "q2_rad": qd[1] + err}})
    m = study.metrics(data)
    assert m["RMS_joint1_rad"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    assert m["emax_joint1_rad"] == pytest.approx(0.01)   # after the first 2 s only
    assert m["emax_joint2_rad"] == pytest.approx(0.01)


def test_plots_in_the_style_of_the_paper(tmp_path: Path):
    study = _study()
    data = [_run(study, s, 0.5, 0.005) for s in study.runs()]
    paths = study.plots(data, tmp_path)
    names = {p.name for p in paths}
    assert names == {f"p3_paper_{n}.png" for n in ("tracking", "errors", "torques", "gain",
                                                   "bars")}
    assert all(p.stat().st_size > 1000 for p in paths)


def test_missing_feedforward_file_is_one_line(tmp_path: Path):
    path, text = variant(EXPERIMENT, tmp_path, "feedforward: {path: p3_ff.npz}",
                         "feedforward: {path: p3_ff.npz}")
    expect_error(path, line_of(text, "p3_ff.npz}"), "feedforward.path",
                 r"no feed-forward file '.*p3_ff.npz' .*hil train-feedforward")


def test_unreadable_feedforward_file_is_one_line(tmp_path: Path):
    path, text = variant(EXPERIMENT, tmp_path, "feedforward: {path: p3_ff.npz}",
                         "feedforward: {path: bad.npz}")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    expect_error(path, line_of(text, "bad.npz}"), "feedforward.path", r"cannot load '.*bad.npz'")


def test_anfc_needs_a_feedforward_section(tmp_path: Path):
    path, text = variant(EXPERIMENT, tmp_path, "feedforward: {path: p3_ff.npz}", "")
    # a missing section: the line where the file's mapping starts
    expect_error(path, line_of(text, "experiment:"), "feedforward",
                 r"missing required field \(the anfc controller ANFC")


def test_disabled_controllers_need_no_feedforward(tmp_path: Path):
    variant(EXPERIMENT, tmp_path, "feedforward: {path: p3_ff.npz}",
            "feedforward: {path: nowhere.npz}", name="base.yaml")
    path, _ = variant(tmp_path / "base.yaml", tmp_path, "  ANFC: {kind: anfc,",
                      "  ANFC: {enabled: false, kind: anfc,")
    assert [s.controller for s in _study(path).runs()] == ["PD", "FLC"]


def test_pd_only_sibling_runs_pd_alone():
    study = _study(EXPERIMENT.parent / "p3_pd_only.yaml")
    assert [s.controller for s in study.runs()] == ["PD"] and study.ff is None


PD = "PD:   {kind: pd, kp: [20, 10], kd: [2, 1]}"
ANFC = "ANFC: {kind: anfc, k: [3, 1.5],"


@pytest.mark.parametrize("old, new, at, field, message", [
    (PD, "PD:   {kind: pd, kp: [20, 10]}", None, "controllers.PD.kd",
     "missing required field"),
    ("PD:   {kind: pd,", "PD:   {kind: pid,", None, "controllers.PD.kind",
     "'pid' is not one of anfc, flc, pd"),
    ("k_min: [3, 1.5]", "k_min: [4, 1.5]", ANFC, "controllers.ANFC.k",
     r"k must lie within \[k_min, k_max\]"),
    ("reference: {amplitude_deg: 50,", "reference: {amplitude: 50,", None,
     "reference.amplitude", r"unknown key \(did you mean 'amplitude_deg'\?\)"),
    ("model: scara", "model: epuck1", None, "robots.arm.model",
     "'epuck1' is not one of scara"),
    # cases that had no error test before the typed sections
    ("frequency_hz: 0.056}", "frequency_hz: 0}", None, "reference.frequency_hz",
     "must be > 0, got 0"),
    ("{amplitude_deg: 50,", "{amplitude_deg: 150,", None, "reference.amplitude_deg",
     "must be <= 135, got 150"),
    (PD, "PD:   {kind: pd, kp: [20, x], kd: [2, 1]}", None, "controllers.PD.kp[1]",
     r"expected a number, got a string \('x'\)"),
    (PD, "PD:   {kind: pd, kp: [20, 10, 5], kd: [2, 1]}", None, "controllers.PD.kp",
     "expected at most 2 items, got 3"),
    (PD, "PD:   {kind: pd, kp: -20, kd: [2, 1]}", None, "controllers.PD.kp[0]",
     "must be >= 0, got -20"),
    (PD, "PD:   {kind: pd, kp: [20, 10], kd: [2, 1], enabled: maybe}", None,
     "controllers.PD.enabled", r"expected true or false, got a string \('maybe'\)"),
    ("lambda: [0.1, 0.1]", "lamda: [0.1, 0.1]", None, "controllers.ANFC.lamda",
     r"unknown key \(did you mean 'lambda'\?\)"),
    ("paper: {}", "paper: {plant: {fc1: 0.9}}", None, "cases.paper.plant.fc1",
     r"unknown key \(did you mean 'fc1_nm'\?\)"),
    ("paper: {}", "paper: {plant: {fc1_nm: high}}", None,
     "cases.paper.plant.fc1_nm", r"expected a number, got a string \('high'\)"),
    ("paper: {}", "paper: {friction: 1}", None, "cases.paper.friction",
     "unknown key"),
    ("emax_after_s: 2.0", "emax_after_s: -1", None, "paper.emax_after_s",
     "must be >= 0, got -1"),
    ("emax_after_s: 2.0", "emax_after: 2.0", None, "paper.emax_after",
     r"unknown key \(did you mean 'emax_after_s'\?\)"),
    ('figures: "Figs. 8-22"', "figures: 8", None, "paper.figures",
     r"expected a string, got a number \(8\)"),
    ("initial: {q1_rad: 0.174533,", "initial: {q_rad: 0.174533,", None,
     "robots.arm.initial", "unknown initial quantity 'q_rad' .q1_rad, q2_rad"),
])
def test_bad_sections_name_file_line_and_field(tmp_path: Path, old, new, at, field, message):
    path, text = _variant(tmp_path, old, new)
    expect_error(path, line_of(text, new if at is None else at), field, message)


def test_all_controllers_disabled_is_an_error(tmp_path: Path):
    path, text = _variant(tmp_path, "  PD:   {kind: pd,", "  PD:   {enabled: false, kind: pd,")
    for kind in ("FLC:  {kind: flc,", "ANFC: {kind: anfc,"):
        text = text.replace(kind, kind.replace("{", "{enabled: false, "))
    path.write_text(text)
    expect_error(path, line_of(text, "  PD:"), "controllers", "no controllers")


def test_two_robots_are_refused(tmp_path: Path):
    path, _ = _variant(tmp_path, "  arm: {role: arm,",
                       "  arm2: {role: arm, model: scara, initial: {}}\n  arm: {role: arm,")
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    text = str(info.value)
    assert text.startswith(f"{path}:")  # placed at the line of 'robots'
    assert text.endswith(": robots: P3 drives exactly one arm, got 2 robots (arm2, arm)")


def test_hil_run_through_the_runner_short(tmp_path: Path):
    """The real runner (Zenoh bus, recorder) on a 2 s sibling of the experiment file."""
    pytest.importorskip("hil.runner")
    from hil.cli import main

    child = tmp_path / "p3_short.yaml"
    # relative paths of a section start at the child's folder: name the network absolutely
    child.write_text(f"extends: {EXPERIMENT}\nduration_s: 2.0\n"
                     f"feedforward: {{path: {FEEDFORWARD}}}\n", encoding="utf-8")
    out = tmp_path / "out"
    main(["run", str(child), "--backend", "sim", "--out", str(out), "--no-plots"])
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert [r["status"] for r in summary["runs"]] == ["completed"] * 3
    assert all(set(r["metrics"]) >= {"RMS_joint1_rad", "emax_joint2_rad"}
               for r in summary["runs"])
    stats = json.loads((out / "paper-ANFC" / "link_stats.json").read_text())
    assert stats["arm"]["sync_cycles"] >= 400 and stats["arm"]["tpdo_timeouts"] == 0


def test_agent_without_a_delivered_state_commands_no_torque_then_holds_the_last():
    study = _study()
    agent = study.agents(study.runs()[0])[0]
    assert agent.command(0.0, {}, {}) == {"tau1_nm": 0.0, "tau2_nm": 0.0}
    s = {"q1_rad": 0.1, "q2_rad": -0.1, "dq1_rad_s": 0.0, "dq2_rad_s": 0.0}
    first = agent.command(0.005, {"arm": s}, {})
    late = agent.command(0.005, {}, {})       # wall clock: this tick's state came late
    assert late["tau1_nm"] == first["tau1_nm"] != 0.0
