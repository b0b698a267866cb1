"""A check that carries its evidence as a table: ``summary.json`` keeps it under the check's
``table`` (title, caption, columns, rows of strings, optional figure file), the terminal
report prints it under the check and report.html renders it with the figure beside."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hil.studies.base import Check


@dataclass
class TableCheck(Check):
    title: str = ""
    caption: str = ""
    columns: list[str] = field(default_factory=list)
    rows: list[list[str]] = field(default_factory=list)
    figure: str = ""

    def as_dict(self) -> dict[str, Any]:
        table: dict[str, Any] = {"title": self.title, "caption": self.caption,
                                 "columns": self.columns, "rows": self.rows}
        if self.figure:
            table["figure"] = self.figure
        return {**super().as_dict(), "table": table}
