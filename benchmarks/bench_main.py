"""Where the README's main command spends its time, per experiment, and its wall time.

**Attribution** (``--attribute``, the default): each experiment of the main command as its own
``hil run EXPERIMENT --backend sim --jobs 1`` in a fresh process (as the sequential command runs
it, but with its own start-up), with timers on the phases, each counted once:

* ``start-up``: the interpreter up to ``hil.cli`` being importable (Python itself, site);
* ``imports``: ``hil.cli`` and what the run imports before it loads the file (the parser, the
  studies, numpy, zenoh ...);
* ``load``: ``load_experiment`` (the YAML validated by the study's models);
* ``setup``: every run's bus, devices and pose source opened and closed (``run_one`` outside the
  loop and the scoring), the result folder and the guardian (``Runner.run``'s own work);
* ``loop``: every run's tick loop (``Runner._drive``: the ticks, the final stop and drain);
* ``scoring``: every run's tables read back, verified and scored (``Runner._score``);
* ``checks``: ``summary.json`` written after each run and at the end, with the study's checks
  (``Runner._write_summary``: P2's delay certificate is here);
* ``plots``: ``make_plots`` (matplotlib imported and the study's figures drawn);
* ``report``: the terminal report and ``report.html``;
* ``exit``: after the report until the process is gone (interpreter shutdown, atexit).

**Main command** (``--main``): the README's command itself, ``--jobs 1`` and ``--jobs N`` (N the
CPU count), interleaved, ``--repeat`` times each: median, min and max wall time.

Run: ``.venv/bin/python -m benchmarks.bench_main [--attribute] [--main] [--repeat 3]
[--experiments experiments/p1_formation.yaml ...]`` (both parts take minutes: the attribution
is the sequential command's time, the main part 2 × repeat commands).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PHASES = ("start-up", "imports", "load", "setup", "loop", "scoring", "checks", "plots", "report",
          "exit")
COLUMNS = (*PHASES, "other", "total", "cpu_loop", "cpu_plots", "cpu_total")


def main_command_experiments() -> list[str]:
    """The experiment files of the README's main command, in its order."""
    text = (ROOT / "README.md").read_text(encoding="utf-8").split("## What hil is")[0]
    main = re.findall(r"```bash\n(.+?)\n```", text, flags=re.S)[0]
    return re.findall(r"experiments/\S+\.yaml", main)


# ------------------------------------------------------------------------------ the child
def _child(experiment: str, out: str, report_to: str) -> int:
    """One ``hil run`` with the phases timed (wall clock, ``time.time()`` for the start-up)."""
    marks = {"python_up": time.time()}
    import hil.cli
    from hil import cli_run, html_report, report, runner
    from hil import experiment as experiment_module

    marks["imported"] = time.time()
    keys = ("load", "run", "run_one", "loop", "scoring", "checks", "plots", "report")
    totals, cpu = dict.fromkeys(keys, 0.0), dict.fromkeys(keys, 0.0)

    def timed(key: str, fn: Any) -> Any:
        def wrapper(*a: Any, **kw: Any) -> Any:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                totals[key] += time.perf_counter() - t0
                cpu[key] += time.process_time() - c0  # every thread of the process
        return wrapper

    for owner, name, key in ((runner.Runner, "run", "run"), (runner.Runner, "run_one", "run_one"),
                             (runner.Runner, "_drive", "loop"),
                             (runner.Runner, "_score", "scoring"),
                             (runner.Runner, "_write_summary", "checks")):
        setattr(owner, name, timed(key, getattr(owner, name)))
    # patched where the command looks them up (the module, and cli_run if it imported them)
    for key, modules, names in (("load", (experiment_module, cli_run), ("load_experiment",)),
                                ("plots", (report, cli_run), ("make_plots",)),
                                ("report", (report, html_report, cli_run),
                                 ("format_report", "write_report"))):
        for module in modules:
            for name in names:
                if hasattr(module, name):
                    setattr(module, name, timed(key, getattr(module, name)))
    code = hil.cli.main(["run", experiment, "--backend", "sim", "--out", out, "--overwrite",
                         "--no-progress", *(["--jobs", "1"] if _has_jobs(cli_run) else [])])
    marks["done"] = time.time()
    Path(report_to).write_text(json.dumps({"marks": marks, "totals": totals, "cpu": cpu,
                                           "code": code}), encoding="utf-8")
    return code


def _has_jobs(cli_run: Any) -> bool:
    return "--jobs" in (Path(cli_run.__file__).read_text(encoding="utf-8"))


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def attribute(experiment: str, folder: Path) -> dict[str, float]:
    """Seconds per phase of one experiment's ``hil run`` in its own process; ``cpu_*`` the CPU
    seconds (all threads) of the loop, the plots and the whole process."""
    report = folder / "phases.json"
    cpu0 = _children_cpu()
    t0 = time.time()
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_main", "--child", experiment,
                           str(folder / "out"), str(report)], cwd=ROOT, capture_output=True,
                          text=True)
    t_end = time.time()
    if not report.exists():
        raise SystemExit(f"{experiment}: the child failed ({proc.returncode}): "
                         f"{proc.stderr.strip()[-500:]}")
    doc = json.loads(report.read_text(encoding="utf-8"))
    m, s = doc["marks"], doc["totals"]
    run_outside = s["run"] - s["run_one"] - s["checks"]  # folder, guardian
    phases = {
        "start-up": m["python_up"] - t0,
        "imports": m["imported"] - m["python_up"],
        "load": s["load"],
        "setup": s["run_one"] - s["loop"] - s["scoring"] + run_outside,
        "loop": s["loop"],
        "scoring": s["scoring"],
        "checks": s["checks"],
        "plots": s["plots"],
        "report": s["report"],
        "exit": t_end - m["done"],
    }
    whole = t_end - t0
    phases["other"] = whole - sum(phases.values())  # parsing, printing, index
    phases["total"] = whole
    phases.update(cpu_loop=doc["cpu"]["loop"], cpu_plots=doc["cpu"]["plots"],
                  cpu_total=_children_cpu() - cpu0)
    return phases


def run_attribution(experiments: list[str]) -> None:
    rows, per = [], {}
    for exp in experiments:
        with tempfile.TemporaryDirectory(prefix="bench-main-") as tmp:
            p = attribute(exp, Path(tmp))
        per[exp] = p
        rows.append([Path(exp).stem, *(p[k] for k in COLUMNS)])
        print(f"{Path(exp).stem}: {p['total']:.1f} s", flush=True)
    sums = {k: sum(p[k] for p in per.values()) for k in COLUMNS}
    rows.append(["(sum)", *sums.values()])
    rows.append(["(share of sum)", *(v / sums["total" if "cpu" not in k else "cpu_total"]
                                     for k, v in sums.items())])
    from benchmarks.report import emit

    emit("bench_main_attribution", ["experiment", *COLUMNS], rows,
         {"unit": "seconds of wall clock (cpu_*: CPU seconds), one experiment per process, one "
                 "after another",
          "experiments": experiments, "phases": per})


# ----------------------------------------------------------------------- the main command
def _command(experiments: list[str], out: Path, jobs: int) -> list[str]:
    return [sys.executable, "-m", "hil.cli", "run", *experiments, "--backend", "sim", "--out",
            str(out), "--overwrite", "--jobs", str(jobs)]


def run_main(experiments: list[str], repeat: int, jobs: int) -> None:
    walls: dict[int, list[float]] = {1: [], jobs: []}
    codes: dict[int, set[int]] = {1: set(), jobs: set()}
    with tempfile.TemporaryDirectory(prefix="bench-main-") as tmp:
        for rep in range(repeat):
            for n in ((1, jobs) if rep % 2 == 0 else (jobs, 1)):  # interleaved, order alternated
                t0 = time.perf_counter()
                proc = subprocess.run(_command(experiments, Path(tmp) / f"j{n}", n), cwd=ROOT,
                                      capture_output=True, text=True)
                walls[n].append(time.perf_counter() - t0)
                codes[n].add(proc.returncode)
                print(f"rep {rep + 1} --jobs {n}: {walls[n][-1]:.1f} s (exit {proc.returncode})",
                      flush=True)
    rows = [[f"--jobs {n}", statistics.median(w), min(w), max(w), len(w),
             ",".join(map(str, sorted(codes[n])))] for n, w in walls.items()]
    ratio = [a / b for a, b in zip(walls[1], walls[jobs], strict=True)]
    rows.append(["speed-up (paired)", statistics.median(ratio), min(ratio), max(ratio),
                 len(ratio), ""])
    from benchmarks.report import emit

    emit("bench_main", ["command", "median_s", "min_s", "max_s", "reps", "exit"], rows,
         {"experiments": experiments, "jobs": jobs, "walls_s": walls,
          "note": "the README's main command without the pip install, --out in a temp folder"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attribute", action="store_true", help="per-experiment phases")
    ap.add_argument("--main", action="store_true", help="the main command, --jobs 1 and N")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--experiments", nargs="+", default=None)
    ap.add_argument("--child", nargs=3, metavar=("EXPERIMENT", "OUT", "REPORT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        sys.exit(_child(*args.child))
    experiments = args.experiments or main_command_experiments()
    if args.attribute or not args.main:
        run_attribution(experiments)
    if args.main:
        run_main(experiments, args.repeat, args.jobs)


if __name__ == "__main__":
    main()
