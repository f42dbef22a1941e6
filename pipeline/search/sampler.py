"""Sampler choice: optuna samplers by pipeline name, ``sampler = "auto"`` and batch sizes.

:func:`build_sampler` makes a sampler from its name and options (with the pipeline's
defaults), :func:`resolve_sampler` picks one for ``sampler = "auto"`` from the budget,
the objectives, the space and the constraints, and :func:`default_batch_size` chooses the
trials per batch when the search file gives none.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipeline.search.study import SearchStudy

SAMPLERS: tuple[str, ...] = ("auto", "tpe", "random", "qmc", "nsga2", "nsga3", "cmaes")
OPTION_LOWER_BOUNDS: dict[tuple[str, str], float] = {
    ("tpe", "n_startup_trials"): 0,  # below: silently none
    ("tpe", "n_ei_candidates"): 1,  # 0: ValueError at the first model-based trial
    ("tpe", "prior_weight"): 0.0,  # below: ValueError at the first model-based trial
    ("nsga3", "dividing_parameter"): 1,  # 0: IndexError at the first generation
}
"""Sampler options that optuna accepts when the sampler is built but fails on (or
ignores) later in the search, with their least valid values: a search file is refused
up front instead. (NSGA-II/III check their population size and probabilities
themselves when built.)"""
SMALL_BUDGET = 1000
"""``sampler = "auto"`` uses TPE up to this many trials (its cost per trial grows with the
history: about 6 ms at 1k and 34 ms at 3k trials here), CMA-ES / QMC / NSGA-II above."""


def sampler_class(name: str) -> Any:
    """The optuna sampler class of a pipeline sampler name (not ``"auto"``)."""
    import optuna

    return {"tpe": optuna.samplers.TPESampler, "random": optuna.samplers.RandomSampler,
            "qmc": optuna.samplers.QMCSampler, "nsga2": optuna.samplers.NSGAIISampler,
            "nsga3": optuna.samplers.NSGAIIISampler,
            "cmaes": optuna.samplers.CmaEsSampler}[name]


HAS_SET_CONSTRAINT = True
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
    cls = sampler_class(name)
    kwargs: dict[str, Any] = {"seed": seed}
    if name == "tpe":
        kwargs["multivariate"] = True
    elif name == "qmc":
        kwargs.update(scramble=True, warn_independent_sampling=False,
                      warn_asynchronous_seeding=False)
    elif name == "cmaes":
        kwargs["warn_independent_sampling"] = False
    kwargs.update(options)
    if has_constraints and not HAS_SET_CONSTRAINT and name in ("tpe", "nsga2", "nsga3"):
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
