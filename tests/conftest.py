"""Shared test configuration.

Tests say which verification tier they belong to in their docstring:

- analytic: closed-form values (uniform cantilever roots, exact limits);
- paper: the printed tables of Lim, Chung & Yoo (2009) at the digits they print;
- oracle: the independent Hermite-cubic finite-element model in ``tests/oracle``;
- exactness: two exact formulations that must agree to rounding (cyclic vs dense);
- property: structural properties (symmetry, definiteness, upper bounds, convergence);
- golden: regression files in ``tests/golden`` pinned tightly (regenerate with
  ``python -m tests.regenerate_golden``).
"""

import os
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, settings

from tests.s3server import s3  # noqa: F401  (the moto S3 server fixture)

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(autouse=True)
def _fresh_blade_cache() -> Iterator[None]:
    """Every test starts with an empty process-wide blade cache, so that a test that
    patches how blades are built never meets blades built before the patch."""
    from pipeline.model.blade import BLADE_CACHE

    BLADE_CACHE.clear()
    yield
