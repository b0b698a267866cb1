"""The experiments of one ``hil run`` command: each run, scored, drawn and reported, here or in a
pool of worker processes (``--jobs N``), its output printed in the order given.

A worker is spawned (no forked Zenoh runtime), in its own process group: a signal to the command
(Ctrl-C, SIGTERM, SIGHUP) is forwarded once to every worker, whose runner stops its robots and
ends its run ``interrupted``, as the same signal does to a sequential run. Experiments not yet
started are not run. A worker whose command dies (SIGKILL) interrupts its run the same way.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError, Future
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Protocol

from hil.errors import HilError

if TYPE_CHECKING:
    from hil.experiment import Experiment
    from hil.runner import Runner, RunOptions

RESULT_FILES = ("summary.json, report.html, <case>-<controller>/states.csv, commands.csv, "
                "events.csv, recording.mcap")


@dataclass(frozen=True)
class Job:
    """One experiment of the command, as a worker gets it (it loads the file again)."""

    path: Path
    #: The study's registered name and ``module:Class``: one registered at run time (a test's
    #: fixture) is registered in the worker too.
    study: tuple[str, str]
    options: RunOptions
    plots: bool = True
    #: ``estimated_cost_s`` of the experiment: the pool starts the costliest first.
    cost_s: float = 0.0


@dataclass
class Done:
    """What the command prints for one experiment, and what its index and exit code need."""

    summary: dict[str, Any]
    text: str
    code: int


def exit_code(summary: dict[str, Any]) -> int:
    if summary["status"] == "interrupted":
        return 130
    if summary["status"] != "completed":
        return 1
    return 0 if all(c["passed"] for c in summary["checks"]) else 1


def estimated_cost_s(exp: Experiment) -> float:
    """A rough cost of ``exp`` [CPU s], known before anything has run: per run 0.4 s (bus,
    devices, scoring, plots), per period 0.5 ms and 0.75 ms per robot, and 35 ms per camera
    frame rendered and tracked (fitted to the main command's experiments on the sim backend)."""
    per_tick = 0.5e-3 + 0.75e-3 * len(exp.setup.robots) + \
        (35e-3 if exp.pose.kind.name == "camera" else 0.0)
    return len(exp.study.runs()) * (0.4 + exp.setup.ticks * per_tick)


def study_of(exp: Experiment) -> tuple[str, str]:
    cls = type(exp.study)
    return exp.doc["study"].as_str(), f"{cls.__module__}:{cls.__qualname__}"


class _Flag(Protocol):
    def set(self) -> None: ...
    def is_set(self) -> bool: ...


_current: Runner | None = None  # this process's runner, made or running: a signal reaches it
#: Set in a worker by the command (signalled, or an experiment interrupted) and by a signal to
#: the worker between runs: jobs not started by then are not run (never set in the command).
_stop: _Flag = threading.Event()
_stop_cause = ""  # the signal that set it


def run_experiment(job: Job, exp: Experiment, emit: Callable[[str], None]) -> Done:
    """Run ``exp``, print its report (``emit``), draw its plots, write report.html."""
    global _current
    from hil.html_report import write_report
    from hil.report import format_report, make_plots
    from hil.runner import Runner

    runner = Runner(exp, job.options)
    _current = runner
    if _stop.is_set():  # signalled while it was being made: it stops at its first tick
        runner.interrupt.set(_stop_cause or "the stop of the command")
    try:
        summary = runner.run()
    finally:
        _current = None
    out = job.options.out
    lines = [format_report(summary)]
    emit(lines[-1])
    if job.plots:
        plots = make_plots(exp, out, summary)
        if plots:
            lines.append(f"\nplots: {', '.join(str(p) for p in plots)}")
            emit(lines[-1])
    lines.append(f"report: {write_report(out, summary)}")
    emit(lines[-1])
    lines.append(f"results: {out}/ ({RESULT_FILES})\n")
    emit(lines[-1])
    return Done(summary, "\n".join(lines), exit_code(summary))


# ------------------------------------------------------------------------- the worker side
def _on_signal(signum: int, frame: FrameType | None) -> None:
    """Between runs: remembered, and passed to a runner that is made but not yet running."""
    global _stop_cause
    _stop_cause = signal.Signals(signum).name
    _stop.set()
    if _current is not None:
        _current.interrupt.set(_stop_cause)


def _worker_init(stop: _Flag) -> None:
    global _stop
    _stop = stop
    os.setpgrp()  # a terminal's Ctrl-C reaches the command, which forwards it once
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signal.signal(getattr(signal, name), _on_signal)
    threading.Thread(target=_watch_parent, daemon=True, name="hil-run-parent-watch").start()
    atexit.register(_leave)


def _leave() -> None:
    """A worker's exit, once the pool is shut down (its results sent, its files closed): at
    once, without the interpreter's teardown of what its runs and plots left (≈0.5 s per
    experiment it ran), for which the command waits before it writes the index."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _watch_parent(grace_s: float = 60.0) -> None:
    """The command died (SIGKILL): this worker's run stops as on Ctrl-C, and the worker leaves
    (the other workers hold the job queue open: it would wait for work for ever)."""
    import multiprocessing
    from multiprocessing.connection import wait

    parent = multiprocessing.parent_process()
    if parent is None:
        return
    wait([parent.sentinel])
    _stop.set()
    if _busy.is_set():
        os.kill(os.getpid(), signal.SIGINT)
        _idle.wait(grace_s)
    os._exit(1)


_busy, _idle = threading.Event(), threading.Event()  # a job is under way; it is not


def _work(job: Job) -> Done | None:
    """A worker's job; None when the command was stopped before it began."""
    if _stop.is_set():
        return None
    from drivers.errors import DeviceError
    from hil.experiment import load_experiment
    from hil.studies import register_study

    register_study(*job.study)
    _idle.clear()
    _busy.set()
    try:
        exp = load_experiment(job.path)
        if _stop.is_set():
            return None
        return run_experiment(job, exp, lambda text: None)
    except (HilError, DeviceError) as exc:
        raise HilError(str(exc)) from None  # its own type may not unpickle in the command
    finally:
        _busy.clear()
        _idle.set()


# ----------------------------------------------------------------------- the command side
def run_pool(jobs: Sequence[Job], n_workers: int,
             on_done: Callable[[int, Done | None], None]) -> bool:
    """Every job on ``n_workers`` processes; ``on_done(i, done)`` in the jobs' order (None: not
    run). True when the command was signalled. An error of a job is raised after the jobs
    before it are reported; the jobs not started by then are not run."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    # the costliest first (LPT), so that no long one starts last; printed in the order given
    order = sorted(range(len(jobs)), key=lambda i: -jobs[i].cost_s)
    futures: list[Future[Done | None]] = []  # filled before any job can start
    with _forwarding(futures, stop) as signalled, \
            ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_worker_init,
                                initargs=(stop,)) as pool:
        submitted = {i: pool.submit(_work, jobs[i]) for i in order}
        futures += [submitted[i] for i in range(len(jobs))]
        for fut in futures:
            fut.add_done_callback(lambda f: _stop_rest_after(f, futures, stop))
        for i, fut in enumerate(futures):
            try:
                done = fut.result()
            except CancelledError:
                done = None
            except BaseException:
                _cancel(futures, stop)
                raise
            on_done(i, done)
    return signalled.is_set()


def _stop_rest_after(fut: Future[Done | None], futures: list[Future[Done | None]],
                     stop: _Flag) -> None:
    """An interrupted experiment (``hil stop``) ends the command as in a sequential run: the
    experiments not started are not run."""
    if fut.cancelled() or fut.exception() is not None:
        return
    done = fut.result()
    if done is not None and done.code == 130:
        _cancel(futures, stop)


def _cancel(futures: list[Future[Done | None]], stop: _Flag) -> None:
    stop.set()  # a job already queued to a worker cannot be cancelled: the worker skips it
    for f in futures:
        f.cancel()


@contextmanager
def _forwarding(futures: list[Future[Done | None]], stop: _Flag) -> Iterator[threading.Event]:
    """SIGINT, SIGTERM and SIGHUP: pending experiments cancelled, the signal sent on to every
    worker (a second one too: the runner then stops at once, as it does in one process)."""
    import multiprocessing

    signalled = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        signalled.set()
        _cancel(futures, stop)
        for proc in multiprocessing.active_children():
            if proc.pid is not None:
                try:
                    os.kill(proc.pid, signum)
                except ProcessLookupError:
                    pass

    names = ("SIGINT", "SIGTERM", "SIGHUP")
    old = {name: signal.signal(getattr(signal, name), handler) for name in names}
    try:
        yield signalled
    finally:
        for name, previous in old.items():
            signal.signal(getattr(signal, name), previous)
