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
   (total least squares, then again without the points more than 0.5 px off it); adjacent
   lines intersect in the corners, which are distorted back to image pixels.

Two passes: the first from the detector's corners, the second from the first's lines.
A marker whose side has too few edge points keeps its detector corners.
"""

from __future__ import annotations

import cv2
import numpy as np

from vision.camera_model import CameraModel
from vision.table_frame import UNDISTORT_CRITERIA

_ALONG = np.linspace(0.2, 0.8, 11)  # positions along each side (fraction of its length)
REACH_MODULES = 0.5  # profiles reach this far to either side of an edge [modules]
COARSE_PASS_BELOW_PX = 5.0  # a coarse pass first for markers with smaller modules [px]


def _edge_points(gray: np.ndarray, corners: np.ndarray, modules: int, reach: float,
                 steps: int = 13, min_contrast: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel edge points (M×4×A×2, image pixels) and their validity (M×4×A)."""
    side = corners[:, [1, 2, 3, 0]] - corners  # side i: corner i → i+1, M×4×2
    length = np.sqrt((side * side).sum(axis=2))
    # corners run clockwise in the image (y down): the inside is to the right of a→b
    n_in = np.stack([-side[..., 1], side[..., 0]], axis=-1) / np.maximum(length, 1e-9)[..., None]
    half = reach * length / modules  # profile half-length [px], M×4
    off = half[..., None] * np.linspace(-1.0, 1.0, steps)  # M×4×S, along the inward normal
    base = corners[:, :, None, :] + _ALONG[:, None] * side[:, :, None, :]  # M×4×A×2
    mx = (base[..., 0, None] + off[:, :, None, :] * n_in[:, :, None, None, 0]).astype(np.float32)
    my = (base[..., 1, None] + off[:, :, None, :] * n_in[:, :, None, None, 1]).astype(np.float32)
    vals = cv2.remap(gray, mx.reshape(1, -1), my.reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(mx.shape).astype(np.float32)
    # vals: M×4×A×S (uint8 from the image: widened before any sum)
    light = vals[..., :2].mean(axis=(2, 3))  # outside: quiet zone, M×4
    dark = vals[..., -2:].mean(axis=(2, 3))  # inside: black border
    contrast = light - dark
    # a step from light to dark at e has integral (e − off₀)·contrast over the profile (above the
    # dark level), whatever the (blur) shape of the transition: trapezoid rule over the samples
    area = vals.sum(axis=-1) - 0.5 * (vals[..., 0] + vals[..., -1]) - (steps - 1) * dark[..., None]
    step = 2 * half / (steps - 1)
    o = -half[..., None] + (step / np.where(contrast > 0, contrast, 1.0))[..., None] * area
    ok = (contrast >= min_contrast)[..., None] & (np.abs(o) < half[..., None])
    return base + o[..., None] * n_in[:, :, None, :], ok


def _fit_lines(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through weighted points: (centroid M×4×2, direction M×4×2)."""
    x, y = p[..., 0], p[..., 1]
    sw = np.maximum(w.sum(axis=-1), 1e-12)
    wx, wy = w * x, w * y
    mx, my = wx.sum(axis=-1) / sw, wy.sum(axis=-1) / sw
    sxx = (wx * x).sum(axis=-1) / sw - mx * mx
    syy = (wy * y).sum(axis=-1) / sw - my * my
    sxy = (wx * y).sum(axis=-1) / sw - mx * my
    ang = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    return np.stack([mx, my], axis=-1), np.stack([np.cos(ang), np.sin(ang)], axis=-1)


_PREV = [3, 0, 1, 2]


def _intersect(c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Corner i = side i−1 ∩ side i (side i runs from corner i to corner i+1)."""
    c0, d0 = c[:, _PREV], d[:, _PREV]
    # c0 + s d0 = c + r d  →  s = ((c − c0) × d) / (d0 × d)
    det = d0[..., 0] * d[..., 1] - d0[..., 1] * d[..., 0]
    rhs = c - c0
    s = (rhs[..., 0] * d[..., 1] - rhs[..., 1] * d[..., 0]) / np.where(det == 0, 1e-12, det)
    return c0 + s[..., None] * d0


def _refine_pass(gray: np.ndarray, cur: np.ndarray, modules: int, camera: CameraModel | None,
                 reach: float, final: bool) -> tuple[np.ndarray, np.ndarray]:
    """One pass: new corners (M×4×2, image pixels) and whether each marker had enough points."""
    pts, ok = _edge_points(gray, cur, modules, reach)
    if camera is not None and final:
        flat = cv2.undistortPoints(pts.reshape(-1, 1, 2), camera.camera_matrix,
                                   camera.dist_coeffs, None, None, None, UNDISTORT_CRITERIA)
        q = flat.reshape(pts.shape) * camera.fx  # normalised, scaled to about pixels
    else:
        q = pts  # a coarse pass only centres the profiles: image pixels are close enough
    w = ok.astype(np.float64)
    c, d = _fit_lines(q, w)
    if final:
        # one pass of outlier rejection: edge points more than 0.5 px off their side's line
        e = q - c[..., None, :]
        r = np.abs(d[..., None, 0] * e[..., 1] - d[..., None, 1] * e[..., 0])
        w = (ok & (r <= 0.5)).astype(np.float64)
        c, d = _fit_lines(q, w)
    enough = (w.sum(axis=-1) >= 5).all(axis=-1)
    corner_q = _intersect(c, d)
    if camera is not None and final:
        n = corner_q.reshape(-1, 2) / camera.fx
        obj = np.column_stack([n, np.ones(len(n))]).reshape(-1, 1, 3)
        img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), camera.camera_matrix,
                                   camera.dist_coeffs)
        return img.reshape(cur.shape), enough
    return corner_q, enough


def refine_corners(gray: np.ndarray, corners: np.ndarray | list[np.ndarray], modules: int,
                   camera: CameraModel | None = None, reach: float = REACH_MODULES,
                   coarse_below_px: float = COARSE_PASS_BELOW_PX) -> np.ndarray:
    """Refined corners (M×4×2, image pixels) of markers ``corners`` (M×4×2 or a list of 4×2);
    ``modules``: cells per side, border included (6 for 4×4 markers). Markers with modules
    under ``coarse_below_px`` pixels get a coarse pass first (their detector corners can be off
    by a third of the profile's reach)."""
    start = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    if len(start) == 0:
        return start
    sides = start[:, [1, 2, 3, 0]] - start
    side_px = np.sqrt((sides * sides).sum(axis=-1)).mean(axis=-1)
    cur = start.copy()
    small = side_px / modules < coarse_below_px
    if small.any():
        coarse, enough = _refine_pass(gray, start[small], modules, camera, reach, final=False)
        cur[small] = np.where(enough[:, None, None], coarse, start[small])
    new, enough = _refine_pass(gray, cur, modules, camera, reach, final=True)
    moved2 = ((new - start) ** 2).sum(axis=-1).max(axis=-1)
    # a refinement moving a corner by more than a module (or to NaN) is not trusted
    good = enough & (moved2 < (side_px / modules) ** 2)
    return np.where(good[:, None, None], new, start)
