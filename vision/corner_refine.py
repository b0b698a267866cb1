"""Edge-based corner refinement: each side of a marker's black square fitted as a line.

``cv2.cornerSubPix`` models one corner in a square window; a window of a module or more reaches
into the marker's bits and past its white quiet zone, and those edges pull the corner (a heading
bias of ~0.2-0.5° and, on photographs, corners outside the square), while a small window is noisy
at low resolution. Here each side is located along its whole length instead, using only the
outer edge of the black border:

1. along the middle 60 % of each side (away from the corners, where the other side's edge
   would enter), profiles across the edge are sampled (bilinear, ``cv2.remap``), reaching at
   most ``reach`` modules to either side (default 0.5: inside the one-module black border and
   the quiet zone; the bits are a module away);
2. per side, the dark level (black border) and the light level (quiet zone) are the medians of
   the profiles' ends; each profile's edge is where it crosses the mid level, nearest the side's
   current estimate (linear interpolation); profiles without a clear crossing are dropped;
3. the edge points are undistorted (with a camera model) and a line is fitted to each side
   (total least squares, one pass of outlier rejection); adjacent lines intersect in the
   corners, which are distorted back to image pixels.

Two passes: the first from the detector's corners, the second from the first's lines.
A marker whose side has too few edge points keeps its detector corners.
"""

from __future__ import annotations

import cv2
import numpy as np

from vision.camera_model import CameraModel

_ALONG = np.linspace(0.2, 0.8, 13)  # positions along each side (fraction of its length)
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6)


def _profiles(gray: np.ndarray, corners: np.ndarray, modules: int, reach: float,
              steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples across each side: (values M×4×A×S, base points M×4×A×2, inward normals M×4×2,
    offsets M×4×S [px, along the inward normal])."""
    a = corners
    b = np.roll(corners, -1, axis=1)
    side = b - a  # M×4×2
    length = np.linalg.norm(side, axis=2, keepdims=True)
    t = side / np.maximum(length, 1e-9)
    # corners run clockwise in the image (y down): the inside is to the right of a→b
    n_in = np.stack([-t[..., 1], t[..., 0]], axis=-1)
    module_px = length[..., 0] / modules  # M×4
    u = np.linspace(-1.0, 1.0, steps)
    off = (reach * module_px)[..., None] * u  # M×4×S
    base = a[:, :, None, :] + _ALONG[None, None, :, None] * side[:, :, None, :]  # M×4×A×2
    pts = base[:, :, :, None, :] + off[:, :, None, :, None] * n_in[:, :, None, None, :]
    flat = pts.reshape(1, -1, 2).astype(np.float32)
    vals = cv2.remap(gray, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    return vals.reshape(pts.shape[:-1]).astype(np.float64), base, n_in, off


def _edge_points(gray: np.ndarray, corners: np.ndarray, modules: int, reach: float,
                 steps: int = 17, min_contrast: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel edge points (M×4×A×2) and their validity (M×4×A)."""
    vals, base, n_in, off = _profiles(gray, corners, modules, reach, steps)
    k = max(1, steps // 6)
    light = np.median(vals[..., :k], axis=(2, 3))  # outside: quiet zone, M×4
    dark = np.median(vals[..., -k:], axis=(2, 3))  # inside: black border
    mid = 0.5 * (light + dark)[..., None, None]
    above = vals >= mid  # light side
    # a crossing between sample j and j+1: light → dark going inward
    cross = above[..., :-1] & ~above[..., 1:]
    idx = np.arange(steps - 1)
    centre = (steps - 2) / 2
    # nearest crossing to the profile's centre
    dist = np.where(cross, np.abs(idx - centre), np.inf)
    j = np.argmin(dist, axis=-1)
    ok = np.isfinite(np.take_along_axis(dist, j[..., None], axis=-1)[..., 0])
    ok &= ((light - dark) >= min_contrast)[..., None]
    v0 = np.take_along_axis(vals, j[..., None], axis=-1)[..., 0]
    v1 = np.take_along_axis(vals, (j + 1)[..., None], axis=-1)[..., 0]
    frac = np.clip((v0 - mid[..., 0]) / np.where(v0 - v1 == 0, 1.0, v0 - v1), 0.0, 1.0)
    step = off[..., 1] - off[..., 0]  # M×4
    o = off[..., :1] + (j + frac) * step[..., None]  # M×4×A
    pts = base + o[..., None] * n_in[:, :, None, :]
    return pts, ok


def _fit_lines(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through weighted points: (centroid M×4×2, direction M×4×2)."""
    sw = np.maximum(w.sum(axis=-1, keepdims=True), 1e-12)
    c = (p * w[..., None]).sum(axis=-2) / sw
    d = p - c[..., None, :]
    sxx = (w * d[..., 0] ** 2).sum(-1)
    syy = (w * d[..., 1] ** 2).sum(-1)
    sxy = (w * d[..., 0] * d[..., 1]).sum(-1)
    ang = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    return c, np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def _intersect(c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Corner i = side i−1 ∩ side i (side i runs from corner i to corner i+1)."""
    c0, d0 = np.roll(c, 1, axis=1), np.roll(d, 1, axis=1)
    # c0 + s d0 = c + r d
    det = d0[..., 0] * (-d[..., 1]) - d0[..., 1] * (-d[..., 0])
    rhs = c - c0
    s = (rhs[..., 0] * (-d[..., 1]) - rhs[..., 1] * (-d[..., 0])) / np.where(det == 0, 1e-12, det)
    return c0 + s[..., None] * d0


def refine_corners(gray: np.ndarray, corners: list[np.ndarray], modules: int,
                   camera: CameraModel | None = None, reach: float = 0.5,
                   passes: int = 2) -> list[np.ndarray]:
    """Refined 4×2 corners (image pixels) of each marker; ``modules``: cells per side, border
    included (6 for 4×4 markers)."""
    if not corners:
        return []
    cur = np.stack([np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners])
    start = cur.copy()
    good = np.ones(len(cur), dtype=bool)
    for _ in range(passes):
        pts, ok = _edge_points(gray, cur, modules, reach)
        shape = pts.shape
        if camera is not None:
            flat = cv2.undistortPoints(pts.reshape(-1, 1, 2), camera.camera_matrix,
                                       camera.dist_coeffs, None, None, None, _CRITERIA)
            q = flat.reshape(shape) * camera.fx  # normalised, scaled to about pixels
        else:
            q = pts
        w = ok.astype(np.float64)
        c, d = _fit_lines(q, w)
        # one pass of outlier rejection: points more than 0.5 px (or 3 robust sigma) off
        e = q - c[..., None, :]
        r = np.abs(d[..., None, 0] * e[..., 1] - d[..., None, 1] * e[..., 0])
        med = np.median(np.where(ok, r, np.nan), axis=-1)
        cut = np.maximum(0.5, 4.4 * np.nan_to_num(med, nan=0.5))
        w = (ok & (r <= cut[..., None])).astype(np.float64)
        c, d = _fit_lines(q, w)
        enough = (w.sum(axis=-1) >= 5).all(axis=-1)
        corner_q = _intersect(c, d)
        if camera is not None:
            n = corner_q.reshape(-1, 2) / camera.fx
            obj = np.column_stack([n, np.ones(len(n))]).reshape(-1, 1, 3)
            img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), camera.camera_matrix,
                                       camera.dist_coeffs)
            new = img.reshape(cur.shape)
        else:
            new = corner_q
        moved = np.linalg.norm(new - start, axis=-1).max(axis=-1)
        side_px = np.linalg.norm(start - np.roll(start, -1, axis=1), axis=-1).mean(axis=-1)
        # a refinement moving a corner by more than a module is not trusted
        good &= enough & np.isfinite(new).all(axis=(1, 2)) & (moved < side_px / modules)
        cur = np.where(good[:, None, None], new, start)
    return [cur[i] for i in range(len(cur))]
