"""P4 formation controller: the cost of one follower command and of each of its three FIS.

Times ``formation_command`` and ``MamdaniFIS.evaluate`` of the DR (28 rules), CR (7) and
Velocity (49) systems at the Table 11 tuning (resolution 201, as p4_formation_linear.yaml), on
inputs spread over the error universes.

Usage: .venv/bin/python benchmarks/bench_p4_engine.py [--n 3000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np

from hil.control.formation_p4 import FormationFIS, Tuning, formation_command


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000, help="calls per timing")
    ap.add_argument("--repeat", type=int, default=5, help="timings (the best is printed)")
    a = ap.parse_args()
    fis = FormationFIS(Tuning(e_dr_range_m=(-90.0, 1100.0), v_min_m_s=-10.0, v_max_m_s=10.0,
                              v_s_center_m_s=10.0 / 3.0, resolution=201))
    rng = np.random.default_rng(0)
    e_dr = rng.uniform(-150.0, 1200.0, a.n).tolist()
    e_cr = rng.uniform(-1000.0, 1100.0, a.n).tolist()
    v = rng.uniform(-10.0, 10.0, (a.n, 2)).tolist()
    pos = rng.uniform(-1000.0, 1000.0, (a.n, 2)).tolist()
    cases = {
        "dr_fis": lambda: [fis.dr_fis.evaluate(e_dr=e, v_leader=abs(s[0]))
                           for e, s in zip(e_dr, v, strict=True)],
        "cr_fis": lambda: [fis.cr_fis.evaluate(e_cr=e) for e in e_cr],
        "vel_fis": lambda: [fis.vel_fis.evaluate(v_fdr=s[0], v_fcr=s[1]) for s in v],
        "formation_command": lambda: [formation_command(fis, (p[0], p[1]), (0.0, 0.0),
                                                        (s[0], s[1]))
                                      for p, s in zip(pos, v, strict=True)],
    }
    for name, run in cases.items():
        best = min(timeit.repeat(run, number=1, repeat=a.repeat))
        print(f"{name:18s} {best / a.n * 1e6:8.1f} µs per call")


if __name__ == "__main__":
    main()
