"""Synthetic camera: renders the table, corner markers and robot markers as a real camera would.

Each flat textured object (a marker with its white quiet zone, a robot's top disk, a ChArUco
board) is warped into the image by the exact pinhole projection of its four 3D corners, rendered
supersampled and area-averaged (so edges carry partial coverage like a real sensor). Lens
distortion is then applied by remapping the ideal image through ``cv2.undistortPoints`` of every
output pixel, followed by optional lighting gradient and vignetting, Gaussian blur and noise.
Poses come from a ``sim_backends.base.World`` (each plant's ``truth()``: robot centre
``x_m, y_m``, ``theta_rad``), which is where the robot's marker sits.

A scene's frames (``render_scene``, ``render_world``) render its static planes once and then only
the pixels the robots reach through each stage, with the same bits as rendering every stage over
the whole frame (``render_planes``; tests/test_vision_render.py).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from vision.arena import Arena
from vision.camera_model import CameraModel
from vision.table_frame import marker_corners_3d

QUIET_ZONE_MODULES = 1.0  # white margin around each marker, in marker modules


def look_at(position_m: np.ndarray | list[float], target_m: np.ndarray | list[float],
            up_hint: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> tuple[np.ndarray,
                                                                         np.ndarray]:
    """Table → camera (rvec, tvec) of a camera at ``position_m`` looking at ``target_m``.

    The table direction ``up_hint`` appears toward the top of the image.
    """
    c = np.asarray(position_m, dtype=float)
    z = np.asarray(target_m, dtype=float) - c
    z /= np.linalg.norm(z)
    up = np.asarray(up_hint, dtype=float)
    y = -(up - up.dot(z) * z)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("camera looks along up_hint; choose another up_hint")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.vstack([x, y, z])
    rvec, _ = cv2.Rodrigues(R)
    return rvec.reshape(3), -R @ c


@dataclass
class Plane:
    """A flat textured object: grey texture (0..1), alpha (0..1), its 3D corners TL, TR, BR, BL."""

    texture: np.ndarray
    alpha: np.ndarray
    corners_m: np.ndarray


@dataclass
class RenderOptions:
    """Image degradations. Lighting: gain = 1 + gradient·(u − ½) − vignette·r² (r: 0 centre, 1
    corner); blur: Gaussian sigma [px]; noise: Gaussian sigma [grey levels of 255]."""

    table_grey: float = 0.55
    robot_grey: float = 0.25
    robot_radius_m: float = 0.037
    gradient: float = 0.0
    vignette: float = 0.0
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0
    supersample: int = 3
    seed: int = 0


@lru_cache(maxsize=256)
def marker_texture(dictionary: int, marker_id: int, px_per_module: int = 12) -> np.ndarray:
    """Marker with its white quiet zone as float32 0..1; the black square spans the centre."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    modules = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, marker_id, modules * px_per_module)
    pad = int(round(QUIET_ZONE_MODULES * px_per_module))
    img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    img = img.astype(np.float32) / 255.0
    img.setflags(write=False)
    return img


def marker_plane(dictionary: int, marker_id: int, cx_m: float, cy_m: float, size_m: float,
                 theta_rad: float, z_m: float) -> Plane:
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    modules = d.markerSize + 2
    outer = size_m * (modules + 2 * QUIET_ZONE_MODULES) / modules
    tex = marker_texture(dictionary, marker_id)
    return Plane(tex, np.ones_like(tex), marker_corners_3d(cx_m, cy_m, outer, theta_rad, z_m))


@lru_cache(maxsize=4)
def _disk_alpha(n: int = 96) -> np.ndarray:
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot(xx + 0.5 - n / 2, yy + 0.5 - n / 2)
    a = np.clip(n / 2 - r + 0.5, 0.0, 1.0).astype(np.float32)
    a.setflags(write=False)
    return a


#: output tiles [px] whose source extents in the ideal canvas are precomputed: a frame remaps
#: only the tiles that read a pixel its moving planes painted
TILE_PX = 16
#: image noise kept for the next camera of the same seed, per process [bytes] (see _NoiseStream;
#: 512 MiB holds ~140 frames at 1280×720)
NOISE_BANK_BYTES = 512 << 20
_FULL = (slice(None), slice(None))
Region = tuple[slice, slice]


@dataclass(frozen=True)
class _Lens:
    """A camera model's distortion remap: the ideal (undistorted) canvas's intrinsics and size,
    the maps (None without distortion or skew) and, per output tile of ``TILE_PX``², the canvas
    pixels its bilinear taps can read (inclusive x0, x1, y0, y1; 4 × tiles down × tiles
    across)."""

    K_ideal: np.ndarray
    ideal_size: tuple[int, int]
    map: tuple[np.ndarray, np.ndarray] | None = None
    tiles: np.ndarray | None = None


def _lens_of(model: CameraModel) -> _Lens:
    return _lens(model.width, model.height, model.camera_matrix.tobytes(),
                 model.dist_coeffs.tobytes())


@lru_cache(maxsize=8)
def _lens(width: int, height: int, camera_matrix: bytes, dist_coeffs: bytes) -> _Lens:
    """Built once per model (``cv2.undistortPoints`` of every pixel: ~0.2 s at 1280×720), not
    once per camera (each run of an experiment builds one)."""
    K_in = np.frombuffer(camera_matrix).reshape(3, 3)
    dist = np.frombuffer(dist_coeffs)
    K = K_in.copy()
    K[0, 1] = 0.0  # skew is folded into the remap (rarely non-zero)
    K.setflags(write=False)
    if not np.any(dist != 0) and K_in[0, 1] == 0:
        return _Lens(K, (width, height))
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(pts, K_in, dist, P=K).reshape(-1, 2)
    lo = np.floor(ideal.min(axis=0)) - 2
    hi = np.ceil(ideal.max(axis=0)) + 2
    # an ideal canvas at most half again as large as the frame on each side
    lo = np.maximum(lo, [-0.5 * width, -0.5 * height])
    hi = np.minimum(hi, [1.5 * width, 1.5 * height])
    ox, oy = int(-lo[0]), int(-lo[1])
    size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
    K = K.copy()
    K[0, 2] += ox
    K[1, 2] += oy
    K.setflags(write=False)
    mx = (ideal[:, 0] + ox).reshape(height, width).astype(np.float32)
    my = (ideal[:, 1] + oy).reshape(height, width).astype(np.float32)
    maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    for m in maps:
        m.setflags(write=False)
    return _Lens(K, size, maps, _tile_extents(maps[0], size))


def _tile_extents(map1: np.ndarray, canvas_size: tuple[int, int]) -> np.ndarray:
    """Per output tile, the canvas pixels ``cv2.remap`` (INTER_LINEAR, BORDER_REPLICATE) reads
    for it: the integer parts of its map and one more pixel (the bilinear taps), clamped to the
    canvas as the replicated border is."""
    h, w = map1.shape[:2]
    ty, tx = -(-h // TILE_PX), -(-w // TILE_PX)
    m = np.pad(map1.astype(np.int32), ((0, ty * TILE_PX - h), (0, tx * TILE_PX - w), (0, 0)),
               mode="edge").reshape(ty, TILE_PX, tx, TILE_PX, 2)
    lo, hi = m.min(axis=(1, 3)), m.max(axis=(1, 3)) + 1
    cw, ch = canvas_size
    ext = np.stack([np.clip(lo[..., 0], 0, cw - 1), np.clip(hi[..., 0], 0, cw - 1),
                    np.clip(lo[..., 1], 0, ch - 1), np.clip(hi[..., 1], 0, ch - 1)])
    ext.setflags(write=False)
    return ext


class _NoiseStream:
    """A camera's image noise: ``default_rng(seed)``'s normals, one frame per render. Every camera
    of a seed draws the same sequence, so each run of an experiment drew the first run's frames
    again: the frames drawn are kept (up to ``NOISE_BANK_BYTES`` per process), with the
    generator's state after each, and a later camera takes them, then continues from the state
    after the last one it took."""

    #: (seed, sigma, frame shape) → the sequence's first frames and the state after each
    _bank: dict[tuple[int, float, tuple[int, ...]],
                tuple[list[np.ndarray], list[Mapping[str, Any]]]] = {}
    _bank_bytes = 0
    _lock = threading.Lock()

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._seed = seed
        self._drawn = 0  # frames of the sequence this camera has used
        #: where its generator should be, when the last frames came from the bank (else None)
        self._behind: Mapping[str, Any] | None = None

    def next(self, sigma: float, shape: tuple[int, ...]) -> np.ndarray:
        """The next frame of noise [grey levels], float32, read-only."""
        cls = _NoiseStream
        with cls._lock:
            frames, after = cls._bank.setdefault((self._seed, sigma, shape), ([], []))
            k = self._drawn
            self._drawn += 1
            if k < len(frames):
                self._behind = after[k]
                return frames[k]
            if self._behind is not None:
                self._rng.bit_generator.state = self._behind
                self._behind = None
            noise = self._rng.normal(0.0, sigma, shape).astype(np.float32)
            noise.setflags(write=False)
            if k == len(frames) and cls._bank_bytes + noise.nbytes <= NOISE_BANK_BYTES:
                frames.append(noise)
                after.append(self._rng.bit_generator.state)
                cls._bank_bytes += noise.nbytes
            return noise


class _Backdrop:
    """A scene's static planes rendered once — the ideal canvas, the remapped and lit image and
    (with blur) the blurred one — and working copies of those stages that a frame paints its
    moving planes into; what a frame changed (``dirty``: stage, region) is put back before the
    next."""

    def __init__(self, key: tuple[object, ...], stages: list[np.ndarray]) -> None:
        self.key = key
        self.stages = stages
        self.work = [s.copy() for s in stages]
        self.dirty: list[tuple[int, Region]] = []

    def restore(self) -> list[np.ndarray]:
        for stage, region in self.dirty:
            self.work[stage][region] = self.stages[stage][region]
        self.dirty = []
        return self.work


@dataclass
class SyntheticCamera:
    """A perspective camera looking at the table; ``rvec``, ``tvec``: table → camera.

    ``render_scene`` and ``render_world`` render the static planes (corner markers, stray
    markers) once and then, per frame, only the pixels the robots reach through each stage;
    ``render_planes`` renders every stage over the whole frame. Both give the same bits."""

    model: CameraModel
    rvec: np.ndarray
    tvec: np.ndarray
    options: RenderOptions = field(default_factory=RenderOptions)

    def __post_init__(self) -> None:
        self.rvec = np.asarray(self.rvec, dtype=float).reshape(3)
        self.tvec = np.asarray(self.tvec, dtype=float).reshape(3)
        self._R, _ = cv2.Rodrigues(self.rvec)
        self._noise = _NoiseStream(self.options.seed)
        self._lens = _lens_of(self.model)
        self._gain = self._lighting()
        self._backdrop: _Backdrop | None = None
        self._scratch: np.ndarray | None = None

    @classmethod
    def looking_at(cls, model: CameraModel, position_m: list[float], target_m: list[float],
                   options: RenderOptions | None = None) -> SyntheticCamera:
        rvec, tvec = look_at(position_m, target_m)
        return cls(model, rvec, tvec, options or RenderOptions())

    # geometry ------------------------------------------------------------------------------
    def project(self, pts_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates (with distortion) of table-frame points."""
        img, _ = cv2.projectPoints(np.asarray(pts_m, dtype=float).reshape(-1, 1, 3), self.rvec,
                                   self.tvec, self.model.camera_matrix, self.model.dist_coeffs)
        return img.reshape(-1, 2)

    def _project_ideal(self, pts_m: np.ndarray) -> np.ndarray:
        cam = np.asarray(pts_m, dtype=float) @ self._R.T + self.tvec
        uv = cam[:, :2] / cam[:, 2:3]
        K = self._lens.K_ideal
        return np.column_stack([K[0, 0] * uv[:, 0] + K[0, 2], K[1, 1] * uv[:, 1] + K[1, 2]])

    def _lighting(self) -> np.ndarray | None:
        o = self.options
        if o.gradient == 0 and o.vignette == 0:
            return None
        w, h = self.model.width, self.model.height
        u = (np.arange(w, dtype=np.float32) + 0.5) / w - 0.5
        v = (np.arange(h, dtype=np.float32) + 0.5) / h - 0.5
        r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 0.5
        return (1.0 + o.gradient * u[None, :] - o.vignette * r2).astype(np.float32)

    # rendering stages ----------------------------------------------------------------------
    def _paint(self, canvas: np.ndarray, plane: Plane) -> Region | None:
        """Paint ``plane`` over the ideal canvas; the region it changed (None: off the canvas)."""
        cam = plane.corners_m @ self._R.T + self.tvec
        if np.any(cam[:, 2] <= 1e-3):
            return None  # behind the camera
        quad = self._project_ideal(plane.corners_m)
        H, W = canvas.shape
        x0 = max(int(np.floor(quad[:, 0].min())) - 1, 0)
        y0 = max(int(np.floor(quad[:, 1].min())) - 1, 0)
        x1 = min(int(np.ceil(quad[:, 0].max())) + 2, W)
        y1 = min(int(np.ceil(quad[:, 1].max())) + 2, H)
        if x1 <= x0 or y1 <= y0:
            return None
        ss = max(1, int(self.options.supersample))
        th, tw = plane.texture.shape
        src = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]],
                       dtype=np.float32)
        dst = (ss * (quad - [x0, y0] + 0.5) - 0.5).astype(np.float32)
        M = cv2.getPerspectiveTransform(src, dst)
        size = ((x1 - x0) * ss, (y1 - y0) * ss)
        prem = plane.texture * plane.alpha
        t = cv2.warpPerspective(prem, M, size, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        a = cv2.warpPerspective(plane.alpha, M, size, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if ss > 1:
            t = cv2.resize(t, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
            a = cv2.resize(a, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        roi = canvas[y0:y1, x0:x1]
        roi *= 1.0 - a
        roi += t
        return slice(y0, y1), slice(x0, x1)

    def _light(self, canvas: np.ndarray, box: Region) -> np.ndarray:
        """The output pixels ``box`` of the canvas: through the lens (remap), lighting, ×255."""
        lens = self._lens
        if lens.map is not None:
            img = cv2.remap(canvas, lens.map[0][box], lens.map[1][box], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        else:
            img = canvas[box]
        if self._gain is not None:
            img = img * self._gain[box]
        return img * 255.0

    def _output_box(self, region: Region) -> Region | None:
        """The output pixels whose remap reads a pixel of canvas ``region`` (whole tiles)."""
        tiles = self._lens.tiles
        if tiles is None:
            return region  # no remap: the canvas is the frame
        ys, xs = region
        x0, x1, y0, y1 = tiles
        hit = (x0 < xs.stop) & (x1 >= xs.start) & (y0 < ys.stop) & (y1 >= ys.start)
        rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
        if not len(rows):
            return None
        h, w = self.model.height, self.model.width
        return (slice(int(rows[0]) * TILE_PX, min((int(rows[-1]) + 1) * TILE_PX, h)),
                slice(int(cols[0]) * TILE_PX, min((int(cols[-1]) + 1) * TILE_PX, w)))

    def _blur_bands(self, lit: np.ndarray, out: np.ndarray, boxes: list[Region]) -> list[Region]:
        """Blur into ``out`` the rows of ``lit`` within the kernel's reach of ``boxes``' rows;
        the regions written. Whole rows: cv2.GaussianBlur's results depend on a pixel's column
        within the image it is given (SIMD lanes), not on its row."""
        sigma = self.options.blur_sigma_px
        reach = math.ceil(4 * sigma) + 1  # ≥ the kernel radius OpenCV picks for float images
        h = lit.shape[0]
        spans = sorted((max(b[0].start - reach, 0), min(b[0].stop + reach, h)) for b in boxes)
        merged: list[list[int]] = []
        for a, b in spans:
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        bands = []
        for a, b in merged:
            a0, b0 = max(a - reach, 0), min(b + reach, h)
            out[a:b] = cv2.GaussianBlur(lit[a0:b0], (0, 0), sigma)[a - a0:b - a0]
            bands.append((slice(a, b), slice(None)))
        return bands

    def _finish(self, img: np.ndarray) -> np.ndarray:
        """Noise, then rounding to 8 bits (in one float buffer kept between frames: allocating
        the intermediates cost more than the arithmetic)."""
        o = self.options
        buf = self._scratch
        if buf is None or buf.shape != img.shape:
            self._scratch = buf = np.empty_like(img)
        if o.noise_sigma > 0:
            np.add(img, self._noise.next(o.noise_sigma, img.shape), out=buf)
        else:
            buf[...] = img
        buf += 0.5
        np.clip(buf, 0, 255, out=buf)
        return buf.astype(np.uint8)

    # frames --------------------------------------------------------------------------------
    def render_planes(self, planes: list[Plane], background: float | None = None) -> np.ndarray:
        """An 8-bit grey image of the planes, painted in the order given (far first): every
        stage over the whole frame."""
        o = self.options
        w, h = self._lens.ideal_size
        canvas = np.full((h, w), o.table_grey if background is None else background,
                         dtype=np.float32)
        for plane in planes:
            self._paint(canvas, plane)
        img = self._light(canvas, _FULL)
        if o.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), o.blur_sigma_px)
        return self._finish(img)

    def _render_over(self, key: tuple[object, ...], static: Callable[[], list[Plane]],
                     moving: list[Plane]) -> np.ndarray:
        """``render_planes(static() + moving)``, with the static planes' stages rendered only
        when ``key`` (what they depend on) changes."""
        o = self.options
        key = (*key, o.table_grey, o.supersample, o.blur_sigma_px)
        bd = self._backdrop
        if bd is None or bd.key != key:
            w, h = self._lens.ideal_size
            canvas = np.full((h, w), o.table_grey, dtype=np.float32)
            for plane in static():
                self._paint(canvas, plane)
            stages = [canvas, self._light(canvas, _FULL)]
            if o.blur_sigma_px > 0:
                stages.append(cv2.GaussianBlur(stages[1], (0, 0), o.blur_sigma_px))
            self._backdrop = bd = _Backdrop(key, stages)
        work = bd.restore()
        canvas, lit = work[0], work[1]
        painted = [r for p in moving if (r := self._paint(canvas, p)) is not None]
        boxes = [b for r in painted if (b := self._output_box(r)) is not None]
        for box in boxes:
            lit[box] = self._light(canvas, box)
        bd.dirty = [(0, r) for r in painted] + [(1, b) for b in boxes]
        if len(work) > 2:
            bd.dirty += [(2, band) for band in self._blur_bands(lit, work[2], boxes)]
        return self._finish(work[-1])

    def _static_planes(self, arena: Arena,
                       extra: Sequence[tuple[int, float, float]] = ()) -> list[Plane]:
        """The corner markers on the table, then ``extra`` markers lying on it."""
        d = arena.dictionary_id()
        planes = [marker_plane(d, i, x, y, arena.corner_size_m, np.pi / 2, 0.0)
                  for i, (x, y) in arena.corners.items()]
        size = min((r.size_m for r in arena.robots.values()), default=arena.corner_size_m)
        return planes + [marker_plane(d, i, x, y, size, 0.0, 0.0) for i, x, y in extra]

    def _robot_planes(self, arena: Arena,
                      poses: Mapping[str, Mapping[str, float]]) -> list[Plane]:
        """Each robot (disk and marker), farthest first."""
        d = arena.dictionary_id()
        disk = _disk_alpha()
        robots = []
        for name, pose in poses.items():
            marker = arena.robots.get(name)
            if marker is None:
                continue
            x, y, th = pose["x_m"], pose["y_m"], pose["theta_rad"]
            z = marker.height_m
            dist = float(np.linalg.norm(self._R @ [x, y, z] + self.tvec))
            r = self.options.robot_radius_m
            body = Plane(np.full(disk.shape, self.options.robot_grey, np.float32), disk,
                         marker_corners_3d(x, y, 2 * r, th, max(z - 1e-4, 0.0)))
            robots.append((dist, [body, marker_plane(d, marker.marker_id, x, y, marker.size_m,
                                                     th, z)]))
        return [p for _, pl in sorted(robots, key=lambda item: -item[0]) for p in pl]

    def scene_planes(self, arena: Arena, poses: Mapping[str, Mapping[str, float]]) -> list[Plane]:
        """Corner markers on the table, then each robot (disk and marker), farthest first."""
        return self._static_planes(arena) + self._robot_planes(arena, poses)

    def render_scene(self, arena: Arena, poses: Mapping[str, Mapping[str, float]],
                     extra: Sequence[tuple[int, float, float]] = ()) -> np.ndarray:
        """One frame of the arena with robots at ``poses`` ({name: {x_m, y_m, theta_rad}});
        ``extra``: more markers lying on the table, ``(marker_id, x_m, y_m)``."""
        size = min((r.size_m for r in arena.robots.values()), default=arena.corner_size_m)
        key = (arena.dictionary_id(), arena.corner_size_m, tuple(arena.corners.items()), size,
               tuple(extra))
        return self._render_over(key, lambda: self._static_planes(arena, extra),
                                 self._robot_planes(arena, poses))

    def render_world(self, arena: Arena, world: object,
                     extra: Sequence[tuple[int, float, float]] = ()) -> np.ndarray:
        """One frame of a ``sim_backends.base.World``: every plant's ``truth()`` is a pose;
        ``extra``: more markers lying on the table, ``(marker_id, x_m, y_m)`` (a stray copy of a
        robot's marker, say)."""
        plants = getattr(world, "plants", {})
        poses = {name: plant.truth() for name, plant in plants.items()}
        return self.render_scene(arena, {n: p for n, p in poses.items() if "x_m" in p}, extra)


def charuco_plane(board: cv2.aruco.CharucoBoard, rvec: np.ndarray, tvec: np.ndarray,
                  px_per_square: int = 60) -> Plane:
    """A ChArUco board (with one square of white paper around it) posed board → camera."""
    nx, ny = board.getChessboardSize()
    sq = board.getSquareLength()
    img = board.generateImage((nx * px_per_square, ny * px_per_square), marginSize=0)
    img = cv2.copyMakeBorder(img, px_per_square, px_per_square, px_per_square, px_per_square,
                             cv2.BORDER_CONSTANT, value=255)
    tex = img.astype(np.float32) / 255.0
    # board frame: origin at the top-left board corner, x right, y down (OpenCV's)
    local = np.array([[-sq, -sq, 0], [(nx + 1) * sq, -sq, 0], [(nx + 1) * sq, (ny + 1) * sq, 0],
                      [-sq, (ny + 1) * sq, 0]])
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float))
    return Plane(tex, np.ones_like(tex), local @ R.T + np.asarray(tvec, dtype=float).reshape(3))


def charuco_views(model: CameraModel, board: cv2.aruco.CharucoBoard, n: int, *,
                  seed: int = 0, poor: bool = False,
                  options: RenderOptions | None = None) -> list[np.ndarray]:
    """``n`` rendered views of a ChArUco board: spread over the image and tilted ±45° (or, with
    ``poor``, all face-on near the image centre — the coverage a hurried user gets)."""
    rng = np.random.default_rng(seed)
    cam = SyntheticCamera(model, np.zeros(3), np.zeros(3), options or RenderOptions(
        table_grey=0.35, blur_sigma_px=0.5, noise_sigma=1.5, seed=seed))
    nx, ny = board.getChessboardSize()
    sq = board.getSquareLength()
    centre_b = np.array([nx * sq / 2, ny * sq / 2, 0.0])
    width_m = nx * sq
    views = []
    for k in range(n):
        if poor:
            u, v = rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)
            ax, ay, az = rng.normal(0, 3, 3)
            dist_m = 2.5 * width_m * model.fx / model.width
        else:
            gx, gy = k % 3, (k // 3) % 3
            u = (gx + 0.5) / 3 + rng.uniform(-0.08, 0.08)
            v = (gy + 0.5) / 3 + rng.uniform(-0.08, 0.08)
            ax, ay = rng.uniform(-45, 45, 2)
            az = rng.uniform(-20, 20)
            dist_m = rng.uniform(1.3, 2.0) * width_m * model.fx / model.width
        R = cv2.Rodrigues(np.radians([ax, ay, az]))[0]
        ray = np.linalg.inv(model.camera_matrix) @ [u * model.width, v * model.height, 1.0]
        target = ray / ray[2] * dist_m
        tvec = target - R @ centre_b
        rvec = cv2.Rodrigues(R)[0].reshape(3)
        views.append(cam.render_planes([charuco_plane(board, rvec, tvec)]))
    return views
