"""``hil train-feedforward``: identify paper P3's 4-10-2 feed-forward network from a recorded run.

Inputs are the measured (θ1, θ̇1, θ2, θ̇2) of ``states.csv``, targets the torques the motion card
applied (``applied_tau{1,2}_nm`` of ``commands.csv``, else ``tau{1,2}_nm``), matched by tick; the
first ``--skip-s`` seconds (the initial-error transient) are left out.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError


def register(sub: Any) -> None:
    p = sub.add_parser("train-feedforward",
                       help="train P3's ANN feed-forward from a recorded open-loop or PD run",
                       description="Train the 4-10-2 tanh feed-forward network of paper P3 "
                                   "(inputs θ1, θ̇1, θ2, θ̇2; outputs τ_FF1, τ_FF2) by "
                                   "Levenberg-Marquardt least squares from a run folder "
                                   "(states.csv + commands.csv) and report the identification "
                                   "error.")
    p.add_argument("result_dir", type=Path, metavar="RESULT_DIR",
                   help="a run folder (states.csv, commands.csv), or an experiment's output "
                        "folder holding exactly one '*-PD' or '*-open_loop' run")
    p.add_argument("-o", "--output", type=Path, required=True, help="the .npz file to write")
    p.add_argument("--robot", default="arm", help="robot name in the tables (default: arm)")
    p.add_argument("--skip-s", type=float, default=2.0,
                   help="leave out the first seconds (initial-error transient; default 2)")
    p.add_argument("--hidden", type=int, default=10, help="hidden neurons (paper: 10)")
    p.add_argument("--seed", type=int, default=0, help="initial-weight seed (default 0)")
    p.add_argument("--max-nfev", type=int, default=2000,
                   help="Levenberg-Marquardt evaluation budget (default 2000)")
    p.set_defaults(func=_train)


def find_run_folder(path: Path) -> Path:
    """``path`` itself if it holds the tables, else its single PD / open-loop run folder."""
    if (path / "states.csv").is_file():
        return path
    if not path.is_dir():
        raise HilError(f"{path}: no such result folder")
    found = sorted(d for d in path.iterdir()
                   if d.is_dir() and (d / "states.csv").is_file()
                   and d.name.lower().endswith(("-pd", "-open_loop", "-openloop")))
    if len(found) != 1:
        names = ", ".join(d.name for d in found) or "none"
        raise HilError(f"{path}: expected one '*-PD' or '*-open_loop' run folder, found {names}; "
                       "name the run folder itself")
    return found[0]


def training_data(folder: Path, robot: str = "arm", skip_s: float = 2.0) \
        -> tuple[np.ndarray, np.ndarray]:
    """(x, y): x = (θ1, θ̇1, θ2, θ̇2) [rad, rad/s], y = applied (τ1, τ2) [N·m], matched by tick."""
    from hil.recorder import read_table

    tables = {}
    for name in ("states", "commands"):
        path = folder / f"{name}.csv"
        if not path.is_file():
            raise HilError(f"{path}: no such file")
        t = read_table(path)
        if robot not in t:
            raise HilError(f"{path}: no rows for robot '{robot}' (has: {', '.join(t) or 'none'})")
        tables[name] = t[robot]
    s, c = tables["states"], tables["commands"]
    need_s = ("tick", "t", "q1_rad", "dq1_rad_s", "q2_rad", "dq2_rad_s")
    for col in need_s:
        if col not in s:
            raise HilError(f"{folder / 'states.csv'}: column '{col}' missing")
    keys = []
    for j in ("1", "2"):
        key = f"applied_tau{j}_nm" if f"applied_tau{j}_nm" in c else f"tau{j}_nm"
        if key not in c:
            raise HilError(f"{folder / 'commands.csv'}: column 'tau{j}_nm' missing")
        keys.append(key)
    if "tick" not in c:
        raise HilError(f"{folder / 'commands.csv'}: column 'tick' missing")
    s_idx = {int(k): i for i, k in enumerate(s["tick"])}
    rows = [(s_idx[int(k)], i) for i, k in enumerate(c["tick"]) if int(k) in s_idx]
    si = np.array([r[0] for r in rows], dtype=int)
    ci = np.array([r[1] for r in rows], dtype=int)
    keep = s["t"][si] >= skip_s
    si, ci = si[keep], ci[keep]
    x = np.column_stack([s["q1_rad"][si], s["dq1_rad_s"][si], s["q2_rad"][si],
                         s["dq2_rad_s"][si]])
    y = np.column_stack([c[keys[0]][ci], c[keys[1]][ci]])
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    return x[ok], y[ok]


def _train(args: argparse.Namespace) -> int:
    from hil.control.feedforward import train

    folder = find_run_folder(args.result_dir)
    x, y = training_data(folder, args.robot, args.skip_s)
    if len(x) < 50:
        raise HilError(f"{folder}: only {len(x)} usable samples after {args.skip_s:g} s")
    try:
        net = train(x, y, hidden=args.hidden, seed=args.seed, max_nfev=args.max_nfev)
    except ValueError as exc:
        raise HilError(f"{folder}: {exc}") from None
    args.output.parent.mkdir(parents=True, exist_ok=True)
    net.save(args.output)
    err = net(x) - y
    assert net.rms_error_nm is not None
    print(f"trained 4-{net.hidden}-2 feed-forward on {len(x)} samples of {folder}")
    for j in range(2):
        span = float(np.ptp(y[:, j])) or 1.0
        print(f"  joint {j + 1}: identification error RMS {net.rms_error_nm[j]:.4f} N·m, max "
              f"{np.max(np.abs(err[:, j])):.4f} N·m ({100 * net.rms_error_nm[j] / span:.1f} % of "
              f"the torque range)")
    print(f"wrote {args.output}")
    return 0
