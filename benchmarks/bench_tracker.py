"""Tracker accuracy and time per frame on frames from the independent ray-cast renderer.

Frames: ``vision.raycast`` (each pixel ray-cast through the lens model, exact marker bits, jittered
supersampling, blur, noise — not ``vision.synthetic``'s warp) of the reference scene: tilted
camera at 1 m, 8 robots with 5 cm markers 5 cm above the table, at 640×480 and 1280×720.

Accuracy: mean/max position and heading error of the raw measurements, found fraction and id
swaps, for the corner refinements ``edge`` (default), ``subpix`` with the old 1.0-module window
and with OpenCV's default 0.3-module window.

Time (1280×720 and 640×480, single thread): the tracker (default options) against raw
``ArucoDetector.detectMarkers`` built with the tracker's own detector parameters, interleaved
frame by frame in the same run (the order alternates each rep); the ratio of the two per rep,
reported as median and spread (min-max) over reps. Wall-clock time (``perf_counter``) is the
measure; the thread's CPU time (``thread_time``) is reported beside it, as on a shared, loaded
machine the wall clock also counts the time other processes hold the core. Rendering is not
timed.

Writes benchmarks/results/bench_tracker.json. Run: .venv/bin/python benchmarks/bench_tracker.py
(``--frames N --reps N`` to change the defaults; rendering takes ~1 s per 1280×720 frame).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vision.raycast import RaycastCamera
from vision.scenes import Scene, reference_scene
from vision.scoring import TrackScore
from vision.tracker import Tracker

METHODS: dict[str, dict[str, Any]] = {"edge": {"corner_refinement": "edge"},
           "subpix 1.0 (old)": {"corner_refinement": "subpix", "subpix_window": 1.0},
           "subpix 0.3 (OpenCV default)": {"corner_refinement": "subpix", "subpix_window": 0.3}}
DT_S = 0.37  # between frames: robots spread over the ellipse in few frames


def render(scene: Scene, frames: int) -> list[tuple[float, dict, np.ndarray]]:
    cam = RaycastCamera(scene.model, scene.camera.rvec, scene.camera.tvec)
    out = []
    for k in range(frames):
        truth = scene.poses(DT_S * k)
        out.append((DT_S * k, truth, cam.render(scene.arena, truth)))
    return out


def tracker_for(scene: Scene, **options: Any) -> Tracker:
    arena = dataclasses.replace(scene.arena,
                                tracker=dataclasses.replace(scene.arena.tracker, **options))
    return Tracker(arena, scene.model)


def accuracy(scene: Scene, frames: list[tuple[float, dict, np.ndarray]],
             **options: Any) -> dict[str, float]:
    tracker = tracker_for(scene, **options)
    score = TrackScore()
    for t, truth, img in frames:
        score.add(tracker.process(img, t), truth)
    return {"pos_mean_mm": score.pos_mean_mm, "pos_max_mm": score.pos_max_mm,
            "head_mean_deg": score.head_mean_deg, "head_max_deg": score.head_max_deg,
            "found": score.found / score.total, "id_swaps": score.swaps}


def timing(scene: Scene, frames: list[tuple[float, dict, np.ndarray]],
           reps: int) -> dict[str, object]:
    probe = tracker_for(scene)
    raw = cv2.aruco.ArucoDetector(probe.detector.getDictionary(),
                                  probe.detector.getDetectorParameters(),
                                  probe.detector.getRefineParameters())
    ratios, raw_ms, trk_ms, cpu_ratios = [], [], [], []
    clocks = time.perf_counter, time.thread_time
    for rep in range(reps):
        tracker = tracker_for(scene)
        r_t, k_t = np.zeros(2), np.zeros(2)  # wall, CPU
        for t, _, img in frames:
            def run_raw(img: np.ndarray = img) -> np.ndarray:
                t0 = [c() for c in clocks]
                raw.detectMarkers(img)
                return np.array([c() - s for c, s in zip(clocks, t0, strict=True)])

            def run_tracker(img: np.ndarray = img, t: float = t,
                            tracker: Tracker = tracker) -> np.ndarray:
                t0 = [c() for c in clocks]
                tracker.process(img, t)
                return np.array([c() - s for c, s in zip(clocks, t0, strict=True)])

            if rep % 2 == 0:
                r_t += run_raw()
                k_t += run_tracker()
            else:
                k_t += run_tracker()
                r_t += run_raw()
        raw_ms.append(1e3 * r_t[0] / len(frames))
        trk_ms.append(1e3 * k_t[0] / len(frames))
        ratios.append(float(k_t[0] / r_t[0]))
        cpu_ratios.append(float(k_t[1] / r_t[1]))
    return {"raw_ms_median": statistics.median(raw_ms),
            "tracker_ms_median": statistics.median(trk_ms),
            "ratio_median": statistics.median(ratios), "ratio_min": min(ratios),
            "ratio_max": max(ratios), "ratios": ratios, "reps": reps,
            "cpu_ratio_median": statistics.median(cpu_ratios),
            "cpu_ratio_min": min(cpu_ratios), "cpu_ratio_max": max(cpu_ratios),
            "cpu_ratios": cpu_ratios,
            "baseline": "cv2.aruco.ArucoDetector(tracker.detector's dictionary, "
                        "DetectorParameters, RefineParameters).detectMarkers"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    results: dict[str, dict[str, object]] = {}
    for w, h in ((1280, 720), (640, 480)):
        scene = reference_scene(w, h)
        frames = render(scene, args.frames)
        res = {name: accuracy(scene, frames, **opts) for name, opts in METHODS.items()}
        results[f"{w}x{h}"] = {"accuracy": res, "time": timing(scene, frames, args.reps)}

    print(f"{'resolution':>10}  {'refinement':<28} {'pos mean':>9} {'pos max':>8} "
          f"{'head mean':>9} {'head max':>8} {'found':>6} {'swaps':>5}")
    for res_name, r in results.items():
        acc = r["accuracy"]
        assert isinstance(acc, dict)
        for name, a in acc.items():
            print(f"{res_name:>10}  {name:<28} {a['pos_mean_mm']:6.3f} mm {a['pos_max_mm']:5.2f} mm"
                  f" {a['head_mean_deg']:7.3f} ° {a['head_max_deg']:6.2f} ° "
                  f"{100 * a['found']:5.1f}% {a['id_swaps']:5d}")
    print(f"\n{'resolution':>10}  {'raw detectMarkers':>18}  {'tracker':>10}  "
          f"{'ratio (median, min-max over reps)':>34}  {'CPU-time ratio':>22}")
    for res_name, r in results.items():
        t = r["time"]
        assert isinstance(t, dict)
        print(f"{res_name:>10}  {t['raw_ms_median']:15.2f} ms  {t['tracker_ms_median']:7.2f} ms"
              f"  {t['ratio_median']:8.3f} ({t['ratio_min']:.3f}-{t['ratio_max']:.3f}, "
              f"{t['reps']} reps)  {t['cpu_ratio_median']:8.3f} ({t['cpu_ratio_min']:.3f}-"
              f"{t['cpu_ratio_max']:.3f})")
    out = Path(__file__).resolve().parent / "results" / "bench_tracker.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "bench_tracker", "renderer": "vision.raycast",
                               "robots": 8, "frames": args.frames, "threads": 1,
                               "opencv": cv2.__version__, "machine": platform.machine(),
                               "results": results}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
