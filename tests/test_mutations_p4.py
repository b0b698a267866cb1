"""Mutation tests for P4: each key equation broken in-process (monkeypatched controller function
or FIS construction) must make at least one of the paper's checks fail. The runs are the real
ones (runner, bus, vehicle plants): the leader-selection file as shipped (2 s runs), and short
formation runs on the cases where the mutation shows (1a: settles in ~60 s; 3a/4a: the fast
leader, where the Velocity FIS is needed); the random-Δt file's case 1a for 300 s for the bus's
hold of the leader's data between update instants (the check on the intervals the followers
saw and on the leader data their commands used)."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import hil.studies.p4_formation.agents as f_agents
import hil.studies.p4_formation.study as f_study
import hil.studies.p4_leader_selection.agents as ls_agents
import hil.studies.p4_leader_selection.study as ls_study
from hil import bus
from hil.control import formation_p4
from hil.control.formation_p4 import FormationFIS
from hil.control.leader_selection import build_fis
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions

ROOT = Path(__file__).resolve().parent.parent / "experiments"
LINEAR = ROOT / "p4_formation_linear.yaml"
LEADER = ROOT / "p4_leader_selection.yaml"


def _failed(path: Path, out: Path) -> list[str]:
    summary = Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()
    return [c["name"] for c in summary["checks"] if not c["passed"]]


def _formation(tmp_path: Path, cases: str, duration: int) -> Path:
    text = LINEAR.read_text().replace("duration_s: 2400", f"duration_s: {duration}")
    text += f"only_cases: {cases}\n"
    path = tmp_path / "p4_mutant.yaml"
    path.write_text(text)
    return path


# formation -------------------------------------------------------------------------------------
def test_unmutated_short_runs_pass(tmp_path):
    assert _failed(_formation(tmp_path, "[1a]", 120), tmp_path / "a") == []
    # 60 s of the fast leader: far from settled, but the guard and invariance checks pass
    failed = _failed(_formation(tmp_path, "[3a, 4a]", 60), tmp_path / "b")
    assert not [c for c in failed if "guard acts" in c or "4a = 3a" in c], failed


def _components(change):
    orig = FormationFIS.components

    def mutated(self, e_dr_m, e_cr_m, leader_speed_m_s):
        return change(*orig(self, e_dr_m, e_cr_m, leader_speed_m_s))
    return mutated


FORMATION_MUTATIONS = {
    # Table 14 bypassed: V_FCR goes out unlimited, the guard (on) does the Velocity FIS's job
    "velocity FIS bypassed": ("[3a, 4a]", 60, lambda d, c, lim: (d, c, c), "guard acts"),
    # the DR and CR FIS outputs swapped
    "DR/CR outputs swapped": ("[1a]", 120, lambda d, c, lim: (c, d, d), "every case < 10"),
    # the CR output's sign flipped (turns away from its place)
    "CR sign flipped": ("[1a]", 120, lambda d, c, lim: (d, -c, -lim), "every case < 10"),
    # the DR output's sign flipped
    "DR sign flipped": ("[1a]", 120, lambda d, c, lim: (-d, c, lim), "every case < 10"),
}


@pytest.mark.parametrize("name", list(FORMATION_MUTATIONS))
def test_formation_component_mutations(name, tmp_path, monkeypatch):
    cases, duration, change, caught = FORMATION_MUTATIONS[name]
    monkeypatch.setattr(FormationFIS, "components", _components(change))
    failed = _failed(_formation(tmp_path, cases, duration), tmp_path / "out")
    assert any(caught in c for c in failed), failed


def test_dr_rule_rows_shuffled(tmp_path, monkeypatch):
    """Table 12's outputs permuted over its rows (seeded)."""
    rng = np.random.default_rng(1)
    outs = [r[2] for r in formation_p4.DR_RULES]
    perm = [outs[i] for i in rng.permutation(len(outs))]
    monkeypatch.setattr(formation_p4, "DR_RULES", tuple(
        (e, v, o) for (e, v, _), o in zip(formation_p4.DR_RULES, perm, strict=True)))
    failed = _failed(_formation(tmp_path, "[1a]", 120), tmp_path / "out")
    assert any("every case < 10" in c for c in failed), failed


def test_cr_rule_rows_shuffled(tmp_path, monkeypatch):
    """Table 13 (identity) rows shuffled: e_CR NH → PS etc."""
    sets = list(formation_p4.SETS7)
    rng = np.random.default_rng(2)
    monkeypatch.setattr(formation_p4, "CR_RULES", tuple(
        zip(sets, [sets[i] for i in rng.permutation(7)], strict=True)))
    failed = _failed(_formation(tmp_path, "[1a]", 120), tmp_path / "out")
    assert any("every case < 10" in c for c in failed), failed


def test_defuzzification_changed(tmp_path, monkeypatch):
    """Centroid (Table 10) replaced by the smallest of maxima in all three FIS."""
    monkeypatch.setattr(f_study, "FormationFIS", lambda t: FormationFIS(t, {"defuzz": "som"}))
    # the fast leader (8.98 of 10 m/s): with the smallest of maxima the follower never catches
    # up (719 % after 2400 s); unmutated 3a settles at 1172 s
    failed = _failed(_formation(tmp_path, "[3a]", 1300), tmp_path / "out")
    assert any("every case < 10" in c for c in failed), failed


def test_unmutated_3a_settles_within_1300_s(tmp_path):
    failed = _failed(_formation(tmp_path, "[3a]", 1300), tmp_path / "out")
    assert not [c for c in failed if "every case < 10" in c], failed


def test_leader_frame_replaced_by_the_world_frame(tmp_path, monkeypatch):
    """Eqs. 11-12 in fixed table axes instead of the leader's frame: the 180° rotation 4a of 3a
    is no longer equivalent. (Any leader-frame controller passes 4a = 3a exactly, whatever its
    FIS: the invariance check tests the frame, not the FIS; it passes at 0 difference under
    the Velocity-FIS bypass.)"""
    orig = f_agents.formation_command

    def world(fis, follower, leader, leader_v, fallback=0.0, **kw):
        c = orig(fis, follower, leader, (1.0, 0.0), fallback, **kw)
        return c
    monkeypatch.setattr(f_agents, "formation_command", world)
    failed = _failed(_formation(tmp_path, "[3a, 4a]", 60), tmp_path / "out")
    assert any("4a = 3a" in c for c in failed), failed


# leader selection --------------------------------------------------------------------------------
def test_leader_unmutated_fails_only_the_documented_picks(tmp_path):
    assert sorted(_failed(LEADER, tmp_path / "out")) == [
        "case2 fis3: picks V3", "case4 fis2: picks V2"]


def _patched_build(monkeypatch, change):
    monkeypatch.setattr(ls_study, "build_fis", lambda spec: build_fis(change(spec)))


def _new_failures(tmp_path):
    documented = {"case2 fis3: picks V3", "case4 fis2: picks V2"}
    return [c for c in _failed(LEADER, tmp_path / "out") if c not in documented]


def test_leader_rules_shuffled(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)

    def shuffle(spec):
        outs = [r.then for r in spec.rules]
        perm = [outs[i] for i in rng.permutation(len(outs))]
        return replace(spec, rules=tuple(replace(r, then=o)
                                         for r, o in zip(spec.rules, perm, strict=True)))
    _patched_build(monkeypatch, shuffle)
    assert _new_failures(tmp_path)


def test_leader_defuzzification_changed(tmp_path, monkeypatch):
    _patched_build(monkeypatch, lambda s: replace(
        s, defuzz="centroid" if s.defuzz == "mom" else "mom"))
    assert _new_failures(tmp_path)


def test_leader_parallel_weights_dropped(tmp_path, monkeypatch):
    """Eq. 5's w_par not applied (LC unweighted in the 1- and 2-input FIS)."""
    orig = ls_agents.capabilities
    monkeypatch.setattr(ls_agents, "capabilities", lambda fis, m, weighted: orig(fis, m, False))
    assert _new_failures(tmp_path)


def test_leader_signed_perpendicular_distance(tmp_path, monkeypatch):
    """|d_pern| (the thesis: "measured absolutely") replaced by the signed eq. 7."""
    from hil.control.leader_selection import LineMetrics

    def signed(self):
        a = np.degrees(self.alpha_rad)
        return {"alpha_deg": a, "abs_alpha_deg": np.abs(a), "d_pern": self.d_pern,
                "d_parn": self.d_parn}
    monkeypatch.setattr(LineMetrics, "fis_inputs", signed)
    assert _new_failures(tmp_path)


# random update times (Table 20): the bus's hold between update instants ------------------------
RANDOM_DT = ROOT / "p4_formation_random_dt.yaml"
HELD = "hold it in between"


def _random_dt(tmp_path: Path, *edits: tuple[str, str]) -> Path:
    """Case 1a of the random-Δt file, 300 s (about 150 update intervals per follower)."""
    text = RANDOM_DT.read_text().replace("extends: p4_formation_nonlinear.yaml",
                                         f"extends: {ROOT / 'p4_formation_nonlinear.yaml'}")
    text = text.replace("only_cases: [1a, 3a]", "only_cases: [1a]") + "duration_s: 300\n"
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "p4_random_dt.yaml"
    path.write_text(text)
    return path


def _hold(path: Path, out: Path) -> dict:
    summary = Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()
    return next(c for c in summary["checks"] if HELD in c["name"])


EVERY_TICK = ("bus:", "formation: {recompute: every_tick}\nbus:")


@pytest.mark.parametrize("edits", [(), (EVERY_TICK,)], ids=["on_update", "every_tick"])
def test_random_dt_unmutated_holds(tmp_path, edits):
    check = _hold(_random_dt(tmp_path, *edits), tmp_path / "out")
    assert check["passed"], check["detail"]


def test_leader_data_not_held_between_updates(tmp_path, monkeypatch):
    """The bus lets every fresh leader sample through (the hold of LinkSchedule removed): the
    follower sees an update every period, mean 1 s against N(2, 0.5)."""
    orig = bus.LinkSchedule.delivered

    def no_hold(self, now_s, eps=1e-9):
        self.update_s = 0.0
        return orig(self, now_s, eps)
    monkeypatch.setattr(bus.LinkSchedule, "delivered", no_hold)
    check = _hold(_random_dt(tmp_path), tmp_path / "out")
    assert not check["passed"] and "mean 1.000 s" in check["detail"], check["detail"]


def test_update_times_not_random(tmp_path, monkeypatch):
    """Δt always the mean (σ ignored): the intervals' sd is 0 against 0.645 s."""
    monkeypatch.setattr(bus.LinkSchedule, "_interval_s", lambda self: self.update_s)
    check = _hold(_random_dt(tmp_path), tmp_path / "out")
    assert not check["passed"] and "sd 0.000 s" in check["detail"], check["detail"]


def test_leader_dead_reckoned_between_updates(tmp_path, monkeypatch):
    """The follower recomputes every period from the held sample moved on by its velocity:
    the data it used changes between updates (and is not the sample it names)."""
    orig = f_agents.FollowerAgent.leader_data

    def moved(t_s, lead):
        d = orig(t_s, lead)
        age = t_s - float(lead["t_s"])
        return dict(d, leader_x_m=d["leader_x_m"] + age * d["leader_vx_m_s"],
                    leader_y_m=d["leader_y_m"] + age * d["leader_vy_m_s"])
    monkeypatch.setattr(f_agents.FollowerAgent, "leader_data", staticmethod(moved))
    path = _random_dt(tmp_path, EVERY_TICK)
    check = _hold(path, tmp_path / "out")
    assert not check["passed"] and not re.search(r"\b0 rows not held", check["detail"]), \
        check["detail"]
