"""Design parameters of the rotating multi-packet blade model, as a validated batch.

A :class:`DesignBatch` is a struct of arrays: one entry per design, every field a 1-D
array of the same length ``B``. Field names are the column names of docs/model.md and are
used unchanged in study files, Parquet columns and (with dashes) on the command line.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Container, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from pipeline.errors import DesignError

BASES: tuple[str, ...] = ("cantilever", "enriched")
"""Known assumed-mode bases (see :mod:`pipeline.model.basis`)."""

COUPLINGS: tuple[str, ...] = ("none", "stretch")
"""Blade models: bending only (the paper's eq. 12) or stretch-bending with Coriolis terms
(eq. 8, :mod:`pipeline.model.coupled`)."""

METHODS: tuple[str, ...] = ("cyclic", "dense")
"""Solver paths: the cyclic-symmetry reduction, or the dense assembled system."""

DEFAULT_BASIS = "enriched"

DEFAULT_N_MODES: Mapping[str, int] = {"cantilever": 5, "enriched": 9}
"""Functions per blade when ``n_modes`` is not given: the paper's 5 for ``cantilever``;
for ``enriched`` the count converged to 1e-4 for the lowest three sets (README)."""

MAX_N_MODES = 40

MAX_N_BLADES = 10_000
"""Largest ring: beyond it the cyclic blocks stay small but labels, shapes and the dense
reference grow past any useful size. Memory is also estimated before a solve."""

DOMAIN: Mapping[str, tuple[float, float]] = {
    "speed": (0.0, 1e3), "hub_radius": (0.0, 1e3),
    "thickness_taper": (0.0, 0.95), "width_taper": (0.0, 0.95),
    "disc_stiffness": (0.0, 1e10), "shroud_stiffness": (0.0, 1e10),
    "disc_position": (1e-3, 1.0), "shroud_position": (1e-3, 1.0),
    "slenderness": (1.0, 1e6),
}
"""The model's numerical domain, [low, high] per float parameter (README, "Parameters").

Inside it every design solves in double precision: at γ = 1000, springs of 1e10,
tapers of 0.95 and positions of 1e-3 the blade Gram matrices stay positive definite and
the lowest frequencies keep at least five correct digits (rounding u·‖K‖ on ω²). Outside
it (speeds or stiffnesses near the float limit, positions of 1e-308, tapers that make
the tip section vanish) the matrices lose definiteness or every digit, so such values
are refused before any work."""


@dataclass(frozen=True)
class Field:
    """One design parameter: its paper symbol, meaning, default and allowed range."""

    name: str
    symbol: str
    meaning: str
    default: float | int | str | None
    kind: str  # "int", "float" or "str"
    allowed: str


FIELDS: tuple[Field, ...] = (
    Field("n_blades", "n", "total number of blades", 48, "int",
          f"integer, 1 <= n <= {MAX_N_BLADES}"),
    Field("n_packets", "n_p", "number of packets (n_blades % n_packets == 0)", 8, "int",
          "integer >= 1 dividing n_blades"),
    Field("speed", "γ = ΩT", "dimensionless angular speed", 5.0, "float", "0 <= γ <= 1000"),
    Field("hub_radius", "δ = r/l", "disc radius over blade length", 0.0, "float",
          "0 <= δ <= 1000"),
    Field("thickness_taper", "α", "tip thickness is (1-α) h0", 0.0, "float",
          "0 <= α <= 0.95"),
    Field("width_taper", "β", "tip width is (1-β) b0", 0.0, "float", "0 <= β <= 0.95"),
    Field("disc_stiffness", "β_D = k_D l³/(E I0)", "disc spring stiffness", 2e6, "float",
          "0 <= β_D <= 1e10"),
    Field("shroud_stiffness", "β_S = k_S l³/(E I0)", "shroud spring stiffness", 10.0, "float",
          "0 <= β_S <= 1e10"),
    Field("disc_position", "ξ_D = a_D/l", "disc spring position", 0.1, "float",
          "0.001 <= ξ_D <= 1"),
    Field("shroud_position", "ξ_S = a_S/l", "shroud spring position", 1.0, "float",
          "0.001 <= ξ_S <= 1"),
    Field("n_modes", "μ", "assumed functions per blade", None,
          "int", f"integer, 1 <= μ <= {MAX_N_MODES} (>= 3 for enriched)"),
    Field("basis", "", "assumed-mode basis", DEFAULT_BASIS, "str", " | ".join(BASES)),
    Field("coupling", "", "blade model: bending only or stretch-bending (eq. 8)", "none",
          "str", " | ".join(COUPLINGS)),
    Field("slenderness", "S = sqrt(A0 l²/I0)", "slenderness ratio (coupling = stretch)", 70.0,
          "float", "1 <= S <= 1e6"),
)

FIELD_BY_NAME: Mapping[str, Field] = {f.name: f for f in FIELDS}
PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in FIELDS)
DERIVED_NAMES: tuple[str, ...] = ("blades_per_packet",)


@dataclass(frozen=True)
class DesignBatch:
    """A batch of ``B`` designs, one 1-D array of length ``B`` per parameter.

    Build it with :func:`make_designs` or :func:`designs_from_frame`, which fill defaults
    and validate; the constructor itself does not validate.
    """

    n_blades: npt.NDArray[np.int64]
    n_packets: npt.NDArray[np.int64]
    speed: npt.NDArray[np.float64]
    hub_radius: npt.NDArray[np.float64]
    thickness_taper: npt.NDArray[np.float64]
    width_taper: npt.NDArray[np.float64]
    disc_stiffness: npt.NDArray[np.float64]
    shroud_stiffness: npt.NDArray[np.float64]
    disc_position: npt.NDArray[np.float64]
    shroud_position: npt.NDArray[np.float64]
    n_modes: npt.NDArray[np.int64]
    basis: npt.NDArray[np.str_]
    coupling: npt.NDArray[np.str_]
    slenderness: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.n_blades.shape[0])

    @property
    def blades_per_packet(self) -> npt.NDArray[np.int64]:
        """m = n / n_p, shape (B,)."""
        return self.n_blades // self.n_packets

    def take(self, index: npt.ArrayLike) -> DesignBatch:
        """The sub-batch at integer positions ``index`` (or a boolean mask)."""
        idx = np.asarray(index)
        return DesignBatch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def to_frame(self) -> pd.DataFrame:
        """Parameters as a DataFrame (columns in :data:`PARAMETER_NAMES` order, plus
        ``blades_per_packet``)."""
        data: dict[str, Any] = {name: getattr(self, name) for name in PARAMETER_NAMES}
        frame = pd.DataFrame(data)
        frame.insert(2, "blades_per_packet", self.blades_per_packet)
        return frame

    def row(self, i: int) -> dict[str, Any]:
        """Design ``i`` as a plain dict of Python scalars."""
        out: dict[str, Any] = {}
        for name in PARAMETER_NAMES:
            v = getattr(self, name)[i]
            out[name] = v.item() if hasattr(v, "item") else v
        return out


def default_n_modes(basis: str) -> int:
    """Functions per blade used when ``n_modes`` is not given."""
    return DEFAULT_N_MODES[basis]


INT_LIMIT = 2**31 - 1
"""Integer inputs beyond this are refused as given (no int64 wrap-around)."""

DECIMAL = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
"""An ASCII decimal literal (the number of :data:`NUMBER_TEXT` and of a value with units,
:func:`pipeline.model.units.quantity_text_problem`)."""
NUMBER_TEXT = re.compile(rf"{DECIMAL}|[+-]?(?:inf(?:inity)?|nan)", re.IGNORECASE)
"""A number as text: an ASCII decimal literal (``48``, ``-1.5e3``, ``.5``) or inf / nan
(refused later by the ranges, naming the field). Python's ``float`` also reads ``1_000``
and full-width digits; a design table or flag giving those is refused rather than read."""


def is_number_text(text: str) -> bool:
    """Whether ``text`` (surrounding blanks aside) is one :data:`NUMBER_TEXT`."""
    return NUMBER_TEXT.fullmatch(text.strip()) is not None


def _refuse_loose_text(name: str, arr: np.ndarray) -> None:
    """Text cells of a numeric column must be plain numbers (:func:`is_number_text`)."""
    if arr.dtype != object:
        return
    for i, v in enumerate(arr.flat):
        if isinstance(v, str) and not is_number_text(v):
            raise DesignError(name, v, FIELD_BY_NAME[name].allowed, i)


def _as_int(name: str, values: npt.ArrayLike) -> npt.NDArray[np.int64]:
    arr = np.atleast_1d(np.asarray(values))
    if arr.dtype.kind in "iu":
        # unsigned maxima and anything past int32 are far outside every integer field:
        # refuse them as given instead of wrapping to negative numbers
        big = (arr > INT_LIMIT) | (arr < -INT_LIMIT)
        if big.any():
            bad = int(np.flatnonzero(big)[0])
            raise DesignError(name, arr.flat[bad].item(), FIELD_BY_NAME[name].allowed, bad)
        return arr.astype(np.int64)
    if arr.dtype == object and any(isinstance(v, int) and not isinstance(v, bool)
                                   and abs(v) > INT_LIMIT for v in arr.flat):
        bad = next(i for i, v in enumerate(arr.flat) if isinstance(v, int)
                   and not isinstance(v, bool) and abs(v) > INT_LIMIT)
        raise DesignError(name, arr.flat[bad], FIELD_BY_NAME[name].allowed, bad)
    if arr.dtype.kind in "bmM":
        raise DesignError(name, str(arr.flat[0]), FIELD_BY_NAME[name].allowed, 0)
    _refuse_loose_text(name, arr)
    try:
        as_float = arr.astype(np.float64)
    except (TypeError, ValueError):
        bad = _first_unconvertible(arr, float)
        raise DesignError(name, arr.flat[bad], FIELD_BY_NAME[name].allowed, bad) from None
    bad_mask = ~np.isfinite(as_float) | (as_float != np.round(as_float)) \
        | (np.abs(as_float) > INT_LIMIT)
    if bad_mask.any():
        bad = int(np.flatnonzero(bad_mask)[0])
        raise DesignError(name, arr.flat[bad], FIELD_BY_NAME[name].allowed, bad)
    return as_float.astype(np.int64)


def _as_float(name: str, values: npt.ArrayLike) -> npt.NDArray[np.float64]:
    arr = np.atleast_1d(np.asarray(values))
    if arr.dtype.kind in "bmMSU":  # booleans, times and durations, text: never numbers
        raise DesignError(name, str(arr.flat[0]), FIELD_BY_NAME[name].allowed, 0)
    _refuse_loose_text(name, arr)
    try:
        return arr.astype(np.float64)
    except (TypeError, ValueError):
        bad = _first_unconvertible(arr, float)
        raise DesignError(name, arr.flat[bad], FIELD_BY_NAME[name].allowed, bad) from None


def _first_unconvertible(arr: np.ndarray, kind: type) -> int:
    for i, v in enumerate(arr.flat):
        try:
            kind(v)
        except (TypeError, ValueError):
            return i
    return 0


def _all_known(values: np.ndarray, known: Container[str]) -> bool:
    """Every entry is one of the ``known`` strings (checked once per distinct entry)."""
    try:
        distinct = set(values.tolist())
    except TypeError:  # an unhashable entry: certainly not a known string
        return False
    return all(isinstance(v, str) and v in known for v in distinct)


def _check(name: str, values: np.ndarray, ok: np.ndarray, allowed: str) -> None:
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        v = values[bad]
        raise DesignError(name, v.item() if hasattr(v, "item") else v, allowed, bad)


def make_designs(**columns: Any) -> DesignBatch:
    """Validated :class:`DesignBatch` from scalars or 1-D arrays (broadcast together).

    Missing parameters take their defaults (``n_modes`` per basis). Unknown names raise
    :class:`DesignError`.

    Raises
    ------
    DesignError
        Naming the first offending field, its value, the allowed range and the row.
    """
    unknown = [k for k in columns if k not in FIELD_BY_NAME]
    if unknown:
        close = difflib.get_close_matches(unknown[0], PARAMETER_NAMES, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise DesignError(unknown[0], columns[unknown[0]],
                          "a known parameter" + hint + ": " + ", ".join(PARAMETER_NAMES))
    size = 1
    for k, v in columns.items():
        n = np.size(v) if not isinstance(v, str) else 1
        if n != 1:
            if size not in (1, n):
                raise DesignError(k, f"<{n} values>", f"of the same length as the others ({size})")
            size = n

    def full(name: str) -> np.ndarray:
        f = FIELD_BY_NAME[name]
        v = columns.get(name, f.default)
        arr = np.atleast_1d(np.asarray(v, dtype=object if f.kind == "str" else None))
        if arr.ndim != 1:
            raise DesignError(name, v, "a scalar or a 1-D sequence")
        if arr.shape[0] == 1 and size != 1:
            arr = np.repeat(arr, size)
        return arr

    choices: dict[str, np.ndarray] = {}
    for name, known in (("basis", BASES), ("coupling", COUPLINGS)):
        raw = full(name)
        if not _all_known(raw, known):  # name the first bad row
            ok = np.array([isinstance(v, str) and v in known for v in raw])
            _check(name, raw, ok, FIELD_BY_NAME[name].allowed)
        choices[name] = raw.astype(str)
    basis = choices["basis"]

    modes_raw = full("n_modes")
    if modes_raw.dtype.kind == "i":  # integers: none missing
        n_modes = _as_int("n_modes", modes_raw)
    else:
        missing = np.array([m is None or (isinstance(m, float) and math.isnan(m))
                            for m in modes_raw])
        if missing.any():
            defaults = np.array([DEFAULT_N_MODES[b] for b in basis], dtype=object)
            modes_raw = np.where(missing, defaults, modes_raw)
        n_modes = _as_int("n_modes", modes_raw.tolist())
    allowed = FIELD_BY_NAME["n_modes"].allowed
    _check("n_modes", n_modes, (n_modes >= 1) & (n_modes <= MAX_N_MODES), allowed)
    _check("n_modes", n_modes, (basis != "enriched") | (n_modes >= 3), allowed)

    ints = {k: _as_int(k, full(k)) for k in ("n_blades", "n_packets")}
    _check("n_blades", ints["n_blades"],
           (ints["n_blades"] >= 1) & (ints["n_blades"] <= MAX_N_BLADES),
           FIELD_BY_NAME["n_blades"].allowed)
    _check("n_packets", ints["n_packets"], ints["n_packets"] >= 1,
           FIELD_BY_NAME["n_packets"].allowed)
    nb, npk = ints["n_blades"], ints["n_packets"]
    if not np.all(nb % npk == 0):
        bad = int(np.flatnonzero(nb % npk != 0)[0])
        raise DesignError("n_packets", int(npk[bad]), f"a divisor of n_blades={int(nb[bad])}",
                          bad)

    floats = {f.name: _as_float(f.name, full(f.name)) for f in FIELDS if f.kind == "float"}
    for name, arr in floats.items():
        f = FIELD_BY_NAME[name]
        low, high = DOMAIN[name]
        _check(name, arr, np.isfinite(arr) & (arr >= low) & (arr <= high), f.allowed)

    return DesignBatch(
        n_blades=nb, n_packets=npk, n_modes=n_modes, basis=basis,
        coupling=choices["coupling"], slenderness=floats["slenderness"],
        speed=floats["speed"], hub_radius=floats["hub_radius"],
        thickness_taper=floats["thickness_taper"], width_taper=floats["width_taper"],
        disc_stiffness=floats["disc_stiffness"], shroud_stiffness=floats["shroud_stiffness"],
        disc_position=floats["disc_position"], shroud_position=floats["shroud_position"],
    )


def designs_from_frame(frame: pd.DataFrame) -> DesignBatch:
    """Validated batch from a DataFrame, one design per row.

    Parameter columns are read by name; missing ones take the defaults; other columns
    are ignored here (callers pass them through). A NaN is refused like any value out of
    range (a design table's empty cells are filled with defaults by its reader,
    :func:`pipeline.cli.read_designs`, which can tell them from a NaN written as a
    value). A ``blades_per_packet`` column, if present, must agree with
    ``n_blades / n_packets`` where it is given.
    """
    columns: dict[str, Any] = {}
    for name in PARAMETER_NAMES:
        if name in frame.columns:
            col = frame[name]
            if name == "n_modes" and isinstance(col.dtype, np.dtype) and col.dtype.kind == "i":
                columns[name] = col.to_numpy()  # NumPy integers: none missing
            elif name in ("n_modes", "basis", "coupling"):
                columns[name] = col.astype(object).where(col.notna(), None).to_numpy()
            else:
                columns[name] = col.to_numpy()
    if len(frame) == 0:
        raise DesignError("designs", "<empty>", "at least one design row")
    if not columns:
        columns = {"n_blades": np.full(len(frame), FIELD_BY_NAME["n_blades"].default)}
    batch = make_designs(**columns)
    if len(batch) == 1 and len(frame) > 1:
        batch = batch.take(np.zeros(len(frame), dtype=np.int64))
    if "blades_per_packet" in frame.columns:
        given = frame["blades_per_packet"].to_numpy()
        ok = (given == batch.blades_per_packet) | pd.isna(given)  # empty: not given
        _check("blades_per_packet", given, ok, "n_blades / n_packets")
    return batch


def concat(batches: list[DesignBatch]) -> DesignBatch:
    """Concatenate batches in order."""
    return DesignBatch(**{f.name: np.concatenate([getattr(b, f.name) for b in batches])
                          for f in fields(DesignBatch)})
