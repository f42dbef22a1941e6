"""Engineering units in study and search files, the shipped physical study, its figures.

The definition hashes of the studies shipped before units existed are pinned: units must
not change what an existing study means.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import SearchError, StudyError
from pipeline.grid.run import evaluate_chunk
from pipeline.grid.studyfile import load_study, parse_study
from pipeline.plots.axes import PHYSICAL, speed_axes
from pipeline.plots.grid import PLOTS_DIR, plot_study
from pipeline.search import load_search, parse_search
from pipeline.search.evaluate import design_frame

STUDIES = Path(__file__).resolve().parents[2] / "studies"

BLADE = """
blade_length = "0.5 m"
chord = "0.1 m"
thickness = "10 mm"
youngs_modulus = "210 GPa"
density = "7850 kg/m^3"
"""


def study_text(params: str, extra: str = "", blade: str = BLADE) -> str:
    return textwrap.dedent("""
        name = "u"
        [model]
        basis = "cantilever"
        n_modes = 4
        [store]
        n_sets = 2
        [parameters]
        n_blades = 6
        n_packets = 2
        """) + blade + textwrap.dedent(params) + "\n" + textwrap.dedent(extra)


def test_shipped_hashes_unchanged() -> None:
    """golden: the definition hashes of the shipped dimensionless studies and searches
    are those measured with the commit before units (dc02100), pinned in
    tests/golden/study_hashes.txt (every shipped file but the two physical ones);
    grid-million's moved on purpose when its chunk size became 5,000 (a2ee884)."""
    pinned = dict(line.split() for line in
                  (Path(__file__).resolve().parents[1] / "golden" / "study_hashes.txt")
                  .read_text().splitlines() if line.strip())
    assert set(pinned) == {p.name for p in STUDIES.glob("*.toml")
                           if "steam-row" not in p.name}
    for name, digest in pinned.items():
        path = STUDIES / name
        text = path.read_text()
        study = load_search(path) if "[search]" in text else load_study(path)
        assert study.definition_hash == digest, name


def test_steam_row_study() -> None:
    """unit: the shipped physical study: SI values in the definition, a 0-4000 rpm sweep
    that contains 3000 rpm exactly, the operating band, chunks with physical columns."""
    study = load_study(STUDIES / "steam-row.toml")
    assert study.n_designs == 3 * 2 * 41
    fixed = study.definition["fixed"]
    assert fixed["youngs_modulus"] == 2.1e11 and fixed["thickness"] == 0.01
    assert "speed" not in fixed and "hub_radius" not in fixed
    assert "slenderness" not in fixed
    assert study.operating == {"name": "rpm", "point": 3000.0, "band": (2850.0, 3150.0)}
    rpm = study.chunk(0)["rpm"].to_numpy()
    assert 3000.0 in rpm and rpm.min() == 0 and rpm.max() == 4000
    sub = study.chunk(0).query("rpm == 3000 and n_packets == 18").head(1)
    out = evaluate_chunk(study, 0, sub)
    assert out["blades_per_packet"].tolist() == [5]
    assert out["speed"][out.index[0]] == pytest.approx(5.2602415, rel=1e-7)
    hz = out["frequencies_hz"].iloc[0]
    assert f"{min(hz):.2f}" == "87.43"  # the README's figure


def test_unit_spellings_in_toml_share_the_hash() -> None:
    """property: "0.5 m", 0.5 and "50 cm" (and lists, ranges) are one definition."""
    a = parse_study(study_text('rpm = { linspace = [0, 3000, 4] }'))
    b = parse_study(study_text('rpm = { linspace = ["0 rpm", "3000 rpm", 4] }',
                               blade=BLADE.replace('"0.5 m"', "0.5")
                               .replace('"10 mm"', '"1 cm"')))
    c = parse_study(study_text('rpm = [0, "1000 rpm", "2000 rev/min", 3000]',
                               blade=BLADE.replace('"0.5 m"', '"50 cm"')))
    assert a.definition_hash == b.definition_hash
    assert a.definition["fixed"] == c.definition["fixed"]


@pytest.mark.parametrize("params,key,words", [
    ('rpm = "3000 m"', "parameters.rpm", ["3000 m", "not an angular speed"]),
    ('rpm = 3000\nspeed = 5.0', "parameters.rpm", ["rpm", "speed", "same quantity"]),
    ('disc_radius = "-1 m"', "parameters.disc_radius", ["a length >= 0"]),
    ('shroud_spring_rate = ["1e5 N/m", "1 bar"]', "parameters.shroud_spring_rate[1]",
     ["spring rate"]),
    ('slenderness = 50.0\nrpm = 0', "parameters.slenderness", ["blade_length"]),
])
def test_bad_physical_studies_name_key_and_value(params: str, key: str,
                                                  words: list[str]) -> None:
    """unit: bad units, wrong dimensions and mixtures in a study file name the key."""
    with pytest.raises(StudyError) as err:
        parse_study(study_text(params))
    assert err.value.key == key, str(err.value)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_incomplete_blade_and_operating_point_refused() -> None:
    """unit: a physical study without the whole blade; an operating point the sweep
    misses (7 points over 0-4000 rpm have no 3000)."""
    with pytest.raises(StudyError, match="missing: density"):
        parse_study(study_text("rpm = 3000", blade=BLADE.replace(
            'density = "7850 kg/m^3"', "")))
    with pytest.raises(StudyError, match="does not contain the operating point") as err:
        parse_study(study_text("rpm = { linspace = [0, 4000, 7] }",
                               "[operating]\nrpm = 3000\n"))
    assert err.value.key == "operating.rpm"
    ok = parse_study(study_text("rpm = { linspace = [0, 4000, 41] }",
                                '[operating]\nrpm = "3000 rpm"\nband = [2900, 3100]\n'))
    assert ok.operating == {"name": "rpm", "point": 3000.0, "band": (2900.0, 3100.0)}


def test_run_bad_physical_study_exits_2_writes_nothing(tmp_path: Path) -> None:
    """unit: `run` of a study with a wrong dimension exits 2 naming the key, and
    creates no results directory."""
    path = tmp_path / "u.toml"
    path.write_text(study_text('rpm = "3000 m"'))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(path), "--results",
                           str(tmp_path / "results")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "parameters.rpm" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "results").exists()


SEARCH = """
[search]
trials = 4
[search.space]
shroud_spring_distance = { low = "0.3 m", high = "0.5 m" }
[search.operating]
rpm = { low = "2850 rpm", high = 3150, num = 3 }
[[search.objectives]]
metric = "resonance_margin"
direction = "maximize"
"""


def test_search_in_engineering_units() -> None:
    """unit: a search with physical fixed values, space bounds with units and operating
    speeds in rpm: the trials' rows carry rpm, the designs convert."""
    search = parse_search(study_text("", SEARCH))
    assert search.speed_name == "rpm" and search.speeds == (2850.0, 3000.0, 3150.0)
    assert search.space[0].low == 0.3
    frame = design_frame(search, [(0, {"shroud_spring_distance": 0.4})])
    assert frame["rpm"].tolist() == [2850.0, 3000.0, 3150.0]
    assert "speed" not in frame.columns and "shroud_position" not in frame.columns
    shipped = load_search(STUDIES / "search-steam-row.toml")
    assert 3000.0 in shipped.speeds and shipped.definition["operating"]["rpm"][0] == 2850.0


@pytest.mark.parametrize("params,extra,key", [
    ("speed = 5.0", "", "search.operating.rpm"),
    ("", "", None),
    ("shroud_position = 0.5", "", "search.space.shroud_spring_distance"),
])
def test_search_mixtures_refused(params: str, extra: str, key: str | None) -> None:
    """unit: a search giving a quantity both ways is refused naming both."""
    text = study_text(params, SEARCH + extra)
    if key is None:
        parse_search(text)
        return
    with pytest.raises(SearchError) as err:
        parse_search(text)
    assert key in str(err.value)


def test_physical_figures(tmp_path: Path) -> None:
    """unit: figures of a physical study are in Hz against rpm (engine order k is
    k·rpm/60 Hz), with the operating band; a dimensionless one stays in ωT."""
    study = parse_study(study_text("rpm = { linspace = [0, 4000, 9] }",
                                   "[operating]\nrpm = 3000\nband = [2850, 3150]\n"),
                        path=tmp_path / "u.toml")
    result = evaluate_chunk(study, 0)
    assert speed_axes(result) is PHYSICAL
    assert PHYSICAL.order_line(np.array([3000.0]), 2)[0] == pytest.approx(100.0)
    assert speed_axes(result.drop(columns=["frequencies_hz"])).x == "speed"
    (tmp_path / "u.toml").write_text(study_text("rpm = { linspace = [0, 4000, 9] }",
                                                "[operating]\nrpm = 3000\n"))
    out = tmp_path / "results" / "u"
    out.mkdir(parents=True)
    result.to_parquet(out / "part-0.parquet")
    paths = plot_study(tmp_path / "u.toml", tmp_path / "results")
    names = {p.name for p in paths}
    assert {"u-campbell.png", "u-set1-loci.png", "u-set2-loci.png"} <= names
    # one SAFE and one interference diagram per design, named by its rpm
    assert {n for n in names if n.startswith("u-safe-")} == {
        f"u-safe-n6-np2-rpm{r:g}.png" for r in np.linspace(0, 4000, 9)}
    assert len([n for n in names if n.startswith("u-zzenf-")]) == 9
    assert all(p.parent == out / PLOTS_DIR and p.stat().st_size > 10_000 for p in paths)
    assert len(pd.read_parquet(out)) == 9


def test_readme_steam_row_recipe_runs(tmp_path: Path) -> None:
    """unit: the README's pandas analysis of the steam row runs as printed, on a reduced
    version of the study (12 blades, 2800-3200 rpm, cantilever μ = 4)."""
    import re

    text = (STUDIES / "steam-row.toml").read_text()
    text = text.replace("n_blades = 90", "n_blades = 12")
    text = text.replace("n_packets = [18, 15, 10]", "n_packets = [2, 3]")
    text = text.replace("rpm = { linspace = [0, 4000, 41] }",
                        "rpm = { linspace = [2800, 3200, 5] }")
    text = text.replace('basis = "enriched"', 'basis = "cantilever"\nn_modes = 4')
    study = parse_study(text, path=tmp_path / "steam-row.toml")
    out = tmp_path / "results" / "steam-row"
    out.mkdir(parents=True)
    evaluate_chunk(study, 0).to_parquet(out / "part-0.parquet")
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme[readme.index("#### Shipped physical study"):]
    code = re.findall(r"```python\n(.*?)```", section, flags=re.S)[0]
    code = code.replace("results/steam-row", str(out))
    namespace: dict[str, object] = {}
    exec(compile(code, "README.md", "exec"), namespace)  # the README's own code
    assert len(namespace["table"]) == 4  # type: ignore[arg-type]
    assert len(namespace["worst"]) == 4  # type: ignore[arg-type]


def test_springs_beyond_the_blade_refused_at_load() -> None:
    """unit: a spring distance longer than a blade of the study is refused when the file
    is read (naming the key), not when a chunk runs: fixed, across axes, zipped, and in a
    search space."""
    with pytest.raises(StudyError) as err:
        parse_study(study_text('shroud_spring_distance = "0.6 m"'))
    assert err.value.key == "parameters.shroud_spring_distance"
    assert "blade_length (0.5 m)" in str(err.value)
    short = BLADE.replace('blade_length = "0.5 m"', 'blade_length = [0.3, 0.5]')
    with pytest.raises(StudyError, match=r"blade_length \(0.3 m\)"):
        parse_study(study_text('shroud_spring_distance = [0.2, 0.4]', blade=short))
    zipped = BLADE.replace('blade_length = "0.5 m"\n', "")
    ok = parse_study(study_text("", "[[zip]]\nblade_length = [0.3, 0.5]\n"
                                    "shroud_spring_distance = [0.3, 0.4]\n", blade=zipped))
    assert ok.n_designs == 2
    with pytest.raises(StudyError) as err:
        parse_study(study_text("", "[[zip]]\nblade_length = [0.3, 0.5]\n"
                                   "shroud_spring_distance = [0.4, 0.4]\n", blade=zipped))
    assert err.value.key == "zip[0].shroud_spring_distance"
    with pytest.raises(SearchError) as err:
        parse_search(study_text("", SEARCH.replace('high = "0.5 m"', 'high = "0.6 m"')))
    assert err.value.key == "search.space.shroud_spring_distance"
