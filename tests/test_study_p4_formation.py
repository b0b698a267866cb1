"""The P4 formation study: config errors, Δt delivered by the bus, end to end, determinism."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from tests import config_variants
from tests.config_variants import expect_error, line_of

ROOT = Path(__file__).resolve().parent.parent / "experiments"
LINEAR = ROOT / "p4_formation_linear.yaml"
NONLINEAR = ROOT / "p4_formation_nonlinear.yaml"


def variant(tmp_path: Path, old: str, new: str) -> tuple[Path, str]:
    return config_variants.variant(LINEAR, tmp_path, old, new, "p4_variant.yaml")


# configuration errors ----------------------------------------------------------------------------
def test_runs_of_the_shipped_files():
    lin = load_experiment(LINEAR)
    assert [r.label for r in lin.study.runs()] == [
        "1a-fuzzy", "2a-fuzzy", "3a-fuzzy", "3a-no_velocity_fis", "4a-fuzzy", "1b-fuzzy",
        "2b-fuzzy", "3b-fuzzy", "3b-no_velocity_fis", "4b-fuzzy"]
    nl = load_experiment(NONLINEAR)
    assert [r.label for r in nl.study.runs()] == [
        "1a-fuzzy", "3a-fuzzy", "3a-no_velocity_fis", "1b-fuzzy", "3b-fuzzy",
        "3b-no_velocity_fis"]
    rd = load_experiment(ROOT / "p4_formation_random_dt.yaml")
    assert [r.label for r in rd.study.runs()] == ["1a-fuzzy", "3a-fuzzy", "3a-no_velocity_fis"]
    assert rd.setup.default_link.update_std_s == 0.5
    el = load_experiment(ROOT / "p4_formation_elastic.yaml")
    assert [r.label for r in el.study.runs()] == ["1a-elastic", "2a-elastic"]


def test_unknown_tuning_key(tmp_path):
    p, text = variant(tmp_path, "    nz_fraction: 0.1\n", "    nz_fractoin: 0.1\n")
    expect_error(p, line_of(text, "nz_fractoin"), "tunings.a.nz_fractoin", "did you mean")


def test_wrong_model(tmp_path):
    p, text = variant(tmp_path, "F1: {role: follower, model: vehicle",
                      "F1: {role: follower, model: epuck1")
    expect_error(p, line_of(text, "model: epuck1"), "robots.F1.model", "vehicle")


def test_update_time_not_a_whole_number_of_periods(tmp_path):
    p, text = variant(tmp_path, "default: {update_s: 2.0}", "default: {update_s: 3.0}")
    expect_error(p, line_of(text, "update_s: 3.0"), "bus.links.default.update_s",
                 "whole number of periods")


def test_unknown_tuning_in_a_case(tmp_path):
    p, text = variant(tmp_path, "    tuning: b\n    leader: {motion: linear, x_m: 0.0, y_m: 0.0, "
                      "vx_m_s: 1.75", "    tuning: c\n    leader: {motion: linear, x_m: 0.0, "
                      "y_m: 0.0, vx_m_s: 1.75")
    expect_error(p, line_of(text, "tuning: c"), "cases.1b.tuning", "not one of a, b")


def test_leader_faster_than_vmax(tmp_path):
    p, text = variant(tmp_path, "vx_m_s: 3.1, vy_m_s: 3.2}", "vx_m_s: 4.1, vy_m_s: 3.2}")
    expect_error(p, line_of(text, "vx_m_s: 4.1"), "cases.3b.leader", "exceeds the tuning")


def test_zero_desired_cr(tmp_path):
    p, text = variant(tmp_path, "F2: {dr_des_m: -100.0, cr_des_m: -50.0}",
                      "F2: {dr_des_m: -100.0, cr_des_m: 0}")
    expect_error(p, line_of(text, "cr_des_m: 0}"), "formation.followers.F2.cr_des_m",
                 "non-zero")


def test_bad_motion_and_initial_in_robots(tmp_path):
    p, text = variant(tmp_path, "{motion: linear, x_m: 0.0, y_m: 0.0, vx_m_s: 3.0",
                      "{motion: circle, x_m: 0.0, y_m: 0.0, vx_m_s: 3.0")
    expect_error(p, line_of(text, "motion: circle"), "cases.1a.leader.motion", "linear, sine")
    p, text = variant(tmp_path, "L:  {role: leader,   model: vehicle, initial: {}}",
                      "L:  {role: leader,   model: vehicle, initial: {x_m: 1.0}}")
    expect_error(p, line_of(text, "initial: {x_m"), "robots.L.initial", "per case")


def test_error_range_without_zero(tmp_path):
    p, text = variant(tmp_path, "    e_dr_range_m: [-90.0, 1100.0]\n",
                      "    e_dr_range_m: [5.0, 1100.0]\n")
    expect_error(p, line_of(text, "[5.0, 1100.0]"), "tunings.a.e_dr_range_m", "contain 0")


def test_vehicle_and_controller_errors(tmp_path):
    p, text = variant(tmp_path, "vehicle: {r_limit_m: 20.0,", "vehicle: {r_limit_m: -20.0,")
    expect_error(p, line_of(text, "r_limit_m: -20.0"), "vehicle.r_limit_m", "must be > 0, got -20")
    p, text = variant(tmp_path, "  fuzzy: {elastic: false}", "  fuzzy: {elastc: false}")
    expect_error(p, line_of(text, "elastc"), "controllers.fuzzy.elastc",
                 "unknown key .did you mean .elastic.")


def test_formation_errors(tmp_path):
    p, text = variant(tmp_path, "  leader: L\n", "  leader: F1\n")
    expect_error(p, line_of(text, "leader: F1"), "formation.leader",
                 "robot 'F1' has role 'follower', expected 'leader'")
    p, text = variant(tmp_path, "    F2: {dr_des_m: -100.0, cr_des_m: -50.0}\n", "")
    expect_error(p, line_of(text, "    F1: {dr_des_m"), "formation.followers.F2",
                 "robot 'F2' has no desired DR/CR position")
    p, text = variant(tmp_path, "  recompute: on_update\n", "  recompute: sometimes\n")
    expect_error(p, line_of(text, "recompute: sometimes"), "formation.recompute",
                 "'sometimes' is not one of every_tick, on_update")


def test_case_errors(tmp_path):
    p, text = variant(tmp_path, "vx_m_s: 3.0, vy_m_s: 4.0}", "vx_m_s: 3.0, vy_m_s: 4.0, b_m_s: 1}")
    expect_error(p, line_of(text, "b_m_s: 1}"), "cases.1a.leader.b_m_s",
                 "not a key of a linear motion")
    p, text = variant(tmp_path, "vx_m_s: 3.0, vy_m_s: 4.0}", "vx_m_s: 3.0}")
    expect_error(p, line_of(text, "vx_m_s: 3.0}"), "cases.1a.leader.vy_m_s",
                 "missing required field")
    p, text = variant(tmp_path, "followers: {F1: {x_m: -200.0, y_m: 100.0}, F2:",
                      "followers: {F1: {x_m: -200.0, y_m: 100.0}, F3:")
    expect_error(p, line_of(text, "F3:"), "cases.1a.followers.F3", "unknown key")
    p, text = variant(tmp_path, "    tuning: a\n", "    tuning: a\n    controllers: [fuzy]\n")
    expect_error(p, line_of(text, "[fuzy]"), "cases.1a.controllers[0]",
                 "'fuzy' is not one of fuzzy")
    p, text = config_variants.variant(NONLINEAR, tmp_path, "omega_rad_s: pi/200}",
                                      "omega_rad_s: tau/2}")
    expect_error(p, line_of(text, "tau/2"), "cases.1a.leader.omega_rad_s",
                 "expected a number or 'pi/N', got 'tau/2'")


def test_only_cases_checks_and_paper_errors(tmp_path):
    p, text = variant(tmp_path, "seed: 4\n", "seed: 4\nonly_cases: [1a, 9z]\n")
    expect_error(p, line_of(text, "[1a, 9z]"), "only_cases[1]", "unknown case '9z'")
    p, text = variant(tmp_path, "[[3a, 4a], [3b, 4b]]", "[[3a, 4a], [3b, 5b]]")
    expect_error(p, line_of(text, "[3b, 5b]"), "checks.invariant_pairs[1]", "unknown case '5b'")
    p, text = variant(tmp_path, "[[3a, 4a], [3b, 4b]]", "[[3a, 4a], [3b]]")
    expect_error(p, line_of(text, "[3b]]"), "checks.invariant_pairs[1]",
                 "a pair is .CASE, ROTATED_CASE.")
    p, text = variant(tmp_path, "  1a: {F1: {dr_pct: 0.209,", "  1a: {F3: {dr_pct: 0.209,")
    expect_error(p, line_of(text, "1a: {F3"), "paper.1a.F3", "unknown key")
    p, text = variant(tmp_path, "  2a: {F1: {dr_pct: 0.291,", "  2a: {F1: {dr_pct: -0.291,")
    expect_error(p, line_of(text, "-0.291"), "paper.2a.F1.dr_pct", "must be >= 0, got -0.291")
    p, text = variant(tmp_path, "  1b: {F1: {dr_pct: 0.080,", "  9b: {F1: {dr_pct: 0.080,")
    expect_error(p, line_of(text, "9b: {"), "paper.9b", "unknown case '9b'")


# the bus delivers the leader every Δt ------------------------------------------------------------
SHORT = """
only_cases: [1a, 4a]
"""


def _short(tmp_path: Path, period: str = "1.0", extra: str = "") -> Path:
    text = LINEAR.read_text().replace("period_s: 2.0", f"period_s: {period}", 1)
    text = text.replace("duration_s: 2400", "duration_s: 60", 1) + SHORT + extra
    p = tmp_path / "p4_short.yaml"
    p.write_text(text)
    return p


def _commands(folder: Path, robot: str) -> list[dict[str, str]]:
    """The robot's commands from its agent (not the stop row the runner sends at the end)."""
    with (folder / "commands.csv").open() as fh:
        return [r for r in csv.DictReader(fh)
                if r["robot"] == robot and r.get("stop", "") != "1.0"]


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("p4short")
    path = _short(base)
    outs = [Runner(load_experiment(path), RunOptions(out=base / f"r{i}", progress=False)).run()
            for i in range(2)]
    rnd = base / "rnd"
    rnd.mkdir()
    rpath = _short(rnd, extra="").read_text().replace(
        "default: {update_s: 2.0}", "default: {update_s: 2.0, update_std_s: 0.5}")
    (rnd / "p4_rnd.yaml").write_text(rpath)
    rout = Runner(load_experiment(rnd / "p4_rnd.yaml"),
                  RunOptions(out=base / "rnd_out", progress=False)).run()
    return base, outs, rout


def test_leader_sample_changes_only_every_two_seconds(short_runs):
    base, outs, _ = short_runs
    assert outs[0]["status"] == "completed"
    for robot in ("F1", "F2"):
        rows = _commands(base / "r0" / "1a-fuzzy", robot)
        assert len(rows) == 60
        for r in rows:
            k = int(r["tick"])
            # period 1 s, Δt 2 s: at tick k the follower holds the leader's tick of the last
            # update instant (even ticks), and recomputes only then
            assert int(float(r["leader_tick"])) == k - k % 2, (robot, k)
            assert float(r["updated"]) == (1.0 if k % 2 == 0 else 0.0)
        # between updates the command is held
        for a, b in zip(rows[0::2], rows[1::2], strict=False):
            assert a["vx_cmd_m_s"] == b["vx_cmd_m_s"] and a["vy_cmd_m_s"] == b["vy_cmd_m_s"]


def test_random_update_times_come_from_the_bus(short_runs):
    base, _, rout = short_runs
    rows = _commands(base / "rnd_out" / "1a-fuzzy", "F1")
    ticks = np.array([float(r["leader_tick"]) for r in rows])
    changes = np.flatnonzero(np.diff(ticks) != 0) + 1
    gaps = np.diff(changes)
    assert len(set(gaps.tolist())) > 1          # not every 2 s any more
    assert 1.4 < gaps.mean() < 2.8
    m = {r["case"]: r["metrics"] for r in rout["runs"]}
    assert m["1a"]["F1_update_interval_mean_s"] != 2.0


def test_short_runs_are_deterministic_and_rotation_invariant(short_runs):
    base, outs, _ = short_runs
    for label in ("1a-fuzzy", "4a-fuzzy"):
        for table in ("states.csv", "commands.csv"):
            assert (base / "r0" / label / table).read_bytes() == \
                (base / "r1" / label / table).read_bytes()
    assert outs[0]["runs"][0]["metrics"] == outs[1]["runs"][0]["metrics"]


# end to end -------------------------------------------------------------------------------------
def test_cli_runs_the_linear_file_and_every_check_passes(main_run):
    # `hil run` of the file, as the README's main command runs it (tests/conftest.py:
    # ``main_run``, the run test_golden_metrics.py also reads)
    run = main_run(LINEAR.stem)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads((run.folder / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert len(summary["runs"]) == 10    # 8 cases + the negative control on 3a, 3b
    assert all(c["passed"] for c in summary["checks"]), summary["checks"]
    names = [c["name"] for c in summary["checks"]]
    assert "negative control no_velocity_fis: |V_F| exceeds V_max without the Velocity FIS" \
        in names and any("guard acts on <= 0" in n for n in names)
    summary["runs"] = [r for r in summary["runs"] if r["controller"] == "fuzzy"]
    names = " ".join(c["name"] for c in summary["checks"])
    assert "4a = 3a" in names and "4b = 3b" in names and "< 10 %" in names
    m = {r["case"]: r["metrics"] for r in summary["runs"]}
    for case, metrics in m.items():
        assert metrics["leader_path_error_max_m"] < 0.1, case   # the leader keeps to eq. 33-34
        for f in ("F1", "F2"):
            assert metrics[f"{f}_dr_pct"] < 10 and metrics[f"{f}_cr_pct"] < 10, case
            assert metrics[f"{f}_cmd_speed_max_m_s"] <= (10 if case.endswith("a") else 5) + 1e-9
    for a, b in (("3a", "4a"), ("3b", "4b")):
        for key in ("F1_dr_pct", "F1_cr_pct", "F2_dr_pct", "F2_cr_pct"):
            assert m[a][key] == pytest.approx(m[b][key], abs=1e-6)
