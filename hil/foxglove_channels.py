"""Foxglove's standard schemas for a run: in the recording and, with ``--live``, on the wire.

Every channel here carries a ``foxglove.*`` type (protobuf, schema from ``foxglove.messages``),
so Foxglove draws the run without hand-made panels (``docs/foxglove_layout.json`` opens it all):

=====================  =========================  =============================================
topic                  schema                     what
=====================  =========================  =============================================
``/tf``                foxglove.FrameTransforms   ``table`` → each robot, ``table`` → ``camera``
``/poses``             foxglove.PosesInFrame      every robot's pose in ``table``, each period
``/references``        foxglove.PosesInFrame      the formation's reference of each follower
``/scene``             foxglove.SceneUpdate       robots (body, heading, name) and references
``/arena``             foxglove.SceneUpdate       arena outline and corner markers (every 1 s)
``/camera/image``      foxglove.CompressedImage   the tracker's frame, JPEG
``/camera/detections`` foxglove.ImageAnnotations  detected markers outlined and named
``/camera/calibration`` foxglove.CameraCalibration intrinsics (the 3D panel places the image)
``/log``               foxglove.Log               the run's events
``/metrics``           JSON                       per period: formation error per robot, counts
=====================  =========================  =============================================

The recorder's own JSON channels (``/state/<robot>``, ``/cmd/<robot>``, ``/event``, ...) stay
beside these, and the live view serves them too: states and commands are plottable there.

The recording keeps hil's own MCAP writer (its per-period commit with a provisional footer is
what makes a SIGKILLed file readable; the SDK's writer only finalises on close), with these
schemas registered on its channels; the same encoded bytes go to the SDK's WebSocket server.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import foxglove
import numpy as np
from foxglove import messages as fm

TABLE = "table"
CAMERA = "camera"
DEFAULT_LIVE = "127.0.0.1:8765"
#: the arena is sent again this often, so a viewer that joins late sees it [periods per s]
ARENA_EVERY_S = 1.0
#: Robots drawn per period in ``/scene`` (3-D entities, the costliest channel): a larger team's
#: scene is drawn every ceil(N / SCENE_ROBOTS_PER_PERIOD) periods (/tf and /poses every period).
SCENE_ROBOTS_PER_PERIOD = 50


# -- what the scene is made of ----------------------------------------------------------------
@dataclass
class SceneSpec:
    """The fixed part of the scene: arena outline, corner markers, formation offsets."""

    outline: list[tuple[float, float]] = field(default_factory=list)
    corners: dict[int, tuple[float, float]] = field(default_factory=dict)
    corner_size_m: float = 0.0
    #: robot → its offset from the leader in the formation [m]; references are leader + offset
    formation: dict[str, tuple[float, float]] = field(default_factory=dict)
    leader: str | None = None
    robot_radius_m: float = 0.037


def _arena_of(exp: Any) -> Any:
    """The camera pose source's arena file, if the experiment has one."""
    pose = getattr(exp, "pose", None)
    path = getattr(getattr(pose, "config", None), "arena", None)
    if not path:
        return None
    from pathlib import Path

    from vision.arena import load_arena

    p = Path(path)
    p = p if p.is_absolute() else exp.path.parent / p
    try:
        return load_arena(p, require_table_frame=False)
    except Exception:  # noqa: BLE001 - the runner reports a bad arena; the scene just has none
        return None


def scene_for(exp: Any) -> SceneSpec:
    """The scene of an experiment: its camera arena (else its geofence) and its formation."""
    spec = SceneSpec()
    arena = _arena_of(exp)
    if arena is not None:
        spec.corners = {int(i): (float(x), float(y)) for i, (x, y) in arena.corners.items()}
        spec.corner_size_m = float(arena.corner_size_m)
        spec.outline = [spec.corners[i] for i in sorted(spec.corners)]
    else:
        fence = getattr(getattr(exp, "safety", None), "geofence_m", None)
        if fence:
            x0, y0, x1, y1 = (float(v) for v in fence)
            spec.outline = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    try:
        doc = exp.doc.plain()
    except AttributeError:
        return spec
    formation, graph = doc.get("formation"), doc.get("graph")
    leader = graph.get("leader") if isinstance(graph, Mapping) else None
    if isinstance(formation, Mapping) and isinstance(leader, str) and leader in formation:
        try:
            lx, ly = float(formation[leader]["x_m"]), float(formation[leader]["y_m"])
            spec.formation = {str(r): (float(p["x_m"]) - lx, float(p["y_m"]) - ly)
                              for r, p in formation.items() if r != leader}
            spec.leader = leader
        except (KeyError, TypeError, ValueError):
            spec.formation = {}
    return spec


# -- small conversions ------------------------------------------------------------------------
def stamp(t_s: float) -> fm.Timestamp:
    ns = int(round(max(t_s, 0.0) * 1e9))
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


_SCHEMAS: dict[type, foxglove.Schema] = {}


def _schema_of(cls: type) -> foxglove.Schema:
    """A message class's schema, built once (the SDK builds it again, its descriptor bytes and
    all, on every ``get_schema``)."""
    schema = _SCHEMAS.get(cls)
    if schema is None:
        schema = _SCHEMAS[cls] = cls.get_schema()  # type: ignore[attr-defined]
    return schema


def _yaw(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _quat(R: np.ndarray) -> fm.Quaternion:
    """A rotation matrix as a unit quaternion (Shepperd's method)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, \
            (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, \
            (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, \
            (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, \
            (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=_yaw(theta))


def _colour(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


_PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5)]


# -- where the bytes go -----------------------------------------------------------------------
class McapSink(Protocol):
    """What the recorder's MCAP writer offers (``mcap.writer.Writer``)."""

    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...
    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int: ...
    def add_message(self, channel_id: int, log_time: int, data: bytes,
                    publish_time: int) -> None: ...


class LiveServer:
    """The SDK's Foxglove WebSocket server with its own context: one per address per process,
    shared by every run (a viewer stays connected from one run to the next)."""

    def __init__(self, host: str, port: int) -> None:
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="hil", host=host, port=port,
                                            context=self.context)
        self.host, self.port = host, int(self.server.port)
        self._channels: dict[str, foxglove.Channel] = {}

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def log(self, topic: str, schema: foxglove.Schema, encoding: str, data: bytes,
            ns: int) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            ch = foxglove.Channel(topic, schema=schema, message_encoding=encoding,
                                  context=self.context)
            self._channels[topic] = ch
        ch.log(data, log_time=ns)

    def stop(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
        self.server.stop()


_SERVERS: dict[tuple[str, int], LiveServer] = {}


def parse_live(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (defaults 127.0.0.1 and 8765; port 0: any free)."""
    from hil.errors import HilError

    text = (text or DEFAULT_LIVE).strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, "8765"
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise HilError(f"--live {text}: the port '{port_text}' is not a number") from None
    if not 0 <= port <= 65535:
        raise HilError(f"--live {text}: the port must be 0 … 65535")
    return host, port


def live_server(address: str | None) -> LiveServer:
    """The process's server for ``address`` (started on first use; its URL printed)."""
    from hil.errors import HilError

    host, port = parse_live(address)
    server = _SERVERS.get((host, port))
    if server is None:
        try:
            server = LiveServer(host, port)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise HilError(f"--live {host}:{port}: cannot serve there ({exc})") from None
        _SERVERS[(host, port)] = server
        where = "" if host in ("127.0.0.1", "localhost", "::1") else \
            " (a lab network address: anyone who reaches it can watch)"
        print(f"live view: {server.url}{where} — in Foxglove: Open connection → Foxglove "
              "WebSocket", file=sys.stderr, flush=True)
    return server


def stop_live_servers() -> None:
    for server in _SERVERS.values():
        server.stop()
    _SERVERS.clear()


# -- the channels of one run ------------------------------------------------------------------
_LEVELS = {"error": fm.LogLevel.Error, "safety_stop": fm.LogLevel.Error,
           "deadline_miss": fm.LogLevel.Warning, "late_state": fm.LogLevel.Warning,
           "interrupted": fm.LogLevel.Warning, "stop": fm.LogLevel.Info}

_METRICS_SCHEMA = json.dumps({
    "title": "hil.metrics", "type": "object",
    "properties": {"tick": {"type": "integer"}, "t_s": {"type": "number"},
                   "formation_rms_m": {"type": "number"}, "robots_seen": {"type": "integer"},
                   "events": {"type": "integer"}},
    "additionalProperties": {"type": "number"}}).encode()


class RunChannels:
    """One run's ``foxglove.*`` channels: fed by the recorder, written to its MCAP writer and to
    a live server. Each period's messages are built once, in ``period()``."""

    def __init__(self, mcap: McapSink, scene: SceneSpec | None, live: LiveServer | None,
                 period_s: float = 0.1) -> None:
        self.mcap, self.scene, self.live = mcap, scene or SceneSpec(), live
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, int] = {}
        self._states: dict[str, dict[str, Any]] = {}
        self._colours: dict[str, tuple[float, float, float]] = {}
        self._events = 0
        self._t = 0.0
        self._tick = -1
        self._periods = 0
        self._arena_every = max(1, int(round(ARENA_EVERY_S / max(period_s, 1e-6))))
        self._camera: Any = None
        self._camera_t: float | None = None
        self._json_schemas: dict[str, foxglove.Schema] = {}
        self._pending: dict[int, dict[str, dict[str, Any]]] = {}
        self._emitted = -(2 ** 62)

    # the bytes, to both sinks
    def emit(self, topic: str, msg: Any, ns: int) -> None:
        """A ``foxglove.messages`` object on ``topic`` (schema from its class)."""
        schema = _schema_of(type(msg))
        data = msg.encode()
        ch = self._topics.get(topic)
        if ch is None:
            sid = self._schemas.get(schema.name)
            if sid is None:
                sid = self.mcap.register_schema(name=schema.name, encoding=schema.encoding,
                                                data=schema.data)
                self._schemas[schema.name] = sid
            ch = self.mcap.register_channel(topic=topic, message_encoding=schema.encoding,
                                            schema_id=sid)
            self._topics[topic] = ch
        self.mcap.add_message(ch, log_time=ns, data=data, publish_time=ns)
        if self.live is not None:
            self.live.log(topic, schema, schema.encoding, data, ns)

    def json(self, topic: str, name: str, schema: bytes, data: bytes, ns: int) -> None:
        """A JSON message the recorder wrote itself: to the live view too."""
        if self.live is None:
            return
        s = self._json_schemas.get(name)
        if s is None:
            s = foxglove.Schema(name=name, encoding="jsonschema", data=schema)
            self._json_schemas[name] = s
        self.live.log(topic, s, "json", data, ns)

    # what the recorder hands over
    def state(self, msg: Mapping[str, Any]) -> None:
        robot = str(msg.get("robot", ""))
        if robot and "x_m" in msg and "y_m" in msg:
            self._pending.setdefault(int(msg.get("tick", -1)), {})[robot] = dict(msg)
        self._note_time(msg)

    def event(self, msg: Mapping[str, Any]) -> None:
        self._events += 1
        self._note_time(msg)
        kind, t = str(msg.get("kind", "")), float(msg.get("t_s", 0.0))
        self.emit("/log", fm.Log(timestamp=stamp(t), level=_LEVELS.get(kind, fm.LogLevel.Info),
                                 message=f"{kind}: {msg.get('detail', '')}",
                                 name=str(msg.get("robot") or "hil"), file="", line=0),
                  _ns(t))

    def camera(self, view: Any) -> None:
        """A ``vision.in_loop.CameraView`` (recorded once per new frame, at ``period()``)."""
        self._camera = view

    def _note_time(self, msg: Mapping[str, Any]) -> None:
        tick = int(msg.get("tick", -1))
        if tick >= self._tick:
            self._tick, self._t = tick, max(self._t, float(msg.get("t_s", 0.0)))

    # one period
    def period(self) -> None:
        """End of a period: one scene per tick whose states arrived in it (a state that comes
        after its tick's scene, late on a loaded machine, joins the next scene)."""
        for tick in sorted(self._pending):
            batch = self._pending.pop(tick)
            self._states.update(batch)
            if tick > self._emitted:
                self._emitted = tick
                self._scene(max(float(m.get("t_s", 0.0)) for m in batch.values()))
        self._record_camera()

    def _scene(self, t: float) -> None:
        ns, ts = _ns(t), stamp(t)  # one timestamp for all (immutable: the SDK copies it)
        if self._periods % self._arena_every == 0 and (self.scene.outline or
                                                       self.scene.corners):
            self.emit("/arena", self._arena(ts), ns)
        self._periods += 1
        robots = sorted(self._states)
        refs = self._references()
        transforms = [fm.FrameTransform(timestamp=ts, parent_frame_id=TABLE,
                                        child_frame_id=r, translation=fm.Vector3(
                                            x=float(s["x_m"]), y=float(s["y_m"]), z=0.0),
                                        rotation=_yaw(float(s.get("theta_rad", 0.0))))
                      for r, s in ((r, self._states[r]) for r in robots)]
        cam_tf = self._camera_transform(ts)
        if cam_tf is not None:
            transforms.append(cam_tf)
        if transforms:
            self.emit("/tf", fm.FrameTransforms(transforms=transforms), ns)
        if robots:
            self.emit("/poses", fm.PosesInFrame(timestamp=ts, frame_id=TABLE, poses=[
                _pose(float(self._states[r]["x_m"]), float(self._states[r]["y_m"]),
                      0.0, float(self._states[r].get("theta_rad", 0.0))) for r in robots]), ns)
            every = -(-len(robots) // SCENE_ROBOTS_PER_PERIOD)
            if (self._periods - 1) % every == 0:
                self.emit("/scene", self._robots(ts, robots, refs), ns)
        if refs:
            self.emit("/references", fm.PosesInFrame(timestamp=ts, frame_id=TABLE, poses=[
                _pose(x, y, 0.0, th) for x, y, th in refs.values()]), ns)
        self._metrics(t, ns, refs)

    def _references(self) -> dict[str, tuple[float, float, float]]:
        """Each follower's place in the formation: the leader's (head) point + its offset."""
        lead = self._states.get(self.scene.leader or "")
        if lead is None or not self.scene.formation:
            return {}
        hx, hy = ("xh_m", "yh_m") if "xh_m" in lead and "yh_m" in lead else ("x_m", "y_m")
        lx, ly, th = float(lead[hx]), float(lead[hy]), float(lead.get("theta_rad", 0.0))
        return {r: (lx + dx, ly + dy, th) for r, (dx, dy) in sorted(self.scene.formation.items())
                if r in self._states}

    def _colour(self, robot: str) -> tuple[float, float, float]:
        if robot not in self._colours:
            self._colours[robot] = _PALETTE[len(self._colours) % len(_PALETTE)]
        return self._colours[robot]

    def _robots(self, ts: fm.Timestamp, robots: list[str],
                refs: Mapping[str, tuple[float, float, float]]) -> fm.SceneUpdate:
        rad = self.scene.robot_radius_m
        entities = []
        for r in robots:
            s = self._states[r]
            x, y, th = float(s["x_m"]), float(s["y_m"]), float(s.get("theta_rad", 0.0))
            c = self._colour(r)
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id=TABLE, id=f"robot/{r}",
                cylinders=[fm.CylinderPrimitive(pose=_pose(x, y, 0.025, th),
                                                size=fm.Vector3(x=2 * rad, y=2 * rad, z=0.05),
                                                bottom_scale=1.0, top_scale=1.0,
                                                color=_colour(*c, 0.8))],
                arrows=[fm.ArrowPrimitive(pose=_pose(x, y, 0.055, th), shaft_length=1.5 * rad,
                                          shaft_diameter=0.008, head_length=0.02,
                                          head_diameter=0.02, color=_colour(0.1, 0.1, 0.1))],
                texts=[fm.TextPrimitive(pose=_pose(x, y, 0.09), billboard=True, font_size=14,
                                        scale_invariant=True, color=_colour(*c), text=r)]))
        for r, (x, y, _th) in refs.items():
            c = self._colour(r)
            s = self._states[r]
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id=TABLE, id=f"reference/{r}",
                spheres=[fm.SpherePrimitive(pose=_pose(x, y, 0.005),
                                            size=fm.Vector3(x=0.03, y=0.03, z=0.01),
                                            color=_colour(*c, 0.5))],
                lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                        pose=_pose(0.0, 0.0), thickness=2.0,
                                        scale_invariant=True, color=_colour(*c, 0.6),
                                        points=[fm.Point3(x=x, y=y, z=0.005), fm.Point3(
                                            x=float(s.get("xh_m", s["x_m"])),
                                            y=float(s.get("yh_m", s["y_m"])), z=0.005)])]))
        return fm.SceneUpdate(entities=entities)

    def _arena(self, ts: fm.Timestamp) -> fm.SceneUpdate:
        sc = self.scene
        lines = []
        if sc.outline:
            pts = [fm.Point3(x=x, y=y, z=0.0) for x, y in [*sc.outline, sc.outline[0]]]
            lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                          pose=_pose(0.0, 0.0), thickness=3.0,
                                          scale_invariant=True, color=_colour(0.2, 0.2, 0.2),
                                          points=pts))
        side = sc.corner_size_m or 0.05
        cubes = [fm.CubePrimitive(pose=_pose(x, y, 0.001),
                                  size=fm.Vector3(x=side, y=side, z=0.002),
                                  color=_colour(0.05, 0.05, 0.05))
                 for x, y in sc.corners.values()]
        texts = [fm.TextPrimitive(pose=_pose(x, y, 0.02), billboard=True, font_size=12,
                                  scale_invariant=True, color=_colour(0.3, 0.3, 0.3),
                                  text=f"corner {i}") for i, (x, y) in sc.corners.items()]
        return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=ts, frame_id=TABLE,
                                                       id="arena", lines=lines, cubes=cubes,
                                                       texts=texts)])

    def _metrics(self, t: float, ns: int, refs: Mapping[str, tuple[float, float, float]]) -> None:
        values: dict[str, Any] = {"tick": self._tick, "t_s": t, "robots_seen": len(self._states),
                                  "events": self._events}
        errs = []
        for r, (x, y, _th) in refs.items():
            s = self._states[r]
            e = math.hypot(float(s.get("xh_m", s["x_m"])) - x, float(s.get("yh_m", s["y_m"])) - y)
            values[f"formation_error_{r}_m"] = e
            errs.append(e)
        if errs:
            values["formation_rms_m"] = math.sqrt(sum(e * e for e in errs) / len(errs))
        data = json.dumps(values, separators=(",", ":")).encode()
        ch = self._topics.get("/metrics")
        if ch is None:
            sid = self.mcap.register_schema(name="hil.metrics", encoding="jsonschema",
                                            data=_METRICS_SCHEMA)
            ch = self.mcap.register_channel(topic="/metrics", message_encoding="json",
                                            schema_id=sid)
            self._topics["/metrics"] = ch
        self.mcap.add_message(ch, log_time=ns, data=data, publish_time=ns)
        self.json("/metrics", "hil.metrics", _METRICS_SCHEMA, data, ns)

    # the camera
    def _camera_transform(self, ts: fm.Timestamp) -> fm.FrameTransform | None:
        view = self._camera
        if view is None or view.rvec is None or view.tvec is None:
            return None
        import cv2

        R, _ = cv2.Rodrigues(np.asarray(view.rvec, dtype=float).reshape(3))
        Rt = R.T  # camera → table
        pos = -Rt @ np.asarray(view.tvec, dtype=float).reshape(3)
        return fm.FrameTransform(timestamp=ts, parent_frame_id=TABLE,
                                 child_frame_id=CAMERA,
                                 translation=fm.Vector3(x=float(pos[0]), y=float(pos[1]),
                                                        z=float(pos[2])),
                                 rotation=_quat(Rt))

    def _record_camera(self) -> None:
        """A new frame: JPEG, the detections, and (once a second) the intrinsics."""
        view = self._camera
        if view is None or view.t_s == self._camera_t:
            return
        self._camera_t = view.t_s
        import cv2

        t, ns = float(view.t_s), _ns(float(view.t_s))
        ok, jpeg = cv2.imencode(".jpg", view.image, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if not ok:
            return
        self.emit("/camera/image", fm.CompressedImage(timestamp=stamp(t), frame_id=CAMERA,
                                                      data=jpeg.tobytes(), format="jpeg"), ns)
        self.emit("/camera/detections", detections(view, t), ns)
        model = view.model
        if model is not None and (self._periods - 1) % self._arena_every == 0:
            K = [float(v) for v in np.asarray(model.camera_matrix, dtype=float).reshape(9)]
            D = [float(v) for v in np.asarray(model.dist_coeffs, dtype=float).reshape(-1)]
            self.emit("/camera/calibration", fm.CameraCalibration(
                timestamp=stamp(t), frame_id=CAMERA, width=int(model.width),
                height=int(model.height), distortion_model="plumb_bob", D=(D + [0.0] * 5)[:5],
                K=K, R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[K[0], K[1], K[2], 0.0, K[3], K[4], K[5], 0.0, K[6], K[7], K[8], 0.0]), ns)


def detections(view: Any, t: float) -> fm.ImageAnnotations:
    """The tracker's detections on its frame: each marker outlined (robots green, corner markers
    blue) and named."""
    arena = getattr(view, "arena", None)
    names = {m.marker_id: n for n, m in arena.robots.items()} if arena is not None else {}
    points, texts = [], []
    ts = stamp(t)
    for marker_id, corners in sorted(view.output.corners_px.items()):
        pts = np.asarray(corners, dtype=float).reshape(-1, 2)
        robot = names.get(int(marker_id))
        colour = _colour(0.1, 0.85, 0.2) if robot else _colour(0.1, 0.4, 1.0)
        points.append(fm.PointsAnnotation(
            timestamp=ts, type=fm.PointsAnnotationType.LineLoop,
            points=[fm.Point2(x=float(x), y=float(y)) for x, y in pts], outline_color=colour,
            thickness=3.0))
        texts.append(fm.TextAnnotation(
            timestamp=ts, position=fm.Point2(x=float(pts[0, 0]), y=float(pts[0, 1]) - 6),
            text=robot or f"corner {int(marker_id)}", font_size=18.0, text_color=colour,
            background_color=_colour(0.0, 0.0, 0.0, 0.6)))
    return fm.ImageAnnotations(timestamp=ts, points=points, texts=texts)


def _ns(t_s: float) -> int:
    return int(round(max(t_s, 0.0) * 1e9))
