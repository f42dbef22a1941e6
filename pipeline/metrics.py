"""Per-design metrics of a spectrum: sets, frequency clusters, resonance margin, stability.

Every function is pure and vectorised over designs: the work loops over groups of equal
spectrum length (:meth:`pipeline.model.bending.Spectra.rectangular`) and over sets, never
over designs.

Conventions
-----------
Set
    The family label of :attr:`pipeline.model.bending.Spectra.set` (1-based): set ``s`` holds
    the ``n_blades`` frequencies of the family of the s-th single-blade mode. Sets are
    taken by label, not by rank, so overlapping sets are still measured family by family;
    each set is sorted ascending before it is measured.
Scale of a set
    ``mean(|f|)`` over the set (equal to the plain mean when every frequency is positive,
    which is the normal case). Gaps are divided by this scale; a set whose frequencies
    are all zero uses scale 1.
Cluster
    A maximal run of consecutive (sorted) frequencies of one set whose gaps are all
    ``<= tolerance * scale``; a gap ``> tolerance * scale`` starts a new cluster.
Unstable modes
    A mode with ω² < 0 has a negative (signed-sqrt) frequency. Set and cluster metrics use
    the signed values as they are (the set minimum is then negative); the resonance margin
    only considers frequencies ``f > 0``; ``n_unstable`` counts ω² < 0 over the whole
    spectrum.
Missing sets
    A design with fewer than ``n_sets`` sets (``n_modes < n_sets``) gets, for each missing
    set: NaN for ``min``, ``max``, ``width``, ``cluster_gap_min``, ``cluster_spread_max``
    and ``cluster_inner_gap_max``; False for ``overlaps_next`` and ``cluster_law``; 0 for
    ``clusters``; empty lists for ``cluster_centres`` and ``cluster_widths``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa

from pipeline._arrays import BoolArray, FloatArray, IntArray
from pipeline.errors import DesignError
from pipeline.model.excitation import FORCE_TOLERANCE, GROUP_TOLERANCE, force_factors
from pipeline.model.kernels import cluster_rows, excited_scan, nearest_orders
from pipeline.model.parameters import DesignBatch
from pipeline.model.spectra import Spectra

DEFAULT_CLUSTER_TOLERANCE = 0.01
"""Relative gap (fraction of the set's mean frequency) that separates clusters.

Chosen by experiment (``tests/test_metrics.py``, tier "paper law"): with the default
enriched basis, set 1 has exactly n/n_p + 1 clusters for every tolerance in
(0.00825, 0.0139) over n = 48 (n_p = 6, 8, 12) and n = 24 (n_p = 4, 6), δ ∈ {0, 4},
γ ∈ {0, 1, 2.5, 5} at the paper's typical β_D, β_S, ξ_D, ξ_S; 0.01 sits inside that
window, a factor ≈ 1.2 above its lower and ≈ 1.4 below its upper edge.
"""

SET_METRICS: tuple[str, ...] = (
    "min", "max", "width", "overlaps_next", "clusters", "cluster_law", "cluster_gap_min",
    "cluster_spread_max", "cluster_inner_gap_max", "cluster_centres", "cluster_widths",
)
"""Per-set metric suffixes, in column order (column ``set{s}_{suffix}``)."""

LIST_SET_METRICS: tuple[str, ...] = ("cluster_centres", "cluster_widths")
"""Per-set metrics that are lists (one entry per cluster)."""


def _check_tolerance(tolerance: object, name: str = "cluster_tolerance") -> float:
    allowed = "a finite number with 0 < value < 1"
    if isinstance(tolerance, bool) or not isinstance(tolerance, numbers.Real):
        raise DesignError(name, tolerance, allowed)
    value = float(tolerance)
    if not (math.isfinite(value) and 0.0 < value < 1.0):
        raise DesignError(name, tolerance, allowed)
    return value


def _check_positive_int(value: object, name: str) -> int:
    allowed = "an integer >= 1"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise DesignError(name, value, allowed)
    return int(value)


DEFAULT_EXCITATION_THRESHOLD = 0.1
"""F_k at or above which a mode group counts as excited by engine order k (SAFE margin)."""

MAX_ORDER = 1000
"""The highest engine order a margin looks at (K or a listed order): far above any
nozzle-passing order, and the per-design work and memory grow with the orders."""
ORDERS_ALLOWED = (f"an integer K from 1 to {MAX_ORDER} (orders 1..K) or a non-empty list "
                  f"of distinct integers from 1 to {MAX_ORDER}")


def check_orders(value: object, name: str = "resonance_orders") -> int | tuple[int, ...]:
    """``resonance_orders``: K (meaning 1..K) or an explicit list, returned as a tuple.

    Raises
    ------
    DesignError
        Naming ``name`` and the value.
    """
    if isinstance(value, (list, tuple, np.ndarray)):
        items = list(value)
        if not items or any(isinstance(v, (bool, np.bool_))
                            or not isinstance(v, numbers.Integral)
                            or not 1 <= int(v) <= MAX_ORDER
                            for v in items):
            raise DesignError(name, value, ORDERS_ALLOWED)
        orders = tuple(int(v) for v in items)
        if len(set(orders)) != len(orders):
            raise DesignError(name, value, ORDERS_ALLOWED + " (an order is repeated)")
        return tuple(sorted(orders))
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) \
            or not 1 <= int(value) <= MAX_ORDER:
        raise DesignError(name, value, ORDERS_ALLOWED)
    return int(value)


def engine_orders(orders: int | tuple[int, ...]) -> IntArray:
    """The engine orders of a ``resonance_orders`` value, ascending, shape (K,)."""
    value = check_orders(orders)
    if isinstance(value, tuple):
        return np.asarray(value, dtype=np.int64)
    return np.arange(1, value + 1, dtype=np.int64)


def orders_label(orders: int | tuple[int, ...]) -> str:
    """Short text of the engine orders: ``1..8`` or ``1, 2, 92, 184``."""
    value = check_orders(orders)
    if isinstance(value, int):
        return f"1..{value}"
    return ", ".join(str(k) for k in value)


def _check_threshold(value: object) -> float:
    allowed = "a finite number with 0 <= value <= 1"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DesignError("excitation_threshold", value, allowed)
    out = float(value)
    if not (math.isfinite(out) and 0.0 <= out <= 1.0):
        raise DesignError("excitation_threshold", value, allowed)
    return out


@dataclass(frozen=True)
class MetricOptions:
    """What to store and measure per design.

    Attributes
    ----------
    n_sets : int
        Sets of raw frequencies stored (``frequencies`` column) and measured (``set{s}_*``
        columns for s = 1..n_sets); also the frequencies the resonance margin looks at.
    cluster_tolerance : float
        Relative gap, as a fraction of the set's mean frequency, above which two
        consecutive frequencies of a set belong to different clusters; 0 < value < 1.
    resonance_orders : int or tuple of int
        Engine orders of the resonance and SAFE margins: K means k = 1..K; a tuple lists
        them (e.g. nozzle-passing orders), stored sorted.
    excitation_threshold : float
        F_k at or above which a mode group counts as excited (``safe_*`` columns),
        0 <= value <= 1; 0 makes the SAFE margin the conservative one.
    mode_forces : bool
        Also store, per stored mode, F_k for every engine order (``mode_forces``).

    Raises
    ------
    pipeline.model.parameters.DesignError
        (a ValueError) naming the field and the value, on construction.
    """

    n_sets: int = 3
    cluster_tolerance: float = DEFAULT_CLUSTER_TOLERANCE
    resonance_orders: int | tuple[int, ...] = 8
    excitation_threshold: float = DEFAULT_EXCITATION_THRESHOLD
    mode_forces: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_sets", _check_positive_int(self.n_sets, "n_sets"))
        object.__setattr__(self, "cluster_tolerance", _check_tolerance(self.cluster_tolerance))
        object.__setattr__(self, "resonance_orders", check_orders(self.resonance_orders))
        object.__setattr__(self, "excitation_threshold",
                           _check_threshold(self.excitation_threshold))
        if not isinstance(self.mode_forces, (bool, np.bool_)):
            raise DesignError("mode_forces", self.mode_forces, "true or false")
        object.__setattr__(self, "mode_forces", bool(self.mode_forces))

    @property
    def orders(self) -> IntArray:
        """The engine orders, ascending, shape (K,)."""
        return engine_orders(self.resonance_orders)


# --------------------------------------------------------------------------- clustering


def _scaled_gaps(values: FloatArray) -> FloatArray:
    """Gaps between consecutive values over the set scale mean(|f|), shape (..., c-1)."""
    scale = np.mean(np.abs(values), axis=-1, keepdims=True)
    scale = np.where(scale > 0.0, scale, 1.0)
    return np.diff(values, axis=-1) / scale


def cluster_labels(frequency: npt.ArrayLike, tolerance: float) -> IntArray:
    """0-based cluster index of every frequency of sorted sets.

    A new cluster starts wherever the gap between consecutive frequencies exceeds
    ``tolerance * mean(|f|)`` of the set (the set mean for positive frequencies).

    Parameters
    ----------
    frequency : (b, n) or (n,)
        One set per row, sorted ascending along the last axis.
    tolerance : float
        Relative gap, 0 < tolerance < 1.

    Returns
    -------
    labels : (b, n) or (n,) int64
        Non-decreasing along the last axis, starting at 0; the cluster count of a row is
        ``labels[..., -1] + 1``.

    Raises
    ------
    ValueError
        If a row is not sorted ascending, or the tolerance is out of range.
    """
    tol = _check_tolerance(tolerance, "tolerance")
    values = np.asarray(frequency, dtype=np.float64)
    if values.ndim == 0:
        raise ValueError("frequency must have at least one dimension (the set)")
    if values.shape[-1] == 0:
        return np.zeros(values.shape, dtype=np.int64)
    gaps = _scaled_gaps(values)
    if np.any(gaps < 0.0):
        raise ValueError("frequency must be sorted ascending along the last axis")
    labels = np.zeros(values.shape, dtype=np.int64)
    np.cumsum(gaps > tol, axis=-1, out=labels[..., 1:])
    return labels


# --------------------------------------------------------------------------- set metrics


def _blocks(counts: IntArray) -> Iterator[tuple[int, IntArray | slice]]:
    """Rows grouped by equal count: (count, rows), rows a slice when all are equal."""
    first = int(counts[0]) if counts.size else 0
    if np.all(counts == first):
        yield first, slice(None)
        return
    for c in np.unique(counts):
        yield int(c), np.flatnonzero(counts == c)


def set_metrics(
    frequency: npt.ArrayLike, set_label: npt.ArrayLike, n_sets: int, tolerance: float,
    blades_per_packet: npt.ArrayLike,
) -> dict[str, np.ndarray]:
    """Per-set range, overlap and cluster metrics of b spectra of equal length N.

    Parameters
    ----------
    frequency : (b, N) float
        Signed frequencies of each design (any order; each set is sorted here).
    set_label : (b, N) int
        1-based set (family) of each frequency.
    n_sets : int
        Measure sets 1..n_sets.
    tolerance : float
        Relative cluster gap, 0 < tolerance < 1 (see :func:`cluster_labels`).
    blades_per_packet : (b,) int
        m = n / n_p, for the paper's law "clusters == m + 1".

    Returns
    -------
    dict mapping ``f"set{s}_{suffix}"`` (suffixes :data:`SET_METRICS`) to
        (b,) arrays: ``min``, ``max``, ``width``, ``cluster_gap_min``,
        ``cluster_spread_max``, ``cluster_inner_gap_max`` float64; ``overlaps_next``,
        ``cluster_law`` bool; ``clusters`` int64;
        (b, W_s) float64 arrays, NaN-padded, for ``cluster_centres`` and
        ``cluster_widths``: row i holds its ``clusters[i]`` entries first (ascending),
        W_s = the largest size of set s over the rows.

    Notes
    -----
    ``overlaps_next`` is ``max(set s) > min(set s+1)`` over the full spectrum (so it looks
    at set n_sets + 1 too); False when set s or s+1 is absent. Missing sets are filled as
    described in the module docstring.
    """
    tol = _check_tolerance(tolerance, "tolerance")
    n_sets = _check_positive_int(n_sets, "n_sets")
    f = np.asarray(frequency, dtype=np.float64)
    labels = np.asarray(set_label)
    m = np.asarray(blades_per_packet, dtype=np.int64).reshape(-1)
    if f.ndim != 2 or labels.shape != f.shape or m.shape[0] != f.shape[0]:
        raise ValueError(f"shapes must be frequency (b, N), set_label (b, N), "
                         f"blades_per_packet (b,); got {f.shape}, {labels.shape}, {m.shape}")
    # common case: every row has the same labels, in non-decreasing order (no set overlaps
    # another), and its frequencies ascend: set s is then the same column range of every
    # row, already sorted
    return _set_metrics(f, labels, n_sets, tol, m, _uniform_sorted_sets(f, labels))


def _set_metrics(f: FloatArray, labels: np.ndarray, n_sets: int, tol: float, m: IntArray,
                 same: np.ndarray | None) -> dict[str, np.ndarray]:
    """:func:`set_metrics` of checked arrays, ``same`` from :func:`_uniform_sorted_sets`."""
    b = f.shape[0]
    out: dict[str, np.ndarray] = {}
    for s in range(1, n_sets + 1):
        if same is not None:
            _one_set_columns(out, f, same, s, tol, m)
            continue
        in_set = labels == s
        counts = in_set.sum(axis=1)
        lo = np.full(b, np.nan)
        hi = np.full(b, np.nan)
        n_clusters = np.zeros(b, dtype=np.int64)
        gap_min = np.full(b, np.nan)
        spread_max = np.full(b, np.nan)
        inner_gap_max = np.full(b, np.nan)
        width_pad = int(counts.max()) if b else 0
        centres = np.full((b, width_pad), np.nan)
        widths = np.full((b, width_pad), np.nan)
        for c, rows in _blocks(counts):
            if c == 0:
                continue
            values = np.sort(f[rows][in_set[rows]].reshape(-1, c), axis=1)
            cl = cluster_rows(values, tol)
            lo[rows], hi[rows] = values[:, 0], values[:, -1]
            n_clusters[rows] = cl.clusters
            gap_min[rows] = cl.gap_min
            spread_max[rows] = cl.spread_max
            inner_gap_max[rows] = cl.inner_gap_max
            centres[rows, :c] = cl.centres
            widths[rows, :c] = cl.widths
        lowest_next = np.min(np.where(labels == s + 1, f, np.inf), axis=1, initial=np.inf)
        with np.errstate(invalid="ignore"):
            overlaps = hi > lowest_next
        _store_set(out, s, m, lo, hi, overlaps, n_clusters, gap_min, spread_max,
                   inner_gap_max, centres, widths)
    return out


def _uniform_sorted_sets(f: FloatArray, labels: np.ndarray) -> np.ndarray | None:
    """The common label row (N,) if every row of ``labels`` (b, N) equals it, it does not
    decrease and every row of ``f`` ascends; otherwise None."""
    if f.shape[0] == 0 or f.shape[1] == 0:
        return None
    first = labels[0]
    if np.any(first[1:] < first[:-1]) or not np.array_equal(labels, np.broadcast_to(
            first, labels.shape)):
        return None
    with np.errstate(invalid="ignore"):
        if not np.all(f[:, 1:] >= f[:, :-1]):
            return None
    return np.asarray(first)


def _one_set_columns(out: dict[str, np.ndarray], f: FloatArray, first: np.ndarray, s: int,
                     tol: float, m: IntArray) -> None:
    """Metrics of set ``s`` where it is the column range of ``first == s`` in every row
    (:func:`_uniform_sorted_sets`): the values of :func:`set_metrics`, without a sort."""
    b = f.shape[0]
    cols = np.flatnonzero(first == s)
    c = cols.size
    if c == 0:
        lo = hi = np.full(b, np.nan)
        n_clusters = np.zeros(b, dtype=np.int64)
        gap_min = spread_max = inner_gap_max = np.full(b, np.nan)
        centres = widths = np.full((b, 0), np.nan)
        overlaps = np.zeros(b, dtype=bool)
    else:
        values = f[:, cols[0]:cols[-1] + 1]
        cl = cluster_rows(values, tol)
        lo, hi = values[:, 0].copy(), values[:, -1].copy()
        n_clusters, gap_min, spread_max = cl.clusters, cl.gap_min, cl.spread_max
        inner_gap_max, centres, widths = cl.inner_gap_max, cl.centres, cl.widths
        following = np.flatnonzero(first == s + 1)
        if following.size:
            with np.errstate(invalid="ignore"):
                overlaps = hi > np.minimum(f[:, following[0]], np.inf)
        else:
            overlaps = np.zeros(b, dtype=bool)
    _store_set(out, s, m, lo, hi, overlaps, n_clusters, gap_min, spread_max, inner_gap_max,
               centres, widths)


def _store_set(out: dict[str, np.ndarray], s: int, m: npt.ArrayLike, lo: FloatArray,
               hi: FloatArray, overlaps: BoolArray, n_clusters: IntArray, gap_min: FloatArray,
               spread_max: FloatArray, inner_gap_max: FloatArray, centres: FloatArray,
               widths: FloatArray) -> None:
    """The ``set{s}_*`` columns of one set, (b,) each, centres and widths (b, clusters)."""
    key = f"set{s}_"
    out[key + "min"] = lo
    out[key + "max"] = hi
    out[key + "width"] = hi - lo
    out[key + "overlaps_next"] = overlaps
    out[key + "clusters"] = n_clusters
    out[key + "cluster_law"] = n_clusters == np.asarray(m) + 1
    out[key + "cluster_gap_min"] = gap_min
    out[key + "cluster_spread_max"] = spread_max
    out[key + "cluster_inner_gap_max"] = inner_gap_max
    out[key + "cluster_centres"] = centres
    out[key + "cluster_widths"] = widths


# --------------------------------------------------------------------------- resonance


def resonance(
    frequency: npt.ArrayLike, speed: npt.ArrayLike, orders: int | tuple[int, ...]
) -> tuple[FloatArray, IntArray, IntArray]:
    """Smallest relative distance between a frequency and an engine-order line.

    margin = min over stored f > 0 and k = 1..K (or k in the given list) of
    ``|f - k·speed| / f``.

    Parameters
    ----------
    frequency : (b, S) float
        Stored frequencies of each design (NaN entries and f <= 0 are ignored).
    speed : (b,) float
        Dimensionless speed γ >= 0 (the excitation frequency of order k is k·γ).
    orders : int or tuple of int
        K >= 1 (orders 1..K), or the list of orders.

    Returns
    -------
    margin : (b,) float64
        >= 0; it exceeds 1 only when every stored frequency is below speed / 2. At speed 0
        the margin is 1.0. NaN if no stored frequency is positive (speed > 0).
    order : (b,) int64
        The k (1-based) where the minimum occurs (smallest k on ties); 1 at speed 0; 0 if
        no stored frequency is positive.
    mode : (b,) int64
        0-based column of ``frequency`` where it occurs (lowest on ties); 0 at speed 0;
        -1 if no stored frequency is positive.
    """
    value = check_orders(orders)
    if isinstance(value, tuple):
        return _resonance_listed(frequency, speed, np.asarray(value, dtype=np.int64))
    k_max = value
    f = np.asarray(frequency, dtype=np.float64)
    sp = np.asarray(speed, dtype=np.float64).reshape(-1)
    if f.ndim != 2 or sp.shape[0] != f.shape[0]:
        raise ValueError(f"shapes must be frequency (b, S) and speed (b,); got {f.shape}, "
                         f"{sp.shape}")
    if not np.all(np.isfinite(sp) & (sp >= 0.0)):
        bad = sp[~(np.isfinite(sp) & (sp >= 0.0))][0]
        raise DesignError("speed", float(bad), "finite, >= 0")
    b = f.shape[0]
    margin = np.ones(b)
    order = np.ones(b, dtype=np.int64)
    mode = np.zeros(b, dtype=np.int64)
    moving = np.flatnonzero(sp > 0.0)
    if moving.size == 0 or f.shape[1] == 0:
        if f.shape[1] == 0:
            margin[moving], order[moving], mode[moving] = np.nan, 0, -1
        return margin, order, mode
    margin[moving], order[moving], mode[moving] = _resonance_rows(f[moving], sp[moving], k_max)
    return margin, order, mode


_ROW_BLOCK = 2048
"""Designs per block of the metric arithmetic: a block's (rows × frequencies) temporaries
stay in cache, where whole-batch ones would stream through memory."""


def _resonance_rows(f: FloatArray, speed: FloatArray, k_max: int
                    ) -> tuple[FloatArray, IntArray, IntArray]:
    """:func:`resonance` for rows of positive speed (r, S), compiled
    (:func:`pipeline.model.kernels.nearest_orders`).

    The nearest engine order to f/γ in 1..K is floor(f/γ) or floor(f/γ) + 1 (after
    clipping), the higher one only if strictly nearer (smallest k on ties); the first
    minimum of a row wins.
    """
    return nearest_orders(f, speed, k_max)


def _resonance_listed(frequency: npt.ArrayLike, speed: npt.ArrayLike, orders: IntArray
                      ) -> tuple[FloatArray, IntArray, IntArray]:
    """:func:`resonance` for an explicit list of orders: every (mode, order) pair."""
    f = np.asarray(frequency, dtype=np.float64)
    sp = np.asarray(speed, dtype=np.float64).reshape(-1)
    margin, order, mode, _ = safe_resonance(f, sp, orders, np.ones((*f.shape, orders.size)),
                                            0.0)
    margin = np.where(np.isinf(margin), np.nan, margin)
    return margin, order, mode


def safe_resonance(
    frequency: npt.ArrayLike, speed: npt.ArrayLike, orders: npt.ArrayLike,
    factors: npt.ArrayLike, threshold: float,
) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:
    """Resonance margin over the excited (mode, engine order) pairs only (SAFE margin).

    margin = min of ``|f - k·speed| / f`` over stored f > 0 and orders k whose force
    factor F_k (:func:`pipeline.model.excitation.force_factors`) is ``>= threshold``
    (to :data:`pipeline.model.excitation.FORCE_TOLERANCE`).

    Parameters
    ----------
    frequency : (b, S) float, NaN entries ignored
    speed : (b,) float, >= 0
    orders : (K,) int, the engine orders
    factors : (b, S, K) float, F_k of each stored mode (NaN: not known, never excited)
    threshold : float, 0 <= threshold <= 1

    Returns
    -------
    margin : (b,) float64
        As :func:`resonance` (1.0 at speed 0), over the excited pairs; +inf when
        positive frequencies exist but no pair is excited; NaN when no stored
        frequency is positive.
    order : (b,) int64
        k of the minimum (lowest mode, then smallest k on ties); 0 if none.
    mode : (b,) int64
        0-based column of ``frequency``; -1 if none.
    force : (b,) float64
        F_k of that pair; NaN if none.
    """
    f = np.asarray(frequency, dtype=np.float64)
    sp = np.asarray(speed, dtype=np.float64).reshape(-1)
    k = np.asarray(orders, dtype=np.int64).reshape(-1)
    fac = np.asarray(factors, dtype=np.float64)
    if f.ndim != 2 or sp.shape[0] != f.shape[0] or fac.shape != (*f.shape, k.size):
        raise ValueError(f"shapes must be frequency (b, S), speed (b,), factors (b, S, K); "
                         f"got {f.shape}, {sp.shape}, {fac.shape}")
    b = f.shape[0]
    positive = f > 0.0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        rel = np.abs(f[:, :, None] - k[None, None, :] * sp[:, None, None]) / f[:, :, None]
        excited = positive[:, :, None] & (fac >= threshold - FORCE_TOLERANCE)
    rel = np.where(excited, rel, np.inf).reshape(b, -1)
    if rel.shape[1] == 0:
        at = np.zeros(b, dtype=np.int64)
        best = np.full(b, np.inf)
    else:
        at = np.argmin(rel, axis=1)
        best = rel[np.arange(b), at]
    found = np.isfinite(best)
    margin = np.where(positive.any(axis=1), best, np.nan)
    mode = np.where(found, at // max(k.size, 1), -1).astype(np.int64)
    order = np.where(found, k[at % max(k.size, 1)] if k.size else 0, 0).astype(np.int64)
    flat = fac.reshape(b, -1)
    force = np.where(found, flat[np.arange(b), at] if flat.shape[1] else np.nan, np.nan)
    return margin, order, mode, force


# --------------------------------------------------------------------------- table


def metric_columns(n_sets: int = 3) -> tuple[str, ...]:
    """Column names of :func:`design_metrics`, in order."""
    n_sets = _check_positive_int(n_sets, "n_sets")
    per_set = [f"set{s}_{suffix}" for s in range(1, n_sets + 1) for suffix in SET_METRICS]
    return ("frequencies", "harmonics", "sets", *per_set, "resonance_margin",
            "resonance_order", "resonance_mode", "resonance_set", *SAFE_COLUMNS, "stable",
            "sets_overlap", "n_unstable", "cluster_tolerance")


SAFE_COLUMNS: tuple[str, ...] = ("safe_margin", "safe_order", "safe_mode", "safe_set",
                                 "safe_force", "excitation_threshold")
"""The excitation-aware resonance columns (:func:`safe_resonance`), after ``resonance_*``."""


def metric_schema(n_sets: int = 3) -> pa.Schema:
    """Arrow schema of :func:`design_metrics` (as ``pa.Table.from_pandas`` gives it)."""
    types: dict[str, pa.DataType] = {
        "frequencies": pa.list_(pa.float64()), "harmonics": pa.list_(pa.int64()),
        "sets": pa.list_(pa.int64()), "resonance_order": pa.int64(),
        "resonance_mode": pa.int64(), "resonance_set": pa.int64(), "safe_order": pa.int64(),
        "safe_mode": pa.int64(), "safe_set": pa.int64(), "stable": pa.bool_(),
        "sets_overlap": pa.bool_(), "n_unstable": pa.int64(),
    }
    suffix_types = {"overlaps_next": pa.bool_(), "clusters": pa.int64(),
                    "cluster_law": pa.bool_(), "cluster_centres": pa.list_(pa.float64()),
                    "cluster_widths": pa.list_(pa.float64())}
    fields = []
    for name in metric_columns(n_sets):
        if name.startswith("set") and name[3].isdigit():
            suffix = name.split("_", 1)[1]
            fields.append(pa.field(name, suffix_types.get(suffix, pa.float64())))
        else:
            fields.append(pa.field(name, types.get(name, pa.float64())))
    return pa.schema(fields)


@dataclass
class _Ragged:
    """Pieces of one list column, each for some designs, to be put in batch order."""

    index: list[IntArray]
    counts: list[IntArray]
    values: list[np.ndarray]

    def add(self, index: IntArray, counts: IntArray, values: np.ndarray) -> None:
        self.index.append(index)
        self.counts.append(counts)
        self.values.append(values)

    def to_arrow(self, dtype: pa.DataType) -> pa.Array:
        index = np.concatenate(self.index)
        counts = np.concatenate(self.counts).astype(np.int64)
        values = np.concatenate(self.values)
        if index.size and np.any(index[1:] < index[:-1]):
            perm = np.argsort(index, kind="stable")
            source_start = (np.cumsum(counts) - counts)[perm]
            counts = counts[perm]
            total = int(counts.sum())
            dest_start = np.cumsum(counts) - counts
            values = values[np.repeat(source_start - dest_start, counts) + np.arange(total)]
        offsets = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return list_array(offsets, values, dtype)


def list_array(offsets: IntArray, values: np.ndarray, dtype: pa.DataType) -> pa.Array:
    """Arrow list<dtype> of rows ``values[offsets[i]:offsets[i+1]]`` (large_list past 2³¹
    values); NaN is null, as ``pa.Table.from_pandas`` stores it."""
    items = pa.array(values, type=dtype, from_pandas=True)
    if offsets[-1] <= np.iinfo(np.int32).max:
        return pa.ListArray.from_arrays(pa.array(np.asarray(offsets, dtype=np.int32)), items)
    return pa.LargeListArray.from_arrays(pa.array(np.asarray(offsets, dtype=np.int64)), items)


def _compact(mask: BoolArray, arrays: list[np.ndarray], fill: list[float | int]
             ) -> list[np.ndarray]:
    """Entries where ``mask`` (b, N) moved to the front of each row, padded with ``fill``."""
    counts = mask.sum(axis=1)
    width = int(counts.max()) if counts.size else 0
    if counts.size and np.all(counts == width):
        return [a[mask].reshape(-1, width) for a in arrays]
    rows, cols = np.nonzero(mask)
    pos = (np.cumsum(mask, axis=1) - 1)[rows, cols]
    out = []
    for a, v in zip(arrays, fill, strict=True):
        dense = np.full((mask.shape[0], width), v, dtype=a.dtype)
        dense[rows, pos] = a[rows, cols]
        out.append(dense)
    return out


def _row_blocks(spectra: Spectra) -> Iterator[tuple[IntArray, FloatArray, IntArray, IntArray]]:
    """:meth:`Spectra.rectangular` groups cut into blocks of at most ``_ROW_BLOCK`` designs
    (each block's metric temporaries then stay in cache)."""
    for index, freq, harm, labels in spectra.rectangular():
        for lo in range(0, index.shape[0], _ROW_BLOCK):
            block = slice(lo, lo + _ROW_BLOCK)
            yield index[block], freq[block], harm[block], labels[block]


def design_metrics(spectra: Spectra, designs: DesignBatch, options: MetricOptions
                   ) -> pd.DataFrame:
    """One row of metrics per design (RangeIndex, batch order): :func:`metric_arrays` as
    a DataFrame.

    Parameters
    ----------
    spectra : Spectra of B designs (from :func:`pipeline.model.bending.solve`)
    designs : the same B designs (for ``speed`` and ``blades_per_packet``)
    options : sets stored, cluster tolerance, engine orders

    Returns
    -------
    DataFrame, B rows, columns :func:`metric_columns` (``options.n_sets``) in that order:

    - ``frequencies`` list<double>, ``harmonics`` list<int64>, ``sets`` list<int64>: every
      frequency of sets 1..n_sets (by family label) in ascending order, with its packet
      harmonic and set;
    - per set s: ``set{s}_min``, ``_max``, ``_width`` float64; ``_overlaps_next`` bool;
      ``_clusters`` int64; ``_cluster_law`` bool (clusters == blades_per_packet + 1);
      ``_cluster_gap_min``, ``_cluster_spread_max``, ``_cluster_inner_gap_max`` float64;
      ``_cluster_centres``, ``_cluster_widths`` list<double> (see :func:`set_metrics`);
    - ``resonance_margin`` float64, ``resonance_order`` int64 (k), ``resonance_mode`` int64
      (0-based position in ``frequencies``), ``resonance_set`` int64 (its set; 0 if no
      stored frequency is positive), see :func:`resonance`;
    - ``safe_margin`` float64, ``safe_order``, ``safe_mode``, ``safe_set`` int64,
      ``safe_force`` float64: the same over the (mode, order) pairs whose force factor F_k
      is at least ``excitation_threshold`` (:func:`safe_resonance`; needs the spectra's
      packet loads, NaN / 0 / -1 without them), and ``excitation_threshold`` float64;
    - with ``options.mode_forces``, a last column ``mode_forces``: per stored mode (in the
      order of ``frequencies``) the list of F_k over the engine orders;
    - ``stable`` bool, ``sets_overlap`` bool (from ``spectra``), ``n_unstable`` int64
      (count of ω² < 0 in the full spectrum), ``cluster_tolerance`` float64.

    List columns are object columns holding one read-only float64 / int64 NumPy array per
    row: exactly what ``pd.read_parquet`` returns for a Parquet list column, so a stored and
    re-read table looks like a fresh one. ``pa.Table.from_pandas`` infers list<double> /
    list<int64> for them (:func:`metric_schema`; pass it as ``schema=`` to skip the
    inference). They are deliberately not ``pd.ArrowDtype`` list columns: with pandas 3.1
    and pyarrow 26 a Parquet file written from those cannot be read back by
    ``pd.read_parquet`` (pandas-dev/pandas#57411). The other columns are NumPy float64 /
    int64 / bool.
    """
    data = metric_arrays(spectra, designs, options)
    return pd.DataFrame({name: pandas_column(value) for name, value in data.items()},
                        index=pd.RangeIndex(len(designs)), columns=list(data))


def pandas_column(value: np.ndarray | pa.Array) -> np.ndarray:
    """A column of :func:`metric_arrays` as a DataFrame holds it: an Arrow list array as
    an object array of read-only NumPy arrays (what ``pd.read_parquet`` gives), the rest
    as it is."""
    if not isinstance(value, pa.Array):
        return value
    return value.to_numpy(zero_copy_only=False) if len(value) else np.empty(0, dtype=object)


def metric_arrays(spectra: Spectra, designs: DesignBatch, options: MetricOptions
                  ) -> dict[str, np.ndarray | pa.Array]:
    """The columns of :func:`design_metrics`, in order, without the DataFrame: list
    columns as Arrow list arrays (what a Parquet writer takes without converting one
    object per row), the others as NumPy arrays (``mode_forces`` an object array).

    Parameters and column meanings as :func:`design_metrics`.
    """
    n_designs = len(designs)
    if len(spectra) != n_designs:
        raise ValueError(f"spectra has {len(spectra)} designs, designs has {n_designs}")
    n_sets, tol, k_max = options.n_sets, options.cluster_tolerance, options.resonance_orders
    columns = metric_columns(n_sets)
    list_names = {"frequencies", "harmonics", "sets"} | {
        f"set{s}_{x}" for s in range(1, n_sets + 1) for x in LIST_SET_METRICS}
    scalar: dict[str, np.ndarray] = {}
    ragged = {name: _Ragged([], [], []) for name in list_names}
    m_all = designs.blades_per_packet
    speed_all = designs.speed
    orders = options.orders
    forces: list[np.ndarray] = [np.empty((0, orders.size))] * n_designs

    tol = _check_tolerance(tol, "cluster_tolerance")
    for index, freq, harm, labels in _row_blocks(spectra):
        same = _uniform_sorted_sets(freq, labels)
        per_set = _set_metrics(freq, labels, n_sets, tol, m_all[index].astype(np.int64), same)
        for name, value in per_set.items():
            if name in list_names:
                count = per_set[name.rsplit("_", 2)[0] + "_clusters"]
                valid = np.arange(value.shape[1]) < count[:, None]
                ragged[name].add(index, count, value[valid])
                continue
            if name not in scalar:
                scalar[name] = np.empty(n_designs, dtype=value.dtype)
            scalar[name][index] = value

        if same is not None:  # the stored modes are the same leading columns of every row
            width = int(np.searchsorted(same, n_sets, side="right"))
            stored = np.broadcast_to(same <= n_sets, labels.shape)
            counts = np.full(index.shape[0], width, dtype=np.int64)
            f_stored, s_stored = freq[:, :width], labels[:, :width]
            ragged["frequencies"].add(index, counts, f_stored.reshape(-1))
            ragged["harmonics"].add(index, counts, harm[:, :width].astype(np.int64).reshape(-1))
            ragged["sets"].add(index, counts, s_stored.astype(np.int64).reshape(-1))
        else:
            stored = labels <= n_sets
            counts = stored.sum(axis=1)
            ragged["frequencies"].add(index, counts, freq[stored])
            ragged["harmonics"].add(index, counts, harm[stored].astype(np.int64))
            ragged["sets"].add(index, counts, labels[stored].astype(np.int64))
            f_stored, s_stored = _compact(stored, [freq, labels], [np.nan, 0])
        margin, order, mode = resonance(f_stored, speed_all[index], k_max)
        res_set = np.where(mode >= 0, s_stored[np.arange(mode.size), np.maximum(mode, 0)], 0)
        if options.mode_forces:
            factors = stored_factors(spectra, designs, index, freq, stored, orders)  # (b, S, K)
            s_margin, s_order, s_mode, s_force = safe_resonance(
                f_stored, speed_all[index], orders, factors, options.excitation_threshold)
        else:
            s_margin, s_order, s_mode, s_force = excited_resonance(
                spectra, designs, index, freq, labels, n_sets, f_stored, orders,
                options.excitation_threshold)
        s_set = np.where(s_mode >= 0, s_stored[np.arange(s_mode.size), np.maximum(s_mode, 0)],
                         0)
        if options.mode_forces:
            for row, i in enumerate(index):
                forces[int(i)] = factors[row, :int(counts[row])]
        for name, value in (("resonance_margin", margin), ("resonance_order", order),
                            ("resonance_mode", mode),
                            ("resonance_set", res_set.astype(np.int64)),
                            ("safe_margin", s_margin), ("safe_order", s_order),
                            ("safe_mode", s_mode), ("safe_set", s_set.astype(np.int64)),
                            ("safe_force", s_force)):
            if name not in scalar:
                scalar[name] = np.empty(n_designs, dtype=value.dtype)
            scalar[name][index] = value

    # the few negative ω² located by their offsets (no per-entry owner array)
    negative = np.flatnonzero(spectra.eigenvalue < 0.0)
    owner = np.searchsorted(spectra.offsets, negative, side="right") - 1
    scalar["n_unstable"] = np.bincount(owner, minlength=n_designs).astype(np.int64)
    scalar["stable"] = np.asarray(spectra.stable, dtype=bool)
    scalar["sets_overlap"] = np.asarray(spectra.sets_overlap, dtype=bool)
    scalar["cluster_tolerance"] = np.full(n_designs, tol)
    scalar["excitation_threshold"] = np.full(n_designs, options.excitation_threshold)
    for name in SAFE_COLUMNS[:-1]:  # no design at all
        if name not in scalar:
            kind = np.int64 if name in ("safe_order", "safe_mode", "safe_set") else np.float64
            scalar[name] = np.empty(n_designs, dtype=kind)

    schema = metric_schema(n_sets)
    data: dict[str, np.ndarray | pa.Array] = {}
    for name in columns:
        if name in list_names:
            if n_designs == 0:
                data[name] = pa.array([], type=schema.field(name).type)
            else:
                data[name] = ragged[name].to_arrow(schema.field(name).type.value_type)
        elif n_designs == 0:
            data[name] = np.empty(0, dtype=schema.field(name).type.to_pandas_dtype())
        else:
            data[name] = scalar[name]
    if options.mode_forces:
        data["mode_forces"] = np.array([list(f) for f in forces] + [None], dtype=object)[:-1]
    return data


def stored_factors(spectra: Spectra, designs: DesignBatch, index: IntArray, freq: FloatArray,
                   stored: BoolArray, orders: IntArray) -> FloatArray:
    """F_k of the stored modes of designs ``index`` (equal spectrum length N).

    Parameters
    ----------
    spectra, designs : the batch; index : (b,) designs; freq : (b, N) their frequencies
    stored : (b, N) the stored modes; orders : (K,)

    Returns
    -------
    array (b, S, K): F_k of each stored mode in the order of ``frequencies`` (S = the most
    stored modes of a row; padding and modes without loads are NaN)
    """
    b, n_modes = freq.shape
    width = int(stored.sum(axis=1).max()) if b else 0
    out = np.full((b, width, orders.size), np.nan)
    if spectra.loads is None or spectra.load_class is None or width == 0:
        return out
    rows_in = spectra.offsets[index][:, None] + np.arange(n_modes)
    cls_all = spectra.load_class[rows_in]
    have = _with_loads(spectra, rows_in, cls_all)
    # stored modes moved to the front of each row, in order
    pos = np.argsort(~stored, axis=1, kind="stable")[:, :width]
    keep = np.take_along_axis(stored, pos, axis=1)
    size_all = spectra.loads.width[index]
    for size in np.unique(size_all):
        sel = np.flatnonzero(size_all == size)
        # only the modes with loads take part (the lowest sets)
        count = have[sel].sum(axis=1)
        width_sel = int(count.max())
        cols = np.argsort(~have[sel], axis=1, kind="stable")[:, :width_sel]
        take = np.arange(sel.size)[:, None]
        loaded = np.take_along_axis(have[sel], cols, axis=1)
        c = spectra.loads.gather(index[sel], np.where(loaded, cols, -1))[:, :, :int(size)]
        part = force_factors(freq[sel][take, cols], c, cls_all[sel][take, cols],
                             designs.n_blades[index[sel]], designs.n_packets[index[sel]],
                             orders)
        # stored modes by their position among the modes with loads (NaN without)
        rank = np.cumsum(have[sel], axis=1) - 1
        at = np.take_along_axis(rank, pos[sel], axis=1)
        with_load = np.take_along_axis(have[sel], pos[sel], axis=1) & keep[sel]
        picked = np.take_along_axis(part, np.maximum(at, 0)[:, :, None], axis=1)
        out[sel] = np.where(with_load[:, :, None], picked, np.nan)
    return out


def _with_loads(spectra: Spectra, rows_in: IntArray, cls: IntArray) -> BoolArray:
    """(b, N): the modes (flat rows ``rows_in``) that have loads: those of sets
    1..load_sets, and every mode of a design with loads over all blades (class −1)."""
    assert spectra.loads is not None
    return (spectra.set[rows_in] <= spectra.loads.load_sets) | (cls < 0)


def excited_resonance(
    spectra: Spectra, designs: DesignBatch, index: IntArray, freq: FloatArray,
    labels: IntArray, n_sets: int, f_stored: FloatArray, orders: IntArray, threshold: float,
) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:
    """:func:`safe_resonance` of designs ``index``, computing few force factors.

    The closest (mode, order) pair is excited only if F_k of the mode's group is at least
    ``threshold``; F_k vanishes unless the group has a mode of load class k mod n_p
    (:mod:`pipeline.model.excitation`), so only those pairs are candidates (every pair with
    loads at threshold 0). Candidates are taken in the order of :func:`safe_resonance`'s
    minimum (distance, then lowest mode, then order); the first whose F_k reaches the
    threshold is the result, and F_k is computed only for the pairs tried (the loads of
    their groups' modes of the order's class, each mode's loads once). A pair that fails
    drops out with its group's other modes at the same order (one F_k per group). The
    scan runs design by design, compiled (:func:`pipeline.model.kernels.excited_scan`);
    loads over all blades (the dense path) take every force factor instead
    (:func:`stored_factors`).

    Parameters
    ----------
    spectra, designs : the batch; index : (b,) designs of equal spectrum length N
    freq, labels : (b, N) frequencies and sets; n_sets : sets stored (labels ≤ n_sets)
    f_stored : (b, S) stored frequencies moved to the front (NaN padding)
    orders : (K,) engine orders; threshold : F_k at or above which a pair is excited

    Returns
    -------
    margin, order, mode, force : (b,) as :func:`safe_resonance`; NaN, 0, −1, NaN for
    stretch-coupled designs (no mode vectors: not known)
    """
    margin, order, mode, force = _excited_pairs(
        spectra, designs, index, freq, labels, n_sets, f_stored, orders, threshold)
    # stretch-coupled designs have no mode vectors: their SAFE margin is not known (NaN),
    # which is not "no pair excited" (+inf)
    coupled = designs.coupling[index] != "none"
    if coupled.any():
        margin[coupled], order[coupled], mode[coupled], force[coupled] = np.nan, 0, -1, np.nan
    return margin, order, mode, force


def _excited_pairs(
    spectra: Spectra, designs: DesignBatch, index: IntArray, freq: FloatArray,
    labels: IntArray, n_sets: int, f_stored: FloatArray, orders: IntArray, threshold: float,
) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:
    """:func:`excited_resonance` before the stretch-coupled designs are set to NaN."""
    b, n_modes = freq.shape
    k = np.asarray(orders, dtype=np.int64)
    speed = designs.speed[index]
    loads, classes = spectra.loads, spectra.load_class
    if loads is None or classes is None:  # no loads: nothing is known to be excited
        positive = (f_stored > 0.0).any(axis=1)
        return (np.where(positive, np.inf, np.nan), np.zeros(b, dtype=np.int64),
                np.full(b, -1, dtype=np.int64), np.full(b, np.nan))
    starts = spectra.offsets[index]
    # loads over all blades (class −1 on every mode of a design): the dense path
    if b == 0 or n_modes == 0 or np.any(classes[starts] < 0):
        factors = stored_factors(spectra, designs, index, freq, labels <= n_sets, orders)
        return safe_resonance(f_stored, speed, orders, factors, threshold)
    margin = np.where((f_stored > 0.0).any(axis=1), np.inf, np.nan)
    order = np.zeros(b, dtype=np.int64)
    mode = np.full(b, -1, dtype=np.int64)
    force = np.full(b, np.nan)
    n_blades, n_packets = designs.n_blades[index], designs.n_packets[index]
    for sel, source in loads.scan_sources(index):
        got = excited_scan(freq[sel], labels[sel], n_sets, loads.load_sets, GROUP_TOLERANCE,
                           classes, starts[sel], f_stored[sel], speed[sel], k, n_blades[sel],
                           n_packets[sel], threshold, FORCE_TOLERANCE, source)
        margin[sel], order[sel], mode[sel], force[sel] = got
    return margin, order, mode, force
