"""Study files: a TOML description of a design space, expanded lazily in chunks.

A study names fixed parameter values, the axes that vary (lists, ``linspace`` /
``logspace`` ranges, integer ranges, zipped groups, random / Sobol / Latin-hypercube
samples), what to store and the model options. Its designs are the full-factorial
product of its *blocks* (one block per varying axis, per ``[[zip]]`` group and per
sample); design ``i`` is decoded from ``i`` by mixed-radix arithmetic, so a chunk of a
million-design study is built without ever materialising the product.

The file format is documented in the README ("Parameter studies"); :func:`load_study` is the entry
point. Every validation error is a :class:`StudyError` that names the file, the key and
the offending value.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.stats import qmc

from pipeline._arrays import IntArray
from pipeline.metrics import MetricOptions
from pipeline.options import (
    DERIVED,
    INT_PARAMETERS,
    STR_PARAMETERS,
    STUDY_PARAMETERS,
)

FORMAT_VERSION = 1
"""Version of the canonical definition (part of the hash)."""

DEFAULT_CHUNK_SIZE = 2000
MAX_CHUNK_SIZE = 1_000_000
MAX_AXIS_LENGTH = 10_000_000
MAX_LHS_POINTS = 2_000_000
MAX_DESIGNS = 10**9
"""Designs a study may have unless ``$PIPELINE_MAX_DESIGNS`` raises it (10⁹ designs are
about a core-day at 10,000 designs/s)."""
POLICIES: tuple[str, ...] = ("reject", "skip")
SAMPLE_METHODS: tuple[str, ...] = ("random", "sobol", "lhs")

TOP_KEYS = ("name", "description", "chunk_size", "indivisible", "parameters", "zip",
            "sample", "model", "store", "search", "operating")
OPERATING_KEYS = ("rpm", "speed", "band")
"""``[operating]``: the operating point (``rpm`` or ``speed``, contained exactly in the
sweep) and an optional ``band = [low, high]`` shaded on the figures (not hashed)."""
SAMPLE_KEYS = ("method", "n", "seed", "ranges")
RANGE_FORMS = ("values", "linspace", "logspace", "from")
RANDOM_PAGE = 4096


# ---------------------------------------------------------------------------- blocks


@dataclass(frozen=True, eq=False)
class Block:
    """One factor of the design product: a sequence of ``length`` points over ``names``.

    ``kind`` is ``"axis"`` (one parameter), ``"zip"`` (several parameters advancing
    together) or ``"sample"`` (random / quasi-random points in a box).
    """

    kind: str
    key: str
    names: tuple[str, ...]
    length: int
    columns: Mapping[str, np.ndarray] = field(default_factory=dict)
    sample: SampleSpec | None = None

    def values(self, index: IntArray) -> dict[str, np.ndarray]:
        """Parameter values of the points at ``index`` (positions in ``0..length-1``)."""
        if self.sample is None:
            return {name: col[index] for name, col in self.columns.items()}
        return self.sample.values(index)

    def all_values(self) -> dict[str, np.ndarray]:
        """Every point of the block (use for small blocks or single columns only)."""
        return self.values(np.arange(self.length, dtype=np.int64))


@dataclass(frozen=True, eq=False)
class SampleSpec:
    """A random / Sobol / Latin-hypercube sample of ``n`` points.

    ``bounds`` maps a parameter to ``(low, high, scale)``; integer parameters take the
    integers ``low..high`` inclusive, ``scale="log"`` samples log-uniformly.
    """

    method: str
    n: int
    seed: int
    bounds: Mapping[str, tuple[float, float, str]]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.bounds)

    def unit(self, index: IntArray) -> npt.NDArray[np.float64]:
        """Points of the unit hypercube at ``index``, shape (len(index), d)."""
        uniq, inverse = np.unique(index, return_inverse=True)
        if uniq.size == 0:
            return np.empty((0, len(self.bounds)))
        if self.method == "lhs":
            pts = _lhs_points(len(self.bounds), self.n, self.seed)[uniq]
        else:
            runs = np.split(uniq, np.flatnonzero(np.diff(uniq) != 1) + 1)
            gen = self._sobol_run if self.method == "sobol" else self._random_run
            pts = np.concatenate([gen(int(r[0]), int(r[-1]) + 1) for r in runs])
        return pts[inverse.reshape(-1)]

    def _sobol_run(self, start: int, stop: int) -> npt.NDArray[np.float64]:
        engine = qmc.Sobol(len(self.bounds), scramble=True, rng=self.seed)
        if start:
            engine.fast_forward(start)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return engine.random(stop - start)

    def _random_run(self, start: int, stop: int) -> npt.NDArray[np.float64]:
        first, last = start // RANDOM_PAGE, (stop - 1) // RANDOM_PAGE
        pages = [_random_page(self.seed, p, len(self.bounds)) for p in range(first, last + 1)]
        flat = np.concatenate(pages)
        return flat[start - first * RANDOM_PAGE: stop - first * RANDOM_PAGE]

    def values(self, index: IntArray) -> dict[str, np.ndarray]:
        """Parameter values of the sample points at ``index``."""
        u = self.unit(index)
        return {name: _scale(name, u[:, j], *self.bounds[name])
                for j, name in enumerate(self.bounds)}


def _scale(name: str, u: npt.NDArray[np.float64], low: float, high: float,
           scale: str) -> np.ndarray:
    """Map unit-interval samples onto the parameter's range."""
    if name in INT_PARAMETERS:
        lo, hi = int(low), int(high)
        return np.minimum(lo + np.floor(u * (hi - lo + 1)).astype(np.int64), hi)
    if scale == "log":
        return np.exp(np.log(low) + u * (np.log(high) - np.log(low)))
    return low + u * (high - low)


@functools.lru_cache(maxsize=64)
def _random_page(seed: int, page: int, d: int) -> npt.NDArray[np.float64]:
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, page])))
    return rng.random((RANDOM_PAGE, d))


@functools.lru_cache(maxsize=2)
def _lhs_points(d: int, n: int, seed: int) -> npt.NDArray[np.float64]:
    return qmc.LatinHypercube(d, rng=seed).random(n)


# ----------------------------------------------------------------------------- study


@dataclass(frozen=True, eq=False)
class Study:
    """A validated study: its design enumeration, chunking and options.

    Attributes
    ----------
    name : results go to ``results/<name>/``
    path : the study file (``None`` for a study parsed from a string)
    definition : canonical, JSON-serialisable definition (what is hashed)
    definition_hash : sha256 hex digest of the canonical JSON of ``definition``
    file_sha256 : sha256 of the study file's bytes (provenance only)
    n_designs : designs in the study (after the ``skip`` policy)
    n_enumerated : size of the full product (design ids run over ``0..n_enumerated-1``)
    chunk_size : design ids per chunk
    blocks : the factors of the product, slowest first
    fixed : values of the parameters that do not vary
    options : metric options built from ``[store]``
    method, quadrature_order : solver options from ``[model]``
    mode_shapes : store nodal diameters and tip shapes too
    policy : ``"reject"`` or ``"skip"`` (designs whose n_packets does not divide n_blades)
    search : the raw ``[search]`` table, if any (not validated here; not hashed)
    operating : ``{"name": "rpm" | "speed", "point": x, "band": (low, high)}`` from
        ``[operating]``, or ``None`` (for figures; not hashed)
    """

    name: str
    path: Path | None
    definition: Mapping[str, Any]
    definition_hash: str
    file_sha256: str
    n_designs: int
    n_enumerated: int
    chunk_size: int
    blocks: tuple[Block, ...]
    fixed: Mapping[str, Any]
    options: MetricOptions
    method: str
    quadrature_order: int | None
    mode_shapes: bool
    policy: str
    search: Any = None
    operating: Mapping[str, Any] | None = None

    @property
    def kind(self) -> str:
        """``"search"`` when the file has a ``[search]`` table (parsed by the search
        front end, not here), else ``"grid"``."""
        return "grid" if self.search is None else "search"

    @property
    def n_chunks(self) -> int:
        """Number of chunks (some may be empty under the ``skip`` policy)."""
        return -(-self.n_enumerated // self.chunk_size)

    @property
    def model(self) -> dict[str, Any]:
        """Model options as stored in the provenance: basis, n_modes, method, quadrature."""
        return dict(self.definition["model"])

    @property
    def source(self) -> str:
        return str(self.path) if self.path is not None else "<string>"

    def chunk_range(self, index: int) -> tuple[int, int]:
        """Design ids ``[start, stop)`` covered by chunk ``index``."""
        if not 0 <= index < self.n_chunks:
            raise IndexError(f"chunk {index} out of range 0..{self.n_chunks - 1}")
        start = index * self.chunk_size
        return start, min(start + self.chunk_size, self.n_enumerated)

    def chunk_design_count(self, index: int) -> int:
        """Designs in chunk ``index`` (cheap: decodes only n_blades and n_packets)."""
        start, stop = self.chunk_range(index)
        if self.policy == "reject":
            return stop - start
        ids = np.arange(start, stop, dtype=np.int64)
        values = self._decode(ids, ("n_blades", "n_packets", DERIVED))
        return int(np.count_nonzero(_divisible(values, len(ids))))

    def chunk(self, index: int) -> pd.DataFrame:
        """The designs of chunk ``index``: ``design_id`` plus every parameter column.

        Rows are in design-id order; under the ``skip`` policy designs whose n_packets does
        not divide n_blades are left out (their ids are simply absent).
        """
        start, stop = self.chunk_range(index)
        return self.designs(np.arange(start, stop, dtype=np.int64))

    def designs(self, design_ids: npt.ArrayLike) -> pd.DataFrame:
        """Designs at the given ids (skipped ids are dropped), as a DataFrame."""
        ids = np.asarray(design_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_enumerated):
            raise IndexError(f"design ids must lie in 0..{self.n_enumerated - 1}")
        values = self._decode(ids, STUDY_PARAMETERS)
        keep = _divisible(values, len(ids))
        data: dict[str, Any] = {"design_id": ids[keep]}
        for name in STUDY_PARAMETERS:
            if name not in values or name == DERIVED:
                continue
            col = values[name][keep]
            data[name] = col.astype(object if name in STR_PARAMETERS else col.dtype)
        frame = pd.DataFrame(data)
        for name in STR_PARAMETERS:
            frame[name] = frame[name].astype(str)
        return frame

    def _decode(self, ids: IntArray, wanted: Iterable[str]) -> dict[str, np.ndarray]:
        """Mixed-radix decoding of design ids into parameter columns."""
        wanted = set(wanted)
        out: dict[str, np.ndarray] = {}
        stride = self.n_enumerated
        for block in self.blocks:
            stride //= block.length
            if wanted.isdisjoint(block.names):
                continue
            local = (ids // stride) % block.length
            out.update({k: v for k, v in block.values(local).items() if k in wanted})
        for name in wanted - out.keys():
            if name in self.fixed:
                out[name] = np.full(ids.shape[0], self.fixed[name],
                                    dtype=object if name in STR_PARAMETERS else None)
        if DERIVED in out:
            out["n_blades"] = out["n_packets"] * out[DERIVED]
        if "n_blades" in wanted and "n_blades" not in out:
            raise AssertionError("n_blades neither fixed, varied nor derived")
        return out


def _divisible(values: Mapping[str, np.ndarray], size: int) -> npt.NDArray[np.bool_]:
    nb, npk = values.get("n_blades"), values.get("n_packets")
    if nb is None or npk is None:
        return np.ones(size, dtype=bool)
    return np.asarray(nb % npk == 0)


# ----------------------------------------------------------------------------- parsing
