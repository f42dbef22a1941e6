"""Figures from stored results: frequency loci, the paper's figures, Campbell diagrams.

Every function takes a results DataFrame (as :func:`pipeline.load` returns it) and writes
PNG files; nothing here solves anything. Panels are inferred from the data: the x axis is
``speed``; every other parameter that varies across the stored designs splits the figure
into panels (the paper's (a)/(b) variants). Results of physical designs are drawn in Hz
against rpm, with the study's operating band shaded (:mod:`pipeline.plots.axes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
import pandas as pd

from pipeline.grid import load_study
from pipeline.metrics import cluster_labels
from pipeline.model.parameters import PARAMETER_NAMES
from pipeline.plots.axes import SpeedAxes, shade_operating, speed_axes
from pipeline.storage import load, results_dir

PLOTS_DIR = "_plots"
"""Figures go to results/<study>/_plots/ (ignored by Parquet readers)."""

SYMBOLS = {
    "n_blades": "n", "n_packets": "n_p", "speed": "γ", "hub_radius": "δ",
    "thickness_taper": "α", "width_taper": "β", "disc_stiffness": "β_D",
    "shroud_stiffness": "β_S", "disc_position": "ξ_D", "shroud_position": "ξ_S",
    "n_modes": "μ", "basis": "basis",
}


def panel_keys(frame: pd.DataFrame, x: str = "speed") -> list[str]:
    """Parameters other than ``x`` that vary across the stored designs."""
    return [p for p in PARAMETER_NAMES
            if p != x and not (x == "rpm" and p == "speed")  # γ follows rpm
            and p in frame.columns and frame[p].nunique() > 1]


def _label(keys: Sequence[str], values: Sequence[object]) -> str:
    return ", ".join(f"{SYMBOLS.get(k, k)} = {v:g}" if isinstance(v, (int, float, np.number))
                     else f"{SYMBOLS.get(k, k)} = {v}" for k, v in zip(keys, values, strict=True))


def set_frequencies(frame: pd.DataFrame, s: int, column: str = "frequencies"
                    ) -> npt.NDArray[np.float64]:
    """Set-s frequencies of every row, ascending, shape (rows, n_blades) (equal n);
    ``column`` is ``frequencies`` (ωT) or ``frequencies_hz``."""
    rows = [np.sort(np.asarray(f)[np.asarray(k) == s])
            for f, k in zip(frame[column], frame["sets"], strict=True)]
    return np.vstack(rows)


def draw_loci(ax: plt.Axes, frame: pd.DataFrame, s: int, x: str = "speed",
              axes: SpeedAxes | None = None) -> None:
    """Frequency loci of set ``s`` against ``x``; loci of one cluster share a colour.

    Clusters are taken at the middle x value with the stored tolerance, so a colour marks
    one "densely populated location" of the paper. ``axes`` (physical units) replaces
    ``x`` by rpm and the frequencies by Hz.
    """
    if axes is not None:
        x = axes.x
    frame = frame.sort_values(x)
    f = set_frequencies(frame, s, "frequencies" if axes is None else axes.frequencies)
    tol = float(frame["cluster_tolerance"].iloc[0])
    mid = f.shape[0] // 2
    labels = cluster_labels(f[mid:mid + 1], tol)[0]
    cmap = plt.get_cmap("tab10")
    xs = frame[x].to_numpy()
    for i in range(f.shape[1]):
        ax.plot(xs, f[:, i], color=cmap(int(labels[i]) % 10), lw=0.8)
    ax.set_xlabel(SYMBOLS.get(x, x) if axes is None else axes.x_label)
    ax.set_ylabel(f"ωT, set {s}" if axes is None else f"{axes.y_label}, set {s}")
    at = f"{SYMBOLS.get(x, x)} = {xs[mid]:g}" if axes is None else axes.value(xs[mid])
    ax.set_title(f"{int(labels.max()) + 1} clusters at {at}", fontsize=8)


def loci_figure(frame: pd.DataFrame, s: int, title: str, path: Path,
                operating: dict[str, object] | None = None) -> Path:
    """One panel per combination of the varying parameters; set ``s`` against speed (Hz
    against rpm for physical designs, ``operating`` band shaded)."""
    units = speed_axes(frame)
    keys = panel_keys(frame, units.x)
    groups = list(frame.groupby(keys, sort=True)) if keys else [((), frame)]
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.6), squeeze=False)
    for ax, (values, group) in zip(axes[0], groups, strict=True):
        vals = values if isinstance(values, tuple) else (values,)
        draw_loci(ax, group, s, axes=units if units.physical else None)
        if shade_operating(ax, operating, units) and ax is axes[0][0]:
            ax.legend(fontsize=6, loc="upper left")
        if keys:
            ax.set_title(_label(keys, vals) + "\n" + ax.get_title(), fontsize=8)
    fig.suptitle(title, fontsize=10, wrap=True)  # long parameter lists fit the width
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def crossings(
    speed: npt.NDArray[np.float64], freq: npt.NDArray[np.float64], order: int
) -> list[tuple[float, float]]:
    """Where a locus freq(speed) crosses the engine-order line order·speed.

    Parameters
    ----------
    speed : (S,) ascending; freq : (S,) one locus

    Returns
    -------
    list of (speed, frequency) crossing points, linearly interpolated
    """
    g = freq - order * speed
    out = [(float(speed[i]), float(freq[i])) for i in np.flatnonzero(g == 0)]
    for i in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0):
        t = g[i] / (g[i] - g[i + 1])
        sx = speed[i] + t * (speed[i + 1] - speed[i])
        out.append((float(sx), float(order * sx)))
    return sorted(out)


def campbell_figure(frame: pd.DataFrame, title: str, path: Path, orders: int = 8,
                    operating: dict[str, object] | None = None) -> Path:
    """Campbell diagram: stored frequencies against speed, engine orders k·γ, crossings
    (Hz against rpm and orders k·rpm/60 for physical designs, ``operating`` band
    shaded)."""
    axes = speed_axes(frame)
    frame = frame.sort_values(axes.x)
    speed = axes.speeds(frame)
    freq = np.vstack([np.asarray(f) for f in frame[axes.frequencies]])  # (S, stored)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.plot(speed, freq, color="0.35", lw=0.5)
    top = float(np.nanmax(freq)) * 1.05
    rate = speed * axes.per_order  # order-1 line: γ, or rev/s (Hz per order)
    for k in range(1, orders + 1):
        line = axes.order_line(speed, k)
        ax.plot(speed, line, ls="--", lw=0.8, color="tab:red", alpha=0.6)
        if line[-1] > 0:
            ax.annotate(f"{k}E", (speed[-1], min(line[-1], top)), fontsize=7)
        pts = [p for i in range(freq.shape[1]) for p in crossings(rate, freq[:, i], k)]
        if pts:
            xy = np.array(pts).T
            ax.plot(xy[0] / axes.per_order, xy[1], "o", ms=3, color="tab:red")
    if shade_operating(ax, operating, axes):
        ax.legend(fontsize=7, loc="upper left")
    ax.set_ylim(0, top)
    ax.set_xlabel(axes.x_label)
    ax.set_ylabel(axes.y_label)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def spectrum_figure(frame: pd.DataFrame, title: str, path: Path, count: int = 16) -> Path:
    """Lowest ``count`` frequencies of each stored design (Table 2 style, one speed)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    keys = panel_keys(frame, x="") or ["n_blades"]
    for _, row in frame.iterrows():
        f = np.sort(np.asarray(row["frequencies"]))[:count]
        ax.plot(np.arange(1, f.shape[0] + 1), f, "o-", ms=3,
                label=_label(keys, [row[k] for k in keys]))
    ax.set_xlabel("mode")
    ax.set_ylabel("ωT")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def study_figures(frame: pd.DataFrame, name: str, out_dir: Path,
                  operating: dict[str, object] | None = None) -> list[Path]:
    """All figures for a grid study's results; returns the files written. ``operating``
    (:attr:`pipeline.grid.study.Study.operating`) is shaded on the loci and Campbell
    diagrams."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    n_sets = int(max(max(k) for k in frame["sets"])) if len(frame) else 0
    if frame["speed"].nunique() > 1:
        for s in range(1, n_sets + 1):
            written.append(loci_figure(frame, s, f"{name}: set {s} frequency loci",
                                       out_dir / f"{name}-set{s}-loci.png", operating))
        keys = panel_keys(frame, speed_axes(frame).x)
        groups = list(frame.groupby(keys)) if keys else [((), frame)]
        for i, (values, group) in enumerate(groups):
            vals = values if isinstance(values, tuple) else (values,)
            suffix = f"-{i}" if keys else ""
            label = _label(keys, vals) if keys else ""
            written.append(campbell_figure(group, f"{name} Campbell diagram {label}",
                                           out_dir / f"{name}-campbell{suffix}.png",
                                           operating=operating))
    else:
        written.append(spectrum_figure(frame, f"{name}: lowest frequencies",
                                       out_dir / f"{name}-spectrum.png"))
    return written


def plot_study(target: str | Path, root: str | Path | None = None) -> list[Path]:
    """Figures of a grid study (its file, or a results directory) into ``_plots/``.

    A sub-directory starting with ``_`` is skipped by Parquet dataset readers, so
    ``pd.read_parquet(results)`` keeps working with the figures next to the data.
    Returns the files written.
    """
    target = Path(target)
    operating = None
    if target.suffix == ".toml":
        study = load_study(target)
        results, name = results_dir(study, root), study.name
        operating = None if study.operating is None else dict(study.operating)
    else:
        results, name = target, target.name
    frame = load(results)
    return study_figures(frame, name, results / PLOTS_DIR, operating)
