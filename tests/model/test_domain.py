"""The model's numerical domain (``pipeline.model.parameters.DOMAIN``): refused outside,
solved inside."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.errors import DesignError
from pipeline.model import make_designs, solve
from pipeline.model.parameters import DOMAIN, MAX_N_BLADES

BENDING = [k for k in DOMAIN if k != "slenderness"]


@pytest.mark.slow
@pytest.mark.parametrize(("basis", "coupling"), [("cantilever", "none"), ("enriched", "none"),
                                                 ("cantilever", "stretch"),
                                                 ("enriched", "stretch")])
def test_every_corner_of_the_domain_solves(basis: str, coupling: str) -> None:
    """property: at all 2⁸ corners of the float parameters (γ, δ, α, β, β_D, β_S, ξ_D, ξ_S
    at their domain bounds) the solve returns finite frequencies for every design, with
    no exception and no warning turned error; the bending model's corners are stable."""
    combos = list(itertools.product(*[DOMAIN[k] for k in BENDING]))
    columns = {k: [c[i] for c in combos] for i, k in enumerate(BENDING)}
    designs = make_designs(n_blades=12, n_packets=3, basis=basis, coupling=coupling,
                           **columns)
    with np.errstate(all="raise"):
        spectra = solve(designs)
    assert np.isfinite(spectra.frequency).all()
    if coupling == "none":
        assert spectra.stable.all()


@pytest.mark.parametrize(("field", "value"), [
    ("speed", 1e300), ("speed", 1000.5), ("hub_radius", 1e308), ("disc_stiffness", 1e11),
    ("shroud_stiffness", 1.7e308), ("disc_position", 1e-308), ("shroud_position", 0.0),
    ("thickness_taper", 0.99), ("width_taper", 0.951), ("slenderness", 0.5),
    ("n_blades", MAX_N_BLADES + 1), ("n_blades", 2**64 - 1), ("n_blades", 1e308),
])
def test_outside_the_domain_is_refused_as_given(field: str, value: float) -> None:
    """unit: values outside the domain (finite but extreme) are refused naming the field
    and the value the caller gave (no int64 wrap-around of huge integers)."""
    extra = {"n_packets": 1} if field == "n_blades" else {}
    with pytest.raises(DesignError) as info:
        make_designs(**{field: value}, **extra)
    assert info.value.field == field
    assert info.value.value == value


@pytest.mark.parametrize(("kwargs", "method", "shapes"), [
    ({"n_blades": 10_000, "n_packets": 10}, "cyclic", True),
    ({"n_blades": 10_000, "n_packets": 10, "n_modes": 40, "basis": "cantilever"}, "cyclic",
     False),
    ({"n_blades": 10_000, "n_packets": 1000}, "dense", False),
])
def test_solves_that_cannot_fit_are_refused_with_the_estimate(
        kwargs: dict[str, object], method: str, shapes: bool,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: a design whose solve would need more memory than allowed is refused before
    anything is allocated, naming n_blades and the estimate; the limit can be raised."""
    monkeypatch.setenv("PIPELINE_MAX_MEMORY_GIB", "4")
    designs = make_designs(**kwargs)
    with pytest.raises(DesignError, match=r"needs about [\d.]+ GiB, more than the 4.0 GiB"):
        solve(designs, method=method, mode_shapes=shapes)


def test_memory_estimate_is_an_upper_bound_of_real_use() -> None:
    """property: the estimate is above the measured peak of a real solve (tracemalloc
    sees numpy's allocations) and within a factor of 100 of it."""
    import tracemalloc

    from pipeline.model.solver import design_memory

    designs = make_designs(n_blades=240, n_packets=4, basis="cantilever", n_modes=5)
    solve(designs)  # warm caches (quadrature, roots) outside the measurement
    tracemalloc.start()
    solve(designs, mode_shapes=True)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    estimate = float(design_memory(designs, "cyclic", True)[0])
    assert peak <= estimate <= 100 * peak
