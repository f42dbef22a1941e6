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


PHYSICAL_FORMS = """
name = "readme-columns"
[model]
basis = "cantilever"
n_modes = 5
[store]
n_sets = 2
mode_shapes = true
mode_forces = true
[parameters]
n_blades = 12
n_packets = 3
blade_length = "0.5 m"
chord = "100 mm"
thickness = "10 mm"
youngs_modulus = "210 GPa"
density = "7850 kg/m^3"
disc_radius = "0.8 m"
disc_spring_rate = "2.8e10 N/m"
disc_spring_distance = "50 mm"
shroud_spring_rate = "1.4e5 N/m"
shroud_spring_distance = "0.5 m"
rpm = [3000, 3100]
"""


def test_readme_column_table_is_the_stored_order(tmp_path: Path) -> None:
    """contract: the README's "Columns, in order" table lists the columns of a stored
    study (physical parameters, mode shapes and forces: every optional column) in the order
    they are stored; the first name of each of its rows is a stored column."""
    import pandas as pd

    text = README.read_text()
    table = text[text.index("Columns, in order:"):].split("\n\n")[1]
    names = []
    for line in table.splitlines()[2:]:
        first = re.search(r"`([^`]+)`", line)
        assert first is not None, line
        names.append(first.group(1).replace("{s}", "1"))
    study = parse_study(PHYSICAL_FORMS)
    run_study(study, workers=1, progress=False, results_root=tmp_path, processes=False)
    stored = list(pd.read_parquet(tmp_path / "readme-columns").columns)
    missing = [n for n in names if n not in stored]
    assert not missing
    positions = [stored.index(n) for n in names]
    assert positions == sorted(positions), list(zip(names, positions, strict=True))
