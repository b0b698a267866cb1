"""``hil sweep``: one experiment over many seeds (and ``--set`` variants), in parallel."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.sweep import (
    SWEEP_FILE,
    format_sweep,
    parse_jobs,
    parse_seeds,
    parse_setting,
    plan_sweep,
    plot_sweep,
    run_sweep,
)

_DESCRIPTION = """\
Run an experiment over many seeds, and over every combination of --set values, in parallel:
each job is the ordinary runner (no plots) in its own result folder OUT/<variant>/seed-<n>/,
in a worker process, on loopback only. Then every metric is aggregated per variant, case and
controller (n, mean, sd, min, max) and every paper check gets its pass rate: OUT/sweep.json
(rewritten as each job ends: a killed sweep leaves a valid file saying which jobs are done),
a table here and OUT/sweep.png.

Locally the jobs run on a process pool (--jobs). Given --scheduler tcp://HOST:PORT they are
submitted to the workers of that Dask cluster (pip install 'hil[cluster]'); every worker needs
hil installed and OUT and the experiment files at the same paths (a shared filesystem).

Exit code 0: every job completed and every check passed in every job; 1: a job failed or a
check failed; 2: bad input; 130: interrupted."""

_EPILOG = """\
examples:
  hil sweep experiments/p1_formation.yaml --seeds 1..50
  hil sweep experiments/p1_formation.yaml --seeds 1..10 --set controllers.CA.k_1_s=1,2,3
  hil sweep experiments/example_follow.yaml --seeds 1..4 --set period_s=0.1,0.05 --jobs 2
  hil sweep experiments/p1_formation.yaml --seeds 1..50 --scheduler tcp://10.0.0.5:8786
"""


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="run an experiment over many seeds and settings in "
                                     "parallel, and aggregate",
                       description=_DESCRIPTION, epilog=_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", type=Path, metavar="EXPERIMENT", help="experiment YAML file")
    p.add_argument("--seeds", default="1..10", metavar="SEEDS",
                   help="seeds: FIRST..LAST, N, or a comma list of both (default 1..10)")
    p.add_argument("--set", dest="settings", action="append", default=[],
                   metavar="KEY=V1,V2,...",
                   help="sweep a dotted key of the experiment file over these YAML values "
                        "(e.g. controllers.CA.k_1_s=1,2,3 or period_s=0.1,0.05); repeat for "
                        "more keys: every combination runs")
    p.add_argument("--jobs", default=None, metavar="N",
                   help="jobs at a time on the local pool (default: the CPU count)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the jobs on this Dask scheduler's workers instead")
    p.add_argument("--out", type=Path, help="sweep folder (default results/<experiment>-sweep)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier sweep in the folder (otherwise refused)")
    p.add_argument("--no-plots", action="store_true", help="skip sweep.png")
    p.set_defaults(func=_sweep)


def _progress(entry: dict[str, Any], done: int, total: int) -> None:
    wall = entry.get("wall_time_s", 0.0)
    note = f": {entry['error']}" if entry.get("error") else ""
    print(f"[{done}/{total}] {entry['folder']} {entry['status']} ({wall:.1f} s){note}",
          file=sys.stderr, flush=True)


def _sweep(args: argparse.Namespace) -> int:
    seeds = parse_seeds(args.seeds)
    settings = [parse_setting(s) for s in args.settings]
    n_jobs = parse_jobs(args.jobs)
    plan = plan_sweep(args.experiment, seeds, settings, args.out, args.overwrite)
    engine = f"Dask at {args.scheduler}" if args.scheduler else f"{n_jobs} local process(es)"
    print(f"sweep {plan.name}: {len(plan.variants)} variant(s) × {len(seeds)} seed(s) = "
          f"{len(plan.jobs)} job(s) on {engine}", file=sys.stderr, flush=True)
    sweep = run_sweep(plan, n_jobs=n_jobs, scheduler=args.scheduler, on_job=_progress)
    print(format_sweep(sweep))
    if not args.no_plots:
        plot = plot_sweep(sweep, plan.out / "sweep.png")
        if plot is not None:
            print(f"\nplot: {plot}")
    print(f"sweep: {plan.out / SWEEP_FILE}; runs: {plan.out}/<variant>/seed-<n>/")
    if sweep["status"] == "interrupted":
        return 130
    if sweep["status"] != "completed":
        return 1
    checks = (c for var in sweep["aggregate"].values() for c in var["checks"].values())
    return 0 if all(c["passed"] == c["n"] for c in checks) else 1
