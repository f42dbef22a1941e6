"""Frequency-placement searches: optuna over the design space, batched, stored like studies.

``python -m pipeline search STUDY.toml`` reads a *search file* (a study file with a
``[search]`` table, format in ``docs/search.md``), opens (or resumes) an optuna study and
runs it to its trial budget:

1. **ask** a batch of trials (under a file lock, so that several drivers on one storage
   never exceed the budget), each with every search parameter suggested;
2. **evaluate** the batch in one :func:`pipeline.evaluate.evaluate_frame` call (every
   trial at every operating speed), in this process or on a Dask worker
   (:func:`evaluate_trials`); objectives and constraints are expressions over the result
   columns (:mod:`pipeline.objectives`), aggregated over the operating speeds;
3. **store** one row per trial in a Parquet chunk under ``results/<study>/`` (the grid
   schema plus trial columns, written atomically by :func:`pipeline.storage.write_chunk`);
4. **tell** optuna the values, constraints (``Trial.set_constraint``) and failure reasons.

Crash safety: rows are written before the tell. A driver killed mid-batch leaves RUNNING
trials; the next driver (the same command again) finds the ones no live driver owns
(``_drivers/`` registry), tells those whose rows are already in Parquet from their rows,
and evaluates the others, so every trial ends up told once and stored once.

Results directory layout (``_``-prefixed names are ignored by Parquet readers)::

    results/<study>/
        _search.json          manifest: definition and hash, storage, resolved sampler
        _optuna.journal       default optuna storage (JournalStorage, file backend)
        _search.lock          flock taken to ask / recover trials
        _drivers/<token>.json live drivers and the trials they are running
        _plots/*.png          ``python -m pipeline plot STUDY.toml``
        chunk-<first trial>-<id>.parquet  one file per evaluated batch
"""

from __future__ import annotations

import contextlib
import difflib
import fcntl
import hashlib
import inspect
import json
import math
import os
import re
import secrets
import socket
import sys
import time
import tomllib
import warnings
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as ds

import pipeline
from pipeline.metrics import MetricOptions, metric_schema
from pipeline.objectives import Expression, ExpressionError, expression_names, parse_expression
from pipeline.parameters import (
    BASES,
    DEFAULT_N_MODES,
    FIELD_BY_NAME,
    MAX_N_MODES,
    PARAMETER_NAMES,
    DesignError,
    make_designs,
)
from pipeline.storage import (
    StorageError,
    chunk_files,
    ensure_directory,
    remove_temporaries,
    results_dir,
    write_chunk,
)
from pipeline.studies import NAME_RE, StudyError, canonical_json

SEARCH_FORMAT = 1
"""Version of the canonical search definition (part of its hash)."""

MANIFEST = "_search.json"
JOURNAL = "_optuna.journal"
LOCK = "_search.lock"
DRIVERS = "_drivers"
FIGURES = "_plots"
"""Figure folder, the same as :data:`pipeline.plots.PLOTS_DIR` of grid studies."""

DEFAULT_TRIALS = 100
DEFAULT_SEED = 0
SMALL_BUDGET = 1000
"""``sampler = "auto"`` uses TPE up to this many trials (its cost per trial grows with the
history: about 6 ms at 1k and 34 ms at 3k trials here), CMA-ES / QMC / NSGA-II above."""

MAX_BATCH = 4096
MAX_OPERATING_POINTS = 1000
PENALTY_CONSTRAINT = 1e9
"""Constraint value given to a penalised (failed) trial: infeasible for every constraint."""

STALE_SECONDS = 600.0
"""A driver on another host is presumed dead when its registry file is this old."""

DRIVER_HEARTBEAT = 30.0

SAMPLERS: tuple[str, ...] = ("auto", "tpe", "random", "qmc", "nsga2", "nsga3", "cmaes")
DIRECTIONS: Mapping[str, str] = {"maximize": "maximize", "maximise": "maximize",
                                 "minimize": "minimize", "minimise": "minimize"}
AGGREGATES: tuple[str, ...] = ("worst", "mean", "best")
FAILURE_MODES: Mapping[str, str] = {"fail": "fail", "penalise": "penalise",
                                    "penalize": "penalise"}

TOP_KEYS = ("name", "description", "parameters", "model", "store", "search")
GRID_ONLY_KEYS = ("zip", "sample", "chunk_size", "indivisible")
MODEL_KEYS = ("basis", "n_modes", "method", "quadrature_order")
STORE_KEYS = ("n_sets", "cluster_tolerance", "resonance_orders", "mode_shapes")
SEARCH_KEYS = ("trials", "seed", "sampler", "batch_size", "space", "objectives",
               "constraints", "operating", "enqueue", "on_failure", "penalty")
SPACE_KEYS = ("low", "high", "log", "step", "choices", "divisors")
OBJECTIVE_KEYS = ("name", "metric", "expr", "direction", "aggregate")
CONSTRAINT_KEYS = ("name", "metric", "expr", "aggregate")
OPERATING_KEYS = ("speed",)
METHODS = ("cyclic", "dense")

DERIVED = "blades_per_packet"
SEARCH_PARAMETERS: tuple[str, ...] = (*PARAMETER_NAMES, DERIVED)
INT_PARAMETERS = frozenset({"n_blades", "n_packets", "n_modes", DERIVED})
OPERATING_MARGIN = "operating_margin"
"""Extra objective column with operating speeds: the resonance margin, 0 at a speed next
to an engine-order crossing between samples (see :func:`operating_margin`)."""

LABEL_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")

TRIAL_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("trial_state", pa.large_string()), ("feasible", pa.bool_()), ("penalised", pa.bool_()),
    ("fail_reason", pa.large_string()), ("operating_points", pa.int64()),
)

_NO_VALUE: Any = type("_NoValue", (), {"__repr__": lambda self: "<none>"})()


class SearchError(StudyError):
    """A search file (or search option) that cannot be used.

    A :class:`pipeline.studies.StudyError`: the message names the file, the dotted key
    (``search.space.shroud_stiffness.low``), the offending value and what is allowed.
    """

    def __init__(self, path: str, key: str, value: object, problem: str):
        super().__init__(path, key, value, problem)
        if value is _NO_VALUE:  # our own "no value" marker: say nothing about a value
            ValueError.__init__(self, f"{path}: {key}: {problem}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (SearchError, (self.path, self.key, self.value, self.problem))


# ------------------------------------------------------------------------- definition


@dataclass(frozen=True)
class ParamSpec:
    """One searched parameter.

    Attributes
    ----------
    name : a design parameter (MODEL.md name) or ``blades_per_packet``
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


@dataclass(frozen=True)
class Objective:
    """One objective: an expression, a direction and how operating points combine.

    ``aggregate``: ``"worst"`` (the least favourable operating point: the minimum when
    maximizing, the maximum when minimizing), ``"mean"`` or ``"best"``.
    """

    name: str
    expression: Expression
    direction: str
    aggregate: str = "worst"


@dataclass(frozen=True)
class Constraint:
    """A constraint: feasible when its (aggregated) value is <= 0.

    ``aggregate``: ``"worst"`` (the maximum over operating points) or ``"mean"``.
    """

    name: str
    expression: Expression
    aggregate: str = "worst"


@dataclass(frozen=True, eq=False)
class SearchStudy:
    """A validated search file.

    Attributes
    ----------
    name : results go to ``results/<name>/``; also the optuna study name
    path : the search file (``None`` when parsed from a string)
    definition : canonical JSON-able definition (what is hashed: everything but the trial
        budget and the batch size, which may change between runs of one search)
    definition_hash : sha256 of :func:`pipeline.studies.canonical_json` of ``definition``
    file_sha256 : sha256 of the file's bytes (provenance only)
    fixed : values of the parameters that are not searched (``n_modes`` may be absent:
        the basis default is used)
    space : the searched parameters
    derive : ``"n_blades"`` (= blades_per_packet * n_packets) or ``"n_packets"``
        (= n_blades / blades_per_packet) when ``blades_per_packet`` is searched or fixed
        and something must be derived from it; ``None`` otherwise
    objectives, constraints : see :class:`Objective`, :class:`Constraint`
    speeds : operating speeds (every trial is solved at each), or ``None`` (one point)
    options : stored sets, cluster tolerance, engine orders K
    method, quadrature_order : eigensolver options
    sampler, sampler_options : sampler name (``"auto"`` resolved at the first run) and
        its keyword options
    seed, trials, batch_size : seed, default trial budget (total trials, any state),
        trials per batch (``None``: chosen per sampler and budget)
    on_failure, penalty : ``"fail"`` (failed optuna trial) or ``"penalise"`` (complete
        with the ``penalty`` values, infeasible)
    enqueue : known designs evaluated first (search-parameter values)
    """

    name: str
    path: Path | None
    definition: Mapping[str, Any]
    definition_hash: str
    file_sha256: str
    fixed: Mapping[str, Any]
    space: tuple[ParamSpec, ...]
    derive: str | None
    objectives: tuple[Objective, ...]
    constraints: tuple[Constraint, ...]
    speeds: tuple[float, ...] | None
    options: MetricOptions
    method: str
    quadrature_order: int | None
    sampler: str
    sampler_options: Mapping[str, Any]
    seed: int
    trials: int
    batch_size: int | None
    on_failure: str
    penalty: tuple[float, ...] | None
    enqueue: tuple[Mapping[str, Any], ...]
    kind: str = "search"

    @property
    def source(self) -> str:
        return str(self.path) if self.path is not None else "<string>"

    @property
    def model(self) -> dict[str, Any]:
        """Model options as stored in the provenance."""
        return dict(self.definition["model"])

    @property
    def directions(self) -> list[str]:
        return [o.direction for o in self.objectives]

    @property
    def objective_names(self) -> list[str]:
        return [o.name for o in self.objectives]

    @property
    def distributions(self) -> dict[str, Any]:
        """Optuna distributions of the searched parameters, by name."""
        return {p.name: p.distribution() for p in self.space}

    @property
    def n_points(self) -> int:
        """Operating points per trial."""
        return 1 if self.speeds is None else len(self.speeds)


# ----------------------------------------------------------------------------- parsing


def is_search_file(path: str | Path) -> bool:
    """True when ``path`` is a TOML file with a ``[search]`` table (never raises)."""
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False
    return isinstance(doc.get("search"), dict)


def load_search(path: str | Path) -> SearchStudy:
    """Read and validate the search file at ``path``.

    Raises
    ------
    SearchError
        (a :class:`pipeline.studies.StudyError`) for an unreadable file, a TOML syntax
        error or any invalid key or value, naming the file, the key and the value. Nothing
        is written.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SearchError(str(p), "<file>", _NO_VALUE,
                          f"cannot read search file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SearchError(str(p), "<file>", _NO_VALUE, f"not UTF-8 text: {exc}") from None
    return parse_search(text, path=p)


def parse_search(text: str, *, path: str | Path | None = None,
                 default_name: str | None = None) -> SearchStudy:
    """Validate a search file given as TOML text (``path`` names it in messages).

    Raises
    ------
    SearchError
        See :func:`load_search`.
    """
    source = str(path) if path is not None else "<string>"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SearchError(source, "<toml>", _NO_VALUE, f"TOML syntax error: {exc}") from None
    if default_name is None and path is not None:
        default_name = Path(path).stem
    return _Parser(source).search(doc, text.encode("utf-8"),
                                  None if path is None else Path(path), default_name)


def _divisors(n: int) -> list[int]:
    return [d for d in range(1, n + 1) if n % d == 0]


def _plain(value: Any) -> Any:
    return value.item() if hasattr(value, "item") else value


class _Parser:
    """Turns a parsed TOML document into a :class:`SearchStudy`."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, value: object, problem: str) -> SearchError:
        return SearchError(self.source, key, value, problem)

    # -- small checks ------------------------------------------------------------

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

    def coerce(self, key: str, pname: str, value: object) -> Any:
        """A parameter value of the right type (range checks come later)."""
        if pname == "basis":
            if not isinstance(value, str):
                raise self.fail(key, value, f"must be a string: {' | '.join(BASES)}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, value, "must be a number")
        if pname in INT_PARAMETERS:
            if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
                raise self.fail(key, value, "must be an integer")
            return int(value)
        return float(value)

    def validate_values(self, key: str, pname: str, values: Sequence[Any]) -> None:
        """Check values against the parameter's allowed range (via make_designs)."""
        try:
            if pname == "n_packets":
                make_designs(n_packets=list(values), n_blades=list(values))
            elif pname == "n_blades":
                make_designs(n_blades=list(values), n_packets=1)
            elif pname == DERIVED:
                bad = [v for v in values if v < 1]
                if bad:
                    raise DesignError(pname, bad[0], "integer >= 1")
            elif pname == "n_modes":
                make_designs(n_modes=list(values), basis="cantilever")
            else:
                make_designs(**{pname: list(values)})
        except DesignError as exc:
            raise self.fail(key, exc.value, f"must be {exc.allowed}") from None

    def parameter_name(self, key: str, name: str) -> None:
        if name not in SEARCH_PARAMETERS:
            close = difflib.get_close_matches(name, SEARCH_PARAMETERS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.fail(key, _NO_VALUE, f"unknown parameter {name!r}{hint}; known: "
                            + ", ".join(SEARCH_PARAMETERS))

    def label(self, key: str, value: object) -> str:
        if not isinstance(value, str) or not LABEL_RE.match(value):
            raise self.fail(key, value, "must be an identifier (letters, digits, '_'; "
                            "not starting with a digit)")
        return value

    # -- document ----------------------------------------------------------------

    def search(self, doc: dict[str, Any], raw: bytes, path: Path | None,
               default_name: str | None) -> SearchStudy:
        for key in GRID_ONLY_KEYS:
            if key in doc:
                raise self.fail(key, doc[key], "is a grid-study key; a search file varies "
                                "parameters under [search.space]")
        self.check_keys("", doc, TOP_KEYS)
        if "search" not in doc:
            raise self.fail("search", _NO_VALUE, "a search file needs a [search] table (a "
                            "file without one is a grid study: use `python -m pipeline run`)")
        name = doc.get("name", default_name)
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise self.fail("name", name, "must be 1-128 characters of letters, digits, "
                            "'.', '_' or '-', starting with a letter or digit")
        if "description" in doc and not isinstance(doc["description"], str):
            raise self.fail("description", doc["description"], "must be a string")
        s = self.table("search", doc["search"])
        self.check_keys("search.", s, SEARCH_KEYS)

        params = self.table("parameters", doc.get("parameters", {}))
        model_t = self.table("model", doc.get("model", {}))
        store_t = self.table("store", doc.get("store", {}))
        fixed, explicit = self.fixed(params, model_t)
        self.explicit_speed = fixed.get("speed")
        model = self.model(model_t, fixed)
        options = self.store(store_t)

        if "space" not in s:
            raise self.fail("search.space", _NO_VALUE, "is required: the parameters to "
                            "search, e.g. shroud_position = { low = 0.3, high = 1.0 }")
        space_t = self.table("search.space", s["space"])
        if not space_t:
            raise self.fail("search.space", space_t, "give at least one parameter")
        space = [self.param(f"search.space.{k}", k, v, explicit, fixed)
                 for k, v in space_t.items()]
        speeds = self.operating(s.get("operating"), explicit, space)
        derive = self.structure(space, explicit, fixed)
        fixed = self.trim_fixed(fixed, space, derive, explicit, speeds)
        self.check_modes(space, fixed, options)
        self.check_template(space, fixed, derive, explicit, speeds)

        names = expression_names(options.n_sets)
        if speeds is not None and len(speeds) > 1:
            names = names | {OPERATING_MARGIN}
        objectives = self.objectives(s.get("objectives"), names)
        constraints = self.constraints(s.get("constraints", []), names)
        trials = self.integer("search.trials", s.get("trials", DEFAULT_TRIALS), 1)
        seed = self.integer("search.seed", s.get("seed", DEFAULT_SEED), 0, 2**32 - 1)
        batch = s.get("batch_size")
        if batch is not None:
            batch = self.integer("search.batch_size", batch, 1, MAX_BATCH)
        sampler, sampler_options = self.sampler(s.get("sampler", "auto"), len(objectives),
                                                space)
        on_failure, penalty = self.failure(s, objectives)
        enqueue = self.enqueue(s.get("enqueue", []), space, fixed, derive, speeds)

        definition: dict[str, Any] = {
            "format": SEARCH_FORMAT,
            "kind": "search",
            "name": name,
            "fixed": {k: _plain(v) for k, v in sorted(fixed.items())},
            "space": {p.name: p.canonical() for p in sorted(space, key=lambda p: p.name)},
            "derive": derive,
            "model": model,
            "store": {"n_sets": options.n_sets, "cluster_tolerance": options.cluster_tolerance,
                      "resonance_orders": options.resonance_orders, "mode_shapes": False},
            "operating": None if speeds is None else {"speed": list(speeds)},
            "objectives": [{"name": o.name, "expr": o.expression.text,
                            "direction": o.direction, "aggregate": o.aggregate}
                           for o in objectives],
            "constraints": [{"name": c.name, "expr": c.expression.text,
                             "aggregate": c.aggregate} for c in constraints],
            "sampler": {"name": sampler, "options": dict(sorted(sampler_options.items()))},
            "seed": seed,
            "on_failure": on_failure,
            "penalty": None if penalty is None else list(penalty),
            "enqueue": [dict(sorted(e.items())) for e in enqueue],
        }
        digest = hashlib.sha256(canonical_json(definition).encode()).hexdigest()
        return SearchStudy(
            name=name, path=path, definition=definition, definition_hash=digest,
            file_sha256=hashlib.sha256(raw).hexdigest(), fixed=fixed, space=tuple(space),
            derive=derive, objectives=tuple(objectives), constraints=tuple(constraints),
            speeds=speeds, options=options, method=model["method"],
            quadrature_order=model["quadrature_order"], sampler=sampler,
            sampler_options=sampler_options, seed=seed, trials=trials, batch_size=batch,
            on_failure=on_failure, penalty=penalty, enqueue=tuple(enqueue))

    # -- fixed values, model, store ----------------------------------------------

    def fixed(self, params: Mapping[str, Any], model_t: Mapping[str, Any]
              ) -> tuple[dict[str, Any], set[str]]:
        fixed: dict[str, Any] = {}
        for pname, value in params.items():
            key = f"parameters.{pname}"
            self.parameter_name(key, pname)
            if isinstance(value, (list, dict)):
                raise self.fail(key, value, "a search file takes fixed values under "
                                f"[parameters]; vary {pname} under [search.space]")
            v = self.coerce(key, pname, value)
            self.validate_values(key, pname, [v])
            fixed[pname] = v
        if DERIVED in fixed and "n_blades" in fixed:
            raise self.fail(f"parameters.{DERIVED}", fixed[DERIVED], "give either n_blades "
                            "or blades_per_packet, not both")
        explicit = set(fixed)
        for k in ("basis", "n_modes"):
            if k in model_t and k in fixed:
                raise self.fail(f"model.{k}", model_t[k], f"{k} is also given under "
                                "[parameters]")
            if k in model_t:
                explicit.add(k)
        return fixed, explicit

    def model(self, table: Mapping[str, Any], fixed: dict[str, Any]) -> dict[str, Any]:
        self.check_keys("model.", table, MODEL_KEYS)
        method = table.get("method", "cyclic")
        if method not in METHODS:
            raise self.fail("model.method", method, f"must be one of {', '.join(METHODS)}")
        quad = table.get("quadrature_order")
        if quad is not None:
            quad = self.integer("model.quadrature_order", quad, 2, 400)
        if "basis" in table:
            fixed["basis"] = self.coerce("model.basis", "basis", table["basis"])
            self.validate_values("model.basis", "basis", [fixed["basis"]])
        if "n_modes" in table:
            fixed["n_modes"] = self.integer("model.n_modes", table["n_modes"], 1, MAX_N_MODES)
        return {"basis": fixed.get("basis"), "n_modes": fixed.get("n_modes"),
                "method": method, "quadrature_order": quad}

    def store(self, table: Mapping[str, Any]) -> MetricOptions:
        self.check_keys("store.", table, STORE_KEYS)
        if table.get("mode_shapes", False) is not False:
            raise self.fail("store.mode_shapes", table["mode_shapes"],
                            "searches do not store mode shapes (must be false)")
        kwargs: dict[str, Any] = {}
        for k in ("n_sets", "resonance_orders"):
            if k in table:
                kwargs[k] = self.integer(f"store.{k}", table[k], 1)
        if "cluster_tolerance" in table:
            kwargs["cluster_tolerance"] = self.number("store.cluster_tolerance",
                                                      table["cluster_tolerance"])
        try:
            return MetricOptions(**kwargs)
        except DesignError as exc:
            raise self.fail(f"store.{exc.field}", exc.value, f"must be {exc.allowed}") from None

    # -- space -------------------------------------------------------------------

    def param(self, key: str, pname: str, spec: object, explicit: set[str],
              fixed: Mapping[str, Any]) -> ParamSpec:
        self.parameter_name(key, pname)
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
            self.validate_values(f"{key}.choices", pname, values)
            return ParamSpec(pname, "categorical", choices=tuple(values))
        if pname == "basis":
            raise self.fail(key, spec, f"basis is categorical: give choices = "
                            f"{list(BASES)!r}")
        for k in ("low", "high"):
            if k not in spec:
                raise self.fail(f"{key}.{k}", _NO_VALUE, "is required (or give choices)")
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
                if abs(n - round(n)) > 1e-9 * max(1.0, abs(n)):
                    raise self.fail(f"{key}.step", step, f"must divide high - low "
                                    f"({high - low:g}) into whole steps")
        self.validate_values(key, pname, [low, high])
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
        values = _divisors(n_blades)
        low = self.coerce(f"{key}.low", pname, spec["low"]) if "low" in spec else 1
        high = self.coerce(f"{key}.high", pname, spec["high"]) if "high" in spec else n_blades
        values = [d for d in values if low <= d <= high]
        if not values:
            raise self.fail(key, dict(spec), f"no divisor of n_blades={n_blades} lies in "
                            f"[{low}, {high}]")
        return ParamSpec(pname, "categorical", choices=tuple(values))

    def operating(self, spec: object, explicit: set[str], space: Sequence[ParamSpec]
                  ) -> tuple[float, ...] | None:
        if spec is None:
            return None
        table = self.table("search.operating", spec)
        self.check_keys("search.operating.", table, OPERATING_KEYS)
        if "speed" not in table:
            raise self.fail("search.operating.speed", _NO_VALUE, "is required: a list of "
                            "speeds or {low, high, num}")
        if "speed" in explicit:
            raise self.fail("parameters.speed", self.explicit_speed, "the operating speeds "
                            "(search.operating.speed) replace parameters.speed: remove one")
        if any(p.name == "speed" for p in space):
            raise self.fail("search.space.speed", _NO_VALUE, "speed is given by "
                            "search.operating.speed: remove one")
        key = "search.operating.speed"
        value = table["speed"]
        if isinstance(value, dict):
            self.check_keys(key + ".", value, ("low", "high", "num"))
            for k in ("low", "high", "num"):
                if k not in value:
                    raise self.fail(f"{key}.{k}", _NO_VALUE, "is required")
            low = self.number(f"{key}.low", value["low"])
            high = self.number(f"{key}.high", value["high"])
            num = self.integer(f"{key}.num", value["num"], 1, MAX_OPERATING_POINTS)
            if high < low:
                raise self.fail(f"{key}.high", value["high"], f"must be >= low ({low:g})")
            speeds = [float(v) for v in np.linspace(low, high, num)]
        elif isinstance(value, list):
            if not value or len(value) > MAX_OPERATING_POINTS:
                raise self.fail(key, value, f"give 1 to {MAX_OPERATING_POINTS} speeds")
            speeds = [self.number(f"{key}[{i}]", v) for i, v in enumerate(value)]
        else:
            raise self.fail(key, value, "must be a list of speeds or {low, high, num}")
        if len(set(speeds)) != len(speeds):
            raise self.fail(key, value, "speeds repeat")
        self.validate_values(key, "speed", speeds)
        return tuple(speeds)

    def structure(self, space: Sequence[ParamSpec], explicit: set[str],
                  fixed: Mapping[str, Any]) -> str | None:
        """How n_blades / n_packets / blades_per_packet fit together; returns ``derive``."""
        by = {p.name: p for p in space}
        key = "search.space."
        if DERIVED in by or DERIVED in explicit:
            if "n_blades" in by:
                raise self.fail(key + "n_blades", _NO_VALUE, "give either n_blades or "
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
            raise self.fail(key + "n_blades", _NO_VALUE, "n_blades and n_packets cannot "
                            "both be searched (most pairs are indivisible): search "
                            "blades_per_packet and n_packets instead")
        if "n_packets" in by:
            n_blades = int(fixed.get("n_blades", 48))
            values = by["n_packets"].candidates()
            bad = [v for v in (values or []) if n_blades % v]
            if values is None or bad:
                raise self.fail(key + "n_packets", bad[0] if bad else _NO_VALUE,
                                f"every n_packets must divide n_blades={n_blades}; use "
                                "n_packets = { divisors = true } (optionally with low/high)")
        if "n_blades" in by:
            n_packets = int(fixed.get("n_packets", 8))
            values = by["n_blades"].candidates()
            bad = [v for v in (values or []) if v % n_packets]
            if values is None or bad:
                raise self.fail(key + "n_blades", bad[0] if bad else _NO_VALUE,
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
            out.pop("speed", None)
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
        row = _design_row(fixed, params, derive)
        if speeds is not None:
            row["speed"] = speeds[0]
        try:
            make_designs(**row)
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

    # -- objectives, constraints ---------------------------------------------------

    def expression(self, key: str, spec: Mapping[str, Any], names: frozenset[str]
                   ) -> Expression:
        has_metric, has_expr = "metric" in spec, "expr" in spec
        if has_metric == has_expr:
            raise self.fail(key, dict(spec), "give exactly one of metric (a column name) "
                            "or expr (an expression)")
        text = spec["metric" if has_metric else "expr"]
        sub = f"{key}.{'metric' if has_metric else 'expr'}"
        if has_metric:
            if not isinstance(text, str) or text not in names:
                close = difflib.get_close_matches(str(text), sorted(names), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise self.fail(sub, text, f"not a numeric result column{hint}; known: "
                                + ", ".join(sorted(names)))
        try:
            return parse_expression(text, names)
        except ExpressionError as exc:
            raise self.fail(sub, text, exc.problem) from None

    def objectives(self, spec: object, names: frozenset[str]) -> list[Objective]:
        key = "search.objectives"
        if spec is None:
            raise self.fail(key, _NO_VALUE, "is required: [[search.objectives]] tables with "
                            "metric or expr and direction")
        items = [spec] if isinstance(spec, dict) else spec
        if not isinstance(items, list) or not items \
                or not all(isinstance(i, dict) for i in items):
            raise self.fail(key, spec, "must be one or more [[search.objectives]] tables")
        out: list[Objective] = []
        for i, item in enumerate(items):
            k = f"{key}[{i}]"
            self.check_keys(k + ".", item, OBJECTIVE_KEYS)
            expr = self.expression(k, item, names)
            if "direction" not in item:
                raise self.fail(f"{k}.direction", _NO_VALUE, "is required: maximize or "
                                "minimize")
            direction = item["direction"]
            if not isinstance(direction, str) or direction.lower() not in DIRECTIONS:
                raise self.fail(f"{k}.direction", direction, "must be maximize or minimize")
            aggregate = item.get("aggregate", "worst")
            if aggregate not in AGGREGATES:
                raise self.fail(f"{k}.aggregate", aggregate,
                                f"must be one of {', '.join(AGGREGATES)}")
            default = item["metric"] if "metric" in item else f"objective_{i}"
            name = self.label(f"{k}.name", item.get("name", default))
            if name in {o.name for o in out}:
                raise self.fail(f"{k}.name", name, "objective names must be unique")
            out.append(Objective(name, expr, DIRECTIONS[direction.lower()], aggregate))
        return out

    def constraints(self, spec: object, names: frozenset[str]) -> list[Constraint]:
        key = "search.constraints"
        items = [spec] if isinstance(spec, dict) else spec
        if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
            raise self.fail(key, spec, "must be [[search.constraints]] tables with expr")
        out: list[Constraint] = []
        for i, item in enumerate(items):
            k = f"{key}[{i}]"
            self.check_keys(k + ".", item, CONSTRAINT_KEYS)
            expr = self.expression(k, item, names)
            aggregate = item.get("aggregate", "worst")
            if aggregate not in ("worst", "mean"):
                raise self.fail(f"{k}.aggregate", aggregate, "must be worst or mean")
            name = self.label(f"{k}.name", item.get("name", f"constraint_{i}"))
            if name in {c.name for c in out}:
                raise self.fail(f"{k}.name", name, "constraint names must be unique")
            out.append(Constraint(name, expr, aggregate))
        return out

    # -- sampler, failures, enqueue ------------------------------------------------

    def sampler(self, spec: object, n_objectives: int, space: Sequence[ParamSpec]
                ) -> tuple[str, dict[str, Any]]:
        key = "search.sampler"
        if isinstance(spec, str):
            name, options = spec, {}
        elif isinstance(spec, dict):
            if "name" not in spec:
                raise self.fail(f"{key}.name", _NO_VALUE, f"is required: one of "
                                f"{', '.join(SAMPLERS)}")
            name = spec["name"]
            options = {k: v for k, v in spec.items() if k != "name"}
        else:
            raise self.fail(key, spec, f"must be a sampler name ({', '.join(SAMPLERS)}) or "
                            "a table with name and options")
        if name not in SAMPLERS:
            close = difflib.get_close_matches(str(name), SAMPLERS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.fail(f"{key}.name" if isinstance(spec, dict) else key, name,
                            f"unknown sampler{hint}; allowed: {', '.join(SAMPLERS)}")
        if name == "auto" and options:
            first = next(iter(options))
            raise self.fail(f"{key}.{first}", options[first], "sampler options need an "
                            "explicit sampler name")
        if name in ("nsga2", "nsga3") and n_objectives < 2 and name == "nsga3":
            raise self.fail(key, name, "nsga3 is for several objectives")
        if name == "cmaes":
            if n_objectives > 1:
                raise self.fail(key, name, "CMA-ES is single-objective")
            try:
                import cmaes  # noqa: F401
            except ImportError:
                raise self.fail(key, name, "CMA-ES needs the 'cmaes' package, which is not "
                                "installed (pip install cmaes), or use qmc / tpe") from None
        for k, v in options.items():
            if not (isinstance(v, (bool, int, float, str)) or (
                    isinstance(v, list) and all(isinstance(x, (int, float)) for x in v))):
                raise self.fail(f"{key}.{k}", v, "sampler options must be numbers, strings, "
                                "booleans or lists of numbers")
        if name != "auto":
            cls = _sampler_class(name)
            allowed = [p for p in inspect.signature(cls).parameters
                       if p not in ("seed", "constraints_func", "self")]
            for k, v in options.items():
                if k not in allowed:
                    close = difflib.get_close_matches(k, allowed, n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    raise self.fail(f"{key}.{k}", v, f"not an option of {cls.__name__}"
                                    f"{hint}; options: {', '.join(allowed)}")
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    build_sampler(name, options, 0, n_objectives, bool(space))
            except (TypeError, ValueError) as exc:
                raise self.fail(key, dict(options), f"{cls.__name__} rejects these "
                                f"options: {exc}") from None
        return name, dict(options)

    def failure(self, s: Mapping[str, Any], objectives: Sequence[Objective]
                ) -> tuple[str, tuple[float, ...] | None]:
        mode = s.get("on_failure", "fail")
        if mode not in FAILURE_MODES:
            raise self.fail("search.on_failure", mode, "must be fail or penalise")
        mode = FAILURE_MODES[mode]
        raw = s.get("penalty")
        if mode == "fail":
            if raw is not None:
                raise self.fail("search.penalty", raw, "is only used with "
                                "on_failure = \"penalise\"")
            return mode, None
        if raw is None:
            raise self.fail("search.penalty", _NO_VALUE, "on_failure = \"penalise\" needs "
                            "penalty: one value per objective (a bad but finite value)")
        values = raw if isinstance(raw, list) else [raw]
        if len(values) != len(objectives):
            raise self.fail("search.penalty", raw, f"give {len(objectives)} value(s), one per "
                            "objective")
        return mode, tuple(self.number(f"search.penalty[{i}]", v) for i, v in
                           enumerate(values))

    def enqueue(self, spec: object, space: Sequence[ParamSpec], fixed: Mapping[str, Any],
                derive: str | None, speeds: Sequence[float] | None
                ) -> list[dict[str, Any]]:
        key = "search.enqueue"
        items = [spec] if isinstance(spec, dict) else spec
        if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
            raise self.fail(key, spec, "must be [[search.enqueue]] tables of search-parameter "
                            "values")
        by = {p.name: p for p in space}
        out: list[dict[str, Any]] = []
        for i, item in enumerate(items):
            k = f"{key}[{i}]"
            if not item:
                raise self.fail(k, item, "an empty table")
            values: dict[str, Any] = {}
            for pname, v in item.items():
                if pname not in by:
                    close = difflib.get_close_matches(pname, list(by), n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    raise self.fail(f"{k}.{pname}", v, f"not a search parameter{hint}; "
                                    f"searched: {', '.join(by)}")
                value = self.coerce(f"{k}.{pname}", pname, v)
                if not by[pname].contains(value):
                    p = by[pname]
                    allowed = (f"one of {list(p.choices)}" if p.kind == "categorical" else
                               f"in [{p.low}, {p.high}]" + (f" on step {p.step}"
                                                            if p.step else ""))
                    raise self.fail(f"{k}.{pname}", v, f"outside the search space: must be "
                                    f"{allowed}")
                values[pname] = value
            full = {p.name: (values[p.name] if p.name in values else
                             (p.candidates() or [p.low])[0]) for p in space}
            row = _design_row(fixed, full, derive)
            if speeds is not None:
                row["speed"] = speeds[0]
            try:
                make_designs(**row)
            except DesignError as exc:
                raise self.fail(k, item, f"is not a valid design: {exc}") from None
            out.append(values)
        return out


def _sampler_class(name: str) -> Any:
    import optuna

    return {"tpe": optuna.samplers.TPESampler, "random": optuna.samplers.RandomSampler,
            "qmc": optuna.samplers.QMCSampler, "nsga2": optuna.samplers.NSGAIISampler,
            "nsga3": optuna.samplers.NSGAIIISampler,
            "cmaes": optuna.samplers.CmaEsSampler}[name]


_HAS_SET_CONSTRAINT = True
"""optuna >= 5 records constraints with ``Trial.set_constraint``; older versions read them
through the samplers' ``constraints_func`` (set in :func:`build_sampler`)."""


def _constraints_from_attrs(trial: Any) -> Sequence[float]:
    return list(trial.user_attrs.get("constraints", []))


def build_sampler(name: str, options: Mapping[str, Any], seed: int, n_objectives: int,
                  has_constraints: bool = False) -> Any:
    """An optuna sampler by pipeline name (``tpe random qmc nsga2 nsga3 cmaes``).

    Defaults differing from optuna's: TPE is multivariate; QMC is a scrambled Sobol
    sequence (``seed`` then matters); CMA-ES and QMC do not warn about independent
    sampling of categorical parameters (they sample those at random).
    """
    cls = _sampler_class(name)
    kwargs: dict[str, Any] = {"seed": seed}
    if name == "tpe":
        kwargs["multivariate"] = True
    elif name == "qmc":
        kwargs.update(scramble=True, warn_independent_sampling=False,
                      warn_asynchronous_seeding=False)
    elif name == "cmaes":
        kwargs["warn_independent_sampling"] = False
    kwargs.update(options)
    if has_constraints and not _HAS_SET_CONSTRAINT and name in ("tpe", "nsga2", "nsga3"):
        kwargs["constraints_func"] = _constraints_from_attrs  # pragma: no cover
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cls(**kwargs)


def resolve_sampler(search: SearchStudy, budget: int) -> tuple[str, dict[str, Any], str]:
    """The concrete sampler for ``sampler = "auto"``: name, options and the reason."""
    if search.sampler != "auto":
        return search.sampler, dict(search.sampler_options), "given in the search file"
    multi = len(search.objectives) > 1
    if budget <= SMALL_BUDGET:
        why = f"budget {budget} <= {SMALL_BUDGET}"
        return "tpe", {}, why + (" (multi-objective TPE)" if multi else "")
    if multi:
        return "nsga2", {}, f"multi-objective, budget {budget} > {SMALL_BUDGET}"
    categorical = any(p.kind == "categorical" for p in search.space)
    try:
        import cmaes  # noqa: F401

        have_cmaes = True
    except ImportError:
        have_cmaes = False
    if have_cmaes and not categorical and not search.constraints:
        return "cmaes", {}, f"budget {budget} > {SMALL_BUDGET}, continuous space"
    reason = ("categorical parameters" if categorical else "constraints"
              if search.constraints else "the cmaes package is not installed")
    return "qmc", {}, f"budget {budget} > {SMALL_BUDGET}; not CMA-ES: {reason}"


def default_batch_size(sampler: str, options: Mapping[str, Any], budget: int,
                       dimension: int) -> int:
    """Trials per batch when the file gives none.

    A generation for NSGA-II/III (``population_size``), CMA-ES's population
    (4 + 3 ln d); otherwise ``budget // 50`` clipped to 4..128, so that a model-based
    sampler is updated at least ~50 times over the search.
    """
    if sampler in ("nsga2", "nsga3"):
        return int(options.get("population_size", 50))
    if sampler == "cmaes":
        return int(options.get("popsize", 4 + math.floor(3 * math.log(max(dimension, 1)))))
    return int(min(128, max(4, budget // 50)))


# -------------------------------------------------------------------------- evaluation


def _design_row(fixed: Mapping[str, Any], params: Mapping[str, Any], derive: str | None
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


_SCHEMAS: dict[str, pa.Schema] = {}


def result_schema(search: SearchStudy) -> pa.Schema:
    """Arrow schema of a search's Parquet rows (one row per trial).

    ``design_id`` (= trial number), ``trial``, then exactly the columns of a grid study's
    rows (what :func:`pipeline.evaluate.evaluate_frame` returns: the design parameters,
    ``blades_per_packet`` and every metric; probed once on the space's first design, so
    that new model columns follow automatically), then ``trial_state`` (COMPLETE / FAIL),
    ``objective_<name>`` per objective, ``constraint_<name>`` per constraint,
    ``feasible``, ``penalised``, ``fail_reason`` and ``operating_points``.
    """
    cached = _SCHEMAS.get(search.definition_hash)
    if cached is not None:
        return cached
    declared = metric_schema(search.options.n_sets)
    fields = [pa.field("design_id", pa.int64()), pa.field("trial", pa.int64())]
    try:
        from pipeline.evaluate import evaluate_frame

        params = {p.name: (p.candidates() or [p.low])[0] for p in search.space}
        frame = design_frame(search, [(0, params)]).iloc[:1].drop(columns=["_point"])
        out = evaluate_frame(frame, search.options, method=search.method,
                             quadrature_order=search.quadrature_order)
        probed = pa.Table.from_pandas(out, preserve_index=False).schema
        for f in probed:
            if f.name == "design_id":
                continue
            kind = declared.field(f.name).type if f.name in declared.names else f.type
            fields.append(pa.field(f.name, pa.float64() if pa.types.is_null(kind) else kind))
    except Exception:  # fall back to the declared columns (and say nothing: best effort)
        for name in (*PARAMETER_NAMES[:2], DERIVED, *PARAMETER_NAMES[2:]):
            f = FIELD_BY_NAME.get(name)
            if name == DERIVED or (f is not None and f.kind == "int"):
                fields.append(pa.field(name, pa.int64()))
            elif f is not None and f.kind == "str":
                fields.append(pa.field(name, pa.large_string()))
            else:
                fields.append(pa.field(name, pa.float64()))
        fields.extend(declared)
    if search.speeds is not None and len(search.speeds) > 1:
        fields.append(pa.field(OPERATING_MARGIN, pa.float64()))
    fields.append(pa.field("trial_state", pa.large_string()))
    fields.extend(pa.field(f"objective_{o.name}", pa.float64()) for o in search.objectives)
    fields.extend(pa.field(f"constraint_{c.name}", pa.float64()) for c in search.constraints)
    fields.extend(pa.field(n, t) for n, t in TRIAL_COLUMNS if n != "trial_state")
    schema = pa.schema(fields)
    _SCHEMAS[search.definition_hash] = schema
    return schema


def design_frame(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]]
                 ) -> pd.DataFrame:
    """Designs to solve for ``trials`` (number, params): one row per operating point.

    Columns: ``design_id`` (trial number), ``_point`` (operating point index) and the
    design parameters; rows grouped by trial, points in order.
    """
    speeds: Sequence[float | None] = search.speeds if search.speeds is not None else (None,)
    rows = []
    for number, params in trials:
        base = _design_row(search.fixed, params, search.derive)
        for p, speed in enumerate(speeds):
            row = dict(base)
            if speed is not None:
                row["speed"] = speed
            row["design_id"] = int(number)
            row["_point"] = p
            rows.append(row)
    return pd.DataFrame(rows)


def _evaluate(search: SearchStudy, frame: pd.DataFrame) -> tuple[pd.DataFrame | None,
                                                                   dict[int, str]]:
    """evaluate_frame on the whole batch; on an error, trial by trial to isolate it."""
    from pipeline.evaluate import evaluate_frame

    kwargs: dict[str, Any] = {"method": search.method,
                              "quadrature_order": search.quadrature_order}
    try:
        return evaluate_frame(frame, search.options, **kwargs), {}
    except Exception:  # isolate the failing trial(s) below
        pass
    parts, errors = [], {}
    for _, sub in frame.groupby("design_id", sort=False):
        try:
            parts.append(evaluate_frame(sub, search.options, **kwargs))
        except Exception as exc:  # a failed design is a failed trial, never a crash
            errors[int(sub["design_id"].iloc[0])] = f"{type(exc).__name__}: {exc}"
    return (pd.concat(parts) if parts else None), errors


def operating_margin(out: pd.DataFrame, n_trials: int, n_points: int, orders: int
                     ) -> np.ndarray:
    """``resonance_margin`` per row, but 0 where a locus crosses an engine order between
    this operating speed and a neighbouring one.

    ``out`` holds ``n_trials`` blocks of ``n_points`` rows (speeds ascending within a
    block, as :func:`design_frame` builds them). The stored frequencies of a row, sorted,
    give continuous rank curves f_j(γ); if f_j - k·γ changes sign between two consecutive
    speeds, some locus meets the order-k line in between, where the margin is 0, though
    both samples may show a comfortable margin.
    """
    margin = out["resonance_margin"].to_numpy(dtype=float).reshape(n_trials, n_points).copy()
    speed = out["speed"].to_numpy(dtype=float).reshape(n_trials, n_points)
    order = np.argsort(speed, axis=1)
    freqs = out["frequencies"].to_numpy()
    k = np.arange(1, orders + 1, dtype=float)
    for t in range(n_trials):
        rows = [np.sort(np.asarray(freqs[t * n_points + i], dtype=float)) for i in order[t]]
        width = min(len(r) for r in rows)
        if width == 0:
            continue
        f = np.stack([r[:width] for r in rows])  # (P, S), speeds ascending
        g = f[:, :, None] - k[None, None, :] * speed[t, order[t]][:, None, None]
        valid = (f[:-1] > 0) & (f[1:] > 0)
        cross = (np.sign(g[:-1]) != np.sign(g[1:])) & valid[:, :, None]
        hit = cross.any(axis=(1, 2))  # (P-1,): a crossing between point i and i+1
        zero = np.zeros(n_points, dtype=bool)
        zero[:-1] |= hit
        zero[1:] |= hit
        margin[t, order[t][zero]] = 0.0
    return margin.reshape(-1)


def _aggregate(values: np.ndarray, how: str, maximize: bool) -> tuple[np.ndarray, np.ndarray]:
    """Combine (T, P) values over operating points; also the governing point index."""
    worst_low = maximize  # the worst of a maximised quantity is its minimum
    if how == "mean":
        agg = values.mean(axis=1)
        idx = np.argmin(values, axis=1) if worst_low else np.argmax(values, axis=1)
        return agg, idx
    take_min = worst_low if how == "worst" else not worst_low
    idx = np.argmin(values, axis=1) if take_min else np.argmax(values, axis=1)
    return values[np.arange(values.shape[0]), idx], idx


def evaluate_trials(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]]
                    ) -> pd.DataFrame:
    """Solve a batch of trials and measure their objectives: the Dask task of a search.

    Parameters
    ----------
    search : the search
    trials : (trial number, search-parameter values) pairs

    Returns
    -------
    DataFrame, one row per trial in the given order, columns :func:`result_schema`: the
    trial's governing operating point (where its first objective is worst) with every
    parameter and metric, the aggregated objectives and constraints, its state and, for a
    failed or penalised trial, the reason. Never raises for a bad design: an invalid or
    unstable design, or a non-finite objective or constraint, makes a failed trial
    (``trial_state = "FAIL"``) or, with ``on_failure = "penalise"``, a complete trial with
    the penalty values (``penalised = True``, infeasible).
    """
    schema = result_schema(search)
    if not trials:
        return pd.DataFrame({n: pd.Series(dtype=object) for n in schema.names})
    frame = design_frame(search, trials)
    out, errors = _evaluate(search, frame)
    P = search.n_points
    numbers = [int(n) for n, _ in trials]
    ok = [n for n in numbers if n not in errors]
    records: dict[int, dict[str, Any]] = {}
    governing: dict[int, int] = {}
    if out is not None and ok:
        out = out.reset_index(drop=True)
        if P > 1:
            out[OPERATING_MARGIN] = operating_margin(out, len(ok), P,
                                                     search.options.resonance_orders)
        speeds = out["speed"].to_numpy(dtype=float).reshape(len(ok), P)
        stable = out["stable"].to_numpy(dtype=bool).reshape(len(ok), P)
        n_unstable = out["n_unstable"].to_numpy().reshape(len(ok), P)
        size = len(out)
        obj_raw = [o.expression.evaluate(out, size).reshape(len(ok), P)
                   for o in search.objectives]
        con_raw = [c.expression.evaluate(out, size).reshape(len(ok), P)
                   for c in search.constraints]
        obj_vals, obj_idx = [], []
        for o, v in zip(search.objectives, obj_raw, strict=True):
            agg, idx = _aggregate(v, o.aggregate, o.direction == "maximize")
            obj_vals.append(agg)
            obj_idx.append(idx)
        con_vals = [_aggregate(v, "worst" if c.aggregate == "worst" else "mean", False)[0]
                    for c, v in zip(search.constraints, con_raw, strict=True)]
        for t, number in enumerate(ok):
            reason = ""
            point = int(obj_idx[0][t]) if obj_idx else 0
            bad_p = np.flatnonzero(~stable[t])
            if bad_p.size:
                point = int(bad_p[0])
                reason = (f"unstable at speed {speeds[t, point]:g}: "
                          f"{int(n_unstable[t, point])} mode(s) with ω² < 0")
            else:
                labelled: list[tuple[str, str, str, np.ndarray]] = [
                    *(("objective", o.name, o.expression.text, v)
                      for o, v in zip(search.objectives, obj_raw, strict=True)),
                    *(("constraint", c.name, c.expression.text, v)
                      for c, v in zip(search.constraints, con_raw, strict=True))]
                for kind, label, text, v in labelled:
                    nonfinite = np.flatnonzero(~np.isfinite(v[t]))
                    if nonfinite.size and not reason:
                        point = int(nonfinite[0])
                        reason = (f"{kind} {label} = {text} is {v[t, point]} at speed "
                                  f"{speeds[t, point]:g}")
            governing[number] = t * P + point
            records[number] = {
                "reason": reason,
                "values": [float(v[t]) for v in obj_vals],
                "constraints": [float(v[t]) for v in con_vals],
            }
    for number in errors:
        records[number] = {"reason": errors[number], "values": None, "constraints": None}

    rows = []
    design_rows = frame.drop_duplicates("design_id").set_index("design_id")
    for number in numbers:
        rec = records[number]
        if number in governing and out is not None:
            row: dict[str, Any] = {str(k): v for k, v in
                                   out.iloc[governing[number]].to_dict().items()}
        else:
            row = {str(k): v for k, v in design_rows.loc[number].to_dict().items()
                   if not (isinstance(v, float) and math.isnan(v))}
            with contextlib.suppress(Exception):
                row[DERIVED] = int(row["n_blades"]) // int(row["n_packets"])
        row.pop("_point", None)
        row["design_id"] = number
        row["trial"] = number
        reason = rec["reason"]
        failed = bool(reason)
        penalise = failed and search.on_failure == "penalise"
        values: list[float | None]
        cons: list[float | None]
        if failed and not penalise:
            values = [None] * len(search.objectives)
            cons = [None] * len(search.constraints)
        elif penalise:
            assert search.penalty is not None
            values = list(search.penalty)
            cons = [PENALTY_CONSTRAINT] * len(search.constraints)
        else:
            values = list(rec["values"])
            cons = list(rec["constraints"])
        for o, val in zip(search.objectives, values, strict=True):
            row[f"objective_{o.name}"] = val
        for c, val in zip(search.constraints, cons, strict=True):
            row[f"constraint_{c.name}"] = val
        row["trial_state"] = "FAIL" if failed and not penalise else "COMPLETE"
        row["feasible"] = (not failed) and all(x is not None and x <= 0.0 for x in cons)
        row["penalised"] = penalise
        row["fail_reason"] = reason
        row["operating_points"] = P
        rows.append(row)
    result = pd.DataFrame(rows)
    for name in schema.names:
        if name not in result.columns:
            result[name] = None
    return result[list(schema.names)]


def failed_trials(search: SearchStudy, trials: Sequence[tuple[int, Mapping[str, Any]]],
                  reason: str, penalise: bool | None = None) -> pd.DataFrame:
    """Rows for trials whose evaluation could not run at all (a lost Dask task).

    ``penalise`` defaults to the search's ``on_failure``.
    """
    if penalise is None:
        penalise = search.on_failure == "penalise"
    schema = result_schema(search)
    rows = []
    for number, params in trials:
        row: dict[str, Any] = {n: None for n in schema.names}
        row.update(_design_row(search.fixed, params, search.derive))
        row.update(design_id=int(number), trial=int(number), fail_reason=reason,
                   operating_points=search.n_points, feasible=False)
        if penalise:
            assert search.penalty is not None
            row.update({f"objective_{o.name}": v for o, v in
                        zip(search.objectives, search.penalty, strict=True)})
            row.update({f"constraint_{c.name}": PENALTY_CONSTRAINT for c in search.constraints})
            row.update(trial_state="COMPLETE", penalised=True)
        else:
            row.update(trial_state="FAIL", penalised=False)
        rows.append(row)
    return pd.DataFrame(rows, columns=list(schema.names))


# ------------------------------------------------------------------------ results dir


@dataclass(frozen=True)
class _ChunkView:
    """What :func:`pipeline.storage.write_chunk` needs to know about a search batch."""

    search: SearchStudy
    first: int
    stop: int

    @property
    def name(self) -> str:
        return self.search.name

    @property
    def source(self) -> str:
        return self.search.source

    @property
    def path(self) -> Path | None:
        return self.search.path

    @property
    def file_sha256(self) -> str:
        return self.search.file_sha256

    @property
    def definition_hash(self) -> str:
        return self.search.definition_hash

    @property
    def model(self) -> dict[str, Any]:
        return self.search.model

    @property
    def definition(self) -> Mapping[str, Any]:
        return self.search.definition

    def chunk_range(self, index: int) -> tuple[int, int]:
        return self.first, self.stop


def write_trials(search: SearchStudy, rows: pd.DataFrame, directory: Path) -> Path | None:
    """Write one batch of trial rows atomically; the file is named after its first trial.

    A trial belongs to exactly one batch and a batch's file index is its smallest trial
    number, so two batches never share a file name, and re-writing a batch (a recovered
    one) replaces its file instead of adding rows.
    """
    if rows.empty:
        return None
    numbers = rows["design_id"].to_numpy(dtype=np.int64)
    first, last = int(numbers.min()), int(numbers.max())
    view = _ChunkView(search, first, last + 1)
    written = write_chunk(rows, view, first, directory,  # type: ignore[arg-type]
                          reference=result_schema(search))
    return written.path


def stored_trials(directory: Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """The trial rows on disk (only ``columns`` if given), or an empty frame."""
    try:
        files = chunk_files(directory)
    except StorageError:
        return pd.DataFrame(columns=list(columns or ["design_id"]))
    if not files:
        return pd.DataFrame(columns=list(columns or ["design_id"]))
    dataset = ds.dataset([str(f) for f in files], format="parquet")
    cols = None if columns is None else [c for c in columns if c in dataset.schema.names]
    return dataset.to_table(columns=cols).to_pandas()


def _now() -> str:
    import datetime as _dt

    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1, sort_keys=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise StorageError(f"{path} is damaged ({exc}); delete {path.parent} to start the "
                           "search afresh") from None
    return data if isinstance(data, dict) else None


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """Exclusive ``flock`` on ``_search.lock`` (released by the kernel if we die)."""
    path = directory / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise StorageError(f"cannot open {path}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _storage_label(url: str | None, directory: Path) -> str:
    if url is None:
        return f"journal:{directory / JOURNAL}"
    return re.sub(r"://([^:/@]+):[^@/]*@", r"://\1:***@", url)


def open_storage(url: str | None, directory: Path) -> Any:
    """The optuna storage: the journal file under ``directory`` by default.

    ``url`` may be any optuna RDB URL (``sqlite:///...``, ``postgresql://...``), a
    journal file (``journal:PATH`` or a path ending in ``.journal`` / ``.log``), or
    ``:memory:`` (in-process only: no resume, no parallel drivers; for benchmarks).
    """
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if url is None:
        return JournalStorage(JournalFileBackend(str(directory / JOURNAL)))
    if url == ":memory:":
        return optuna.storages.InMemoryStorage()
    if url.startswith("journal:") or url.endswith((".journal", ".log")):
        path = url.removeprefix("journal:")
        return JournalStorage(JournalFileBackend(str(Path(path).absolute())))
    return optuna.storages.RDBStorage(url)


def _clear_stale_journal_lock(directory: Path, hold: float = 1.0) -> None:
    """Remove the journal's lock file left by a killed driver (call when none is alive).

    optuna's symlink lock is held only while one log line is appended (milliseconds); a
    killed holder leaves it behind and every later writer would wait its 30 s grace
    period. A lock that is still the same file after ``hold`` seconds is stale (another
    reader of the journal, e.g. optuna-dashboard, would have released it by then).
    """
    lock = directory / (JOURNAL + ".lock")
    with contextlib.suppress(OSError):
        if not os.path.lexists(lock):
            return
        before = os.lstat(lock)
        time.sleep(max(0.0, hold - (time.time() - before.st_mtime)))
        after = os.lstat(lock)
        if (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns):
            lock.unlink()


def _check_manifest(search: SearchStudy, directory: Path, storage_label: str,
                    budget: int) -> dict[str, Any]:
    """Create the manifest, or check that the directory holds this search (under lock)."""
    path = directory / MANIFEST
    manifest = _read_json(path)
    if manifest is None:
        if chunk_files(directory):
            raise StorageError(f"{directory} holds Parquet files but no {MANIFEST}: it is not "
                               "this search's results directory (a grid study of the same "
                               "name?). Move it away or rename the search.")
        name, options, why = resolve_sampler(search, budget)
        manifest = {
            "kind": "search", "study": search.name,
            "definition_hash": search.definition_hash,
            "package_version": pipeline.__version__,
            "study_file": search.source if search.path is None
            else str(Path(search.source).absolute()),
            "study_file_sha256": search.file_sha256, "created": _now(),
            "storage": storage_label,
            "sampler": {"name": name, "options": options, "why": why},
            "objectives": search.objective_names, "directions": search.directions,
            "constraints": [c.name for c in search.constraints],
            "definition": search.definition,
        }
        _write_json(path, manifest)
        return manifest
    problems = []
    if manifest.get("definition_hash") != search.definition_hash:
        problems.append(f"a different definition of search {manifest.get('study')!r} "
                        f"(from {manifest.get('study_file')}, created "
                        f"{manifest.get('created')})")
    if manifest.get("package_version") != pipeline.__version__:
        problems.append(f"results of package version {manifest.get('package_version')} "
                        f"(this is {pipeline.__version__})")
    if manifest.get("storage") != storage_label:
        problems.append(f"a search stored in {manifest.get('storage')} (this run would use "
                        f"{storage_label}; pass the same --storage)")
    if problems:
        raise StorageError(f"{directory} holds {'; '.join(problems)}. Searches of different "
                           f"definitions never mix: delete {directory} to start afresh, or "
                           "give the changed search a new name (name = \"...\").")
    return manifest


# --------------------------------------------------------------------------- drivers


def _process_start(pid: int) -> float | None:
    try:
        import psutil

        return float(psutil.Process(pid).create_time())
    except Exception:
        return None


@dataclass
class _Driver:
    """This process's entry in ``_drivers/``: who it is and which trials it is running."""

    directory: Path
    token: str = field(default_factory=lambda: secrets.token_hex(8))
    running: set[int] = field(default_factory=set)
    last_write: float = 0.0

    @property
    def path(self) -> Path:
        return self.directory / DRIVERS / f"{self.token}.json"

    def write(self) -> None:
        (self.directory / DRIVERS).mkdir(exist_ok=True)
        _write_json(self.path, {"host": socket.gethostname(), "pid": os.getpid(),
                                "start": _process_start(os.getpid()),
                                "updated": time.time(), "running": sorted(self.running)})
        self.last_write = time.monotonic()

    def heartbeat(self) -> None:
        if time.monotonic() - self.last_write > DRIVER_HEARTBEAT:
            self.write()

    def remove(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink()


def _alive(info: Mapping[str, Any]) -> bool:
    if info.get("host") != socket.gethostname():
        return bool(time.time() - float(info.get("updated", 0.0)) < STALE_SECONDS)
    pid = info.get("pid")
    if not isinstance(pid, int):
        return False
    start = _process_start(pid)
    recorded = info.get("start")
    if start is None:
        return False
    return not (isinstance(recorded, (int, float)) and abs(start - recorded) > 1.0)


def _live_drivers(directory: Path, me: str) -> dict[str, dict[str, Any]]:
    """Live drivers other than ``me``; removes the entries of dead ones (call under lock)."""
    live: dict[str, dict[str, Any]] = {}
    folder = directory / DRIVERS
    if not folder.is_dir():
        return live
    for path in folder.glob("*.json"):
        token = path.stem
        if token == me:
            continue
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = {}
        if isinstance(info, dict) and _alive(info):
            live[token] = info
        else:
            with contextlib.suppress(OSError):
                path.unlink()
    return live


# --------------------------------------------------------------------------- executors


class _Executor(Protocol):
    slots: int

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Any: ...

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]: ...

    def result(self, future: Any) -> pd.DataFrame: ...

    def close(self) -> None: ...


class _InProcess:
    """Evaluates each batch at once in this process (``--workers 1``)."""

    slots = 1

    def __init__(self, search: SearchStudy):
        self.search = search

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(evaluate_trials(self.search, items))
        except Exception as exc:  # evaluate_trials does not raise for designs
            fut.set_exception(exc)
        return fut

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        return [f for f in futures if f.done()]

    def result(self, future: Any) -> pd.DataFrame:
        return future.result()

    def close(self) -> None:
        pass


class _Dask:
    """Batches as Dask tasks on the cluster of :func:`pipeline.scheduling.connect`
    (``--scheduler`` / ``$DASK_SCHEDULER_ADDRESS``, else a LocalCluster of ``workers``
    single-threaded processes with BLAS pinned to one thread), as ``run`` does."""

    def __init__(self, search: SearchStudy, scheduler: str | None, workers: int | None):
        from pipeline.scheduling import RunError, connect, warm_up

        self.stack = contextlib.ExitStack()
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
                self.client, self.where = self.stack.enter_context(connect(scheduler, workers))
            warm_up(self.client)
        except RunError as exc:
            self.stack.close()
            raise StorageError(str(exc)) from None
        threads = self.client.nthreads()
        self.slots = max(1, sum(threads.values()))
        self.search_future = self.client.scatter(search, broadcast=True)

    def submit(self, search: Any, items: list[tuple[int, dict[str, Any]]]) -> Any:
        return self.client.submit(evaluate_trials, self.search_future, items, pure=False,
                                  retries=1)

    def wait(self, futures: Sequence[Any], timeout: float) -> list[Any]:
        # distributed.wait needs a default client; poll the futures of ours instead
        deadline = time.monotonic() + timeout
        pause = 0.001
        while True:
            done = [f for f in futures if f.done()]
            if done or time.monotonic() > deadline:
                return done
            time.sleep(pause)
            pause = min(2 * pause, 0.02)

    def result(self, future: Any) -> pd.DataFrame:
        return future.result()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.stack.close()


def _executor(search: SearchStudy, scheduler: str | None, workers: int | None) -> _Executor:
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if address is None and workers == 1:
        return _InProcess(search)
    return _Dask(search, address, workers)


# ------------------------------------------------------------------------------ runner


@dataclass
class SearchSummary:
    """What a search run ended with.

    Attributes
    ----------
    name, directory, storage : the search, its results directory and optuna storage
    trials : trials in the study (any state); ``complete``, ``failed``, ``penalised``,
        ``feasible`` count them by outcome (from the Parquet rows)
    best : rows (Parquet schema) of the best design (one objective: the best feasible
        trial) or the feasible Pareto front (several), best first by the first objective
    ran : trials evaluated by this run
    sampler : the sampler used and why
    """

    name: str
    directory: Path
    storage: str
    trials: int
    complete: int
    failed: int
    penalised: int
    feasible: int
    best: pd.DataFrame
    ran: int
    sampler: str


def _trial_params(frozen: Any, names: Sequence[str]) -> dict[str, Any] | None:
    params = dict(frozen.params)
    return params if all(n in params for n in names) else None


def pareto_mask(values: np.ndarray, maximize: Sequence[bool]) -> np.ndarray:
    """Non-dominated rows of ``values`` (n, k) for the given directions."""
    v = np.asarray(values, dtype=float) * np.where(np.asarray(maximize), -1.0, 1.0)
    n = v.shape[0]
    keep = np.ones(n, dtype=bool)
    order = np.lexsort(v.T[::-1])
    front: list[int] = []
    for i in order:
        if front:
            f = v[front]
            dominated = np.any(np.all(f <= v[i], axis=1) & np.any(f < v[i], axis=1))
            if dominated:
                keep[i] = False
                continue
        front.append(int(i))
    return keep


def best_rows(search: SearchStudy, frame: pd.DataFrame) -> pd.DataFrame:
    """The best feasible design (one objective) or the feasible Pareto front (several)."""
    cols = [f"objective_{o.name}" for o in search.objectives]
    ok = frame[(frame["trial_state"] == "COMPLETE") & frame["feasible"].astype(bool)
               & ~frame["penalised"].astype(bool)]
    if ok.empty:
        return ok
    first = search.objectives[0]
    ascending = first.direction == "minimize"
    if len(cols) == 1:
        return ok.sort_values([cols[0], "trial"], ascending=[ascending, True]).head(1)
    mask = pareto_mask(ok[cols].to_numpy(), [o.direction == "maximize"
                                             for o in search.objectives])
    return ok[mask].sort_values([cols[0], "trial"], ascending=[ascending, True])


def run_search(search: SearchStudy, *, trials: int | None = None, storage: str | None = None,
               scheduler: str | None = None, workers: int | None = None,
               results_root: str | Path | None = None, progress: bool = True,
               batch_size: int | None = None, out: IO[str] | None = None) -> SearchSummary:
    """Run (or resume) a search to its trial budget and print a summary.

    Parameters
    ----------
    search : from :func:`load_search`
    trials : total trial budget (default: the file's ``trials``); trials of earlier runs,
        any state, count towards it
    storage : optuna storage URL (default: the one recorded by the first run if it has no
        password, else the journal file ``results/<name>/_optuna.journal``; see
        :func:`open_storage`)
    scheduler : Dask scheduler address (default ``$DASK_SCHEDULER_ADDRESS``)
    workers : local cluster processes (default: all cores); ``1`` evaluates in this
        process without Dask (a sequential, reproducible run)
    results_root : default ``$PIPELINE_RESULTS`` or ``results``
    progress : show a tqdm progress bar on stderr
    batch_size : trials per evaluation batch (default: the file's, else
        :func:`default_batch_size`)
    out : where the summary goes (default: stdout)

    Returns
    -------
    SearchSummary

    Raises
    ------
    SearchError
        Bad ``trials`` / ``workers`` / ``batch_size``.
    pipeline.storage.StorageError
        Results directory of another definition or storage, unwritable directory.
    """
    import optuna

    budget = search.trials if trials is None else trials
    for key, value, low in (("--trials", budget, 1), ("--workers", workers, 1),
                            ("batch_size", batch_size, 1)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < low):
            raise SearchError(search.source, key, value, f"must be an integer >= {low}")
    out = sys.stdout if out is None else out
    directory = results_dir(search, results_root)  # type: ignore[arg-type]
    ensure_directory(directory)
    if storage is None:  # a re-run without --storage uses the storage of the first run
        recorded = (_read_json(directory / MANIFEST) or {}).get("storage")
        if isinstance(recorded, str) and recorded != _storage_label(None, directory) \
                and "***" not in recorded and recorded != ":memory:":
            storage = recorded
    label = _storage_label(storage, directory)
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    driver = _Driver(directory)
    executor: _Executor | None = None
    try:
        with _locked(directory):
            manifest = _check_manifest(search, directory, label, budget)
            live = _live_drivers(directory, driver.token)
            if not live:
                remove_temporaries(directory)
                if storage is None:
                    _clear_stale_journal_lock(directory)
            store = open_storage(storage, directory)
            study = optuna.create_study(study_name=search.name, storage=store,
                                        directions=search.directions,  # type: ignore[arg-type]
                                        load_if_exists=True)
            _check_study(search, study)
            existing = study.get_trials(deepcopy=False)
            if not existing and not study.user_attrs.get("enqueued"):
                for params in search.enqueue:
                    study.enqueue_trial(dict(params), user_attrs={"enqueued": True})
                study.set_user_attr("enqueued", True)
            sampler_name = manifest["sampler"]["name"]
            sampler_options = manifest["sampler"]["options"]
            study.sampler = build_sampler(
                sampler_name, sampler_options,
                _driver_seed(search.seed, sampler_name, len(existing), bool(live),
                             driver.token),
                len(search.objectives), bool(search.constraints))
            owned = {n for info in live.values() for n in info.get("running", [])}
            stale = [t for t in existing
                     if t.state == optuna.trial.TrialState.RUNNING and t.number not in owned]
            driver.running |= {t.number for t in stale}
            driver.write()
        dims = len(search.space)
        batch = batch_size or search.batch_size or default_batch_size(
            sampler_name, sampler_options, budget, dims)
        names = [p.name for p in search.space]
        pending = _recover(search, study, directory, stale, names, driver, batch)
        executor = _executor(search, scheduler, workers)
        ran = _loop(search, study, directory, driver, executor, budget, batch, pending,
                    progress)
        _repair_missing_rows(search, study, directory, names)
    finally:
        if executor is not None:
            executor.close()
        driver.remove()
        optuna.logging.set_verbosity(verbosity)
    summary = summarize(search, directory, study, label, ran,
                        f"{sampler_name} ({manifest['sampler'].get('why', '')})")
    print_summary(search, summary, out)
    return summary


def _check_study(search: SearchStudy, study: Any) -> None:
    attrs = study.user_attrs
    if "definition_hash" not in attrs:
        study.set_user_attr("definition_hash", search.definition_hash)
        study.set_user_attr("objectives", search.objective_names)
        study.set_user_attr("constraints", [c.name for c in search.constraints])
        study.set_user_attr("package_version", pipeline.__version__)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            study.set_metric_names(search.objective_names)
    elif attrs["definition_hash"] != search.definition_hash:
        raise StorageError(f"the optuna storage already holds a study named "
                           f"{search.name!r} for a different search definition: give this "
                           "search another name or use another storage")


def _driver_seed(seed: int, sampler: str, n_existing: int, others: bool, token: str) -> int:
    """The seed itself for a fresh sequential run; otherwise one derived from it.

    A resumed run must not replay the random draws of the first one (its first trials
    would repeat), and parallel drivers must not all draw the same points. QMC keeps the
    seed: its sequence position is shared through the storage.
    """
    if sampler == "qmc" or (n_existing == 0 and not others):
        return seed
    text = f"{seed}:{n_existing}:{token if others else ''}"
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def _recover(search: SearchStudy, study: Any, directory: Path, stale: Sequence[Any],
             names: Sequence[str], driver: _Driver, batch: int
             ) -> list[list[tuple[int, dict[str, Any]]]]:
    """Finish trials a dead driver left RUNNING: from their Parquet rows if stored, else
    return them (in batches) for evaluation."""
    if not stale:
        return []
    stored = stored_trials(directory)
    have = set(stored["design_id"].astype(int)) if "design_id" in stored else set()
    todo: list[tuple[int, dict[str, Any]]] = []
    from optuna.trial import TrialState

    for frozen in stale:
        if frozen.number in have:
            row = stored[stored["design_id"] == frozen.number].iloc[0]
            _tell(search, study, _trial_of(study, frozen), row)
            driver.running.discard(frozen.number)
            continue
        params = _trial_params(frozen, names)
        if params is None:
            reason = "interrupted before all its parameters were sampled"
            rows = failed_trials(search, [(frozen.number, dict(frozen.params))], reason,
                                 penalise=False)
            write_trials(search, rows, directory)
            trial = _trial_of(study, frozen)
            trial.set_user_attr("fail_reason", reason)
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            driver.running.discard(frozen.number)
            continue
        todo.append((frozen.number, params))
    driver.write()
    return [todo[i:i + batch] for i in range(0, len(todo), batch)]


def _trial_of(study: Any, frozen: Any) -> Any:
    import optuna

    # optuna has no public way to re-open a RUNNING trial by number; Trial(study, id) is
    # what Study.ask builds.
    return optuna.trial.Trial(study, frozen._trial_id)


def _tell(search: SearchStudy, study: Any, trial: Any, row: Mapping[str, Any] | pd.Series
          ) -> None:
    """Record one evaluated trial in optuna: reason, constraints, values, state."""
    from optuna.trial import TrialState

    reason = row["fail_reason"]
    if isinstance(reason, str) and reason:
        trial.set_user_attr("fail_reason", reason)
        if bool(row["penalised"]):
            trial.set_user_attr("penalised", True)
    if row["trial_state"] == "COMPLETE":
        cons = [float(row[f"constraint_{c.name}"]) for c in search.constraints]
        if search.constraints:
            if _HAS_SET_CONSTRAINT:
                for c, v in zip(search.constraints, cons, strict=True):
                    trial.set_constraint(c.name, v)
            else:  # pragma: no cover - optuna < 5
                trial.set_user_attr("constraints", cons)
        values = [float(row[f"objective_{o.name}"]) for o in search.objectives]
        study.tell(trial, values, state=TrialState.COMPLETE, skip_if_finished=True)
    else:
        study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)


def _ask(search: SearchStudy, study: Any, directory: Path, driver: _Driver, budget: int,
         k: int) -> list[Any]:
    """Up to ``k`` new trials, never more than the budget allows (under the lock)."""
    from optuna.trial import TrialState

    distributions = search.distributions
    with _locked(directory):
        trials = study.get_trials(deepcopy=False)
        waiting = sum(t.state == TrialState.WAITING for t in trials)
        room = budget - len(trials) + waiting
        k = min(k, room)
        if k <= 0:
            return []
        asked = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(k):
                asked.append(study.ask(distributions))
        driver.running |= {t.number for t in asked}
        driver.write()
    return asked


class _Progress:
    """tqdm bar: trials done, best so far, rate."""

    def __init__(self, search: SearchStudy, study: Any, budget: int, enabled: bool):
        from tqdm.auto import tqdm

        done = sum(t.state.is_finished() for t in study.get_trials(deepcopy=False))
        self.search = search
        self.single = len(search.objectives) == 1
        self.maximize = search.objectives[0].direction == "maximize"
        self.best: float | None = None
        self.front = 0
        self.bar = tqdm(total=budget, initial=min(done, budget), unit="trial",
                        desc=search.name, disable=not enabled, dynamic_ncols=True,
                        file=sys.stderr, smoothing=0.1)
        if self.single:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    self.best = float(study.best_value)
            except (ValueError, RuntimeError):
                self.best = None
        self._postfix()

    def _postfix(self) -> None:
        if self.single:
            shown = "-" if self.best is None else f"{self.best:.6g}"
            self.bar.set_postfix_str(f"best {self.search.objectives[0].name}={shown}")
        else:
            self.bar.set_postfix_str(f"feasible={self.front}")

    def update(self, rows: pd.DataFrame) -> None:
        good = rows[(rows["trial_state"] == "COMPLETE") & rows["feasible"].astype(bool)]
        if self.single and not good.empty:
            col = good[f"objective_{self.search.objectives[0].name}"].astype(float)
            v = float(col.max() if self.maximize else col.min())
            if self.best is None or (v > self.best if self.maximize else v < self.best):
                self.best = v
        else:
            self.front += len(good)
        self._postfix()
        self.bar.update(len(rows))

    def close(self) -> None:
        self.bar.close()


def _loop(search: SearchStudy, study: Any, directory: Path, driver: _Driver,
          executor: _Executor, budget: int, batch: int,
          pending: list[list[tuple[int, dict[str, Any]]]], progress: bool) -> int:
    """Keep ``executor.slots`` batches in flight until the budget is asked and told."""
    bar = _Progress(search, study, budget, progress)
    in_flight: dict[Any, tuple[list[tuple[int, dict[str, Any]]], dict[int, Any]]] = {}
    ran = 0
    exhausted = False
    try:
        while True:
            while len(in_flight) < executor.slots and (pending or not exhausted):
                if pending:
                    items = pending.pop(0)
                    handles = {n: None for n, _ in items}
                else:
                    asked = _ask(search, study, directory, driver, budget, batch)
                    if not asked:
                        exhausted = True
                        break
                    items = [(t.number, dict(t.params)) for t in asked]
                    handles = {t.number: t for t in asked}
                fut = executor.submit(search, items)
                in_flight[fut] = (items, handles)
            if not in_flight:
                break
            done = executor.wait(list(in_flight), timeout=DRIVER_HEARTBEAT)
            driver.heartbeat()
            for fut in done:
                items, handles = in_flight.pop(fut)
                try:
                    rows = executor.result(fut)
                except Exception as exc:  # a lost task: its trials fail, the search goes on
                    rows = failed_trials(search, items, f"evaluation task failed: "
                                         f"{type(exc).__name__}: {exc}")
                write_trials(search, rows, directory)
                frozen = None
                for _, row in rows.iterrows():
                    number = int(row["design_id"])
                    trial = handles.get(number)
                    if trial is None:
                        if frozen is None:
                            frozen = {t.number: t for t in study.get_trials(deepcopy=False)}
                        trial = _trial_of(study, frozen[number])
                    _tell(search, study, trial, row)
                driver.running -= set(handles)
                driver.write()
                ran += len(rows)
                bar.update(rows)
    finally:
        bar.close()
    return ran


def _repair_missing_rows(search: SearchStudy, study: Any, directory: Path,
                         names: Sequence[str]) -> None:
    """Write rows for finished trials that have none (e.g. deleted chunk files).

    The finished trials are listed *before* the rows are read: a trial is told only after
    its row is on disk, so every trial finished at the first moment has its row visible at
    the second, and a batch that another driver tells in between is not mistaken for a
    missing one (and written twice).
    """
    finished = [t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]
    stored = stored_trials(directory, ["design_id"])
    have = set(stored["design_id"].astype(int)) if not stored.empty else set()
    missing = [t for t in finished if t.number not in have]
    items = [(t.number, p) for t in missing if (p := _trial_params(t, names)) is not None]
    for i in range(0, len(items), 256):
        write_trials(search, evaluate_trials(search, items[i:i + 256]), directory)


def summarize(search: SearchStudy, directory: Path, study: Any, storage: str, ran: int,
              sampler: str) -> SearchSummary:
    """Counts and best design(s) of a search from its Parquet rows."""
    frame = stored_trials(directory)
    n_trials = len(study.get_trials(deepcopy=False))
    if frame.empty:
        return SearchSummary(search.name, directory, storage, n_trials, 0, 0, 0, 0, frame,
                             ran, sampler)
    state = frame["trial_state"]
    pen = frame["penalised"].astype(bool)
    return SearchSummary(
        name=search.name, directory=directory, storage=storage, trials=n_trials,
        complete=int(((state == "COMPLETE") & ~pen).sum()), failed=int((state == "FAIL").sum()),
        penalised=int(pen.sum()), feasible=int(frame["feasible"].astype(bool).sum()),
        best=best_rows(search, frame), ran=ran, sampler=sampler)


SUMMARY_METRICS = ("resonance_margin", "resonance_order", "set1_min", "set1_max",
                   "set1_clusters", "set1_cluster_gap_min", "stable")


def print_summary(search: SearchStudy, summary: SearchSummary, out: IO[str]) -> None:
    """Human-readable end-of-run report."""
    p = out.write
    p(f"{search.name}: {summary.trials} trials ({summary.complete} complete, "
      f"{summary.failed} failed, {summary.penalised} penalised, {summary.feasible} feasible; "
      f"{summary.ran} run now), sampler {summary.sampler}\n")
    if summary.best.empty:
        p("no feasible design yet\n")
    else:
        what = "best design" if len(search.objectives) == 1 else (
            f"Pareto front: {len(summary.best)} design(s), by "
            f"{search.objectives[0].name}")
        p(f"{what}:\n")
        names = [pname.name for pname in search.space]
        for _, row in summary.best.head(10).iterrows():
            objs = ", ".join(f"{o.name} = {float(row[f'objective_{o.name}']):.6g} "
                             f"({o.direction})" for o in search.objectives)
            p(f"  trial {int(row['trial'])}: {objs}\n")
            p("    parameters: " + ", ".join(f"{n}={_fmt(row[n])}" for n in names) + "\n")
            shown = [m for m in SUMMARY_METRICS if m in row.index]
            extra = [n for o in search.objectives for n in o.expression.names
                     if n not in shown and n not in names]
            metrics = ", ".join(f"{m}={_fmt(row[m])}" for m in [*shown, *dict.fromkeys(extra)])
            at = f" at speed {_fmt(row['speed'])}" if search.speeds is not None else ""
            p(f"    metrics{at}: {metrics}\n")
        if len(summary.best) > 10:
            p(f"  ... {len(summary.best) - 10} more on the front\n")
    src = search.source if search.path is not None else "STUDY.toml"
    p(f"results: {summary.directory} (pandas: pd.read_parquet({str(summary.directory)!r}))\n")
    p(f"plot: python -m pipeline plot {src}\n")
    if summary.storage.startswith("journal:"):
        p(f"dashboard: optuna-dashboard {summary.storage.removeprefix('journal:')}\n")
    else:
        p(f"dashboard: optuna-dashboard {summary.storage}\n")


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return str(_plain(v))


# --------------------------------------------------------------------------------- CLI


def search_main(args: Any) -> int:
    """``python -m pipeline search STUDY.toml [--trials N] [--storage URL] ...``.

    Validation and storage errors are re-raised as :class:`pipeline.cli.UsageError`, which
    the CLI turns into exit status 2 with the message (file, key, value).
    """
    from pipeline.cli import UsageError

    try:
        search = load_search(args.study)
        run_search(search, trials=args.trials, storage=args.storage,
                   scheduler=args.scheduler, workers=args.workers, results_root=args.results,
                   progress=not args.no_progress)
    except (StudyError, StorageError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def plot_search(study: Any, results_root: str | Path | None = None) -> int:
    """``python -m pipeline plot`` for a search: figures into ``results/<name>/_plots/``.

    ``study`` is a :class:`SearchStudy`, a search-file path, a results directory of a
    search, or any object with a ``path`` attribute naming the search file (a
    :class:`pipeline.studies.Study` loaded from it). Prints the files written.
    """
    from pipeline.cli import UsageError
    from pipeline.search_plots import search_figures

    try:
        search = _as_search(study)
        directory = results_dir(search, results_root)  # type: ignore[arg-type]
        if isinstance(study, (str, Path)) and Path(study).is_dir():
            directory = Path(study).absolute()
        for path in search_figures(search, directory):
            print(path)
    except (StudyError, StorageError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _as_search(study: Any) -> SearchStudy:
    if isinstance(study, SearchStudy):
        return study
    if isinstance(study, (str, Path)):
        p = Path(study)
        if p.is_dir():
            manifest = _read_json(p / MANIFEST)
            if manifest is None or "study_file" not in manifest:
                raise StorageError(f"{p} is not a search results directory (no {MANIFEST})")
            return load_search(manifest["study_file"])
        return load_search(p)
    path = getattr(study, "path", None)
    if path is None:
        raise StorageError("plot_search needs a search file or its results directory")
    return load_search(path)


def is_search_results(directory: str | Path) -> bool:
    """True when ``directory`` is a search's results directory (has ``_search.json``)."""
    return (Path(directory) / MANIFEST).is_file()


__all__ = [
    "Constraint", "Objective", "ParamSpec", "SearchError", "SearchStudy", "SearchSummary",
    "best_rows", "build_sampler", "default_batch_size", "design_frame", "evaluate_trials",
    "failed_trials", "is_search_file", "is_search_results", "load_search", "open_storage",
    "operating_margin",
    "pareto_mask", "parse_search", "plot_search", "resolve_sampler", "result_schema",
    "run_search", "search_main", "stored_trials", "summarize", "write_trials",
]

