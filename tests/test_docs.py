"""docs/experiment-files.md is what the schema says: regenerate it with `hil docs`."""

from __future__ import annotations

from pathlib import Path

from hil.docs import reference

ROOT = Path(__file__).resolve().parents[1]


def test_the_experiment_file_reference_is_current():
    text = (ROOT / "docs" / "experiment-files.md").read_text(encoding="utf-8")
    assert text == reference(), "docs/experiment-files.md is out of date: run `hil docs`"


def test_every_study_key_is_documented():
    text = reference()
    assert "(sections not yet typed)" not in text
    for line in text.splitlines():
        if line.startswith("| `"):
            assert not line.rstrip().endswith("|  |"), f"a key without a doc line: {line}"
