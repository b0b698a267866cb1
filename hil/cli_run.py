"""``hil run`` and ``hil report``: run an experiment file, or redo a result folder's report."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.errors import HilError
from hil.foxglove_channels import DEFAULT_LIVE
from hil.run_many import (
    Done,
    Job,
    estimated_cost_s,
    exit_code,
    run_experiment,
    run_pool,
    study_of,
)

if TYPE_CHECKING:
    from hil.experiment import Experiment


def register(sub: Any) -> None:
    run = sub.add_parser(
        "run", help="run an experiment (every case under every controller)",
        description="Run an experiment file: every case under every controller, each in its own "
                    "result folder, then print our metrics beside the paper's and draw the "
                    "plots. Exit code 0: completed and every paper check passed; 1: a check "
                    "failed or a run failed; 2: bad input; 130: interrupted.")
    run.add_argument("experiments", type=Path, nargs="+", metavar="EXPERIMENT",
                     help="experiment YAML file(s), e.g. experiments/p1_formation.yaml")
    run.add_argument("--backend", choices=("sim", "hardware"), default="sim",
                     help="sim: protocol-level fakes on simulated plants (default); hardware: "
                          "the devices named in --lab")
    run.add_argument("--lab", type=Path, help="lab file naming each robot's device (hardware)")
    run.add_argument("--out", type=Path,
                     help="result folder (default results/<experiment>; with several "
                          "experiments, OUT/<experiment>)")
    run.add_argument("--seed", type=_seed, help="override the experiment's seed (an integer >= 0)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an earlier result in the output folder (otherwise refused)")
    run.add_argument("--realtime", action="store_true",
                     help="pace the simulated backend by the wall clock, as the lab runs")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    run.add_argument("--jobs", type=_jobs_arg, metavar="N",
                     help="experiments run at once, each in its own process (default: the "
                          "CPU count on the simulated backend; 1 with --realtime, and the only "
                          "choice with --backend hardware or --live); their reports are "
                          "printed in the order given, their metrics are those of --jobs 1")
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar (default: only on a terminal)")
    run.add_argument("--live", nargs="?", const=DEFAULT_LIVE, metavar="HOST:PORT",
                     help="serve the run live to Foxglove (WebSocket) while it goes: poses, "
                          "arena, camera, events, states, commands (default "
                          f"{DEFAULT_LIVE}; give a lab host's address to serve beyond this "
                          "machine; port 0: any free port, printed)")
    _placement_options(run)
    run.set_defaults(func=_run)

    rep = sub.add_parser("report", help="recompute metrics, checks and plots of a result folder",
                         description="Regenerate summary.json's metrics and checks, the "
                                     "plots and report.html from a result folder's recorded "
                                     "tables. A folder of experiments (what `hil run A B "
                                     "--out DIR` writes) gets each redone and an index.html.")
    rep.add_argument("folder", type=Path, help="an experiment's result folder, or a folder of "
                                               "them")
    rep.set_defaults(func=_report)


def _placement_options(run: Any) -> None:
    """Where a run's agents and threads go."""
    run.add_argument("--agents", choices=("inline", "process", "external"), default="inline",
                     help="where the robots' agents run: in this process (default), one `hil "
                          "agent` process per robot started here (process), or started by hand "
                          "on any host: `hil agent --run RUN_ID --robot NAME` (external)")
    run.add_argument("--agent-processes", type=_positive_int, metavar="P",
                     help="with --agents process: share the robots among P processes")
    run.add_argument("--join-timeout", type=_positive_float, metavar="S",
                     help="how long agent processes may take to join [s] (default 30, or 300 "
                          "with --agents external)")
    run.add_argument("--bus-watch", choices=("off", "logins", "acl"), default="logins",
                     help="which refusals of the run's router become events: sessions turned "
                          "away (logins, default: no cost per sample), also puts its ACL drops "
                          "(acl: zenoh then traces every message, a cost per sample), or none")
    run.add_argument("--cpu", type=_cpu_arg, metavar="N",
                     help="pin the run's process to CPU N (Linux; with --jobs 1): in lockstep "
                          "a period's hand-offs between threads (the runner, a fake's own "
                          "thread) then wake no idle CPU, e.g. P3 through CAN 8x -> 13x real "
                          "time on a 2-core VM")


def _ranged(kind: Callable[[str], Any], ok: Callable[[Any], bool], why: str
            ) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` if ``ok`` of it, else ``why`` (``{}``: the value)."""
    noun = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not {noun}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(why.format(value))
        return value
    return parse


_seed = _ranged(int, lambda v: 0 <= v < 2 ** 63, "{} is not in 0 … 2**63 - 1")
_positive_int = _ranged(int, lambda v: v >= 1, "{} is not >= 1")
_positive_float = _ranged(float, lambda v: 0 < v < 1e6, "{} is not in (0, 1e6)")
_jobs_arg = _ranged(int, lambda v: v >= 1, "{}: at least 1 experiment at a time")
_cpu_arg = _ranged(int, lambda v: v >= 0, "{} is not a CPU number (0, 1, …)")


def _n_workers(args: argparse.Namespace, n_experiments: int) -> int:
    """How many experiments run at once: one lab's robots, or one live server, take one."""
    shared = "--backend hardware" if args.backend == "hardware" else \
        "--live" if args.live is not None else None
    if args.jobs is None:
        wanted = 1 if shared or args.realtime else os.cpu_count() or 1
    elif args.jobs > 1 and shared:
        raise HilError(f"--jobs {args.jobs}: {shared} runs one experiment at a time (its "
                       "robots or its live server are shared by them)")
    else:
        wanted = args.jobs
    n = min(wanted, n_experiments)
    if args.cpu is not None:
        from hil.affinity import check_cpu

        check_cpu(args.cpu)  # before any result folder is made
        if n > 1:
            raise HilError(f"--cpu {args.cpu} pins one process: it takes --jobs 1 (here {n} "
                           "experiments would run at once)")
    return n


def _run(args: argparse.Namespace) -> int:
    from hil.experiment import load_experiment
    from hil.foxglove_channels import parse_live, stop_live_servers

    experiments = [load_experiment(path) for path in args.experiments]  # all valid, or none run
    seen: dict[str, Path] = {}
    for exp, path in zip(experiments, args.experiments, strict=True):
        if exp.name in seen:
            raise HilError(f"{path}: experiment '{exp.name}' is also {seen[exp.name]}: each "
                           "experiment of one command needs its own name (its result folder)")
        seen[exp.name] = path
    if args.live is not None:
        parse_live(args.live)  # a bad address is bad input before anything runs
    n_workers = _n_workers(args, len(experiments))
    try:
        return _run_all(args, experiments, n_workers)
    finally:
        stop_live_servers()


def _job(args: argparse.Namespace, exp: Experiment, n_experiments: int, n_workers: int) -> Job:
    from hil.runner import RunOptions

    if args.out is None:
        out = Path("results") / exp.name
    else:
        out = args.out / exp.name if n_experiments > 1 else args.out
    # several processes' bars on one terminal garble each other: none unless asked for
    progress = args.progress if n_workers == 1 or args.progress is not None else False
    options = RunOptions(backend=args.backend, out=out, seed=args.seed, realtime=args.realtime,
                         lab=args.lab, progress=progress, overwrite=args.overwrite,
                         live=args.live, agents=args.agents,
                         agent_processes=args.agent_processes,
                         join_timeout_s=args.join_timeout, bus_watch=args.bus_watch,
                         cpu=args.cpu)
    return Job(path=exp.path, study=study_of(exp), options=options, plots=not args.no_plots,
               cost_s=estimated_cost_s(exp))


def _run_all(args: argparse.Namespace, experiments: list[Experiment], n_workers: int) -> int:
    jobs = [_job(args, exp, len(experiments), n_workers) for exp in experiments]
    codes, pages = [], []
    if n_workers == 1:
        for job, exp in zip(jobs, experiments, strict=True):
            done = run_experiment(job, exp, print)
            pages.append((job.options.out, done.summary))
            codes.append(done.code)
            if done.code == 130:
                break
    else:
        def report(i: int, done: Done | None) -> None:
            if done is not None:
                print(done.text, flush=True)
                pages.append((jobs[i].options.out, done.summary))
                codes.append(done.code)

        if run_pool(jobs, n_workers, report):
            codes.append(130)  # signalled: what did not run is not a success
    if len(experiments) > 1:
        from hil.html_report import write_index

        print(f"index: {write_index(args.out or Path('results'), pages)}")
    return max(codes, default=130)  # none ran: the command was stopped first


def _experiment_folders(folder: Path) -> list[Path]:
    """``folder`` itself if it holds a summary.json, else its subfolders that do."""
    if (folder / "summary.json").exists():
        return [folder]
    found = sorted(d for d in folder.iterdir() if (d / "summary.json").exists()) \
        if folder.is_dir() else []
    if not found:
        raise HilError(f"{folder}: no summary.json here or in its subfolders (is this a hil "
                       "result folder?)")
    return found


def _report(args: argparse.Namespace) -> int:
    from hil.html_report import write_index, write_report
    from hil.report import format_report, regenerate

    folders = _experiment_folders(args.folder)
    codes, pages = [], []
    for folder in folders:
        summary, plots = regenerate(folder)
        print(format_report(summary))
        if plots:
            print(f"\nplots: {', '.join(str(p) for p in plots)}")
        print(f"report: {write_report(folder, summary)}\n")
        pages.append((folder, summary))
        codes.append(exit_code(summary))
    if folders != [args.folder]:
        print(f"index: {write_index(args.folder, pages)}")
    return max(codes)
