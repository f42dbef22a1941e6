"""What a validated search is: :class:`SearchStudy`, its objectives and constraints.

:class:`SearchStudy` is what :func:`pipeline.search.file.load_search` returns and what the
rest of the search machinery (evaluation, storage, the run loop, the summary and the
figures) takes; :class:`SearchError` is the error of an unusable search file or option.
The searched parameters themselves are :class:`pipeline.search.space.ParamSpec`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.metrics import MetricOptions
from pipeline.search.objectives import Expression
from pipeline.search.space import ParamSpec

OPERATING_MARGIN = "operating_margin"
"""Extra objective column with operating speeds: the resonance margin, 0 at a speed next
to an engine-order crossing between samples (see
:func:`pipeline.search.evaluate.operating_margin`)."""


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
    definition_hash : sha256 of :func:`pipeline.storage.canonical_json` of ``definition``
    file_sha256 : sha256 of the file's bytes (provenance only)
    fixed : values of the parameters that are not searched (``n_modes`` may be absent:
        the basis default is used)
    space : the searched parameters
    derive : ``"n_blades"`` (= blades_per_packet * n_packets) or ``"n_packets"``
        (= n_blades / blades_per_packet) when ``blades_per_packet`` is searched or fixed
        and something must be derived from it; ``None`` otherwise
    objectives, constraints : see :class:`Objective`, :class:`Constraint`
    speeds : operating speeds (every trial is solved at each), or ``None`` (one point)
    speed_name : the field the operating speeds set: ``"speed"`` (γ) or ``"rpm"``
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
    speed_name: str = "speed"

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
