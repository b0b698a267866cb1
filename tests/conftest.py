"""Shared fixtures: a minimal study for runner tests, experiment files written to tmp_path, and
the README main command's experiments run once per test session (``main_run``).

Under pytest-xdist (pyproject's addopts: ``-n 2 --dist loadgroup``), the collection hook at the
end decides what runs where: each test file goes to one worker as a whole (its module-scoped
fixtures run once), except that every file whose tests depend on the wall clock (realtime runs,
stop/kill/SIGINT latency, heartbeat and CAN timers, pty timeouts) joins one group, so no two of
them ever run at the same time; the golden-metrics tests go one by one (each is one experiment).
"""

from __future__ import annotations

import fcntl
import fnmatch
import json
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from hil.studies import register_study

register_study("follow_fixture", "tests.study_fixture:FollowStudy")

ROOT = Path(__file__).resolve().parent.parent

FOLLOW_YAML = """\
experiment: follow
study: follow_fixture
period_s: 0.1
duration_s: 2.0
seed: 3
robots:
  L: {role: leader, model: p1_paper, initial: {x_m: 0.2}}
  F: {role: follower, model: p1_paper, initial: {x_m: 0.0}}
follow: {gain: 20}
"""


@pytest.fixture
def follow_yaml(tmp_path: Path):
    def write(extra: str = "", text: str = FOLLOW_YAML) -> Path:
        path = tmp_path / "follow.yaml"
        path.write_text(text + extra, encoding="utf-8")
        return path
    return write


# the README main command's experiments, each run once per session ------------------------------
#: The main-command runs drawn with their figures (tests look at these experiments' PNGs); the
#: others run with --no-plots (only their metrics and checks are read).
PLOTTED = frozenset({"p2_three_robots", "p2_four_robots", "p5_containment"})


@dataclass(frozen=True)
class MainRun:
    """One ``hil run experiments/<name>.yaml --backend sim --out folder`` of the main command."""

    name: str
    folder: Path
    returncode: int
    stderr: str

    @property
    def summary(self) -> dict:
        result: dict = json.loads((self.folder / "summary.json").read_text())
        return result


def _shared_dir(factory: pytest.TempPathFactory) -> Path:
    """One folder for the whole session: under xdist each worker's basetemp is a subfolder of
    the session's, so the workers share its parent; without xdist, the basetemp itself (its
    parent holds other sessions' folders)."""
    base = factory.getbasetemp()
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "main_runs"


@pytest.fixture(scope="session")
def main_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], MainRun]:
    """``main_run("p2_three_robots")``: that main-command experiment's result, run the first
    time any test (on any xdist worker) asks for it, in its own ``hil run`` process, exactly as
    the README's main command runs it (one experiment per command: its folder is --out). A lock
    file per experiment makes the other workers wait for that run instead of repeating it.
    Tests read the folder; those that change it work on a copy."""
    shared = _shared_dir(tmp_path_factory)
    shared.mkdir(parents=True, exist_ok=True)

    def get(name: str) -> MainRun:
        path = ROOT / "experiments" / f"{name}.yaml"
        assert path.is_file(), path
        folder, done = shared / name, shared / f"{name}.done.json"
        with (shared / f"{name}.lock").open("w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            if not done.exists():
                proc = subprocess.run(
                    [sys.executable, "-m", "hil.cli", "run", str(path), "--backend", "sim",
                     "--no-progress", *(() if name in PLOTTED else ("--no-plots",)),
                     "--out", str(folder)],
                    capture_output=True, text=True, timeout=900, cwd=ROOT,
                    env={**os.environ, "MPLBACKEND": "Agg"})
                done.write_text(json.dumps({"returncode": proc.returncode,
                                            "stderr": proc.stderr[-4000:]}))
        record = json.loads(done.read_text())
        return MainRun(name, folder, record["returncode"], record["stderr"])

    return get


# where each test runs under pytest-xdist ----------------------------------------------------------
#: Test files whose assertions depend on the wall clock: realtime runs, stop / kill / SIGINT
#: latency, heartbeat and SYNC/TPDO timers of the CAN fakes, pty and socket timeouts of the
#: e-puck fakes, elapsed-time bounds. They share one xdist group: one worker runs them one
#: after another (never two at once), as a serial run would, and first; the other worker's
#: tests give way to them (see ``pytest_runtest_setup``).
WALL_CLOCK = (
    "test_agent_process", "test_bus_scale", "test_bus_watch", "test_cia402_*", "test_cli_epuck",
    "test_cli_jobs", "test_cli_run", "test_clock", "test_config", "test_epuck_*", "test_faults",
    "test_hardware_path", "test_kill", "test_lab_check", "test_live", "test_p3_*", "test_scara_*",
    "test_stop", "test_study_p3",
)
#: Test files spread test by test (their experiments come from ``main_run``, shared by all).
UNGROUPED = ("test_golden_metrics",)
#: The files that take longest (whole experiments), handed out first after the wall-clock
#: group so that the last ones to finish are short (the order xdist hands work out in is the
#: order of collection: addopts has --no-loadscope-reorder).
LONGEST_FIRST = (
    "test_golden_metrics", "test_p1_end_to_end", "test_study_p2", "test_report_html",
    "test_study_p4_formation", "test_mutations_p1", "test_mutations_p5", "test_mutations_p2",
    "test_feedforward", "test_plots", "test_sweep", "test_mutations_p4", "test_study_p5",
)


def xdist_group_of(module: str) -> str | None:
    if any(fnmatch.fnmatch(module, pattern) for pattern in WALL_CLOCK):
        return "wall_clock"
    if module in UNGROUPED:
        return None
    return module


def _order(item: pytest.Item) -> int:
    module = item.path.stem
    if xdist_group_of(module) == "wall_clock":
        return 0
    return 1 + LONGEST_FIRST.index(module) if module in LONGEST_FIRST else 1 + len(LONGEST_FIRST)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("xdist"):
        return
    items.sort(key=_order)  # stable: each file's tests keep their order and stay together
    for item in items:
        group = xdist_group_of(item.path.stem)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


_GAVE_WAY = False


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Under xdist, a worker's first test outside the wall-clock group lowers that worker's CPU
    priority (nice +10, inherited by the runs it starts) for good: on two cores the other
    worker's wall-clock tests then run as on an idle machine, and this one takes the CPU time
    they leave (they mostly wait). The wall-clock group is its worker's first work unit."""
    global _GAVE_WAY
    if _GAVE_WAY or not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    if xdist_group_of(item.path.stem) != "wall_clock":
        os.nice(10)
        _GAVE_WAY = True
