"""The baselines' unstated gains swept, on the e-puck and on the paper's geometry.

``python -m hil.studies.p1_formation.sweep [OUT]`` runs experiments/p1_formation.yaml (plants
driven directly, ``diffdrive+sim://``) with the e-puck model and with ``p1_paper`` (r 0.029 m,
l_w 0.034 m, no wheel limit), CA's k and the NFC's output scale / normalisation swept, and
prints (1) the ordering ANFFC < NFC < CA per case and index for every (k, NFC) pair, (2) the
ANFFC against eq. 21 with fixed parameters, (3) ITSE/ITAE under the candidate definitions
against Table 2. Nothing here is scored: it shows which unpublished choices the ordering rests on.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from hil.control.formation_p1 import CAParams, NFCParams
from hil.experiment import load_experiment
from hil.recorder import read_run
from hil.runner import Runner, RunOptions
from hil.studies.base import RunSpec

ROOT = Path(__file__).resolve().parents[3]
EXP = ROOT / "experiments" / "p1_formation.yaml"
CA_K = (0.5, 1.0, 2.0, 3.0)
NFC_VARIANTS = {"NFC s0.5": (0.5, True), "NFC s1": (1.0, True), "NFC s2": (2.0, True),
                "NFC s1 unnorm": (1.0, False)}
TABLE2 = {("C1", "CA"): (47.4, 256.7), ("C2", "CA"): (50.9, 418.0),
          ("C1", "NFC"): (10.4, 113.6), ("C2", "NFC"): (11.4, 188.6),
          ("C1", "ANFFC"): (1.2, 18.3), ("C2", "ANFFC"): (1.6, 37.8)}


def _run(model: str, out: Path) -> tuple[dict[tuple[str, str], dict[str, float]], object]:
    text = EXP.read_text().replace("model: epuck1", f"model: {model}").replace(
        'sim: {device: "epuck+fake://?model={model}"}', 'sim: {device: "diffdrive+sim://"}')
    path = out / f"p1_{model}.yaml"
    path.write_text(text)
    exp = load_experiment(path)
    study = exp.study
    base = dict(study.controllers)  # type: ignore[attr-defined]
    nfc = base["NFC"]
    assert isinstance(nfc, NFCParams)
    ctrls: dict[str, object] = {f"CA k{k:g}": CAParams(k) for k in CA_K}
    for name, (scale, norm) in NFC_VARIANTS.items():
        ctrls[name] = NFCParams(**{**nfc.__dict__, "output_scale_m_s": scale, "normalise": norm})
    ctrls.update({n: base[n] for n in ("ANFFC", "NFC_eq21")})
    study.controllers = ctrls  # type: ignore[attr-defined]
    summary = Runner(exp, RunOptions(out=out / model, progress=False)).run()
    return {(r["case"], r["controller"]): r["metrics"] for r in summary["runs"]}, study


def _ordering_map(model: str, m: dict[tuple[str, str], dict[str, float]]) -> list[str]:
    lines = [f"\n[{model}] ordering ANFFC < NFC < CA (C1 ITSE, C1 ITAE, C2 ITSE, C2 ITAE)",
             "  " + " ".join(f"{'':14}") + "".join(f"{n:>16}" for n in NFC_VARIANTS)]
    for k in CA_K:
        row = f"  CA k={k:<10g}"
        for nfc in NFC_VARIANTS:
            cell = "".join("P" if m[(c, "ANFFC")][i] < m[(c, nfc)][i] < m[(c, f"CA k{k:g}")][i]
                           else "f" for c in ("C1", "C2") for i in ("ITSE", "ITAE"))
            row += f"{cell:>16}"
        lines.append(row)
    for c in ("C1", "C2"):
        a, f = m[(c, "ANFFC")], m[(c, "NFC_eq21")]
        lines.append(f"  {c}: ANFFC ITSE {a['ITSE']:.4g} ITAE {a['ITAE']:.4g} | eq. 21 fixed "
                     f"ITSE {f['ITSE']:.4g} ITAE {f['ITAE']:.4g} | saturated ANFFC "
                     f"{a.get('saturated_fraction', 0):.0%}")
    return lines


def _definitions(t: np.ndarray, E: np.ndarray, dt: float) -> dict[str, tuple[float, float]]:
    """(ITSE, ITAE) under the candidate readings of the paper's formula."""
    sq, ab = np.sum(E**2, axis=(1, 2)), np.sum(np.abs(E), axis=(1, 2))
    lit = np.sum(E, axis=(1, 2))            # Σ_i (e_xi + e_yi), the formula read literally
    its, ita = float(np.trapezoid(t * sq, t)), float(np.trapezoid(t * ab, t))
    return {"ours: ∫ t Σe² dt [m]": (its, ita),
            "summed, no dt [m]": (its / dt, ita / dt),
            "∫ dt [cm]": (its * 1e4, ita * 1e2),
            "summed, no dt [cm]": (its * 1e4 / dt, ita * 1e2 / dt),
            "literal ∫ t (Σ e)² / t|Σ e| [m]": (float(np.trapezoid(t * lit**2, t)),
                                              float(np.trapezoid(t * np.abs(lit), t)))}


def _definition_table(model: str, out: Path, study: object) -> list[str]:
    lines = [f"\n[{model}] ITSE / ITAE under candidate definitions (paper Table 2 in brackets)"]
    for (case, ctrl), (p_itse, p_itae) in TABLE2.items():
        spec = RunSpec(case, ctrl if ctrl != "CA" else "CA k1")
        if ctrl == "NFC":
            spec = RunSpec(case, "NFC s1")
        t, E = study._errors(read_run(out / model / spec.label, spec))  # type: ignore[attr-defined]
        defs = _definitions(t, E, 0.1)
        cells = ", ".join(f"{k}: {a:.3g}/{b:.3g}" for k, (a, b) in defs.items())
        lines.append(f"  {case} {ctrl:5} [{p_itse:g}/{p_itae:g}]  {cells}")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path(tempfile.mkdtemp(prefix="p1_sweep_"))
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []
    for model in ("epuck1", "p1_paper"):
        metrics, study = _run(model, out)
        lines += _ordering_map(model, metrics) + _definition_table(model, out, study)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
