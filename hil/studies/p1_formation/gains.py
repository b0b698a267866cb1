"""The baselines' unstated gains mapped: does ANFFC < NFC < CA hold for other CA k × NFC scales?

The paper gives neither CA's gain k nor the NFC's output scale; ours are the experiment file's
(k = 1 1/s, scale 1 normalised). Each cell of the coarse map is a direct-plant run of the
experiment's plants and agents: no bus, no device wire, true poses, the period's lockstep
order (states → pre → command → step), the same δ sequence per case as the experiment's runs.
The check that comes with it: the map's cell at our gains gives the experiment's verdicts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.control.formation_p1 import CAParams, NFCParams
from hil.studies.base import RunData, RunResult, RunSpec
from hil.studies.p1_formation.scoring import INDICES, itse_itae
from hil.studies.p1_formation.tables import TableCheck

if TYPE_CHECKING:
    from hil.studies.p1_formation.study import P1Formation

CA_K = (0.5, 1.0, 2.0, 3.0)
#: label → (output_scale_m_s, normalise)
NFC_VARIANTS = {"s0.5": (0.5, True), "s1": (1.0, True), "s2": (2.0, True),
                "s1 unnorm.": (1.0, False)}
FIGURE = "p1_gain_map.png"
Pair = tuple[float, float]


@dataclass
class GainMap:
    """ITSE/ITAE per (case, variant): ``CA k<k>``, ``NFC <label>`` and ``ANFFC``."""

    cases: list[str]
    values: dict[tuple[str, str], Pair]
    ours_k: float
    ours_nfc: str
    seconds: float
    experiment: str = ""

    def fails(self, k: float, nfc: str) -> list[str]:
        """Where ANFFC < NFC < CA fails at CA k, NFC ``nfc`` (empty: it holds)."""
        out = []
        for c in self.cases:
            a, n, ca = (self.values[(c, v)] for v in ("ANFFC", f"NFC {nfc}", f"CA k{k:g}"))
            out += [f"{c} {idx}" for i, idx in enumerate(INDICES) if not a[i] < n[i] < ca[i]]
        return out


def _record(rec: dict[str, dict[str, list[float]]], n: str, state: dict[str, float]) -> None:
    for key in ("t", "tick", "xh_m", "yh_m", "x_m", "y_m", "theta_rad"):
        rec[n].setdefault(key, []).append(state[key])


def direct_run(study: P1Formation, case: str, name: str, params: object) -> Pair:
    """ITSE, ITAE of one direct-plant run of ``case`` under ``params``."""
    world = study.world(study.delta_seed(case))
    agents = study.agents_with(RunSpec(case, name), params)
    dt, ticks = study.setup.period_s, study.setup.ticks
    prev: dict[str, dict[str, float]] = {}
    rec: dict[str, dict[str, list[float]]] = {n: {} for n in world.plants}
    for k in range(ticks + 1):
        t = k * dt
        states = {n: study.state_from_reading(n, p.truth(), prev.get(n), dt)
                  for n, p in world.plants.items()}
        for n, st in states.items():
            _record(rec, n, dict(st, t=t, tick=k))
        prev = states
        if k == ticks:
            break
        aux = {}
        for a in agents:
            msg = a.pre(t, {n: states[n] for n in a.state_inputs})
            if msg is not None:
                aux[a.robot] = msg
        for a in agents:
            cmd = a.command(t, {n: states[n] for n in a.state_inputs},
                            {n: aux[n] for n in a.aux_inputs if n in aux})
            world.plants[a.robot].set_wheel_speeds(  # type: ignore[attr-defined]
                cmd["wheel_left_rad_s"], cmd["wheel_right_rad_s"])
        world.step(dt)
    data = RunData(RunSpec(case, name), states={
        n: {c: np.asarray(v, dtype=float) for c, v in cols.items()} for n, cols in rec.items()})
    return itse_itae(*study._errors(data), study.config.metrics.integration)


def _variants(study: P1Formation) -> dict[str, object]:
    nfc = study.controllers["NFC"]
    assert isinstance(nfc, NFCParams)
    out: dict[str, object] = {f"CA k{k:g}": CAParams(k) for k in CA_K}
    for label, (scale, norm) in NFC_VARIANTS.items():
        out[f"NFC {label}"] = replace(nfc, output_scale_m_s=scale, normalise=norm)
    out["ANFFC"] = study.controllers["ANFFC"]
    return out


def compute_gain_map(study: P1Formation, cases: list[str]) -> GainMap:
    """Every variant in every case (CA_K × NFC_VARIANTS, and the ANFFC once per case)."""
    t0 = time.perf_counter()
    ca, nfc = study.controllers["CA"], study.controllers["NFC"]
    assert isinstance(ca, CAParams) and isinstance(nfc, NFCParams)
    ours = next((lab for lab, v in NFC_VARIANTS.items()
                 if v == (nfc.output_scale_m_s, nfc.normalise)), "")
    values = {}
    for case in cases:
        for name, params in _variants(study).items():
            kind = "CA" if name.startswith("CA") else "NFC" if name.startswith("NFC") else name
            values[(case, name)] = direct_run(study, case, kind, params)
    return GainMap(cases, values, ca.k_1_s, ours, time.perf_counter() - t0, study.setup.name)


def _run_verdicts(results: list[RunResult], cases: list[str]) -> dict[str, bool]:
    by = {(r.spec.case, r.spec.controller): r.metrics for r in results}
    return {f"{c} {idx}": by[(c, "ANFFC")][idx] < by[(c, "NFC")][idx] < by[(c, "CA")][idx]
            for c in cases for idx in INDICES}


def _map_rows(gm: GainMap) -> list[list[str]]:
    rows = []
    for k in CA_K:
        row = [f"{k:g}"]
        for nfc in NFC_VARIANTS:
            f = gm.fails(k, nfc)
            cell = "holds" if not f else "fails: all" if len(f) == 2 * len(gm.cases) \
                else "fails: " + ", ".join(f)
            row.append(cell + (" (ours)" if k == gm.ours_k and nfc == gm.ours_nfc else ""))
        rows.append(row)
    return rows


def gain_map_check(gm: GainMap, results: list[RunResult]) -> TableCheck:
    """The map is a fair stand-in for the experiment: at our gains its verdicts (ANFFC < NFC <
    CA per case and index) are the runs'. Fails too when our gains are not on the grid."""
    runs = _run_verdicts(results, gm.cases)
    on_grid = gm.ours_k in CA_K and gm.ours_nfc in NFC_VARIANTS
    ours = {} if not on_grid else {
        key: key not in gm.fails(gm.ours_k, gm.ours_nfc) for key in runs}
    held = sum(not gm.fails(k, n) for k in CA_K for n in NFC_VARIANTS)
    same = on_grid and ours == runs
    diff = [f"{key} map {'holds' if ours.get(key) else 'fails'}, runs "
            f"{'hold' if v else 'fail'}" for key, v in runs.items() if ours.get(key) != v]
    detail = (f"the ordering holds in {held} of {len(CA_K) * len(NFC_VARIANTS)} (CA k, NFC) "
              f"cells; ours (k = {gm.ours_k:g}, NFC {gm.ours_nfc or 'off the grid'}) "
              + ("gives the runs' verdicts" if same else "differs: " + "; ".join(diff)
                 if on_grid else "is not on the grid")
              + f" ({len(gm.values)} direct-plant runs)")
    return TableCheck(
        "gain map: at our baselines' gains (CA k, NFC scale) the direct-plant runs give the "
        "experiment's ordering verdicts", same, detail,
        title="ANFFC < NFC < CA over the baselines' unstated gains (C1/C2 × ITSE/ITAE)",
        caption="Rows CA gain k [1/s], columns the NFC's output scale [m/s] (normalised by "
        "eq. 21's factor; 'unnorm.' without it). Each cell: direct-plant runs (no bus, no "
        "e-puck wire, true poses; the same δ per case as the experiment's runs), on a "
        "coarse grid. Ours (the experiment file's choice) is marked; the paper gives "
        "neither gain.", columns=["CA k [1/s]", *(f"NFC {n}" for n in NFC_VARIANTS)],
        rows=_map_rows(gm), figure=FIGURE)


def gain_map_plot(gm: GainMap, folder: Path) -> Path:
    """Left: how many of the (case, index) orderings hold per cell, ours outlined; right:
    each case's ITSE of CA against k, the NFC variants and the ANFFC as levels."""
    import matplotlib.pyplot as plt

    nfcs = list(NFC_VARIANTS)
    total = 2 * len(gm.cases)
    grid = np.array([[total - len(gm.fails(k, n)) for n in nfcs] for k in CA_K])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    im = ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=total, origin="lower", aspect="auto")
    for i, k in enumerate(CA_K):
        for j, n in enumerate(nfcs):
            ax.text(j, i, f"{grid[i, j]}/{total}", ha="center", va="center")
            if k == gm.ours_k and n == gm.ours_nfc:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=3,
                                           ec="k"))
    ax.set_xticks(range(len(nfcs)), [f"NFC {n}" for n in nfcs])
    ax.set_yticks(range(len(CA_K)), [f"{k:g}" for k in CA_K])
    ax.set_xlabel("NFC output scale [m/s]")
    ax.set_ylabel("CA gain k [1/s]")
    ax.set_title("orderings holding (C1/C2 × ITSE/ITAE); ours boxed")
    fig.colorbar(im, ax=ax, label="orderings holding [1]")
    for c, color in zip(gm.cases, ("tab:blue", "tab:orange", "tab:green"), strict=False):
        bx.plot(CA_K, [gm.values[(c, f"CA k{k:g}")][0] for k in CA_K], "o-", color=color,
                label=f"{c} CA")
        for n, ls in zip(nfcs, ("--", "-.", ":", (0, (5, 1))), strict=False):
            bx.axhline(gm.values[(c, f"NFC {n}")][0], color=color, ls=ls, lw=1,
                       label=f"{c} NFC {n}")
        bx.axhline(gm.values[(c, "ANFFC")][0], color=color, lw=2.5, alpha=0.5,
                   label=f"{c} ANFFC")
    bx.set_yscale("log")
    bx.set_xlabel("CA gain k [1/s]")
    bx.set_ylabel("ITSE [m² s²]")
    bx.set_title("ITSE per variant (direct plant)")
    bx.legend(fontsize=6, ncol=2)
    fig.suptitle(f"{gm.experiment}: the baselines' unstated gains (direct-plant runs)")
    fig.tight_layout()
    path = folder / FIGURE
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
