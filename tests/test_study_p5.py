"""The P5 study: configuration errors (file:line:field), the world and agents' wiring, and the
whole loop through ``hil run`` (runner, Zenoh bus, manipulator devices, recorder, checks)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from drivers.factory import open_device
from hil.cli import main
from hil.experiment import load_experiment
from hil.studies.base import RunSpec
from tests import config_variants
from tests.config_variants import expect_error, line_of

EXP = Path(__file__).resolve().parent.parent / "experiments" / "p5_containment.yaml"


def variant(tmp_path: Path, old: str, new: str, name: str = "p5_variant.yaml") -> tuple[Path, str]:
    return config_variants.variant(EXP, tmp_path, old, new, name)


@pytest.fixture(scope="module")
def exp():
    return load_experiment(EXP)


# configuration errors ------------------------------------------------------------------------
def test_unknown_controller_key(tmp_path):
    p, text = variant(tmp_path, "sgn:  {alpha_s: 1.0", "sgn:  {alpha: 1.0")
    expect_error(p, line_of(text, "sgn:  {alpha:"), "controllers.sgn.alpha", "unknown key")


def test_bad_switch_kind(tmp_path):
    p, text = variant(tmp_path, "switch: sgn}", "switch: sign}")
    expect_error(p, line_of(text, "switch: sign}"), "controllers.sgn.switch", "not one of")


def test_edge_into_a_leader(tmp_path):
    p, text = variant(tmp_path, '"F6 - F7"]', '"F6 - F7", "F1 -> L1"]')
    expect_error(p, line_of(text, '"F1 -> L1"'), "graph.edges[17]", "leaders only transmit")


def test_edge_set_without_solution(tmp_path):
    p, text = variant(tmp_path, '"L4 -> F1", ', "")
    expect_error(p, line_of(text, "edges:"), "graph.edges", "no positive edge weights")


def test_follower_unreachable(tmp_path):
    p, text = variant(tmp_path, '"F2 - F6", "F3 - F4", "F3 - F6",', '"F3 - F4",')
    text = text.replace(', "F6 - F7"]', "]")
    p.write_text(text)
    expect_error(p, line_of(text, "edges:"), "graph.edges", "F6 have no path from any leader")


def test_pin_not_an_edge(tmp_path):
    p, text = variant(tmp_path, '"L1 -> F1": 0.57', '"L1 -> F8": 0.57')
    expect_error(p, line_of(text, "pins:"), "graph.pins", "not an edge")


def test_wrong_model_and_leader_initial(tmp_path):
    p, text = variant(tmp_path, "L2: {role: leader, model: virtual",
                      "L2: {role: leader, model: pioneer3dx_arm")
    expect_error(p, line_of(text, "L2: {role"), "robots.L2.model", "virtual")
    p, text = variant(tmp_path, "L3: {role: leader, model: virtual, initial: {}}",
                      "L3: {role: leader, model: virtual, initial: {x_m: 1.0}}")
    expect_error(p, line_of(text, "L3: {role"), "robots.L3.initial.x_m", "rides on the reference")


def test_bad_reference_expression_and_theta(tmp_path):
    p, text = variant(tmp_path, 'z_m: "0.3 + 0.1*sin(0.15*t)"', 'z_m: "0.3 + import(t)"')
    expect_error(p, line_of(text, "z_m: \"0.3 + import"), "reference.z_m", ".")
    p, text = variant(tmp_path, "theta: [0.2604, 0.2509,", "theta: [0.0, 0.2509,")
    expect_error(p, line_of(text, "theta: [0.0"), "dynamics.theta", "must be > 0")


def test_missing_formation_position(tmp_path):
    p, text = variant(tmp_path, "  F8: {x_m: 0.0, y_m: -0.5}\n", "")
    expect_error(p, line_of(text, "  F1: {x_m: 0.0"), "formation.F8", "no desired position")


# world, agents ------------------------------------------------------------------------------
def test_world_leaders_on_the_corners_followers_random_from_seed(exp):
    study = exp.study
    spec = RunSpec("circle", "sigm")
    a = study.build_world(spec, np.random.default_rng(3))
    b = study.build_world(spec, np.random.default_rng(3))
    c = study.build_world(spec, np.random.default_rng(4))
    ta = {n: p.truth() for n, p in a.plants.items()}
    assert ta == {n: p.truth() for n, p in b.plants.items()}
    assert ta["F1"] != c.plants["F1"].truth()
    s = 3 / np.sqrt(2)
    assert ta["L1"]["hx_m"] == pytest.approx(4 - s) and ta["L1"]["hy_m"] == pytest.approx(s)
    assert ta["L3"]["hz_m"] == pytest.approx(0.3)
    assert ta["L4"]["hvy_m_s"] == pytest.approx(0.32, rel=1e-6)
    xy = np.array([[ta[f]["x_m"], ta[f]["y_m"]] for f in study.followers])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 10
    assert d.min() >= 0.8 and np.all(np.abs(xy - [4.0, 0.0]) <= 3.0)
    # the containment goal equals reference + Table 1 offsets
    D = study.desired_matrix()
    Lp = np.array([[ta[n]["hx_m"], ta[n]["hy_m"]] for n in study.leaders])
    goal = D @ Lp
    assert np.allclose(goal, np.array([study.positions[f] for f in study.followers]) + [4, 0])


def test_agents_read_only_their_graph_neighbours(exp):
    agents = {a.robot: a for a in exp.study.agents(RunSpec("circle", "sgn"))}
    assert set(agents) == set(exp.robots)
    assert agents["F1"].state_inputs == ("F1", "L1", "L4", "F8")
    assert agents["F6"].state_inputs == ("F6", "F2", "F3", "F7")
    assert agents["L2"].state_inputs == ("L2",)


def test_device_clamps_and_virtual_leader_ignores_commands(exp):
    world = exp.study.build_world(RunSpec("circle", "sigm"), np.random.default_rng(1))
    dev = open_device("manipulator+sim://", name="F1", plant=world.plants["F1"])
    applied = dev.apply({"u_m_s": 3.0, "w_rad_s": -9.0, "q1_rate_rad_s": 0.1})
    assert applied["u_m_s"] == 1.2 and applied["w_rad_s"] == -5.24
    assert [e.kind for e in dev.drain_events()] == ["clamp"]
    assert dev.kind == "manipulator" and "hx_m" in dev.read()
    lead = open_device("manipulator+sim://", name="L1", plant=world.plants["L1"])
    assert lead.apply({"virtual": 1.0}) == {}
    dev.close()
    assert world.plants["F1"].cmd.tolist() == [0.0] * 5


# the whole loop -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("p5")
    code = main(["run", str(EXP), "--out", str(out), "--no-progress"])
    return out, code


def test_end_to_end_checks_pass(full_run):
    out, code = full_run
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["status"] == "completed"
    assert {r["controller"] for r in summary["runs"]} == {"sigm", "sgn"}
    names = [c["name"] for c in summary["checks"]]
    assert len(names) == 6 and any("smoother" in n for n in names)
    assert all(c["passed"] for c in summary["checks"]), summary["checks"]
    by = {r["controller"]: r["metrics"] for r in summary["runs"]}
    assert by["sigm"]["steady_error_max_m"] < 0.05
    assert by["sigm"]["tv_w_last_rad_s_per_s"] < 0.01 * by["sgn"]["tv_w_last_rad_s_per_s"]
    for png in ("p5_xy.png", "p5_commands.png", "p5_circle-sigm_errors.png"):
        assert (out / png).stat().st_size > 10_000


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_deterministic_short_runs(tmp_path):
    short = tmp_path / "short.yaml"
    short.write_text(f"extends: {EXP}\nduration_s: 3\ncontrollers:\n"
                     "  sgn: {alpha_s: 1.0, beta_m_s2: 0.2, gamma_1_s: 1.0, eps: 0.05, "
                     "switch: sgn}\n")
    outs = []
    for name in ("a", "b"):
        assert main(["run", str(short), "--out", str(tmp_path / name), "--no-progress"]) in (0, 1)
        outs.append(tmp_path / name)
    for run in ("circle-sigm", "circle-sgn"):
        sa = _rows(outs[0] / run / "states.csv")
        assert sa == _rows(outs[1] / run / "states.csv") and len(sa) == 12 * 31
        assert _rows(outs[0] / run / "commands.csv") == _rows(outs[1] / run / "commands.csv")
