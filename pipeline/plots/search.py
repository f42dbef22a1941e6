"""Figures of a search, drawn from its Parquet rows (no optuna storage needed).

``python -m pipeline plot SEARCH.toml`` writes into ``results/<name>/_plots/`` (a
``_``-prefixed folder, so that ``pd.read_parquet("results/<name>")`` still reads only the
trial rows):

- ``<name>-history.png``: every objective against the trial number, feasible / infeasible
  / penalised trials marked, failed trials as ticks, best-so-far line;
- ``<name>-importance.png``: parameter importances per objective (optuna's PED-ANOVA
  evaluator on an in-memory copy of the trials);
- ``<name>-slices.png``: the first objective against each searched parameter;
- ``<name>-pareto.png`` (several objectives): the first two objectives, the feasible
  Pareto front highlighted;
- ``<name>-best-set{s}-loci.png``, ``<name>-best-campbell.png``, ``<name>-best-margin.png``:
  the best design (one objective) or the front's best design by the first objective,
  re-solved over a speed sweep: its frequency loci per set, its Campbell diagram with the
  engine orders 1..K (:mod:`pipeline.plots.grid`), and its resonance margin against speed with
  the operating range shaded.
"""

from __future__ import annotations

import textwrap
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import objstore
from pipeline.errors import IncompleteResultsWarning, StorageError
from pipeline.metrics import orders_label
from pipeline.model.units import QUANTITY_BY_NAME
from pipeline.plots.axes import DIMENSIONLESS, PHYSICAL, shade_operating
from pipeline.plots.grid import campbell_figure, loci_figure, plt, publish
from pipeline.plots.safe import parameter_symbol
from pipeline.search import SearchStudy, stored_trials
from pipeline.search.file import load_search
from pipeline.search.space import design_row
from pipeline.search.storage import MANIFEST as SEARCH_MANIFEST
from pipeline.search.summary import best_rows, pareto_mask
from pipeline.storage import is_remote, read_json, results_location


def search_figures(search: SearchStudy, directory: Path | str) -> list[Path | str]:
    """Draw every figure of a search from the rows in ``directory`` (a local directory or
    an object-store prefix) into its ``_plots/`` (:func:`pipeline.plots.grid.publish`);
    returns the files (or object URLs).

    Raises
    ------
    pipeline.storage.StorageError
        When no trial is stored yet.
    """
    frame = stored_trials(directory, verified=True)
    if frame.empty:
        raise StorageError(f"no trials stored in {directory}: run the search first "
                           f"(python -m pipeline search {search.source})")
    frame = frame.sort_values("trial").reset_index(drop=True)
    return publish(directory, lambda out: _draw(search, frame, out))


def _draw(search: SearchStudy, frame: pd.DataFrame, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    name = search.name
    written = [history_figure(search, frame, out / f"{name}-history.png")]
    if not _good(frame).any():  # nothing to rank, slice or draw the best of
        warnings.warn(f"none of the {len(frame)} stored trials of {name} completed (failed "
                      "or penalised): only the history is drawn", IncompleteResultsWarning,
                      stacklevel=2)
        return written
    imp = importance_figure(search, frame, out / f"{name}-importance.png")
    if imp is not None:
        written.append(imp)
    written.append(slices_figure(search, frame, out / f"{name}-slices.png"))
    if len(search.objectives) > 1:
        written.append(pareto_figure(search, frame, out / f"{name}-pareto.png"))
    best = best_rows(search, frame)
    if not best.empty:
        written.extend(best_design_figures(search, best.iloc[0], out))
    return written


def _good(frame: pd.DataFrame) -> pd.Series:
    return ((frame["trial_state"] == "COMPLETE") & ~frame["penalised"].astype(bool))


def history_figure(search: SearchStudy, frame: pd.DataFrame, path: Path) -> Path:
    """Objective values against trial number with the best-so-far line."""
    k = len(search.objectives)
    fig, axes = plt.subplots(k, 1, figsize=(7.0, 3.0 * k), squeeze=False, sharex=True)
    good = _good(frame)
    none_good = not good.any()
    feasible = good & frame["feasible"].astype(bool)
    failed = frame["trial_state"] == "FAIL"
    pen = frame["penalised"].astype(bool)
    for ax, o in zip(axes[:, 0], search.objectives, strict=True):
        col = f"objective_{o.name}"
        y = pd.to_numeric(frame[col], errors="coerce")
        x = frame["trial"].to_numpy()
        if feasible.any():
            ax.plot(x[feasible], y[feasible], "o", ms=3, color="tab:blue", label="feasible")
        if (good & ~feasible).any():
            ax.plot(x[good & ~feasible], y[good & ~feasible], "o", ms=3, color="0.7",
                    label="infeasible")
        if pen.any():
            ax.plot(x[pen], y[pen], "x", ms=4, color="tab:red", label="penalised")
        if feasible.any():
            vals = np.where(feasible, y.to_numpy(dtype=float), np.nan)
            filled = np.where(np.isnan(vals), -np.inf if o.direction == "maximize" else np.inf,
                              vals)
            best = (np.maximum.accumulate(filled) if o.direction == "maximize"
                    else np.minimum.accumulate(filled))
            best = np.where(np.isfinite(best), best, np.nan)
            ax.step(x, best, where="post", color="tab:orange", lw=1.2, label="best so far")
        if none_good:
            ax.set_ylim(0.0, 1.0)  # no values: the failures in a row of their own
        if failed.any():
            lo = 0.3 if none_good else ax.get_ylim()[0]
            ax.plot(x[failed], np.full(int(failed.sum()), lo), "|", ms=8, color="k",
                    label=f"failed ({int(failed.sum())})")
        if none_good:  # no value to show: say so rather than draw an empty scale
            ax.set_yticks([])
            ax.text(0.5, 0.6, "no trial completed (the reasons: fail_reason column)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=9)
        ax.set_ylabel(f"{o.name}\n({o.direction})", fontsize=8)
        ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("trial")
    fig.suptitle(f"{search.name}: optimisation history ({len(frame)} trials)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def memory_study(search: SearchStudy, frame: pd.DataFrame) -> Any:
    """An in-memory optuna study holding the complete, non-penalised trials of ``frame``."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(directions=search.directions)  # type: ignore[arg-type]
    dists = search.distributions
    trials = []
    for _, row in frame[_good(frame)].iterrows():
        params = {n: _py(row[n]) for n in dists}
        values = [float(row[f"objective_{o.name}"]) for o in search.objectives]
        cons = {c.name: float(row[f"constraint_{c.name}"]) for c in search.constraints}
        try:
            trials.append(optuna.trial.create_trial(
                params=params, distributions=dists, values=values,
                constraints=cons or None))
        except ValueError:
            continue
    study.add_trials(trials)
    return study


def _target(i: int) -> Callable[[Any], float]:
    """Importance target: the i-th objective value of a trial."""

    def value(trial: Any) -> float:
        return float(trial.values[i])

    return value


def _py(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def importance_figure(search: SearchStudy, frame: pd.DataFrame, path: Path) -> Path | None:
    """Bar charts of parameter importances per objective (None if too few trials)."""
    import optuna

    if len(search.space) < 1:
        return None
    study = memory_study(search, frame)
    if len(study.trials) < 4:
        return None
    results: list[tuple[str, dict[str, float]]] = []
    for i, o in enumerate(search.objectives):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                target = _target(i) if len(search.objectives) > 1 else None
                imp = optuna.importance.get_param_importances(
                    study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
                    target=target)
        except (ValueError, RuntimeError, ZeroDivisionError):
            continue
        results.append((o.name, dict(imp)))
    if not results:
        return None
    fig, axes = plt.subplots(1, len(results), figsize=(4.5 * len(results), 1.8 + 0.4 *
                                                       max(len(search.space), 2)),
                             squeeze=False)
    for ax, (name, imp) in zip(axes[0], results, strict=True):
        keys = list(imp)[::-1]
        ax.barh(range(len(keys)), [imp[k] for k in keys], color="tab:blue")
        ax.set_yticks(range(len(keys)))
        ax.set_yticklabels([_parameter_label(k) for k in keys], fontsize=8)
        ax.set_xlabel("importance (PED-ANOVA)")
        ax.set_title(name, fontsize=9)
    fig.suptitle(f"{search.name}: parameter importances", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _parameter_label(name: str) -> str:
    """``shroud_stiffness (β_S)``; a physical input with its unit, ``shroud_spring_rate
    (k_S, N/m)``."""
    quantity = QUANTITY_BY_NAME.get(name)
    unit = "" if quantity is None else f", {quantity.unit}"
    return f"{name} ({parameter_symbol(name)}{unit})"


def slices_figure(search: SearchStudy, frame: pd.DataFrame, path: Path) -> Path:
    """The first objective against each searched parameter, coloured by trial number."""
    o = search.objectives[0]
    good = frame[_good(frame)]
    n = len(search.space)
    cols = min(n, 3)
    rows = -(-n // cols)
    # constrained layout: tick labels and axis labels of neighbouring panels never meet
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols + 0.8, 3.2 * rows + 0.4),
                             squeeze=False, layout="constrained")
    y = pd.to_numeric(good[f"objective_{o.name}"], errors="coerce").to_numpy()
    for ax, p in zip(axes.flat, search.space, strict=False):
        values = good[p.name].to_numpy()
        if p.kind == "categorical":
            labels = list(p.choices)
            x = np.array([labels.index(_py(v)) if _py(v) in labels else -1 for v in values])
            ax.set_xticks(range(len(labels)))
            ax.set_xticklabels([str(v) for v in labels], fontsize=7)
        else:
            x = values.astype(float)
            if p.log:
                ax.set_xscale("log")
        sc = ax.scatter(x, y, c=good["trial"].to_numpy(), s=8, cmap="viridis")
        ax.set_xlabel(_parameter_label(p.name), fontsize=8)
        ax.set_ylabel(o.name, fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if len(good):
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="trial", shrink=0.8)
    fig.suptitle(f"{search.name}: {o.name} against each parameter", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def pareto_figure(search: SearchStudy, frame: pd.DataFrame, path: Path) -> Path:
    """First two objectives; the feasible Pareto front in colour."""
    o0, o1 = search.objectives[0], search.objectives[1]
    c0, c1 = f"objective_{o0.name}", f"objective_{o1.name}"
    good = frame[_good(frame)]
    feas = good[good["feasible"].astype(bool)]
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    infeas = good[~good["feasible"].astype(bool)]
    if len(infeas):
        ax.plot(infeas[c0], infeas[c1], "x", ms=4, color="0.75", label="infeasible")
    if len(feas):
        ax.plot(feas[c0], feas[c1], "o", ms=3, color="0.5", label="feasible")
        mask = pareto_mask(feas[[c0, c1]].to_numpy(dtype=float),
                           [o0.direction == "maximize", o1.direction == "maximize"])
        front = feas[mask].sort_values(c0)
        ax.plot(front[c0], front[c1], "o-", ms=5, color="tab:red",
                label=f"Pareto front ({len(front)})")
    ax.set_xlabel(f"{o0.name} ({o0.direction})")
    ax.set_ylabel(f"{o1.name} ({o1.direction})")
    ax.legend(fontsize=8)
    ax.set_title(f"{search.name}: Pareto front", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def sweep_speeds(search: SearchStudy, speed: float) -> np.ndarray:
    """Speeds for the best design's loci: 0 to 1.5x the top operating speed, 41 points
    plus the operating speeds themselves."""
    top = max(search.speeds) if search.speeds is not None else speed
    top = max(1.5 * top, 1.0)
    extra = np.asarray(search.speeds if search.speeds is not None else [speed], dtype=float)
    return np.unique(np.concatenate([np.linspace(0.0, top, 41), extra]))


def best_design_figures(search: SearchStudy, row: pd.Series, out: Path) -> list[Path]:
    """Loci, Campbell diagram and margin-vs-speed of one stored design."""
    from pipeline.evaluate import evaluate_frame

    params = {p.name: _py(row[p.name]) for p in search.space}
    design = design_row(search.fixed, params, search.derive)
    speeds = sweep_speeds(search, float(row[search.speed_name]))
    frame = pd.DataFrame([{**design, search.speed_name: s} for s in speeds])
    result = evaluate_frame(frame, search.options, method=search.method,
                            quadrature_order=search.quadrature_order)
    name = search.name
    trial = int(row["trial"])
    label = textwrap.fill(", ".join(f"{k}={_short(v)}" for k, v in params.items()), 80)
    written = []
    band: dict[str, object] | None = None if search.speeds is None else {
        "name": search.speed_name, "point": None,
        "band": (min(search.speeds), max(search.speeds))}
    for s in range(1, search.options.n_sets + 1):
        written.append(loci_figure(result, s, f"{name} best (trial {trial}): set {s}\n{label}",
                                   out / f"{name}-best-set{s}-loci.png", operating=band))
    written.append(campbell_figure(result, f"{name} best (trial {trial})\n{label}",
                                   out / f"{name}-best-campbell.png",
                                   orders=search.options.resonance_orders, operating=band,
                                   options=search.options))
    written.append(margin_figure(search, result, trial, label,
                                 out / f"{name}-best-margin.png"))
    return written


def margin_figure(search: SearchStudy, result: pd.DataFrame, trial: int, label: str,
                  path: Path) -> Path:
    """SAFE margin (the excited pairs) and the conservative resonance margin (every pair)
    of one design against speed, operating range shaded."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    x = result[search.speed_name].to_numpy(dtype=float)
    y = result["resonance_margin"].to_numpy(dtype=float)
    shown = y
    if "safe_margin" in result:
        safe = result["safe_margin"].to_numpy(dtype=float)  # +inf: nothing excited, not drawn
        shown = np.where(np.isfinite(safe), safe, np.nan)
        thr = search.options.excitation_threshold
        ax.plot(x, shown, "-", color="tab:red", lw=1.4,
                label=f"SAFE margin (pairs with F_k ≥ {thr:g})")
    ax.plot(x, y, "--", color="tab:blue", lw=1.0, label="resonance margin (every pair)")
    units = PHYSICAL if search.speed_name == "rpm" else DIMENSIONLESS
    if search.speeds is not None:
        band = {"name": units.x, "band": (min(search.speeds), max(search.speeds))}
        shade_operating(ax, band, units)
        at = np.isin(x, np.asarray(search.speeds))
        ax.plot(x[at], shown[at], "o", ms=4, color="k", label="the search's operating speeds")
    # the margin is 1 at standstill and large at low speed: scale to where it is small
    # (the curves leave through the top there), keeping the operating range in view
    running = np.concatenate([shown[x > 0], y[x > 0]])
    running = running[np.isfinite(running)]
    if running.size:
        top = float(np.percentile(running, 90))
        if search.speeds is not None:
            inside = shown[np.isin(x, np.asarray(search.speeds))]
            inside = inside[np.isfinite(inside)]
            top = max(top, 1.5 * float(inside.max())) if inside.size else top
        if top > 0:
            ax.set_ylim(0, 1.15 * top)
    ax.legend(fontsize=7)
    ax.set_xlabel(units.x_label)
    ax.set_ylabel(f"margin |f − kΩ| / f (orders {orders_label(search.options.resonance_orders)})")
    ax.set_title(f"{search.name} best (trial {trial})\n{label}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _short(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


__all__: Sequence[str] = ("best_design_figures", "history_figure", "importance_figure",
                          "margin_figure", "memory_study", "pareto_figure", "search_figures",
                          "slices_figure", "sweep_speeds")


def plot_search(study: Any, root: str | Path | None = None) -> list[Path | str]:
    """Figures of a search into ``<results>/<name>/_plots/``; returns the files written
    (object URLs for object-store results).

    ``study`` is a :class:`SearchStudy`, a search-file path, a search's results directory
    or its object-store prefix (``s3://.../<name>``; the manifest names the search file).
    """
    search = _as_search(study)
    directory: Path | str = results_location(search, root)
    if is_remote(study):
        directory = str(study).rstrip("/")
    elif isinstance(study, (str, Path)) and Path(study).is_dir():
        directory = Path(study).absolute()
    return search_figures(search, directory)


def _as_search(study: Any) -> SearchStudy:
    if isinstance(study, SearchStudy):
        return study
    if is_remote(study):
        found = objstore.read_json(f"{str(study).rstrip('/')}/{SEARCH_MANIFEST}")
        if found is None or "study_file" not in found:
            raise StorageError(f"{study} holds no search results (no {SEARCH_MANIFEST})")
        return load_search(found["study_file"])
    p = Path(study)
    if p.is_dir():
        manifest = read_json(p / SEARCH_MANIFEST, "search")
        if manifest is None or "study_file" not in manifest:
            raise StorageError(f"{p} is not a search results directory (no {SEARCH_MANIFEST})")
        return load_search(manifest["study_file"])
    return load_search(p)
