"""``hil run A B --jobs N``: each experiment in its own worker process, with the metrics, plots
(pixels), printed order, exit code and index of a sequential run; a signal to the command
stops every worker's run cleanly, and experiments not yet started are not run."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_cli_run import LAUNCH

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "example_follow.yaml"


def _hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", LAUNCH, "run", *args], capture_output=True,
                          text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "MPLBACKEND": "Agg"})


def _example(folder: Path, name: str, extra: str = "") -> Path:
    path = folder / f"{name}.yaml"
    path.write_text(f"extends: {EXAMPLE}\nexperiment: {name}\nduration_s: 3\n{extra}",
                    encoding="utf-8")
    return path


def _comparable(summary: dict) -> dict:
    """A summary without what differs between two runs of the same seed (wall time)."""
    runs = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in summary["runs"]]
    return {**summary, "runs": runs}


@pytest.fixture(scope="module")
def both(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess[str],
                                    subprocess.CompletedProcess[str]]:
    """Two example experiments (the second fails a check: exit 1), --jobs 1 and --jobs 2."""
    tmp = tmp_path_factory.mktemp("jobs")
    files = [str(_example(tmp, "ex_a")),
             str(_example(tmp, "ex_b", "checks: {converged_gap_error_m: 1.0e-12}\n"))]
    seq, par = tmp / "seq", tmp / "par"
    return seq, par, _hil(*files, "--out", str(seq), "--jobs", "1"), \
        _hil(*files, "--out", str(par), "--jobs", "2")


def test_same_metrics_checks_and_exit_code_as_sequential(both):
    seq, par, p_seq, p_par = both
    assert p_seq.returncode == 1, p_seq.stderr
    assert p_par.returncode == 1, p_par.stderr  # the max: ex_a passes, ex_b fails a check
    for name in ("ex_a", "ex_b"):
        a = json.loads((seq / name / "summary.json").read_text())
        b = json.loads((par / name / "summary.json").read_text())
        assert _comparable(a) == _comparable(b)
        for table in ("states.csv", "commands.csv"):
            for run in a["runs"]:
                assert (seq / name / run["folder"] / table).read_bytes() == \
                    (par / name / run["folder"] / table).read_bytes()


def test_same_plot_pixels_as_sequential(both):
    import matplotlib.image as mpimg
    import numpy as np

    seq, par, _, _ = both
    pngs = sorted(p.relative_to(seq) for p in seq.glob("*/*.png"))
    assert pngs and pngs == sorted(p.relative_to(par) for p in par.glob("*/*.png"))
    for png in pngs:
        assert np.array_equal(mpimg.imread(seq / png), mpimg.imread(par / png)), png


def test_reports_printed_in_the_order_given_and_an_index(both):
    seq, par, p_seq, p_par = both
    out = p_par.stdout
    assert out.index("ex_a on the sim backend") < out.index("ex_b on the sim backend") < \
        out.index("index:")
    # the same text as the sequential command, but for the folders
    assert out.replace(str(par), "OUT") == p_seq.stdout.replace(str(seq), "OUT")
    assert (par / "index.html").is_file()
    assert "ex_a/report.html" in (par / "index.html").read_text()


def test_the_estimate_the_pool_orders_by_needs_no_earlier_run():
    """Longest first (LPT) from what the files say: the camera's frames make P1 costlier than on
    true poses, and P4's 1200 periods × 10 runs than P1's 100 × 10."""
    from hil.experiment import load_experiment
    from hil.run_many import estimated_cost_s

    cost = {name: estimated_cost_s(load_experiment(ROOT / "experiments" / f"{name}.yaml"))
            for name in ("p1_formation", "p1_formation_camera", "p4_formation_linear")}
    assert cost["p1_formation_camera"] > cost["p1_formation"]
    assert cost["p4_formation_linear"] > cost["p1_formation"]


@pytest.mark.parametrize("args, message", [
    (["--jobs", "0"], "argument --jobs: 0: at least 1 experiment at a time"),
    (["--jobs", "two"], "argument --jobs: 'two' is not an integer"),
    (["--jobs", "2", "--backend", "hardware", "--lab", "lab.yaml"],
     "hil: error: --jobs 2: --backend hardware runs one experiment at a time"),
])
def test_bad_jobs(follow_yaml, args, message):
    proc = _hil(str(follow_yaml()), "--no-plots", *args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert message in proc.stderr.strip().splitlines()[-1]


def _long(folder: Path, name: str, text: str) -> Path:
    path = folder / f"{name}.yaml"
    path.write_text(text.replace("duration_s: 2.0", "duration_s: 60")
                    .replace("experiment: follow", f"experiment: {name}"))
    return path


def _start(follow_yaml, tmp_path: Path, names: list[str]) -> tuple[subprocess.Popen[str], Path]:
    """Wall-clock runs of the fixture study, two at a time, once the first two are ticking."""
    text = follow_yaml().read_text()
    files = [str(_long(tmp_path, n, text)) for n in names]
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, "run", *files, "--realtime",
                             "--jobs", "2", "--out", str(out), "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    for name in names[:2]:
        states = out / name / "C1-P" / "states.csv"
        while time.monotonic() < deadline and (not states.exists() or
                                               states.read_text().count("\n") < 6):
            time.sleep(0.05)
    return proc, out


def _stopped(run: Path) -> None:
    """The run's last command to every robot is the stop, and the stop is recorded."""
    with (run / "commands.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for robot in ("L", "F"):
        last = [r for r in rows if r["robot"] == robot][-1]
        assert last["stop"] == "1.0" and float(last["wheel_left_rad_s"]) == 0.0
    assert "interrupted" in (run / "events.csv").read_text()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_every_worker_run(follow_yaml, tmp_path, sig):
    proc, out = _start(follow_yaml, tmp_path, ["long_a", "long_b", "long_c"])
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    for name in ("long_a", "long_b"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["status"] == "interrupted"
        _stopped(out / name / "C1-P")
        assert f"stopped by {signal.Signals(sig).name}" in \
            (out / name / "C1-P" / "events.csv").read_text()
        assert f"{name} on the sim backend, seed 3: interrupted" in stdout
    assert not (out / "long_c").exists()  # not started: not run
    assert (out / "index.html").is_file()


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


def test_a_killed_command_stops_its_workers_runs(follow_yaml, tmp_path):
    proc, out = _start(follow_yaml, tmp_path, ["long_a", "long_b"])
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    for name in ("long_a", "long_b"):
        path = out / name / "summary.json"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and \
                json.loads(path.read_text())["status"] == "running":
            time.sleep(0.05)
        assert json.loads(path.read_text())["status"] == "interrupted"
        _stopped(out / name / "C1-P")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not all(_gone(pid) for pid in workers):
        time.sleep(0.05)
    assert workers and all(_gone(pid) for pid in workers)  # none left waiting for work
