"""An independent renderer to check the tracker against: each pixel ray-cast, not warped.

``vision.synthetic`` warps a 12 px/module marker texture forward (``cv2.warpPerspective``,
bilinear, supersampled) and then remaps the ideal image through the lens model — the same
pinhole + ``cv2.undistortPoints`` model the tracker inverts, so its idiosyncrasies (texture
interpolation, remap smoothing) could hide or cancel a tracker bias. This renderer shares none of
that code path: every output pixel is split into ``supersample``² jittered sample points; the
viewing rays through the pixel's corners come from the inverse of the distortion iterated to
convergence (1e-9 px) and the samples' rays are interpolated bilinearly between them (< 1e-6 px);
each ray is intersected with each marker's 3D plane and the marker's bit pattern is evaluated
exactly at the hit point (no texture, no interpolation); the samples are box-averaged (a
pixel's true area coverage). Then a lighting gradient, Gaussian blur (the lens) and noise.
Scene: corner markers flat on the table, each robot a dark disk under its raised marker (with a
white quiet zone of one module), like ``vision.synthetic``'s.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from vision.arena import Arena
from vision.camera_model import CameraModel

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)  # px


@dataclass(frozen=True)
class RaycastOptions:
    """Degradations: gain = 1 + gradient·(v/height − ½); blur sigma [px]; noise [grey levels]."""

    table_grey: float = 0.55
    robot_grey: float = 0.25
    robot_radius_m: float = 0.037
    quiet_zone_modules: float = 1.0
    supersample: int = 5
    gradient: float = 0.12
    blur_sigma_px: float = 0.6
    noise_sigma: float = 2.0
    seed: int = 0


@lru_cache(maxsize=256)
def _bits(dictionary: int, marker_id: int) -> np.ndarray:
    """The marker's modules (border included) as 0 (black) / 1 (white), one entry per module."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    n = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, marker_id, n)
    out = (img > 127).astype(np.float32)
    out.setflags(write=False)
    return out


class RaycastCamera:
    """A camera at ``rvec``, ``tvec`` (table → camera) rendering an arena by ray casting."""

    def __init__(self, model: CameraModel, rvec: np.ndarray, tvec: np.ndarray,
                 options: RaycastOptions | None = None) -> None:
        self.model = model
        self.rvec = np.asarray(rvec, dtype=float).reshape(3)
        self.tvec = np.asarray(tvec, dtype=float).reshape(3)
        self.R = cv2.Rodrigues(self.rvec)[0]
        self.options = options or RaycastOptions()
        self._rng = np.random.default_rng(self.options.seed)

    def project(self, pts_m: np.ndarray) -> np.ndarray:
        img, _ = cv2.projectPoints(np.asarray(pts_m, dtype=float).reshape(-1, 1, 3), self.rvec,
                                   self.tvec, self.model.camera_matrix, self.model.dist_coeffs)
        return img.reshape(-1, 2)

    def _rays(self, px: np.ndarray) -> np.ndarray:
        """Normalised (x, y) of the rays through pixel points ``px`` (N×2)."""
        m = self.model
        n = cv2.undistortPoints(px.reshape(-1, 1, 2), m.camera_matrix, m.dist_coeffs,
                                None, None, None, _CRITERIA).reshape(-1, 2)
        return n

    def _paint(self, canvas: np.ndarray, centre: np.ndarray, fwd: np.ndarray, left: np.ndarray,
               half_m: float, shade: object) -> None:
        """Paint a flat square of half side ``half_m`` (centre, in-plane unit axes ``fwd``,
        ``left``; table frame) whose grey at local (f, l) is ``shade(f, l) -> (grey, alpha)``."""
        corners = np.array([centre + s * half_m * fwd + t * half_m * left
                            for s, t in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        quad = self.project(corners)
        H, W = canvas.shape
        x0, y0 = np.maximum(np.floor(quad.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(quad.max(axis=0)).astype(int) + 3, [W, H])
        if x1 <= x0 or y1 <= y0:
            return
        ss = self.options.supersample
        bh, bw = y1 - y0, x1 - x0
        # exact rays through the pixels' corners; samples in between interpolated bilinearly
        # (the lens map is smooth: < 1e-6 px off over one pixel)
        gy, gx = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(np.float64) - 0.5
        g = self._rays(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(bh + 1, bw + 1, 2)
        # jittered (stratified) samples: unbiased area coverage, no grid aliasing along edges
        sub = np.arange(ss) / ss
        su, sv = np.meshgrid(sub, sub)
        n_px = bh * bw
        jitter = self._rng.uniform(0.0, 1.0 / ss, (n_px, ss * ss, 2))
        fu = (su.reshape(1, -1) + jitter[..., 0])[..., None]
        fv = (sv.reshape(1, -1) + jitter[..., 1])[..., None]
        g00 = g[:-1, :-1].reshape(n_px, 1, 2)
        g01 = g[:-1, 1:].reshape(n_px, 1, 2)
        g10 = g[1:, :-1].reshape(n_px, 1, 2)
        g11 = g[1:, 1:].reshape(n_px, 1, 2)
        n = ((1 - fv) * ((1 - fu) * g00 + fu * g01) + fv * ((1 - fu) * g10 + fu * g11)) \
            .reshape(-1, 2)
        d = np.column_stack([n, np.ones(len(n))]) @ self.R  # ray directions, table frame
        c = -self.R.T @ self.tvec  # camera centre, table frame
        normal = np.cross(fwd, left)
        s = ((centre - c) @ normal) / (d @ normal)
        hit = c + s[:, None] * d
        rel = hit - centre
        grey, alpha = shade(rel @ fwd, rel @ left)  # type: ignore[operator]
        alpha = np.where(s > 0, alpha, 0.0)
        a = alpha.reshape(n_px, ss * ss).mean(axis=1).reshape(bh, bw)
        t = (grey * alpha).reshape(n_px, ss * ss).mean(axis=1).reshape(bh, bw)
        roi = canvas[y0:y1, x0:x1]
        roi *= 1.0 - a
        roi += t

    def _marker(self, canvas: np.ndarray, dictionary: int, marker_id: int, x: float, y: float,
                z: float, size_m: float, theta: float) -> None:
        bits = _bits(dictionary, marker_id)
        n = bits.shape[0]
        module = size_m / n
        half = size_m / 2 + self.options.quiet_zone_modules * module
        fwd = np.array([np.cos(theta), np.sin(theta), 0.0])
        left = np.array([-np.sin(theta), np.cos(theta), 0.0])

        def shade(f: np.ndarray, l_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            # the marker image's row grows against forward, its column against left
            row = np.floor((size_m / 2 - f) / module).astype(int)
            col = np.floor((size_m / 2 - l_) / module).astype(int)
            inside = (row >= 0) & (row < n) & (col >= 0) & (col < n)
            g = np.ones(f.shape)
            g[inside] = bits[row[inside], col[inside]]
            a = ((np.abs(f) <= half) & (np.abs(l_) <= half)).astype(float)
            return g, a

        self._paint(canvas, np.array([x, y, z]), fwd, left, half, shade)

    def _disk(self, canvas: np.ndarray, x: float, y: float, z: float) -> None:
        r = self.options.robot_radius_m
        grey = self.options.robot_grey

        def shade(f: np.ndarray, l_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return np.full(f.shape, grey), (np.hypot(f, l_) <= r).astype(float)

        self._paint(canvas, np.array([x, y, z]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                    r, shade)

    def render(self, arena: Arena, poses: Mapping[str, Mapping[str, float]]) -> np.ndarray:
        """An 8-bit grey frame of the arena with robots at ``poses`` ({name: x_m, y_m,
        theta_rad}); the corner markers' top edge toward +y."""
        o = self.options
        m = self.model
        canvas = np.full((m.height, m.width), o.table_grey, dtype=np.float64)
        d = arena.dictionary_id()
        for i, (x, y) in arena.corners.items():
            self._marker(canvas, d, i, x, y, 0.0, arena.corner_size_m, np.pi / 2)
        cam_c = -self.R.T @ self.tvec
        order = sorted((n for n in poses if n in arena.robots),
                       key=lambda n: -np.hypot(poses[n]["x_m"] - cam_c[0],
                                               poses[n]["y_m"] - cam_c[1]))
        for name in order:
            p, r = poses[name], arena.robots[name]
            self._disk(canvas, p["x_m"], p["y_m"], max(r.height_m - 1e-4, 0.0))
            self._marker(canvas, d, r.marker_id, p["x_m"], p["y_m"], r.height_m, r.size_m,
                         p["theta_rad"])
        v = (np.arange(m.height) + 0.5) / m.height - 0.5
        img: np.ndarray = canvas * (1.0 + o.gradient * v)[:, None] * 255.0
        if o.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), o.blur_sigma_px)
        if o.noise_sigma > 0:
            img = img + self._rng.normal(0.0, o.noise_sigma, img.shape)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)
