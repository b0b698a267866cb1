"""Helpers for config-error tests: edit a shipped experiment file, expect one precise line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hil.errors import ConfigError
from hil.experiment import load_experiment


def variant(base: Path, tmp_path: Path, old: str, new: str,
            name: str | None = None) -> tuple[Path, str]:
    """``base``'s text with the first ``old`` replaced by ``new``, written to ``tmp_path``."""
    text = base.read_text()
    assert old in text, old
    text = text.replace(old, new, 1)
    path = tmp_path / (name or f"{base.stem}_variant.yaml")
    path.write_text(text)
    return path, text


def line_of(text: str, needle: str, start_after: str | None = None) -> int:
    """The 1-based line of ``needle`` (the first after ``start_after``) in ``text``."""
    offset = text.index(start_after) if start_after else 0
    return text[:text.index(needle, offset)].count("\n") + 1


def expect_error(path: Path, line: int, field: str, message: str) -> None:
    """Loading ``path`` fails with one line ``path:line: field: <message regex>``."""
    with pytest.raises(ConfigError) as exc:
        load_experiment(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{line}: {field}: "), msg
    assert re.search(message, msg), msg
