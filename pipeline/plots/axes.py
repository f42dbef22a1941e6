"""Which units a figure is drawn in: Hz against rpm for physical results, ωT against γ
otherwise, and the shaded operating band.

:func:`speed_axes` looks at a results frame: when every row is a physical design (a
``time_scale_s`` and ``frequencies_hz`` for each, :mod:`pipeline.model.units`) the x
axis is ``rpm`` and frequencies are in Hz, and an engine order k is the line
f = k · rpm / 60; otherwise the x axis is γ = ΩT, frequencies are ωT and the order-k line
is k γ. The figure functions of :mod:`pipeline.plots.grid` take the returned
:class:`SpeedAxes` and never look at the units themselves.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from pipeline._arrays import FloatArray


@dataclass(frozen=True)
class SpeedAxes:
    """Columns, labels and the engine-order slope of one kind of figure.

    Attributes
    ----------
    x : speed column, ``"speed"`` (γ) or ``"rpm"``
    frequencies : frequency list column, ``"frequencies"`` (ωT) or ``"frequencies_hz"``
    x_label, y_label : axis labels with units
    per_order : slope of the order-1 line: frequency per unit of x (1 for ωT against γ,
        1/60 Hz per rpm)
    """

    x: str
    frequencies: str
    x_label: str
    y_label: str
    per_order: float

    @property
    def physical(self) -> bool:
        return self.x == "rpm"

    def speeds(self, frame: pd.DataFrame) -> FloatArray:
        """The x values of every row, shape (rows,)."""
        return frame[self.x].to_numpy(dtype=float)

    def order_line(self, x: FloatArray, order: int) -> FloatArray:
        """The engine-order line: k γ, or k · rpm / 60 in Hz."""
        return order * self.per_order * np.asarray(x, dtype=float)

    def value(self, x: float) -> str:
        """An x value for titles: ``γ = 5`` or ``3000 rpm``."""
        return f"{x:g} rpm" if self.physical else f"γ = {x:g}"


DIMENSIONLESS = SpeedAxes("speed", "frequencies", "γ = ΩT (dimensionless speed)",
                          "ωT (dimensionless frequency)", 1.0)
PHYSICAL = SpeedAxes("rpm", "frequencies_hz", "rotor speed (rpm)", "frequency (Hz)",
                     1.0 / 60.0)


def speed_axes(frame: pd.DataFrame) -> SpeedAxes:
    """:data:`PHYSICAL` when every row of ``frame`` is a physical design, else
    :data:`DIMENSIONLESS`."""
    needed = ("rpm", "time_scale_s", "frequencies_hz")
    if len(frame) and all(c in frame.columns for c in needed) \
            and bool(frame["time_scale_s"].notna().all()) \
            and all(f is not None for f in frame["frequencies_hz"]):
        return PHYSICAL
    return DIMENSIONLESS


def shade_operating(ax: Any, operating: Mapping[str, Any] | None, axes: SpeedAxes) -> bool:
    """Shade the operating band and mark the operating point on ``ax`` when they are
    given in the figure's x units (``operating`` as :attr:`Study.operating`: ``name``,
    ``band`` = (low, high), ``point`` or ``None``). Returns whether anything was drawn."""
    if not operating or operating.get("name") != axes.x:
        return False
    low, high = operating["band"]
    point = operating.get("point")
    unit = " rpm" if axes.physical else ""
    # black and grey: the colours of the figures are the clusters' and the orders'
    if high > low:
        ax.axvspan(low, high, color="0.5", alpha=0.16, lw=0,
                   label=f"operating band {low:g}-{high:g}{unit}")
    if point is not None:
        ax.axvline(point, color="k", lw=1.0, ls="-.",
                   label=f"operating point {point:g}{unit}")
    return True
