"""`pose_source: {kind: camera}` on the sim backend: rendered world → real tracker → readings."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.config import Node, load_text
from hil.errors import ConfigError
from hil.interfaces import PoseSource
from hil.lab import Lab, LabFile
from hil.pose_sources import PoseContext, checked, read_pose_source
from hil.schema import parse
from sim_backends.base import World
from sim_backends.diffdrive import P1_GEOMETRY, DiffDrive
from vision.in_loop import SyntheticCameraPoseSource

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"

SPEC = """\
pose_source:
  kind: camera
  arena: arena.example.yaml
  camera: camera.example.yaml
  resolution: [1280, 720]
  synthetic: {position_m: [0.33, 0.35, 1.75], look_at_m: [0.33, 0.75, 0.0], noise_sigma: 2.0}
"""


def make_pose_source(spec: Node, *, backend: str, world: World | None, robots: dict,
                     lab: Node | None, base_dir: Path) -> PoseSource:
    """What the runner does with a ``pose_source`` section (hil/pose_camera.py)."""
    pose = read_pose_source(spec)
    lab_obj = Lab(Path(lab.file), lab, parse(lab, LabFile)) if lab is not None else None
    ctx = PoseContext(backend=backend, node=spec, robots=robots, study=None,  # type: ignore
                      base_dir=base_dir, world=world, lab=lab_obj)
    return checked(pose, ctx).kind.build(pose.config, ctx)


def world() -> World:
    w = World()
    for name, (x, y, th) in {"F1": (0.0, 1.1, 0.3), "F2": (0.0, 0.8, 0.0),
                             "F3": (0.0, 0.3, -0.5), "L": (0.0, 0.6, 1.0)}.items():
        plant = DiffDrive(P1_GEOMETRY, x, y, th)
        plant.set_wheel_speeds(3.0, 3.5)
        w.add(name, plant)
    return w


def test_camera_pose_source_follows_the_plants() -> None:
    w = world()
    spec = load_text(SPEC, str(EXPERIMENTS / "x.yaml"))["pose_source"]
    source = make_pose_source(spec, backend="sim", world=w, robots=dict.fromkeys(w.plants),
                              lab=None, base_dir=EXPERIMENTS)
    assert isinstance(source, SyntheticCameraPoseSource)
    errs = []
    with source:
        for k in range(6):
            t = 0.1 * k
            reading = source.read(t)
            assert set(reading) == set(w.plants)
            for name, plant in w.plants.items():
                truth = plant.truth()
                r = reading[name]
                errs.append(math.hypot(r["x_m"] - truth["x_m"], r["y_m"] - truth["y_m"]))
                # 5 cm markers are ~22 px at 1.75 m: about 1 deg of heading noise per frame
                assert abs(math.remainder(r["theta_rad"] - truth["theta_rad"], math.tau)) < 0.04
                assert r["stale"] == 0.0
            w.step(0.1)
    print(f"\nin loop at 1280x720, 1.75 m: mean error {1e3 * sum(errs) / len(errs):.2f} mm")
    assert max(errs) < 0.003


@pytest.mark.parametrize(("edit", "message"), [
    ("arena: arena.example.yaml", "markers: {F1: 9}\n  arena: nope.yaml"),
    ("arena: arena.example.yaml", "markers: {F1: 40}\n  arena: arena.example.yaml"),
    ("resolution: [1280, 720]", "resolution: [960]"),
    ("look_at_m: [0.33, 0.75, 0.0]", "look_at_m: [5.0, 5.0, 0.0]"),
])
def test_spec_errors(edit: str, message: str) -> None:
    w = world()
    spec = load_text(SPEC.replace(edit, message), str(EXPERIMENTS / "x.yaml"))["pose_source"]
    with pytest.raises(ConfigError) as info:
        make_pose_source(spec, backend="sim", world=w, robots=dict.fromkeys(w.plants),
                         lab=None, base_dir=EXPERIMENTS)
    text = str(info.value)
    assert "\n" not in text and "x.yaml:" in text


def test_unknown_robot_and_hardware_without_device() -> None:
    w = world()
    spec = load_text(SPEC, str(EXPERIMENTS / "x.yaml"))["pose_source"]
    with pytest.raises(ConfigError, match="no marker for robot"):
        make_pose_source(spec, backend="sim", world=w, robots={"F9": None}, lab=None,
                         base_dir=EXPERIMENTS)
    with pytest.raises(ConfigError, match="no camera device"):
        make_pose_source(spec, backend="hardware", world=None, robots={"F1": None}, lab=None,
                         base_dir=EXPERIMENTS)


def test_hardware_path_uses_the_lab_file(tmp_path: Path) -> None:
    """The lab's arena, camera file, marker ids and camera device (a video file standing in
    for the webcam) are used on hardware."""
    import cv2

    from vision.arena import load_arena
    from vision.camera_model import load_camera
    from vision.in_loop import CapturePoseSource
    from vision.synthetic import SyntheticCamera

    arena = load_arena(EXPERIMENTS / "arena.example.yaml").with_robots(
        {"F1": 7, "F2": 2, "F3": 3, "L": 4})
    model = load_camera(EXPERIMENTS / "camera.example.yaml")
    cam = SyntheticCamera.looking_at(model, [0.33, 0.35, 1.75], [0.33, 0.75, 0.0])
    w = world()
    video = tmp_path / "webcam.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, model.size)
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for _ in range(3):
        writer.write(cv2.cvtColor(cam.render_world(arena, w), cv2.COLOR_GRAY2BGR))
    writer.release()
    lab = tmp_path / "lab.yaml"
    lab.write_text(f"robots:\n  F1: {{device: 'epuck+fake://', marker_id: 7}}\n"
                   f"camera: {{file: {EXPERIMENTS / 'camera.example.yaml'}, device: {video}}}\n"
                   f"arena: {EXPERIMENTS / 'arena.example.yaml'}\n")
    spec = load_text(SPEC, str(EXPERIMENTS / "x.yaml"))["pose_source"]
    source = make_pose_source(spec, backend="hardware", world=None,
                              robots=dict.fromkeys(w.plants), lab=load_text(lab.read_text(),
                                                                            str(lab)),
                              base_dir=EXPERIMENTS)
    assert isinstance(source, CapturePoseSource)
    with source:
        reading = source.read(0.0)
    assert set(reading) == {"F1", "F2", "F3", "L"}  # F1 found under the lab's id 7
    truth = w.plants["F1"].truth()
    assert math.hypot(reading["F1"]["x_m"] - truth["x_m"], reading["F1"]["y_m"] - truth["y_m"]) \
        < 0.005

    lab.write_text(lab.read_text().replace("marker_id: 7", "marker_id: 41"))
    with pytest.raises(ConfigError, match="is a corner marker"):
        make_pose_source(spec, backend="hardware", world=None, robots=dict.fromkeys(w.plants),
                         lab=load_text(lab.read_text(), str(lab)), base_dir=EXPERIMENTS)
