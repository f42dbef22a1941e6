"""Excitation figures of single designs: SAFE and interference (ZZENF) diagrams.

Both re-evaluate the designs they show (a few rows, with per-mode force factors and
nodal diameters, :func:`pipeline.evaluate.evaluate_frame`): stored results need not carry
``mode_forces``.

- SAFE diagram (Singh's "Safe diagram" for packeted rows): natural frequency against
  packet harmonic h = 0..⌊n_p/2⌋; engine order k excites harmonic h(k) ≡ ±k (mod n_p)
  at the frequency kγ, drawn there; mode markers are scaled by their largest force factor
  F_k, and (mode, order) pairs with F_k ≥ the threshold whose frequencies lie within the
  highlight band are ringed and labelled with their margin.
- Interference (ZZENF) diagram: natural frequency against blade-level nodal diameter
  0..⌊n/2⌋, with the zig-zag line of the engine orders (order k sits at nodal diameter
  k folded into 0..n/2, at frequency kγ).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.figure import Figure

from pipeline.evaluate import evaluate_frame
from pipeline.metrics import MetricOptions
from pipeline.model.excitation import excited_harmonic
from pipeline.model.parameters import PARAMETER_NAMES
from pipeline.model.units import QUANTITY_BY_NAME, hertz, registry
from pipeline.plots.labels import LabelPlacer, above, beside, corners

SYMBOLS = {
    "n_blades": "n", "n_packets": "n_p", "speed": "γ", "hub_radius": "δ",
    "thickness_taper": "α", "width_taper": "β", "disc_stiffness": "β_D",
    "shroud_stiffness": "β_S", "disc_position": "ξ_D", "shroud_position": "ξ_S",
    "n_modes": "μ", "basis": "basis",
}
"""The paper's symbols of the parameters, for labels."""

SHORT = {"n_blades": "n", "n_packets": "np", "speed": "g", "hub_radius": "d",
         "thickness_taper": "a", "width_taper": "b", "disc_stiffness": "kD",
         "shroud_stiffness": "kS", "disc_position": "xD", "shroud_position": "xS",
         "n_modes": "mu"}
"""Short parameter names for file names (``n90-np15-g6``)."""


PHYSICAL_SYMBOLS = {
    "blade_length": "l", "chord": "b₀", "thickness": "h₀", "youngs_modulus": "E",
    "density": "ρ", "disc_radius": "r", "rpm": "rpm", "disc_spring_rate": "k_D",
    "shroud_spring_rate": "k_S", "disc_spring_distance": "a_D", "shroud_spring_distance": "a_S",
}
"""Symbols of the physical inputs (:data:`pipeline.model.units.QUANTITIES`), for labels."""

PHYSICAL_SHORT = {
    "blade_length": "l", "chord": "b0", "thickness": "h0", "youngs_modulus": "E",
    "density": "rho", "disc_radius": "r", "rpm": "rpm", "disc_spring_rate": "kD",
    "shroud_spring_rate": "kS", "disc_spring_distance": "aD", "shroud_spring_distance": "aS",
}
"""Short names of the physical inputs for file names (``kS229.376kNpm-aS200mm``)."""

LABEL_BOX = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8}
"""Background of the order labels: readable over markers and grid lines."""


def value_text(name: str, value: object, digits: int = 4) -> str:
    """A parameter's value as labels show it: physical inputs with their unit, scaled to a
    readable prefix, to ``digits`` significant digits (``229.4 kN/m``, ``200 mm``,
    ``210 GPa``; rpm and densities as they are), dimensionless numbers ``:g``."""
    if not isinstance(value, (int, float, np.number)):
        return str(value)
    quantity = QUANTITY_BY_NAME.get(name)
    if quantity is None or not np.isfinite(value):
        return f"{value:g}"
    if quantity.unit in ("rpm", "kg/m^3"):
        return f"{value:g} {quantity.unit.replace('^3', '³')}"
    compact = registry().Quantity(float(value), quantity.unit).to_compact()
    return f"{compact:~.{digits}gP}"


def parameter_symbol(name: str) -> str:
    """The symbol labels show for a parameter: ``k_S``, ``β_S`` (the name if none)."""
    return PHYSICAL_SYMBOLS.get(name) or SYMBOLS.get(name, name)


def parameter_text(name: str, value: object) -> str:
    """``k_S = 229.4 kN/m``, ``ξ_S = 0.8``: a parameter and its value, for titles."""
    if name == "rpm" and isinstance(value, (int, float, np.number)):
        return f"{value:g} rpm"
    return f"{parameter_symbol(name)} = {value_text(name, value)}"


def wrap_parameters(text: str, width: int = 88) -> str:
    """``a = 1, b = 2, ...`` on lines of at most ``width`` characters, broken between
    parameters only (a title that fits the figure)."""
    lines: list[str] = []
    for part in text.split(", "):
        if lines and len(lines[-1]) + 2 + len(part) <= width:
            lines[-1] += ", " + part
        else:
            lines.append(part)
    return ",\n".join(lines)


def panel_tag(keys: Sequence[str], values: Sequence[object]) -> str:
    """A file-name fragment of parameter values: ``np12-kS20``; physical inputs with their
    unit (``kS229.376kNpm-aS200mm``)."""
    def tag(k: str, v: object) -> str:
        short = PHYSICAL_SHORT.get(k) or SHORT.get(k, k)
        if k in PHYSICAL_SHORT and k != "rpm":
            text = value_text(k, v, digits=6)  # file names: two designs, two names
            return short + text.replace(" ", "").replace("/", "p").replace("³", "3")
        return f"{short}{v:g}" if isinstance(v, (int, float, np.number)) else f"{short}{v}"

    return "-".join(tag(k, v) for k, v in zip(keys, values, strict=True))


def with_mode_forces(rows: pd.DataFrame, options: MetricOptions,
                     mode_shapes: bool = False) -> pd.DataFrame:
    """Design rows re-solved with per-mode force factors (``mode_forces``) and, with
    ``mode_shapes``, nodal diameters: a few rows, for the excitation figures."""
    params = rows[[c for c in PARAMETER_NAMES if c in rows.columns]].reset_index(drop=True)
    opts = replace(options, mode_forces=True)
    out = evaluate_frame(params, opts, mode_shapes=mode_shapes)
    if "time_scale_s" in rows.columns:  # physical rows: keep their SI columns, Hz again
        kept = rows.reset_index(drop=True)
        for c in kept.columns:
            if c not in out.columns:
                out[c] = kept[c]
        out["frequencies_hz"] = [None if not np.isfinite(t_s) else hertz(np.asarray(f), t_s)
                                 for f, t_s in zip(out["frequencies"], kept["time_scale_s"],
                                                   strict=True)]
    return out


FIGURE_DPI = 120
"""Resolution of the SAFE diagram, drawn and saved."""

CROSS_RADIUS, RING_RADIUS, DOT_RADIUS = 4.0, 7.2, 2.5
"""Half-widths (points) of the engine-order crosses (``s=40``: √40/2 and half the line),
the rings of excited pairs (``s=160``, ``lw=1.6``) and the stored orders' dots (``ms=4``),
which labels keep off."""

HIGHLIGHT_BAND = 0.05
"""Relative distance |f − kγ|/f below which an excited pair is highlighted."""

MAX_DESIGNS = 12
"""Studies with more designs get the figures of their governing designs only."""

MAX_ZIGZAG = 100_000
"""Engine orders drawn on an interference diagram at most (a speed near zero would
otherwise ask for top / γ of them: 10⁸ at γ = 1e-6)."""


def design_tag(row: pd.Series, keys: list[str]) -> str:
    """A file-name fragment naming the design: ``n90-np15-g6`` (+ varying parameters);
    physical designs by rpm instead of γ."""
    speed = "rpm" if "rpm" in row and _units(row)[0] != 1.0 else "speed"
    names = ["n_blades", "n_packets", speed, *[k for k in keys if k not in
                                               ("n_blades", "n_packets", "speed", "rpm")]]
    return panel_tag(names, [row[k] for k in names])


TITLE_KEYS = ("n_blades", "n_packets", "speed", "shroud_stiffness", "shroud_position",
              "thickness_taper", "width_taper", "hub_radius")
"""The parameters that titles name, in order."""

PHYSICAL_TITLE_KEYS = ("n_blades", "n_packets", "rpm", "shroud_spring_rate",
                       "shroud_spring_distance", "thickness_taper", "width_taper", "disc_radius")
"""The same for physical designs: the inputs in their units instead of the dimensionless
groups derived from them."""


def title_keys(physical: bool) -> tuple[str, ...]:
    """:data:`PHYSICAL_TITLE_KEYS` or :data:`TITLE_KEYS`."""
    return PHYSICAL_TITLE_KEYS if physical else TITLE_KEYS


def design_label(row: pd.Series, keys: Sequence[str] = ()) -> str:
    """Readable parameters of a design for titles: the title keys, then ``keys`` (the
    parameters that vary in its study) not among them."""
    names = [*title_keys(_units(row)[0] != 1.0), *keys]
    names = [k for i, k in enumerate(names) if k in row and k not in names[:i]]
    return wrap_parameters(", ".join(parameter_text(k, row[k]) for k in names))


def _units(row: pd.Series) -> tuple[float, str, str]:
    """(scale, frequency label, engine-order label): Hz for a physical design row (a
    finite ``time_scale_s``: f = ωT / (2πT), and kγ / (2πT) = k·rpm/60), else ωT."""
    t_s = row.get("time_scale_s", np.nan)
    if isinstance(t_s, (int, float)) and np.isfinite(t_s) and t_s > 0:
        return 1.0 / (2.0 * np.pi * float(t_s)), "frequency (Hz)", "k·rpm/60"
    return 1.0, "ωT (dimensionless frequency)", "kγ"


def safe_figure(row: pd.Series, options: MetricOptions, title: str, path: Path) -> Path:
    """SAFE diagram of one evaluated design row (with ``mode_forces``), in Hz for
    physical designs, saved to ``path`` (:func:`safe_diagram`)."""
    fig = safe_diagram(row, options, title)
    fig.savefig(path)  # at the figure's own dpi, at which its labels were measured
    plt.close(fig)
    return path


def safe_diagram(row: pd.Series, options: MetricOptions, title: str) -> Figure:
    """The figure of :func:`safe_figure`, laid out at :data:`FIGURE_DPI` and not saved."""
    scale, y_label, order_label = _units(row)
    f = np.asarray(row["frequencies"], dtype=float) * scale
    h = np.asarray(row["harmonics"], dtype=int)
    forces = np.array([list(x) for x in row["mode_forces"]], dtype=float)  # (S, K)
    orders = options.orders
    n_p = int(row["n_packets"])
    gamma = float(row["speed"]) * scale  # the order-1 line in the figure's units
    thr = options.excitation_threshold
    hk = excited_harmonic(orders, n_p)
    # drawn at the dpi it is saved at: text widths do not scale with the dpi (glyphs are
    # hinted to whole pixels), and the labels are placed by their measured boxes
    fig, ax = plt.subplots(figsize=(7.0, 5.6), dpi=FIGURE_DPI)
    best = np.nan_to_num(np.nanmax(np.where(forces >= 0, forces, 0.0), axis=1), nan=0.0)
    ax.scatter(h, f, s=6 + 80 * best, facecolor="tab:blue", edgecolor="none", alpha=0.55,
               label="modes (area ∝ largest F_k)")
    top = float(np.nanmax(f)) * 1.08
    here = orders * gamma <= top
    ax.scatter(hk[here], orders[here] * gamma, marker="x", s=40, color="tab:red",
               label=f"engine order {order_label} at h(k)")
    # excited near-coincidences: same harmonic, F_k ≥ threshold, |f − kγ|/f ≤ band
    first = True
    excited: list[tuple[float, int, float, float, float]] = []
    rings: list[tuple[float, float]] = []
    for j, k in enumerate(orders):
        if gamma <= 0:
            break
        sel = np.flatnonzero((h == hk[j]) & (forces[:, j] >= thr)
                             & (np.abs(f - k * gamma) <= HIGHLIGHT_BAND * f))
        if sel.size:
            ax.scatter(h[sel], f[sel], s=160, facecolor="none", edgecolor="tab:orange",
                       lw=1.6, label="excited within ±5 %" if first else None)
            first = False
            rings += zip(h[sel], f[sel], strict=True)
            i = sel[np.argmin(np.abs(f[sel] - k * gamma))]  # the closest, labelled
            excited.append((abs(f[i] - k * gamma) / f[i], int(k), h[i], f[i], forces[i, j]))
    margin = row.get("safe_margin", np.nan)
    governing = _governing(row, f.size) if gamma > 0 else None  # at rest: no excitation
    if governing is not None:  # the pair behind the SAFE margin, however far it is
        mode, k = governing
        ax.scatter(h[mode], f[mode], marker="D", s=90, facecolor="none", edgecolor="black",
                   lw=1.3, label=f"governing pair: {k}E, SAFE margin {100 * margin:.2f} %")
        rings.append((h[mode], f[mode]))
    ax.set_xticks(np.arange(n_p // 2 + 1))
    ax.set_xlim(-0.5, n_p // 2 + 0.5)
    ax.set_ylim(0, top)
    ax.set_xlabel("packet harmonic h (packet-level nodal diameter)")
    ax.set_ylabel(y_label)
    if np.isfinite(margin):
        verdict = f"SAFE margin {100 * margin:.2f} %"
    elif margin == np.inf:
        verdict = "no stored pair excited"
    else:
        verdict = "SAFE margin not known"
    ax.set_title(title + f"\n{verdict} (threshold F ≥ {thr:g})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
              frameon=False)
    fig.tight_layout()
    # the labels last, on the final axes, none over another (pipeline.plots.labels): the
    # excited pairs first, nearest the line first, above their rings (or beside them);
    # then the orders, beside their crosses; none over a cross or a ring
    crosses = list(zip(hk[here], orders[here] * gamma, strict=True))
    placer = LabelPlacer(ax)
    placer.avoid(crosses, CROSS_RADIUS)
    placer.avoid(rings, RING_RADIUS)
    for rel, k, hh, ff, force in sorted(excited):
        placer.place(f"{k}E: {100 * rel:.2f} %, F = {force:.2f}", (hh, ff),
                     above(14.0, 6, 11.0) + beside(14.0, 6, 11.0) + beside(40.0, 6, 11.0),
                     natural=3, fontsize=7, color="tab:orange",
                     bbox=LABEL_BOX)
    for k, cross in zip(orders[here], crosses, strict=True):
        placer.place(f"{k}E", cross, beside(9.0, 4, 11.0), natural=2, fontsize=7,
                     color="tab:red", bbox=LABEL_BOX)
    return fig


def _governing(row: pd.Series, n_stored: int) -> tuple[int, int] | None:
    """(stored mode, engine order) of the row's SAFE margin (``safe_mode``,
    ``safe_order``), or None when no pair is excited (or the row has no SAFE columns)."""
    mode, order = row.get("safe_mode", -1), row.get("safe_order", 0)
    if mode is None or order is None or pd.isna(mode) or pd.isna(order):
        return None
    if not (0 <= int(mode) < n_stored and int(order) > 0
            and np.isfinite(row.get("safe_margin", np.nan))):
        return None
    return int(mode), int(order)


def _in_band(group: pd.DataFrame, operating: Mapping[str, Any] | None) -> pd.DataFrame:
    """The designs of ``group`` inside the operating band (all when there is none, or
    none of them is inside)."""
    if not operating or operating.get("name") not in group.columns:
        return group
    low, high = operating["band"]
    speed = group[str(operating["name"])]
    inside = group[(speed >= low) & (speed <= high)]
    return inside if len(inside) else group


def zigzag(orders: npt.NDArray[np.int64], n_blades: int) -> npt.NDArray[np.int64]:
    """Blade-level nodal diameter of engine order k: k folded into 0..⌊n/2⌋."""
    k = np.mod(orders, n_blades)
    return np.minimum(k, n_blades - k)


def zzenf_figure(row: pd.Series, options: MetricOptions, title: str, path: Path) -> Path:
    """Interference (ZZENF) diagram of one evaluated design row (with mode shapes), in Hz
    for physical designs, saved to ``path`` (:func:`zzenf_diagram`)."""
    fig = zzenf_diagram(row, options, title)
    fig.savefig(path)  # at the figure's own dpi, at which its labels were measured
    plt.close(fig)
    return path


def zzenf_diagram(row: pd.Series, options: MetricOptions, title: str) -> Figure:
    """The figure of :func:`zzenf_figure`, laid out at :data:`FIGURE_DPI` and not saved."""
    scale, y_label, order_label = _units(row)
    f = np.asarray(row["frequencies"], dtype=float) * scale
    nd = np.asarray(row["mode_nodal_diameter"], dtype=int)
    forces = np.array([list(x) for x in row["mode_forces"]], dtype=float)
    n = int(row["n_blades"])
    gamma = float(row["speed"]) * scale  # the order-1 line in the figure's units
    thr = options.excitation_threshold
    top = float(np.nanmax(f)) * 1.08
    # the zig-zag up to the top of the figure, or MAX_ZIGZAG orders at a speed near zero
    k_max = int(min(np.ceil(top / gamma), MAX_ZIGZAG)) if gamma > 0 else 0
    k_all = np.arange(0, k_max + 1)
    fig, ax = plt.subplots(figsize=(7.0, 5.6), dpi=FIGURE_DPI)
    best = np.nan_to_num(np.nanmax(forces, axis=1), nan=0.0)
    ax.scatter(nd, f, s=6 + 80 * best, facecolor="tab:blue", edgecolor="none", alpha=0.55,
               label="modes at dominant nodal diameter (area ∝ largest F_k)")
    stored = options.orders[options.orders <= k_max]
    rings: list[tuple[float, float]] = []
    if k_max:
        ax.plot(zigzag(k_all, n), k_all * gamma, "-", color="tab:red", lw=1.0,
                label=f"engine orders {order_label} (zig-zag)")
        ax.plot(zigzag(stored, n), stored * gamma, "o", ms=4, color="tab:red",
                label="stored orders")
        first = True
        for j, k in enumerate(options.orders):
            sel = np.flatnonzero((forces[:, j] >= thr)
                                 & (np.abs(f - k * gamma) <= HIGHLIGHT_BAND * f))
            for i in sel:
                ax.scatter([nd[i]], [f[i]], s=160, facecolor="none", edgecolor="tab:orange",
                           lw=1.6, label="excited within ±5 %" if first else None)
                first = False
                rings.append((nd[i], f[i]))
    ax.set_xlim(-0.5, n // 2 + 0.5)
    ax.set_ylim(0, top)
    ax.set_xlabel("blade-level nodal diameter")
    ax.set_ylabel(y_label)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
              frameon=False)
    fig.tight_layout()
    # the order labels on the final axes, none over another (pipeline.plots.labels):
    # above-left of the point first, away from the rising line and clear of a ring
    dots = list(zip(zigzag(stored, n), stored * gamma, strict=True))
    placer = LabelPlacer(ax)
    placer.avoid(dots, DOT_RADIUS)
    placer.avoid(rings, RING_RADIUS)
    for k, dot in zip(stored, dots, strict=True):
        placer.place(f"{k}E", dot, corners(7.0, 4, 11.0), natural=4, fontsize=7,
                     color="tab:red", bbox=LABEL_BOX)
    return fig


def excitation_figures(frame: pd.DataFrame, options: MetricOptions, name: str,
                       out_dir: Path, keys: list[str],
                       operating: Mapping[str, Any] | None = None) -> list[Path]:
    """SAFE and ZZENF diagrams of every bending design (of the governing design of each
    panel group when there are more than :data:`MAX_DESIGNS`: the least ``safe_margin``
    inside the ``operating`` band when the study has one, as
    :attr:`pipeline.grid.study.Study.operating`, else over the whole sweep; of the
    :data:`MAX_DESIGNS` governing designs with the least margins when there are more
    panels than that, as when every design is its own panel in a sample). Stretch-coupled
    designs have no mode vectors, so no diagrams."""
    if "safe_margin" not in frame.columns or len(frame) == 0:
        return []
    if "coupling" in frame.columns:
        frame = frame[frame["coupling"] == "none"]
    if len(frame) > MAX_DESIGNS:
        groups = [g for _, g in frame.groupby(keys)] if keys else [frame]
        governing = [_in_band(g, operating)["safe_margin"] for g in groups]
        rows = pd.concat([g.loc[[m.idxmin()]] for g, m in zip(groups, governing, strict=True)
                          if m.notna().any()] or [frame.iloc[:0]])
        if len(rows) > MAX_DESIGNS:
            rows = rows.sort_values("safe_margin", kind="stable").head(MAX_DESIGNS)
    else:
        rows = frame
    if len(rows) == 0:
        return []
    evaluated = with_mode_forces(rows, options, mode_shapes=True)
    written = []
    for _, row in evaluated.iterrows():
        tag = design_tag(row, keys)
        label = design_label(row, keys)
        written.append(safe_figure(row, options, f"{name} SAFE diagram\n{label}",
                                   out_dir / f"{name}-safe-{tag}.png"))
        written.append(zzenf_figure(row, options, f"{name} interference diagram\n{label}",
                                    out_dir / f"{name}-zzenf-{tag}.png"))
    return written
