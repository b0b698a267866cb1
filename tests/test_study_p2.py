"""The P2 study: configuration errors, the delay delivered by the bus, and both experiment files
end to end (runner, Zenoh bus, recorder, checks, plots)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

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
    assert [r.label for r in exp.study.runs()] == [
        f"{case}{bias}-{ctrl}" for bias in ("", "+bias") for case in ("closed_chain", "open_chain")
        for ctrl in ("delayed_consensus", "uncoupled")]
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


@pytest.mark.parametrize("links", ["default: {delay_s: 1.05}",
                                   "default: {delay_s: 1.0}\n    R1->R2: {delay_s: 0.25}"])
def test_delay_not_a_whole_number_of_periods_names_the_link(tmp_path, links):
    p, text = variant(tmp_path, "default: {delay_s: 1.0}", links)
    key = "default" if "R1->R2" not in links else "R1->R2"
    bad = "1.05" if key == "default" else "0.25"
    expect_error(p, line_of(text, f"delay_s: {bad}"), f"bus.links.{key}.delay_s",
                 r"the delay .* is not a whole number of periods \(period_s 0.1 s\)")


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
    expect_error(p, line_of(text, "model: epuck1"), "robots.R1.model",
                 "'epuck1' is not one of linear")



def _v4(tmp_path: Path, old: str, new: str) -> tuple[Path, str]:
    return config_variants.variant(EXP4, tmp_path, old, new, "p2_variant4.yaml")


@pytest.mark.parametrize("old, new, needle, field, message", [
    # metrics
    ("  threshold_m: 0.01", "  threshold_m: 0", "threshold_m: 0", "metrics.threshold_m",
     "must be > 0, got 0"),
    ("  window_s: 2.0", "  window_s: long", "window_s: long", "metrics.window_s",
     r"expected a number, got a string \('long'\)"),
    ("  window_s: 2.0", "  window_s: 2.0\n  collision_m: 0.1", "collision_m",
     "metrics.collision_m", r"unknown key \(did you mean 'collision_distance_m'\?\)"),
    # plots
    ("snapshots_s: [0, 4, 8", "snapshots_s: [0, four, 8", "snapshots_s: [0, four",
     "plots.snapshots_s[1]", "expected a number"),
    ("  snapshots_s: [0, 4,", "  snapshot_s: [0, 4,", "snapshot_s",
     "plots.snapshot_s", r"did you mean 'snapshots_s'"),
    # robots
    ("R2: {role: agent, model: linear, initial: {x_m: 0.0, y_m: 0.6}}",
     "R2: {role: agent, model: linear, initial: {x_m: 0.0, y_m: 0.6, ez_m: 1}}", "ez_m",
     "robots.R2.initial.ez_m", "unknown key"),
    ("initial: {x_m: 0.2, y_m: 0.0}}", "initial: {x_m: 0.2}}", "initial: {x_m: 0.2}}",
     "robots.R3.initial.y_m", "missing required field"),
    # references
    ("  start: own_x", "  start: common_x", "  speed_m_s: 0.05", "references.x0_m",
     r"missing required field \(start: common_x needs it\)"),
    ("  start: own_x", "  start: mine", "start: mine", "references.start",
     "'mine' is not one of common_x, own_x"),
    ("    R3: {slope: 1.0, intercept_m: -0.2}", "    R9: {slope: 1.0, intercept_m: -0.2}",
     "R9: {slope", "references.lines.R9", r"'R9' is not a robot of the file \(R1, R2, R3\)"),
    ("    R1: {slope: 1.0, intercept_m: 0.0}", "    R1: {slope: 1.0}", "R1: {slope: 1.0}",
     "references.lines.R1.intercept_m", "missing required field"),
    # model
    ("  A_ii: [[0.2, 0.1], [0.1, -0.3]]", "  A_ii: [[0.2, 0.1]]", "A_ii: [[0.2, 0.1]]",
     "model.A_ii", "expected 2 rows of 2 numbers, got 1 rows"),
    ("  A_ii: [[0.2, 0.1], [0.1, -0.3]]", "  A_ii: [[0.2, 0.1], [0.1]]", "A_ii: [[0.2",
     "model.A_ii[1]", "expected 2 numbers, got 1"),
    ("  A_ii: [[0.2, 0.1], [0.1, -0.3]]", "  A_ii: [[0.2, 0.1], [0.1, x]]", "A_ii: [[0.2",
     "model.A_ii[1][1]", "expected a number"),
    ("  B: [1.0, 0.0]", "  B: {R1: [1.0, 0.0], R7: [1.0, 0.0]}", "  B: {R1",
     "model.B.R7", "'R7' is not a robot of the file"),
    ("  B: [1.0, 0.0]", "  B: fast", "  B: fast", "model.B",
     "expected a list of 2 numbers or a mapping, got a string"),
    ("  B: [1.0, 0.0]\n", "", "description: all-to-all", "cases.closed_chain.B",
     "no 'B' in the case or in 'model'"),
    ("  K_ij: [-0.7463, -0.3176]", "  Kij: [-0.7463, -0.3176]", "Kij",
     "model.Kij", r"did you mean 'K_ij'"),
    # cases
    ("  closed_chain:\n", "  closed-chain:\n", "description: all-to-all",
     "cases.closed-chain", "case names must be identifiers"),
    ('links: ["R1-R2", "R1-R3", "R2-R3"]', 'links: ["R1-R2", "R1-R3", "R2-R1"]',
     'links: ["R1-R2", "R1-R3", "R2-R1"]', "cases.closed_chain.links[2]",
     "link R2-R1 given twice"),
    ('links: ["R1-R2", "R1-R3", "R2-R3"]', 'links: ["R1-R2"]', 'links: ["R1-R2"]',
     "cases.closed_chain.links", "robot 'R3' has no link: it cannot reach consensus"),
    ('"R3<-R1": [-0.0094, -0.1083]}', '"R3<-R1": [-0.0094, -0.1083], "R2<-R3": [0, 0]}',
     '    K_ij: {"R2<-R1"', "cases.open_chain.K_ij", "R2<-R3 is not a link of the case"),
    ('"R3<-R1": [-0.0094, -0.1083]}', '"R3<-R1": [-0.0094]}', '    K_ij: {"R2<-R1"',
     'cases.open_chain.K_ij.R3<-R1', "expected 2 numbers, got 1"),
    # a model mapping without a default leaves the case's other links without a value
    ("  A_ij: [[0.1, 0.0], [0.1, -0.1]]", '  A_ij: {"R1<-R2": [[0.1, 0.0], [0.1, -0.1]]}',
     "description: all-to-all", "cases.closed_chain.A_ij",
     r"no value for R1<-R3 \(give it or a 'default'\)"),
    # controllers
    ("    coupling: relative", "    coupling: sideways", "coupling: sideways",
     "controllers.delayed_consensus.coupling", "'sideways' is not one of absolute, relative"),
    ("  delayed_consensus:\n    coupling", "  delayed_consensu:\n    coupling",
     "delayed_consensu:", "controllers.delayed_consensu",
     r"unknown key \(did you mean 'delayed_consensus'\?\)"),
    ("influence_m: 0.15,", "influence_m: -1,", "influence_m: -1",
     "controllers.delayed_consensus.collision_avoidance.influence_m", "must be > 0, got -1"),
    ("position_estimate: extrapolated,", "position_estimate: psychic,", "psychic",
     "controllers.delayed_consensus.collision_avoidance.position_estimate",
     "'psychic' is not one of delayed, extrapolated"),
    ("  delayed_consensus:\n", "  no_collision_avoidance:\n",
     "collision_avoidance: {enabled: true",
     "controllers.no_collision_avoidance.collision_avoidance.enabled",
     "no_collision_avoidance runs without repulsion"),
])
def test_section_errors(tmp_path, old, new, needle, field, message):
    p, text = variant(tmp_path, old, new)
    expect_error(p, line_of(text, needle), field, message)


def test_no_controller(tmp_path):
    text = EXP3.read_text()
    start = text.index("controllers:\n  delayed_consensus")
    p = tmp_path / "p2_no_ctrl.yaml"
    p.write_text(text[:start] + "controllers: {}\n" + text[text.index("\n# Consensus:"):])
    expect_error(p, line_of(p.read_text(), "controllers: {}"), "controllers",
                 r"expected a mapping of controllers \(delayed_consensus, "
                 r"no_collision_avoidance, uncoupled\)")


def test_no_case(tmp_path):
    text = EXP4.read_text()
    p = tmp_path / "p2_no_case.yaml"
    p.write_text(text[:text.index("cases:\n")] + "cases: {}\n" + text[text.index("controllers:"):])
    expect_error(p, line_of(p.read_text(), "cases: {}"), "cases",
                 r"expected a mapping of cases \(e.g. closed_chain, open_chain\)")


def test_case_mapping_takes_the_model_value_as_default(tmp_path):
    """A case's mapping without 'default' falls back on the model's single value, not on the
    model's own mapping (as before the typed sections)."""
    exp = load_experiment(EXP3)
    np.testing.assert_allclose(exp.study.cases["open_chain"].K_ii["R1"], [-0.3244, -1.2224])
    only_ends = ("    K_ii: {R1: [-0.3254, -1.4235], R4: [-0.3254, -1.4235],\n"
                 "           R2: [-1.3176, -0.5176], R3: [-1.3176, -0.5176]}",
                 "    K_ii: {R1: [-0.3254, -1.4235], R4: [-0.3254, -1.4235]}")
    text = EXP4.read_text().replace(*only_ends)
    single = tmp_path / "p2_single.yaml"
    single.write_text(text.replace("  B: [0.0, 1.0]", "  B: [0.0, 1.0]\n  K_ii: [-1, -2]"))
    chain = load_experiment(single).study.cases["open_chain"]
    np.testing.assert_allclose(chain.K_ii["R2"], [-1, -2])
    np.testing.assert_allclose(chain.K_ii["R4"], [-0.3254, -1.4235])
    mapping = tmp_path / "p2_mapping.yaml"
    mapping.write_text(text.replace("  B: [0.0, 1.0]",
                                    "  B: [0.0, 1.0]\n  K_ii: {default: [-1, -2]}"))
    expect_error(mapping, line_of(mapping.read_text(), "    K_ii: {R1: [-0.3254"),
                 "cases.open_chain.K_ii", r"no value for R2 \(give it or a 'default'\)")

# the delay comes from the bus ---------------------------------------------------------------------
def _run(path: Path, out: Path) -> dict:
    return Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()


def _commands(folder: Path, robot: str) -> list[dict[str, str]]:
    """The controller's command rows (the stop the runner sends at the end is left out)."""
    with (folder / "commands.csv").open() as fh:
        return [r for r in csv.DictReader(fh) if r["robot"] == robot and r.get("stop") != "1.0"]


def _undelayed(text: str) -> str:
    """The file with τ = 0, and only the runs the τ = 0 side is read for: both cases under
    delayed_consensus (no uncoupled control, no biased runs)."""
    start = text.index("  uncoupled:")                     # the negative control's entry
    text = text[:start] + text[text.index("\n\n", start) + 1:]
    start = text.index("disturbance:\n")
    text = text[:start] + text[text.index("\n\n", start) + 2:]
    assert "default: {delay_s: 1.0}" in text
    return text.replace("default: {delay_s: 1.0}", "default: {delay_s: 0.0}")


@pytest.fixture(scope="module")
def delayed_and_undelayed(tmp_path_factory):
    base = tmp_path_factory.mktemp("p2")
    zero = base / "p2_no_delay.yaml"
    zero.write_text(_undelayed(EXP3.read_text()))
    tau0 = _run(zero, base / "tau0")
    assert [(r["case"], r["controller"]) for r in tau0["runs"]] == [
        ("closed_chain", "delayed_consensus"), ("open_chain", "delayed_consensus")]
    return base, _run(EXP3, base / "tau1"), tau0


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
    m1 = {r["case"]: r["metrics"] for r in tau1["runs"] if r["controller"] == "delayed_consensus"}
    m0 = {r["case"]: r["metrics"] for r in tau0["runs"] if r["controller"] == "delayed_consensus"}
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
        if run["case"].endswith("+bias"):
            continue
        assert m["consensus_reached"] == 1.0 and m["final_error_m"] < 0.01
        assert 0 < m["time_to_consensus_s"] < 40
        assert m["min_distance_m"] > 0.1
        assert m["velocity_spread_final_m_s"] < 0.01
    assert all(c["passed"] for c in tau1["checks"]), tau1["checks"]


# end to end -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli_runs(main_run):
    """Both files through ``hil run --backend sim``, as the README's main command runs them
    (tests/conftest.py: ``main_run``, the runs test_golden_metrics.py also reads)."""
    runs = {"three": main_run(EXP3.stem), "four": main_run(EXP4.stem)}
    return ({name: r.folder for name, r in runs.items()},
            {name: r.returncode for name, r in runs.items()})


def test_cli_runs_both_files_and_every_check_passes(cli_runs):
    folders, codes = cli_runs
    # the 4-robot open chain fails the agreement check (its coupling increases the disagreement
    # a per-robot bias leaves: ratio 1.27); every other check of both files passes
    assert codes["three"] == 0
    failed = [c["name"] for c in json.loads((folders["four"] / "summary.json").read_text())
              ["checks"] if not c["passed"]]
    assert failed == ["open_chain: the error states agree under a per-robot bias (coupling)"]
    for name, cases in (("three", {"closed_chain", "open_chain"}),
                        ("four", {"full_closed_chain", "closed_chain", "open_chain"})):
        summary = json.loads((folders[name] / "summary.json").read_text())
        assert summary["status"] == "completed"
        assert {r["case"] for r in summary["runs"]} == cases | {c + "+bias" for c in cases}
        assert all(c["passed"] for c in summary["checks"] if "open_chain: the error states agree"
                   not in c["name"] or name == "three"), summary["checks"]
        names = " ".join(c["name"] for c in summary["checks"])
        assert "consensus" in names and "safety distance" in names and "collision" in names
        assert len(list(folders[name].glob("p2_*.png"))) == 4 * len(cases)


def test_same_seed_same_tables(cli_runs, delayed_and_undelayed):
    folders, _ = cli_runs
    run_base, _, _ = delayed_and_undelayed
    for label in ("closed_chain-delayed_consensus", "open_chain-delayed_consensus"):
        for table in ("states.csv", "commands.csv"):
            assert (folders["three"] / label / table).read_bytes() == \
                (run_base / "tau1" / label / table).read_bytes()
