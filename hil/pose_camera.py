"""``pose_source: {kind: camera}``: the marker tracker on rendered frames (sim backend) or on the
lab's webcam (hardware). This is the glue from the experiment and lab files to ``vision/``.

Experiment keys (paths relative to the experiment file)::

    pose_source:
      kind: camera
      arena: arena.example.yaml        # required: markers, corner markers, tracker settings
      camera: camera.example.yaml      # optional: intrinsics (else the arena's; sim: else ideal)
      markers: {F1: 10, L: 13}         # optional: robot → marker id, overrides the arena's
      resolution: [1280, 720]          # optional: capture size (intrinsics scaled to it)
      synthetic: {...}                 # sim backend only, see SyntheticSection
      device: 0                        # hardware: capture device (default: the lab file's)

On hardware the lab file's ``arena`` and ``camera`` (paths relative to the lab file),
``robots.<name>.marker_id`` and the camera device take precedence: they describe the real table.
On the sim backend the world's plants are rendered and the tracker's output, not the truth, is
the reading. A robot the tracker has never seen is left out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from hil.config import Node
from hil.interfaces import PoseSource
from hil.pose_sources import PoseContext, PoseSourceKind
from hil.schema import Field, Section
from vision.arena import Arena, load_arena
from vision.camera_model import CameraModel, load_camera
from vision.in_loop import CapturePoseSource, SyntheticCameraPoseSource, auto_camera_pose
from vision.synthetic import RenderOptions, SyntheticCamera, look_at
from vision.table_frame import load_table_frame
from vision.tracker import Tracker


class SyntheticSection(Section):
    """``pose_source.synthetic``: the rendered camera of the sim backend."""

    position_m: list[float] | None = Field(None, min_length=3, max_length=3, description=(
        "camera centre in the table frame [m] (default: above the corner markers, tilted)"))
    look_at_m: list[float] | None = Field(None, min_length=3, max_length=3, description=(
        "the point the camera looks at [m] (default: the corner markers' centre)"))
    up_hint: list[float] = Field(default_factory=lambda: [0.0, 1.0, 0.0], min_length=3,
                                 max_length=3, description="a direction that is up in the image")
    hfov_deg: float = Field(70.0, ge=10, le=150, description="horizontal field of view without "
                            "a camera file [deg]")
    blur_sigma_px: float | None = Field(None, ge=0, description="Gaussian blur [px]")
    noise_sigma: float | None = Field(None, ge=0, description="image noise [grey levels of 255]")
    gradient: float | None = Field(None, ge=0, description="lighting gradient across the image")
    vignette: float | None = Field(None, ge=0, description="vignetting strength")
    supersample: int | None = Field(None, ge=1, le=8, description="render supersampling factor")
    seed: int | None = Field(None, description="seed of the image noise")


class CameraConfig(Section):
    kind: Literal["camera"] = Field(description="the ArUco tracker on camera frames")
    arena: str = Field(description="arena file: markers, corner markers, tracker settings")
    camera: str | None = Field(None, description="intrinsics file (else the arena's; sim: an "
                               "ideal camera)")
    markers: dict[str, int] = Field(default_factory=dict, description="robot → marker id, "
                                    "overriding the arena's")
    resolution: list[int] | None = Field(None, min_length=2, max_length=2, description=(
        "capture size [width, height] in pixels; intrinsics are scaled to it"))
    synthetic: SyntheticSection = Field(default_factory=SyntheticSection,
                                        description="the rendered camera (sim backend)")
    device: int | str | None = Field(None, description="capture device on hardware (default: "
                                     "the lab file's camera device)")


def _path(node: Node, base_dir: Path) -> Path:
    p = Path(node.as_str())
    p = p if p.is_absolute() else base_dir / p
    if not p.exists():
        raise node.error(f"no such file: {p}")
    return p


class CameraKind(PoseSourceKind):
    name, Config = "camera", CameraConfig

    def check(self, config: Any, ctx: PoseContext) -> None:
        size = config.resolution
        if size is not None and min(size) < 16:
            raise ctx.node["resolution"].error("expected [width, height] in whole pixels")

    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        arena = self._arena(config, ctx)
        camera = self._camera(config, ctx, arena)
        if ctx.backend == "sim":
            return self._synthetic(config, ctx, arena, camera)
        return self._capture(config, ctx, arena, camera)

    @staticmethod
    def _hardware_lab(ctx: PoseContext) -> Any:
        return ctx.lab if ctx.backend != "sim" else None

    def _arena(self, config: CameraConfig, ctx: PoseContext) -> Arena:
        lab = self._hardware_lab(ctx)
        node = ctx.node
        if lab is not None and lab.spec.arena is not None:
            arena = load_arena(_path(lab.doc["arena"], lab.folder))
        else:
            arena = load_arena(_path(node["arena"], ctx.base_dir))
        ids = dict(config.markers)
        if lab is not None:
            ids.update(lab.marker_ids())
        if ids:
            try:
                arena = arena.with_robots({**{n: r.marker_id for n, r in arena.robots.items()},
                                           **ids})
            except ValueError as exc:
                raise (node["markers"] if "markers" in node else node["arena"]).error(
                    str(exc)) from None
        missing = [r for r in ctx.robots if r not in arena.robots]
        if missing:
            raise node["arena"].error(f"no marker for robot(s) {', '.join(missing)} in "
                                      f"{arena.source} (add them to its robots, or give "
                                      "pose_source.markers)")
        return arena

    def _camera(self, config: CameraConfig, ctx: PoseContext,
                arena: Arena) -> CameraModel | None:
        lab = self._hardware_lab(ctx)
        lab_cam = lab.camera() if lab is not None else None
        if lab_cam is not None and lab_cam.file is not None:
            cam_node = lab.doc["camera"]
            file_node = cam_node["file"] if cam_node.is_map() else cam_node
            return load_camera(_path(file_node, lab.folder))
        if config.camera is not None:
            return load_camera(_path(ctx.node["camera"], ctx.base_dir))
        if arena.camera_path is not None:
            return load_camera(arena.camera_path)
        return None

    def _synthetic(self, config: CameraConfig, ctx: PoseContext, arena: Arena,
                   camera: CameraModel | None) -> PoseSource:
        if ctx.world is None:
            raise ctx.node["kind"].error("the sim backend gave no world to render")
        syn = config.synthetic
        if camera is None:
            w, h = config.resolution or (1280, 720)
            camera = CameraModel.from_fov(w, h, syn.hfov_deg)
        elif config.resolution is not None:
            camera = camera.scaled(*config.resolution)
        pos_auto, target_auto = auto_camera_pose(arena, camera)
        pos = syn.position_m or pos_auto
        target = syn.look_at_m or target_auto
        where = f"{ctx.node.path}.synthetic"
        if pos[2] <= max(r.height_m for r in arena.robots.values()):
            raise ctx.node.error("the camera must be above the markers (position_m z)",
                                 field=f"{where}.position_m")
        opts = {k: v for k, v in syn.model_dump().items() if v is not None and k in (
            "blur_sigma_px", "noise_sigma", "gradient", "vignette", "supersample", "seed")}
        try:
            rvec, tvec = look_at(pos, target, tuple(syn.up_hint))  # type: ignore[arg-type]
        except ValueError as exc:
            raise ctx.node.error(str(exc), field=where) from None
        synthetic = SyntheticCamera(camera, rvec, tvec, RenderOptions(**opts))
        hidden = synthetic_hidden_corners(synthetic, arena)
        if hidden:
            raise ctx.node.error(f"the synthetic camera does not see corner marker(s) {hidden}; "
                                 "move synthetic.position_m / look_at_m or widen the lens",
                                 field=where)
        return SyntheticCameraPoseSource(ctx.world, arena, synthetic, Tracker(arena, camera))

    def _capture(self, config: CameraConfig, ctx: PoseContext, arena: Arena,
                 camera: CameraModel | None) -> PoseSource:
        from vision.sources import CaptureSource

        lab = ctx.lab
        lab_cam = lab.camera() if lab is not None else None
        device = config.device if config.device is not None else \
            (lab_cam.device if lab_cam is not None else None)
        if device is None:
            raise ctx.node.error("no camera device: give pose_source.device, or camera: "
                                 "{device: ...} in the lab file", field=f"{ctx.node.path}.device")
        size = config.resolution or (lab_cam.resolution if lab_cam is not None else None)
        if camera is None:
            raise ctx.node.error("a camera file (intrinsics) is needed on hardware: the marker "
                                 "height correction needs them; run `hil calibrate intrinsics`",
                                 field=f"{ctx.node.path}.camera")
        if size is not None:
            camera = camera.scaled(*size)
        table = None
        if arena.table_frame_path is not None and arena.table_frame_path.exists():
            table = load_table_frame(arena.table_frame_path, camera)
        source = CaptureSource(device, width=camera.width, height=camera.height)
        return CapturePoseSource(source, Tracker(arena, camera, table))


def synthetic_hidden_corners(cam: SyntheticCamera, arena: Arena) -> list[int]:
    """The corner markers a synthetic camera cannot see (a silent empty run otherwise)."""
    pts = np.array([[x, y, 0.0] for x, y in arena.corners.values()])
    rel = pts @ cam._R.T + cam.tvec
    px = cam.project(pts)
    ok = (rel[:, 2] > 0) & (px[:, 0] >= 0) & (px[:, 0] < cam.model.width) & \
        (px[:, 1] >= 0) & (px[:, 1] < cam.model.height)
    return [i for i, good in zip(arena.corners, ok, strict=True) if not good]
