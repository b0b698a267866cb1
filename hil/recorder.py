"""The result folder of one run, written as the run goes (a crash loses at most the last period).

``states.csv``, ``commands.csv``, ``events.csv``: one row per robot per tick, columns ``t`` [s],
``robot``, ``tick``, then the quantities with their units in the names. ``recording.mcap``: every
message that crossed the bus on its own topic, JSON with a JSON schema, and beside them the
scene in Foxglove's standard schemas (``hil.foxglove_channels``: poses, frame transforms,
arena, camera frames and detections, events as logs), which ``--live`` also serves.

Every period ends the MCAP chunk and writes it, with a provisional data-end and footer, in one
``pwrite``; the next period writes over that footer. So a file cut by SIGKILL is still a
complete MCAP file that the standard reader opens, missing at most the last period.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType, Writer

from hil.foxglove_channels import RunChannels, live_server, scene_for
from hil.studies.base import RunData, RunSpec

TABLES = ("states", "commands", "events")
_FIXED = ("t", "robot", "tick")


class _Table:
    """A CSV whose header grows when a new quantity appears (the file is rewritten then)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: list[str] = list(_FIXED)
        self._known = set(self.columns)
        self.rows: list[dict[str, Any]] = []
        self._fh: IO[str] = path.open("w", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        self._writer.writeheader()
        self._cells = csv.writer(self._fh)  # the same dialect as DictWriter's: the same bytes

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if not self._known.issuperset(row):
            self.columns.extend(k for k in row if k not in self._known)
            self._known.update(row)
            self._rewrite()
        else:  # what DictWriter.writerow(_fmt(row)) writes, without its per-row generator
            self._cells.writerow([_cell(row.get(k, "")) for k in self.columns])

    def _rewrite(self) -> None:
        """A new column: the whole table again, swapped in whole (a kill keeps one of the two)."""
        self._fh.close()
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            writer.writeheader()
            for row in self.rows:
                writer.writerow(_fmt(row))
        tmp.replace(self.path)
        self._fh = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        self._cells = csv.writer(self._fh)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def _fmt(row: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _cell(v) for k, v in row.items()}


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


_MAGIC = b"\x89MCAP0\r\n"


def _provisional_end() -> bytes:
    """Data end + an empty footer + magic: what makes a file cut here a valid MCAP file."""
    rb = RecordBuilder()
    DataEnd(0).write(rb)
    Footer(0, 0, 0).write(rb)
    return bytes(rb.end()) + _MAGIC


class _PeriodStream:
    """The MCAP writer's output: buffered, and committed once per period with one ``pwrite``
    that ends in a provisional footer (written over by the next commit)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self._buf = bytearray()
        self._end = _provisional_end()

    def write(self, data: bytes) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._buf)

    def flush(self) -> None:
        pass  # commit() decides when bytes reach the file

    def commit(self, final: bool = False) -> None:
        os.pwrite(self._fd, bytes(self._buf) + (b"" if final else self._end), self._pos)
        self._pos += len(self._buf)
        self._buf.clear()
        if final:
            os.ftruncate(self._fd, self._pos)
            os.close(self._fd)


def _schema(kind: str) -> bytes:
    return json.dumps({
        "title": f"hil.{kind}", "type": "object",
        "properties": {"robot": {"type": "string"}, "tick": {"type": "integer"},
                       "t_s": {"type": "number"}},
        "additionalProperties": {"type": ["number", "string", "boolean", "null"]},
    }).encode()


class RunRecorder:
    """Writes one run's folder. ``record(kind, msg)`` for every message the bus carried."""

    def __init__(self, folder: Path, spec: RunSpec, meta: Mapping[str, Any], *,
                 live: str | None = None, experiment: Any = None) -> None:
        """``live``: ``HOST:PORT`` to serve the run on (Foxglove WebSocket); ``experiment``:
        where the scene's arena and formation come from."""
        self.folder = folder
        self.spec = spec
        folder.mkdir(parents=True, exist_ok=True)
        self.tables = {name: _Table(folder / f"{name}.csv") for name in TABLES}
        self._stream = _PeriodStream(folder / "recording.mcap")
        self._mcap = Writer(self._stream, chunk_size=64 * 1024,  # type: ignore[arg-type]
                            compression=CompressionType.NONE)
        self._mcap.start(profile="", library="hil")
        self._mcap.add_metadata("hil.run", {k: str(v) for k, v in meta.items()})
        self._mcap.flush()
        self._stream.commit()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        self._fox = RunChannels(self._mcap, scene_for(experiment) if experiment else None,
                                live_server(live) if live else None,
                                period_s=float(meta.get("period_s", 0.1)))
        self._camera: Any = None

    def watch_camera(self, source: Any) -> None:
        """Record ``source.camera_view()`` (a camera pose source's last frame) every period."""
        self._camera = source if callable(getattr(source, "camera_view", None)) else None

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

    def record(self, kind: str, msg: Mapping[str, Any], data: bytes | None = None) -> None:
        """``kind`` is ``state``, ``aux``, ``cmd`` or ``event``; ``data``: the message's JSON
        bytes as the bus carried them (written as they are, not encoded again)."""
        robot = str(msg.get("robot", ""))
        topic = f"/{kind}/{robot}" if robot and kind != "event" else f"/{kind}"
        t_s = float(msg.get("t_s", 0.0))
        ns = int(round(max(t_s, 0.0) * 1e9))
        if data is None:
            data = json.dumps(msg, separators=(",", ":")).encode()
        self._mcap.add_message(self._channel(topic, kind), log_time=ns, publish_time=ns,
                               data=data)
        if self._fox.live is not None:
            self._fox.json(topic, f"hil.{kind}", _schema(kind), data, ns)
        if kind == "state":
            self._fox.state(msg)
        elif kind == "event":
            self._fox.event(msg)
        table = {"state": "states", "cmd": "commands", "event": "events"}.get(kind)
        if table is None:
            return
        row = {"t": t_s, "robot": robot, "tick": int(msg.get("tick", -1))}
        row.update({k: v for k, v in msg.items() if k not in ("t_s", "robot", "tick")})
        self.tables[table].add(row)

    def flush(self) -> None:
        """End the period: tables flushed, the MCAP chunk closed and committed."""
        for table in self.tables.values():
            table.flush()
        if self._camera is not None:
            self._fox.camera(self._camera.camera_view())
        self._fox.period()
        self._mcap.flush()
        self._stream.commit()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for table in self.tables.values():
            table.close()
        self._mcap.finish()
        self._stream.commit(final=True)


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
    """A run's tables for scoring. ``commands`` holds what the controllers asked: the stop rows
    the runner sent (``stop`` = 1 in commands.csv) are left out, as their column."""
    commands = read_table(folder / "commands.csv")
    for robot, cols in commands.items():
        stop = cols.pop("stop", None)
        cols.pop("stop_sent", None)
        if stop is not None:
            keep = ~(stop == 1.0)
            commands[robot] = {k: v[keep] for k, v in cols.items()}
    return RunData(spec=spec, states=read_table(folder / "states.csv"), commands=commands,
                   folder=folder)
