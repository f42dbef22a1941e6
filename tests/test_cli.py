"""The command line contract (README, Quick start): ``python -m pipeline solve``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, timeout=120)


def test_solve_json_one_design() -> None:
    """unit: --json prints all nμ frequencies ascending with harmonic and set labels."""
    proc = run_cli("solve", "--basis", "cantilever", "--n-modes", "5", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    f = np.asarray(out["frequencies"])
    assert f.shape == (240,) and np.all(np.diff(f) >= 0)
    assert len(out["harmonic"]) == 240 and len(out["set"]) == 240
    assert f"{f[0]:.3f}" == "4.074"  # Table 2, first value
    assert out["stable"] is True
    assert "set1_clusters" in out["metrics"] and "resonance_margin" in out["metrics"]


def test_solve_mode_shapes_json(capsys: pytest.CaptureFixture[str]) -> None:
    """unit: --mode-shapes adds nodal diameters and tip shapes (paper's m-n(k) labels)."""
    assert main(["solve", "--n-blades", "12", "--n-packets", "3", "--mode-shapes",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["nodal_diameter"]) == 12 * 9  # default enriched μ = 9
    assert np.asarray(out["tip_shapes"]).shape == (108, 12)
    assert out["nodal_diameter"][0] == 0


def test_solve_dense_method_agrees(capsys: pytest.CaptureFixture[str]) -> None:
    """exactness: --method dense gives the cyclic frequencies."""
    args = ["solve", "--n-blades", "12", "--n-packets", "4", "--json"]
    assert main(args) == 0
    cyc = json.loads(capsys.readouterr().out)["frequencies"]
    assert main([*args, "--method", "dense"]) == 0
    den = json.loads(capsys.readouterr().out)["frequencies"]
    np.testing.assert_allclose(cyc, den, rtol=1e-9)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_solve_designs_file(tmp_path: Path, suffix: str) -> None:
    """unit: one output row per input row, same order, input columns kept, defaults filled."""
    designs = pd.DataFrame({"label": ["a", "b", "c"], "n_blades": [24, 48, 12],
                            "n_packets": [4, 8, 12], "speed": [0.0, 5.0, 2.0]})
    src = tmp_path / f"designs{suffix}"
    designs.to_csv(src, index=False) if suffix == ".csv" else designs.to_parquet(src)
    out = tmp_path / "out.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    result = pd.read_parquet(out)
    assert result["label"].tolist() == ["a", "b", "c"]
    assert result["n_blades"].tolist() == [24, 48, 12]
    assert result["shroud_stiffness"].tolist() == [10.0, 10.0, 10.0]
    assert [len(f) for f in result["frequencies"]] == [24 * 3, 48 * 3, 12 * 3]
    assert all(np.all(np.diff(f) >= 0) for f in result["frequencies"])


@pytest.mark.parametrize("column,value,field", [
    ("n_packets", 5, "n_packets"),
    ("thickness_taper", 1.0, "thickness_taper"),
    ("shroud_position", 0.0, "shroud_position"),
    ("disc_stiffness", -1.0, "disc_stiffness"),
    ("speed", "nan", "speed"),  # written as a value (an empty cell takes the default)
    ("basis", "legendre", "basis"),
    ("n_modes", 0, "n_modes"),
])
def test_bad_design_file_exits_2_and_writes_nothing(tmp_path: Path, column: str,
                                                    value: object, field: str) -> None:
    """unit: bad input: exit status 2, message naming field and value, no output file."""
    frame = pd.DataFrame({"n_blades": [48, 48], "n_packets": [8, 8]})
    frame[column] = [frame[column].iloc[0] if column in frame else None, value] \
        if column in frame else [value, value]
    src = tmp_path / "bad.csv"
    frame.to_csv(src, index=False)
    out = tmp_path / "out.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(out))
    assert proc.returncode == 2
    assert field in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [src]


@pytest.mark.parametrize("args,field", [
    (["--n-packets", "7"], "n_packets"), (["--speed", "-1"], "speed"),
    (["--width-taper", "1"], "width_taper"), (["--n-blades", "4.5"], "n_blades"),
    (["--hub-radius", "inf"], "hub_radius"), (["--basis", "x"], "basis"),
    (["--resonance-orders", "0"], "resonance_orders"),
    (["--resonance-orders", "1-x,3"], "resonance_orders"),
    (["--resonance-orders", "5-2"], "resonance_orders"),
    (["--resonance-orders", "1,2,2"], "resonance_orders"),
    (["--excitation-threshold", "1.5"], "excitation_threshold"),
])
def test_bad_options_exit_2(args: list[str], field: str) -> None:
    """unit: bad design options exit 2 naming the option, without a traceback."""
    proc = run_cli("solve", *args)
    assert proc.returncode == 2
    assert field.replace("_", "-") in proc.stderr or field in proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_designs_file_exits_2(tmp_path: Path) -> None:
    """unit: an unreadable designs file is bad input (exit 2), nothing written."""
    out = tmp_path / "o.parquet"
    proc = run_cli("solve", "--designs", str(tmp_path / "none.csv"), "--output", str(out))
    assert proc.returncode == 2 and not out.exists()


def test_stretch_coupling_option(tmp_path: Path) -> None:
    """unit: --coupling stretch: nμ bending frequencies with labels, axial ones apart;
    a design file mixing both models equals solving each alone."""
    proc = run_cli("solve", "--n-blades", "6", "--n-packets", "2", "--coupling", "stretch",
                   "--speed", "10", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out["frequencies"]) == 6 * 9 and len(out["set"]) == 6 * 9  # enriched μ = 9
    assert len(out["axial_frequencies"]) == 6 * 6
    assert out["parameters"]["coupling"] == "stretch"
    src = tmp_path / "mixed.csv"
    pd.DataFrame({"n_blades": [6, 6, 6], "n_packets": [2, 2, 2], "speed": [10.0, 10.0, 3.0],
                  "coupling": ["stretch", "none", "stretch"],
                  "slenderness": [70.0, 70.0, 40.0]}).to_csv(src, index=False)
    dst = tmp_path / "mixed.parquet"
    assert main(["solve", "--designs", str(src), "--output", str(dst)]) == 0
    mixed = pd.read_parquet(dst)
    assert mixed["coupling"].tolist() == ["stretch", "none", "stretch"]
    assert [len(a) for a in mixed["axial_frequencies"]] == [36, 0, 36]
    np.testing.assert_allclose(mixed["frequencies"][0], out["frequencies"][:18], rtol=1e-12)
    assert mixed["frequencies"][0][0] < mixed["frequencies"][1][0]  # Coriolis coupling softens


@pytest.mark.parametrize("command", [[], ["solve"], ["run"], ["search"], ["plot"], ["verify"]])
def test_every_help_works(command: list[str]) -> None:
    """unit: ``--help`` of the program and of every sub-command prints and exits 0 (a
    ``%`` in a help string once crashed argparse's formatter)."""
    proc = run_cli(*command, "--help")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: python -m pipeline")
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("flag", ["--thickness-tap", "--speed-", "--n-blade", "--json-"])
def test_abbreviated_flags_are_refused(flag: str, tmp_path: Path) -> None:
    """unit: an abbreviation of a flag is an error, never the longer flag
    (``--thickness-tap 0.01`` is not ``--thickness-taper 0.01``; ``--thickness`` is the
    root thickness h₀, tested in tests/model/test_units.py)."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", "solve", flag, "0.01", "--json"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2
    assert "unrecognized arguments" in proc.stderr and flag in proc.stderr
    assert proc.stdout == "" and not any(tmp_path.iterdir())


@pytest.mark.parametrize(("args", "meant"), [
    (("solve", "--n-pakets", "8"), "--n-packets"),
    (("solve", "--shroud-stifness=5"), "--shroud-stiffness"),
    (("run", "studies/fig04-speed.toml", "--worker", "2"), "--workers"),
])
def test_misspelt_flags_name_the_flag_meant(args: tuple[str, ...], meant: str,
                                            tmp_path: Path) -> None:
    """unit: a misspelt flag is refused (exit 2, the sub-command's usage, nothing
    written, no traceback) with the flag that was probably meant."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2
    assert f"usage: python -m pipeline {args[0]}" in proc.stderr
    assert f"did you mean {meant}?" in proc.stderr
    assert "Traceback" not in proc.stderr and not any(tmp_path.iterdir())


def test_misspelt_flags_far_from_any_get_no_guess() -> None:
    """unit: an unknown argument with no flag close to it is refused without a guess."""
    proc = run_cli("solve", "--frobnicate", "3")
    assert proc.returncode == 2 and "unrecognized arguments: --frobnicate 3" in proc.stderr
    assert "did you mean" not in proc.stderr


def test_per_mode_lists_named_as_in_parquet(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ``solve --json`` names its per-mode lists as the Parquet columns do
    (``harmonics``, ``sets``, ``mode_nodal_diameter``, ``mode_tip_shapes``), with the same
    values as ``solve --designs``; the contract's short names stay as aliases."""
    args = ["--n-blades", "12", "--n-packets", "3", "--speed", "2"]
    assert main(["solve", *args, "--mode-shapes", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    designs = tmp_path / "d.csv"
    designs.write_text("n_blades,n_packets,speed\n12,3,2\n")
    assert main(["solve", "--designs", str(designs), "--output",
                 str(tmp_path / "o.parquet")]) == 0
    row = pd.read_parquet(tmp_path / "o.parquet").iloc[0]
    stored = np.asarray(out["sets"]) <= 3  # Parquet keeps the stored sets (n_sets = 3)
    # the mode-shape path (LAPACK) and the eigenvalue path (secular) agree to rounding
    assert np.allclose(np.asarray(out["frequencies"])[stored], row["frequencies"],
                       rtol=1e-9, atol=0)
    for name in ("harmonics", "sets"):
        assert list(np.asarray(out[name])[stored]) == list(row[name])
    assert out["harmonic"] == out["harmonics"] and out["set"] == out["sets"]
    assert out["mode_nodal_diameter"] == out["nodal_diameter"]
    assert out["mode_tip_shapes"] == out["tip_shapes"]


BAD_TABLES = [
    ("n_blades,n_packets,speed\n12,3,2\n12,3\n", "line 3: 2 cells"),
    ("n_blades,n_packets,speed\n12,3,2,5\n", "line 2: 4 cells"),
    ("n_blades,shroud_stifness\n12,3\n", "did you mean 'shroud_stiffness'"),
    ("n_blades,stable\n12,1\n", "invalid stable="),
    ("n_blades,frequencies\n12,1\n", "invalid frequencies="),
    ("n_blades,set1_min\n12,1\n", "invalid set1_min="),
    ("n_blades,speed\n" + "1" * 300_000 + "\n", "field larger than field limit"),
    ("", "empty"),
]


@pytest.mark.parametrize(("text", "message"), BAD_TABLES)
def test_bad_design_tables_are_refused(text: str, message: str, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ragged rows, result-named or misspelt columns, over-long fields and empty
    files are refused naming the line or column: exit 2, nothing written."""
    table = tmp_path / "d.csv"
    table.write_text(text)
    out = tmp_path / "o.parquet"
    assert main(["solve", "--designs", str(table), "--output", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["d.csv"]


def test_output_targets_checked_before_work(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """unit: --output equal to the input, a device, a directory, or a read-only directory
    is refused before the solve (exit 2) and never replaced."""
    table = tmp_path / "d.csv"
    table.write_text("n_blades,n_packets\n12,3\n")
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o500)
    cases = [(table, "is the input file"), (Path("/dev/null"), "not a regular file"),
             (tmp_path, "not a regular file")]
    if os.geteuid() != 0:  # root writes anywhere
        cases.append((locked / "o.parquet", "cannot write"))
    for target, message in cases:
        assert main(["solve", "--designs", str(table), "--output", str(target)]) == 2
        assert message in capsys.readouterr().err
    assert table.read_text() == "n_blades,n_packets\n12,3\n"
    assert Path("/dev/null").is_char_device()


def test_closed_stdout_pipe_exits_quietly() -> None:
    """unit: ``solve --json | head -c 10`` ends without a traceback (status 141, SIGPIPE's)."""
    proc = subprocess.run(f"{sys.executable} -m pipeline solve --n-blades 480 --n-packets 8 "
                          "--json | head -c 10; exit ${PIPESTATUS[0]}", shell=True,
                          executable="/bin/bash", capture_output=True, text=True, timeout=120)
    assert proc.stdout == '{"paramete'
    assert proc.returncode == 141 and "Traceback" not in proc.stderr


@pytest.mark.parametrize("value", ["0", "-1", "x"])
def test_workers_must_be_positive(value: str, tmp_path: Path) -> None:
    """unit: ``--workers 0`` never silently means all cores; refused before any write."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run",
                           str(Path(__file__).resolve().parents[1] / "studies" / "table2.toml"),
                           "--workers", value, "--results", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--workers" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_solve_safe_columns_and_order_lists(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    """unit: ``--resonance-orders 1-8,92,184`` is the list 1..8, 92, 184; ``solve --json``
    metrics carry the safe_* keys, equal to those of ``solve --designs`` for the same
    design and options; safe_margin >= resonance_margin."""
    args = ["--n-blades", "40", "--n-packets", "8", "--speed", "4",
            "--resonance-orders", "1-8,92,184"]
    assert main(["solve", *args, "--json"]) == 0
    one = json.loads(capsys.readouterr().out)["metrics"]
    for key in ("safe_margin", "safe_order", "safe_mode", "safe_set", "safe_force",
                "excitation_threshold"):
        assert key in one
    assert one["safe_margin"] >= one["resonance_margin"]
    src = tmp_path / "d.csv"
    pd.DataFrame({"n_blades": [40], "n_packets": [8], "speed": [4.0]}).to_csv(src, index=False)
    out = tmp_path / "o.parquet"
    assert main(["solve", "--designs", str(src), "--output", str(out),
                 "--resonance-orders", "1-8,92,184"]) == 0
    row = pd.read_parquet(out).iloc[0]
    assert row["safe_margin"] == pytest.approx(one["safe_margin"], rel=1e-12)
    assert int(row["safe_order"]) == one["safe_order"]
    assert int(row["safe_mode"]) == one["safe_mode"]


@pytest.mark.parametrize("error", [RuntimeError("no compiled object yet for <Library>"),
                                   "RunError"])
def test_an_error_after_ctrl_c_is_the_interruption(error: object, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """fault: a Ctrl-C that a library swallows and turns into an error of its own (numba,
    when the press lands in llvmlite's cache callback: 'no compiled object yet') ends the
    command as an interruption, status 130 and one line, not as a traceback or status 1;
    the same error without a press is still reported as itself."""
    import signal

    import pipeline.cli as cli
    from pipeline.errors import RunError

    raised = RunError("chunk 0 failed") if error == "RunError" else error
    pressed = [True]

    def command(args: object) -> int:
        if pressed[0]:
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:  # what the callback from C does with it
                pass
        raise raised  # type: ignore[misc]

    monkeypatch.setattr(cli, "_solve_one", command)
    assert main(["solve"]) == 130
    err = capsys.readouterr().err
    assert err.startswith("interrupted: rerun the same command to resume (the interrupt "
                          f"surfaced as {type(raised).__name__}: ")
    assert str(raised) in err and err.count("\n") == 1
    pressed[0] = False
    if isinstance(raised, RunError):
        assert main(["solve"]) == 1
        assert "error: chunk 0 failed" in capsys.readouterr().err
    else:
        with pytest.raises(RuntimeError, match="no compiled object"):
            main(["solve"])


@pytest.mark.parametrize("designs", [False, True])
def test_a_swallowed_ctrl_c_still_ends_the_command(designs: bool, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """fault: a Ctrl-C that a library swallows without an error of its own (llvmlite's
    cache callback while numba compiles) ends ``solve`` with status 130 and one line, and
    nothing is printed or written, as for a Ctrl-C that propagates; without a press the
    same command succeeds."""
    import signal

    import pipeline.evaluate
    import pipeline.model.solver

    module = pipeline.evaluate if designs else pipeline.model.solver
    name = "evaluate_table" if designs else "solve"
    real = getattr(module, name)
    pressed = [True]

    def swallowing(*args: object, **kwargs: object) -> object:
        if pressed[0]:
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:  # what the callback from C does with it
                pass
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, swallowing)
    out = tmp_path / "out.parquet"
    table = tmp_path / "designs.csv"
    table.write_text("n_blades,n_packets\n12,4\n")
    argv = (["solve", "--designs", str(table), "--output", str(out)] if designs
            else ["solve", "--n-blades", "12", "--n-packets", "4", "--json"])
    assert main(argv) == 130
    captured = capsys.readouterr()
    assert captured.out == "" and not out.exists()
    assert captured.err == "interrupted: rerun the same command to resume\n"
    pressed[0] = False
    assert main(argv) == 0
    assert out.exists() if designs else json.loads(capsys.readouterr().out)["stable"]


def test_solve_mode_forces_json_and_table(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """property: ``solve --mode-forces`` gives F_k of every stored mode for every engine
    order (JSON ``orders`` and ``mode_forces``; a ``mode_forces`` column of the table), in
    [0, 1], and the SAFE margin is the least |f − kγ|/f over the pairs with F_k at the
    threshold or above (a designer's trial found the flag missing: only studies had it)."""
    args = ["--n-blades", "12", "--n-packets", "3", "--speed", "2", "--n-sets", "2",
            "--resonance-orders", "4", "--n-modes", "3", "--basis", "cantilever"]
    assert main(["solve", *args, "--mode-forces", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    forces = np.array(out["mode_forces"], dtype=float)
    f = np.array(out["frequencies"])[np.array(out["sets"]) <= 2]
    assert out["orders"] == [1, 2, 3, 4] and forces.shape == (f.size, 4)
    assert np.all((forces >= 0) & (forces <= 1 + 1e-12))
    k = np.array(out["orders"])
    rel = np.abs(f[:, None] - k[None, :] * 2.0) / f[:, None]
    excited = forces >= out["metrics"]["excitation_threshold"] - 1e-9
    assert out["metrics"]["safe_margin"] == pytest.approx(rel[excited].min(), rel=1e-12)
    table = tmp_path / "d.csv"
    table.write_text("n_blades,n_packets,speed,n_modes,basis\n12,3,2,3,cantilever\n")
    assert main(["solve", "--designs", str(table), "--output", str(tmp_path / "o.parquet"),
                 "--n-sets", "2", "--resonance-orders", "4", "--mode-forces"]) == 0
    row = pd.read_parquet(tmp_path / "o.parquet").iloc[0]
    np.testing.assert_allclose(np.stack(row["mode_forces"]), forces, rtol=0, atol=1e-12)


def test_solve_json_has_the_metrics_at_the_top_level(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    """contract: ``solve --json`` prints one object with the frequencies, harmonics, sets
    and the metrics: each metric at the top level by its Parquet column name, the same
    value as under ``"metrics"``."""
    assert main(["solve", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("frequencies", "harmonic", "set", "resonance_margin", "safe_margin",
                "set1_clusters", "set1_cluster_centres", "stable"):
        assert key in out
    for key, value in out["metrics"].items():
        assert out[key] == value


def test_empty_cells_take_their_defaults(tmp_path: Path) -> None:
    """contract: an empty cell of a design table (CSV, or a Parquet null) takes its
    parameter's default, as a missing column does; the output row shows the value used."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    src = tmp_path / "d.csv"
    src.write_text("n_blades,n_packets,speed,basis\n48,,,\n,6,2,cantilever\n")
    out = tmp_path / "o.parquet"
    assert main(["solve", "--designs", str(src), "--output", str(out)]) == 0
    rows = pd.read_parquet(out)
    assert rows["n_packets"].tolist() == [8, 6] and rows["speed"].tolist() == [5.0, 2.0]
    assert rows["basis"].tolist() == ["enriched", "cantilever"]
    assert rows["n_modes"].tolist() == [9, 5] and rows["n_blades"].tolist() == [48, 48]
    nulls = tmp_path / "d.parquet"
    pq.write_table(pa.table({"speed": pa.array([None, 2.0])}), nulls)
    assert main(["solve", "--designs", str(nulls), "--output", str(out)]) == 0
    assert pd.read_parquet(out)["speed"].tolist() == [5.0, 2.0]


@pytest.mark.parametrize("kind", ["csv", "parquet"])
def test_a_nan_written_as_a_value_is_refused(tmp_path: Path, kind: str) -> None:
    """bad input: ``nan`` in a CSV cell, or a NaN float (not a null) in Parquet, is not an
    empty cell: status 2, the column, value and row named, nothing written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    src = tmp_path / f"d.{kind}"
    if kind == "csv":
        src.write_text("n_blades,speed\n48,2\n48,nan\n")
    else:
        pq.write_table(pa.table({"n_blades": [48, 48], "speed": [2.0, float("nan")]}), src)
    out = tmp_path / "o.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(out))
    assert proc.returncode == 2 and not out.exists()
    assert "speed=" in proc.stderr and "row 1" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args,field", [
    (["--speed", "1_0"], "speed"),  # float() reads 10
    (["--speed", "\uff15"], "speed"),  # a full-width 5
    (["--n-blades", "\uff14\uff18"], "n_blades"),
    (["--resonance-orders", "1-1000000000"], "resonance_orders"),  # not built first
    (["--resonance-orders", "1_0,2"], "resonance_orders"),
    (["--speed", "-inf"], "speed=-inf"),  # argparse took -inf for an option
    (["--shroud-stiffness", "-1e-300"], "shroud_stiffness=-1e-300"),
])
def test_loose_numbers_and_huge_order_ranges_exit_2(args: list[str], field: str) -> None:
    """bad input: numbers Python reads but a user did not mean as written, and an order
    range far past the limit (it used to be expanded first: all memory), exit 2 at once
    naming the field, no traceback."""
    proc = run_cli("solve", *args, "--json")
    assert proc.returncode == 2 and field in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr) < 600


def test_loose_numbers_in_a_design_table_are_refused(tmp_path: Path) -> None:
    """bad input: a CSV cell ``1_000`` (read by float() as 1000) names its column and row;
    an over-long value is shown shortened."""
    src = tmp_path / "d.csv"
    src.write_text("n_blades,disc_stiffness\n48,2e6\n48,1_000\n")
    out = tmp_path / "o.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(out))
    assert proc.returncode == 2 and not out.exists()
    assert "disc_stiffness='1_000'" in proc.stderr and "row 1" in proc.stderr
    proc = run_cli("solve", "--n-blades", "9" * 3000, "--json")
    assert proc.returncode == 2 and "n_blades" in proc.stderr and len(proc.stderr) < 600


@pytest.mark.parametrize("output,extra,words", [
    ("s3://bucket/x.parquet", [], "not a URL"),
    ("file:///tmp/x.parquet", [], "not a URL"),
    ("x.csv", [], "name it *.parquet"),
    ("o.parquet", ["--json"], "--json prints one design"),
])
def test_solve_designs_output_slips_exit_2(tmp_path: Path, output: str, extra: list[str],
                                           words: str) -> None:
    """bad input: ``--output`` is a local Parquet file (a URL used to become a local
    directory ``s3:``, a .csv name got Parquet), and ``--json`` does not go with
    ``--designs`` (it was ignored): status 2, nothing written."""
    src = tmp_path / "d.csv"
    src.write_text("n_blades\n48\n")
    proc = subprocess.run([sys.executable, "-m", "pipeline", "solve", "--designs", str(src),
                           "--output", output, *extra], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.csv"]


def test_a_design_table_column_without_a_name_is_refused(tmp_path: Path) -> None:
    """bad input: a CSV header cell with no name (an index written with the table) is
    refused naming its position; it was passed through as "Unnamed: 0" while n_blades
    silently took its default."""
    src = tmp_path / "d.csv"
    src.write_text(",n_packets\n24,4\n")
    out = tmp_path / "o.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(out))
    assert proc.returncode == 2 and "column 1 holds values but the header gives it no name" \
        in proc.stderr
    assert not out.exists()
    src.write_text("n_packets,\n4,\n")  # a spreadsheet's trailing empty column: taken
    assert main(["solve", "--designs", str(src), "--output", str(out)]) == 0


def test_verify_of_a_parquet_file_that_is_no_chunk_exits_2(tmp_path: Path) -> None:
    """bad input: ``verify`` of a ``solve --designs`` table is refused (status 2), not
    reported as one damaged chunk (status 1)."""
    src = tmp_path / "d.csv"
    src.write_text("n_blades\n48\n")
    out = tmp_path / "o.parquet"
    assert main(["solve", "--designs", str(src), "--output", str(out)]) == 0
    proc = run_cli("verify", str(out))
    assert proc.returncode == 2 and "not a chunk" in proc.stderr


def test_a_local_cluster_of_too_many_workers_is_refused(tmp_path: Path) -> None:
    """bad input: ``--workers 100000`` without a scheduler (a local cluster) is refused
    at once (status 2, nothing written); it used to grow the driver's memory without end."""
    study = tmp_path / "s.toml"
    study.write_text('name = "s"\n[parameters]\nn_blades = 12\nn_packets = 3\n')
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(study), "--workers",
                           "100000", "--results", str(tmp_path / "r")], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "--workers 100000" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_an_empty_scheduler_flag_is_refused(tmp_path: Path) -> None:
    """bad input: ``--scheduler ''`` is refused (status 2, nothing written); it silently
    meant a local cluster."""
    study = tmp_path / "s.toml"
    study.write_text('name = "s"\n[parameters]\nn_blades = 12\nn_packets = 3\n')
    proc = run_cli("run", str(study), "--scheduler", "", "--results", str(tmp_path / "r"))
    assert proc.returncode == 2 and "--scheduler: empty" in proc.stderr
    assert not (tmp_path / "r").exists()
