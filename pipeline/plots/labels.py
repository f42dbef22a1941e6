"""Labels that never overlap: each goes to the first of its candidate offsets where its
box stays inside the axes and meets no label placed before it and no marker it was told
to keep clear of.

The boxes are measured with the figure's renderer, so the figure must be laid out
(``fig.tight_layout()``) before the first label is placed, and saved at the dpi it was
created with (text widths do not scale with the dpi); the labels are then left out of any
later layout, which must not move them. Labels placed first get the best
positions, so place the most important ones first.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Annotation, Text
from matplotlib.transforms import Bbox

Offset = tuple[float, float, str]
"""(dx, dy) in points from the labelled point, and the horizontal alignment."""

PAD = 1.5
"""Margin kept around a label's text, points (the white box drawn behind it and air)."""


def beside(offset: float, rows: int, step: float) -> list[Offset]:
    """Right, then left of the point at ``offset`` points, then the same moved up and
    down by ``step`` points at a time, ``rows`` steps each way."""
    out: list[Offset] = [(offset, 0.0, "left"), (-offset, 0.0, "right")]
    for j in range(1, rows + 1):
        for dy in (j * step, -j * step):
            out += [(offset, dy, "left"), (-offset, dy, "right")]
    return out


def corners(offset: float, rows: int, step: float) -> list[Offset]:
    """Above-left of the point (``offset`` points each way), above-right, below-right,
    below-left, then the same farther out by ``step`` points at a time."""
    out: list[Offset] = []
    for j in range(rows + 1):
        d = offset + j * step
        out += [(-offset, d, "right"), (offset, d, "left"), (offset, -d, "left"),
                (-offset, -d, "right")]
    return out


def above(offset: float, rows: int, step: float) -> list[Offset]:
    """Centred ``offset`` points above the point (or leaning left or right, at the edges
    of the axes), then higher by ``step`` points at a time, then below."""
    heights = [offset + j * step for j in range(rows + 1)] + [-offset - j * step
                                                              for j in range(rows + 1)]
    return [(0.0, dy, ha) for dy in heights for ha in ("center", "left", "right")]


class LabelPlacer:
    """Places labels on ``ax`` one after the other without overlaps (module docstring).

    Parameters
    ----------
    ax : the laid-out axes
    """

    def __init__(self, ax: Axes):
        self.ax = ax
        self.figure: Any = ax.figure
        canvas = cast(FigureCanvasAgg, self.figure.canvas)  # the package draws with Agg
        self.renderer = canvas.get_renderer()
        self.bounds = ax.get_window_extent(self.renderer)
        self.boxes: list[Bbox] = []  # the placed labels
        self.markers: list[Bbox] = []  # the markers to keep clear of (avoid)

    def avoid(self, points: Sequence[tuple[float, float]], radius: float) -> None:
        """Keep labels off the markers at ``points`` (data units), squares of ``radius``
        points around each: a label's box is opaque and would hide them. Call before
        placing the labels."""
        size = radius * self.figure.dpi / 72.0
        for x, y in self.ax.transData.transform(np.asarray(points, dtype=float).reshape(-1, 2)):
            self.markers.append(Bbox([[x - size, y - size], [x + size, y + size]]))

    def place(self, text: str, xy: tuple[float, float], offsets: Sequence[Offset],
              natural: int = 1, **style: Any) -> Annotation:
        """Annotate ``xy`` (data units) with ``text`` at the first free offset; if none
        is free, at the one whose box overlaps the placed labels and leaves the axes least
        (by area), and among those overlaps the avoided markers least: a label goes over a
        marker rather than over another label. Leader lines are not counted as occupied,
        markers only those passed to :meth:`avoid`.

        A label at one of the ``offsets`` past the first ``natural`` ones (moved away to
        make room) gets a thin leader line to its point. ``style``: further keyword
        arguments of :meth:`matplotlib.axes.Axes.annotate` (``color`` is the line's too).
        """
        pad = PAD * self.figure.dpi / 72.0
        best: tuple[tuple[float, float], int] | None = None
        for at, offset in enumerate(offsets):
            label, box = self._try(text, xy, offset, pad, at >= natural, style)
            clash = self._clash(box)
            if clash == (0.0, 0.0):
                self.boxes.append(box)
                return label
            label.remove()
            if best is None or clash < best[0]:
                best = (clash, at)
        assert best is not None, "no candidate offsets"
        label, box = self._try(text, xy, offsets[best[1]], pad, best[1] >= natural, style)
        self.boxes.append(box)
        return label

    def _try(self, text: str, xy: tuple[float, float], offset: Offset, pad: float,
             leader: bool, style: dict[str, Any]) -> tuple[Annotation, Bbox]:
        dx, dy, ha = offset
        arrow = {"arrowstyle": "-", "lw": 0.6, "color": style.get("color", "0.3"),
                 "shrinkA": 0.0, "shrinkB": 3.0} if leader else None
        label = self.ax.annotate(text, xy, textcoords="offset points", xytext=(dx, dy),
                                 ha=ha, va="center", arrowprops=arrow, **style)
        label.set_in_layout(False)
        label.update_positions(self.renderer)  # where it will be drawn (else at 0, 0)
        # the text's own box (an Annotation's extent would include its leader line)
        return label, Text.get_window_extent(label, self.renderer).padded(pad)

    def _clash(self, box: Bbox) -> tuple[float, float]:
        """Areas of ``box`` outside the axes or over placed labels, and over the avoided
        markers ((0, 0): free)."""
        inside = Bbox.intersection(box, self.bounds)
        out = box.width * box.height - (inside.width * inside.height if inside else 0.0)
        return out + _overlap(box, self.boxes), _overlap(box, self.markers)


def _overlap(box: Bbox, others: Sequence[Bbox]) -> float:
    """Total area of ``box`` over the ``others``."""
    area = 0.0
    for other in others:
        common = Bbox.intersection(box, other)
        if common is not None:
            area += common.width * common.height
    return area
