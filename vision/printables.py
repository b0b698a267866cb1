"""Printable sheets at true size: robot and corner markers, and the ChArUco calibration board.

Each sheet is written as a PDF (vector page, raster markers at the exact size) and a 300-dpi
PNG per page. Every page carries a 100 mm scale bar: print at 100 % ("actual size") and check it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from vision.synthetic import QUIET_ZONE_MODULES  # noqa: E402

MM_PER_INCH = 25.4
A4_MM = (210.0, 297.0)
PNG_DPI = 300


@dataclass(frozen=True)
class MarkerItem:
    marker_id: int
    size_m: float
    label: str


def _page(size_mm: tuple[float, float]) -> tuple[Figure, object]:
    fig = plt.figure(figsize=(size_mm[0] / MM_PER_INCH, size_mm[1] / MM_PER_INCH))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, size_mm[0])
    ax.set_ylim(size_mm[1], 0)  # y down, in mm from the top-left corner of the page
    ax.set_axis_off()
    return fig, ax


def _scale_bar(ax: object, x_mm: float, y_mm: float) -> None:
    ax.plot([x_mm, x_mm + 100], [y_mm, y_mm], color="black", lw=1.5)  # type: ignore[attr-defined]
    for x in (x_mm, x_mm + 100):
        ax.plot([x, x], [y_mm - 2, y_mm + 2], color="black", lw=1.0)  # type: ignore[attr-defined]
    ax.text(x_mm + 50, y_mm - 3, "100 mm at true size (print at 100 %)",  # type: ignore
            ha="center", va="bottom", fontsize=7)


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
                 page_mm: tuple[float, float] = A4_MM) -> list[Path]:
    """Markers laid out on pages, each with a white quiet zone and a label; returns files."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    modules = d.markerSize + 2
    margin, gap, label_mm = 12.0, 8.0, 6.0
    figs: list[Figure] = []
    fig, ax = _page(page_mm)
    x, y, row_h = margin, margin + 10, 0.0
    for item in items:
        side = item.size_m * 1000
        quiet = side * QUIET_ZONE_MODULES / modules
        cell = side + 2 * quiet
        if x + cell > page_mm[0] - margin:
            x, y, row_h = margin, y + row_h + gap, 0.0
        if y + cell + label_mm > page_mm[1] - margin:
            figs.append(fig)
            fig, ax = _page(page_mm)
            x, y, row_h = margin, margin + 10, 0.0
        img = cv2.aruco.generateImageMarker(d, item.marker_id, modules * 20)
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest",  # type: ignore
                  extent=(x + quiet, x + quiet + side, y + quiet + side, y + quiet))
        ax.add_patch(plt.Rectangle((x, y), cell, cell, fill=False, lw=0.2,  # type: ignore
                                   ec="0.6", ls=":"))
        ax.text(x + cell / 2, y + cell + 1, f"{item.label}  ({dictionary} id {item.marker_id}, "  # type: ignore
                f"{side:g} mm)", ha="center", va="top", fontsize=6)
        x += cell + gap
        row_h = max(row_h, cell + label_mm)
    figs.append(fig)
    for f in figs:
        _scale_bar(f.axes[0], margin, margin + 4)
    return _save(figs, Path(out))


def board_sheet(board: cv2.aruco.CharucoBoard, dictionary: str, out: str | Path) -> list[Path]:
    """The ChArUco board on one page sized to it (plus 20 mm margins)."""
    nx, ny = board.getChessboardSize()
    sq = board.getSquareLength() * 1000
    w, h = nx * sq, ny * sq
    margin = 20.0
    page = (w + 2 * margin, h + 2 * margin + 12)
    fig, ax = _page(page)
    img = board.generateImage((nx * 100, ny * 100), marginSize=0)
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest",  # type: ignore
              extent=(margin, margin + w, margin + 12 + h, margin + 12))
    ax.text(margin, page[1] - 6, f"ChArUco {nx}x{ny}, square {sq:g} mm, marker "  # type: ignore
            f"{board.getMarkerLength() * 1000:g} mm, {dictionary}"
            + (", legacy pattern" if board.getLegacyPattern() else ""), fontsize=7, va="center")
    _scale_bar(ax, margin, margin + 4)
    return _save([fig], Path(out))
