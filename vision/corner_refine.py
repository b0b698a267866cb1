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
2. per side, the dark level (black border) and the light level (quiet zone) are the means of
   the profiles' two inner and two outer samples; each profile's edge is placed where a step
   from light to dark with the same integral above the dark level would be (trapezoid rule:
   whatever the blur's shape); profiles whose edge falls outside them, and sides with a contrast
   under 12 grey levels, are dropped;
3. the edge points are undistorted (with a camera model) and a line is fitted to each side
   (total least squares, then again without the points more than 0.5 px off it, if there are
   any); adjacent lines intersect in the corners, which are distorted back to image pixels.

Markers with modules under 5 px get a coarse pass first (in image pixels, no outlier
rejection), the final pass then starts from its corners. A marker whose side has too few edge
points, or whose corner would move by more than a module, keeps its detector corners.

Time: all the markers of a frame are refined together — one matrix product gives every sample
position, one ``cv2.remap`` samples them, one more product gives every profile's edge, and the
lines and corners are array operations over all sides (points as complex numbers), so the cost
is a fixed number of numpy calls per frame whatever the number of markers: ~0.35 ms for 12
markers at 1280×720 right after ``detectMarkers`` (which leaves the caches cold; ~0.2 ms warm).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from vision.camera_model import CameraModel

_ALONG = np.linspace(0.2, 0.8, 11)  # positions along each side (fraction of its length)
_STEPS = 13  # samples per profile
REACH_MODULES = 0.5  # profiles reach this far to either side of an edge [modules]
COARSE_PASS_BELOW_PX = 5.0  # a coarse pass first for markers with smaller modules [px]
OUTLIER_PX = 0.5  # edge points further than this off their side's first line are dropped
#: undistortPoints of the edge points: 6 fixed iterations leave < 1e-5 px with a webcam's mild
#: distortion (the table frame's 10 cost twice the time for nothing an edge point could show)
EDGE_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT, 6, 0.0)
_NEXT = [1, 2, 3, 0]
_PREV = [3, 0, 1, 2]
_ZERO3 = np.zeros(3)


@lru_cache(maxsize=16)
def _templates(reach_per_side: float) -> tuple[np.ndarray, np.ndarray]:
    """A frame's sampling as one matrix product, one ``cv2.remap`` and one more matrix product,
    whatever its number of markers (points are complex numbers x + iy below).

    ``tpl`` (2 × A·S+A+1): [c, v] times it gives the samples of the side from corner c along v,
    its profiles' centres and its profiles' half-vector: sample s of profile a lies at
    c + (along[a] + i·off[s]·r)·v (i·v: v turned toward the inside, same length; r the profiles'
    half-length per side length), the centre at c + along[a]·v, the half-vector is i·r·v.
    ``stat`` (A·S × 1+A): the samples times it give the side's contrast (light − dark: the means
    of the outer two and the inner two samples of all its profiles) and, per profile, the
    trapezoid sum above the dark level times 2/(S − 1)."""
    a, s = len(_ALONG), _STEPS
    off = np.linspace(-1.0, 1.0, s)
    tpl = np.ones((2, a * s + a + 1), dtype=np.complex128)
    tpl[1, :a * s] = np.repeat(_ALONG, s) + 1j * np.tile(off * reach_per_side, a)
    tpl[1, a * s:-1] = _ALONG
    tpl[:, -1] = 0.0, 1j * reach_per_side
    stat = np.zeros((a, s, 1 + a))
    stat[:, :2, 0] = 1.0 / (2 * a)
    stat[:, -2:, 0] = -1.0 / (2 * a)
    trap = np.full(s, 2.0 / (s - 1))
    trap[[0, -1]] *= 0.5
    for k in range(a):
        stat[k, :, 1 + k] = trap
    stat[:, -2:, 1:] -= 1.0 / a  # − (S − 1)·dark, times 2/(S − 1)
    tpl.setflags(write=False)
    stat.setflags(write=False)
    return tpl, stat.reshape(a * s, 1 + a)


def _edge_points(gray: np.ndarray, z: np.ndarray, modules: int, reach: float,
                 min_contrast: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel edge points (complex, image pixels, K×A for the K = 4M sides of the M markers
    with corners ``z`` (complex, M×4)) and their validity (K×A)."""
    r = reach / modules
    tpl, stat = _templates(r)
    k, n = 4 * len(z), len(stat)
    sides = np.empty((len(z), 4, 2), dtype=np.complex128)  # per side: first corner, vector
    sides[..., 0] = z
    # corners run clockwise in the image (y down): the inside is to the right of a→b, i·v
    np.subtract(z[:, _NEXT], z, out=sides[..., 1])  # side i: corner i → i+1
    cv = sides.reshape(k, 2)
    p = cv @ tpl  # K × (A·S samples, A profile centres, half-vector)
    maps = p[:, :n].astype(np.complex64).view(np.float32).reshape(k, n, 2)
    vals = cv2.remap(gray, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    st = np.matmul(vals, stat)  # K × (contrast, A offsets)
    # a step from light to dark at e has integral (e − off₀)·contrast over the profile (above the
    # dark level), whatever the (blur) shape of the transition: trapezoid rule over the samples;
    # u: the edge's offset along the inward normal, in profile half-lengths (a contrast under
    # min_contrast marks the side's points invalid whatever the offsets)
    contrast = st[:, :1]
    u = st[:, 1:] / np.maximum(contrast, max(min_contrast, 1e-6)) - 1.0
    ok = (contrast >= min_contrast) & (np.abs(u) < 1.0)
    return p[:, n:-1] + (u * ok) * p[:, -1:], ok


def _fit_lines(q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares lines through weighted points (complex q, weights w, K×A): centroid
    (K), unit direction (K) and the points relative to the centroid (K×A)."""
    m = (w * q).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-12)
    e = q - m[:, None]
    s2 = (w * e * e).sum(axis=1)  # Σw(x − y)² + 2iΣwxy: twice the major axis' angle
    return m, np.sqrt(s2 / np.maximum(np.abs(s2), 1e-300)), e


def _intersect(m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Corner i = side i−1 ∩ side i (side i runs from corner i to corner i+1), complex M×4."""
    m0, d0 = m[:, _PREV], d[:, _PREV]
    # m0 + s d0 = m + r d  →  s = ((m − m0) × d) / (d0 × d), a × b = Im(conj(a)·b)
    det = (d0.conj() * d).imag
    s = ((m - m0).conj() * d).imag / np.where(det == 0, 1e-12, det)
    return m0 + s * d0


def _refine_pass(gray: np.ndarray, z: np.ndarray, modules: int, camera: CameraModel | None,
                 reach: float, final: bool) -> tuple[np.ndarray, np.ndarray]:
    """One pass: new corners (complex M×4, image pixels) and whether each marker had enough
    edge points."""
    pts, ok = _edge_points(gray, z, modules, reach)
    undistort = camera is not None and final
    outlier = OUTLIER_PX
    if undistort:
        assert camera is not None
        # normalised image coordinates (about pixels / fx)
        q = cv2.undistortPoints(pts.view(np.float64).reshape(-1, 1, 2), camera.camera_matrix,
                                camera.dist_coeffs, None, None, None, EDGE_UNDISTORT_CRITERIA
                                ).reshape(len(pts), -1).view(np.complex128)
        outlier /= camera.fx
    else:
        q = pts  # a coarse pass only centres the profiles: image pixels are close enough
    w = ok.astype(np.float64)
    m, d, e = _fit_lines(q, w)
    if final:
        # one pass of outlier rejection: edge points more than OUTLIER_PX off their side's line
        # (refitted only if there are any: without, the fit could not change)
        far = ok & (np.abs((e * d.conj()[:, None]).imag) > outlier)
        if far.any():
            w = (ok & ~far).astype(np.float64)
            m, d, _ = _fit_lines(q, w)
    n = len(z)
    enough = (w.sum(axis=1) >= 5).reshape(n, 4).all(axis=1)
    corner_q = _intersect(m.reshape(n, 4), d.reshape(n, 4))
    if undistort:
        assert camera is not None
        obj = np.ones((4 * n, 3))
        obj[:, :2] = corner_q.view(np.float64).reshape(-1, 2)
        img, _ = cv2.projectPoints(obj, _ZERO3, _ZERO3, camera.camera_matrix,
                                   camera.dist_coeffs)
        return img.reshape(n, 8).view(np.complex128), enough
    return corner_q, enough


def refine_corners(gray: np.ndarray, corners: np.ndarray | list[np.ndarray], modules: int,
                   camera: CameraModel | None = None, reach: float = REACH_MODULES,
                   coarse_below_px: float = COARSE_PASS_BELOW_PX) -> np.ndarray:
    """Refined corners (M×4×2, image pixels) of markers ``corners`` (M×4×2 or a list of 4×2);
    ``modules``: cells per side, border included (6 for 4×4 markers). Markers with modules
    under ``coarse_below_px`` pixels get a coarse pass first (their detector corners can be off
    by a third of the profile's reach). All markers of a frame are refined together: one
    ``cv2.remap`` for every profile, then array operations over all sides."""
    start = np.ascontiguousarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    if len(start) == 0:
        return start
    z0 = start.view(np.complex128)[..., 0]  # M×4, x + iy
    module_px = np.abs(z0[:, _NEXT] - z0).mean(axis=1) / modules
    z = z0
    small = module_px < coarse_below_px
    if small.any():
        coarse, enough = _refine_pass(gray, z0[small], modules, camera, reach, final=False)
        z = z0.copy()
        z[small] = np.where(enough[:, None], coarse, z0[small])
    new, enough = _refine_pass(gray, z, modules, camera, reach, final=True)
    # a refinement moving a corner by more than a module (or to NaN) is not trusted
    good = enough & (np.abs(new - z0).max(axis=1) < module_px)
    return np.where(good[:, None], new, z0).view(np.float64).reshape(-1, 4, 2)
