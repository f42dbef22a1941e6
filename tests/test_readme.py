"""The README's analysis recipes run as printed, on real stored results."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import pytest

from pipeline.grid.run import run_study
from pipeline.grid.studyfile import parse_study

matplotlib.use("Agg")

README = Path(__file__).resolve().parents[1] / "README.md"

SMALL = """
name = "readme-recipes"
chunk_size = 40
[model]
basis = "cantilever"
n_modes = 5
[parameters]
n_blades = 24
n_packets = [4, 6]
shroud_stiffness = [10.0, 60.0]
shroud_position = [0.7, 1.0]
speed = { linspace = [0.0, 10.0, 11] }
"""


def _blocks(heading: str) -> list[str]:
    text = README.read_text()
    section = text[text.index(heading):]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)[:1]


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("results")
    study = parse_study(SMALL, path=root / "readme-recipes.toml")
    run_study(study, workers=1, progress=False, results_root=root, processes=False)
    return root / "readme-recipes"


@pytest.mark.parametrize("heading", ["### Analysis recipes (pandas)",
                                     "### DuckDB reads the same files"])
def test_readme_recipe_runs(results: Path, heading: str) -> None:
    """unit: every statement of the recipe runs against a stored study (paths replaced)."""
    (code,) = _blocks(heading)
    code = code.replace("results/grid-million", str(results))
    code = code.replace("results/fig04-speed", str(results))
    namespace: dict[str, object] = {}
    exec(compile(code, str(README), "exec"), namespace)  # the README's own code
    if "law" in namespace:
        assert namespace["law"].shape == (2, 2)  # type: ignore[attr-defined]
