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
from hil.studies.base import RunData, RunResult, RunSpec
from hil.studies.p5_containment.config import Metrics
from hil.studies.p5_containment.scoring import containment_checks, containment_metrics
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


def test_hull_errors(tmp_path):
    p, text = variant(tmp_path, "radius_m: 3.0", "radius_m: -3.0")
    expect_error(p, line_of(text, "radius_m: -3.0"), "hull.radius_m", "must be > 0, got -3")
    p, text = variant(tmp_path, "corners: [L1, L2, L3, L4]", "corners: [L1, L2, L3, L3]")
    expect_error(p, line_of(text, "corners: [L1"), "hull.corners",
                 r"list every leader once \(L1, L2, L3, L4\)")
    p, text = variant(tmp_path, "  L3: {role: leader, model: virtual, initial: {}}\n", "")
    text = text.replace("  L4: {role: leader, model: virtual", "  L4: {role: follower, "
                        "model: pioneer3dx_arm")
    p.write_text(text)
    expect_error(p, line_of(text, "corners: [L1"), "hull.corners", ">= 3 leaders")


def test_formation_errors(tmp_path):
    p, text = variant(tmp_path, "  F8: {x_m: 0.0, y_m: -0.5}", "  F9: {x_m: 0.0, y_m: -0.5}")
    expect_error(p, line_of(text, "  F9: {x_m"), "formation.F9", "'F9' is not a follower")
    p, text = variant(tmp_path, "F1: {x_m: 0.0, y_m: 1.75}", "F1: {x_m: 0.0, y: 1.75}")
    expect_error(p, line_of(text, "F1: {x_m: 0.0, y:"), "formation.F1.y", "unknown key")


def test_edge_and_pin_syntax(tmp_path):
    p, text = variant(tmp_path, '"F1 - F8",', '"F1 ~ F8",')
    expect_error(p, line_of(text, '"F1 ~ F8"'), "graph.edges[6]", "an edge is 'LEADER -> FOLLOWER'")
    p, text = variant(tmp_path, '"F1 - F8",', '"F1 -> F8",')
    expect_error(p, line_of(text, '"F1 -> F8"'), "graph.edges[6]", "write 'F1 - F8'")
    p, text = variant(tmp_path, '"F1 - F8",', '"L1 - F8",')
    expect_error(p, line_of(text, '"L1 - F8"'), "graph.edges[6]", "a leader edge is directed")
    p, text = variant(tmp_path, '"F1 - F8",', '"F1 - F9",')
    expect_error(p, line_of(text, '"F1 - F9"'), "graph.edges[6]", "'F9' is not a robot")
    p, text = variant(tmp_path, 'pins: {"L2 -> F3": 1.0, "L1 -> F1": 0.57}', "pins: {}")
    expect_error(p, line_of(text, "pins: {}"), "graph.pins", "pin at least one weight")
    p, text = variant(tmp_path, '"L1 -> F1": 0.57', '"L1 -> F1": -0.57')
    expect_error(p, line_of(text, "pins:"), "graph.pins.L1 -> F1", "must be > 0")
    p, text = variant(tmp_path, "tolerance_m: 1.0e-6", "tolerance_m: 0")
    expect_error(p, line_of(text, "tolerance_m: 0"), "graph.tolerance_m", "must be > 0")


def test_reference_and_controllers_types(tmp_path):
    p, text = variant(tmp_path, 'x_m: "4*cos(0.08*t)"', "x_m: true")
    expect_error(p, line_of(text, "x_m: true"), "reference.x_m", "got a boolean")
    p, text = variant(tmp_path, "  sgn:  {alpha_s: 1.0", "  # sgn:  {alpha_s: 1.0")
    text = text.replace("  sigm: {alpha_s: 1.0", "  # sigm: {alpha_s: 1.0").replace(
        "  no_switch: {", "  # no_switch: {").replace("\ncontrollers:\n", "\ncontrollers: {}\n")
    p.write_text(text)
    expect_error(p, line_of(text, "controllers: {}"), "controllers",
                 "expected a mapping of controllers")
    p, text = variant(tmp_path, "beta_m_s2: 0.2", "beta_m_s2: -0.2")
    expect_error(p, line_of(text, "beta_m_s2: -0.2"), "controllers.sigm.beta_m_s2",
                 "must be >= 0, got -0.2")


def test_arm_kinematics_dynamics_errors(tmp_path):
    p, text = variant(tmp_path, "l2_m: 0.233, l3_m: 0.203}", "l2_m: 0.233}")
    expect_error(p, line_of(text, "arm: {"), "arm.l3_m", "missing required field")
    p, text = variant(tmp_path, "weights: [1.0, 1.0, 1.0, 1.0, 1.0]",
                      "weights: [1.0, 1.0, 1.0, 0.0, 1.0]")
    expect_error(p, line_of(text, "weights: [1.0, 1.0, 1.0, 0.0"), "kinematics.weights[3]",
                 "must be > 0, got 0")
    p, text = variant(tmp_path, "weights: [1.0, 1.0, 1.0, 1.0, 1.0]", "weights: [1.0]")
    expect_error(p, line_of(text, "weights: [1.0]"), "kinematics.weights", "at least 5 items")
    p, text = variant(tmp_path, "  velocity_reference: integrate\n",
                      "  velocity_reference: integral\n")
    expect_error(p, line_of(text, "velocity_reference: integral"),
                 "kinematics.velocity_reference", "'integral' is not one of integrate, measured")
    p, text = variant(tmp_path, "  max_u_m_s: 1.2", "  max_u: 1.2")
    expect_error(p, line_of(text, "  max_u: 1.2"), "dynamics.max_u",
                 r"unknown key \(did you mean 'max_u_m_s'\?\)")
    p, text = variant(tmp_path, "  k_u: 2.0", "  k_u: fast")
    expect_error(p, line_of(text, "  k_u: fast"), "dynamics.k_u", "expected a number")


def test_start_metrics_plots_errors(tmp_path):
    p, text = variant(tmp_path, "min_separation_m: 0.8", "min_separation_m: 3.0")
    expect_error(p, line_of(text, "min_separation_m: 3.0"), "start.min_separation_m",
                 "too small for this separation")
    p, text = variant(tmp_path, "centre_m: [4.0, 0.0]", "centre_m: [4.0]")
    expect_error(p, line_of(text, "centre_m: [4.0]"), "start.centre_m", "at least 2 items")
    p, text = variant(tmp_path, "last_fraction: 0.5", "last_fraction: 1.5")
    expect_error(p, line_of(text, "last_fraction: 1.5"), "metrics.last_fraction",
                 "must be <= 1, got 1.5")
    p, text = variant(tmp_path, "snapshots_s: [0, 10, 20, 40, 59.9]", "snapshots_s: 10")
    expect_error(p, line_of(text, "snapshots_s: 10"), "plots.snapshots_s", "expected a list")


def test_role_and_follower_initial(tmp_path):
    p, text = variant(tmp_path, "F1: {role: follower", "F1: {role: chaser")
    expect_error(p, line_of(text, "F1: {role: chaser"), "robots.F1.role",
                 "'chaser' is not one of follower, leader")
    p, text = variant(tmp_path, "F1: {role: follower, model: pioneer3dx_arm, initial: {}}",
                      "F1: {role: follower, model: pioneer3dx_arm, initial: {z_m: 1.0}}")
    expect_error(p, line_of(text, "F1: {role"), "robots.F1.initial.z_m",
                 "unknown key 'z_m' \\(x_m, y_m, theta_rad")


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


def test_followers_command_every_key_their_device_needs(exp):
    run = RunSpec("circle", "sigm")
    world = exp.study.build_world(run, np.random.default_rng(1))
    for agent in exp.study.agents(run):
        if agent.robot in exp.study.followers:
            dev = open_device("manipulator+sim://", name=agent.robot,
                              plant=world.plants[agent.robot])
            assert set(dev.required_command_keys()) <= set(agent.command_keys)
            assert agent.command_keys == ("u_m_s", "w_rad_s", "q1_rate_rad_s",
                                          "q2_rate_rad_s", "q3_rate_rad_s")
        else:
            assert agent.command_keys == ()  # a virtual leader is not actuated


# the whole loop -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full_run(main_run):
    """``hil run`` of the file, as the README's main command runs it (tests/conftest.py:
    ``main_run``, the run test_golden_metrics.py also reads)."""
    run = main_run(EXP.stem)
    return run.folder, run.returncode


def test_end_to_end_checks_pass(full_run):
    out, code = full_run
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["status"] == "completed"
    assert {r["controller"] for r in summary["runs"]} == {"sigm", "sgn", "no_switch"}
    names = [c["name"] for c in summary["checks"]]
    assert len(names) == 9 and any("smoother" in n for n in names)
    assert all(c["passed"] for c in summary["checks"]), summary["checks"]
    assert "no_switch (negative control, no switching term): errors leave the small ball" in names
    by = {r["controller"]: r["metrics"] for r in summary["runs"]}
    assert by["sigm"]["steady_error_max_m"] < 0.05 < by["no_switch"]["steady_error_max_m"]
    assert by["sigm"]["tv_w_last_rad_s_per_s"] < 0.01 * by["sgn"]["tv_w_last_rad_s_per_s"]
    # the limit check reads the requests: within the limits after the transient, beyond them
    # (clamped) from the random starts; the applied commands never show it
    assert by["sigm"]["max_req_u_last_m_s"] < 1.2 < by["sigm"]["max_req_u_m_s"]
    assert by["sigm"]["req_over_limit_s"] > 1 and by["sigm"]["max_abs_u_m_s"] <= 1.2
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
        assert main(["run", str(short), "--out", str(tmp_path / name), "--no-progress",
                     "--no-plots"]) in (0, 1)
        outs.append(tmp_path / name)
    for run in ("circle-sigm", "circle-sgn"):
        sa = _rows(outs[0] / run / "states.csv")
        assert sa == _rows(outs[1] / run / "states.csv") and len(sa) == 12 * 31
        assert _rows(outs[0] / run / "commands.csv") == _rows(outs[1] / run / "commands.csv")


# the hull check is its own claim --------------------------------------------------------------
S = 3 / np.sqrt(2)
CORNERS = np.array([[-S, S, 0.3], [-S, -S, 0.3], [S, -S, 0.3], [S, S, 0.3]])


def _synthetic(follower_xy: list[tuple[float, float]]) -> RunData:
    """Static leaders on the square, followers held at ``follower_xy`` for 10 s, still
    commands within the limits."""
    t = np.arange(0, 10.01, 0.1)
    states = {f"L{k + 1}": {"t": t, **{f"h{a}_m": np.full(t.size, c[i])
                                       for i, a in enumerate("xyz")}}
              for k, c in enumerate(CORNERS)}
    cmd = {k: np.zeros(t.size) for k in ("u_m_s", "w_rad_s", "u_c_req_m_s", "w_c_req_rad_s",
                                          "u_req_m_s", "w_req_rad_s")}
    commands = {}
    for k, (x, y) in enumerate(follower_xy):
        states[f"F{k + 1}"] = {"t": t, "hx_m": np.full(t.size, x), "hy_m": np.full(t.size, y),
                               "hz_m": np.full(t.size, 0.3)}
        commands[f"F{k + 1}"] = {"t": t, **cmd}
    return RunData(RunSpec("synthetic", "sigm"), states, commands)


def _verdicts(data: RunData, D: np.ndarray) -> dict[str, bool]:
    fol = tuple(n for n in data.states if n.startswith("F"))
    met = containment_metrics(data, ("L1", "L2", "L3", "L4"), fol, D, Metrics(), (1.2, 5.24))
    checks = containment_checks([RunResult(data.spec, met, {})], {"sigm": "sigm"}, Metrics(),
                                1.2, 5.24)
    return {c.name.removeprefix("sigm: "): c.passed for c in checks}


def test_hull_check_is_not_implied_by_the_error_check():
    """A place 2 cm inside the top edge (D row: 0.4975 of L1 and L4, 0.0025 of L2 and L3) and
    an error of 4 cm pointing out of the hull: the error check passes (< 5 cm), the hull check
    fails; a follower 30 cm from its place at the centre: the other way round."""
    D = np.array([[0.4975, 0.0025, 0.0025, 0.4975]])
    place = D @ CORNERS
    assert S - place[0, 1] == pytest.approx(0.0212, abs=1e-4)
    v = _verdicts(_synthetic([(place[0, 0], place[0, 1] + 0.04)]), D)
    assert v["effector errors stay in a small ball"]
    assert not v["followers inside the leaders' hull"]
    v = _verdicts(_synthetic([(place[0, 0], place[0, 1] - 0.01)]), D)
    assert v["effector errors stay in a small ball"] and v["followers inside the leaders' hull"]
    D = np.array([[0.25, 0.25, 0.25, 0.25]])
    v = _verdicts(_synthetic([(0.3, 0.0)]), D)
    assert v["followers inside the leaders' hull"]
    assert not v["effector errors stay in a small ball"]


def test_limit_check_reads_the_requests_not_the_clamped_commands():
    """A run whose applied commands sit at the limits but whose request (before the clamps)
    is 3 m/s in the last part fails the limit check; without the request keys it fails too."""
    D = np.array([[0.25, 0.25, 0.25, 0.25]])
    data = _synthetic([(0.0, 0.0)])
    c = data.commands["F1"]
    c["u_m_s"][:] = 1.2
    c["u_req_m_s"][:] = 3.0
    assert not _verdicts(data, D)["requested commands within the Pioneer 3-DX limits"]
    c["u_req_m_s"][:] = 1.2
    assert _verdicts(data, D)["requested commands within the Pioneer 3-DX limits"]
    del c["w_c_req_rad_s"]
    assert not _verdicts(data, D)["requested commands within the Pioneer 3-DX limits"]
