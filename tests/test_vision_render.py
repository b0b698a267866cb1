"""The synthetic camera's incremental frames (static planes rendered once, robots over them) and its
noise bank give the same bits as rendering every stage over the whole frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vision import synthetic
from vision.arena import load_arena
from vision.camera_model import CameraModel, load_camera
from vision.scenes import reference_scene
from vision.synthetic import RenderOptions, SyntheticCamera, look_at

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
ARENA = load_arena(EXPERIMENTS / "arena.example.yaml")
OPTIONS = {
    "p1 camera": RenderOptions(blur_sigma_px=0.6, noise_sigma=2.0, gradient=0.1, vignette=0.1,
                               supersample=2),
    "wide blur, no noise": RenderOptions(blur_sigma_px=1.3, supersample=3),
    "no blur": RenderOptions(noise_sigma=1.0, gradient=0.2),
}


def _model(distortion: bool) -> CameraModel:
    model = load_camera(EXPERIMENTS / "camera.example.yaml").scaled(640, 360)
    if not distortion:
        model.dist_coeffs[:] = 0.0
    return model


def _on_pixel(cam: SyntheticCamera, u: float, v: float, z: float) -> tuple[float, float]:
    """The table point at height ``z`` seen at pixel (u, v) (lens distortion ignored)."""
    centre = -cam._R.T @ cam.tvec
    ray = cam._R.T @ np.linalg.solve(cam.model.camera_matrix, [u, v, 1.0])
    p = centre + (z - centre[2]) / ray[2] * ray
    return float(p[0]), float(p[1])


def _poses(cam: SyntheticCamera, k: int, rng: np.random.Generator) -> dict[str, dict]:
    """Robots anywhere on and off the frame, at its edges (the blur's and remap's borders) and
    overlapping one another."""
    w, h = cam.model.width, cam.model.height
    edges = [(2, 2), (w / 2, 1), (w - 2, h - 2), (1, h / 2), (w / 2, h - 1), (w - 1, 3)]
    poses = {}
    for i, name in enumerate(ARENA.robots):
        if (k + i) % 3 == 0:
            x, y = _on_pixel(cam, *edges[(k + i) % len(edges)], 0.05)
        else:
            x, y = rng.uniform(-0.9, 1.6), rng.uniform(-0.3, 1.8)
        poses[name] = {"x_m": x, "y_m": y, "theta_rad": rng.uniform(-np.pi, np.pi)}
    if k % 4 == 1:
        poses["F2"] = dict(poses["F1"], x_m=poses["F1"]["x_m"] + 0.03)
    return poses


@pytest.mark.parametrize("distortion", [True, False], ids=["distortion", "ideal lens"])
@pytest.mark.parametrize("options", list(OPTIONS.values()), ids=list(OPTIONS))
def test_incremental_frames_equal_full_renders(options: RenderOptions, distortion: bool) -> None:
    model = _model(distortion)
    rvec, tvec = look_at([0.33, 0.35, 1.75], [0.33, 0.75, 0.0])
    incremental = SyntheticCamera(model, rvec, tvec, options)
    full = SyntheticCamera(model, rvec, tvec, options)
    rng = np.random.default_rng(3)
    for k in range(14):
        poses = _poses(incremental, k, rng)
        extra = [(2, 0.3, 0.7)] if 5 <= k < 9 else []  # a stray marker appears, then goes
        frame = incremental.render_scene(ARENA, poses, extra)
        planes = full.scene_planes(ARENA, poses)
        planes[len(ARENA.corners):len(ARENA.corners)] = [
            synthetic.marker_plane(ARENA.dictionary_id(), i, x, y, 0.05, 0.0, 0.0)
            for i, x, y in extra]
        assert np.array_equal(frame, full.render_planes(planes)), f"frame {k}"


def test_reference_scene_incremental_equals_full() -> None:
    scene = reference_scene(640, 480)
    twin = SyntheticCamera(scene.model, scene.camera.rvec, scene.camera.tvec,
                           scene.camera.options)
    for k in range(6):
        truth = scene.poses(0.37 * k)
        assert np.array_equal(scene.camera.render_scene(scene.arena, truth),
                              twin.render_planes(twin.scene_planes(scene.arena, truth)))


def test_noise_bank_replays_and_continues_the_generator(monkeypatch) -> None:
    """A camera takes the frames an earlier camera of its seed drew, then continues the seed's
    sequence past the last one kept; without a bank, each camera draws them itself."""
    monkeypatch.setattr(synthetic._NoiseStream, "_bank", {})
    monkeypatch.setattr(synthetic._NoiseStream, "_bank_bytes", 0)
    shape = (24, 32)
    monkeypatch.setattr(synthetic, "NOISE_BANK_BYTES", 3 * 4 * shape[0] * shape[1])  # 3 frames
    rng = np.random.default_rng(11)
    expected = [rng.normal(0.0, 2.0, shape).astype(np.float32) for _ in range(6)]
    for _ in range(3):
        stream = synthetic._NoiseStream(11)
        for k in range(6):
            assert np.array_equal(stream.next(2.0, shape), expected[k]), k
    assert len(synthetic._NoiseStream._bank[(11, 2.0, shape)][0]) == 3


def test_noise_bank_follows_a_changed_sigma(monkeypatch) -> None:
    """A camera whose noise sigma changes mid-sequence keeps drawing the seed's sequence."""
    monkeypatch.setattr(synthetic._NoiseStream, "_bank", {})
    monkeypatch.setattr(synthetic._NoiseStream, "_bank_bytes", 0)
    shape = (8, 8)
    rng = np.random.default_rng(5)
    expected = [rng.normal(0.0, s, shape).astype(np.float32) for s in (1.0, 1.0, 3.0, 3.0)]
    synthetic._NoiseStream(5).next(1.0, shape)  # the bank holds frame 0 at sigma 1
    for _ in range(2):
        stream = synthetic._NoiseStream(5)
        for k, s in enumerate((1.0, 1.0, 3.0, 3.0)):
            assert np.array_equal(stream.next(s, shape), expected[k]), k
