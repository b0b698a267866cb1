"""`hil calibrate`, `hil markers`, `hil board` and `hil track`: the camera utilities of the lab."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError


def register(subparsers: Any) -> None:
    _register_calibrate(subparsers)
    _register_printables(subparsers)
    _register_track(subparsers)


def _register_calibrate(subparsers: Any) -> None:
    cal = subparsers.add_parser("calibrate", help="camera intrinsics or the table frame")
    csub = cal.add_subparsers(dest="calibrate_what", metavar="WHAT")
    cal.set_defaults(func=lambda a: (cal.print_help(), 2)[1])

    intr = csub.add_parser("intrinsics", help="camera intrinsics from ChArUco views")
    intr.add_argument("inputs", nargs="+", metavar="IMAGES_OR_VIDEO",
                      help="image files, folders of images, or a video")
    intr.add_argument("--squares", default="7x5", help="board squares COLSxROWS (7x5)")
    intr.add_argument("--square-m", type=float, default=0.03, help="square side [m]")
    intr.add_argument("--marker-m", type=float, default=0.022, help="marker side [m]")
    intr.add_argument("--dictionary", default="DICT_5X5_100")
    intr.add_argument("--legacy", action="store_true",
                      help="board made before OpenCV 4.6 (or calib.io) with an even row count")
    intr.add_argument("--min-corners", type=int, default=8,
                      help="reject views with fewer ChArUco corners")
    intr.add_argument("--every", type=int, default=10, help="use every N-th frame of a video")
    intr.add_argument("--rational", action="store_true", help="8-term distortion model")
    intr.add_argument("--name", default="camera", help="camera_name in the file")
    intr.add_argument("--strict", action="store_true",
                      help="exit with status 1 (file still written) when coverage is poor")
    intr.add_argument("-o", "--output", required=True, help="camera file to write (YAML)")
    intr.set_defaults(func=_cmd_intrinsics)

    ar = csub.add_parser("arena", help="table frame from the corner markers in one image")
    ar.add_argument("image")
    ar.add_argument("--arena", required=True)
    ar.add_argument("--camera", help="camera file (default: the arena's)")
    ar.add_argument("-o", "--output",
                    help="table frame file (default: the arena's table_frame, else "
                         "ARENA.table.yaml)")
    ar.set_defaults(func=_cmd_arena)


def _register_printables(subparsers: Any) -> None:
    mk = subparsers.add_parser("markers", help="printable sheet of robot and corner markers")
    mk.add_argument("--arena", help="print the arena's corner and robot markers")
    mk.add_argument("--dictionary", default="DICT_4X4_50")
    mk.add_argument("--ids", help="ids to print without an arena, e.g. 0-3,10")
    mk.add_argument("--size-m", type=float, default=0.05, help="marker side without an arena")
    mk.add_argument("--paper", default="A4",
                    help="A4, A3, A5, Letter, Legal or WIDTHxHEIGHT in mm (default A4)")
    mk.add_argument("-o", "--output", default="markers.pdf", help="PDF (a PNG per page beside)")
    mk.set_defaults(func=_cmd_markers)

    bd = subparsers.add_parser("board", help="printable ChArUco calibration board")
    bd.add_argument("--squares", default="7x5")
    bd.add_argument("--square-m", type=float, default=0.03)
    bd.add_argument("--marker-m", type=float, default=0.022)
    bd.add_argument("--dictionary", default="DICT_5X5_100")
    bd.add_argument("--legacy", action="store_true")
    bd.add_argument("--paper", default="A4",
                    help="A4, A3, A5, Letter, Legal or WIDTHxHEIGHT in mm (default A4; turned "
                         "landscape when the board fits only so)")
    bd.add_argument("--inverted", action="store_true",
                    help="white on black (detect with detectInvertedMarker)")
    bd.add_argument("-o", "--output", default="board.pdf", help="vector PDF (a PNG preview beside)")
    bd.set_defaults(func=_cmd_board)


def _register_track(subparsers: Any) -> None:
    tr = subparsers.add_parser("track", help="track the robots' markers in a camera or file")
    tr.add_argument("source", help="camera index, /dev/videoN, video file, image or folder")
    tr.add_argument("--arena", required=True)
    tr.add_argument("--camera", help="camera file (default: the arena's)")
    tr.add_argument("--json", action="store_true",
                    help="one JSON object per frame; per robot x, y [m], theta [rad], stale, "
                         "measured (in this frame, else predicted), age_s (since measured)")
    tr.add_argument("--annotate", metavar="OUT",
                    help="write frames with detections drawn: a folder, or a .mp4/.avi file")
    tr.add_argument("--fps", type=float, default=10.0, help="frame rate of an image folder")
    tr.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: all)")
    tr.set_defaults(func=_cmd_track)


# intrinsics -------------------------------------------------------------------------------

def _iter_views(inputs: list[str], every: int) -> Iterator[tuple[str, np.ndarray]]:
    import cv2

    from vision.sources import IMAGE_SUFFIXES, VideoFileSource

    for spec in inputs:
        p = Path(spec)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            files = [p]
        elif p.exists():
            with VideoFileSource(p) as src:
                for frame in src:
                    if frame.index % max(every, 1) == 0:
                        yield f"{p.name}#{frame.index}", frame.image
            continue
        else:
            raise HilError(f"{spec}: no such file or folder")
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise HilError(f"{f}: cannot read this image")
            yield f.name, img


def _cmd_intrinsics(args: argparse.Namespace) -> int:
    from vision.arena import dictionary_names
    from vision.calibrate import calibrate_intrinsics, charuco_board, parse_squares

    if args.dictionary not in dictionary_names():
        raise HilError(f"--dictionary: unknown '{args.dictionary}'")
    board = charuco_board(parse_squares(args.squares), args.square_m, args.marker_m,
                          args.dictionary, args.legacy)
    result = calibrate_intrinsics(_iter_views(args.inputs, args.every), board,
                                  min_corners=args.min_corners, rational=args.rational)
    result.camera.name = args.name
    print(result.report())
    result.camera.save(args.output)
    print(f"wrote {args.output}")
    return 1 if args.strict and result.poor else 0


# arena ------------------------------------------------------------------------------------

def _camera_for(args: argparse.Namespace, arena: Any) -> Any:
    from vision.camera_model import load_camera

    path = args.camera or arena.camera_path
    return load_camera(path) if path else None


def _cmd_arena(args: argparse.Namespace) -> int:
    import cv2

    from vision.arena import default_table_frame_path, load_arena
    from vision.calibrate import calibrate_arena

    arena = load_arena(args.arena, require_table_frame=False)
    camera = _camera_for(args, arena)
    image = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise HilError(f"{args.image}: cannot read this image")
    cal = calibrate_arena(image, arena, camera)
    print(cal.report())
    default = default_table_frame_path(args.arena)
    out = Path(args.output or arena.table_frame_path or default)
    cal.frame.save(out, cal.residual_mm)
    print(f"wrote {out}")
    named = arena.table_frame_path
    if named is not None and out.resolve() == named.resolve():
        print(f"`hil track --arena {args.arena}` uses it (the arena's table_frame)")
    elif out.resolve() == default.resolve():
        print(f"`hil track --arena {args.arena}` uses it (found beside the arena)")
    else:
        print(f"note: `hil track` uses it once the arena says `table_frame: {out}`")
    return 0


# printables -------------------------------------------------------------------------------

def _parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                ids.extend(range(int(a), int(b) + 1))
            elif part.strip():
                ids.append(int(part))
    except ValueError:
        raise HilError(f"--ids: expected e.g. 0-3,10, got '{text}'") from None
    return ids


def _cmd_markers(args: argparse.Namespace) -> int:
    from vision.arena import dictionary_names, dictionary_size, load_arena
    from vision.printables import MarkerItem, marker_sheet

    if args.arena:
        arena = load_arena(args.arena)
        dictionary = arena.dictionary
        items = [MarkerItem(i, arena.corner_size_m, f"corner ({x:g}, {y:g}) m")
                 for i, (x, y) in arena.corners.items()]
        items += [MarkerItem(r.marker_id, r.size_m, f"robot {r.name}")
                  for r in arena.robots.values()]
    else:
        if args.dictionary not in dictionary_names():
            raise HilError(f"--dictionary: unknown '{args.dictionary}'")
        dictionary = args.dictionary
        ids = _parse_ids(args.ids or "0-7")
        n = dictionary_size(dictionary)
        bad = [i for i in ids if not 0 <= i < n]
        if bad:
            raise HilError(f"--ids: {bad} not in {dictionary} (0..{n - 1})")
        items = [MarkerItem(i, args.size_m, f"id {i}") for i in ids]
    paper, page = _paper(args.paper)
    try:
        written = marker_sheet(dictionary, items, args.output, page, paper)
    except ValueError as exc:
        raise HilError(f"--paper: {exc}") from None
    for path in written:
        print(f"wrote {path}")
    return 0


def _paper(text: str) -> tuple[str, tuple[float, float]]:
    from vision.printables import parse_paper

    try:
        return parse_paper(text)
    except ValueError as exc:
        raise HilError(f"--paper: {exc}") from None


def _cmd_board(args: argparse.Namespace) -> int:
    from vision.arena import dictionary_names
    from vision.calibrate import charuco_board, parse_squares
    from vision.printables import board_sheet

    if args.dictionary not in dictionary_names():
        raise HilError(f"--dictionary: unknown '{args.dictionary}'")
    board = charuco_board(parse_squares(args.squares), args.square_m, args.marker_m,
                          args.dictionary, args.legacy)
    paper, page = _paper(args.paper)
    try:
        written = board_sheet(board, args.dictionary, args.output, page, paper, args.inverted)
    except ValueError as exc:
        raise HilError(f"--paper: {exc}") from None
    for path in written:
        print(f"wrote {path}")
    return 0


# track ------------------------------------------------------------------------------------

def _cmd_track(args: argparse.Namespace) -> int:
    from vision.annotate import Annotator
    from vision.arena import load_arena
    from vision.sources import open_source
    from vision.table_frame import load_table_frame
    from vision.tracker import Tracker

    arena = load_arena(args.arena)
    camera = _camera_for(args, arena)
    table = None
    if arena.table_frame_path is not None:
        table = load_table_frame(arena.table_frame_path, camera)
        print(f"table frame: {arena.table_frame_path} (fixed camera; `table_frame: null` in the "
              "arena solves it from the corner markers instead)", file=sys.stderr)
    tracker: Tracker | None = None
    annotator = Annotator(args.annotate) if args.annotate else None
    names = list(arena.robots)
    if not args.json:
        print("    t_s  frame  " + "  ".join(f"{n:>26}" for n in names)
              + "   (x y [m], heading [deg]; ~ predicted, * stale)")
    try:
        with open_source(args.source, fps=args.fps) as source:
            for frame in source:
                if tracker is None:
                    h, w = frame.image.shape[:2]
                    if camera is not None and camera.size != (w, h):
                        print(f"note: camera file is {camera.width}x{camera.height}, frames "
                              f"are {w}x{h}: intrinsics scaled", file=sys.stderr)
                        camera = camera.scaled(w, h)
                    tracker = Tracker(arena, camera, table)
                out = tracker.process(frame.image, frame.t_s)
                if args.json:
                    robots = {n: {"x": round(p.x_m, 6), "y": round(p.y_m, 6),
                                  "theta": round(p.theta_rad, 6), "stale": p.stale,
                                  "measured": p.measured, "age_s": round(p.age_s, 6)}
                              for n, p in out.poses.items()}
                    print(json.dumps({"t": round(frame.t_s, 6), "frame": frame.index,
                                      "robots": robots}), flush=True)
                else:
                    cells = []
                    for n in names:
                        p = out.poses.get(n)
                        cells.append(f"{'-':>26}" if p is None else
                                     f"{p.x_m:+8.4f} {p.y_m:+8.4f} "
                                     f"{math.degrees(p.theta_rad):+7.1f}"
                                     f"{'*' if p.stale else '~' if not p.measured else ' '}")
                    print(f"{frame.t_s:7.2f} {frame.index:6d}  " + "  ".join(cells), flush=True)
                if annotator is not None:
                    annotator.write(frame.image, out, tracker)
                if args.max_frames and frame.index + 1 >= args.max_frames:
                    break
    finally:
        if annotator is not None:
            annotator.close()
    if tracker is None:
        raise HilError(f"{args.source}: no frames")
    return 0
