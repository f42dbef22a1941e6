"""Engineering units: a blade in metres, pascals and rpm onto the dimensionless model.

The model (:mod:`pipeline.model.parameters`) is dimensionless. A *physical* design
describes the blade instead: length l, root chord (width) b₀, root thickness h₀ (the
dimension in the plane of rotation, the bending direction), Young's modulus E and
density ρ, optionally with the disc radius r, the rotor speed in rpm, the disc and shroud
spring rates k in N/m and their distances a from the root in m. The mapping is::

    I₀  = b₀ h₀³ / 12            second moment of the root section     (m⁴)
    A₀  = b₀ h₀                  root section area                       (m²)
    EI₀ = E I₀                   root bending stiffness                  (N m²)
    ρ₀  = ρ A₀                   root mass per length                    (kg/m)
    T   = sqrt(ρ₀ l⁴ / EI₀)      time scale                              (s)
    γ   = Ω T,   Ω = 2π rpm/60   speed
    δ   = r / l                  hub radius
    β   = k l³ / EI₀             disc / shroud stiffness
    ξ   = a / l                  disc / shroud position
    S   = l sqrt(A₀ / I₀)        slenderness (stretch-bending coupling)
    f   = ωT / (2π T)            natural frequency in Hz

Tapers (α, β) stay ratios. Values are SI numbers (rpm for the speed) or strings with
units (``"0.5 m"``, ``"210 GPa"``, ``"3000 rpm"``, ``"1.4e5 N/m"``) read by :mod:`pint`.

The functions below are small and pure; :func:`to_model` applies them to columns (one
entry per design, physical and dimensionless designs may share a table: a row is
physical when any physical field is given in it) and :func:`physical_designs` /
:func:`frame_designs` return the validated :class:`DesignBatch` with the
:class:`PhysicalColumns` that go beside the dimensionless results.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from pipeline._arrays import FloatArray
from pipeline.errors import NO_VALUE, DesignError
from pipeline.model.parameters import DECIMAL, FIELD_BY_NAME, DesignBatch, make_designs


@dataclass(frozen=True)
class Quantity:
    """One physical design field: its SI unit (rpm for the speed), meaning, the
    dimensionless field it sets (``None`` for the blade itself) and its sign rule."""

    name: str
    unit: str
    dimension: str
    meaning: str
    counterpart: str | None
    positive: bool  # > 0 if True, >= 0 otherwise
    example: str


QUANTITIES: tuple[Quantity, ...] = (
    Quantity("blade_length", "m", "a length", "blade length l", None, True, "0.5 m"),
    Quantity("chord", "m", "a length", "root chord (width) b₀", None, True, "0.1 m"),
    Quantity("thickness", "m", "a length",
             "root thickness h₀, in the plane of rotation (bending direction)", None, True,
             "10 mm"),
    Quantity("youngs_modulus", "Pa", "a pressure", "Young's modulus E", None, True,
             "210 GPa"),
    Quantity("density", "kg/m^3", "a density", "density ρ", None, True, "7850 kg/m^3"),
    Quantity("disc_radius", "m", "a length", "disc radius r (δ = r/l)", "hub_radius", False,
             "0.8 m"),
    Quantity("rpm", "rpm", "an angular speed", "rotor speed (γ = ΩT)", "speed", False,
             "3000 rpm"),
    Quantity("disc_spring_rate", "N/m", "a spring rate", "disc spring rate k_D "
             "(β_D = k_D l³/EI₀)", "disc_stiffness", False, "4e10 N/m"),
    Quantity("shroud_spring_rate", "N/m", "a spring rate", "shroud spring rate k_S "
             "(β_S = k_S l³/EI₀)", "shroud_stiffness", False, "1.4e5 N/m"),
    Quantity("disc_spring_distance", "m", "a length", "disc spring distance from the root "
             "a_D (ξ_D = a_D/l)", "disc_position", True, "0.05 m"),
    Quantity("shroud_spring_distance", "m", "a length", "shroud spring distance from the "
             "root a_S (ξ_S = a_S/l)", "shroud_position", True, "0.4 m"),
)
QUANTITY_BY_NAME: Mapping[str, Quantity] = {q.name: q for q in QUANTITIES}
PHYSICAL_NAMES: tuple[str, ...] = tuple(q.name for q in QUANTITIES)
BLADE: tuple[str, ...] = ("blade_length", "chord", "thickness", "youngs_modulus", "density")
"""The fields a physical design must give together (they fix the time scale T)."""
COUNTERPARTS: Mapping[str, str] = {q.name: q.counterpart for q in QUANTITIES
                                   if q.counterpart is not None}
"""Physical field -> the dimensionless field it sets (one of the two may be given)."""
DERIVED_OUTPUTS: tuple[str, ...] = ("bending_stiffness", "mass_per_length", "time_scale_s")
"""Derived columns of a physical design: EI₀ (N m²), ρ₀ (kg/m), T (s)."""
OUTPUT_NAMES: tuple[str, ...] = (*PHYSICAL_NAMES, *DERIVED_OUTPUTS)
"""Columns beside the dimensionless parameters, in order (``frequencies_hz`` goes after
the frequencies)."""

ANGLES = frozenset({"radian", "turn", "degree", "revolution", "rev", "cycle",
                    "revolutions_per_minute", "revolutions_per_second", "RPM"})
"""Units that carry an angle: a rotor speed needs one (``1/min`` and ``Hz`` are refused
as ambiguous: revolutions or radians per unit time?)."""


# ---------------------------------------------------------------- the maths, pure


def second_moment(chord: Any, thickness: Any) -> Any:
    """I₀ = b₀ h₀³ / 12 (m⁴), bending in the plane of rotation (across h₀)."""
    return chord * thickness**3 / 12.0


def section_area(chord: Any, thickness: Any) -> Any:
    """A₀ = b₀ h₀ (m²)."""
    return chord * thickness


def bending_stiffness(youngs_modulus: Any, chord: Any, thickness: Any) -> Any:
    """EI₀ = E b₀ h₀³ / 12 (N m²)."""
    return youngs_modulus * second_moment(chord, thickness)


def mass_per_length(density: Any, chord: Any, thickness: Any) -> Any:
    """ρ₀ = ρ b₀ h₀ (kg/m)."""
    return density * section_area(chord, thickness)


def time_scale(rho0: Any, ei0: Any, length: Any) -> Any:
    """T = sqrt(ρ₀ l⁴ / EI₀) (s)."""
    return np.sqrt(rho0 * length**4 / ei0)


def angular_speed(rpm: Any) -> Any:
    """Ω = 2π rpm / 60 (rad/s)."""
    return rpm * (2.0 * math.pi / 60.0)


def rpm_of(omega: Any) -> Any:
    """rpm = 60 Ω / 2π."""
    return omega * (60.0 / (2.0 * math.pi))


def slenderness(length: Any, chord: Any, thickness: Any) -> Any:
    """S = l sqrt(A₀ / I₀) (= l sqrt(12) / h₀)."""
    return length * np.sqrt(section_area(chord, thickness) / second_moment(chord, thickness))


def hertz(omega_t: Any, time_scale_s: Any) -> Any:
    """f = ωT / (2π T) (Hz) from dimensionless frequencies ωT and the time scale T."""
    return omega_t / (2.0 * np.pi * time_scale_s)


# ------------------------------------------------------------------ unit strings


@functools.cache
def registry() -> Any:
    """The pint unit registry (built once; ``rev`` and ``RPM`` added as spellings)."""
    import pint

    ureg: Any = pint.UnitRegistry()
    ureg.define("rev = turn")
    ureg.define("RPM = revolutions_per_minute")
    return ureg


def allowed(name: str) -> str:
    """What field ``name`` accepts, for messages."""
    q = QUANTITY_BY_NAME[name]
    sign = "> 0" if q.positive else ">= 0"
    return (f"{q.dimension} {sign}: a number in {q.unit} or a string with units "
            f"(e.g. {q.example!r})")


def quantity(name: str, value: Any) -> float:
    """One value of physical field ``name`` in its unit (SI; rpm for ``rpm``).

    ``value`` is a number (already in the field's unit) or a string, with or without
    units, read by pint. Refuses bad units, wrong dimensions, non-finite and negative
    values (and zero where it must be positive) naming the field and the value.

    Raises
    ------
    DesignError
    """
    q = QUANTITY_BY_NAME[name]
    if isinstance(value, (bool, np.bool_)):
        raise DesignError(name, value, allowed(name))
    if isinstance(value, str):
        number = _parse(name, value)
    else:
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise DesignError(name, value, allowed(name)) from None
    if not math.isfinite(number) or number < 0 or (q.positive and number == 0):
        raise DesignError(name, value, allowed(name))
    return number


_LEADING_NUMBER = re.compile(rf"\s*{DECIMAL}")
_EXPONENT = re.compile(r"(?:\^|\*\*)\(?-?$")


def quantity_text_problem(text: str) -> str | None:
    """Why ``text`` is not one number followed by a unit (None when it is).

    pint reads juxtaposition as a product and evaluates arithmetic, so ``"3 000 rpm"``
    would be 0 rpm, ``"1 400 N/m"`` 400 N/m and ``"2*1500 rpm"`` 3000 rpm: a value must be
    one plain number (ASCII digits, no digit groups), then nothing or a unit that starts
    with a letter and has digits only in exponents (``kg/m^3``, ``m**2``).
    """
    head = _LEADING_NUMBER.match(text)
    if head is None:
        return ("unknown unit or not a quantity: a value starts with a plain number "
                "(ASCII digits, e.g. '3000 rpm')")
    unit = text[head.end():].strip()
    if not unit:
        return None
    if unit.startswith("1/"):  # a reciprocal unit, "3000 1/min"
        unit = unit[2:]
    if not (unit[:1].isalpha() or unit[:1] in "°/"):  # "18000 °/s", "3000 /min"
        return ("one number, then its unit: no digit groups or arithmetic ('3000 rpm', "
                "not '3 000 rpm' or '2*1500 rpm')")
    for digits in re.finditer(r"[0-9]+", unit):
        if not _EXPONENT.search(unit[:digits.start()]):
            return ("one number, then its unit: digits in a unit only as exponents "
                    "('kg/m^3'), no arithmetic ('1e5 N/m', not '1e5 N/m * 2')")
    return None


def _parse(name: str, text: str) -> float:
    q = QUANTITY_BY_NAME[name]
    ureg = registry()
    problem = quantity_text_problem(text)
    if problem is not None:
        raise DesignError(name, text, allowed(name) + f"; {problem}")
    try:
        parsed = ureg.Quantity(text.strip())
    except Exception:  # pint's parser fails in many ways (an AssertionError for
        # '3000 rpm +'): every one is text that is not a quantity
        raise DesignError(name, text, allowed(name) + "; unknown unit or not a quantity") \
            from None
    if not isinstance(parsed, ureg.Quantity):  # some bare numbers parse to a float
        return float(parsed)
    if parsed.unitless:
        return float(parsed.magnitude)
    if not parsed.is_compatible_with(q.unit):
        raise DesignError(name, text, allowed(name) + f"; {parsed.units:~} is not "
                          f"{q.dimension}")
    if name == "rpm" and not {u for u, _ in parsed.unit_items()} & ANGLES:
        raise DesignError(name, text, allowed(name) + "; a rotor speed needs an angle in its "
                          "unit (rpm, rev/min, rad/s): 1/min or Hz do not say revolutions "
                          "or radians")
    return float(parsed.to(q.unit).magnitude)


def quantities(name: str, values: Any) -> FloatArray:
    """Physical field ``name`` as a float array, shape (B,): NaN (or None) where a row does
    not give it; every other entry through :func:`quantity`."""
    arr = np.atleast_1d(np.asarray(values, dtype=object if _has_strings(values) else None))
    if arr.dtype.kind in "iuf":
        out = arr.astype(np.float64)
        given = ~np.isnan(out)
        bad = given & (~np.isfinite(out) | (out < 0) |
                       ((out == 0) if QUANTITY_BY_NAME[name].positive else False))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DesignError(name, out[i].item(), allowed(name), i)
        return out
    out = np.empty(arr.shape[0], dtype=np.float64)
    for i, v in enumerate(arr):
        if _missing(v):
            out[i] = np.nan
            continue
        try:
            out[i] = quantity(name, v)
        except DesignError as exc:
            raise DesignError(name, exc.value, exc.allowed, i) from None
    return out


def _has_strings(values: Any) -> bool:
    if isinstance(values, str):
        return True
    if isinstance(values, np.ndarray):
        return values.dtype.kind in "OUS"
    if isinstance(values, (list, tuple, pd.Series)):
        return any(isinstance(v, str) for v in values)
    return False


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, (float, np.floating)) and math.isnan(v))


# ---------------------------------------------------------------- columns -> model


@dataclass(frozen=True)
class PhysicalColumns:
    """The physical side of a batch of ``B`` designs (arrays of shape (B,)).

    ``mask`` marks the physical rows; elsewhere every column is NaN. ``columns`` holds
    every field of :data:`OUTPUT_NAMES` in SI units (rpm for ``rpm``): as given, or
    derived from its dimensionless counterpart (r = δl, rpm = 60γ/(2πT), k = β EI₀/l³,
    a = ξl).
    """

    mask: npt.NDArray[np.bool_]
    columns: Mapping[str, FloatArray]

    @property
    def time_scale_s(self) -> FloatArray:
        """T (s), shape (B,), NaN for dimensionless rows."""
        return self.columns["time_scale_s"]

    def frame(self, index: Any = None) -> pd.DataFrame:
        """The columns of :data:`OUTPUT_NAMES` as a DataFrame."""
        return pd.DataFrame({k: self.columns[k] for k in OUTPUT_NAMES}, index=index)

    def hertz(self, frequencies: list[FloatArray]) -> list[FloatArray | None]:
        """Per design, f = ωT / (2πT) in Hz (``None`` for a dimensionless row)."""
        t = self.time_scale_s
        return [hertz(np.asarray(f, dtype=np.float64), t[i]) if self.mask[i] else None
                for i, f in enumerate(frequencies)]

    def row(self, i: int) -> dict[str, float]:
        """Design ``i``'s physical values as plain floats."""
        return {k: float(self.columns[k][i]) for k in OUTPUT_NAMES}


def given_physical(names: Any) -> list[str]:
    """The physical field names among ``names``, in :data:`PHYSICAL_NAMES` order."""
    present = set(names)
    return [n for n in PHYSICAL_NAMES if n in present]


def replaced_by_physical(names: Any) -> set[str]:
    """The dimensionless fields that the physical fields among ``names`` replace (their
    counterparts, and ``slenderness`` whenever a blade is given)."""
    physical = given_physical(names)
    out = {COUNTERPARTS[n] for n in physical if n in COUNTERPARTS}
    return out | {"slenderness"} if physical else out


def to_model(columns: Mapping[str, Any]) -> tuple[dict[str, Any], PhysicalColumns | None]:
    """Dimensionless columns (for :func:`make_designs`) and the physical side.

    ``columns`` maps field names to scalars or 1-D arrays (broadcast together); physical
    fields are replaced by their dimensionless counterparts in the rows that give them,
    other fields pass unchanged. Without any physical field the columns are returned as
    they are and the physical side is ``None``.

    Raises
    ------
    DesignError
        A bad physical value (unit, dimension, sign), a physical row without the whole
        blade (:data:`BLADE`), a field given both ways in one row (naming both), or a spring
        beyond the blade tip.
    """
    physical = given_physical(columns)
    if not physical:
        return dict(columns), None
    size = 1
    for k, v in columns.items():
        count = 1 if isinstance(v, str) or np.ndim(v) == 0 else len(v)
        if count != 1:
            if size not in (1, count):
                raise DesignError(k, f"<{count} values>",
                                  f"of the same length as the others ({size})")
            size = count
    phys = {n: np.broadcast_to(quantities(n, columns[n]), (size,)).copy() for n in physical}
    mask = np.zeros(size, dtype=bool)
    for arr in phys.values():
        mask |= ~np.isnan(arr)
    nan = np.full(size, np.nan)
    blade = {n: phys.get(n, nan) for n in BLADE}
    for n in BLADE:
        missing = mask & np.isnan(blade[n])
        if missing.any():
            i = int(np.flatnonzero(missing)[0])
            first = next(p for p in physical if not np.isnan(phys[p][i]))
            raise DesignError(n, NO_VALUE, f"needed with {first}: a physical design gives "
                              f"the whole blade ({', '.join(BLADE)})", i)

    out: dict[str, Any] = {k: v for k, v in columns.items() if k not in PHYSICAL_NAMES}
    length, chord, thick = blade["blade_length"], blade["chord"], blade["thickness"]
    ei0 = bending_stiffness(blade["youngs_modulus"], chord, thick)
    rho0 = mass_per_length(blade["density"], chord, thick)
    with np.errstate(all="ignore"):  # extremes are refused below, by name
        t = time_scale(rho0, ei0, length)
    for name, symbol, derived in (("youngs_modulus", "EI₀", ei0), ("density", "ρ₀", rho0),
                                  ("youngs_modulus", "T = sqrt(ρ₀l⁴/EI₀)", t)):
        # each value may be in range while the blade they make is not (E = 1e300 with
        # ρ = 1e-300: T = 0, every speed γ = 0)
        bad = mask & ~(np.isfinite(derived) & (derived > 0) & (derived < 1e300))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DesignError(name, blade[name][i], "a value that, with the rest of the "
                              f"blade, gives a finite nonzero {symbol} (here "
                              f"{derived[i]:.3g})", i)
    result: dict[str, FloatArray] = {n: np.where(mask, blade[n], np.nan) for n in BLADE}
    result.update(bending_stiffness=np.where(mask, ei0, np.nan),
                  mass_per_length=np.where(mask, rho0, np.nan),
                  time_scale_s=np.where(mask, t, np.nan))

    for name, dimless in COUNTERPARTS.items():
        given = phys.get(name, nan)
        has = ~np.isnan(given)
        other = _dimensionless(out.get(dimless), size, dimless)
        both = has & ~np.isnan(other)
        if both.any():
            i = int(np.flatnonzero(both)[0])
            raise DesignError(name, given[i].item(), f"given without {dimless} "
                              f"(= {other[i]:g}): both set {_symbol(dimless)}, keep one", i)
        if has.any():
            check_position(name, given, length, has)
        value = np.where(has, to_dimensionless(name, given, length, ei0, t), other)
        base = np.where(np.isnan(value), float(FIELD_BY_NAME[dimless].default or 0.0), value)
        if name in phys or dimless in out:
            out[dimless] = base
        result[name] = np.where(mask, np.where(has, given,
                                               to_physical(name, base, length, ei0, t)), np.nan)

    if "slenderness" in columns:
        other = _dimensionless(columns["slenderness"], size, "slenderness")
        both = mask & ~np.isnan(other)
        if both.any():
            i = int(np.flatnonzero(both)[0])
            raise DesignError("slenderness", other[i].item(), "left out of a physical "
                              "design: S = l sqrt(A₀/I₀) follows from blade_length and "
                              f"thickness (here {slenderness(length[i], chord[i], thick[i]):g})",
                              i)
    default_s = float(FIELD_BY_NAME["slenderness"].default or 70.0)
    given_s = _dimensionless(columns.get("slenderness"), size, "slenderness")
    out["slenderness"] = np.where(mask, slenderness(length, chord, thick),
                                  np.where(np.isnan(given_s), default_s, given_s))
    return out, PhysicalColumns(mask, result)


def to_dimensionless(name: str, value: Any, length: Any, ei0: Any, t: Any) -> Any:
    """The dimensionless counterpart of physical field ``name`` (γ, δ, β or ξ)."""
    dimless = COUNTERPARTS[name]
    if dimless == "speed":
        return angular_speed(value) * t
    if dimless == "hub_radius" or dimless.endswith("_position"):
        return value / length
    return value * length**3 / ei0  # spring rates


def to_physical(name: str, value: Any, length: Any, ei0: Any, t: Any) -> Any:
    """Physical field ``name`` from its dimensionless counterpart (inverse of
    :func:`to_dimensionless`)."""
    dimless = COUNTERPARTS[name]
    if dimless == "speed":
        return rpm_of(value / t)
    if dimless == "hub_radius" or dimless.endswith("_position"):
        return value * length
    return value * ei0 / length**3


def check_position(name: str, distance: FloatArray, length: FloatArray,
                   rows: npt.NDArray[np.bool_]) -> None:
    """A spring distance must lie on the blade (0 < a <= l)."""
    if not name.endswith("_distance"):
        return
    bad = rows & (distance > length)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DesignError(name, distance[i].item(), f"on the blade: 0 < {name} <= "
                          f"blade_length ({length[i]:g} m)", i)


def _dimensionless(values: Any, size: int, name: str) -> FloatArray:
    """A dimensionless column as floats, NaN where absent (validation comes later)."""
    if values is None:
        return np.full(size, np.nan)
    arr = np.atleast_1d(np.asarray(values, dtype=object))
    floats = np.array([np.nan if _missing(v) else _float(name, v) for v in arr], dtype=float)
    return np.broadcast_to(floats, (size,)).copy()


def _float(name: str, v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise DesignError(name, v, FIELD_BY_NAME[name].allowed) from None


def _symbol(name: str) -> str:
    return FIELD_BY_NAME[name].symbol or name


# ---------------------------------------------------------------- batch builders


def physical_designs(**columns: Any) -> tuple[DesignBatch, PhysicalColumns | None]:
    """:func:`make_designs` for columns that may be physical (see :func:`to_model`)."""
    model, phys = to_model(columns)
    return make_designs(**model), phys


def frame_designs(frame: pd.DataFrame) -> tuple[pd.DataFrame, PhysicalColumns | None]:
    """A design table with physical columns turned into dimensionless ones.

    Returns the table for :func:`pipeline.model.parameters.designs_from_frame` (physical
    columns dropped, their counterparts filled in the physical rows) and the physical side
    (``None`` when the table has no physical column).
    """
    physical = given_physical(frame.columns)
    if not physical:
        return frame, None
    columns = {c: frame[c].to_numpy() for c in frame.columns}
    model, phys = to_model(columns)
    out = frame.drop(columns=physical)
    for name in {*COUNTERPARTS.values(), "slenderness"}:
        if name in model:
            out[name] = np.broadcast_to(np.asarray(model[name]), (len(frame),))
    return out, phys
