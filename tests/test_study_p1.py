"""The P1 study: configuration errors, world, states, and closed-loop runs of its agents."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.sim_diffdrive import SimDiffDriveRobot
from hil.experiment import load_experiment
from hil.studies.base import RunData, RunResult, RunSpec
from tests import config_variants
from tests.config_variants import expect_error, line_of

EXP = Path(__file__).resolve().parent.parent / "experiments" / "p1_formation.yaml"


def variant(tmp_path: Path, old: str, new: str, name: str = "p1_variant.yaml") -> tuple[Path, str]:
    return config_variants.variant(EXP, tmp_path, old, new, name)


# helpers ---------------------------------------------------------------------------------------


def run_direct(exp, spec: RunSpec) -> RunData:
    """A minimal lockstep loop: states → pre → aux → command → SimDiffDriveRobot → world.step."""
    study = exp.study
    world = study.build_world(spec, np.random.default_rng(exp.seed))
    agents = study.agents(spec)
    devices = {n: SimDiffDriveRobot(n, p).open() for n, p in world.plants.items()}
    dt = exp.period_s
    prev: dict[str, dict[str, float]] = {}
    rec_s: dict[str, dict[str, list[float]]] = {n: {} for n in world.plants}
    rec_c: dict[str, dict[str, list[float]]] = {a.robot: {} for a in agents}
    for k in range(exp.ticks + 1):
        t = k * dt
        states = {}
        for n, plant in world.plants.items():
            reading = dict(plant.truth())
            states[n] = study.state_from_reading(n, reading, prev.get(n), dt)
            row = dict(states[n], t=t, tick=k)
            for c, v in row.items():
                rec_s[n].setdefault(c, []).append(v)
        prev = states
        if k == exp.ticks:
            break
        aux_out = {}
        for a in agents:
            msg = a.pre(t, {n: states[n] for n in a.state_inputs})
            if msg is not None:
                aux_out[a.robot] = msg
        for a in agents:
            aux = {n: aux_out[n] for n in a.aux_inputs if n in aux_out}
            cmd = a.command(t, {n: states[n] for n in a.state_inputs}, aux)
            devices[a.robot].apply(cmd)
            for c, v in cmd.items():
                rec_c[a.robot].setdefault(c, []).append(v)
        world.step(dt)
    for d in devices.values():
        d.close()

    def arr(tab):
        return {n: {c: np.asarray(v, dtype=float) for c, v in cols.items()}
                for n, cols in tab.items()}

    return RunData(spec=spec, states=arr(rec_s), commands=arr(rec_c))


@pytest.fixture(scope="module")
def exp():
    return load_experiment(EXP)


@pytest.fixture(scope="module")
def closed_loop(exp):
    results, data = [], []
    for spec in exp.study.runs():
        d = run_direct(exp, spec)
        data.append(d)
        results.append(RunResult(spec, exp.study.metrics(d), exp.study.paper_values(spec)))
    return results, data


# configuration ----------------------------------------------------------------------------------
def test_runs_and_paper_values(exp):
    labels = [r.label for r in exp.study.runs()]
    ctrls = ["CA", "NFC", "ANFFC", "NFC_eq21", "ANFFC_fixed"]
    assert labels == [f"{c}-{k}" for c in ("C1", "C2") for k in ctrls]
    assert exp.study.paper_values(RunSpec("C1", "ANFFC")) == {"ITSE": 1.2, "ITAE": 18.3}
    assert exp.study.paper_values(RunSpec("C2", "CA")) == {"ITSE": 50.9, "ITAE": 418.0}
    nfc = exp.study.config.paper.tables()["table3"]["C1"].NFC
    assert nfc is not None and nfc.ITSE == 231.6


def test_unknown_controller_key(tmp_path):
    p, text = variant(tmp_path, "    r4: 0.19\n", "    r4: 0.19\n    r5: 0.19\n")
    expect_error(p, line_of(text, "r5:"), "controllers.ANFFC.r5", "unknown key")


def test_wrong_type(tmp_path):
    p, text = variant(tmp_path, "  ANFFC:\n    c1: 3.0", "  ANFFC:\n    c1: three")
    expect_error(p, line_of(text, "c1: three"), "controllers.ANFFC.c1", "expected a number")


def test_unknown_controller(tmp_path):
    p, text = variant(tmp_path, "  CA:\n    k_1_s: 1.0\n", "  PID:\n    k_1_s: 1.0\n")
    # an unknown key is reported at the line where the key itself is written
    expect_error(p, line_of(text, "  PID:"), "controllers.PID", "unknown key")


def test_graph_without_spanning_tree(tmp_path):
    # F1 no longer hears the leader: F1 and F2 have no path from L
    p, text = variant(tmp_path, "    - [0, 1, 0, 1]\n", "    - [0, 1, 0, 0]\n")
    expect_error(p, line_of(text, "    - [0, 1, 0, 0]"), "graph.adjacency",
                 "no spanning tree.*F1, F2 have no path from L")


def test_follower_without_path_in_edge_form(tmp_path):
    old = ("  adjacency:\n    - [0, 1, 0, 1]\n    - [1, 0, 0, 0]\n    - [0, 0, 0, 1]\n"
           "    - [0, 0, 0, 0]\n")
    p, text = variant(tmp_path, old, '  edges: ["F2 -> F1", "L -> F1", "F1 -> F2", "F3 -> F2"]\n')
    expect_error(p, line_of(text, "  edges:"), "graph.edges", "F3 have no path from L")


def test_listening_leader(tmp_path):
    p, text = variant(tmp_path, "    - [0, 0, 0, 0]\n", "    - [0, 0, 1, 0]\n")
    expect_error(p, line_of(text, "    - [0, 1, 0, 1]"), "graph.adjacency",
                 "must only transmit.*F3")


def test_missing_formation_offset(tmp_path):
    p, text = variant(tmp_path, "  F2: {x_m: -0.4, y_m: 0.0}\n", "")
    expect_error(p, line_of(text, "  F1: {x_m: -0.2, y_m: 0.2}"), "formation.F2",
                 "no formation offset for robot 'F2'")


def test_unsafe_expression(tmp_path):
    p, text = variant(tmp_path, '"0.08*cos(0.2*t)"', "\"__import__('os').getcwd()\"")
    expect_error(p, line_of(text, "__import__"), "cases.C2.leader_velocity.y_m_s",
                 "only calls of")


def test_unknown_robust_kind(tmp_path):
    p, text = variant(tmp_path, "robust: {kind: boundary,", "robust: {kind: tanh,")
    expect_error(p, line_of(text, "kind: tanh"), "controllers.ANFFC.robust.kind",
                 "'tanh' is not one of boundary, sgn")


def test_bad_adjacency_row_length(tmp_path):
    p, text = variant(tmp_path, "    - [1, 0, 0, 0]\n", "    - [1, 0, 0]\n")
    expect_error(p, line_of(text, "    - [1, 0, 0]\n"), "graph.adjacency[1]",
                 "expected 4 numbers")


def test_unknown_model_and_uncertainty_robot(tmp_path):
    p, text = variant(tmp_path, "F3: {role: follower, model: epuck1,",
                      "F3: {role: follower, model: epuck9,")
    expect_error(p, line_of(text, "epuck9"), "robots.F3.model", "unknown robot model 'epuck9'")
    p, text = variant(tmp_path, "  robots: [F1, F2, F3, L]\n", "  robots: [F1, F4]\n")
    expect_error(p, line_of(text, "[F1, F4]"), "uncertainty.robots[1]", "'F4' is not a robot")


def test_wrong_role_and_paper_case(tmp_path):
    p, text = variant(tmp_path, "L:  {role: leader,", "L:  {role: follower,")
    expect_error(p, line_of(text, "  leader: L"), "graph.leader", "expected 'leader'")
    p, text = variant(tmp_path, "  table2:\n    C1:", "  table2:\n    C9:")
    expect_error(p, line_of(text, "    C9:"), "paper.table2.C9", "unknown case 'C9'")


# every section's errors: (edit, the line's needle, field, message) -------------------------------
_BLOCK_ADJ = ("  adjacency:\n    - [0, 1, 0, 1]\n    - [1, 0, 0, 0]\n    - [0, 0, 0, 1]\n"
              "    - [0, 0, 0, 0]\n")
SECTION_ERRORS = [
    # robots: the initial head point
    ("initial: {x_m: 0.0, y_m: 1.1, theta_rad: 0.0}", "initial: {x_m: 0.0, y_m: 1.1, phi: 0.0}",
     "phi: 0.0", "robots.F1.initial.phi", "unknown key 'phi' .the initial head point is x_m"),
    ("initial: {x_m: 0.0, y_m: 1.1, theta_rad: 0.0}", "initial: {x_m: 0.0, theta_rad: 0.0}",
     "initial: {x_m: 0.0, theta_rad", "robots.F1.initial.y_m", "missing required field"),
    # graph
    ("followers: [F1, F2, F3]", "followers: [F1, F2, F2]", "followers: [F1",
     "graph.followers[2]", "'F2' is listed twice"),
    ("followers: [F1, F2, F3]", "followers: [F1, L, F3]", "followers: [F1",
     "graph.followers[1]", "'L' is listed twice"),
    ("followers: [F1, F2, F3]", "followers: [F1, F2]", "followers: [F1", "graph.followers",
     "robot 'F3' is neither the leader nor a follower"),
    ("F3: {role: follower,", "F3: {role: leader,", "followers: [F1", "graph.followers",
     "robot 'F3' has role 'leader', expected 'follower'"),
    ("  adjacency:\n", '  edges: ["F2 -> F1"]\n  adjacency:\n', "  edges:", "graph.edges",
     "give exactly one of 'adjacency'"),
    (_BLOCK_ADJ, '  edges: ["F2 -> F1", "L to F1"]\n', "  edges:", "graph.edges[1]",
     "an edge is 'SENDER -> RECEIVER'"),
    # formation
    ("  L:  {x_m: 0.0, y_m: 0.0}\n", "  L:  {x_m: 0.0, y_m: 0.0}\n  F9: {x_m: 0.0, y_m: 0.0}\n",
     "  F9:", "formation.F9", r"'F9' is not a robot of the graph \(F1, F2, F3, L\)"),
    ("  F3: {x_m: -0.2, y_m: -0.2}", "  F3: {x_m: -0.2}", "  F3: {x_m: -0.2}",
     "formation.F3.y_m", "missing required field"),
    # controllers
    ("    k_1_s: 1.0", "    k_1_s: 0", "k_1_s: 0", "controllers.CA.k_1_s", "must be > 0, got 0"),
    ("    centres: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]",
     "    centres: [-1.0, -0.67, 0.33, 0.67, 1.0]", "    centres:", "controllers.NFC.centres",
     "expected 6 numbers, got 5"),
    ("    centres: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]",
     "    centres: [-1.0, -0.33, -0.67, 0.33, 0.67, 1.0]", "    centres:",
     "controllers.NFC.centres", "centres must increase"),
    ("    sigmas: 0.5", "    sigmas: -0.5", "    sigmas:", "controllers.NFC.sigmas",
     "every value must be > 0"),
    ("    law: direct", "    law: eq35", "    law: eq35", "controllers.NFC.law",
     "'eq35' is not one of direct, eq21"),
    ("robust: {kind: boundary, boundary_width: 0.05}", "robust: {kind: boundary}",
     "robust: {kind: boundary}", "controllers.ANFFC.robust.boundary_width",
     "missing required field"),
    ("    coupling: solve", "    coupling: central", "coupling: central",
     "controllers.ANFFC.coupling", "'central' is not one of previous, solve"),
    ("    r1: 0.03", "    r1: -0.03", "r1: -0.03", "controllers.ANFFC.r1", "must be >= 0"),
    # agents
    ("agents:\n  saturation: scale", "agents:\n  saturation: wrap", "saturation: wrap",
     "agents.saturation", "'wrap' is not one of clip, none, scale"),
    ("  anti_windup: true\n\n", "  anti_windup: 1\n\n", "  anti_windup: 1",
     "agents.anti_windup", "expected true or false, got a number"),
    ("  anti_windup: true\n\n", "  anti_wind_up: true\n\n", "  anti_wind_up:",
     "agents.anti_wind_up", r"unknown key \(did you mean 'anti_windup'\?\)"),
    # cases
    ("  C1:\n    description", "  C-1:\n    description", "    description: constant",
     "cases.C-1", "case names must be identifiers"),
    ('leader_velocity: {x_m_s: "0.1", y_m_s: "0.04"}', 'leader_velocity: {x_m_s: "0.1"}',
     'leader_velocity: {x_m_s: "0.1"}', "cases.C1.leader_velocity.y_m_s",
     "missing required field"),
    ('{x_m_s: "0.1", y_m_s: "0.04"}', '{x_m_s: true, y_m_s: "0.04"}', "x_m_s: true",
     "cases.C1.leader_velocity.x_m_s", "got a boolean"),
    # uncertainty
    ("  amplitude_m_s: 0.03", "  amplitude_m_s: -0.03", "amplitude_m_s: -0.03",
     "uncertainty.amplitude_m_s", "must be >= 0"),
    ("  distribution: uniform", "  distribution: gauss", "distribution: gauss",
     "uncertainty.distribution", "'gauss' is not one of uniform"),
    # metrics and plots
    ("  integration: trapezoid", "  integration: simpson", "integration: simpson",
     "metrics.integration", "'simpson' is not one of rectangle, trapezoid"),
    ("  converge_window_s: 1.0", "  converge_window_s: 0", "converge_window_s: 0",
     "metrics.converge_window_s", "must be > 0, got 0"),
    ("  converge_ratio: 0.2", "  converge_ratio: x", "converge_ratio: x",
     "metrics.converge_ratio", "expected a number, got a string"),
    ("  snapshots_s: [0.0, 5.0, 9.9]", "  snapshots_s: 5", "snapshots_s: 5", "plots.snapshots_s",
     "expected a list, got a number"),
    ("  snapshots_s: [0.0, 5.0, 9.9]", "  snapshot_s: [0.0]", "snapshot_s:", "plots.snapshot_s",
     r"unknown key \(did you mean 'snapshots_s'\?\)"),
    # paper
    ("  compare: table2", "  compare: table9", "compare: table9", "paper.compare",
     "'table9' is not one of table2, table3"),
    ("C1: {CA: {ITSE: 47.4,", "C1: {PID: {ITSE: 47.4,", "C1: {PID:", "paper.table2.C1.PID",
     "unknown key"),
    ("C1: {CA: {ITSE: 47.4,", "C1: {CA: {ITSX: 47.4,", "C1: {CA: {ITSX", "paper.table2.C1.CA.ITSX",
     "unknown key"),
    ("C1: {CA: {ITSE: 47.4,", "C1: {CA: {ITSE: -47.4,", "ITSE: -47.4",
     "paper.table2.C1.CA.ITSE", "must be >= 0"),
    ("  table3:\n", "  table4: 5\n  table3:\n", "  table4: 5", "paper.table4",
     "expected a mapping, got a number"),
]


@pytest.mark.parametrize("old,new,needle,field,message", SECTION_ERRORS,
                         ids=[e[3] for e in SECTION_ERRORS])
def test_section_errors(tmp_path, old, new, needle, field, message):
    p, text = variant(tmp_path, old, new)
    expect_error(p, line_of(text, needle), field, message)


def test_no_controller(tmp_path):
    text = EXP.read_text()
    block = text[text.index("controllers:\n"):text.index("\n# How agents")]
    p, text = variant(tmp_path, block, "controllers: {}\n")
    expect_error(p, line_of(text, "controllers: {}"), "controllers",
                 r"expected a mapping of controllers \(CA, NFC, ANFFC\)")


# world and states ---------------------------------------------------------------------------------
def test_world_geometry_initial_head_points_and_uncertainty(exp):
    w = exp.study.build_world(RunSpec("C1", "CA"), np.random.default_rng(5))
    assert set(w.plants) == {"F1", "F2", "F3", "L"}
    f1 = w.plants["F1"]
    assert f1.geometry.max_wheel_rad_s == pytest.approx(2 * np.pi)
    assert f1.head_point() == pytest.approx((0.0, 1.1))
    assert f1.theta_rad == 0.0
    # δ: per robot, uniform within ±0.03, independent of the order robots are stepped in
    w2 = exp.study.build_world(RunSpec("C1", "CA"), np.random.default_rng(5))
    seq1 = {n: [w.plants[n]._disturbance() for _ in range(200)] for n in ("F1", "L")}
    seq2 = {n: [w2.plants[n]._disturbance() for _ in range(200)] for n in ("L", "F1")}
    assert seq1 == seq2
    d = np.array(seq1["F1"])
    assert np.all(np.abs(d) <= 0.03) and d.std() > 0.01 and abs(d.mean()) < 0.005
    assert seq1["F1"] != seq1["L"]
    w3 = exp.study.build_world(RunSpec("C1", "CA"), np.random.default_rng(6))
    assert w3.plants["F1"]._disturbance() != seq1["F1"][0]


def test_state_from_reading_publishes_head_point_and_velocity(exp):
    st = exp.study
    s0 = st.state_from_reading("F1", {"x_m": 0.0, "y_m": 1.0, "theta_rad": np.pi / 2}, None, 0.1)
    assert (s0["xh_m"], s0["yh_m"]) == pytest.approx((0.0, 1.04))
    assert s0["vxh_m_s"] == 0.0
    s1 = st.state_from_reading("F1", {"x_m": 0.01, "y_m": 1.0, "theta_rad": np.pi / 2}, s0, 0.1)
    assert (s1["vxh_m_s"], s1["vyh_m_s"]) == pytest.approx((0.1, 0.0))
    assert s1["vx_m_s"] == pytest.approx(0.1)


def test_agent_wiring(exp):
    agents = {a.robot: a for a in exp.study.agents(RunSpec("C1", "ANFFC"))}
    assert agents["L"].state_inputs == ("L",)
    assert agents["F1"].state_inputs == ("F1", "F2", "L")
    assert agents["F2"].state_inputs == ("F2", "F1")
    assert agents["F3"].state_inputs == ("F3", "L")
    # solve mode: the other members of the follower component, plus the leader's u_n
    assert agents["F1"].aux_inputs == ("F2", "L")
    assert agents["F2"].aux_inputs == ("F1", "L")
    assert agents["F3"].aux_inputs == ("L",)
    ca = {a.robot: a for a in exp.study.agents(RunSpec("C1", "CA"))}
    assert ca["F1"].aux_inputs == ()


def test_missing_aux_falls_back_to_local_row(exp):
    agents = {a.robot: a for a in exp.study.agents(RunSpec("C1", "ANFFC"))}
    w = exp.study.build_world(RunSpec("C1", "ANFFC"), np.random.default_rng(0))
    states = {n: exp.study.state_from_reading(n, p.truth(), None, 0.1)
              for n, p in w.plants.items()}
    f1 = agents["F1"]
    cmd = f1.command(0.0, {n: states[n] for n in f1.state_inputs}, {})
    assert np.isfinite(cmd["wheel_left_rad_s"]) and np.isfinite(cmd["ux_m_s"])
    assert {"ex_m", "ey_m", "S_x", "S_y", "uy_m_s", "wheel_right_rad_s"} <= set(cmd)


def test_solve_mode_equals_central_eq35(exp):
    """The two-phase protocol gives each follower its row of the central solve of eq. 35."""
    from hil.control.formation_p1 import solve_coupled_m_s

    st = exp.study
    agents = {a.robot: a for a in st.agents(RunSpec("C2", "ANFFC"))}
    w = st.build_world(RunSpec("C2", "ANFFC"), np.random.default_rng(0))
    states = {n: st.state_from_reading(n, p.truth(), None, 0.1) for n, p in w.plants.items()}
    t = 0.0
    aux = {n: a.pre(t, {k: states[k] for k in a.state_inputs}) for n, a in agents.items()}
    u_n = np.array([aux["L"]["ux_m_s"], aux["L"]["uy_m_s"]])
    topo = st.topology
    R = np.array([[aux[f]["R0x_m_s"], aux[f]["R0y_m_s"]] for f in topo.followers])
    R = R + 3.0 * topo.b[:, None] * u_n
    U = solve_coupled_m_s(topo.A_ff, topo.b, 3.0, R)
    for i, f in enumerate(topo.followers):
        a = agents[f]
        cmd = a.command(t, {k: states[k] for k in a.state_inputs},
                        {k: aux[k] for k in a.aux_inputs})
        assert (cmd["ux_m_s"], cmd["uy_m_s"]) == pytest.approx(tuple(U[i]), abs=1e-12)


# closed loop ----------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["C1", "C2"])
@pytest.mark.parametrize("index", ["ITSE", "ITAE"])
def test_closed_loop_ordering(closed_loop, case, index):
    results, _ = closed_loop
    v = {r.spec.controller: r.metrics[index] for r in results if r.spec.case == case}
    assert v["ANFFC"] < v["NFC"] < v["CA"], v


#: The checks that FAIL on the e-puck model, each an honest finding (see the experiment file):
#: the adaptation does not beat eq. 21 with fixed parameters, so the ordering also holds for
#: the fixed-parameter law; the wheels saturate; CA's C2 error falls under the convergence
#: ratio; CA and NFC get better, not worse, from C1 to C2.
EXPECTED_FAILING = {
    *(f"{c}: ANFFC beats eq. 21 with fixed parameters (the adaptation improves ITSE and ITAE)"
      for c in ("C1", "C2")),
    *(f"{c}: the ordering fails with ANFFC_fixed in ANFFC's place (negative control)"
      for c in ("C1", "C2")),
    *(f"{c}: wheel commands within the limit (saturated in <= 5% of the periods, every "
      "controller)" for c in ("C1", "C2")),
    "C2: CA formation error does not converge (negative control)",
    "C1 → C2: CA and NFC get worse (ITSE and ITAE; paper §5.A, Table 2)",
}


def test_closed_loop_checks_and_saturation_happened(exp, closed_loop):
    results, _ = closed_loop
    checks = exp.study.checks(results)
    names = [c.name for c in checks]
    assert "C1: ITSE ANFFC < NFC < CA" in names and "C2: ANFFC formation error converges" in names
    assert {c.name for c in checks if not c.passed} == EXPECTED_FAILING, \
        [c.as_dict() for c in checks if not c.passed]
    # the negative controls: ANFFC_fixed is NFC_eq21 through the ANFFC's code
    m = {(r.spec.case, r.spec.controller): r.metrics for r in results}
    for case in ("C1", "C2"):
        assert m[(case, "ANFFC_fixed")]["ITSE"] == pytest.approx(m[(case, "NFC_eq21")]["ITSE"])
        assert m[(case, "ANFFC_fixed")]["adaptation_S_delta_m2_s"] == 0.0
        assert m[(case, "ANFFC")]["adaptation_S_delta_m2_s"] < 0
        assert m[(case, "NFC")]["eq21_residual_m_s"] > 0.01
    # the e-puck limit is active (this is not the unlimited paper geometry)
    assert max(r.metrics["saturated_fraction"] for r in results) > 0.05


def test_closed_loop_is_deterministic(exp, closed_loop):
    results, data = closed_loop
    again = run_direct(exp, RunSpec("C2", "ANFFC"))
    first = next(d for d in data if d.spec == RunSpec("C2", "ANFFC"))
    for n in first.states:
        np.testing.assert_array_equal(again.states[n]["xh_m"], first.states[n]["xh_m"])
    m = exp.study.metrics(again)
    assert m == next(r.metrics for r in results if r.spec == RunSpec("C2", "ANFFC"))


def test_metrics_without_head_columns_and_plots(exp, closed_loop, tmp_path):
    _, data = closed_loop
    d = data[2]
    stripped = RunData(d.spec, {n: {k: v for k, v in tab.items() if k not in ("xh_m", "yh_m")}
                                for n, tab in d.states.items()}, {})
    m1, m2 = exp.study.metrics(d), exp.study.metrics(stripped)
    assert m1["ITSE"] == pytest.approx(m2["ITSE"]) and "saturated_fraction" not in m2
    paths = exp.study.plots([x for x in data if x.spec.case == "C1"], tmp_path)
    assert len(paths) == 2 and all(p.stat().st_size > 10_000 for p in paths)
