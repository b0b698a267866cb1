"""Tracker time per frame for 8 robots vs raw ArucoDetector.detectMarkers on the same frames.

Frames are rendered beforehand (reference scene: tilted camera at 1 m, 5 cm markers 5 cm high);
only detection/tracking is timed, single-threaded (cv2.setNumThreads(1)). Writes
benchmarks/results/bench_tracker.json. Run: .venv/bin/python benchmarks/bench_tracker.py
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path

import cv2

from vision.scenes import reference_scene
from vision.tracker import Tracker

FRAMES = 40
REPEATS = 3


def bench(width: int, height: int) -> dict[str, float]:
    scene = reference_scene(width, height, n_robots=8)
    frames = [scene.camera.render_scene(scene.arena, scene.poses(0.1 * k)) for k in range(FRAMES)]
    raw = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(scene.arena.dictionary_id()))
    raw_t, trk_t = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for img in frames:
            raw.detectMarkers(img)
        raw_t.append((time.perf_counter() - t0) / FRAMES)
        tracker = Tracker(scene.arena, scene.model)
        t0 = time.perf_counter()
        for k, img in enumerate(frames):
            tracker.process(img, 0.1 * k)
        trk_t.append((time.perf_counter() - t0) / FRAMES)
    r, t = min(raw_t), min(trk_t)
    return {"raw_ms": 1e3 * r, "tracker_ms": 1e3 * t, "ratio": t / r, "tracker_fps": 1 / t,
            "raw_fps": 1 / r, "raw_ms_median": 1e3 * statistics.median(raw_t),
            "tracker_ms_median": 1e3 * statistics.median(trk_t)}


def main() -> None:
    cv2.setNumThreads(1)
    rows = {f"{w}x{h}": bench(w, h) for w, h in ((640, 480), (1280, 720))}
    print(f"{'resolution':>10}  {'raw detectMarkers':>18}  {'tracker':>10}  {'ratio':>6}  "
          f"{'tracker fps':>11}")
    for name, r in rows.items():
        print(f"{name:>10}  {r['raw_ms']:15.2f} ms  {r['tracker_ms']:7.2f} ms  {r['ratio']:6.2f}  "
              f"{r['tracker_fps']:11.0f}")
    out = Path(__file__).resolve().parent / "results" / "bench_tracker.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "bench_tracker", "robots": 8, "frames": FRAMES,
                               "threads": 1, "opencv": cv2.__version__,
                               "machine": platform.machine(), "results": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
