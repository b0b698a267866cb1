"""Printable sheets at true size: robot and corner markers, and the ChArUco calibration board.

Each sheet is a PDF on a chosen paper size (A4, A3, Letter or WIDTHxHEIGHT in mm) whose markers
and board squares are vector rectangles at their exact size (no raster, so no resampling by the
printer driver), plus a 300-dpi PNG per page as a preview. Every page carries its physical sizes
in words and a 100 mm scale bar: print at 100 % ("actual size", not "fit to page") and check it.
Boards can be inverted (white on black) for ``detectInvertedMarker``. A board or marker that does
not fit the paper (inside 10 mm printer margins) is an error naming both sizes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from vision.synthetic import QUIET_ZONE_MODULES  # noqa: E402

MM_PER_INCH = 25.4
PAPERS = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "A5": (148.0, 210.0),
          "LETTER": (215.9, 279.4), "LEGAL": (215.9, 355.6)}
A4_MM = PAPERS["A4"]
PNG_DPI = 300
PRINT_MARGIN_MM = 10.0  # printers cannot print to the edge
HEADER_MM = 14.0  # scale bar and the line of sizes above the content


def parse_paper(text: str) -> tuple[str, tuple[float, float]]:
    """(name, (width, height) mm) of ``A4``, ``A3``, ``A5``, ``Letter``, ``Legal`` or ``WxH``
    [mm]; ValueError otherwise."""
    key = text.strip().upper()
    if key in PAPERS:
        return text.strip(), PAPERS[key]
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*[xX×]\s*(\d+(?:\.\d+)?)(?:\s*mm)?", text.strip())
    if m is None or float(m.group(1)) <= 0 or float(m.group(2)) <= 0:
        raise ValueError(f"paper '{text}' is not one of A4, A3, A5, Letter, Legal or "
                         "WIDTHxHEIGHT in mm (e.g. 300x200)")
    w, h = float(m.group(1)), float(m.group(2))
    return f"{w:g}x{h:g} mm", (w, h)


@dataclass(frozen=True)
class MarkerItem:
    marker_id: int
    size_m: float
    label: str


def _page(size_mm: tuple[float, float]) -> tuple[Figure, Axes]:
    fig = plt.figure(figsize=(size_mm[0] / MM_PER_INCH, size_mm[1] / MM_PER_INCH))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, size_mm[0])
    ax.set_ylim(size_mm[1], 0)  # y down, in mm from the top-left corner of the page
    ax.set_axis_off()
    return fig, ax


def _cells(ax: Axes, ink: np.ndarray, x_mm: float, y_mm: float, cell_mm: float,
           colour: str) -> None:
    """Vector rectangles for the true cells of ``ink`` (rows top down), each row's runs merged,
    the grid's top-left at (x, y) [mm]."""
    rects = []
    for r, row in enumerate(np.asarray(ink, dtype=bool)):
        padded = np.concatenate([[False], row, [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            rects.append(Rectangle((x_mm + a * cell_mm, y_mm + r * cell_mm),
                                   (b - a) * cell_mm, cell_mm))
    if rects:
        ax.add_collection(PatchCollection(rects, facecolor=colour, edgecolor="none",
                                          linewidth=0, antialiased=False))


def _marker_bits(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    """The marker's cells, border included, True where black (one entry per module)."""
    n = dictionary.markerSize + 2
    return np.asarray(cv2.aruco.generateImageMarker(dictionary, marker_id, n)) < 128


def _header(ax: Axes, x_mm: float, y_mm: float, text: str) -> None:
    """A 100 mm scale bar at (x, y) with the sheet's sizes in words under it."""
    ax.plot([x_mm, x_mm + 100], [y_mm, y_mm], color="black", lw=1.5)
    for x in (x_mm, x_mm + 100):
        ax.plot([x, x], [y_mm - 2, y_mm + 2], color="black", lw=1.0)
    ax.text(x_mm + 50, y_mm - 3, "100 mm at true size (print at 100 %, not 'fit to page')",
            ha="center", va="bottom", fontsize=7)
    ax.text(x_mm, y_mm + 4, text, ha="left", va="top", fontsize=7)


def _save(figs: list[Figure], out: Path) -> list[Path]:
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.with_suffix("")
    written = [stem.with_suffix(".pdf")]
    with PdfPages(written[0]) as pdf:
        for fig in figs:
            pdf.savefig(fig)
    for k, fig in enumerate(figs):
        png = stem.with_suffix(".png") if len(figs) == 1 else \
            stem.parent / f"{stem.name}-{k + 1}.png"
        fig.savefig(png, dpi=PNG_DPI)
        written.append(png)
        plt.close(fig)
    return written


def marker_sheet(dictionary: str, items: list[MarkerItem], out: str | Path,
                 page_mm: tuple[float, float] = A4_MM, paper: str = "A4") -> list[Path]:
    """Markers laid out on pages, each with a white quiet zone and a label; returns files.

    Raises ValueError when a marker (with its quiet zone) does not fit the paper."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    modules = d.markerSize + 2
    margin, gap, label_mm = PRINT_MARGIN_MM, 8.0, 6.0
    top = margin + HEADER_MM
    figs: list[Figure] = []
    fig, ax = _page(page_mm)
    x, y, row_h = margin, top, 0.0
    for item in items:
        side = item.size_m * 1000
        quiet = side * QUIET_ZONE_MODULES / modules
        cell = side + 2 * quiet
        if cell > page_mm[0] - 2 * margin or cell + label_mm > page_mm[1] - top - margin:
            raise ValueError(f"marker {item.marker_id} of {side:g} mm ({cell:g} mm with its "
                             f"quiet zone) does not fit on {paper} ({page_mm[0]:g} x "
                             f"{page_mm[1]:g} mm) with {margin:g} mm margins")
        if x + cell > page_mm[0] - margin:
            x, y, row_h = margin, y + row_h + gap, 0.0
        if y + cell + label_mm > page_mm[1] - margin:
            figs.append(fig)
            fig, ax = _page(page_mm)
            x, y, row_h = margin, top, 0.0
        _cells(ax, _marker_bits(d, item.marker_id), x + quiet, y + quiet, side / modules,
               "black")
        ax.add_patch(Rectangle((x, y), cell, cell, fill=False, lw=0.2, ec="0.6", ls=":"))
        ax.text(x + cell / 2, y + cell + 1, f"{item.label}  ({dictionary} id {item.marker_id}, "
                f"{side:g} mm)", ha="center", va="top", fontsize=6)
        x += cell + gap
        row_h = max(row_h, cell + label_mm)
    figs.append(fig)
    sizes = sorted({it.size_m * 1000 for it in items})
    for f in figs:
        _header(f.axes[0], margin, margin + 4,
                f"{dictionary} markers, black square {', '.join(f'{s:g}' for s in sizes)} mm "
                f"(quiet zone {QUIET_ZONE_MODULES:g} module); paper {paper} "
                f"{page_mm[0]:g} x {page_mm[1]:g} mm")
    return _save(figs, Path(out))


def board_sheet(board: cv2.aruco.CharucoBoard, dictionary: str, out: str | Path,
                page_mm: tuple[float, float] = A4_MM, paper: str = "A4",
                inverted: bool = False) -> list[Path]:
    """The ChArUco board centred on one page of ``paper`` (turned landscape if it fits only so);
    ``inverted``: white on black. Raises ValueError when the board does not fit."""
    nx, ny = board.getChessboardSize()
    sq = board.getSquareLength() * 1000
    w, h = nx * sq, ny * sq
    margin = PRINT_MARGIN_MM
    need = (w + 2 * margin, h + 2 * margin + HEADER_MM)
    page = page_mm
    if need[0] > page[0] or need[1] > page[1]:
        page = (page_mm[1], page_mm[0])  # landscape
        if need[0] > page[0] or need[1] > page[1]:
            raise ValueError(f"board {w:g} x {h:g} mm ({need[0]:g} x {need[1]:g} mm with "
                             f"margins and the scale bar) does not fit on {paper} "
                             f"({page_mm[0]:g} x {page_mm[1]:g} mm, either way round); choose "
                             "a larger --paper or a smaller --square-m")
    fig, ax = _page(page)
    x0 = (page[0] - w) / 2
    y0 = margin + HEADER_MM + (page[1] - need[1]) / 2
    ink = "white" if inverted else "black"
    if inverted:
        ax.add_patch(Rectangle((x0, y0), w, h, facecolor="black", edgecolor="none", lw=0))
    # chessboard: which squares are black, read off OpenCV's own rendering of the board
    px = 20
    img = board.generateImage((nx * px, ny * px), marginSize=0)
    black = np.asarray(img)[1::px, 1::px][:ny, :nx] < 128
    _cells(ax, black, x0, y0, sq, ink)
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    modules = d.markerSize + 2
    ml = board.getMarkerLength() * 1000
    for corners, mid in zip(board.getObjPoints(), np.asarray(board.getIds()).reshape(-1),
                            strict=True):
        tl = np.asarray(corners).reshape(-1, 3)[0] * 1000  # board frame: x right, y down
        _cells(ax, _marker_bits(d, int(mid)), x0 + tl[0], y0 + tl[1], ml / modules, ink)
    _header(ax, x0, margin + 4,
            f"ChArUco {nx}x{ny}, square {sq:g} mm, marker {ml:g} mm, {dictionary}"
            + (", legacy pattern" if board.getLegacyPattern() else "")
            + (", inverted (white on black)" if inverted else "")
            + f"; board {w:g} x {h:g} mm on {paper} {page[0]:g} x {page[1]:g} mm")
    return _save([fig], Path(out))
