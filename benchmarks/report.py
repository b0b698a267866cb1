"""Shared output of the benchmarks: an aligned table on stdout and a JSON file of the figures."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def emit(name: str, header: Sequence[str], rows: Sequence[Sequence[Any]],
         extra: dict[str, Any] | None = None) -> Path:
    """Print ``rows`` under ``header`` and write them (and ``extra``) to results/<name>.json."""
    cells = [[str(h) for h in header]] + [[_fmt(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"== {name}")
    for i, row in enumerate(cells):
        print("  ".join(c.rjust(w) if i and j else c.ljust(w)
                        for j, (c, w) in enumerate(zip(row, widths, strict=True))))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    doc = {"benchmark": name, "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "platform": platform.platform()},
           "rows": [dict(zip(header, row, strict=True)) for row in rows], **(extra or {})}
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n", encoding="utf-8")
    print(f"(written {path})")
    return path


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
