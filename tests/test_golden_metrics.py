"""Every experiment of the README's main command gives, for its seed, the metrics and check
results stored in tests/golden/ (taken before the contract refactor): a refactor changes no
number. Regenerate the file only for a change meant to move results, and say why in the commit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tests.test_readme import main_command_experiments

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = json.loads((ROOT / "tests/golden/metrics_main_command.json").read_text())


def _same(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return a == b or (math.isnan(a) and math.isnan(b))


def test_main_command_is_the_stored_set():
    names = {Path(p).stem for p in main_command_experiments()}
    assert names == set(GOLDEN)


@pytest.mark.parametrize("experiment", sorted(GOLDEN))
def test_metrics_unchanged(main_run, experiment):
    """Each experiment run by itself, as the main command runs it (tests/conftest.py:
    ``main_run``, shared with the other tests that read a main-command run)."""
    want = GOLDEN[experiment]
    run = main_run(experiment)
    # exit 1 exactly when a stored check is a failing one (an honest failure kept)
    assert run.returncode == (0 if all(want["checks"].values()) else 1), run.stderr[-2000:]
    got = run.summary
    assert got["status"] == want["status"]
    runs = {f'{r["case"]}-{r["controller"]}': r["metrics"] for r in got["runs"]}
    assert set(runs) == set(want["runs"])
    for label, metrics in want["runs"].items():
        assert set(runs[label]) == set(metrics), label
        diff = {k: (v, runs[label][k]) for k, v in metrics.items()
                if not _same(v, runs[label][k])}
        assert not diff, f"{label}: {diff}"
    checks = {c["name"]: c["passed"] for c in got["checks"]}
    assert checks == want["checks"]
