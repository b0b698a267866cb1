"""``hil lab check LAB.yaml``: is the lab ready? Probes every robot's device, opens the camera,
looks for the arena's corner markers and every robot's marker, and prints one table."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from drivers.errors import DeviceError
from drivers.factory import open_device
from hil.config import load_file
from hil.errors import HilError
from hil.lab import Lab, LabFile
from hil.schema import parse


def register(sub: Any) -> None:
    lab = sub.add_parser("lab", help="lab utilities: check that a lab is ready")
    what = lab.add_subparsers(dest="lab_what", metavar="WHAT", required=True)
    check = what.add_parser(
        "check", help="probe every device, the camera and the markers of a lab file",
        description="Open every robot's device (and close it, stopped), grab a frame from the "
                    "lab's camera and look for the arena's corner markers and each robot's "
                    "marker. One table; exit 0 when everything is ready, 1 otherwise.")
    check.add_argument("lab", type=Path, help="the lab file (see experiments/lab.example.yaml)")
    check.add_argument("--frames", type=int, default=5,
                       help="camera frames to look through for the markers (default 5)")
    check.set_defaults(func=_cmd_check)


def _load(path: Path) -> Lab:
    doc = load_file(path)
    spec = parse(doc, LabFile)
    return Lab(path, doc, spec, {n: r.device for n, r in spec.robots.items()})


def check_devices(lab: Lab) -> list[tuple[str, str, str]]:
    """(robot, device, status) per robot: 'ready' and what it reads, or why not."""
    rows = []
    for name, url in lab.devices.items():
        try:
            dev = open_device(url, name=name)
        except (DeviceError, ValueError, OSError) as exc:
            rows.append((name, url, f"NOT READY: {getattr(exc, 'message', exc)}"))
            continue
        try:
            reading = dev.read()
            status = "ready" + (f" ({len(reading)} readings)" if reading else "")
        except (DeviceError, OSError) as exc:
            status = f"NOT READY: opened but read failed: {getattr(exc, 'message', exc)}"
        finally:
            dev.close()
        rows.append((name, url, status))
    return rows


def check_camera(lab: Lab, frames: int) -> list[tuple[str, str, str]]:
    """(what, which, status) for the camera, the corner markers and each robot's marker."""
    cam = lab.camera()
    if cam is None or cam.device is None or lab.spec.arena is None:
        return [("camera", "-", "not in the lab file (no camera pose source)")]
    from vision.arena import load_arena
    from vision.camera_model import load_camera
    from vision.sources import CaptureSource, VideoFileSource
    from vision.tracker import Tracker

    arena = load_arena(lab.folder / lab.spec.arena)
    arena = arena.with_robots({**{n: r.marker_id for n, r in arena.robots.items()},
                               **lab.marker_ids()})
    model = load_camera(lab.folder / cam.file) if cam.file else None
    if model is None and arena.camera_path is not None:
        model = load_camera(arena.camera_path)
    if model is None:
        return [("camera", str(cam.device), "NOT READY: no intrinsics (camera.file)")]
    device = cam.device
    source = VideoFileSource(Path(device)) if isinstance(device, str) and Path(
        device).is_file() else CaptureSource(device, width=model.width, height=model.height)
    tracker = Tracker(arena, model)
    corners: set[int] = set()
    robots: set[str] = set()
    try:
        with source:
            for _ in range(frames):
                frame = source.read()
                if frame is None:
                    break
                out = tracker.process(frame.image, frame.t_s)
                corners |= {i for i in out.corners_px if i in arena.corners}
                robots |= {n for n, p in out.poses.items() if p.measured}
    except HilError as exc:
        return [("camera", str(device), f"NOT READY: {exc}")]
    rows = [("camera", str(device), "ready")]
    missing = sorted(set(arena.corners) - corners)
    rows.append(("corner markers", ", ".join(map(str, sorted(arena.corners))),
                 "ready" if not missing else f"NOT READY: not seen {missing}"))
    for name in lab.devices:
        marker = arena.robots.get(name)
        which = str(marker.marker_id) if marker is not None else "-"
        rows.append((f"marker of {name}", which,
                     "ready" if name in robots else "NOT READY: not seen"))
    return rows


def _cmd_check(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise HilError(f"lab check: --frames must be >= 1, got {args.frames}")
    lab = _load(args.lab)
    rows = check_devices(lab) + check_camera(lab, args.frames)
    widths = [max(len(r[i]) for r in [("what", "device / id", "status"), *rows])
              for i in range(3)]
    for row in [("what", "device / id", "status"), *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    bad = [r[0] for r in rows if r[2].startswith("NOT READY")]
    if bad:
        print(f"not ready: {', '.join(bad)}")
        return 1
    print("the lab is ready")
    return 0
