"""The P4 leader-selection study: configuration errors, agents, and `hil run` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from hil.cli import main
from hil.experiment import load_experiment
from hil.studies.base import RunSpec
from tests import config_variants
from tests.config_variants import expect_error, line_of

EXP = Path(__file__).resolve().parent.parent / "experiments" / "p4_leader_selection.yaml"


def variant(tmp_path: Path, old: str, new: str) -> tuple[Path, str]:
    return config_variants.variant(EXP, tmp_path, old, new, "p4_leader_variant.yaml")


@pytest.fixture(scope="module")
def exp():
    return load_experiment(EXP)


# configuration ----------------------------------------------------------------------------------
def test_runs_and_paper_values(exp):
    labels = [r.label for r in exp.study.runs()]
    assert labels == ["case1-fis1", "case1-fis2", "case1-fis3", "case1-heuristic",
                      "case2-fis1", "case2-fis2", "case2-fis3", "case2-heuristic",
                      "case3-fis1", "case3-fis2", "case3-fis3", "case3-heuristic",
                      "case4-fis2", "case4-fis3", "case4-heuristic", "case5-fis3",
                      "case5-heuristic"]
    assert exp.study.paper_values(RunSpec("case3", "heuristic")) == {}
    assert exp.study.paper_values(RunSpec("case3", "fis3")) == {"pick": 2.0, "tie": 1.0}
    assert exp.study.paper_values(RunSpec("case4", "fis3")) == {"pick": 1.0, "tie": 0.0}
    assert exp.study.paper_values(RunSpec("case4", "fis1")) == {}


def test_rule_with_unknown_set(tmp_path):
    p, text = variant(tmp_path, "      - [NM, Med]\n", "      - [NX, Med]\n")
    expect_error(p, line_of(text, "[NX, Med]"), "fis.fis1.rules[1]", "no set 'NX'")


def test_rule_of_wrong_length(tmp_path):
    p, text = variant(tmp_path, '      - ["-", "-", Low, Medium]\n', '      - ["-", Low, Medium]\n')
    expect_error(p, line_of(text, '["-", Low, Medium]'), "fis.fis3.rules[9]", "expected 4 names")


def test_decreasing_break_points(tmp_path):
    p, text = variant(tmp_path, "NS: [tri, -100, -50, 0]", "NS: [tri, -100, 50, 0]")
    expect_error(p, line_of(text, "NS: [tri, -100, 50, 0]"), "fis.fis1.inputs.alpha_deg.sets.NS",
                 "must not decrease")


def test_unknown_input_and_mf_kind(tmp_path):
    p, text = variant(tmp_path, "      d_parn:\n", "      d_paran:\n")
    expect_error(p, line_of(text, "d_paran:"), "fis.fis3.inputs.d_paran",
                 "unknown key .did you mean .d_parn.")
    p, text = variant(tmp_path, "Low: [tri, -2, 0, 2]", "Low: [bell, -2, 0, 2]")
    expect_error(p, line_of(text, "[bell"), "fis.fis3.inputs.d_parn.sets.Low[0]",
                 "'bell' is not one of")


def test_paper_and_case_errors(tmp_path):
    p, text = variant(tmp_path, "case4: V1, case5: V2}", "case4: V4, case5: V2}")
    expect_error(p, line_of(text, "case4: V4"), "paper.fis3.case4", "'V4' is not a vehicle")
    p, text = variant(tmp_path, "fis1: {case1: V2,", "fis1: {case7: V2,")
    expect_error(p, line_of(text, "case7: V2"), "paper.fis1.case7", "unknown case 'case7'")
    p, text = variant(tmp_path, "V3: {x_m: -300, y_m: 400, vx_m_s: 5, vy_m_s: 0}",
                      "V3: {x_m: -300, y_m: 400, vx_m_s: 0, vy_m_s: 0}")
    expect_error(p, line_of(text, "x_m: -300"), "cases.case5.vehicles.V3.vx_m_s", "at rest")


def test_selection_and_robot_errors(tmp_path):
    p, text = variant(tmp_path, "  decide_at: initial\n", "  decide_at: middle\n")
    expect_error(p, line_of(text, "decide_at: middle"), "selection.decide_at",
                 "'middle' is not one of final, initial")
    p, text = variant(tmp_path, "V2: {role: vehicle, model: vehicle, initial: {}}",
                      "V2: {role: vehicle, model: vehicle, initial: {x_m: 1}}")
    expect_error(p, line_of(text, "initial: {x_m: 1}"), "robots.V2.initial", "leave empty")
    p, text = variant(tmp_path, "V1: {x_m: 100, y_m: 0, vx_m_s: 5, vy_m_s: 5}",
                      "V1: {x_m: 100, y_m: 0, vx_m_s: 5, vz_m_s: 5}")
    expect_error(p, line_of(text, "vz_m_s"), "cases.case1.vehicles.V1.vz_m_s", "unknown key")


def test_vehicle_fis_and_missing_vehicle_errors(tmp_path):
    p, text = variant(tmp_path, "  k_m_s_per_deg: 0.05\n", "  k_m_s_per_deg: 0\n")
    expect_error(p, line_of(text, "k_m_s_per_deg: 0"), "vehicle.k_m_s_per_deg",
                 "must be > 0, got 0")
    p, text = variant(tmp_path, "fis1: {case1: V2,", "fis9: {case1: V2,")
    expect_error(p, line_of(text, "fis9: {"), "paper.fis9", "unknown FIS 'fis9'")
    p, text = variant(tmp_path, "    defuzz: mom\n", "    defuzz: mode\n")
    expect_error(p, line_of(text, "defuzz: mode"), "fis.fis1.defuzz", "'mode' is not one of")
    p, text = variant(tmp_path, "      V3: {x_m: 0, y_m: 200, vx_m_s: 5, vy_m_s: 5}\n", "")
    expect_error(p, line_of(text, "      V1: {x_m: 100, y_m: 0, vx_m_s: 5"),
                 "cases.case1.vehicles.V3", "missing required field")


def test_one_vehicle_is_not_a_selection(tmp_path):
    doc = yaml.safe_load(EXP.read_text())
    doc["robots"] = {"V1": doc["robots"]["V1"]}
    for case in doc["cases"].values():
        case["vehicles"] = {"V1": case["vehicles"]["V1"]}
    doc["paper"] = {}
    p = tmp_path / "one.yaml"
    text = yaml.safe_dump(doc, sort_keys=False)  # the rules follow the inputs' order
    p.write_text(text)
    # raised from configure (the robots are the runner's section), placed at the robots
    expect_error(p, line_of(text, "  V1:\n"), "robots",
                 "leader selection needs at least two vehicles")


# agents ---------------------------------------------------------------------------------------
def test_agents_hear_everyone_and_vote(exp):
    st = exp.study
    spec = RunSpec("case3", "fis3")
    agents = st.agents(spec)
    assert [a.state_inputs for a in agents] == [("V1", "V2", "V3"), ("V2", "V1", "V3"),
                                                ("V3", "V1", "V2")]
    world = st.build_world(spec, np.random.default_rng(0))
    states = {n: st.state_from_reading(n, p.truth(), None, 0.5) for n, p in world.plants.items()}
    votes = [a.command(0.0, {n: states[n] for n in a.state_inputs}, {}) for a in agents]
    assert all(v["pick"] == 2.0 and v["tie"] == 1.0 for v in votes)
    assert votes[2]["tied_V3"] == 1.0 and votes[0]["tied_V1"] == 0.0
    # every vehicle is commanded along the 45° line at its own speed
    assert votes[1]["vx_cmd_m_s"] == pytest.approx(5 / np.sqrt(2))
    assert votes[1]["vy_cmd_m_s"] == pytest.approx(5 / np.sqrt(2))
    # a vehicle not heard from yet: no vote, but still a motion command
    fresh = st.agents(spec)[0]
    cmd = fresh.command(0.0, {"V1": states["V1"]}, {})
    assert "pick" not in cmd and "vx_cmd_m_s" in cmd


# end to end --------------------------------------------------------------------------------------
def _run(tmp_path: Path, name: str, *extra: str) -> tuple[int, dict, Path]:
    out = tmp_path / name
    rc = main(["run", str(EXP), "--out", str(out), "--no-progress", *extra])
    return rc, json.loads((out / "summary.json").read_text()), out


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("p4ls"), "a")


def test_hil_run_reproduces_the_published_picks(summary):
    rc, s, out = summary
    assert s["status"] == "completed"
    checks = {c["name"]: c["passed"] for c in s["checks"]}
    assert len(checks) == 15
    failed = [n for n, ok in checks.items() if not ok]
    # with the figure-read sets two published picks are not reproduced (test_leader_selection):
    # 2-input case 4 and 3-input case 2 (a V2/V3 tie within 0.0015)
    assert failed == ["case2 fis3: picks V3", "case4 fis2: picks V2"], failed
    assert checks["the FIS reproduce >= 10 published picks"]
    name = ("negative control heuristic (smallest |α|, then furthest along): < 10 published "
            "picks")
    assert checks[name]
    detail = {c["name"]: c["detail"] for c in s["checks"]}
    assert detail[name].startswith("7/12") and detail[
        "the FIS reproduce >= 10 published picks"].startswith("10/12")
    margins = {f"{r['case']}-{r['controller']}": r["metrics"]["margin"] for r in s["runs"]}
    assert margins["case1-fis1"] == pytest.approx(0.5) and margins["case3-fis3"] < 0.01
    assert checks["case3 fis3: picks tie V2/V3"]
    assert checks["every agent votes the same leader at every tick"]
    assert rc == 1   # `hil run` exits 1 when a paper check fails
    for fis in ("fis1", "fis2", "fis3"):
        assert (out / f"leader_selection_{fis}.png").stat().st_size > 10_000
    # the vote crossed the bus: every agent's commands hold every vehicle's LC
    header = (out / "case3-fis3" / "commands.csv").read_text().splitlines()[0].split(",")
    assert {"lc_V1", "lc_V2", "lc_V3", "pick", "tie", "vx_cmd_m_s"} <= set(header)

def test_hil_run_is_deterministic(summary, tmp_path):
    _, first, _ = summary
    _, again, _ = _run(tmp_path, "b", "--no-plots")
    assert [r.get("metrics") for r in again["runs"]] == [r.get("metrics") for r in first["runs"]]


def test_votes_use_what_the_bus_delivered(summary, tmp_path):
    """With a 0.5 s link delay each agent sees the others one tick late: same first vote,
    different capabilities afterwards (its own state is fresh, the others' are not)."""
    _, _, out = summary
    p, _ = variant(tmp_path, "seed: 4\n", "seed: 4\nbus: {links: {default: {delay_s: 0.5}}}\n")
    out_d = tmp_path / "delay"
    main(["run", str(p), "--out", str(out_d), "--no-progress", "--no-plots"])

    def lc_rows(folder: Path) -> list[list[str]]:
        lines = (folder / "case3-fis2" / "commands.csv").read_text().splitlines()
        head = lines[0].split(",")
        cols = [head.index(c) for c in ("tick", "robot", "lc_V1", "lc_V2", "lc_V3")]
        return [[row.split(",")[c] for c in cols] for row in lines[1:]]

    fresh, late = lc_rows(out), lc_rows(out_d)
    assert [r for r in fresh if r[0] == "0"] == [r for r in late if r[0] == "0"]
    assert [r for r in fresh if r[0] == "1"] != [r for r in late if r[0] == "1"]


def test_metrics_skip_ticks_without_a_vote(exp):
    from hil.studies.base import RunData

    nan = float("nan")
    cols = {"pick": np.array([nan, 3.0, 2.0]), "tie": np.array([nan, 0.0, 0.0])}
    for v in ("V1", "V2", "V3"):
        cols[f"lc_{v}"] = np.array([nan, 0.1, 0.2])
        cols[f"tied_{v}"] = np.array([nan, float(v == "V3"), float(v == "V2")])
    data = RunData(RunSpec("case2", "fis1"), {}, {v: cols for v in ("V1", "V2", "V3")})
    m = exp.study.metrics(data)
    assert m["pick"] == 3.0 and m["tied_V3"] == 1.0 and m["agree"] == 1.0
    assert m["pick_final"] == 2.0 and m["pick_changes"] == 1.0
    assert np.isnan(exp.study.metrics(RunData(RunSpec("case2", "fis1"), {}, {}))["pick"])


def test_family_picks_equal_the_runner_and_the_distribution(exp, summary):
    """family.fis_picks (no runner) gives the runner's first-tick votes; the seeded family's
    hits over a small sample stay within what the benchmark reports (8-11 of 12)."""
    from hil.studies.p4_leader_selection.family import family_hits, fis_picks, heuristic_picks

    st = exp.study
    args = (st.cases, st.vehicles, st.paper, st.options.line_of_travel_rad)
    picks = fis_picks(st.fis_specs, *args, st.options.tie_tol)
    runs = {(r["case"], r["controller"]): r["metrics"] for r in summary[1]["runs"]}
    for p in picks:
        m = runs[(p.case, p.fis)]
        assert p.ours == tuple(i + 1 for i, v in enumerate(st.vehicles) if m[f"tied_{v}"] > 0)
        assert p.margin == pytest.approx(m["margin"], abs=1e-12)
    assert sum(p.hit for p in picks) == 10
    assert sum(p.hit for p in heuristic_picks(*args)) == 7
    hits = family_hits(st.fis_specs, *args, st.options.tie_tol, 20, seed=0)
    assert hits.min() >= 6 and hits.max() <= 11 and len(set(hits.tolist())) > 1


def test_the_tuned_alternative_scores_11(tmp_path):
    from hil.studies.p4_leader_selection.family import fis_picks

    st = load_experiment(EXP.parent / "p4_leader_selection_tuned.yaml").study
    picks = fis_picks(st.fis_specs, st.cases, st.vehicles, st.paper,
                      st.options.line_of_travel_rad, st.options.tie_tol)
    assert [(p.fis, p.case) for p in picks if not p.hit] == [("fis2", "case4")]
