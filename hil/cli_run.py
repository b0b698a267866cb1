"""``hil run`` and ``hil report``: run an experiment file, or redo a result folder's report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.experiment import load_experiment
from hil.foxglove_channels import DEFAULT_LIVE, parse_live, stop_live_servers
from hil.html_report import write_index, write_report
from hil.report import format_report, make_plots, regenerate
from hil.runner import Runner, RunOptions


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
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar (default: only on a terminal)")
    run.add_argument("--live", nargs="?", const=DEFAULT_LIVE, metavar="HOST:PORT",
                     help="serve the run live to Foxglove (WebSocket) while it goes: poses, "
                          "arena, camera, events, states, commands (default "
                          f"{DEFAULT_LIVE}; give a lab host's address to serve beyond this "
                          "machine; port 0: any free port, printed)")
    run.set_defaults(func=_run)

    rep = sub.add_parser("report", help="recompute metrics, checks and plots of a result folder",
                         description="Regenerate summary.json's metrics and checks, the "
                                     "plots and report.html from a result folder's recorded "
                                     "tables. A folder of experiments (what `hil run A B "
                                     "--out DIR` writes) gets each redone and an index.html.")
    rep.add_argument("folder", type=Path, help="an experiment's result folder, or a folder of "
                                               "them")
    rep.set_defaults(func=_report)


def _exit_code(summary: dict[str, Any]) -> int:
    if summary["status"] == "interrupted":
        return 130
    if summary["status"] != "completed":
        return 1
    return 0 if all(c["passed"] for c in summary["checks"]) else 1


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if not 0 <= value < 2 ** 63:
        raise argparse.ArgumentTypeError(f"{value} is not in 0 … 2**63 - 1")
    return value


def _run(args: argparse.Namespace) -> int:
    experiments = [load_experiment(path) for path in args.experiments]  # all valid, or none run
    seen: dict[str, Path] = {}
    for exp, path in zip(experiments, args.experiments, strict=True):
        if exp.name in seen:
            raise HilError(f"{path}: experiment '{exp.name}' is also {seen[exp.name]}: each "
                           "experiment of one command needs its own name (its result folder)")
        seen[exp.name] = path
    if args.live is not None:
        parse_live(args.live)  # a bad address is bad input before anything runs
    try:
        return _run_all(args, experiments)
    finally:
        stop_live_servers()


def _run_all(args: argparse.Namespace, experiments: list[Any]) -> int:
    codes, pages = [], []
    for exp in experiments:
        if args.out is None:
            out = Path("results") / exp.name
        else:
            out = args.out / exp.name if len(experiments) > 1 else args.out
        runner = Runner(exp, RunOptions(backend=args.backend, out=out, seed=args.seed,
                                        realtime=args.realtime, lab=args.lab,
                                        progress=args.progress, overwrite=args.overwrite,
                                        live=args.live))
        summary = runner.run()
        print(format_report(summary))
        if not args.no_plots:
            plots = make_plots(exp, out, summary)
            if plots:
                print(f"\nplots: {', '.join(str(p) for p in plots)}")
        print(f"report: {write_report(out, summary)}")
        pages.append((out, summary))
        print(f"results: {out}/ (summary.json, report.html, <case>-<controller>/states.csv, "
              "commands.csv, events.csv, recording.mcap)\n")
        codes.append(_exit_code(summary))
        if codes[-1] == 130:
            break
    if len(experiments) > 1:
        print(f"index: {write_index(args.out or Path('results'), pages)}")
    return max(codes)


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
    folders = _experiment_folders(args.folder)
    codes, pages = [], []
    for folder in folders:
        summary, plots = regenerate(folder)
        print(format_report(summary))
        if plots:
            print(f"\nplots: {', '.join(str(p) for p in plots)}")
        print(f"report: {write_report(folder, summary)}\n")
        pages.append((folder, summary))
        codes.append(_exit_code(summary))
    if folders != [args.folder]:
        print(f"index: {write_index(args.folder, pages)}")
    return max(codes)
