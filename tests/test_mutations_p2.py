"""Mutation tests for P2: each key equation broken in-process (monkeypatched controller function
or study data) must make at least one of the paper's checks fail. The runs are the real ones
(runner, bus, sim plants), on the 3-robot file with only the delayed_consensus controller,
30 s instead of 40 (the biased runs settle within ~25 s)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import hil.control.consensus_p2 as law
import hil.studies.p2_consensus.agents as agents
from hil.control.consensus_p2 import AgentGains, NeighbourGains
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from hil.studies.p2_consensus import P2Consensus
from hil.studies.p2_consensus.config import CaseData

ROOT = Path(__file__).resolve().parent.parent
EXP3 = ROOT / "experiments" / "p2_three_robots.yaml"
_gains = CaseData.gains


def _file(tmp_path: Path, *replace: tuple[str, str]) -> Path:
    text = EXP3.read_text()
    start = text.index("  uncoupled:")                     # the negative control's entry
    text = text[:start] + text[text.index("\n\n", start) + 1:]
    assert "  uncoupled:" not in text and "duration_s: 40 " in text
    text = text.replace("duration_s: 40 ", "duration_s: 30 ")
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "p2_mutant.yaml"
    path.write_text(text)
    return path


@pytest.fixture(autouse=True)
def _certificate_once(monkeypatch):
    """The certificate (seconds of eigenvalues and LMIs) is the unmutated file's, computed once:
    it is tested on its own (tests/test_delay_certificate.py, test_study_p2.py); here only the
    runs' checks must catch the mutations."""
    global _CERTS
    if _CERTS is None:
        _CERTS = load_experiment(EXP3).study.certificates()
    monkeypatch.setattr(P2Consensus, "certificates", lambda self: _CERTS)


_CERTS = None


def _failed(path: Path, out: Path) -> list[str]:
    summary = Runner(load_experiment(path), RunOptions(out=out, progress=False)).run()
    return [c["name"] for c in summary["checks"] if not c["passed"]]


def _patched_gains(change: Callable[[CaseData, str, AgentGains], AgentGains]) \
        -> Callable[[CaseData, str], AgentGains]:
    def gains(self: CaseData, robot: str) -> AgentGains:
        return change(self, robot, _gains(self, robot))
    return gains


def _flip_coupling(x_i, x_j, form):            # eq. 2's neighbour term with its sign flipped
    xi, xj = np.asarray(x_i, dtype=float), np.asarray(x_j, dtype=float)
    return xj - xi if form == "relative" else -xj


def _zero_kij(case, robot, g):
    return AgentGains(g.K_ii, g.B, tuple(NeighbourGains(n.name, n.A_ij, np.zeros(2))
                                         for n in g.neighbours))


def _zero_kii(case, robot, g):
    return AgentGains(np.zeros(2), g.B, g.neighbours)


def _swap_roles(case, robot, g):                 # u from Bᵀ A_ij x_ij, w from B K_ij x_ij
    return AgentGains(g.K_ii, g.B, tuple(
        NeighbourGains(n.name, np.outer(g.B, n.K_ij), g.B @ n.A_ij) for n in g.neighbours))


def _backwards(case, robot, g):                  # 'Ri<-Rj' read as what Rj applies to Ri
    return AgentGains(g.K_ii, g.B, tuple(
        NeighbourGains(n.name, case.A_ij[(n.name, robot)], case.K_ij[(n.name, robot)])
        for n in g.neighbours))


def _attracting(p_i, p_others, params):          # the collision term with its sign flipped
    return -_repulsion(p_i, p_others, params)


_repulsion = law.repulsion

EQ2 = "τ changes the command (eq. 2 on τ-old samples)"
AGREE = "the error states agree under a per-robot bias (coupling)"
#: mutation → (what to patch: (object, attribute, replacement) | None, a file edit | None,
#: a check that must be among the failed ones: the one that caught it when this was written)
MUTATIONS = {
    "coupling sign flipped (eq. 2)": ((law, "coupled_state", _flip_coupling), None, AGREE),
    "K_ij zeroed": ((CaseData, "gains", _patched_gains(_zero_kij)), None, EQ2),
    "K_ii zeroed": ((CaseData, "gains", _patched_gains(_zero_kii)), None, "consensus (offsets"),
    "A_ij/K_ij roles swapped": ((CaseData, "gains", _patched_gains(_swap_roles)), None, EQ2),
    "Ri<-Rj read backwards": ((CaseData, "gains", _patched_gains(_backwards)), None, EQ2),
    "collision term attracting": ((agents, "repulsion", _attracting), None, "no collision"),
    "delay removed (bus τ = 0)": (None, ("default: {delay_s: 1.0}", "default: {delay_s: 0.0}"),
                                  "neighbour states arrive τ late"),
}


@pytest.mark.parametrize("name", list(MUTATIONS))
def test_mutation_fails_a_check(name, tmp_path, monkeypatch):
    patch, edit, expected = MUTATIONS[name]
    if patch is not None:
        monkeypatch.setattr(*patch)
    path = _file(tmp_path, *([edit] if edit else []))
    failed = _failed(path, tmp_path / "out")
    print(f"{name}: {failed}")
    assert any(expected in f for f in failed), f"{name}: failed only {failed}"


def test_unmutated_file_passes(tmp_path):
    assert _failed(_file(tmp_path), tmp_path / "out") == []
