"""Study files: reading and checking a TOML study into a :class:`~pipeline.grid.study.Study`.

:func:`load_study` / :func:`parse_study` are the entry points. Every validation error is a
:class:`pipeline.errors.StudyError` that names the file, the dotted key and the offending
value; nothing is written for a bad study. The checks are in layers: the samples
(:class:`_Samples`), the axes (:class:`_Axes`: lists, ranges, zipped groups, each value
against the model's ranges) and the document (:class:`_Parser`: top-level keys,
``[model]``, ``[store]``, counting the designs and building the canonical definition
that is hashed).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.errors import NO_VALUE, StudyError
from pipeline.grid.study import (
    DEFAULT_CHUNK_SIZE,
    FORMAT_VERSION,
    MAX_AXIS_LENGTH,
    MAX_CHUNK_SIZE,
    MAX_DESIGNS,
    MAX_LHS_POINTS,
    OPERATING_KEYS,
    POLICIES,
    RANGE_FORMS,
    SAMPLE_KEYS,
    SAMPLE_METHODS,
    TOP_KEYS,
    Block,
    SampleSpec,
    Study,
)
from pipeline.metrics import MetricOptions
from pipeline.model.parameters import (
    BASES,
    DEFAULT_BASIS,
    DEFAULT_N_MODES,
    FIELD_BY_NAME,
    PARAMETER_NAMES,
)
from pipeline.model.units import PHYSICAL_NAMES
from pipeline.options import (
    DERIVED,
    INT_PARAMETERS,
    MODEL_KEYS,
    STR_PARAMETERS,
    TomlChecks,
    parse_toml,
    read_text,
)
from pipeline.storage import canonical_json, plain_list, plain_value

MAX_DESIGNS_ENV = "PIPELINE_MAX_DESIGNS"


def max_designs() -> int:
    """The largest study accepted: ``$PIPELINE_MAX_DESIGNS``, else ``MAX_DESIGNS`` (10⁹)."""
    text = os.environ.get(MAX_DESIGNS_ENV)
    if not text:
        return MAX_DESIGNS
    try:
        value = int(text)
    except ValueError:
        raise StudyError(MAX_DESIGNS_ENV, "<environment>", text,
                         "must be an integer number of designs") from None
    if not 1 <= value <= 2**62:
        raise StudyError(MAX_DESIGNS_ENV, "<environment>", text, "must be in 1..2**62")
    return value


def load_study(path: str | Path) -> Study:
    """Read, validate and expand-plan the study file at ``path``.

    Raises
    ------
    StudyError
        Unreadable file, TOML syntax error or any invalid key / value; the message names
        the file, the key and the value. Nothing is written.
    """
    p = Path(path)
    return parse_study(read_text(p, StudyError, "study"), path=p, default_name=p.stem)


def parse_study(text: str, *, path: str | Path | None = None,
                default_name: str | None = None) -> Study:
    """Validate a study given as TOML text (``path`` is only used in messages)."""
    doc, source = parse_toml(text, path, StudyError)
    if default_name is None and path is not None:
        default_name = Path(path).stem
    parser = _Parser(source)
    return parser.study(doc, text.encode("utf-8"), None if path is None else Path(path),
                        default_name)


class _Samples(TomlChecks):
    """``[sample]`` tables: random, Sobol or Latin-hypercube points within checked bounds."""

    def sample(self, key: str, spec: Mapping[str, Any],
               claim: Callable[[str, str], None]) -> tuple[Block, dict[str, Any]]:
        self.check_keys(key + ".", spec, SAMPLE_KEYS)
        for k in ("method", "n", "seed", "ranges"):
            if k not in spec:
                raise self.fail(f"{key}.{k}", NO_VALUE, "is required"
                                + (" (a sample must be reproducible)" if k == "seed" else ""))
        method = spec["method"]
        if method not in SAMPLE_METHODS:
            raise self.fail(f"{key}.method", method, f"must be one of {', '.join(SAMPLE_METHODS)}")
        cap = MAX_LHS_POINTS if method == "lhs" else MAX_AXIS_LENGTH
        n = self.integer(f"{key}.n", spec["n"], 1, cap)
        seed = self.integer(f"{key}.seed", spec["seed"], 0, 2**63 - 1)
        ranges = self.table(f"{key}.ranges", spec["ranges"])
        if not ranges:
            raise self.fail(f"{key}.ranges", ranges, "give at least one parameter range")
        bounds: dict[str, tuple[float, float, str]] = {}
        for pname, r in ranges.items():
            rkey = f"{key}.ranges.{pname}"
            claim(pname, rkey)
            bounds[pname] = self.bounds(rkey, pname, r)
        sample = SampleSpec(method, n, seed, bounds)
        canon = {"sample": method, "n": n, "seed": seed,
                 "ranges": {k: list(v) for k, v in sorted(bounds.items())}}
        return Block("sample", key, tuple(bounds), n, sample=sample), canon

    def bounds(self, key: str, pname: str, r: object) -> tuple[float, float, str]:
        if pname in STR_PARAMETERS:
            raise self.fail(key, r, f"{pname} cannot be sampled: use a list axis")
        scale = "linear"
        if isinstance(r, dict):
            self.check_keys(key + ".", r, ("low", "high", "scale"))
            if "low" not in r or "high" not in r:
                raise self.fail(key, r, "needs low and high")
            scale = r.get("scale", "linear")
            if scale not in ("linear", "log"):
                raise self.fail(f"{key}.scale", scale, "must be linear or log")
            r = [r["low"], r["high"]]
        if not isinstance(r, list) or len(r) != 2:
            raise self.fail(key, r, "must be [low, high] or {low, high, scale}")
        low, high = (self.coerce(f"{key}[{i}]", pname, v) for i, v in enumerate(r))
        if not low < high:  # equal bounds would sample one design n times
            raise self.fail(key, r, "low must be below high (a fixed value goes in "
                            "[parameters])")
        if scale == "log" and (low <= 0 or pname in INT_PARAMETERS):
            raise self.fail(key, r, "log scale needs low > 0 and a continuous parameter")
        self.validate(key, pname, np.array([low, high]))
        return (low, high, scale)


class _Axes(_Samples):
    """The design space of a study file: ``[parameters]`` values and axes, ``[[zip]]``
    groups and ``[sample]``, as :class:`Block` factors, every value range-checked."""

    replaced: frozenset[str] = frozenset()
    """Dimensionless fields given in engineering units (no default filled in)."""

    # -- design space ------------------------------------------------------------

    def space(self, doc: Mapping[str, Any]) -> tuple[list[Block], dict[str, Any], list[Any]]:
        """Blocks (slowest first: samples, zip groups, parameter axes) and fixed values."""
        params = self.table("parameters", doc.get("parameters", {}))
        zips = doc.get("zip", [])
        if isinstance(zips, dict):
            zips = [zips]
        if not isinstance(zips, list) or not all(isinstance(z, dict) for z in zips):
            raise self.fail("zip", zips, "must be [[zip]] tables of equal-length lists")
        samples = doc.get("sample", [])
        if isinstance(samples, dict):
            samples = [samples]
        if not isinstance(samples, list) or not all(isinstance(s, dict) for s in samples):
            raise self.fail("sample", samples, "must be a [sample] table")

        seen: dict[str, str] = {}
        blocks: list[Block] = []
        canon: list[Any] = []
        fixed: dict[str, Any] = {}

        def claim(name: str, key: str) -> None:
            self.parameter_name(name, key)
            if name in seen:
                raise self.fail(key, NO_VALUE, f"{name} is already given at {seen[name]}")
            seen[name] = key

        for i, spec in enumerate(samples):
            key = f"sample[{i}]" if len(samples) > 1 else "sample"
            block, c = self.sample(key, spec, claim)
            blocks.append(block)
            canon.append(c)
        for i, group in enumerate(zips):
            key = f"zip[{i}]"
            if not group:
                raise self.fail(key, group, "an empty [[zip]] table")
            cols: dict[str, np.ndarray] = {}
            ccols: dict[str, Any] = {}
            for pname, value in group.items():
                claim(pname, f"{key}.{pname}")
                if not isinstance(value, (list, dict)):
                    raise self.fail(f"{key}.{pname}", value,
                                    "a zipped column must be a list or a range table")
                cols[pname], ccols[pname] = self.axis(f"{key}.{pname}", pname, value,
                                                      unique=False)
            lengths = {k: len(v) for k, v in cols.items()}
            if len(set(lengths.values())) != 1:
                raise self.fail(key, lengths, "zipped columns must all have the same length")
            length = next(iter(lengths.values()))
            self.check_zip_rows(key, cols, length)
            blocks.append(Block("zip", key, tuple(cols), length, cols))
            canon.append({"zip": dict(sorted(ccols.items()))})
        for pname, value in params.items():
            key = f"parameters.{pname}"
            claim(pname, key)
            if isinstance(value, (list, dict)):
                col, c = self.axis(key, pname, value)
                blocks.append(Block("axis", key, (pname,), len(col), {pname: col}))
                canon.append({"axis": pname, **c})
            else:
                fixed[pname] = self.scalar(key, pname, value)
        self.check_derived(seen)
        self.replaced = frozenset(self.check_physical(seen))
        self.springs_on_blade(blocks, fixed, seen)
        return blocks, fixed, canon

    def springs_on_blade(self, blocks: Sequence[Block], fixed: Mapping[str, Any],
                         seen: Mapping[str, str]) -> None:
        """Every spring distance of the study within its blade length (a <= l): per
        point when both vary together, else the largest distance against the shortest
        blade (a full-factorial product pairs them all)."""
        for name in ("disc_spring_distance", "shroud_spring_distance"):
            if name not in seen:
                continue
            together = [b for b in blocks if {name, "blade_length"} <= set(b.names)]
            if together and together[0].sample is None and together[0].length <= 10**6:
                vals = together[0].all_values()
                self.check_on_blade(seen[name], name, vals[name], vals["blade_length"])
                continue
            self.check_on_blade(seen[name], name, max(self.range_of(blocks, fixed, name)),
                                min(self.range_of(blocks, fixed, "blade_length")))

    def range_of(self, blocks: Sequence[Block], fixed: Mapping[str, Any], name: str
                 ) -> list[float]:
        """The extreme values parameter ``name`` takes in the study."""
        if name in fixed:
            return [float(fixed[name])]
        for b in blocks:
            if name in b.names:
                if b.sample is not None:
                    return [float(v) for v in b.sample.bounds[name][:2]]
                col = np.asarray(b.columns[name], dtype=float)
                return [float(col.min()), float(col.max())]
        return []

    def check_derived(self, seen: Mapping[str, str]) -> None:
        if DERIVED in seen and "n_blades" in seen:
            raise self.fail(seen[DERIVED], NO_VALUE, "give either n_blades or "
                            f"blades_per_packet, not both (n_blades is at {seen['n_blades']})")

    def check_zip_rows(self, key: str, cols: Mapping[str, np.ndarray], length: int) -> None:
        """A zipped group may not list the same combination twice (the same design would
        be stored under two ids)."""
        seen: dict[tuple[Any, ...], int] = {}
        names = list(cols)
        for row in range(length):
            combo = tuple(plain_value(cols[n][row]) for n in names)
            if combo in seen:
                raise self.fail(key, dict(zip(names, combo, strict=True)),
                                f"rows {seen[combo]} and {row} of the zipped group are the "
                                "same design: each design would appear twice")
            seen[combo] = row

    def axis(self, key: str, pname: str, value: list[Any] | dict[str, Any], *,
             unique: bool = True) -> tuple[np.ndarray, dict[str, Any]]:
        """Values of an axis (list or range table) and its canonical form.

        ``unique`` rejects repeated values (a factorial axis with a repeat would
        enumerate the same design twice; a zipped column may repeat).
        """
        spec: Any
        if isinstance(value, list):
            form, spec = "values", value
        else:
            forms = [f for f in RANGE_FORMS if f in value]
            allowed = [*RANGE_FORMS, "to", "step"]
            self.check_keys(key + ".", value, allowed)
            if len(forms) != 1:
                raise self.fail(key, value, "a range table needs exactly one of "
                                "values, linspace, logspace or from/to/step")
            form = forms[0]
            spec = value if form == "from" else value[form]
            if form != "from" and len(value) != 1:
                raise self.fail(key, value, f"{form} takes no other keys")
        if form == "values":
            if not isinstance(spec, list):
                raise self.fail(f"{key}.values", spec, "must be a list")
            if not spec:
                raise self.fail(key, spec, "an empty list: give at least one value")
            if len(spec) > MAX_AXIS_LENGTH:
                raise self.fail(key, len(spec), f"more than {MAX_AXIS_LENGTH} values")
            items = [self.coerce(f"{key}[{i}]", pname, v) for i, v in enumerate(spec)]
            arr = np.array(items, dtype=object if pname in STR_PARAMETERS else None)
            canon: dict[str, Any] = {"values": [plain_value(v) for v in items]}
        elif form in ("linspace", "logspace"):
            arr, canon = self.space_range(f"{key}.{form}", pname, form, spec)
        else:
            arr, canon = self.int_range(key, pname, spec)
        if unique and len(set(arr.tolist())) != len(arr):
            raise self.fail(key, plain_list(arr), "values repeat: each design would appear twice")
        return self.validate(key, pname, arr), canon

    def space_range(self, key: str, pname: str, form: str, spec: object
                    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(spec, dict):
            self.check_keys(key + ".", spec, ("start", "stop", "num"))
            missing = [k for k in ("start", "stop", "num") if k not in spec]
            if missing:
                raise self.fail(key, spec, f"missing {', '.join(missing)}")
            spec = [spec["start"], spec["stop"], spec["num"]]
        if not isinstance(spec, list) or len(spec) != 3:
            raise self.fail(key, spec, "must be [start, stop, num] or {start, stop, num}")
        start, stop, num = spec
        if pname in PHYSICAL_NAMES:  # endpoints may carry units ("4000 rpm")
            start, stop = (self.coerce(f"{key}.{k}", pname, v)
                           for k, v in (("start", start), ("stop", stop)))
        for k, v in (("start", start), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.fail(f"{key}.{k}", v, "must be a finite number")
        num = self.integer(f"{key}.num", num, 1, MAX_AXIS_LENGTH)
        if pname in STR_PARAMETERS:
            raise self.fail(key, spec, f"{pname} is a string parameter: give a list")
        if form == "logspace":
            if start <= 0 or stop <= 0:
                raise self.fail(key, spec, "logspace endpoints must be > 0 "
                                "(they are values, not exponents)")
            arr = np.geomspace(float(start), float(stop), num)
        else:
            arr = np.linspace(float(start), float(stop), num)
        if pname in INT_PARAMETERS:
            rounded = np.round(arr)
            if not np.allclose(arr, rounded, rtol=0, atol=1e-9):
                raise self.fail(key, spec, f"{pname} is an integer parameter: the range gives "
                                f"non-integers; use from/to/step")
            arr = rounded.astype(np.int64)
        return arr, {form: [float(start), float(stop), num]}

    def int_range(self, key: str, pname: str, spec: Mapping[str, Any]
                  ) -> tuple[np.ndarray, dict[str, Any]]:
        if pname not in INT_PARAMETERS:
            raise self.fail(f"{key}.from", spec.get("from"), f"from/to/step is for integer "
                            f"parameters; {pname} is continuous: use linspace")
        if "to" not in spec:
            raise self.fail(key, dict(spec), "from needs to (inclusive) and optionally step")
        start = self.integer(f"{key}.from", spec["from"], -(2**62))
        stop = self.integer(f"{key}.to", spec["to"], -(2**62))
        step = self.integer(f"{key}.step", spec.get("step", 1), 1)
        if stop < start:
            raise self.fail(f"{key}.to", stop, f"must be >= from ({start})")
        if (stop - start) // step + 1 > MAX_AXIS_LENGTH:
            raise self.fail(key, dict(spec), f"more than {MAX_AXIS_LENGTH} values")
        return (np.arange(start, stop + 1, step, dtype=np.int64),
                {"from": start, "to": stop, "step": step})


class _Parser(_Axes):
    """Turns a parsed TOML document into a :class:`Study`, raising :class:`StudyError`."""

    # -- top level -------------------------------------------------------------

    def study(self, doc: dict[str, Any], raw: bytes, path: Path | None,
              default_name: str | None) -> Study:
        self.check_keys("", doc, TOP_KEYS)
        name = self.name(doc.get("name", default_name))
        chunk_size = self.integer("chunk_size", doc.get("chunk_size", DEFAULT_CHUNK_SIZE),
                                  1, MAX_CHUNK_SIZE)
        policy = doc.get("indivisible", "reject")
        if policy not in POLICIES:
            raise self.fail("indivisible", policy, f"must be one of {', '.join(POLICIES)}")
        if "description" in doc and not isinstance(doc["description"], str):
            raise self.fail("description", doc["description"], "must be a string")

        blocks, fixed, canon_blocks = self.space(doc)
        model = self.model(self.table("model", doc.get("model", {})), blocks, fixed)
        fixed = {**fixed, **{k: v for k, v in model.items() if k in ("basis", "n_modes")
                             and k not in _varied(blocks)}}
        options, store = self.store(self.table("store", doc.get("store", {})), blocks, fixed)
        for pname in PARAMETER_NAMES:
            if pname in self.replaced:  # given in engineering units
                continue
            if pname not in fixed and pname not in _varied(blocks) and not (
                    pname == "n_blades" and DERIVED in _varied(blocks) | fixed.keys()):
                fixed[pname] = FIELD_BY_NAME[pname].default
        if DERIVED in fixed and "n_packets" in fixed:
            fixed["n_blades"] = fixed[DERIVED] * fixed["n_packets"]
        n_enumerated = math.prod(b.length for b in blocks)
        limit = max_designs()
        if n_enumerated > limit:
            raise self.fail("parameters", n_enumerated,
                            f"the study has more than {limit:,} designs (at ~10,000 designs/s "
                            f"per core that is {n_enumerated / 1e4 / 86400:,.0f} core-days); "
                            f"set {MAX_DESIGNS_ENV} to raise the limit")
        n_designs = self.count_designs(blocks, fixed, policy, n_enumerated)

        definition: dict[str, Any] = {
            "format": FORMAT_VERSION,
            "name": name,
            "chunk_size": chunk_size,
            "indivisible": policy,
            "fixed": {k: plain_value(v) for k, v in sorted(fixed.items())
                      if k not in _varied(blocks)},
            "blocks": canon_blocks,
            "model": {k: model[k] for k in MODEL_KEYS},
            "store": store,
        }
        digest = hashlib.sha256(canonical_json(definition).encode()).hexdigest()
        return Study(
            name=name, path=path, definition=definition, definition_hash=digest,
            file_sha256=hashlib.sha256(raw).hexdigest(), n_designs=n_designs,
            n_enumerated=n_enumerated, chunk_size=chunk_size, blocks=tuple(blocks),
            fixed={k: v for k, v in fixed.items() if k not in _varied(blocks)},
            options=options, method=model["method"],
            quadrature_order=model["quadrature_order"], mode_shapes=store["mode_shapes"],
            policy=policy, search=doc.get("search"),
            operating=self.operating(doc.get("operating"), blocks, fixed),
        )

    def operating(self, spec: object, blocks: Sequence[Block], fixed: Mapping[str, Any]
                  ) -> dict[str, Any] | None:
        """``[operating]``: a point the speed sweep contains exactly, and a band."""
        if spec is None:
            return None
        table = self.table("operating", spec)
        self.check_keys("operating.", table, OPERATING_KEYS)
        names = [k for k in ("rpm", "speed") if k in table]
        if len(names) != 1:
            raise self.fail("operating", table, "give exactly one of rpm or speed (the "
                            "operating point)")
        name = names[0]
        key = f"operating.{name}"
        point = self.scalar(key, name, table[name])
        swept = [b for b in blocks if name in b.names]
        if not swept and name not in fixed:
            raise self.fail(key, table[name], f"the study gives no {name}: the operating "
                            f"point must be one of its {name} values")
        if swept and swept[0].sample is None:
            values = np.asarray(swept[0].columns[name], dtype=float)
            if not np.any(values == point):
                near = values[np.argsort(np.abs(values - point))[:2]]
                raise self.fail(key, table[name], f"the {name} sweep does not contain the "
                                f"operating point exactly (nearest {plain_list(near)}): "
                                "choose a sweep through it, e.g. linspace with a step "
                                "dividing it")
        elif not swept and fixed[name] != point:
            raise self.fail(key, table[name], f"differs from the study's {name} = "
                            f"{fixed[name]}")
        band = (point, point)
        if "band" in table:
            raw = table["band"]
            if not isinstance(raw, list) or len(raw) != 2:
                raise self.fail("operating.band", raw, "must be [low, high]")
            low, high = (self.scalar(f"operating.band[{i}]", name, v)
                         for i, v in enumerate(raw))
            if not low <= point <= high:
                raise self.fail("operating.band", raw, f"must satisfy low <= {name} "
                                f"({point:g}) <= high")
            band = (low, high)
        return {"name": name, "point": point, "band": band}

    # -- options -----------------------------------------------------------------

    def model(self, table: Mapping[str, Any], blocks: Sequence[Block],
              fixed: Mapping[str, Any]) -> dict[str, Any]:
        varied = _varied(blocks)
        checked = self.model_table(table, given=[*varied, *fixed])
        basis: Any = checked.basis if checked.basis is not None \
            else fixed.get("basis", DEFAULT_BASIS)
        n_modes: Any = checked.n_modes if checked.n_modes is not None else fixed.get("n_modes")
        bases = self.column_values(blocks, "basis") if "basis" in varied else [basis]
        if "n_modes" in varied:
            modes = self.column_values(blocks, "n_modes")
        else:
            modes = [n_modes] if n_modes is not None else [DEFAULT_N_MODES[b] for b in bases]
            if n_modes is None and "basis" not in varied:
                n_modes = DEFAULT_N_MODES[basis]
        self.check_enriched_modes(bases, modes,
                                  "model.n_modes" if "n_modes" in table else "n_modes")
        return {"basis": basis if "basis" not in varied else None,
                "n_modes": n_modes if "n_modes" not in varied else None,
                "method": checked.method, "quadrature_order": checked.quadrature_order}

    def column_values(self, blocks: Sequence[Block], pname: str) -> list[Any]:
        for b in blocks:
            if pname in b.names:
                if b.sample is not None:
                    low, high, _ = b.sample.bounds[pname]
                    return [low, high]
                return list(np.unique(b.columns[pname]))
        return []

    def store(self, table: Mapping[str, Any], blocks: Sequence[Block],
              fixed: Mapping[str, Any]) -> tuple[MetricOptions, dict[str, Any]]:
        return self.store_table(table, max_sets=_min_modes_hint(blocks, fixed))

    # -- counting ----------------------------------------------------------------

    def count_designs(self, blocks: Sequence[Block], fixed: Mapping[str, Any], policy: str,
                      n_enumerated: int) -> int:
        """Designs in the study; checks the n_packets | n_blades rule per ``policy``.

        Works on the distinct (n_blades, n_packets) combinations and their multiplicities,
        never on the full product.
        """
        names = ("n_blades", "n_packets")
        if DERIVED in _varied(blocks) or DERIVED in fixed:
            return n_enumerated
        rel = [b for b in blocks if not set(names).isdisjoint(b.names)]
        rest = n_enumerated // math.prod(b.length for b in rel) if rel else n_enumerated
        if len(rel) == 1 and set(names) <= set(rel[0].names):
            rows, weight = _value_counts(rel[0], names)
            nb, npk = rows[:, 0], rows[:, 1]
            key = _param_key(rel[0], "n_packets")
        else:
            per: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            key = "parameters.n_packets"
            for name in names:
                src = [b for b in rel if name in b.names]
                if src:
                    rows, counts = _value_counts(src[0], (name,))
                    per[name] = (rows[:, 0], counts)
                    if name == "n_packets":
                        key = _param_key(src[0], name)
                else:
                    per[name] = (np.array([fixed[name]], dtype=np.int64),
                                 np.ones(1, dtype=np.int64))
            (vb, cb), (vp, cp) = per["n_blades"], per["n_packets"]
            nb, npk = np.repeat(vb, len(vp)), np.tile(vp, len(vb))
            weight = np.outer(cb, cp).reshape(-1)
        bad = nb % npk != 0
        if policy == "reject" and bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise self.fail(key, int(npk[i]), f"n_packets must divide n_blades, but "
                            f"n_blades={int(nb[i])} (indivisible = \"reject\"; set "
                            f"indivisible = \"skip\" to leave such designs out)")
        count = int(weight[~bad].sum()) * rest
        if count == 0:
            raise self.fail("indivisible", policy, "no design is left: n_packets divides "
                            "n_blades for none of the combinations")
        return count


def _param_key(block: Block, name: str) -> str:
    """The TOML key under which ``name`` is given in ``block``."""
    if block.kind == "axis":
        return block.key
    if block.kind == "sample":
        return f"{block.key}.ranges.{name}"
    return f"{block.key}.{name}"


def _value_counts(block: Block, names: Sequence[str], piece: int = 1 << 20
                  ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Distinct rows of ``names`` over the block's points and how often each occurs."""
    rows_all, counts_all = [], []
    for start in range(0, block.length, piece):
        idx = np.arange(start, min(start + piece, block.length), dtype=np.int64)
        vals = block.values(idx)
        table = np.stack([np.asarray(vals[n], dtype=np.int64) for n in names], axis=1)
        rows, counts = np.unique(table, axis=0, return_counts=True)
        rows_all.append(rows)
        counts_all.append(counts)
    rows = np.concatenate(rows_all)
    counts = np.concatenate(counts_all)
    uniq, inverse = np.unique(rows, axis=0, return_inverse=True)
    return uniq, np.bincount(inverse.reshape(-1), weights=counts).astype(np.int64)


def _varied(blocks: Sequence[Block]) -> set[str]:
    return {n for b in blocks for n in b.names}


def _min_modes_hint(blocks: Sequence[Block], fixed: Mapping[str, Any]) -> int | None:
    for b in blocks:
        if "n_modes" in b.names:
            vals = (b.sample.bounds["n_modes"][:2] if b.sample is not None
                    else b.columns["n_modes"])
            return int(min(vals))
    if fixed.get("n_modes") is not None:
        return int(fixed["n_modes"])
    basis = fixed.get("basis", DEFAULT_BASIS)
    if any("basis" in b.names for b in blocks):
        return min(DEFAULT_N_MODES.values())
    return DEFAULT_N_MODES.get(str(basis)) if basis in BASES else None
