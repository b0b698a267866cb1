"""`pose_source: {kind: camera}` for the runner: the real tracker on rendered frames (sim backend)
or on the lab's webcam (hardware).

Experiment keys (paths relative to the experiment file)::

    pose_source:
      kind: camera
      arena: arena.example.yaml        # required: markers, corner markers, tracker settings
      camera: camera.example.yaml      # optional: intrinsics (else the arena's; sim: else ideal)
      markers: {F1: 10, L: 13}         # optional: robot → marker id, overrides the arena's
      resolution: [1280, 720]          # optional: capture size (intrinsics scaled to it)
      synthetic:                       # sim backend only
        position_m: [0.35, -0.2, 1.6]  # camera centre in the table frame (default: above)
        look_at_m: [0.35, 0.6, 0.0]    # default: centre of the corner markers
        hfov_deg: 70                   # only without a camera file
        blur_sigma_px: 0.6
        noise_sigma: 2.0               # grey levels (of 255)
        gradient: 0.1                  # lighting gradient across the image
        vignette: 0.1
        supersample: 2
      device: 0                        # hardware: capture device (default: the lab file's)

On hardware the lab file's ``arena`` and ``camera`` (paths, relative to the lab file),
``robots.<name>.marker_id`` and the camera device take precedence: they describe the real
table. ``camera`` is a file path or a map ``{file:, device:, resolution:}`` (device: an index or
/dev/videoN).

On the sim backend the world's plants (their ``truth()``) are rendered and the tracker's
output, not the truth, is the reading. A robot the tracker has never seen is left out.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Node
from hil.errors import ConfigError
from hil.interfaces import PoseSource
from vision.arena import Arena, load_arena
from vision.camera_model import CameraModel, load_camera
from vision.synthetic import RenderOptions, SyntheticCamera, look_at
from vision.table_frame import load_table_frame
from vision.tracker import Tracker, TrackOutput

SPEC_KEYS = {"kind", "arena", "camera", "markers", "resolution", "synthetic", "device"}
SYNTHETIC_KEYS = {"position_m", "look_at_m", "hfov_deg", "blur_sigma_px", "noise_sigma",
                  "gradient", "vignette", "supersample", "seed", "up_hint"}


def _readings(out: TrackOutput) -> dict[str, dict[str, float]]:
    return {name: p.reading() for name, p in out.poses.items()}


class SyntheticCameraPoseSource(PoseSource):
    """Renders the world with a synthetic camera each read and runs the tracker on the frame."""

    def __init__(self, world: Any, arena: Arena, camera: SyntheticCamera,
                 tracker: Tracker) -> None:
        self.world, self.arena, self.camera, self.tracker = world, arena, camera, tracker
        self.last_image: np.ndarray | None = None
        self.last_output: TrackOutput | None = None
        self.render_s = 0.0
        self.track_s = 0.0
        self.frames = 0

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        t0 = time.perf_counter()
        image = self.camera.render_world(self.arena, self.world)
        t1 = time.perf_counter()
        out = self.tracker.process(image, t_s)
        self.render_s += t1 - t0
        self.track_s += time.perf_counter() - t1
        self.frames += 1
        self.last_image, self.last_output = image, out
        return _readings(out)


class CapturePoseSource(PoseSource):
    """A live camera: the newest frame, stamped on arrival, mapped to run time."""

    def __init__(self, source: Any, tracker: Tracker) -> None:
        self.source, self.tracker = source, tracker
        self._last_index = -1
        self._last: dict[str, dict[str, float]] = {}

    def open(self) -> None:
        self.source.open()

    def close(self) -> None:
        self.source.close()

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        frame = self.source.latest() or self.source.read()
        if frame.index == self._last_index:
            return self._last  # no newer frame this tick: the last poses stand
        # the frame's arrival (monotonic) expressed in run time
        t_frame = t_s - (time.monotonic() - frame.t_s)
        self._last_index = frame.index
        self._last = _readings(self.tracker.process(frame.image, t_frame))
        return self._last


def _path(node: Node, base_dir: Path) -> Path:
    p = Path(node.as_str())
    p = p if p.is_absolute() else base_dir / p
    if not p.exists():
        raise node.error(f"no such file: {p}")
    return p


def _auto_pose(arena: Arena, model: CameraModel) -> tuple[list[float], list[float]]:
    """Above the corner markers' centre, high enough to see them all, tilted ~10° along y."""
    xy = np.array(list(arena.corners.values()))
    lo, hi = xy.min(axis=0) - arena.corner_size_m, xy.max(axis=0) + arena.corner_size_m
    centre = (lo + hi) / 2
    span = hi - lo
    h = 1.15 * max(span[0] * model.fx / model.width, span[1] * model.fy / model.height)
    return [float(centre[0]), float(centre[1] - 0.18 * h), float(h)], \
        [float(centre[0]), float(centre[1]), 0.0]


def make_pose_source(spec: Node, *, backend: str, world: Any, robots: Mapping[str, Any],
                     lab: Node | None, base_dir: Path) -> PoseSource:
    """The camera pose source of an experiment (see the module docstring for the keys)."""
    spec.check_keys(SPEC_KEYS, required={"kind", "arena"})
    hardware = backend != "sim"
    lab_map = lab if lab is not None and lab.is_map() else None
    lab_dir = Path(lab_map.file).parent if lab_map is not None else base_dir
    lab_cam = lab_map.get("camera") if lab_map is not None else None
    # on hardware the lab's own arena, camera file and marker ids describe the real table
    arena_node = spec["arena"]
    if hardware and lab_map is not None and "arena" in lab_map:
        arena = load_arena(_path(lab_map["arena"], lab_dir))
    else:
        arena = load_arena(_path(arena_node, base_dir))
    ids: dict[str, int] = {}
    if "markers" in spec:
        for name, node in spec["markers"].items():
            ids[str(name)] = node.as_int(min=0)
    if hardware and lab_map is not None and "robots" in lab_map and lab_map["robots"].is_map():
        for name, rnode in lab_map["robots"].items():
            if rnode.is_map() and "marker_id" in rnode:
                ids[str(name)] = rnode["marker_id"].as_int(min=0)
    if ids:
        try:
            arena = arena.with_robots({**{n: r.marker_id for n, r in arena.robots.items()},
                                       **ids})
        except ValueError as exc:
            where = spec["markers"] if "markers" in spec else arena_node
            raise where.error(str(exc)) from None
    missing = [r for r in robots if r not in arena.robots]
    if missing:
        raise arena_node.error(f"no marker for robot(s) {', '.join(missing)} in "
                               f"{arena.source} (add them to its robots, or give "
                               "pose_source.markers)")
    camera: CameraModel | None = None
    if hardware and lab_cam is not None and lab_cam.value is not None:
        file_node = lab_cam.get("file") if lab_cam.is_map() else lab_cam
        if file_node is not None:
            camera = load_camera(_path(file_node, lab_dir))
    if camera is None and "camera" in spec:
        camera = load_camera(_path(spec["camera"], base_dir))
    elif camera is None and arena.camera_path is not None:
        camera = load_camera(arena.camera_path)
    size: tuple[int, int] | None = None
    if "resolution" in spec:
        w, h = spec["resolution"].as_floats(2)
        if w < 16 or h < 16 or w != int(w) or h != int(h):
            raise spec["resolution"].error("expected [width, height] in whole pixels")
        size = (int(w), int(h))

    if backend == "sim":
        if world is None:
            raise spec["kind"].error("the sim backend gave no world to render")
        syn = spec.get("synthetic", {})
        assert syn is not None
        syn.check_keys(SYNTHETIC_KEYS)
        if camera is None:
            fov = syn.get("hfov_deg", 70.0)
            assert fov is not None
            w, h = size or (1280, 720)
            camera = CameraModel.from_fov(w, h, fov.as_float(min=10, max=150))
        elif size is not None:
            camera = camera.scaled(*size)
        pos_auto, target_auto = _auto_pose(arena, camera)
        pos = syn["position_m"].as_floats(3) if "position_m" in syn else pos_auto
        target = syn["look_at_m"].as_floats(3) if "look_at_m" in syn else target_auto
        up = tuple(syn["up_hint"].as_floats(3)) if "up_hint" in syn else (0.0, 1.0, 0.0)
        if pos[2] <= max(r.height_m for r in arena.robots.values()):
            raise syn.error("the camera must be above the markers (position_m z)",
                            field=f"{syn.path}.position_m")
        opts: dict[str, Any] = {}
        for key in ("blur_sigma_px", "noise_sigma", "gradient", "vignette"):
            if key in syn:
                opts[key] = syn[key].as_float(min=0.0)
        if "supersample" in syn:
            opts["supersample"] = syn["supersample"].as_int(min=1, max=8)
        if "seed" in syn:
            opts["seed"] = syn["seed"].as_int()
        try:
            rvec, tvec = look_at(pos, target, up)  # type: ignore[arg-type]
        except ValueError as exc:
            raise syn.error(str(exc)) from None
        synthetic = SyntheticCamera(camera, rvec, tvec, RenderOptions(**opts))
        _check_visible(synthetic, arena, spec)
        return SyntheticCameraPoseSource(world, arena, synthetic, Tracker(arena, camera))

    # hardware: a live capture named in the spec or in the lab file
    from vision.sources import CaptureSource

    dev_node = spec.get("device")
    if dev_node is None and lab_cam is not None and lab_cam.is_map():
        dev_node = lab_cam.get("device")
    if dev_node is None:
        raise spec.error("no camera device: give pose_source.device, or camera: {device: ...} "
                         "in the lab file", field=f"{spec.path}.device")
    device: int | str = dev_node.value if isinstance(dev_node.value, int) \
        else dev_node.as_str()
    if size is None and lab_cam is not None and lab_cam.is_map() and "resolution" in lab_cam:
        w, h = lab_cam["resolution"].as_floats(2)
        size = (int(w), int(h))
    if camera is None:
        raise spec.error("a camera file (intrinsics) is needed on hardware: the marker "
                         "height correction needs them; run `hil calibrate intrinsics`",
                         field=f"{spec.path}.camera")
    if size is not None:
        camera = camera.scaled(*size)
    table = None
    if arena.table_frame_path is not None and arena.table_frame_path.exists():
        table = load_table_frame(arena.table_frame_path, camera)
    source = CaptureSource(device, width=camera.width, height=camera.height)
    return CapturePoseSource(source, Tracker(arena, camera, table))


def _check_visible(cam: SyntheticCamera, arena: Arena, spec: Node) -> None:
    """Refuse a synthetic camera that cannot see the corner markers (a silent empty run)."""
    pts = np.array([[x, y, 0.0] for x, y in arena.corners.values()])
    rel = pts @ cam._R.T + cam.tvec
    px = cam.project(pts)
    ok = (rel[:, 2] > 0) & (px[:, 0] >= 0) & (px[:, 0] < cam.model.width) & \
        (px[:, 1] >= 0) & (px[:, 1] < cam.model.height)
    if not np.all(ok):
        bad = [i for i, good in zip(arena.corners, ok, strict=True) if not good]
        raise ConfigError(f"the synthetic camera does not see corner marker(s) {bad}; move "
                          "synthetic.position_m / look_at_m or widen the lens",
                          file=spec.file, line=spec.line, field=f"{spec.path}.synthetic")
