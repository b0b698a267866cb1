"""The recording in Foxglove's standard schemas: a P1 camera run opens in the standard ``mcap``
reader with ``foxglove.*`` schema names on its channels; poses match states.csv; the camera's
frames are JPEG with the detections; a file cut between periods (SIGKILL) still opens."""

from __future__ import annotations

import csv
import shutil
import struct
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

import hil.runner as runner_mod
from hil.experiment import load_experiment
from hil.recorder import RunRecorder
from hil.runner import Runner, RunOptions
from hil.studies.base import RunSpec
from vision.in_loop import SyntheticCameraPoseSource

ROOT = Path(__file__).resolve().parents[1]


# -- a protobuf reader just big enough for the checks -----------------------------------------
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        value |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            return value, i
        shift += 7


def pb_fields(buf: bytes) -> dict[int, list]:
    """Field number → values (ints, doubles, or bytes of length-delimited fields)."""
    out: dict[int, list] = defaultdict(list)
    i = 0
    v: int | float | bytes
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(buf, i)
        elif wire == 1:
            v, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            v, i = buf[i:i + n], i + n
        elif wire == 5:
            v, i = struct.unpack_from("<f", buf, i)[0], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out[num].append(v)
    return out


def poses_xy(data: bytes) -> list[tuple[float, float]]:
    """foxglove.PosesInFrame: poses = 3, Pose.position = 1, Vector3 x = 1, y = 2."""
    xy = []
    for pose in pb_fields(data).get(3, []):
        pos = pb_fields(pb_fields(pose)[1][0])
        xy.append((pos.get(1, [0.0])[0], pos.get(2, [0.0])[0]))
    return xy


# -- a short P1 camera run --------------------------------------------------------------------
@pytest.fixture
def camera_wired(monkeypatch):
    """Stands for the runner's one line ``recorder.watch_camera(pose)`` after ``pose.open()``."""
    current: dict[str, RunRecorder] = {}

    class Recorder(RunRecorder):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            current["recorder"] = self

    opened = SyntheticCameraPoseSource.open

    def open_and_watch(self):
        opened(self)
        current["recorder"].watch_camera(self)

    monkeypatch.setattr(runner_mod, "RunRecorder", Recorder)
    monkeypatch.setattr(SyntheticCameraPoseSource, "open", open_and_watch)


def short_camera_experiment(tmp_path: Path, seconds: float = 1.5) -> Path:
    exp = tmp_path / "p1_camera_short.yaml"
    base = ROOT / "experiments"
    exp.write_text(f"extends: {base / 'p1_formation_camera.yaml'}\n"
                   f"experiment: p1_camera_short\nduration_s: {seconds}\n"
                   "pose_source:\n"
                   f"  arena: {base / 'arena.example.yaml'}\n"
                   f"  camera: {base / 'camera.example.yaml'}\n", encoding="utf-8")
    return exp


@pytest.fixture
def camera_run(tmp_path, camera_wired) -> tuple[Path, int]:
    exp = load_experiment(short_camera_experiment(tmp_path))
    spec = next(iter(exp.study.runs()))
    runner = Runner(exp, RunOptions(out=tmp_path / "out", progress=False))
    outcome = runner.run_one(spec)
    assert outcome.status == "completed", outcome.detail
    return outcome.folder, exp.ticks


def _read(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, bytes]]]]:
    schemas: dict[str, str] = {}
    messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            schemas[channel.topic] = schema.name if schema else ""
            messages[channel.topic].append((message.log_time, message.data))
    return schemas, messages


def test_p1_camera_recording_has_foxglove_schemas(camera_run):
    folder, ticks = camera_run
    schemas, messages = _read(folder / "recording.mcap")
    want = {"/tf": "foxglove.FrameTransforms", "/poses": "foxglove.PosesInFrame",
            "/references": "foxglove.PosesInFrame", "/scene": "foxglove.SceneUpdate",
            "/arena": "foxglove.SceneUpdate", "/camera/image": "foxglove.CompressedImage",
            "/camera/detections": "foxglove.ImageAnnotations",
            "/camera/calibration": "foxglove.CameraCalibration", "/log": "foxglove.Log"}
    for topic, name in want.items():
        assert schemas.get(topic) == name, (topic, schemas.get(topic))
    # the JSON channels tests and scripts read stay beside them
    assert schemas["/state/F1"] == "hil.state" and schemas["/cmd/F1"] == "hil.cmd"
    assert schemas["/metrics"] == "hil.metrics"
    # one scene per period, one frame per period
    assert len(messages["/poses"]) == ticks + 1
    assert len(messages["/camera/image"]) == ticks + 1


def test_poses_are_the_recorded_states(camera_run):
    folder, _ = camera_run
    _, messages = _read(folder / "recording.mcap")
    rows: dict[int, dict[str, tuple[float, float]]] = defaultdict(dict)
    with (folder / "states.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            rows[int(row["tick"])][row["robot"]] = (float(row["x_m"]), float(row["y_m"]))
    for tick, (_, data) in enumerate(messages["/poses"]):
        robots = sorted(rows[tick])
        assert poses_xy(data) == [rows[tick][r] for r in robots]
    refs = [poses_xy(d) for _, d in messages["/references"]]
    assert all(len(r) == 3 for r in refs)  # F1, F2, F3: the leader has no reference


def test_camera_frames_are_jpeg_with_detections(camera_run):
    folder, _ = camera_run
    _, messages = _read(folder / "recording.mcap")
    _, data = messages["/camera/image"][-1]
    fields = pb_fields(data)  # CompressedImage: frame_id 4, data 2, format 3
    assert fields[3] == [b"jpeg"] and fields[4] == [b"camera"]
    image = cv2.imdecode(np.frombuffer(fields[2][0], np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape[:2] == (720, 1280)
    _, ann = messages["/camera/detections"][-1]
    texts = [pb_fields(t)[3][0].decode() for t in pb_fields(ann).get(3, [])]  # texts 3, text 3
    assert {"F1", "F2", "F3", "L"} <= set(texts)  # every robot's marker was found and named
    assert sum(t.startswith("corner") for t in texts) >= 3
    transforms = [pb_fields(t) for t in pb_fields(messages["/tf"][-1][1])[1]]
    children = {t[3][0].decode() for t in transforms}  # FrameTransform.child_frame_id 3
    assert children == {"F1", "F2", "F3", "L", "camera"}
    cam = next(t for t in transforms if t[3][0] == b"camera")
    z = pb_fields(cam[4][0]).get(3, [0.0])[0]  # translation 4, z 3: the camera hangs at 1.75 m
    assert z == pytest.approx(1.75, abs=1e-6)


def test_a_recording_cut_between_periods_still_opens(tmp_path):
    """The per-period commit with a provisional footer covers the foxglove channels too."""
    exp = load_experiment(short_camera_experiment(tmp_path))
    rec = RunRecorder(tmp_path / "run", RunSpec("C1", "CA"), {"period_s": 0.1}, experiment=exp)
    for k in range(5):
        for robot, y in (("F1", 1.0), ("L", 0.5)):
            rec.record("state", {"robot": robot, "tick": k, "t_s": 0.1 * k, "x_m": 0.01 * k,
                                 "y_m": y, "theta_rad": 0.0})
        rec.flush()
    cut = tmp_path / "cut.mcap"
    shutil.copy(tmp_path / "run" / "recording.mcap", cut)  # what a SIGKILL leaves
    schemas, messages = _read(cut)
    assert schemas["/poses"] == "foxglove.PosesInFrame"
    assert schemas["/arena"] == "foxglove.SceneUpdate"
    assert len(messages["/poses"]) == 5
    assert Counter(len(poses_xy(d)) for _, d in messages["/poses"]) == {2: 5}
    rec.close()


def _layout_topics(layout: dict) -> set[str]:
    topics: set[str] = set()
    for panel in layout["configById"].values():
        topics.update(t for t in panel.get("topics", {}) if t.startswith("/"))
        mode = panel.get("imageMode", {})
        topics.update(t for t in (mode.get("imageTopic"), mode.get("calibrationTopic")) if t)
        topics.update(mode.get("annotations", {}))
        topics.update(p["value"].split(".", 1)[0] for p in panel.get("paths", []))
        topics.update(t.split(".", 1)[0] for t in (panel.get("topicToRender"),
                                                   panel.get("topicPath")) if t)
    return topics


def test_the_layout_names_channels_the_recording_has(camera_run):
    import json

    folder, _ = camera_run
    schemas, _ = _read(folder / "recording.mcap")
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    missing = _layout_topics(layout) - set(schemas)
    assert not missing, missing


# -- the recorder's own writers: the same bytes as the libraries' -----------------------------
def test_the_mcap_writer_writes_what_the_mcap_library_writes():
    """Schemas and channels registered mid-chunk, messages out of time order, chunks ended by
    size within a period and by the period, empty periods, a period with a channel only."""
    import io
    import random

    from mcap.writer import CompressionType, Writer

    from hil.recorder import McapWriter

    ours, theirs = io.BytesIO(), io.BytesIO()
    writers = (McapWriter(ours, chunk_size=512),
               Writer(theirs, chunk_size=512, compression=CompressionType.NONE))
    rng = random.Random(7)
    channels: list[int] = []
    for w in writers:
        w.start(profile="", library="hil")
        w.add_metadata("hil.run", {"experiment": "x", "seed": "3"})
        w.flush()
    for period in range(60):
        steps: list[tuple] = []
        if period % 7 == 0:
            steps.append(("schema", f"s{period}", rng.randbytes(rng.randrange(0, 300))))
        if period % 5 == 0 or not channels:
            steps.append(("channel", f"/c{period}"))
        if period % 11 != 3:
            for _ in range(rng.randrange(0, 6)):
                steps.append(("message", rng.randrange(10 ** 9 * period + 1), rng.randbytes(
                    rng.choice((0, 40, 300, 700)))))
        for w in writers:
            ids = list(channels)
            for step in steps:
                if step[0] == "schema":
                    w.register_schema(name=step[1], encoding="jsonschema", data=step[2])
                elif step[0] == "channel":
                    ids.append(w.register_channel(topic=step[1], message_encoding="json",
                                                  schema_id=1 if period else 0))
                else:
                    ch = ids[step[1] % len(ids)]
                    w.add_message(ch, log_time=step[1], data=step[2], publish_time=step[1] + 1)
            w.flush()
        channels = ids
        assert ours.getvalue() == theirs.getvalue(), period
    for w in writers:
        w.finish()
    assert ours.getvalue() == theirs.getvalue()


def test_a_table_is_what_dictwriter_writes_of_its_rows(tmp_path):
    """After every flush (what a kill leaves) and at the end: the rows so far under the header
    so far, floats by repr, as the recorder always wrote them. Columns appear mid-run (the file
    is rewritten), a robot's rows lack some, a cell holds a comma, quote and line break."""
    import io

    rec = RunRecorder(tmp_path / "run", RunSpec("C1", "CA"), {"period_s": 0.1})
    rows: list[dict] = []

    def expected() -> str:
        columns: list[str] = []
        for row in rows:
            columns.extend(k for k in row if k not in columns)
        out = io.StringIO(newline="")
        writer = csv.DictWriter(out, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
        return out.getvalue()

    msgs = [{"robot": "L", "tick": 0, "t_s": 0.0, "u_m_s": 0.1, "w": 1.0 / 3},
            {"robot": "F1", "tick": 0, "t_s": 0.0, "u_m_s": -0.2, "w": 2.0, "note": 'a,"b"\r\nc'},
            {"robot": "L", "tick": 1, "t_s": 0.1, "w": np.float64(0.1), "u_m_s": 7},
            {"robot": "F1", "tick": 1, "t_s": 0.1, "u_m_s": None, "w": True, "note": "x"},
            {"robot": "L", "tick": 2, "t_s": 0.2, "u_m_s": 0.3, "w": 0.5, "stop": 1.0},
            {"robot": "F1", "tick": 2, "t_s": 0.2, "t": 5, "u_m_s": 0.0, "w": 0.0},
            {"robot": "L", "tick": 3, "t_s": 0.3, "u_m_s": 0.3, "w": 0.5}]
    for msg in msgs:
        rec.record("cmd", msg)
        row = {"t": float(msg["t_s"]), "robot": msg["robot"], "tick": msg["tick"]}
        row.update({k: v for k, v in msg.items() if k not in ("t_s", "robot", "tick")})
        rows.append(row)
        rec.flush()
        text = (tmp_path / "run" / "commands.csv").read_bytes().decode()
        assert text == expected()
    rec.close()
