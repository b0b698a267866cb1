"""The result folder of one run, written as the run goes (a crash loses at most the last period).

``states.csv``, ``commands.csv``, ``events.csv``: one row per robot per tick, columns ``t`` [s],
``robot``, ``tick``, then the quantities with their units in the names. ``recording.mcap``: every
message that crossed the bus on its own topic, JSON with a JSON schema (Foxglove opens it).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from hil.studies.base import RunData, RunSpec

TABLES = ("states", "commands", "events")
_FIXED = ("t", "robot", "tick")


class _Table:
    """A CSV whose header grows when a new quantity appears (the file is rewritten then)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: list[str] = list(_FIXED)
        self.rows: list[dict[str, Any]] = []
        self._fh: IO[str] = path.open("w", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        self._writer.writeheader()

    def add(self, row: dict[str, Any]) -> None:
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new:
            self.columns.extend(new)
            self._rewrite()
        else:
            self._writer.writerow(_fmt(row))

    def _rewrite(self) -> None:
        self._fh.close()
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        self._writer.writeheader()
        for row in self.rows:
            self._writer.writerow(_fmt(row))

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def _fmt(row: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()}


def _schema(kind: str) -> bytes:
    return json.dumps({
        "title": f"hil.{kind}", "type": "object",
        "properties": {"robot": {"type": "string"}, "tick": {"type": "integer"},
                       "t_s": {"type": "number"}},
        "additionalProperties": {"type": ["number", "string", "boolean", "null"]},
    }).encode()


class RunRecorder:
    """Writes one run's folder. ``record(kind, msg)`` for every message the bus carried."""

    def __init__(self, folder: Path, spec: RunSpec, meta: Mapping[str, Any]) -> None:
        self.folder = folder
        self.spec = spec
        folder.mkdir(parents=True, exist_ok=True)
        self.tables = {name: _Table(folder / f"{name}.csv") for name in TABLES}
        self._mcap_fh = (folder / "recording.mcap").open("wb")
        # small chunks: a crash keeps all but the last few periods readable in the MCAP too
        self._mcap = Writer(self._mcap_fh, chunk_size=64 * 1024,
                            compression=CompressionType.NONE)
        self._mcap.start(profile="", library="hil")
        self._mcap.add_metadata("hil.run", {k: str(v) for k, v in meta.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False

    def _channel(self, topic: str, kind: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(kind)
            if sid is None:
                sid = self._mcap.register_schema(name=f"hil.{kind}", encoding="jsonschema",
                                                 data=_schema(kind))
                self._schemas[kind] = sid
            ch = self._mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def record(self, kind: str, msg: Mapping[str, Any]) -> None:
        """``kind`` is ``state``, ``aux``, ``cmd`` or ``event``."""
        robot = str(msg.get("robot", ""))
        topic = f"/{kind}/{robot}" if robot and kind != "event" else f"/{kind}"
        t_s = float(msg.get("t_s", 0.0))
        ns = int(round(max(t_s, 0.0) * 1e9))
        self._mcap.add_message(self._channel(topic, kind), log_time=ns, publish_time=ns,
                               data=json.dumps(msg, separators=(",", ":")).encode())
        table = {"state": "states", "cmd": "commands", "event": "events"}.get(kind)
        if table is None:
            return
        row = {"t": t_s, "robot": robot, "tick": int(msg.get("tick", -1))}
        row.update({k: v for k, v in msg.items() if k not in ("t_s", "robot", "tick")})
        self.tables[table].add(row)

    def flush(self) -> None:
        for table in self.tables.values():
            table.flush()
        self._mcap_fh.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for table in self.tables.values():
            table.close()
        self._mcap.finish()
        self._mcap_fh.close()


def _to_float(value: str) -> float:
    if value == "":
        return math.nan
    try:
        return float(value)
    except ValueError:
        return math.nan


def read_table(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """A CSV table per robot: column → array (numbers; text columns are left out)."""
    per_robot: dict[str, dict[str, list[float]]] = {}
    if not path.exists():
        return {}
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        for row in reader:
            robot = row.get("robot", "")
            cols = per_robot.setdefault(robot, {})
            for key, value in row.items():
                if key == "robot" or key is None:
                    continue
                cols.setdefault(key, []).append(_to_float(value))
    return {r: {k: np.asarray(v, dtype=float) for k, v in cols.items()}
            for r, cols in per_robot.items()}


def read_run(folder: Path, spec: RunSpec) -> RunData:
    return RunData(spec=spec, states=read_table(folder / "states.csv"),
                   commands=read_table(folder / "commands.csv"), folder=folder)
