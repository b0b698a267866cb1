"""The result folder of one run, written as the run goes (a crash loses at most the last period).

``states.csv``, ``commands.csv``, ``events.csv``: one row per robot per tick, columns ``t`` [s],
``robot``, ``tick``, then the quantities with their units in the names. ``recording.mcap``: every
message that crossed the bus on its own topic, JSON with a JSON schema, and beside them the
scene in Foxglove's standard schemas (``hil.foxglove_channels``: poses, frame transforms,
arena, camera frames and detections, events as logs), which ``--live`` also serves.

Every period ends the MCAP chunk and writes it, with a provisional data-end and footer, in one
``pwritev``; the next period writes over that footer. So a file cut by SIGKILL is still a
complete MCAP file that the standard reader opens, missing at most the last period.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import operator
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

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
        self._fh: IO[str] = path.open("w", newline="", encoding="utf-8")
        self._cells = csv.writer(self._fh)
        self._header = self._cells.writerow(self.columns)  # its length [characters]
        self._lengths: list[int] = []  # each row's, as the file holds it: the rewrite's cuts
        #: a message's keys → what picks its cells, or None where the general path must
        self._pickers: dict[tuple[str, ...], Callable[[Mapping[str, Any]], tuple] | None] = {}

    def add(self, t: float, robot: str, tick: int, msg: Mapping[str, Any]) -> None:
        """The row of ``msg``: ``t``, ``robot``, ``tick``, then its other items (a key ``t`` of
        its own overrides ``t``)."""
        keys = tuple(msg)
        pick = self._pickers.get(keys, _UNSEEN)
        if pick is _UNSEEN:
            pick = self._pickers[keys] = self._picker(keys)
        if pick is not None:
            cells = pick(msg)
            if not _PLAIN.issuperset(map(type, cells)):
                cells = tuple(_cell(v) for v in cells)
            self._lengths.append(self._cells.writerow((t, robot, tick, *cells)))
            return
        row = {"t": t, "robot": robot, "tick": tick}
        row.update({k: v for k, v in msg.items() if k not in _MSG_FIXED})
        if not self._known.issuperset(row):
            added = [k for k in row if k not in self._known]
            self.columns.extend(added)
            self._known.update(added)
            self._pickers.clear()
            self._rewrite(len(added))
        self._lengths.append(self._cells.writerow([_cell(row.get(k, "")) for k in self.columns]))

    def _picker(self, keys: tuple[str, ...]) -> Callable[[Mapping[str, Any]], tuple] | None:
        """The fast path for messages with these keys, all of them known columns: the cells
        after the fixed ones picked in the columns' order, "" where a column is not among them.
        None (the general path) for new columns, a key ``t`` of their own, or a single column
        (whose ``itemgetter`` returns no tuple)."""
        rest = self.columns[len(_FIXED):]
        present = set(keys) - _MSG_FIXED
        if "t" in keys or len(rest) < 2 or not present.issubset(rest):
            return None
        pick = operator.itemgetter(*rest)
        if len(present) == len(rest):
            return pick
        blank = dict.fromkeys(rest, "")
        return lambda msg: pick({**blank, **msg})

    def _rewrite(self, added: int) -> None:
        """New columns: the whole table again, swapped in whole (a kill keeps one of the two).
        An older row only gains empty cells, so each is the file's own line, padded."""
        self._fh.close()
        with self.path.open(newline="", encoding="utf-8") as fh:
            text = fh.read()
        pad = "," * added
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="", encoding="utf-8") as fh:
            header = csv.writer(fh).writerow(self.columns)
            pos = self._header
            for n in self._lengths:
                fh.write(text[pos:pos + n - 2] + pad + "\r\n")  # the csv dialect's line end
                pos += n
        tmp.replace(self.path)
        self._header = header
        self._lengths = [n + added for n in self._lengths]
        self._fh = self.path.open("a", newline="", encoding="utf-8")
        self._cells = csv.writer(self._fh)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


_MSG_FIXED = frozenset(("t_s", "robot", "tick"))
_UNSEEN: Any = object()
#: cell types whose ``str`` (what the csv module writes) is ``_cell``'s: a float subclass
#: (numpy's float64 prints as ``np.float64(…)`` under repr) is not
_PLAIN = frozenset((float, int, str, bool, type(None)))


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


_MAGIC = b"\x89MCAP0\r\n"


def _provisional_end() -> bytes:
    """Data end + an empty footer + magic: what makes a file cut here a valid MCAP file."""
    return _record(DataEnd(0)) + _record(Footer(0, 0, 0)) + _MAGIC


def _record(rec: McapRecord) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return bytes(rb.end())


class _PeriodStream:
    """The MCAP writer's output: buffered, and committed once per period with one ``pwritev``
    that ends in a provisional footer (written over by the next commit)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self._buf = bytearray()
        self._end = _provisional_end()

    def write(self, data: bytes | bytearray) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._buf)

    def flush(self) -> None:
        pass  # commit() decides when bytes reach the file

    def commit(self, final: bool = False) -> None:
        os.pwritev(self._fd, [self._buf] if final else [self._buf, self._end], self._pos)
        self._pos += len(self._buf)
        self._buf.clear()
        if final:
            os.ftruncate(self._fd, self._pos)
            os.close(self._fd)


class _Output(Protocol):
    def write(self, data: bytes | bytearray) -> int: ...
    def tell(self) -> int: ...


_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log and publish time
_PAIR = struct.Struct("<QQ")  # a message index entry: log time, offset in the chunk
_CHUNK = struct.Struct("<BQQQQIIQ")  # opcode, length, start, end, size, crc, "" (none), size
_INDEX = struct.Struct("<BQHI")  # a message index: opcode, length, channel, entries' length
_OFFSET = struct.Struct("<HQ")  # a chunk index's channel → its message index's offset
_CHUNK_INDEX = struct.Struct("<BQQQQQI")  # opcode, length, start, end, offset, length, offsets
_CHUNK_INDEX_END = struct.Struct("<QIQQ")  # message indexes' length, "" (none), sizes


class McapWriter:
    """What ``mcap.writer.Writer(stream, chunk_size, CompressionType.NONE)`` writes, byte for
    byte (tests/test_recording_schemas.py holds the two side by side), at a fraction of its
    cost per message: a message is one ``struct`` pack onto the open chunk and its index,
    where the library builds records through a ``BytesIO`` field by field. The rare records
    (header, schemas, channels, metadata, the summary) are the library's own."""

    def __init__(self, stream: _Output, chunk_size: int) -> None:
        self._out = stream
        self._chunk_size = chunk_size
        self._chunk = bytearray()  # the open chunk's records
        self._index: dict[int, bytearray] = {}  # channel → the open chunk's index entries
        self._in_chunk = 0  # messages
        self._chunk_start = self._chunk_end = 0  # their log times
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}  # channel → messages, in the order first seen
        self._messages = self._chunks = 0
        self._start = self._end = 0
        self._chunk_indexes = bytearray()
        self._metadata_indexes: list[bytes] = []

    def start(self, profile: str, library: str) -> None:
        self._out.write(_MAGIC + _record(Header(profile, library)))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = _record(Metadata(name, data))
        self._metadata_indexes.append(_record(MetadataIndex(self._out.tell(), len(rec), name)))
        self._out.write(rec)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append(_record(Schema(len(self._schemas) + 1, data, encoding, name)))
        self._add_record(self._schemas[-1])
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        self._channels.append(_record(Channel(len(self._channels) + 1, topic, message_encoding,
                                              {}, schema_id)))
        self._add_record(self._channels[-1])
        return len(self._channels)

    def _add_record(self, rec: bytes) -> None:
        self._chunk += rec
        if len(self._chunk) > self._chunk_size:
            self._end_chunk()

    def add_message(self, channel_id: int, log_time: int, data: bytes,
                    publish_time: int) -> None:
        if self._messages:
            self._start = min(self._start, log_time)
        else:
            self._start = log_time
        self._end = max(self._end, log_time)
        self._messages += 1
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        if self._in_chunk:
            self._chunk_start = min(self._chunk_start, log_time)
        else:
            self._chunk_start = log_time
        self._chunk_end = max(self._chunk_end, log_time)
        self._in_chunk += 1
        chunk = self._chunk
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = bytearray()
        index += _PAIR.pack(log_time, len(chunk))
        chunk += _MESSAGE.pack(5, 22 + len(data), channel_id, 0, log_time, publish_time)
        chunk += data
        if len(chunk) > self._chunk_size:
            self._end_chunk()

    def _end_chunk(self) -> None:
        """The open chunk, its message indexes, and its entry of the summary's chunk index."""
        if not self._in_chunk:
            return  # schemas and channels alone stay for the next chunk, as the library's
        data, out = self._chunk, self._out
        size = len(data)
        offset = out.tell()
        out.write(_CHUNK.pack(6, 40 + size, self._chunk_start, self._chunk_end, size,
                              zlib.crc32(data), 0, size))
        out.write(data)
        indexes, offsets = bytearray(), bytearray()
        at = out.tell()
        for channel_id, entries in self._index.items():
            offsets += _OFFSET.pack(channel_id, at + len(indexes))
            indexes += _INDEX.pack(7, 6 + len(entries), channel_id, len(entries))
            indexes += entries
        out.write(indexes)
        self._chunk_indexes += _CHUNK_INDEX.pack(8, 4 * 8 + 4 + len(offsets) + 8 + 4 + 2 * 8,
                                                 self._chunk_start, self._chunk_end, offset,
                                                 at - offset, len(offsets))
        self._chunk_indexes += offsets
        self._chunk_indexes += _CHUNK_INDEX_END.pack(len(indexes), 0, size, size)
        self._chunks += 1
        self._chunk = bytearray()
        self._index = {}
        self._in_chunk = self._chunk_start = self._chunk_end = 0

    def flush(self) -> None:
        self._end_chunk()

    def finish(self) -> None:
        """The last chunk, the data end, the summary (its groups, their offsets) and footer."""
        self._end_chunk()
        self._out.write(_record(DataEnd(0)))
        summary_start = self._out.tell()
        stats = Statistics(attachment_count=0, channel_count=len(self._channels),
                           channel_message_counts=self._counts, chunk_count=self._chunks,
                           message_count=self._messages, message_end_time=self._end,
                           message_start_time=self._start,
                           metadata_count=len(self._metadata_indexes),
                           schema_count=len(self._schemas))
        groups = ((Opcode.SCHEMA, b"".join(self._schemas)),
                  (Opcode.CHANNEL, b"".join(self._channels)),
                  (Opcode.STATISTICS, _record(stats)),
                  (Opcode.CHUNK_INDEX, bytes(self._chunk_indexes)),
                  (Opcode.ATTACHMENT_INDEX, b""),
                  (Opcode.METADATA_INDEX, b"".join(self._metadata_indexes)))
        summary = bytearray()
        offsets = []
        for opcode, group in groups:
            offsets.append(SummaryOffset(opcode, summary_start + len(summary), len(group)))
            summary += group
        offsets_start = summary_start + len(summary)
        for offset in offsets:
            summary += _record(offset)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start),
                         zlib.crc32(summary))
        self._out.write(summary)
        self._out.write(_record(Footer(summary_start, offsets_start, crc)) + _MAGIC)


@functools.cache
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
        self._mcap = McapWriter(self._stream, chunk_size=64 * 1024)
        self._mcap.start(profile="", library="hil")
        self._mcap.add_metadata("hil.run", {k: str(v) for k, v in meta.items()})
        self._mcap.flush()
        self._stream.commit()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        #: (kind, robot) → channel, topic, table (None: a kind the tables leave out)
        self._routes: dict[tuple[str, str], tuple[int, str, _Table | None]] = {}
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

    def _route(self, kind: str, robot: str) -> tuple[int, str, _Table | None]:
        topic = f"/{kind}/{robot}" if robot and kind != "event" else f"/{kind}"
        table = {"state": "states", "cmd": "commands", "event": "events"}.get(kind)
        return self._channel(topic, kind), topic, None if table is None else self.tables[table]

    def record(self, kind: str, msg: Mapping[str, Any], data: bytes | None = None) -> None:
        """``kind`` is ``state``, ``aux``, ``cmd`` or ``event``; ``data``: the message's JSON
        bytes as the bus carried them (written as they are, not encoded again)."""
        robot = str(msg.get("robot", ""))
        route = self._routes.get((kind, robot))
        if route is None:
            route = self._routes[kind, robot] = self._route(kind, robot)
        channel, topic, table = route
        t_s = float(msg.get("t_s", 0.0))
        ns = int(round(max(t_s, 0.0) * 1e9))
        if data is None:
            data = json.dumps(msg, separators=(",", ":")).encode()
        self._mcap.add_message(channel, ns, data, ns)
        if self._fox.live is not None:
            self._fox.json(topic, f"hil.{kind}", _schema(kind), data, ns)
        if kind == "state":
            self._fox.state(msg)
        elif kind == "event":
            self._fox.event(msg)
        if table is not None:
            table.add(t_s, robot, int(msg.get("tick", -1)), msg)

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


def _column(values: Iterable[str]) -> np.ndarray:
    """One column as floats (empty or text cells: NaN); ``float`` over the whole column at C
    speed when every cell is a number, the same values either way."""
    cells = list(values)
    try:
        return np.asarray(list(map(float, cells)), dtype=float)
    except ValueError:
        return np.asarray([_to_float(v) for v in cells], dtype=float)


def read_table(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """A CSV table per robot: column → array (numbers; text columns are left out)."""
    if not path.exists():
        return {}
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return {}
        width = len(header)
        at = header.index("robot") if "robot" in header else None
        rows: dict[str, list[list[str]]] = {}
        for row in reader:
            if len(row) != width:  # missing cells are empty, cells beyond the header dropped
                row = (row + [""] * width)[:width]
            rows.setdefault(row[at] if at is not None else "", []).append(row)
    return {robot: {key: _column(cells)
                    for key, cells in zip(header, zip(*table, strict=True), strict=True)
                    if key != "robot"}
            for robot, table in rows.items()}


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
