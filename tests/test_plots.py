"""Every study's figures, drawn by ``hil run`` from a short run: each PNG is not blank, and every
panel of every figure has a title and axis labels with units in brackets.

The figures are caught as they are saved (a spy on ``Figure.savefig``), so the studies' plot code
needs no hook of its own."""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.image as mpimg  # noqa: E402
import pytest  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from hil.cli import main  # noqa: E402

EXP = Path(__file__).resolve().parent.parent / "experiments"
#: experiment file → simulated seconds (a few ticks of each run are enough to draw every figure)
SHORT = {
    "example_follow.yaml": 1.0,
    "p1_formation.yaml": 1.0,
    "p2_three_robots.yaml": 1.0,
    "p3_scara.yaml": 1.0,
    "p4_formation_linear.yaml": 20.0,
    "p4_leader_selection.yaml": 2.0,
    "p5_containment.yaml": 2.0,
}
UNITS = re.compile(r"\[[^\]]+\]")


@pytest.fixture(scope="module")
def drawn(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[tuple[Figure, Path]]]:
    """Every experiment run short through ``hil run``; the figures each one saved."""
    saved: dict[str, list[tuple[Figure, Path]]] = {}
    original = Figure.savefig
    current: list[tuple[Figure, Path]] = []

    def spy(self: Figure, fname: Any, *args: Any, **kwargs: Any) -> Any:
        current.append((self, Path(fname)))
        return original(self, fname, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Figure, "savefig", spy)
    try:
        for name, duration in SHORT.items():
            tmp = tmp_path_factory.mktemp(Path(name).stem)
            short = tmp / name
            shutil.copy(EXP / "p3_ff.npz", tmp)  # relative paths start at the short file's folder
            short.write_text(f"extends: {EXP / name}\nduration_s: {duration}\n")
            current.clear()
            main(["run", str(short), "--out", str(tmp / "out"), "--no-progress"])
            saved[name] = list(current)
    finally:
        mp.undo()
    return saved


def _panels(fig: Figure) -> list[Axes]:
    """The figure's data panels (colour bars and empty spare panels left out)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.axison
            and (ax.lines or ax.patches or ax.collections or ax.images)]


def _categorical(axis: Any) -> bool:
    """An axis of named categories (bars per controller): its tick labels are words."""
    texts = [t.get_text() for t in axis.get_ticklabels()]
    return bool(texts) and all(re.search(r"[A-Za-z]", t) and "$" not in t for t in texts)


def _xlabel(ax: Axes) -> str:
    """The axes' x label, or (shared x) the label of the panel that carries it."""
    if ax.get_xlabel():
        return str(ax.get_xlabel())
    for other in ax.get_shared_x_axes().get_siblings(ax):
        if other.get_xlabel():
            return str(other.get_xlabel())
    return ""


def _problems(fig: Figure) -> list[str]:
    found = []
    for ax in _panels(fig):
        where = f"panel {ax.get_title()!r}"
        if not ax.get_title().strip():
            found.append(f"a panel without a title (y: {ax.get_ylabel()!r})")
        if not _categorical(ax.xaxis) and not UNITS.search(_xlabel(ax)):
            found.append(f"{where}: x label {_xlabel(ax)!r} without [unit]")
        if not _categorical(ax.yaxis) and not UNITS.search(ax.get_ylabel()):
            found.append(f"{where}: y label {ax.get_ylabel()!r} without [unit]")
    return found


def _not_blank(fig: Figure, path: Path) -> list[str]:
    img = mpimg.imread(path)[..., :3]
    if float(img.var()) < 1e-3:
        return [f"{path.name}: almost uniform (variance {img.var():.2g})"]
    h, w = img.shape[:2]
    found = []
    for ax in _panels(fig):
        box = ax.get_position()  # figure fraction; the image's rows run top down
        rows = slice(int((1 - box.y1) * h) + 2, int((1 - box.y0) * h) - 2)
        cols = slice(int(box.x0 * w) + 2, int(box.x1 * w) - 2)
        inside = img[rows, cols]
        if inside.size == 0 or float((inside.min(axis=-1) < 0.9).mean()) < 1e-3:
            found.append(f"{path.name}: panel {ax.get_title()!r} is empty")
    return found


@pytest.mark.parametrize("name", list(SHORT))
def test_every_figure_is_drawn_titled_and_with_units(drawn, name):
    figures = drawn[name]
    assert figures, f"{name}: no figure saved"
    for fig, path in figures:
        assert path.suffix == ".png" and path.is_file(), path
        assert _panels(fig), f"{path.name}: no panel with data"
        assert _not_blank(fig, path) == []
        assert _problems(fig) == [], path.name


def test_the_checks_catch_an_untitled_blank_figure(tmp_path):
    """Negative control: a figure with no title, no units and nothing in its panel fails."""
    fig = Figure()
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], color="white")
    ax.set_xlabel("time")
    path = tmp_path / "blank.png"
    fig.savefig(path)
    assert len(_problems(fig)) == 3
    assert _not_blank(fig, path) != []
