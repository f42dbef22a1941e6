"""Figures from stored results: frequency loci, the paper's figures, Campbell diagrams.

Every function takes a results DataFrame (as :func:`pipeline.load` returns it) and writes
PNG files; nothing here solves anything. Panels are inferred from the data: the x axis is
``speed``; every other parameter that varies across the stored designs splits the figure
into panels (the paper's (a)/(b) variants). Results of physical designs are drawn in Hz
against rpm, with the study's operating band shaded (:mod:`pipeline.plots.axes`).
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from pipeline import objstore
from pipeline.errors import IncompleteResultsWarning, StudyError
from pipeline.grid import Study, load_study
from pipeline.metrics import MetricOptions, cluster_labels
from pipeline.model.parameters import PARAMETER_NAMES
from pipeline.model.units import COUNTERPARTS, PHYSICAL_NAMES
from pipeline.plots.axes import DIMENSIONLESS, SpeedAxes, shade_operating, speed_axes
from pipeline.plots.safe import (
    SYMBOLS,
    excitation_figures,
    panel_tag,
    parameter_text,
    plt,
    title_keys,
    with_mode_forces,
    wrap_parameters,
)
from pipeline.storage import is_remote, load, read_json, results_location

__all__ = ["SYMBOLS", "campbell_figure", "loci_figure", "plot_study", "plt", "study_figures"]

PLOTS_DIR = "_plots"
"""Figures go to results/<study>/_plots/ (ignored by Parquet readers)."""

DERIVED = frozenset({*COUNTERPARTS.values(), "slenderness"})
"""The dimensionless groups a physical design derives from its inputs (γ from rpm, β_S
from k_S and the section, ...)."""


def panel_keys(frame: pd.DataFrame, x: str = "speed") -> list[str]:
    """Parameters other than ``x`` that vary across the stored designs; for physical
    designs (``x`` = rpm) the physical inputs that vary instead of the groups they make
    vary (a thickness, not the β_S and slenderness it changes), leaving out the spring
    rates and distances and the disc radius that vary only because they were given as
    their constant dimensionless group (β_D = 2e6 by default is a k_D that follows the
    thickness): functions of the others, they would only lengthen the names."""
    def varies(name: str) -> bool:
        return name in frame.columns and frame[name].nunique() > 1

    if x != "rpm":
        return [p for p in PARAMETER_NAMES if p != x and varies(p)]
    model = [p for p in PARAMETER_NAMES if p not in DERIVED]
    physical = [q for q in PHYSICAL_NAMES if q != "rpm" and varies(q)
                and (q not in COUNTERPARTS or varies(COUNTERPARTS[q]))]
    return [p for p in model if varies(p)] + physical


def panel_groups(frame: pd.DataFrame, keys: list[str]) -> list[tuple[Any, pd.DataFrame]]:
    """The designs of each panel, panels in the order the study lists their values (the
    first design id first: variant (a) of a paper's figure is its first panel, as the
    study file lists it), not sorted by value."""
    if not keys:
        return [((), frame)]
    if "design_id" in frame:
        frame = frame.sort_values("design_id", kind="stable")
    return list(frame.groupby(keys, sort=False))


def _label(keys: Sequence[str], values: Sequence[object]) -> str:
    return ", ".join(parameter_text(k, v) for k, v in zip(keys, values, strict=True))


def set_frequencies(frame: pd.DataFrame, s: int, column: str = "frequencies"
                    ) -> npt.NDArray[np.float64]:
    """Set-s frequencies of every row, ascending, shape (rows, n_blades) (equal n);
    ``column`` is ``frequencies`` (ωT) or ``frequencies_hz``."""
    rows = [np.sort(np.asarray(f)[np.asarray(k) == s])
            for f, k in zip(frame[column], frame["sets"], strict=True)]
    return np.vstack(rows)


def draw_loci(ax: plt.Axes, frame: pd.DataFrame, s: int, x: str = "speed",
              axes: SpeedAxes | None = None, point: float | None = None) -> None:
    """Frequency loci of set ``s`` against ``x``; loci of one cluster share a colour.

    Clusters are taken with the stored tolerance at the operating ``point`` when it is one
    of the x values (it is marked already), else at the middle x value (dotted), so a
    colour marks one "densely populated location" of the paper. ``axes`` (physical units)
    replaces ``x`` by rpm and the frequencies by Hz.
    """
    if axes is not None:
        x = axes.x
    frame = frame.sort_values(x)
    f = set_frequencies(frame, s, "frequencies" if axes is None else axes.frequencies)
    tol = float(frame["cluster_tolerance"].iloc[0])
    xs = frame[x].to_numpy()
    on_point = point is not None and bool(np.isclose(xs, point).any())
    mid = int(np.argmin(np.abs(xs - point))) if on_point else f.shape[0] // 2
    labels = cluster_labels(f[mid:mid + 1], tol)[0]
    count = int(labels.max()) + 1
    cmap = plt.get_cmap("tab10" if count <= 10 else "tab20")  # no colour twice up to 20
    for i in range(f.shape[1]):
        ax.plot(xs, f[:, i], color=cmap(int(labels[i]) % cmap.N), lw=0.8)
    ax.set_xlabel(SYMBOLS.get(x, x) if axes is None else axes.x_label)
    ax.set_ylabel(f"{(axes or DIMENSIONLESS).y_label}, set {s}")
    at = f"{SYMBOLS.get(x, x)} = {xs[mid]:g}" if axes is None else axes.value(xs[mid])
    if on_point:
        where = f"the operating point, {at}"
    else:
        where = f"{at} (dotted)"
        ax.axvline(xs[mid], color="0.6", lw=0.8, ls=":")
    ax.set_title(f"colour = frequency cluster at {where}: {count} clusters", fontsize=8)


def loci_figure(frame: pd.DataFrame, s: int, title: str, path: Path,
                operating: dict[str, object] | None = None) -> Path:
    """One panel per combination of the varying parameters; set ``s`` against speed (Hz
    against rpm for physical designs, ``operating`` band shaded)."""
    units = speed_axes(frame)
    keys = panel_keys(frame, units.x)
    groups = panel_groups(frame, keys)
    cols = min(3, len(groups))
    rows = -(-len(groups) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.6 * rows + 0.6),
                             squeeze=False)
    for ax in axes.ravel()[len(groups):]:
        ax.set_visible(False)
    for ax, (values, group) in zip(axes.ravel(), groups, strict=False):
        vals = values if isinstance(values, tuple) else (values,)
        point = operating.get("point") if operating and operating.get("name") == units.x \
            else None
        draw_loci(ax, group, s, axes=units, point=point)  # type: ignore[arg-type]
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


CAMPBELL_BAND = 0.05
"""Half-width of the shaded band around each engine-order line, as a fraction of kγ."""


def campbell_figure(frame: pd.DataFrame, title: str, path: Path,
                    orders: int | tuple[int, ...] = 8,
                    operating: dict[str, object] | None = None,
                    options: MetricOptions | None = None) -> Path:
    """Campbell diagram: stored frequencies against speed and the engine orders.

    ωT against γ with the lines kγ, or for physical designs Hz against rpm with the lines
    k·rpm/60 (:func:`pipeline.plots.axes.speed_axes`). The lines carry a
    ±:data:`CAMPBELL_BAND` band; crossings of a locus with an order line are marked
    boldly when that order excites the mode there (F_k at or above the excitation
    threshold at one of the two neighbouring speeds, from the rows' ``mode_forces``,
    recomputed when absent) and faintly otherwise; the ``operating`` band
    (:attr:`pipeline.grid.study.Study.operating` form), when given, is shaded.
    """
    axes = speed_axes(frame)
    frame = frame.sort_values(axes.x)
    options = options or MetricOptions(resonance_orders=orders)
    if "mode_forces" not in frame.columns:
        frame = with_mode_forces(frame, options)
    speed = axes.speeds(frame)
    freq = np.vstack([np.asarray(f) for f in frame[axes.frequencies]])  # (S, stored)
    forces = np.stack([np.array([list(x) for x in f], dtype=float).reshape(freq.shape[1], -1)
                       for f in frame["mode_forces"]])  # (S, stored, K)
    excited = forces >= options.excitation_threshold
    known = np.isfinite(forces)  # stretch-coupled designs: no mode vectors, no F_k
    ks = options.orders
    fig, ax = plt.subplots(figsize=(7.4, 5.8))
    shade_operating(ax, operating, axes)
    ax.plot(speed, freq, color="0.35", lw=0.5)
    ax.plot([], [], color="0.35", lw=0.5, label="natural frequencies (stored sets)")
    top = float(np.nanmax(freq)) * 1.05
    rate = speed * axes.per_order  # order-1 line: γ, or rev/s (Hz per order)
    marked: dict[bool | None, bool] = {True: False, False: False, None: False}
    legend = {True: "excited crossing", False: "crossing, not excited",
              None: "crossing (excitation not known: stretch-coupled)"}
    order_name = "k·rpm/60" if axes.physical else "kγ"
    for j, k in enumerate(ks):
        line = axes.order_line(speed, int(k))
        if line[0] > top:
            continue
        ax.fill_between(speed, line * (1 - CAMPBELL_BAND), line * (1 + CAMPBELL_BAND),
                        color="tab:red", alpha=0.08, lw=0,
                        label=f"±{100 * CAMPBELL_BAND:g} % of {order_name}" if j == 0 else None)
        ax.plot(speed, line, ls="--", lw=0.8, color="tab:red", alpha=0.7,
                label=f"engine orders {order_name}" if j == 0 else None)
        end = int(np.searchsorted(line, top)) - 1
        if end >= 0 and line[end] > 0:
            near_top = line[end] > 0.95 * top  # below its line there, not over the frame
            ax.annotate(f"{k}E", (speed[end], line[end]), fontsize=7, color="tab:red",
                        textcoords="offset points", xytext=(2, -9 if near_top else 2))
        for i in range(freq.shape[1]):
            for sx, sf in crossings(rate, freq[:, i], int(k)):
                sx = sx / axes.per_order
                at = min(int(np.searchsorted(speed, sx)), speed.size - 1)
                near = [max(at - 1, 0), at]
                hit: bool | None = bool(excited[near, i, j].any())
                if not hit and not known[near, i, j].any():
                    hit = None
                label = None
                if not marked[hit]:
                    label = legend[hit]
                    marked[hit] = True
                # excited crossings over the others: a faint one drawn at the same point
                # must not hide that the mode is excited there
                ax.plot([sx], [sf], "o", label=label, ms=5 if hit else 3,
                        color="tab:red" if hit else "0.6", alpha=1.0 if hit else 0.5,
                        zorder=4 if hit else 3, mfc="none" if hit is None else None)
    ax.set_xlim(speed[0], speed[-1])
    ax.set_ylim(0, top)
    ax.set_xlabel(axes.x_label)
    ax.set_ylabel(axes.y_label)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
              frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


SPECTRUM_DESIGNS = 20
"""Designs drawn on a spectrum figure at most (spread over the study)."""


def spectrum_figure(frame: pd.DataFrame, title: str, path: Path, count: int = 16) -> Path:
    """Lowest ``count`` frequencies of each stored design (Table 2 style, one speed), in Hz
    for physical designs; at most :data:`SPECTRUM_DESIGNS` of them, spread over the study
    (the title says how many), the legend below the axes."""
    units = speed_axes(frame)
    shown = frame
    if len(frame) > SPECTRUM_DESIGNS:
        shown = frame.iloc[np.linspace(0, len(frame) - 1, SPECTRUM_DESIGNS).round().astype(int)]
        title += f" ({SPECTRUM_DESIGNS} of {len(frame)} designs)"
    keys = panel_keys(frame, x=units.x if units.physical else "") or ["n_blades"]
    colours = plt.get_cmap("tab10" if len(shown) <= 10 else "tab20")
    fig, ax = plt.subplots(figsize=(6.4, 4.4 + 0.16 * -(-len(shown) // 2)))
    for i, (_, row) in enumerate(shown.iterrows()):
        f = np.sort(np.asarray(row[units.frequencies], dtype=float))[:count]
        ax.plot(np.arange(1, f.shape[0] + 1), f, "o-", ms=3, color=colours(i % colours.N),
                label=_label(keys, [row[k] for k in keys]))
    ax.set_xlabel("mode")
    ax.set_ylabel(units.y_label)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
              frameon=False)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _constant_label(frame: pd.DataFrame, skip: set[str]) -> str:
    """The title parameters (:data:`pipeline.plots.safe.TITLE_KEYS`) that are one value in
    ``frame``, readably: ``n = 48, n_p = 8, δ = 4``."""
    keys = [k for k in title_keys(speed_axes(frame).physical)
            if k in frame.columns and k not in skip and frame[k].nunique() == 1]
    return _label(keys, [frame[k].iloc[0] for k in keys])


def study_figures(frame: pd.DataFrame, name: str, out_dir: Path,
                  operating: dict[str, object] | None = None,
                  options: MetricOptions | None = None) -> list[Path]:
    """All figures for a grid study's results; returns the files written. ``operating``
    (:attr:`pipeline.grid.study.Study.operating`) is shaded on the loci and Campbell
    diagrams, and the SAFE and interference diagrams are drawn inside it."""
    options = options or MetricOptions()
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    n_sets = int(max(max(k) for k in frame["sets"])) if len(frame) else 0
    x = speed_axes(frame).x
    keys = panel_keys(frame, x)
    groups = panel_groups(frame, keys)
    # panels swept in speed (a sample or a zip varies the speed with other parameters:
    # every panel one point, no loci to draw)
    swept = [(values, group) for values, group in groups if group[x].nunique() > 1]
    if swept:
        loci_frame = pd.concat([group for _, group in swept])
        for s in range(1, n_sets + 1):
            written.append(loci_figure(loci_frame, s, f"{name}: set {s} frequency loci",
                                       out_dir / f"{name}-set{s}-loci.png", operating))
        for values, group in swept:
            vals = values if isinstance(values, tuple) else (values,)
            # the panel's own values, then the parameters the whole diagram shares
            label = wrap_parameters(", ".join(part for part in (
                _label(keys, vals) if keys else "",
                _constant_label(group, {"speed", "rpm", *keys})) if part))
            suffix = "-" + panel_tag(keys, vals) if keys else ""
            written.append(campbell_figure(group, f"{name} Campbell diagram\n{label}",
                                           out_dir / f"{name}-campbell{suffix}.png",
                                           operating=operating, options=options))
    else:
        written.append(spectrum_figure(frame, f"{name}: lowest frequencies",
                                       out_dir / f"{name}-spectrum.png"))
    if n_sets:
        written.extend(excitation_figures(frame, options, name, out_dir, keys, operating))
    return written


def publish(results: Path | str, draw: Callable[[Path], list[Path]]) -> list[Path | str]:
    """Run ``draw(folder)`` for the figures of ``results`` and return what it wrote.

    Local results: ``folder`` is ``<results>/_plots``. Object-store results
    (``s3://...``): the figures are drawn into a temporary directory and each is stored as
    ``<results>/_plots/<file>`` with one PUT (:func:`pipeline.objstore.upload`); their URLs
    are returned. Either way the figures an earlier plot drew there and this one did not
    (those of a governing design that has since changed, say) are removed, so that
    ``_plots`` holds one consistent set.
    """
    if not is_remote(results):
        folder = Path(results) / PLOTS_DIR
        files = list(draw(folder))
        drawn = {f.resolve() for f in files}
        for old in folder.glob("*.png"):
            if old.resolve() not in drawn:
                old.unlink(missing_ok=True)
        return list(files)  # list[Path | str]
    with tempfile.TemporaryDirectory(prefix="pipeline-plots-") as tmp:
        files = draw(Path(tmp))
        urls = [objstore.upload(f, f"{results}/{PLOTS_DIR}/{f.name}") for f in files]
    objstore.remove_others(f"{results}/{PLOTS_DIR}", urls, ".png")
    return list(urls)


def recorded_study(manifest: dict[str, object]) -> Study | None:
    """The study file that results were run from (``study_file`` of their manifest), when it
    is still there and still defines them (the same ``definition_hash``); else None.

    Its ``[operating]`` table is not part of the results (not hashed: it only draws the
    figures), so plotting a results directory reads it from there.
    """
    path = manifest.get("study_file")
    if not isinstance(path, str) or not path.endswith(".toml") or not Path(path).is_file():
        return None
    try:
        study = load_study(Path(path))
    except (StudyError, OSError):
        return None
    return study if study.definition_hash == manifest.get("definition_hash") else None


def plot_study(target: str | Path, root: str | Path | None = None) -> list[Path | str]:
    """Figures of a grid study (its file, a results directory or an object-store results
    prefix ``s3://.../<study>``) into ``_plots/`` (:func:`publish`).

    From a results directory, the operating band (``[operating]``) and the metric options
    come from the study file its manifest records (:func:`recorded_study`); when that file
    is gone or now defines other results, the figures have no band and the options are
    the manifest's.

    A sub-directory starting with ``_`` is skipped by Parquet dataset readers, so
    ``pd.read_parquet(results)`` keeps working with the figures next to the data.
    Returns the files (or object URLs) written.
    """
    operating = None
    options = None
    results: Path | str
    expected: object = None
    if not is_remote(target) and Path(target).suffix == ".toml":
        study = load_study(Path(target))
        results, name = results_location(study, root), study.name
        operating = None if study.operating is None else dict(study.operating)
        options = study.options
        expected = study.n_designs
    else:
        if is_remote(target):
            results = str(target).rstrip("/")
            name = results.rsplit("/", 1)[-1]
            manifest = objstore.read_json(f"{results}/_study.json") or {}
        else:
            results = Path(target)
            name = results.name
            manifest = read_json(results / "_study.json") or {}
        recorded = recorded_study(manifest)
        if recorded is not None:
            operating = None if recorded.operating is None else dict(recorded.operating)
            options = recorded.options
        else:
            store = manifest.get("definition", {}).get("store", {})
            keys = ("n_sets", "cluster_tolerance", "resonance_orders", "excitation_threshold")
            options = MetricOptions(**{k: store[k] for k in keys if k in store})
        expected = manifest.get("n_designs")
    frame = load(results)
    if isinstance(expected, int) and len(frame) < expected:
        warnings.warn(f"{results} holds {len(frame)} of the study's {expected} designs (a run "
                      "not finished, or a chunk file deleted): the figures show those only; "
                      "run the study again to complete it", IncompleteResultsWarning,
                      stacklevel=2)
    return publish(results, lambda out: study_figures(frame, name, out, operating, options))
