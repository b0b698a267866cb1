"""P3 end to end without the runner: the study's agents drive the CAN arm (simulated CiA 402
drives on a virtual bus) in a small lockstep loop; PD > FLC > ANFC on RMS and e_max, repeatably.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.factory import open_device
from hil.config import load_file, load_text
from hil.errors import ConfigError
from hil.studies import get_study
from hil.studies.base import RobotSpec, RunData, RunResult
from hil.studies.p3_scara import P3Scara

EXPERIMENT = Path(__file__).resolve().parents[1] / "experiments" / "p3_scara.yaml"


def _robots(doc) -> dict[str, RobotSpec]:
    out = {}
    for name, r in doc["robots"].items():
        init = {k: v.as_float() for k, v in r["initial"].items()}
        out[name] = RobotSpec(name, r["role"].as_str(), r["model"].as_str(), init)
    return out


def _study(doc=None) -> P3Scara:
    doc = doc if doc is not None else load_file(EXPERIMENT)
    study = get_study("p3_scara")
    assert isinstance(study, P3Scara)
    study.configure(doc, _robots(doc))
    return study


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
    text = EXPERIMENT.read_text(encoding="utf-8")
    path = tmp_path / "p3.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        _study(load_file(path))
    msg = str(info.value)
    assert "\n" not in msg and "feedforward.path" in msg and "hil train-feedforward" in msg
    assert msg.startswith(f"{path}:")


def test_disabled_controllers_need_no_feedforward(tmp_path: Path):
    text = EXPERIMENT.read_text(encoding="utf-8").replace(
        "feedforward: {path: p3_ff.npz}", "feedforward: {path: nowhere.npz}")
    text += "\n"
    doc = load_text(text.replace("  ANFC: {kind: anfc,", "  ANFC: {enabled: false, kind: anfc,"),
                    str(tmp_path / "p3.yaml"))
    assert [s.controller for s in _study(doc).runs()] == ["PD", "FLC"]


@pytest.mark.parametrize("old, new, field", [
    ("PD:   {kind: pd, kp: [20, 10], kd: [2, 1]}", "PD:   {kind: pd, kp: [20, 10]}",
     "controllers.PD.kd"),
    ("PD:   {kind: pd,", "PD:   {kind: pid,", "controllers.PD.kind"),
    ("k_min: [3, 1.5]", "k_min: [4, 1.5]", "controllers.ANFC.k"),
    ("reference: {amplitude_deg: 50,", "reference: {amplitude: 50,", "reference.amplitude"),
    ("model: scara", "model: epuck1", "robots.arm.model"),
])
def test_bad_sections_name_file_line_and_field(old, new, field):
    text = EXPERIMENT.read_text(encoding="utf-8")
    assert old in text
    doc = load_text(text.replace(old, new), str(EXPERIMENT))
    with pytest.raises(ConfigError) as info:
        _study(doc)
    msg = str(info.value)
    assert "\n" not in msg and field in msg and msg.startswith(f"{EXPERIMENT}:")


def test_hil_run_through_the_runner_short(tmp_path: Path):
    """The real runner (Zenoh bus, recorder) on a 2 s sibling of the experiment file."""
    pytest.importorskip("hil.runner")
    from hil.cli import main

    child = tmp_path / "p3_short.yaml"
    child.write_text(f"extends: {EXPERIMENT}\nduration_s: 2.0\n", encoding="utf-8")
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
