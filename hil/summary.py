"""``summary.json``: written atomically (a reader never sees half a file) and always valid
JSON — NaN and infinite numbers are written as ``null``."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def clean(obj: Any) -> Any:
    """``obj`` with numpy scalars made plain and non-finite floats made None."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_summary(path: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """Write ``summary`` to ``path`` atomically; return what was written."""
    data = clean(summary)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(json.dumps(data, indent=2, allow_nan=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    result: dict[str, Any] = data
    return result
