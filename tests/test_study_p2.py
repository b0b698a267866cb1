"""The P2 study: configuration errors, the delay delivered by the bus, and both experiment files
end to end (runner, Zenoh bus, recorder, checks, plots)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from hil.studies.base import RunSpec
from tests import config_variants
from tests.config_variants import expect_error, line_of

ROOT = Path(__file__).resolve().parent.parent
EXP3 = ROOT / "experiments" / "p2_three_robots.yaml"
EXP4 = ROOT / "experiments" / "p2_four_robots.yaml"
TAU_TICKS = 10          # τ = 1 s at period 0.1 s


def variant(tmp_path: Path, old: str, new: str, name: str = "p2_variant.yaml") -> tuple[Path, str]:
    return config_variants.variant(EXP3, tmp_path, old, new, name)


# configuration ----------------------------------------------------------------------------------


def test_runs_cases_and_matrices():
    exp = load_experiment(EXP3)
    assert [r.label for r in exp.study.runs()] == ["closed_chain-delayed_consensus",
                                                   "open_chain-delayed_consensus"]
    assert exp.study.paper_values(RunSpec("closed_chain", "delayed_consensus")) == {}
    open_chain = exp.study.cases["open_chain"]
    assert open_chain.neighbours == {"R1": ("R2", "R3"), "R2": ("R1",), "R3": ("R1",)}
    np.testing.assert_allclose(open_chain.K_ii["R2"], [-3.5431, -4.4995])
    np.testing.assert_allclose(open_chain.K_ii["R1"], [-0.3244, -1.2224])
    np.testing.assert_allclose(open_chain.K_ij[("R2", "R1")], [-0.0094, -0.1083])
    np.testing.assert_allclose(open_chain.K_ij[("R1", "R2")], [-0.7463, -0.3176])
    assert exp.study.tau_s == 1.0
    exp4 = load_experiment(EXP4)
    ring = exp4.study.cases["closed_chain"]
    assert ring.neighbours["R1"] == ("R2", "R4") and ring.neighbours["R3"] == ("R2", "R4")
    chain = exp4.study.cases["open_chain"]
    np.testing.assert_allclose(chain.K_ij[("R2", "R3")], [-0.2408, -0.2004])
    np.testing.assert_allclose(chain.K_ii["R4"], [-0.3254, -1.4235])


def test_unknown_key(tmp_path):
    p, text = variant(tmp_path, "fresh_samples_only: true}",
                      "fresh_samples_only: true, strength: 2}")
    expect_error(p, line_of(text, "strength"),
                 "controllers.delayed_consensus.collision_avoidance.strength", "unknown key")


def test_wrong_type_in_gain(tmp_path):
    p, text = variant(tmp_path, "  K_ii: [-0.3244, -1.2224]", "  K_ii: [-0.3244, fast]")
    expect_error(p, line_of(text, "K_ii: [-0.3244, fast]"), "model.K_ii[1]",
                 "expected a number")


def test_gain_of_wrong_length(tmp_path):
    p, text = variant(tmp_path, "  K_ij: [-0.7463, -0.3176]", "  K_ij: [-0.7463]")
    expect_error(p, line_of(text, "K_ij: [-0.7463]"), "model.K_ij", "expected 2 numbers, got 1")


def test_link_to_unknown_robot(tmp_path):
    p, text = variant(tmp_path, '"R1-R3", "R2-R3"]', '"R1-R3", "R2-R9"]')
    expect_error(p, line_of(text, '"R2-R9"'), "cases.closed_chain.links[2]",
                 "got 'R2-R9'")


def test_delay_not_a_whole_number_of_periods(tmp_path):
    p, text = variant(tmp_path, "default: {delay_s: 1.0}", "default: {delay_s: 1.05}")
    expect_error(p, line_of(text, "delay_s: 1.05"), "bus.links.default.delay_s",
                 "not a whole number of periods")


def test_bad_link_gain_name(tmp_path):
    p, text = variant(tmp_path, '"R2<-R1": [-0.0094', '"R2<R1": [-0.0094')
    expect_error(p, line_of(text, '"R2<R1"'), "cases.open_chain.K_ij.R2<R1", "'Ri<-Rj'")


def test_missing_reference_line(tmp_path):
    p, text = variant(tmp_path, "    R3: {slope: 1.0, intercept_m: -0.2}   # y = x − 0.2\n", "")
    expect_error(p, line_of(text, "    R1: {slope"), "references.lines.R3", "no reference line")


def test_safety_distance_beyond_influence(tmp_path):
    p, text = variant(tmp_path, "safety_distance_m: 0.1,", "safety_distance_m: 0.2,")
    expect_error(p, line_of(text, "safety_distance_m: 0.2"),
                 "controllers.delayed_consensus.collision_avoidance.safety_distance_m",
                 "must be below influence_m")


def test_wrong_model(tmp_path):
    p, text = variant(tmp_path, "R1: {role: agent, model: linear",
                      "R1: {role: agent, model: epuck1")
    expect_error(p, line_of(text, "model: epuck1"), "robots.R1.model", "not a P2 model")


# the delay comes from the bus ---------------------------------------------------------------------
def _run(path: Path, out: Path) -> dict:
    return Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()


def _commands(folder: Path, robot: str) -> list[dict[str, str]]:
    with (folder / "commands.csv").open() as fh:
        return [r for r in csv.DictReader(fh) if r["robot"] == robot]


@pytest.fixture(scope="module")
def delayed_and_undelayed(tmp_path_factory):
    base = tmp_path_factory.mktemp("p2")
    zero = base / "p2_no_delay.yaml"
    zero.write_text(EXP3.read_text().replace("default: {delay_s: 1.0}", "default: {delay_s: 0.0}"))
    return base, _run(EXP3, base / "tau1"), _run(zero, base / "tau0")


def test_neighbour_tick_seen_is_k_minus_tau(delayed_and_undelayed):
    base, _, _ = delayed_and_undelayed
    for robot, nbrs in (("R1", ("R2", "R3")), ("R2", ("R1", "R3"))):
        rows = _commands(base / "tau1" / "closed_chain-delayed_consensus", robot)
        assert len(rows) == 400
        for r in rows:
            k = int(r["tick"])
            for n in nbrs:
                # before the first delayed sample is due the bus holds the first one (tick 0)
                assert int(float(r[f"tick_{n}"])) == max(k - TAU_TICKS, 0), (robot, n, k)
                assert float(r[f"age_{n}_s"]) == pytest.approx(min(float(r["t"]), 1.0))
    # the own state is never delayed: R1's command at tick k uses R1's state of tick k
    rows = _commands(base / "tau0" / "closed_chain-delayed_consensus", "R1")
    assert all(int(float(r["tick_R2"])) == int(r["tick"]) for r in rows)


def test_delay_changes_the_result(delayed_and_undelayed):
    base, tau1, tau0 = delayed_and_undelayed
    m1 = {r["case"]: r["metrics"] for r in tau1["runs"]}
    m0 = {r["case"]: r["metrics"] for r in tau0["runs"]}
    for case in ("closed_chain", "open_chain"):
        assert m1[case]["neighbour_age_max_s"] == pytest.approx(1.0)
        assert m0[case]["neighbour_age_max_s"] == 0.0
        assert m1[case]["time_to_consensus_s"] != m0[case]["time_to_consensus_s"]
    a = (base / "tau1" / "closed_chain-delayed_consensus" / "states.csv").read_text()
    b = (base / "tau0" / "closed_chain-delayed_consensus" / "states.csv").read_text()
    assert a != b


def test_every_case_converges_above_the_safety_distance(delayed_and_undelayed):
    _, tau1, _ = delayed_and_undelayed
    assert tau1["status"] == "completed"
    for run in tau1["runs"]:
        m = run["metrics"]
        assert m["consensus_reached"] == 1.0 and m["final_error_m"] < 0.01
        assert 0 < m["time_to_consensus_s"] < 40
        assert m["min_distance_m"] > 0.1
        assert m["velocity_spread_final_m_s"] < 0.01
    assert all(c["passed"] for c in tau1["checks"]), tau1["checks"]


# end to end -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("p2cli")
    codes = {name: main(["run", str(path), "--backend", "sim", "--out", str(base / name),
                         "--no-progress"])
             for name, path in (("three", EXP3), ("four", EXP4))}
    return base, codes


def test_cli_runs_both_files_and_every_check_passes(cli_runs):
    base, codes = cli_runs
    assert codes == {"three": 0, "four": 0}
    for name, cases in (("three", {"closed_chain", "open_chain"}),
                        ("four", {"full_closed_chain", "closed_chain", "open_chain"})):
        summary = json.loads((base / name / "summary.json").read_text())
        assert summary["status"] == "completed"
        assert {r["case"] for r in summary["runs"]} == cases
        assert all(c["passed"] for c in summary["checks"]), summary["checks"]
        names = " ".join(c["name"] for c in summary["checks"])
        assert "consensus" in names and "safety distance" in names and "collision" in names
        assert len(list((base / name).glob("p2_*.png"))) == len(cases)


def test_same_seed_same_tables(cli_runs, delayed_and_undelayed):
    cli_base, _ = cli_runs
    run_base, _, _ = delayed_and_undelayed
    for label in ("closed_chain-delayed_consensus", "open_chain-delayed_consensus"):
        for table in ("states.csv", "commands.csv"):
            assert (cli_base / "three" / label / table).read_bytes() == \
                (run_base / "tau1" / label / table).read_bytes()
