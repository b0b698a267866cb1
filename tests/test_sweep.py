"""``hil sweep``: seeds × --set variants on the local process pool and on a Dask LocalCluster,
the aggregate (n, mean, sd, min, max; check pass rates), sweep.json as jobs finish, bad input."""

from __future__ import annotations

import json
import math
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.errors import HilError
from hil.sweep import aggregate, parse_seeds, parse_setting, split_values, stats

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "example_follow.yaml"
P1 = ROOT / "experiments" / "p1_formation.yaml"


def _sweep(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())


def _one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("hil: error: "), err
    return err


# ------------------------------------------------------------------------------- parsing
def test_seeds_ranges_and_lists():
    assert parse_seeds("1..5") == [1, 2, 3, 4, 5]
    assert parse_seeds("7") == [7]
    assert parse_seeds("1..3,10,20..21") == [1, 2, 3, 10, 20, 21]
    for bad in ("5..1", "x", "1..", "-1", "1..3,2"):
        with pytest.raises(HilError):
            parse_seeds(bad)


def test_set_values_are_yaml_and_commas_in_brackets_do_not_split():
    assert split_values("1,[2, 3],{a: 1, b: 2},'x,y'") == ["1", "[2, 3]", "{a: 1, b: 2}",
                                                          "'x,y'"]
    s = parse_setting("controllers.CA.k_1_s=1,2.5,true")
    assert s.key == "controllers.CA.k_1_s" and s.values == (1, 2.5, True)
    for bad in ("period_s", "=1", "seed=1,2", "extends=a.yaml", "a..b=1", "period_s=1,,2",
                "period_s=1,1"):
        with pytest.raises(HilError):
            parse_setting(bad)


def test_stats_and_aggregate():
    assert stats([1.0, 2.0, 3.0]) == {"n": 3, "mean": 2.0, "sd": 1.0, "min": 1.0, "max": 3.0}
    assert stats([4.0, float("nan")])["sd"] is None  # one finite value: no sd
    jobs = [{"variant": "base", "seed": s, "status": "completed",
             "runs": [{"run": "C1-CA", "case": "C1", "controller": "CA", "status": "completed",
                       "metrics": {"ITSE": float(s)}}],
             "checks": [{"name": "ok", "passed": s != 2}]} for s in (1, 2, 3)]
    jobs.append({"variant": "base", "seed": 4, "status": "pending"})
    agg = aggregate(jobs)["base"]
    assert agg["runs"]["C1-CA"]["metrics"]["ITSE"]["n"] == 3
    assert agg["checks"]["ok"] == {"n": 3, "passed": 2, "pass_rate": pytest.approx(2 / 3)}


# ---------------------------------------------------------------------------- bad input
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    out = str(tmp_path / "s")
    base = ["sweep", str(EXAMPLE), "--out", out]
    assert "5..1" in _one_line_error(capsys, [*base, "--seeds", "5..1"])
    assert "--jobs 0" in _one_line_error(capsys, [*base, "--jobs", "0"])
    err = _one_line_error(capsys, [*base, "--seeds", "1", "--set", "follow.gainx=1"])
    assert "experiment.yaml:" in err and "follow.gainx: unknown key" in err
    err = _one_line_error(capsys, [*base, "--seeds", "1", "--set", "period_s=0.1,-1"])
    assert "period_s: must be > 0" in err
    assert _sweep(Path(out))["status"] == "invalid"  # a sweep that never started, said so
    assert not (tmp_path / "s" / "period_s=-1" / "seed-1").exists()
    # the invalid sweep is replaced without --overwrite; no scheduler there: exit 2
    assert main([*base, "--seeds", "1", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hil: error: --scheduler tcp://127.0.0.1:1: cannot reach")


# ------------------------------------------------------------------------- the local pool
def test_pool_sweep_over_seeds_and_a_setting(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", str(EXAMPLE), "--seeds", "1..3", "--set", "follow.gap_m=0.1,0.15",
            "--jobs", "2", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "mean ± sd" in printed and "100 % (3/3)" in printed
    sweep = _sweep(out)
    assert sweep["status"] == "completed" and sweep["engine"] == "pool" and sweep["workers"] == 2
    assert sweep["jobs_done"] == sweep["jobs_total"] == 6
    assert {j["status"] for j in sweep["jobs"]} == {"completed"}
    assert set(sweep["aggregate"]) == {"follow.gap_m=0.1", "follow.gap_m=0.15"}
    for variant in sweep["aggregate"]:
        assert (out / variant / "experiment.yaml").read_text().count("extends:") == 1
        values = []
        for seed in (1, 2, 3):  # each job is an ordinary result folder
            summary = json.loads((out / variant / f"seed-{seed}" / "summary.json").read_text())
            assert summary["seed"] == seed and summary["status"] == "completed"
            values.append(next(r["metrics"]["rms_gap_error_m"] for r in summary["runs"]
                               if r["controller"] == "proportional"))
        s = sweep["aggregate"][variant]["runs"]["straight-proportional"]["metrics"][
            "rms_gap_error_m"]
        assert s["n"] == 3 and s["mean"] == pytest.approx(statistics.fmean(values))
        assert s["sd"] == pytest.approx(statistics.stdev(values), abs=1e-15)
        assert s["min"] == min(values) and s["max"] == max(values)
        assert sweep["aggregate"][variant]["checks"][
            "straight-none: the negative control does not converge"]["pass_rate"] == 1.0
    wide = sweep["aggregate"]["follow.gap_m=0.15"]["runs"]["straight-none"]["metrics"]
    narrow = sweep["aggregate"]["follow.gap_m=0.1"]["runs"]["straight-none"]["metrics"]
    assert wide["final_gap_error_m"]["mean"] != narrow["final_gap_error_m"]["mean"]
    assert (out / "sweep.png").stat().st_size > 1000
    # an earlier sweep is refused, as `hil run --out` refuses an earlier result
    assert "holds an earlier sweep" in _one_line_error(capsys, argv)


def test_sweep_json_says_which_jobs_are_done_when_stopped(tmp_path):
    out = tmp_path / "stopped"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "sweep", str(EXAMPLE),
                             "--seeds", "1..8", "--jobs", "1", "--out", str(out),
                             "--no-plots"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if _sweep(out)["jobs_done"] >= 1:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=90) == 130, proc.stderr.read() if proc.stderr else ""
    sweep = _sweep(out)
    assert sweep["status"] == "interrupted"
    done = [j for j in sweep["jobs"] if j["status"] == "completed"]
    assert 1 <= len(done) < 8
    assert all(j["status"] in ("completed", "interrupted", "pending", "cancelled")
               for j in sweep["jobs"])
    # a run's metrics count once it completed, even in the job the stop interrupted after it
    ran = [j for j in sweep["jobs"] if any(
        r["run"] == "straight-proportional" and r["status"] == "completed"
        for r in j.get("runs", []))]
    assert len(ran) >= len(done)
    assert sweep["aggregate"]["base"]["runs"]["straight-proportional"]["metrics"][
        "rms_gap_error_m"]["n"] == len(ran)


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True
    return "State:\tZ" in state


def test_a_killed_sweep_leaves_a_valid_file_and_no_worker_behind(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "sweep", str(EXAMPLE),
                             "--seeds", "1..30", "--jobs", "1", "--out", str(out),
                             "--no-plots"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if _sweep(out)["jobs_done"] >= 1:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert children, "the pool's worker"
    proc.kill()
    proc.wait(timeout=10)
    sweep = _sweep(out)  # valid JSON, saying which jobs are done, and whose process it was
    assert sweep["status"] == "running" and sweep["pid"] == proc.pid
    assert 1 <= sweep["jobs_done"] < 30
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not all(_gone(int(c)) for c in children):
        time.sleep(0.2)
    assert all(_gone(int(c)) for c in children), "a worker outlived its sweep"


# ------------------------------------------------------------------------- a Dask cluster
def test_dask_local_cluster_runs_p1_shortened(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                                  dashboard_address=None, host="127.0.0.1") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        code = main(["sweep", str(P1), "--seeds", "1..2", "--set", "duration_s=1",
                     "--scheduler", address, "--out", str(out), "--no-plots"])
    assert code == 1  # a 1 s run cannot show P1's ordering: its checks fail, as they should
    sweep = _sweep(out)
    assert sweep["status"] == "completed" and sweep["engine"] == "dask"
    assert [j["status"] for j in sweep["jobs"]] == ["completed", "completed"]
    runs = sweep["aggregate"]["duration_s=1"]["runs"]
    paper_runs = {f"{c}-{k}" for c in ("C1", "C2") for k in ("CA", "NFC", "ANFFC")}
    assert paper_runs <= set(runs)
    for entry in (runs[label] for label in paper_runs):
        for metric in ("ITSE", "ITAE"):
            s = entry["metrics"][metric]
            assert s["n"] == 2 and math.isfinite(s["mean"]) and s["sd"] is not None
    checks = sweep["aggregate"]["duration_s=1"]["checks"]
    assert checks["C1: ITSE ANFFC < NFC < CA"]["n"] == 2
    assert "ITSE" in capsys.readouterr().out
