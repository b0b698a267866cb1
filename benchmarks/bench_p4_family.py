"""P4 leader selection: how much the 12 published picks owe to the membership break-points.

Scores (published picks reproduced at the cases' initial states, tie_tol of the file) of the
figure-read sets (experiments/p4_leader_selection.yaml), the tuned alternative
(p4_leader_selection_tuned.yaml), the one-line heuristic (smallest |α|, then furthest along the
line), and N seeded sets of the family consistent with the figures
(hil/studies/p4_leader_selection/family.py). Also every pick's margin (winner − runner-up).

Usage: .venv/bin/python benchmarks/bench_p4_family.py [--n 200] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hil.experiment import load_experiment
from hil.studies.p4_leader_selection.family import family_hits, fis_picks, heuristic_picks

ROOT = Path(__file__).resolve().parent.parent / "experiments"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    out: dict[str, object] = {}
    for name in ("p4_leader_selection", "p4_leader_selection_tuned"):
        st = load_experiment(ROOT / f"{name}.yaml").study
        args = (st.cases, st.vehicles, st.paper, st.options.line_of_travel_rad)
        picks = fis_picks(st.fis_specs, *args, st.options.tie_tol)
        print(f"{name}: {sum(p.hit for p in picks)}/{len(picks)}")
        for p in picks:
            print(f"  {p.case} {p.fis}: ours {p.ours} published {p.published} "
                  f"margin {p.margin:.4f}{'' if p.hit else '  MISS'}")
        out[name] = {"hits": sum(p.hit for p in picks),
                     "margins": {f"{p.case}-{p.fis}": p.margin for p in picks}}
    st = load_experiment(ROOT / "p4_leader_selection.yaml").study
    args = (st.cases, st.vehicles, st.paper, st.options.line_of_travel_rad)
    heur = heuristic_picks(*args)
    print(f"heuristic: {sum(p.hit for p in heur)}/{len(heur)}")
    t0 = time.perf_counter()
    hits = family_hits(st.fis_specs, *args, st.options.tie_tol, a.n, a.seed)
    dt = time.perf_counter() - t0
    counts = np.bincount(hits, minlength=13)
    p5, p50, p95 = np.percentile(hits, [5, 50, 95])
    print(f"family ({a.n} sets, seed {a.seed}, {dt:.1f} s): median {p50:g}, 5-95 % "
          f"{p5:g}-{p95:g}, >= 11: {np.mean(hits >= 11) * 100:.1f} %, 12: "
          f"{np.mean(hits == 12) * 100:.1f} %")
    print("  hits: " + ", ".join(f"{k}: {c}" for k, c in enumerate(counts) if c))
    out.update({"heuristic_hits": sum(p.hit for p in heur), "family_n": a.n,
                "family_seed": a.seed, "family_counts": counts.tolist(),
                "family_median": p50, "family_p5": p5, "family_p95": p95})
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
