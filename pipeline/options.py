"""Checks of parsed TOML shared by study files and search files.

:class:`TomlChecks` is the one place where a TOML value is checked: keys against their
allowed set (with a "did you mean" hint), types, integer ranges, parameter values against
the model's ranges, and the two option tables every study and search file may carry,
``[model]`` (:meth:`TomlChecks.model_table`) and ``[store]``
(:meth:`TomlChecks.store_table`). Every failure is an :attr:`TomlChecks.error` naming the
file, the dotted key and the offending value.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import NO_VALUE, DesignError, StudyError
from pipeline.metrics import DEFAULT_EXCITATION_THRESHOLD, MetricOptions
from pipeline.model.parameters import (
    DEFAULT_N_MODES,
    FIELD_BY_NAME,
    FIELDS,
    MAX_N_BLADES,
    METHODS,
    PARAMETER_NAMES,
    make_designs,
)
from pipeline.model.units import (
    BLADE,
    COUNTERPARTS,
    PHYSICAL_NAMES,
    quantities,
    quantity,
    replaced_by_physical,
)

DERIVED = "blades_per_packet"
"""The one derived parameter a file may give instead of ``n_blades`` (m = n / n_p)."""
STUDY_PARAMETERS: tuple[str, ...] = (*PARAMETER_NAMES, DERIVED, *PHYSICAL_NAMES)
INT_PARAMETERS = frozenset({f.name for f in FIELDS if f.kind == "int"} | {DERIVED})
STR_PARAMETERS = frozenset(f.name for f in FIELDS if f.kind == "str")

MODEL_KEYS = ("basis", "n_modes", "method", "quadrature_order")
STORE_KEYS = ("n_sets", "cluster_tolerance", "resonance_orders", "mode_shapes",
              "excitation_threshold", "mode_forces")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


@dataclass(frozen=True)
class ModelTable:
    """The ``[model]`` table, checked: basis and n_modes as given (``None`` if absent)."""

    basis: str | None
    n_modes: int | None
    method: str
    quadrature_order: int | None


class TomlChecks:
    """Checks of parsed TOML tables shared by the study parser and the search parser.

    Every failure is an :attr:`error` (a :class:`StudyError` class) naming ``source``, the
    dotted key and the offending value.
    """

    error: type[StudyError] = StudyError

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, value: object, problem: str) -> StudyError:
        return self.error(self.source, key, value, problem)

    # -- types -------------------------------------------------------------------

    def coerce(self, key: str, pname: str, value: object) -> Any:
        """A parameter value of the right type (range checks come later); a physical
        value (number or string with units) in its SI unit."""
        if pname in PHYSICAL_NAMES:
            try:
                return quantity(pname, value)
            except DesignError as exc:
                raise self.fail(key, value, f"must be {exc.allowed}") from None
        if pname in STR_PARAMETERS:
            if not isinstance(value, str):
                raise self.fail(key, value, f"must be a string: {FIELD_BY_NAME[pname].allowed}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, value, "must be a number")
        if pname in INT_PARAMETERS:
            if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
                raise self.fail(key, value, "must be an integer")
            return int(value)
        return float(value)

    def name(self, value: object) -> str:
        if not isinstance(value, str) or not NAME_RE.fullmatch(value):
            raise self.fail("name", value, "must be 1-128 characters of letters, digits, "
                            "'.', '_' or '-', starting with a letter or digit")
        return value

    def check_keys(self, prefix: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
        for key in table:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise self.fail(prefix + key, table[key],
                                f"unknown key{hint}; allowed: {', '.join(allowed)}")

    def table(self, key: str, value: object) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, value, "must be a table")
        return value

    def integer(self, key: str, value: object, low: int, high: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, value, "must be an integer")
        if value < low or (high is not None and value > high):
            rng = f">= {low}" if high is None else f"between {low} and {high}"
            raise self.fail(key, value, f"must be an integer {rng}")
        return value

    def number(self, key: str, value: object) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise self.fail(key, value, "must be a finite number")
        return float(value)

    # -- parameters ----------------------------------------------------------------

    def parameter_name(self, name: str, key: str) -> None:
        if name not in STUDY_PARAMETERS:
            close = difflib.get_close_matches(name, STUDY_PARAMETERS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.fail(key, NO_VALUE, f"unknown parameter {name!r}{hint}; known: "
                            + ", ".join(STUDY_PARAMETERS))

    def validate(self, key: str, pname: str, values: Any) -> Any:
        """Check values (a sequence or array) against the parameter's allowed range, via
        :func:`pipeline.model.make_designs`; returns them unchanged."""
        try:
            if pname in PHYSICAL_NAMES:
                quantities(pname, values)
            elif pname == "n_packets":
                make_designs(n_packets=values, n_blades=values)
            elif pname == "n_blades":
                make_designs(n_blades=values, n_packets=1)
            elif pname == DERIVED:
                arr = np.asarray(values)
                bad = (arr < 1) | (arr > MAX_N_BLADES)
                if np.any(bad):
                    raise DesignError(pname, arr[np.flatnonzero(bad)[0]].item(),
                                      f"integer, 1 <= m <= {MAX_N_BLADES}")
            elif pname == "n_modes":
                make_designs(n_modes=values, basis="cantilever")
            else:
                make_designs(**{pname: values})
        except DesignError as exc:
            raise self.fail(key, exc.value, f"must be {exc.allowed}") from None
        return values

    def scalar(self, key: str, pname: str, value: object) -> Any:
        """A validated single value of parameter ``pname``."""
        return self.validate(key, pname, np.array([self.coerce(key, pname, value)]))[0].item()

    def check_physical(self, given: Mapping[str, str]) -> set[str]:
        """Physical fields among ``given`` (parameter name -> its dotted key): none given
        both ways, the whole blade given with any of them. Returns the dimensionless
        names they replace (no default is filled in for those)."""
        for name, dimless in COUNTERPARTS.items():
            if name in given and dimless in given:
                raise self.fail(given[name], NO_VALUE, f"{name} and {dimless} (at "
                                f"{given[dimless]}) are the same quantity in two units: "
                                "give one")
        physical = [n for n in PHYSICAL_NAMES if n in given]
        if physical and "slenderness" in given:
            raise self.fail(given["slenderness"], NO_VALUE, "a physical design's "
                            "slenderness S = l sqrt(A0/I0) follows from blade_length and "
                            f"thickness: remove slenderness (or {physical[0]})")
        missing = [n for n in BLADE if n not in given]
        if physical and missing:
            raise self.fail(given[physical[0]], NO_VALUE, f"a physical design gives the "
                            f"whole blade ({', '.join(BLADE)}); missing: {', '.join(missing)}")
        return replaced_by_physical(given)

    def check_on_blade(self, key: str, name: str, distance: Any, length: Any) -> None:
        """A spring distance from the root (m) must not exceed the blade length
        (``distance`` and ``length`` broadcast: pairs that occur together)."""
        a, ell = np.broadcast_arrays(np.asarray(distance, dtype=float),
                                     np.asarray(length, dtype=float))
        bad = a > ell
        if bad.any():
            i = int(np.flatnonzero(bad.reshape(-1))[0])
            raise self.fail(key, float(a.reshape(-1)[i]), f"{name} must lie on the blade: "
                            f"at most blade_length ({float(ell.reshape(-1)[i]):g} m)")

    # -- option tables -------------------------------------------------------------

    def model_table(self, table: Mapping[str, Any], given: Sequence[str]) -> ModelTable:
        """Check ``[model]``; ``given`` names the parameters set elsewhere in the file
        (``basis`` and ``n_modes`` may be given in one place only)."""
        self.check_keys("model.", table, MODEL_KEYS)
        for k in ("basis", "n_modes"):
            if k in table and k in given:
                raise self.fail(f"model.{k}", table[k], f"{k} is also given under parameters")
        method = table.get("method", "cyclic")
        if method not in METHODS:
            raise self.fail("model.method", method, f"must be one of {', '.join(METHODS)}")
        quad = table.get("quadrature_order")
        if quad is not None:
            quad = self.integer("model.quadrature_order", quad, 2, 400)
        basis = self.scalar("model.basis", "basis", table["basis"]) if "basis" in table \
            else None
        n_modes = None
        if "n_modes" in table:
            n_modes = self.scalar("model.n_modes", "n_modes", table["n_modes"])
        return ModelTable(basis, n_modes, method, quad)

    def check_enriched_modes(self, bases: Sequence[str], modes: Sequence[int | None],
                             key: str) -> None:
        """The enriched basis needs at least 3 functions (two attachment modes + one)."""
        for b in bases:
            for mu in modes:
                mu = DEFAULT_N_MODES[b] if mu is None else int(mu)
                if b == "enriched" and mu < 3:
                    raise self.fail(key, mu, "the enriched basis needs n_modes >= 3")

    def store_table(self, table: Mapping[str, Any], *, max_sets: int | None,
                    mode_shapes: bool = True) -> tuple[MetricOptions, dict[str, Any]]:
        """Check ``[store]``: the metric options and the canonical store dictionary.

        ``max_sets`` bounds ``n_sets`` (the smallest n_modes of the file, if known);
        ``mode_shapes=False`` refuses ``mode_shapes = true`` (searches do not store them).
        """
        self.check_keys("store.", table, STORE_KEYS)
        shapes = table.get("mode_shapes", False)
        if not isinstance(shapes, bool):
            raise self.fail("store.mode_shapes", shapes, "must be true or false")
        if shapes and not mode_shapes:
            raise self.fail("store.mode_shapes", shapes,
                            "searches do not store mode shapes (must be false)")
        kwargs: dict[str, Any] = {}
        if "n_sets" in table:
            kwargs["n_sets"] = self.integer("store.n_sets", table["n_sets"], 1)
        if "resonance_orders" in table:
            orders = table["resonance_orders"]
            if isinstance(orders, list):
                kwargs["resonance_orders"] = [self.integer(f"store.resonance_orders[{i}]", v, 1)
                                              for i, v in enumerate(orders)]
            else:
                kwargs["resonance_orders"] = self.integer("store.resonance_orders", orders, 1)
        for k in ("cluster_tolerance", "excitation_threshold"):
            if k in table:
                kwargs[k] = self.number(f"store.{k}", table[k])
        if "mode_forces" in table:
            if not isinstance(table["mode_forces"], bool):
                raise self.fail("store.mode_forces", table["mode_forces"],
                                "must be true or false")
            kwargs["mode_forces"] = table["mode_forces"]
        for k, v in kwargs.items():
            try:
                MetricOptions(**{k: v})
            except (ValueError, TypeError) as exc:
                raise self.fail(f"store.{k}", v, _problem(exc)) from None
        options = MetricOptions(**kwargs)
        if max_sets is not None and options.n_sets > max_sets:
            raise self.fail("store.n_sets", options.n_sets,
                            f"cannot exceed n_modes ({max_sets}): a design has only "
                            f"n_modes frequency sets")
        store = canonical_store(options, shapes)
        return options, store


def canonical_store(options: MetricOptions, mode_shapes: bool) -> dict[str, Any]:
    """The ``[store]`` part of a definition. Engine orders are K or their list; the
    excitation threshold and ``mode_forces`` appear only when not at their defaults, so
    files that do not use them keep their definition hash."""
    orders = options.resonance_orders
    store: dict[str, Any] = {
        "n_sets": options.n_sets, "cluster_tolerance": options.cluster_tolerance,
        "resonance_orders": list(orders) if isinstance(orders, tuple) else orders,
        "mode_shapes": mode_shapes}
    if options.excitation_threshold != DEFAULT_EXCITATION_THRESHOLD:
        store["excitation_threshold"] = options.excitation_threshold
    if options.mode_forces:
        store["mode_forces"] = True
    return store


def read_text(path: Path, error: type[StudyError], what: str) -> str:
    """The UTF-8 text of a study or search file, or ``error`` naming the file."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(str(path), "<file>", NO_VALUE,
                    f"cannot read {what} file: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8-sig")  # a byte-order mark, as some editors write, skipped
    except UnicodeDecodeError as exc:
        raise error(str(path), "<file>", NO_VALUE, f"not UTF-8 text: {exc}") from None


def parse_toml(text: str, path: str | Path | None, error: type[StudyError]
               ) -> tuple[dict[str, Any], str]:
    """The TOML document in ``text`` and the name messages use for it (``path`` or
    ``"<string>"``); a syntax error is an ``error`` at key ``<toml>``."""
    source = str(path) if path is not None else "<string>"
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise error(source, "<toml>", NO_VALUE, f"TOML syntax error: {exc}") from None


def _problem(exc: Exception) -> str:
    return f"must be {exc.allowed}" if isinstance(exc, DesignError) else str(exc)
