"""Paper P1 through the whole loop: runner, Zenoh bus, devices, recorder, report.

The command a user runs, checked against the one-loop issue: both cases under CA, NFC and
ANFFC; the paper's ordering on ITSE and ITAE; identical results from the same seed; the result
folder; ``hil report`` regenerating the same figures from the recording.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hil.cli import main

ROOT = Path(__file__).resolve().parent.parent
P1 = ROOT / "experiments" / "p1_formation.yaml"

CONTROLS = ("NFC_eq21", "ANFFC_fixed")
#: the checks that pass on both the truth and the camera runs (the others are findings that fail
#: on the e-puck model: tests/test_study_p1.py EXPECTED_FAILING)
PAPER_CLAIMS = {f"{c}: {i} ANFFC < NFC < CA" for c in ("C1", "C2") for i in ("ITSE", "ITAE")} | {
    f"{c}: ANFFC formation error converges" for c in ("C1", "C2")}

pytestmark = pytest.mark.skipif(not P1.exists(), reason="P1 experiment file not present")


@pytest.fixture(scope="module")
def p1_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("p1")
    codes = [main(["run", str(P1), "--backend", "sim", "--out", str(base / name),
                   "--no-progress"]) for name in ("a", "b")]
    return base, codes


def test_completes_every_case_and_controller(p1_runs):
    base, codes = p1_runs
    summary = json.loads((base / "a" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["backend"] == "sim"
    got = {(r["case"], r["controller"]) for r in summary["runs"]}
    assert got == {(c, k) for c in ("C1", "C2")
                   for k in ("CA", "NFC", "ANFFC", "NFC_eq21", "ANFFC_fixed")}
    for run in summary["runs"]:
        assert set(run["metrics"]) >= {"ITSE", "ITAE"}
        assert set(run["paper"]) >= {"ITSE", "ITAE"} or run["controller"] in CONTROLS
    # exit code 1: some checks fail on the e-puck model (the findings of EXPECTED_FAILING in
    # tests/test_study_p1.py), the paper's ordering and convergence pass
    assert codes == [1, 1]


def test_paper_ordering_holds(p1_runs):
    base, _ = p1_runs
    summary = json.loads((base / "a" / "summary.json").read_text())
    by = {(r["case"], r["controller"]): r["metrics"] for r in summary["runs"]}
    for case in ("C1", "C2"):
        for index in ("ITSE", "ITAE"):
            assert by[(case, "ANFFC")][index] < by[(case, "NFC")][index] < \
                by[(case, "CA")][index]
    names = [c["name"] for c in summary["checks"]]
    assert any("ITSE" in n and "C1" in n for n in names)
    assert all(c["passed"] for c in summary["checks"] if c["name"] in PAPER_CLAIMS), \
        summary["checks"]


def test_same_seed_identical_metrics_and_tables(p1_runs):
    base, _ = p1_runs
    a = json.loads((base / "a" / "summary.json").read_text())
    b = json.loads((base / "b" / "summary.json").read_text())
    assert [r["metrics"] for r in a["runs"]] == [r["metrics"] for r in b["runs"]]
    for run in a["runs"]:
        for table in ("states.csv", "commands.csv", "events.csv"):
            fa = base / "a" / run["folder"] / table
            fb = base / "b" / run["folder"] / table
            assert fa.read_bytes() == fb.read_bytes(), fa


def test_result_folder_has_tables_recording_and_plots(p1_runs):
    base, _ = p1_runs
    folder = base / "a"
    assert list(folder.glob("*.png")), "no plots"
    for run_dir in [p for p in folder.iterdir() if p.is_dir()]:
        for name in ("states.csv", "commands.csv", "events.csv", "recording.mcap"):
            assert (run_dir / name).exists(), run_dir / name
        header = (run_dir / "states.csv").read_text().splitlines()[0].split(",")
        assert header[:3] == ["t", "robot", "tick"]
        # the robots are fake e-pucks behind the wire protocol: their link statistics are kept
        stats = json.loads((run_dir / "link_stats.json").read_text())
        assert set(stats) == {"F1", "F2", "F3", "L"}
        assert all(s["exchanges"] > 100 and s["timeouts"] == 0 for s in stats.values())


def test_report_regenerates_from_the_recording(p1_runs, tmp_path):
    base, _ = p1_runs
    copy = tmp_path / "copy"
    shutil.copytree(base / "a", copy)
    for png in copy.glob("*.png"):
        png.unlink()
    before = json.loads((copy / "summary.json").read_text())
    assert main(["report", str(copy)]) == 1      # the failing checks, as in the run
    after = json.loads((copy / "summary.json").read_text())
    assert [r["metrics"] for r in after["runs"]] == [r["metrics"] for r in before["runs"]]
    assert after["checks"] == before["checks"]
    assert list(copy.glob("*.png"))


def test_camera_in_the_loop_passes_the_same_checks(p1_runs, tmp_path):
    """Poses from the real tracker on rendered frames feed the bus (issue 4)."""
    base, _ = p1_runs
    camera_file = ROOT / "experiments" / "p1_formation_camera.yaml"
    out = tmp_path / "cam"
    assert main(["run", str(camera_file), "--out", str(out), "--no-progress", "--no-plots"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert all(c["passed"] for c in summary["checks"] if c["name"] in PAPER_CLAIMS), \
        summary["checks"]
    truth = json.loads((base / "a" / "summary.json").read_text())
    for cam_run, truth_run in zip(summary["runs"], truth["runs"], strict=True):
        # measured, not true, poses: close to the truth run's figures, not equal to them
        assert cam_run["metrics"]["ITSE"] != truth_run["metrics"]["ITSE"]
        assert cam_run["metrics"]["ITSE"] == pytest.approx(truth_run["metrics"]["ITSE"], rel=0.5)


def test_report_carries_the_readings_table_and_the_gain_map(p1_runs, capsys):
    """Issue 12: the metric readings against Table 2 and the CA k × NFC scale map are in the
    summary (as their checks' tables), report.html (the map's figure beside it) and the
    terminal report."""
    from hil.html_report import report_html
    from hil.report import format_report

    folder = p1_runs[0] / "a"
    summary = json.loads((folder / "summary.json").read_text())
    tables = {c["name"]: c["table"] for c in summary["checks"] if "table" in c}
    reading = next(t for n, t in tables.items() if "every reading" in n)
    gain = next(t for n, t in tables.items() if n.startswith("gain map"))
    assert [r[:3] for r in reading["rows"][:2]] == [["C1", "CA", "47.4 / 256.7"],
                                                     ["C1", "NFC", "10.4 / 113.6"]]
    assert sum("(ours)" in c for r in gain["rows"] for c in r) == 1
    assert gain["rows"][1][0] == "1" and gain["rows"][1][2] == "holds (ours)"
    assert (folder / gain["figure"]).stat().st_size > 10_000
    page = report_html(folder, summary)
    assert page.count('alt="p1_gain_map"') == 1 and 'id="check-table-' in page
    assert "Σ, no dt [cm²s / cm s]" in page
    text = format_report(summary)
    assert "CA k [1/s]" in text and "table2 ITSE / ITAE" in text
