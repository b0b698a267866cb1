"""Keeps a result folder true when the hil process dies without closing it (SIGKILL, OOM).

``hil run`` starts ``python -m hil.guardian SUMMARY`` with a pipe on its stdin and closes the
pipe after the final summary. When the pipe ends and the summary still says ``running`` (the
process is gone), the guardian rewrites it as ``interrupted``: the runs it lists as running
become ``interrupted`` and a ``detail`` says what happened. It imports nothing but the standard
library, so it starts in milliseconds, and runs in its own session (a signal to hil's process
group does not reach it).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


def mark_interrupted(path: Path) -> bool:
    """Rewrite a ``running`` summary as ``interrupted``; True when it was one."""
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if summary.get("status") != "running":
        return False
    summary["status"] = "interrupted"
    summary["detail"] = "the hil process ended without closing the run (killed)"
    summary.pop("pid", None)
    for run in summary.get("runs", []):
        if run.get("status") == "running":
            run["status"] = "interrupted"
    tmp = path.with_name(path.name + ".guardian.tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return True


def main() -> int:
    path = Path(sys.argv[1])
    while sys.stdin.buffer.read(4096):  # until the runner closes the pipe or dies
        pass
    mark_interrupted(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
