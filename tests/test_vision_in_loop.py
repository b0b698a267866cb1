"""`pose_source: {kind: camera}` on the sim backend: rendered world → real tracker → readings."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.config import load_text
from hil.errors import ConfigError
from sim_backends.base import World
from sim_backends.diffdrive import P1_GEOMETRY, DiffDrive
from vision.in_loop import SyntheticCameraPoseSource, make_pose_source

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"

SPEC = """\
pose_source:
  kind: camera
  arena: arena.example.yaml
  camera: camera.example.yaml
  resolution: [1280, 720]
  synthetic: {position_m: [0.33, 0.35, 1.75], look_at_m: [0.33, 0.75, 0.0], noise_sigma: 2.0}
"""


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
    ("arena: arena.example.yaml", "markers: {F1: 10}\n  arena: nope.yaml"),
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
