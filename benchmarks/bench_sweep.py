"""``hil sweep`` of P1 over many seeds: mean ± sd of ITSE and ITAE per case and controller, on
the local process pool and (``--dask``) on a ``distributed.LocalCluster`` of as many workers.

The baseline in the same run is the jobs one after another: the sum of the jobs' own wall
times; the speed-up is that sum over the sweep's wall time (at most the number of workers,
less on a machine shared with other work). The figure (mean ± sd bars, the seeds as dots) is
copied to ``benchmarks/results/bench_sweep.png``.

Run: ``.venv/bin/python -m benchmarks.bench_sweep [--seeds 1..50] [--jobs N] [--dask]
[--set duration_s=2]`` (P1 is ~8 s of one core per seed).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.report import RESULTS, emit
from hil.sweep import parse_seeds, parse_setting, plan_sweep, plot_sweep, run_sweep

P1 = Path(__file__).resolve().parents[1] / "experiments" / "p1_formation.yaml"


def _one(engine: str, seeds: list[int], settings: list[Any], jobs: int,
         folder: Path) -> dict[str, Any]:
    plan = plan_sweep(P1, seeds, settings, folder / engine)
    t0 = time.perf_counter()
    if engine == "dask":
        from distributed import LocalCluster

        with LocalCluster(processes=True, n_workers=jobs, threads_per_worker=1,
                          dashboard_address=None, host="127.0.0.1") as cluster:
            sweep = run_sweep(plan, scheduler=cluster.scheduler_address)
    else:
        sweep = run_sweep(plan, n_jobs=jobs)
    sweep["bench_wall_s"] = time.perf_counter() - t0
    plot = plot_sweep(sweep, plan.out / "sweep.png")
    if plot is not None and engine == "pool":
        RESULTS.mkdir(parents=True, exist_ok=True)
        shutil.copy(plot, RESULTS / "bench_sweep.png")
    return sweep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1..50")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster")
    ap.add_argument("--set", dest="settings", action="append", default=[])
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    settings = [parse_setting(s) for s in args.settings]
    rows, extra = [], {}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for engine in ("pool", "dask") if args.dask else ("pool",):
            sweep = _one(engine, seeds, settings, args.jobs, Path(tmp))
            serial = sum(j.get("wall_time_s", 0.0) for j in sweep["jobs"])
            extra[engine] = {"wall_s": round(sweep["bench_wall_s"], 2),
                             "jobs_serial_s": round(serial, 2),
                             "speedup": round(serial / sweep["bench_wall_s"], 2),
                             "job_status": sweep["job_status"]}
            for vname, var in sweep["aggregate"].items():
                for entry in var["runs"].values():
                    m = entry["metrics"]
                    rows.append((engine, vname, entry["case"], entry["controller"],
                                 m["ITSE"]["n"], m["ITSE"]["mean"], m["ITSE"]["sd"] or 0.0,
                                 m["ITAE"]["mean"], m["ITAE"]["sd"] or 0.0))
                extra.setdefault("checks", {})[f"{engine}/{vname}"] = {
                    name: c["pass_rate"] for name, c in var["checks"].items()}
    extra.update(seeds=args.seeds, jobs=args.jobs, settings=args.settings)
    emit("bench_sweep", ("engine", "variant", "case", "controller", "n", "ITSE mean",
                         "ITSE sd", "ITAE mean", "ITAE sd"), rows, extra)
    for engine, e in extra.items():
        if isinstance(e, dict) and "wall_s" in e:
            print(f"{engine}: {e['wall_s']} s for the sweep, {e['jobs_serial_s']} s of jobs "
                  f"one after another: {e['speedup']}× on {args.jobs} worker(s)")


if __name__ == "__main__":
    main()
