"""The arena file: marker dictionary, fixed corner markers on the table, robots' markers.

Table frame: x, y on the table surface [m], z up. Layout (see experiments/arena.example.yaml)::

    dictionary: DICT_4X4_50
    corner_markers:
      size_m: 0.08                       # black square side of each corner marker
      positions: {0: [-0.6, -0.4], 1: [0.6, -0.4], 2: [0.6, 0.4], 3: [-0.6, 0.4]}
    robot_markers: {size_m: 0.05, height_m: 0.05}
    robots: {F1: 10, F2: 11, L: 13}      # or F1: {id: 10, height_m: 0.06, size_m: 0.04}
    camera: camera.yaml                  # optional, relative to this file
    table_frame: table.yaml              # optional (default: ARENA.table.yaml if it exists,
                                         # as `hil calibrate arena` writes it; null: none)
    tracker: {stale_after_s: 0.15, coast_s: 0.3, alpha: 0.9, beta: 0.5}

Corner markers lie flat on the table (z = 0) with their top edge (corners 0→1) toward +y.
A robot's marker sits centred on the robot at ``height_m`` with its top edge toward the robot's
heading.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2

from hil.config import Node, load_file


@dataclass(frozen=True)
class RobotMarker:
    """One robot's marker: id, black-square side [m], height of its surface above the table [m]."""

    name: str
    marker_id: int
    size_m: float
    height_m: float


@dataclass(frozen=True)
class TrackerOptions:
    """Filter, gating and detection settings (see ``vision.tracker``).

    ``stale_after_s``: a pose not measured for longer is marked stale [s] (a little over one
    frame period at 10 Hz: one missed frame is a prediction, two are stale); ``coast_s``: how
    long a missed robot is predicted on its velocity before its pose is held and the next
    detection restarts the filter [s]; ``corner_refinement``: ``edge`` (fit each side of the
    black square, ``vision.corner_refine``), ``subpix`` (OpenCV's, ``subpix_window`` modules) or
    ``none``.
    """

    stale_after_s: float = 0.15
    coast_s: float = 0.3
    alpha: float = 0.9
    beta: float = 0.5
    gate_m: float = 0.15
    max_size_error: float = 0.25
    min_corner_markers: int = 3
    corner_refinement: str = "edge"
    subpix_window: float = 0.3


@dataclass
class Arena:
    """The parsed arena file."""

    dictionary: str
    corner_size_m: float
    corners: dict[int, tuple[float, float]]
    robots: dict[str, RobotMarker]
    camera_path: Path | None = None
    table_frame_path: Path | None = None
    tracker: TrackerOptions = field(default_factory=TrackerOptions)
    source: str = "<arena>"

    def dictionary_id(self) -> int:
        return int(getattr(cv2.aruco, self.dictionary))

    def robot_by_id(self) -> dict[int, RobotMarker]:
        return {r.marker_id: r for r in self.robots.values()}

    def with_robots(self, robots: dict[str, int]) -> Arena:
        """A copy with another robot → id map (default size and height of the first robot).

        Raises ValueError when an id is a corner marker's or used twice.
        """
        used: dict[int, str] = {}
        for name, mid in robots.items():
            if mid in self.corners:
                raise ValueError(f"marker id {mid} of robot '{name}' is a corner marker of "
                                 f"{self.source}")
            if mid in used:
                raise ValueError(f"marker id {mid} is given to both '{used[mid]}' and '{name}'")
            used[mid] = name
        ref = next(iter(self.robots.values()), None)
        size = ref.size_m if ref else 0.05
        height = ref.height_m if ref else 0.0
        new = {n: RobotMarker(n, i, self.robots[n].size_m if n in self.robots else size,
                              self.robots[n].height_m if n in self.robots else height)
               for n, i in robots.items()}
        return Arena(self.dictionary, self.corner_size_m, dict(self.corners), new,
                     self.camera_path, self.table_frame_path, self.tracker, self.source)


def dictionary_names() -> list[str]:
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)


def dictionary_size(name: str) -> int:
    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0])


def read_dictionary(node: Node) -> str:
    return node.as_str(set(dictionary_names()))


def default_table_frame_path(arena_path: str | Path) -> Path:
    """Where ``hil calibrate arena`` writes the table frame by default: ARENA.table.yaml."""
    return Path(arena_path).with_suffix(".table.yaml")


def arena_from_node(root: Node, base_dir: Path, default_table: Path | None = None,
                    require_table_frame: bool = True) -> Arena:
    """The arena of a parsed file (see the module docstring); ``default_table``: the table
    frame used when the file names none and that file exists; ``require_table_frame``: a named
    table frame must exist (off for ``hil calibrate arena``, which writes it)."""
    root.check_keys({"dictionary", "corner_markers", "robot_markers", "robots", "camera",
                     "table_frame", "tracker", "description"},
                    required={"dictionary", "corner_markers", "robots"})
    dictionary = read_dictionary(root["dictionary"])
    n_ids = dictionary_size(dictionary)

    cm = root["corner_markers"]
    cm.check_keys({"size_m", "positions"}, required={"size_m", "positions"})
    corner_size = cm["size_m"].as_float(positive=True)
    corners: dict[int, tuple[float, float]] = {}
    for key, pos in cm["positions"].items():
        if isinstance(key, bool) or not isinstance(key, int):
            raise pos.error(f"marker id must be an integer, got '{key}'")
        if not 0 <= key < n_ids:
            raise pos.error(f"id {key} is not in {dictionary} (0..{n_ids - 1})")
        xy = pos.as_floats(2)
        corners[key] = (xy[0], xy[1])
    if len(corners) < 1:
        raise cm["positions"].error("at least one corner marker is needed")

    rm = root.get("robot_markers", {})
    assert rm is not None
    rm.check_keys({"size_m", "height_m"})
    size_node, height_node = rm.get("size_m", 0.05), rm.get("height_m", 0.0)
    assert size_node is not None and height_node is not None
    default_size = size_node.as_float(positive=True)
    default_height = height_node.as_float(min=0.0)

    robots: dict[str, RobotMarker] = {}
    seen: dict[int, str] = {}
    for name, rnode in root["robots"].items():
        if rnode.is_map():
            rnode.check_keys({"id", "size_m", "height_m"}, required={"id"})
            mid = rnode["id"].as_int(min=0, max=n_ids - 1)
            s = rnode.get("size_m", default_size)
            h = rnode.get("height_m", default_height)
            assert s is not None and h is not None
            size, height = s.as_float(positive=True), h.as_float(min=0.0)
            id_node = rnode["id"]
        else:
            mid = rnode.as_int(min=0, max=n_ids - 1)
            size, height, id_node = default_size, default_height, rnode
        if mid in corners:
            raise id_node.error(f"id {mid} is also a corner marker")
        if mid in seen:
            raise id_node.error(f"id {mid} is already used by robot '{seen[mid]}'")
        seen[mid] = str(name)
        robots[str(name)] = RobotMarker(str(name), mid, size, height)

    def path_of(key: str) -> Path | None:
        node = root.get(key)
        if node is None or node.value is None:
            return None
        p = Path(node.as_str())
        return p if p.is_absolute() else base_dir / p

    tracker = TrackerOptions()
    tnode = root.get("tracker")
    if tnode is not None:
        tnode.check_keys({"stale_after_s", "coast_s", "alpha", "beta", "gate_m",
                          "max_size_error", "min_corner_markers", "corner_refinement",
                          "subpix_window"})
        vals: dict[str, float | int | str] = {}
        for key in ("stale_after_s", "coast_s", "gate_m", "subpix_window"):
            if key in tnode:
                vals[key] = tnode[key].as_float(positive=True)
        if "corner_refinement" in tnode:
            vals["corner_refinement"] = tnode["corner_refinement"].as_str(
                ("edge", "subpix", "none"))
        if "alpha" in tnode:
            vals["alpha"] = tnode["alpha"].as_float(min=0.01, max=1.0)
        if "beta" in tnode:
            vals["beta"] = tnode["beta"].as_float(min=0.0, max=1.9)
        if "max_size_error" in tnode:
            vals["max_size_error"] = tnode["max_size_error"].as_float(positive=True, max=1.0)
        if "min_corner_markers" in tnode:
            vals["min_corner_markers"] = tnode["min_corner_markers"].as_int(min=1)
        tracker = TrackerOptions(**vals)  # type: ignore[arg-type]
        if 4 - 2 * tracker.alpha - tracker.beta <= 0:
            raise tnode.error("alpha-beta filter unstable: need 4 - 2·alpha - beta > 0")

    if "table_frame" in root:
        table = path_of("table_frame")  # table_frame: null → none, solved live
        if table is not None and require_table_frame and not table.exists():
            raise root["table_frame"].error(
                f"no such file: {table} (write it with `hil calibrate arena IMAGE --arena "
                f"{root.file}`, or remove the key to solve the frame from the corner markers)")
    else:
        table = default_table if default_table is not None and default_table.exists() else None

    return Arena(dictionary, corner_size, corners, robots, path_of("camera"), table, tracker,
                 root.file)


def load_arena(path: str | Path, require_table_frame: bool = True) -> Arena:
    """Read an arena YAML file; every error is one line ``file:line: field: message``.

    The table frame is the file named by ``table_frame`` (an error if it is missing, unless
    ``require_table_frame`` is off), else ARENA.table.yaml beside the arena if it exists (where
    ``hil calibrate arena`` writes it), else none (``table_frame: null`` forces none).
    """
    p = Path(path)
    return arena_from_node(load_file(p), p.parent, default_table_frame_path(p),
                           require_table_frame)
