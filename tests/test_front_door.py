"""property: nothing gets past the front door broken.

For every generated bad input (hypothesis) over command-line flags, design-table cells and
study-file values: exit status 2, the field or key named in the one-line message, no
traceback (in process: no exception escapes ``main``), and no file created or changed.
For valid extreme inputs: a result or a clean refusal, never a crash.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.cli import main
from pipeline.model.parameters import DOMAIN, FIELD_BY_NAME

FLOAT_FIELDS = sorted(DOMAIN)
INT_FIELDS = ["n_blades", "n_packets", "n_modes"]
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def outside(name: str) -> st.SearchStrategy[float]:
    low, high = DOMAIN[name]
    return st.one_of(
        st.floats(max_value=low, exclude_max=True, allow_nan=False),
        st.floats(min_value=high, exclude_min=True, allow_nan=False),
        st.just(math.nan), st.just(math.inf), st.just(-math.inf))


bad_float = st.sampled_from(FLOAT_FIELDS).flatmap(lambda n: st.tuples(st.just(n), outside(n)))
bad_int = st.tuples(st.sampled_from(INT_FIELDS), st.one_of(
    st.integers(max_value=0), st.integers(min_value=2**31), st.sampled_from(
        ["1e308", "18446744073709551615", "-9223372036854775809", "4.5", "nan", "inf"])))
garbage = st.tuples(st.sampled_from(FLOAT_FIELDS + INT_FIELDS),
                    st.text(alphabet="abcxyz!@#$%^&*()[]{};:'\",<>/?\\|`~ ", min_size=1,
                            max_size=12).filter(lambda s: s.strip() != ""))


def snapshot(directory: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for p in directory.rglob("*")}


def assert_refused(code: int, err: str, names: list[str], before: dict[str, float],
                   directory: Path) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert any(n in err for n in names), err
    assert snapshot(directory) == before


@SETTINGS
@given(case=st.one_of(bad_float, bad_int, garbage))
def test_bad_flags(case: tuple[str, object], tmp_path: Path,
                   capsys: pytest.CaptureFixture[str],
                   monkeypatch: pytest.MonkeyPatch) -> None:
    name, value = case
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    flag = "--" + name.replace("_", "-")
    extra = ["--n-packets", "1"] if name == "n_blades" else []
    code = main(["solve", *extra, f"{flag}={value}", "--json"])
    out = capsys.readouterr()
    assert out.out == ""
    assert_refused(code, out.err, [name], before, tmp_path)


# an empty (NaN) n_modes cell means "the basis' default", documented, so not bad input
table_case = st.one_of(bad_float, bad_int, garbage).filter(
    lambda c: not (c[0] == "n_modes" and str(c[1]).lower() == "nan"))


@SETTINGS
@given(case=table_case, row=st.integers(0, 3))
def test_bad_table_cells(case: tuple[str, object], row: int, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    name, value = case
    table = tmp_path / "designs.csv"
    cells = ["1" if name == "n_packets" else str(FIELD_BY_NAME[name].default or 5)] * 4
    cells[row] = str(value).replace(",", ";").replace("\n", " ").replace('"', "'")
    base = "n_blades" if name != "n_blades" else "n_packets"
    lines = [f"{base},{name}"] + [f"{48 if base == 'n_blades' else 1},{c}" for c in cells]
    table.write_text("\n".join(lines) + "\n")
    before = snapshot(tmp_path)
    out_file = tmp_path / "out.parquet"
    code = main(["solve", "--designs", str(table), "--output", str(out_file)])
    assert_refused(code, capsys.readouterr().err, [name], before, tmp_path)


TOML_VALUES = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300),
    st.integers(min_value=-2**63, max_value=2**63 - 1), st.booleans(),
    # TOML strings hold Unicode scalar values: no lone surrogates
    st.text(st.characters(exclude_categories=("Cs",)), max_size=8),
    st.lists(st.integers(-3, 3), max_size=3))


def toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else
                             f"\\u{ord(c):04x}" if ord(c) <= 0xFFFF else f"\\U{ord(c):08x}"
                             for c in value) + '"'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml(v) for v in value) + "]"
    return str(value)


KEYS = [("parameters", n) for n in (*FLOAT_FIELDS, *INT_FIELDS, "basis", "coupling")] + [
    ("model", "n_modes"), ("model", "method"), ("model", "quadrature_order"),
    ("store", "n_sets"), ("store", "cluster_tolerance"), ("store", "resonance_orders"),
    ("store", "mode_shapes"), (None, "chunk_size"), (None, "indivisible"), (None, "name")]


@SETTINGS
@given(key=st.sampled_from(KEYS), value=TOML_VALUES)
def test_study_values_refused_or_run(key: tuple[str | None, str], value: object,
                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    """A study with one generated value either fails to load (exit 2, key named, nothing
    written) or loads: then its values passed every check, which is what the other
    tests of the file format pin down."""
    from pipeline.errors import StudyError
    from pipeline.grid import load_study

    table, name = key
    body = {"parameters": {"n_blades": "12", "n_packets": "3", "speed": "[1.0, 2.0]"},
            "model": {"basis": '"cantilever"', "n_modes": "3"}, "store": {"n_sets": "2"}}
    top = {"name": '"fd"'}
    if table is None:
        top[name] = toml(value)
    else:
        body[table][name] = toml(value)
    text = "".join(f"{k} = {v}\n" for k, v in top.items()) + "".join(
        f"[{t}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items()) for t, kv in body.items())
    path = tmp_path / "fd.toml"
    path.write_text(text)
    try:
        load_study(path)
    except StudyError as exc:
        assert exc.key.endswith(name) or name in str(exc), str(exc)
        before = snapshot(tmp_path)
        code = main(["run", str(path), "--results", str(tmp_path / "r"), "--no-progress"])
        assert_refused(code, capsys.readouterr().err, [name], before, tmp_path)
        assert not (tmp_path / "r").exists()


@SETTINGS
@given(values=st.fixed_dictionaries({n: st.sampled_from(DOMAIN[n]) for n in FLOAT_FIELDS
                                     if n != "slenderness"}))
def test_valid_extremes_give_a_result(values: dict[str, float],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Any corner of the domain gives a result (exit 0, finite frequencies)."""
    args = [f"--{k.replace('_', '-')}={v!r}" for k, v in values.items()]
    code = main(["solve", "--n-blades", "6", "--n-packets", "2", "--basis", "cantilever",
                 "--n-modes", "3", *args, "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert '"frequencies"' in out.out and "NaN" not in out.out



PHYSICAL_BLADE = ["--blade-length", "0.5 m", "--chord", "0.05 m", "--thickness", "10 mm",
                  "--youngs-modulus", "210 GPa", "--density", "7800 kg/m^3"]
TABLE2 = Path(__file__).resolve().parents[1] / "studies" / "table2.toml"

# (files to create, argv, names one of which the message must show): the inputs a
# bad-input audit found getting through (a traceback, status 0 or 1, or a write), and a
# designer's trial (plot of a solve --designs table: a confusing ENOTDIR)
AUDITED = {
    "unit-parser-assertion": ({}, ["solve", *PHYSICAL_BLADE, "--rpm", "3000 rpm +", "--json"],
                              ["rpm", "3000 rpm +"]),
    "unit-cell": ({"d.csv": "blade_length,chord,thickness,youngs_modulus,density,rpm\n"
                            "0.5 m,0.05 m,10 mm,210 GPa,7800 kg/m^3,3000 rpm +\n"},
                  ["solve", "--designs", "d.csv", "--output", "out.parquet"], ["rpm"]),
    "orders-flag": ({}, ["solve", "--resonance-orders", "1000000000000", "--json"],
                    ["resonance_orders"]),
    "orders-study": ({"s.toml": TABLE2.read_text().replace(
        "[store]", "[store]\nresonance_orders = 1000000000000", 1)},
        ["run", "s.toml", "--results", "res", "--workers", "1"], ["resonance_orders"]),
    "semicolon-table": ({"d.csv": "n_blades;n_packets;speed\n24;4;3\n"},
                        ["solve", "--designs", "d.csv", "--output", "out.parquet"],
                        ["n_blades;n_packets;speed"]),
    "header-case": ({"d.csv": "N_Blades,speed\n24,3\n"},
                    ["solve", "--designs", "d.csv", "--output", "out.parquet"], ["N_Blades"]),
    "more-sets-than-modes": ({}, ["solve", "--n-sets", "99", "--json"], ["n_sets"]),
    "output-without-designs": ({}, ["solve", "--output", "out.parquet"], ["--output"]),
    "results-one-slash": ({}, ["run", str(TABLE2), "--results", "s3:/bucket"], ["s3:/bucket"]),
    "results-no-bucket": ({}, ["run", str(TABLE2), "--results", "s3://"], ["s3://"]),
    "results-empty": ({}, ["run", str(TABLE2), "--results", ""], ["--results"]),
    "results-in-memory": ({}, ["run", str(TABLE2), "--results", "memory://b/x"],
                          ["memory://b/x"]),
    "verify-plain-directory": ({"plain/c.parquet": "x"}, ["verify", "plain"], ["plain"]),
    "verify-csv": ({"d.csv": "a,b\n1,2\n"}, ["verify", "d.csv"], ["d.csv"]),
    "plot-a-table": ({"out.parquet": "PAR1"}, ["plot", "out.parquet"],
                     ["out.parquet is a file, not a study"]),
}


@pytest.mark.parametrize("case", sorted(AUDITED))
def test_audited_bad_inputs(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                            monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: each input a bad-input audit found getting through is refused at the front
    door: status 2, the field or value named, no traceback, nothing written."""
    files, argv, names = AUDITED[case]
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse refusing a flag's value
        code = int(exc.code or 0)
    out = capsys.readouterr()
    assert out.out == ""
    assert_refused(code, out.err, names, before, tmp_path)
