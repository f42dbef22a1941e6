"""Reading a search file: :func:`load_search` / :func:`parse_search` and their parser.

A search file is a study file with a ``[search]`` table (format in ``docs/search.md``):
fixed values under ``[parameters]`` / ``[model]`` / ``[store]``, the searched parameters
under ``[search.space]``, objectives and constraints (expressions over the result
columns, :mod:`pipeline.search.objectives`), operating speeds, the sampler, the failure policy
and known designs to evaluate first. The parser checks all of it and builds a
:class:`pipeline.search.study.SearchStudy` with its canonical, hashed definition; every
problem is a :class:`pipeline.search.study.SearchError` naming the file, the dotted key
and the value.
"""

from __future__ import annotations

import difflib
import hashlib
import inspect
import math
import re
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import NO_VALUE, DesignError, ExpressionError, SearchError
from pipeline.metrics import MetricOptions
from pipeline.model.units import physical_designs
from pipeline.options import DERIVED, canonical_store, parse_toml, read_text
from pipeline.search.objectives import Expression, expression_names, parse_expression
from pipeline.search.sampler import (
    OPTION_LOWER_BOUNDS,
    SAMPLERS,
    build_sampler,
    sampler_class,
)
from pipeline.search.space import ParamSpec, SpaceParser, design_row
from pipeline.search.study import OPERATING_MARGIN, Constraint, Objective, SearchStudy
from pipeline.storage import canonical_json, plain_value

SEARCH_FORMAT = 1
"""Version of the canonical search definition (part of its hash)."""

DEFAULT_TRIALS = 100
DEFAULT_SEED = 0
MAX_BATCH = 4096
MAX_OPERATING_POINTS = 1000

DIRECTIONS: Mapping[str, str] = {"maximize": "maximize", "maximise": "maximize",
                                 "minimize": "minimize", "minimise": "minimize"}
AGGREGATES: tuple[str, ...] = ("worst", "mean", "best")
FAILURE_MODES: Mapping[str, str] = {"fail": "fail", "penalise": "penalise",
                                    "penalize": "penalise"}

TOP_KEYS = ("name", "description", "parameters", "model", "store", "search")
GRID_ONLY_KEYS = ("zip", "sample", "chunk_size", "indivisible")
SEARCH_KEYS = ("trials", "seed", "sampler", "batch_size", "space", "objectives",
               "constraints", "operating", "enqueue", "on_failure", "penalty")
OBJECTIVE_KEYS = ("name", "metric", "expr", "direction", "aggregate")
CONSTRAINT_KEYS = ("name", "metric", "expr", "aggregate")
OPERATING_KEYS = ("speed", "rpm")

LABEL_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")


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
        (a :class:`pipeline.errors.StudyError`) for an unreadable file, a TOML syntax
        error or any invalid key or value, naming the file, the key and the value. Nothing
        is written.
    """
    p = Path(path)
    return parse_search(read_text(p, SearchError, "search"), path=p)


def parse_search(text: str, *, path: str | Path | None = None,
                 default_name: str | None = None) -> SearchStudy:
    """Validate a search file given as TOML text (``path`` names it in messages).

    Raises
    ------
    SearchError
        See :func:`load_search`.
    """
    doc, source = parse_toml(text, path, SearchError)
    if default_name is None and path is not None:
        default_name = Path(path).stem
    return _Parser(source).search(doc, text.encode("utf-8"),
                                  None if path is None else Path(path), default_name)


class _Goals(SpaceParser):
    """What a search aims at: operating speeds, objectives, constraints and what a
    failed design scores."""

    explicit_speed: Any = None
    """The speed fixed under ``[parameters]``, if any (set by the document parser)."""
    speed_name: str = "speed"
    """The field the operating speeds set (``speed`` or ``rpm``)."""

    # -- small checks ------------------------------------------------------------

    def label(self, key: str, value: object) -> str:
        if not isinstance(value, str) or not LABEL_RE.fullmatch(value):
            raise self.fail(key, value, "must be an identifier (letters, digits, '_'; "
                            "not starting with a digit)")
        return value

    # -- operating points ----------------------------------------------------------

    def operating(self, spec: object, explicit: set[str], space: Sequence[ParamSpec]
                  ) -> tuple[float, ...] | None:
        if spec is None:
            return None
        table = self.table("search.operating", spec)
        self.check_keys("search.operating.", table, OPERATING_KEYS)
        names = [k for k in OPERATING_KEYS if k in table]
        if len(names) != 1:
            raise self.fail("search.operating.speed", NO_VALUE, "is required: a list of "
                            "speeds or {low, high, num} (or rpm = ... in rpm, one of the two)")
        name = self.speed_name = names[0]
        if name in explicit:
            raise self.fail(f"parameters.{name}", self.explicit_speed, "the operating speeds "
                            f"(search.operating.{name}) replace parameters.{name}: "
                            "remove one")
        if any(p.name == name for p in space):
            raise self.fail(f"search.space.{name}", NO_VALUE, f"{name} is given by "
                            f"search.operating.{name}: remove one")
        key = f"search.operating.{name}"
        value = table[name]
        if isinstance(value, dict):
            self.check_keys(key + ".", value, ("low", "high", "num"))
            for k in ("low", "high", "num"):
                if k not in value:
                    raise self.fail(f"{key}.{k}", NO_VALUE, "is required")
            low = self.number(f"{key}.low", self.unit_value(f"{key}.low", name, value["low"]))
            high = self.number(f"{key}.high",
                               self.unit_value(f"{key}.high", name, value["high"]))
            num = self.integer(f"{key}.num", value["num"], 1, MAX_OPERATING_POINTS)
            if high < low:
                raise self.fail(f"{key}.high", value["high"], f"must be >= low ({low:g})")
            if num == 1 and high != low:  # linspace would keep low alone
                raise self.fail(f"{key}.num", num, f"one point cannot span {low:g}..{high:g}: "
                                "give num >= 2, or one speed as a list")
            speeds = [float(v) for v in np.linspace(low, high, num)]
        elif isinstance(value, list):
            if not value or len(value) > MAX_OPERATING_POINTS:
                raise self.fail(key, value, f"give 1 to {MAX_OPERATING_POINTS} speeds")
            speeds = [self.number(f"{key}[{i}]", self.unit_value(f"{key}[{i}]", name, v))
                      for i, v in enumerate(value)]
        else:
            raise self.fail(key, value, "must be a list of speeds or {low, high, num}")
        if len(set(speeds)) != len(speeds):
            raise self.fail(key, value, "speeds repeat")
        self.validate(key, name, speeds)
        return tuple(speeds)

    def springs_on_blade(self, space: Sequence[ParamSpec], fixed: Mapping[str, Any],
                         given: Mapping[str, str]) -> None:
        """The largest spring distance of the search within the shortest blade."""
        by = {p.name: p for p in space}

        def extreme(name: str, pick: Any) -> float:
            if name in fixed:
                return float(fixed[name])
            p = by[name]
            value: Any = pick(p.choices) if p.kind == "categorical" else (
                p.high if pick is max else p.low)
            return float(value)

        for name in ("disc_spring_distance", "shroud_spring_distance"):
            if name in given and "blade_length" in given:
                self.check_on_blade(given[name], name, extreme(name, max),
                                    extreme("blade_length", min))

    def unit_value(self, key: str, name: str, value: object) -> object:
        """An rpm given as a string with units, in rpm (other values unchanged)."""
        return self.coerce(key, name, value) if name == "rpm" and isinstance(value, str) \
            else value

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
            raise self.fail(key, NO_VALUE, "is required: [[search.objectives]] tables with "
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
                raise self.fail(f"{k}.direction", NO_VALUE, "is required: maximize or "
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
            raise self.fail("search.penalty", NO_VALUE, "on_failure = \"penalise\" needs "
                            "penalty: one value per objective (a bad but finite value)")
        values = raw if isinstance(raw, list) else [raw]
        if len(values) != len(objectives):
            raise self.fail("search.penalty", raw, f"give {len(objectives)} value(s), one per "
                            "objective")
        return mode, tuple(self.number(f"search.penalty[{i}]", v) for i, v in
                           enumerate(values))


class _Sampling(_Goals):
    """How a search samples: the optuna sampler and its options, enqueued known designs."""

    # -- sampler and enqueued designs ------------------------------------------------

    def sampler(self, spec: object, n_objectives: int, space: Sequence[ParamSpec]
                ) -> tuple[str, dict[str, Any]]:
        key = "search.sampler"
        if isinstance(spec, str):
            name, options = spec, {}
        elif isinstance(spec, dict):
            if "name" not in spec:
                raise self.fail(f"{key}.name", NO_VALUE, f"is required: one of "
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
            cls = sampler_class(name)
            allowed = [p for p in inspect.signature(cls).parameters
                       if p not in ("seed", "constraints_func", "self")]
            for k, v in options.items():
                if k not in allowed:
                    close = difflib.get_close_matches(k, allowed, n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    takes = (f"options: {', '.join(allowed)}" if allowed
                             else f"{cls.__name__} takes none")
                    seeded = "; the seed is search.seed" if k == "seed" else ""
                    raise self.fail(f"{key}.{k}", v, f"not an option of {cls.__name__}"
                                    f"{hint}; {takes}{seeded}")
            params = inspect.signature(cls).parameters
            for k, v in options.items():
                if "Callable" in str(params[k].annotation):
                    raise self.fail(f"{key}.{k}", v, f"is a function in {cls.__name__}: a "
                                    "search file cannot set it")
                if isinstance(v, float) and not math.isfinite(v):  # not even JSON
                    raise self.fail(f"{key}.{k}", v, "must be a finite number")
                low = OPTION_LOWER_BOUNDS.get((name, k))
                if low is not None and isinstance(v, (int, float)) \
                        and not isinstance(v, bool) and v < low:
                    raise self.fail(f"{key}.{k}", v, f"must be >= {low} ({cls.__name__} "
                                    "would fail on it only mid-search, or ignore it)")
                default = params[k].default
                if default is None or default is inspect.Parameter.empty:
                    # no default to compare with: the annotation, when it is a plain kind
                    kinds = {"bool": False, "int": 0, "float": 0.0}
                    words = str(params[k].annotation).replace("|", " ").split()
                    plain = [w for w in words if w not in ("None", "Optional")]
                    if len(plain) != 1 or plain[0] not in kinds:
                        continue
                    default = kinds[plain[0]]
                if not _same_kind(v, default):
                    raise self.fail(f"{key}.{k}", v, f"must be a {type(default).__name__}, "
                                    f"as {cls.__name__} expects")
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    build_sampler(name, options, 0, n_objectives, bool(space))
            except (TypeError, ValueError) as exc:
                raise self.fail(key, dict(options), f"{cls.__name__} rejects these "
                                f"options: {exc}") from None
        return name, dict(options)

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
            row = design_row(fixed, full, derive)
            if speeds is not None:
                row[self.speed_name] = speeds[0]
            try:
                physical_designs(**row)
            except DesignError as exc:
                raise self.fail(k, item, f"is not a valid design: {exc}") from None
            out.append(values)
        return out


class _Parser(_Sampling):
    """Turns a parsed TOML document into a :class:`SearchStudy`, raising
    :class:`SearchError`."""

    error = SearchError

    # -- document ----------------------------------------------------------------

    def search(self, doc: dict[str, Any], raw: bytes, path: Path | None,
               default_name: str | None) -> SearchStudy:
        for key in GRID_ONLY_KEYS:
            if key in doc:
                raise self.fail(key, doc[key], "is a grid-study key; a search file varies "
                                "parameters under [search.space]")
        self.check_keys("", doc, TOP_KEYS)
        if "search" not in doc:
            raise self.fail("search", NO_VALUE, "a search file needs a [search] table (a "
                            "file without one is a grid study: use `python -m pipeline run`)")
        name = self.name(doc.get("name", default_name))
        if "description" in doc and not isinstance(doc["description"], str):
            raise self.fail("description", doc["description"], "must be a string")
        s = self.table("search", doc["search"])
        self.check_keys("search.", s, SEARCH_KEYS)

        params = self.table("parameters", doc.get("parameters", {}))
        model_t = self.table("model", doc.get("model", {}))
        store_t = self.table("store", doc.get("store", {}))
        fixed, explicit = self.fixed(params, model_t)
        self.explicit_speed = fixed.get("speed", fixed.get("rpm"))
        model = self.model(model_t, fixed)
        options = self.store(store_t)

        if "space" not in s:
            raise self.fail("search.space", NO_VALUE, "is required: the parameters to "
                            "search, e.g. shroud_position = { low = 0.3, high = 1.0 }")
        space_t = self.table("search.space", s["space"])
        if not space_t:
            raise self.fail("search.space", space_t, "give at least one parameter")
        space = [self.param(f"search.space.{k}", k, v, explicit, fixed)
                 for k, v in space_t.items()]
        speeds = self.operating(s.get("operating"), explicit, space)
        given = {k: f"parameters.{k}" for k in explicit}
        given.update({p.name: f"search.space.{p.name}" for p in space})
        if speeds is not None:
            given[self.speed_name] = f"search.operating.{self.speed_name}"
        self.replaced = frozenset(self.check_physical(given))
        self.springs_on_blade(space, fixed, given)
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
        if len(enqueue) > trials:  # they would all run, past the budget
            raise self.fail("search.enqueue", f"{len(enqueue)} designs",
                            f"at most search.trials = {trials} (each is a trial)")

        definition: dict[str, Any] = {
            "format": SEARCH_FORMAT,
            "kind": "search",
            "name": name,
            "fixed": {k: plain_value(v) for k, v in sorted(fixed.items())},
            "space": {p.name: p.canonical() for p in sorted(space, key=lambda p: p.name)},
            "derive": derive,
            "model": model,
            "store": canonical_store(options, False),
            "operating": None if speeds is None else {self.speed_name: list(speeds)},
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
            on_failure=on_failure, penalty=penalty, enqueue=tuple(enqueue),
            speed_name=self.speed_name)

    # -- fixed values, model, store ----------------------------------------------

    def fixed(self, params: Mapping[str, Any], model_t: Mapping[str, Any]
              ) -> tuple[dict[str, Any], set[str]]:
        fixed: dict[str, Any] = {}
        for pname, value in params.items():
            key = f"parameters.{pname}"
            self.parameter_name(pname, key)
            if isinstance(value, (list, dict)):
                raise self.fail(key, value, "a search file takes fixed values under "
                                f"[parameters]; vary {pname} under [search.space]")
            v = self.coerce(key, pname, value)
            self.validate(key, pname, [v])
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
        checked = self.model_table(table, given=list(fixed))
        if checked.basis is not None:
            fixed["basis"] = checked.basis
        if checked.n_modes is not None:
            fixed["n_modes"] = checked.n_modes
        return {"basis": fixed.get("basis"), "n_modes": fixed.get("n_modes"),
                "method": checked.method, "quadrature_order": checked.quadrature_order}

    def store(self, table: Mapping[str, Any]) -> MetricOptions:
        return self.store_table(table, max_sets=None, mode_shapes=False)[0]


def _same_kind(value: object, default: object) -> bool:
    """A sampler option of the type its default has (an int may stand for a float; a
    boolean is no number): what optuna would otherwise only trip over mid-search."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))
