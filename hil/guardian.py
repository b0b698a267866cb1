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
import struct
import sys
from pathlib import Path

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER, _DATA_END = 0x02, 0x0F
#: DataEnd (crc 0), an empty Footer, the magic: what ends a valid MCAP file.
_END = (struct.pack("<BQI", _DATA_END, 4, 0) + struct.pack("<BQQQI", _FOOTER, 20, 0, 0, 0)
        + _MAGIC)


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


def repair_mcap(path: Path) -> bool:
    """End ``path`` after its last whole record if it does not end as MCAP does; True when it
    was cut. A period is committed with one ``pwritev`` of its records and a provisional end,
    but a SIGKILL can cut a write of several pages short (the kernel stops between pages)."""
    try:
        with path.open("r+b") as fh:
            data = fh.read()
            if not data.startswith(_MAGIC):
                return False
            pos = good = len(_MAGIC)
            while pos + 9 <= len(data):
                opcode, length = struct.unpack_from("<BQ", data, pos)
                end = pos + 9 + length
                if end > len(data):
                    break
                if opcode == _FOOTER:
                    if data[end:] == _MAGIC:
                        return False  # a whole file
                    break
                pos = end
                if opcode != _DATA_END:  # a cut after DataEnd gets the end written whole
                    good = end
            fh.seek(good)
            fh.truncate()
            fh.write(_END)
    except OSError:
        return False
    return True


def main() -> int:
    path = Path(sys.argv[1])
    while sys.stdin.buffer.read(4096):  # until the runner closes the pipe or dies
        pass
    if mark_interrupted(path):
        for recording in sorted(path.parent.glob("*/recording.mcap")):
            repair_mcap(recording)
    return 0


if __name__ == "__main__":
    sys.exit(main())
