"""Mutation tests for P1: each key equation broken in-process (a monkeypatched controller
function, or one edit of the experiment file) must make at least one of the paper's checks fail
that the unbroken controllers pass. The runs are the real ones (runner, bus, agents, plants) on
experiments/p1_formation.yaml with the plants driven directly (``diffdrive+sim://``, no e-puck
wire: the e-puck model's wheel limit stays, in the plant) and without the ANFFC_fixed entry
(it equals NFC_eq21; its negative-control checks are not what a mutation must break)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import hil.control.formation_p1 as law
import hil.studies.p1_formation.agents as agents
from hil.control.formation_p1 import ANFFCLocal
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from hil.studies.p1_formation.agents import FollowerAgent

ROOT = Path(__file__).resolve().parent.parent
EXP = ROOT / "experiments" / "p1_formation.yaml"
_anffc_local = law.anffc_local
_robust = law.robust_term
_error = law.formation_error_m


def _file(tmp_path: Path, *edits: tuple[str, str], case: str | None = None) -> Path:
    """The mutant's file; with ``case``, that case alone (its runs and checks are those of the
    full file: each case's runs are seeded by the case's name)."""
    text = EXP.read_text()
    start = text.index("  ANFFC_fixed:")
    text = text[:start] + text[text.index("\n\n", start) + 1:]
    text = text.replace('sim: {device: "epuck+fake://?model={model}"}',
                        'sim: {device: "diffdrive+sim://"}')
    assert "  ANFFC_fixed:" not in text and "diffdrive+sim://" in text
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    for other in sorted({"C1", "C2"} - {case}) if case else []:
        start = text.index(f"\n  {other}:\n    description:")     # the case, then its paper rows
        text = text[:start] + text[text.index("\n", text.index("leader_velocity:", start)):]
        rows = [line for line in text.splitlines(keepends=True)
                if not line.startswith(f"    {other}: {{CA: {{ITSE:")]
        assert len(rows) == text.count("\n") - 2, other             # table2 and table3
        text = "".join(rows)
    path = tmp_path / "p1_mutant.yaml"
    path.write_text(text)
    return path


def _failed(path: Path, out: Path) -> set[str]:
    summary = Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()
    return {c["name"] for c in summary["checks"] if not c["passed"]}


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> set[str]:
    tmp = tmp_path_factory.mktemp("p1_base")
    return _failed(_file(tmp), tmp / "out")


# the mutants -------------------------------------------------------------------------------
def _flipped_eq25(state, e_m, b_i, u_leader, params, dt_s) -> ANFFCLocal:
    """Eq. 25 with every sign flipped: each estimate moves by minus its law's step."""
    loc = _anffc_local(state, e_m, b_i, u_leader, params, dt_s)
    n = loc.next_state
    back = replace(n, E_hat=2 * state.E_hat - n.E_hat, C_hat=2 * state.C_hat - n.C_hat,
                   sigma_hat=np.maximum(2 * state.sigma_hat - n.sigma_hat, params.sigma_min),
                   theta_hat=2 * state.theta_hat - n.theta_hat)
    return replace(loc, next_state=back)


def _no_fuzzy(state, e_m, b_i, u_leader, params, dt_s) -> ANFFCLocal:
    """Eq. 21 without û_NFC (the robust term, −c2 e and the feed-forward kept)."""
    loc = _anffc_local(state, e_m, b_i, u_leader, params, dt_s)
    return replace(loc, bracket_m_s=loc.bracket_m_s - loc.u_nfc_m_s,
                   u_nfc_m_s=np.zeros_like(loc.u_nfc_m_s))


def _no_c2e(state, e_m, b_i, u_leader, params, dt_s) -> ANFFCLocal:
    """Eq. 21 without its −c2 e term."""
    loc = _anffc_local(state, e_m, b_i, u_leader, params, dt_s)
    return replace(loc, bracket_m_s=loc.bracket_m_s + params.c2 * np.asarray(e_m))


def _robust_flipped(S, E_hat, kind="sgn", boundary_width=0.05):
    return -_robust(S, E_hat, kind, boundary_width)


def _unnormalised(A_ff, b, c1, brackets):
    """Eq. 21 without [c1(b_i + Σ_j a_ij)]⁻¹: u_i = R_i + c1 Σ_j a_ij u_j."""
    A = np.asarray(A_ff, dtype=float)
    return np.linalg.solve(np.eye(len(A)) - c1 * A, np.asarray(brackets, dtype=float))


def _coupling_flipped(A_ff, b, c1, brackets):
    """Eq. 21 with the neighbours' commands entering with the wrong sign: c1(D + B + A)."""
    A = np.asarray(A_ff, dtype=float)
    M = c1 * (np.diag(A.sum(axis=1) + np.asarray(b, dtype=float)) + A)
    return np.linalg.solve(M, np.asarray(brackets, dtype=float))


def _error_neighbour_flipped(own_xy_m, own_offset_m, neighbours, b_i=0.0, leader_xy_m=None,
                             leader_offset_m=None):
    """Eq. 12 with the neighbour term's sign flipped (the leader term kept)."""
    e_all = _error(own_xy_m, own_offset_m, neighbours, b_i, leader_xy_m, leader_offset_m)
    e_lead = _error(own_xy_m, own_offset_m, [], b_i, leader_xy_m, leader_offset_m)
    return 2 * e_lead - e_all


def _no_feed_forward(self, aux):
    return np.zeros(2)


DESCENT = "C1: eq. 25 moves the ANFFC's output against S (sum of S·Δ < 0)"
EQ21 = "C1: the ANFFC's commands are eq. 21 written out (residual < 1e-9 m/s)"
#: mutation → (patch (object, attribute, replacement) | None, a file edit | None, a check that
#: must newly fail: the one that caught it when this was written). Only the performance checks
#: (ordering, convergence) are the paper's claims; where only EQ21 or DESCENT catches a mutant,
#: the claims are insensitive to that term on this plant (reported, not hidden).
MUTATIONS = {
    "eq. 25 signs flipped": ((agents, "anffc_local", _flipped_eq25), None, DESCENT),
    "fuzzy term removed from eq. 21": ((agents, "anffc_local", _no_fuzzy), None,
                                       "C2: ITSE ANFFC < NFC < CA"),
    "−c2 e removed from eq. 21": ((agents, "anffc_local", _no_c2e), None, EQ21),
    "robust term sign flipped": ((law, "robust_term", _robust_flipped), None, EQ21),
    "eq. 21 normalisation removed": ((agents, "solve_coupled_m_s", _unnormalised), None,
                                     "C1: ITSE ANFFC < NFC < CA"),
    "coupling term sign flipped (eq. 21)": ((agents, "solve_coupled_m_s", _coupling_flipped),
                                            None, "C1: ANFFC formation error converges"),
    "neighbour term of eq. 12 flipped": ((agents, "formation_error_m",
                                          _error_neighbour_flipped), None,
                                         "C1: ITAE ANFFC < NFC < CA"),
    "leader feed-forward removed": ((FollowerAgent, "_broadcast_leader_velocity",
                                     _no_feed_forward), None, EQ21),
    "NFC normalisation removed": (None, ("    normalise: true", "    normalise: false"),
                                  "C2: ITSE ANFFC < NFC < CA"),
}


@pytest.mark.parametrize("name", list(MUTATIONS))
def test_mutation_fails_a_check(name, baseline, tmp_path, monkeypatch):
    patch, edit, expected = MUTATIONS[name]
    if patch is not None:
        monkeypatch.setattr(*patch)
    # only the case of the check that must fail is run (half the runs; the baseline has both)
    path = _file(tmp_path, *([edit] if edit else []), case=expected.split(":")[0])
    newly = _failed(path, tmp_path / "out") - baseline
    assert expected in newly, f"{name}: newly failed {sorted(newly)}"
