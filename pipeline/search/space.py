"""The search space: the searched parameters, how they combine into designs, and the
checks of a ``[search.space]`` table.

A searched parameter is a :class:`ParamSpec` (a float or integer range, possibly on a log
scale or a step grid, or a set of choices; ``{ divisors = true }`` turns ``n_packets`` or
``blades_per_packet`` into the divisors of ``n_blades``). :func:`design_row` turns a
trial's parameter values and the fixed values into one design (deriving ``n_blades`` or
``n_packets`` from ``blades_per_packet``). :class:`SpaceParser` holds the validation of
parameter values and of the space, used by the search-file parser
(:mod:`pipeline.search.file`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pipeline.errors import NO_VALUE, DesignError
from pipeline.metrics import MetricOptions
from pipeline.model.parameters import BASES, DEFAULT_N_MODES, FIELD_BY_NAME
from pipeline.model.units import physical_designs
from pipeline.options import DERIVED, INT_PARAMETERS, STUDY_PARAMETERS, TomlChecks

SEARCH_PARAMETERS: tuple[str, ...] = STUDY_PARAMETERS
"""What can be searched or fixed: the design parameters and ``blades_per_packet``."""
SPACE_KEYS = ("low", "high", "log", "step", "choices", "divisors")
MAX_GRID_STEPS = 1e9
"""Most steps a float range with ``step`` may have (1e-300 made optuna's decimal grid
fail mid-search)."""


@dataclass(frozen=True)
class ParamSpec:
    """One searched parameter.

    Attributes
    ----------
    name : a design parameter (docs/model.md name) or ``blades_per_packet``
    kind : ``"float"``, ``"int"`` or ``"categorical"``
    low, high : inclusive bounds (float / int kinds)
    log : sample log-uniformly
    step : grid step (``None``: continuous / every integer)
    choices : the values of a categorical parameter (e.g. divisors of ``n_blades``)
    """

    name: str
    kind: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple[Any, ...] = ()

    def distribution(self) -> Any:
        """The optuna distribution of this parameter."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "categorical":
            return CategoricalDistribution(list(self.choices))
        if self.kind == "int":
            assert self.low is not None and self.high is not None
            return IntDistribution(int(self.low), int(self.high), log=self.log,
                                   step=int(self.step or 1))
        assert self.low is not None and self.high is not None
        return FloatDistribution(float(self.low), float(self.high), log=self.log,
                                 step=None if self.step is None else float(self.step))

    def candidates(self, limit: int = 100_000) -> list[Any] | None:
        """Every value the parameter can take, or ``None`` if continuous / too many."""
        if self.kind == "categorical":
            return list(self.choices)
        if self.kind == "int":
            assert self.low is not None and self.high is not None
            step = int(self.step or 1)
            if (int(self.high) - int(self.low)) // step + 1 > limit:
                return None
            return list(range(int(self.low), int(self.high) + 1, step))
        return None

    def contains(self, value: Any) -> bool:
        """Is ``value`` one this parameter can take?"""
        if self.kind == "categorical":
            return any(value == c and type(value) is type(c) for c in self.choices) or (
                isinstance(value, (int, float)) and not isinstance(value, bool)
                and any(isinstance(c, (int, float)) and value == c for c in self.choices))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        assert self.low is not None and self.high is not None
        if not (self.low <= value <= self.high):
            return False
        if self.kind == "int" and (not float(value).is_integer()
                                   or (int(value) - int(self.low)) % int(self.step or 1)):
            return False
        if self.kind == "float" and self.step is not None:
            k = (float(value) - float(self.low)) / float(self.step)
            return abs(k - round(k)) < 1e-8
        return True

    def canonical(self) -> dict[str, Any]:
        if self.kind == "categorical":
            return {"choices": list(self.choices)}
        return {"kind": self.kind, "low": self.low, "high": self.high, "log": self.log,
                "step": self.step}


def divisors_of(n: int) -> list[int]:
    """The divisors of ``n`` (ascending)."""
    return [d for d in range(1, n + 1) if n % d == 0]


def design_row(fixed: Mapping[str, Any], params: Mapping[str, Any], derive: str | None
               ) -> dict[str, Any]:
    """One design's parameter values from the fixed values and a trial's parameters."""
    row = {**fixed, **params}
    m = row.pop(DERIVED, None)
    if derive == "n_blades" and m is not None:
        row["n_blades"] = int(m) * int(row["n_packets"])
    elif derive == "n_packets" and m is not None:
        row["n_packets"] = int(row["n_blades"]) // int(m)
    elif m is not None and "n_packets" in row and "n_blades" not in row:
        row["n_blades"] = int(m) * int(row["n_packets"])
    return {k: v for k, v in row.items() if v is not None}


class _SpaceTables(TomlChecks):
    """The entries of ``[search.space]``: bounds, steps, log scales, choices, divisors."""

    replaced: frozenset[str] = frozenset()
    """Dimensionless fields given in engineering units (no default filled in)."""
    speed_name: str = "speed"
    """The field the operating speeds set (``speed`` or ``rpm``)."""

    # -- space -------------------------------------------------------------------

    def param(self, key: str, pname: str, spec: object, explicit: set[str],
              fixed: Mapping[str, Any]) -> ParamSpec:
        self.parameter_name(pname, key)
        if pname in explicit:
            raise self.fail(key, spec, f"{pname} is also given a fixed value under "
                            "[parameters] or [model]: remove one of the two")
        if isinstance(spec, list):
            spec = {"choices": spec}
        if not isinstance(spec, dict):
            raise self.fail(key, spec, "must be a table {low, high[, log, step]}, "
                            "{choices = [...]}, {divisors = true} or a list of choices")
        self.check_keys(key + ".", spec, SPACE_KEYS)
        if "divisors" in spec:
            return self.divisors(key, pname, spec, explicit, fixed)
        if "choices" in spec:
            extra = [k for k in spec if k != "choices"]
            if extra:
                raise self.fail(f"{key}.{extra[0]}", spec[extra[0]],
                                "choices take no other keys")
            choices = spec["choices"]
            if not isinstance(choices, list) or not choices:
                raise self.fail(f"{key}.choices", choices, "must be a non-empty list")
            values = [self.coerce(f"{key}.choices[{i}]", pname, v) for i, v in
                      enumerate(choices)]
            if len(set(values)) != len(values):
                raise self.fail(f"{key}.choices", choices, "values repeat")
            self.validate(f"{key}.choices", pname, values)
            return ParamSpec(pname, "categorical", choices=tuple(values))
        if pname == "basis":
            raise self.fail(key, spec, f"basis is categorical: give choices = "
                            f"{list(BASES)!r}")
        for k in ("low", "high"):
            if k not in spec:
                raise self.fail(f"{key}.{k}", NO_VALUE, "is required (or give choices)")
        low = self.coerce(f"{key}.low", pname, spec["low"])
        high = self.coerce(f"{key}.high", pname, spec["high"])
        if pname not in INT_PARAMETERS:
            low, high = self.number(f"{key}.low", low), self.number(f"{key}.high", high)
        if not low <= high:
            raise self.fail(f"{key}.high", spec["high"], f"must be >= low ({spec['low']})")
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise self.fail(f"{key}.log", log, "must be true or false")
        if log and low <= 0:
            raise self.fail(f"{key}.low", spec["low"], "a log scale needs low > 0")
        step = spec.get("step")
        if step is not None:
            if log:
                raise self.fail(f"{key}.step", step, "step and log = true cannot be combined")
            if pname in INT_PARAMETERS:
                step = self.integer(f"{key}.step", step, 1)
            else:
                step = self.number(f"{key}.step", step)
                if step <= 0:
                    raise self.fail(f"{key}.step", step, "must be > 0")
                n = (high - low) / step
                if n > MAX_GRID_STEPS:  # optuna's step grid is built in decimals
                    raise self.fail(f"{key}.step", step, f"must cut high - low "
                                    f"({high - low:g}) into at most {MAX_GRID_STEPS:.0e} "
                                    "steps (leave step out for a continuous range)")
                if abs(n - round(n)) > 1e-9 * max(1.0, abs(n)):
                    raise self.fail(f"{key}.step", step, f"must divide high - low "
                                    f"({high - low:g}) into whole steps")
        self.validate(key, pname, [low, high])
        kind = "int" if pname in INT_PARAMETERS else "float"
        return ParamSpec(pname, kind, low=low, high=high, log=log, step=step)

    def divisors(self, key: str, pname: str, spec: Mapping[str, Any], explicit: set[str],
                 fixed: Mapping[str, Any]) -> ParamSpec:
        if pname not in ("n_packets", DERIVED):
            raise self.fail(f"{key}.divisors", spec["divisors"],
                            "divisors is for n_packets or blades_per_packet")
        if spec["divisors"] is not True:
            raise self.fail(f"{key}.divisors", spec["divisors"], "must be true")
        for k in ("log", "step", "choices"):
            if k in spec:
                raise self.fail(f"{key}.{k}", spec[k], "divisors = true takes only low/high")
        if DERIVED in explicit:
            raise self.fail(f"{key}.divisors", True, "blades_per_packet is fixed: give "
                            "n_packets as a range or choices")
        n_blades = int(fixed.get("n_blades", FIELD_BY_NAME["n_blades"].default or 0))
        values = divisors_of(n_blades)
        low = self.coerce(f"{key}.low", pname, spec["low"]) if "low" in spec else 1
        high = self.coerce(f"{key}.high", pname, spec["high"]) if "high" in spec else n_blades
        values = [d for d in values if low <= d <= high]
        if not values:
            raise self.fail(key, dict(spec), f"no divisor of n_blades={n_blades} lies in "
                            f"[{low}, {high}]")
        return ParamSpec(pname, "categorical", choices=tuple(values))


class SpaceParser(_SpaceTables):
    """Checks of parameter values and of the ``[search.space]`` table.

    The base of the search-file parser (:class:`pipeline.search.file._Parser`); every
    failure is a :meth:`fail` naming the file, the dotted key and the value.
    """

    # -- the space as a whole ---------------------------------------------------------

    def structure(self, space: Sequence[ParamSpec], explicit: set[str],
                  fixed: Mapping[str, Any]) -> str | None:
        """How n_blades / n_packets / blades_per_packet fit together; returns ``derive``."""
        by = {p.name: p for p in space}
        key = "search.space."
        if DERIVED in by or DERIVED in explicit:
            if "n_blades" in by:
                raise self.fail(key + "n_blades", NO_VALUE, "give either n_blades or "
                                "blades_per_packet, not both")
            if "n_packets" in by or ("n_packets" in explicit and DERIVED in by):
                if "n_blades" in explicit:
                    raise self.fail("parameters.n_blades", fixed["n_blades"],
                                    "n_blades = blades_per_packet * n_packets is derived "
                                    "here: remove it")
                return "n_blades"
            if DERIVED in by:
                n_blades = int(fixed.get("n_blades", 48))
                values = by[DERIVED].candidates()
                bad = [m for m in (values or []) if n_blades % m]
                if values is None or bad:
                    shown = bad[0] if bad else "a range too large to check"
                    raise self.fail(key + DERIVED, shown, f"every blades_per_packet must "
                                    f"divide n_blades={n_blades}; use divisors = true or "
                                    "search n_packets as well")
                return "n_packets"
            return None
        if "n_packets" in by and "n_blades" in by:
            raise self.fail(key + "n_blades", NO_VALUE, "n_blades and n_packets cannot "
                            "both be searched (most pairs are indivisible): search "
                            "blades_per_packet and n_packets instead")
        if "n_packets" in by:
            n_blades = int(fixed.get("n_blades", 48))
            values = by["n_packets"].candidates()
            bad = [v for v in (values or []) if n_blades % v]
            if values is None or bad:
                raise self.fail(key + "n_packets", bad[0] if bad else NO_VALUE,
                                f"every n_packets must divide n_blades={n_blades}; use "
                                "n_packets = { divisors = true } (optionally with low/high)")
        if "n_blades" in by:
            n_packets = int(fixed.get("n_packets", 8))
            values = by["n_blades"].candidates()
            bad = [v for v in (values or []) if v % n_packets]
            if values is None or bad:
                raise self.fail(key + "n_blades", bad[0] if bad else NO_VALUE,
                                f"every n_blades must be a multiple of n_packets={n_packets}; "
                                f"use step = {n_packets} from a multiple, or search "
                                "blades_per_packet")
        return None

    def trim_fixed(self, fixed: Mapping[str, Any], space: Sequence[ParamSpec],
                   derive: str | None, explicit: set[str], speeds: Sequence[float] | None
                   ) -> dict[str, Any]:
        """All fixed values (defaults filled in) minus the searched and derived ones.

        A fixed ``blades_per_packet`` stays only when ``n_blades`` is derived from it (and
        a searched ``n_packets``); with a fixed ``n_packets`` too it becomes ``n_blades``.
        """
        out = dict(fixed)
        for f in FIELD_BY_NAME.values():
            if f.name in self.replaced:  # given in engineering units
                continue
            if f.name not in out and f.default is not None:
                out[f.name] = f.default
        searched = {p.name for p in space}
        if DERIVED in explicit and derive is None:
            out["n_blades"] = int(out.pop(DERIVED)) * int(out["n_packets"])
        for name in searched:
            out.pop(name, None)
        if derive is not None:
            out.pop(derive, None)
        if "basis" in searched and "n_modes" not in explicit:
            out.pop("n_modes", None)
        if "n_modes" not in out and "basis" not in searched:
            out["n_modes"] = DEFAULT_N_MODES[str(out["basis"])]
        if speeds is not None:
            out.pop(self.speed_name, None)
        return out

    def check_modes(self, space: Sequence[ParamSpec], fixed: Mapping[str, Any],
                    options: MetricOptions) -> None:
        by = {p.name: p for p in space}
        bases = list(by["basis"].choices) if "basis" in by else [fixed["basis"]]
        if "n_modes" in by:
            low = int(min(by["n_modes"].candidates() or [by["n_modes"].low or 1]))
            key = "search.space.n_modes"
            modes = [low]
        elif "n_modes" in fixed:
            modes = [int(fixed["n_modes"])]
            key = "model.n_modes"
        else:
            modes = [DEFAULT_N_MODES[b] for b in bases]
            key = "search.space.basis"
        for b in bases:
            for mu in modes:
                if b == "enriched" and mu < 3:
                    raise self.fail(key, mu, "the enriched basis needs n_modes >= 3")
        if options.n_sets > min(modes):
            raise self.fail("store.n_sets", options.n_sets, f"cannot exceed n_modes "
                            f"({min(modes)}): a design has only n_modes frequency sets")

    def check_template(self, space: Sequence[ParamSpec], fixed: Mapping[str, Any],
                       derive: str | None, explicit: set[str],
                       speeds: Sequence[float] | None) -> None:
        """Build the design at the lower corner of the space and validate it."""
        params: dict[str, Any] = {}
        for p in space:
            cands = p.candidates()
            params[p.name] = cands[0] if cands else p.low
        row = design_row(fixed, params, derive)
        if speeds is not None:
            row[self.speed_name] = speeds[0]
        try:
            physical_designs(**row)
        except DesignError as exc:
            f = exc.field
            if any(p.name == f for p in space):
                key, what = f"search.space.{f}", f"the search space's first value {f}"
            else:
                key = f"parameters.{f}"
                what = f"{f}" if f in explicit else f"the default {f}"
            raise self.fail(key, exc.value, f"{what} = {exc.value!r} makes an invalid design:"
                            f" must be {exc.allowed} (set parameters.{f} or search it)"
                            ) from None
