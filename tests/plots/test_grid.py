"""Figures from stored results (pipeline.plots.grid)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.evaluate import evaluate_frame
from pipeline.plots.grid import PLOTS_DIR, crossings, panel_groups


def test_crossings_of_engine_order_lines() -> None:
    """analytic: a flat locus f = 6 meets the order-3 line 3γ at γ = 2, f = 6."""
    speed = np.linspace(0.0, 4.0, 9)
    pts = crossings(speed, np.full(9, 6.0), 3)
    assert len(pts) == 1
    np.testing.assert_allclose(pts[0], (2.0, 6.0))
    assert crossings(speed, np.full(9, 100.0), 3) == []


def test_plot_results_directory(tmp_path: Path) -> None:
    """unit: `plot DIR` draws loci per set, a Campbell diagram per panel (named by the
    panel's parameters) and, for more than 12 designs, the SAFE and interference
    diagrams of each panel's governing design into DIR/_plots, and the directory still
    reads as one Parquet dataset."""
    frame = pd.DataFrame({"speed": np.repeat(np.linspace(0, 8, 9), 2),
                          "shroud_stiffness": np.tile([10.0, 20.0], 9),
                          "n_blades": 12, "n_packets": 3})
    result = evaluate_frame(frame)
    out = tmp_path / "fig"
    out.mkdir()
    result.to_parquet(out / "part-0.parquet")
    assert main(["plot", str(out)]) == 0
    pngs = sorted(p.name for p in (out / PLOTS_DIR).glob("*.png"))
    fixed = [p for p in pngs if not p.startswith(("fig-safe-", "fig-zzenf-"))]
    assert fixed == ["fig-campbell-kS10.png", "fig-campbell-kS20.png", "fig-set1-loci.png",
                     "fig-set2-loci.png", "fig-set3-loci.png"]
    for kind in ("safe", "zzenf"):
        names = [p for p in pngs if p.startswith(f"fig-{kind}-n12-np3-g")]
        assert len(names) == 2 and {n.rsplit("-", 1)[1] for n in names} == {"kS10.png",
                                                                              "kS20.png"}
    assert all((out / PLOTS_DIR / p).stat().st_size > 10_000 for p in pngs)
    assert len(pd.read_parquet(out)) == len(frame)


def test_plot_honours_pipeline_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ``plot STUDY.toml`` looks for the results under $PIPELINE_RESULTS, as ``run``
    writes them, when --results is not given."""
    study = tmp_path / "p.toml"
    study.write_text('name = "p"\n[model]\nbasis = "cantilever"\nn_modes = 3\n'
                     "[parameters]\nn_blades = 12\nn_packets = 3\nspeed = [0.0, 2.0, 4.0]\n")
    monkeypatch.setenv("PIPELINE_RESULTS", str(tmp_path / "elsewhere"))
    assert main(["run", str(study), "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["plot", str(study)]) == 0
    out = capsys.readouterr().out
    assert str(tmp_path / "elsewhere" / "p" / "_plots") in out


def test_plot_of_a_results_directory_draws_the_operating_band(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """unit: ``plot RESULTS_DIR`` reads ``[operating]`` from the study file the manifest
    records (it is not part of the results), so it draws what ``plot STUDY.toml`` draws,
    file for file; figures of an earlier plot that are not drawn again are removed; a
    study file that now defines other results is not used (no band)."""
    import pipeline.plots.grid as grid_module

    study = tmp_path / "p.toml"
    text = ('name = "p"\n[model]\nbasis = "cantilever"\nn_modes = 3\n[parameters]\n'
            "n_blades = 12\nn_packets = 3\nshroud_stiffness = [10.0, 20.0]\n"
            "speed = { linspace = [0.0, 8.0, 9] }\n[operating]\nspeed = 4.0\nband = [3.0, 5.0]\n")
    study.write_text(text)
    root = tmp_path / "results"
    assert main(["run", str(study), "--workers", "1", "--no-progress", "--results",
                 str(root)]) == 0
    seen: list[object] = []
    real = grid_module.shade_operating

    def spy(ax: object, operating: object, axes: object) -> bool:
        seen.append(operating)
        return real(ax, operating, axes)  # type: ignore[arg-type]

    monkeypatch.setattr(grid_module, "shade_operating", spy)
    plots = root / "p" / PLOTS_DIR
    assert main(["plot", str(study), "--results", str(root)]) == 0
    from_file = sorted(p.name for p in plots.glob("*.png"))
    (plots / "p-safe-stale.png").write_bytes(b"not a figure of this plot")
    seen.clear()
    assert main(["plot", str(root / "p")]) == 0
    assert seen and all(op == {"name": "speed", "point": 4.0, "band": (3.0, 5.0)}
                        for op in seen)
    assert sorted(p.name for p in plots.glob("*.png")) == from_file

    study.write_text(text.replace("[10.0, 20.0]", "[10.0, 30.0]"))  # other results now
    seen.clear()
    assert main(["plot", str(root / "p")]) == 0
    assert seen and all(op is None for op in seen)
    capsys.readouterr()


def test_loci_cluster_at_the_operating_point() -> None:
    """unit: the loci are coloured by the clusters at the operating point when it is one of
    the swept values (the title says so, no second line drawn over it), else at the middle
    speed (dotted); more than 10 clusters get 20 colours, none twice (a designer's trial:
    the dotted line was hidden under the operating line, and 12-13 clusters repeated the
    10-colour palette)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.plots.grid import draw_loci

    frame = evaluate_frame(pd.DataFrame({"speed": np.linspace(0.0, 8.0, 9), "n_blades": 48,
                                         "n_packets": 4, "basis": "cantilever",
                                         "n_modes": 3}))
    fig, ax = plt.subplots()
    draw_loci(ax, frame, 1, point=2.0)
    assert "at the operating point, γ = 2" in ax.get_title()
    assert not ax.lines[48:]  # the 48 loci only
    colours = {line.get_color() for line in ax.lines}
    count = int(ax.get_title().rsplit(": ", 1)[1].split()[0])
    assert len(colours) == min(count, 20)
    ax.clear()
    draw_loci(ax, frame, 1, point=2.5)  # not swept: the middle speed, dotted
    assert "γ = 4 (dotted)" in ax.get_title() and len(ax.lines) == 49
    plt.close(fig)


def test_figures_of_awkward_studies(tmp_path: Path) -> None:
    """fault: studies an audit of `plot` found failing, each now drawn: stretch-coupled
    designs (no mode vectors: the SAFE and interference diagrams are left out, the
    Campbell crossings say their excitation is not known; the command ended with status
    2), a speed that varies only with another parameter (a [[zip]] or a sample: a
    spectrum, not empty loci panels, and at most MAX_DESIGNS designs with SAFE diagrams,
    not every design), and a speed near zero (the interference diagram asked for 10⁸
    engine orders)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.metrics import MetricOptions
    from pipeline.plots.grid import study_figures
    from pipeline.plots.safe import MAX_DESIGNS, MAX_ZIGZAG, with_mode_forces, zzenf_diagram

    stretch = evaluate_frame(pd.DataFrame({"speed": np.linspace(0, 6, 7), "n_blades": 12,
                                           "n_packets": 3, "coupling": "stretch",
                                           "n_modes": 3}))
    assert stretch["safe_margin"].isna().all()
    names = [p.name for p in study_figures(stretch, "st", tmp_path / "st")]
    assert "st-campbell.png" in names
    assert not [n for n in names if n.startswith(("st-safe", "st-zzenf"))]

    rng = np.random.default_rng(3)
    zipped = evaluate_frame(pd.DataFrame({"speed": rng.uniform(1, 9, 30),
                                          "shroud_stiffness": rng.uniform(1, 50, 30),
                                          "n_blades": 12, "n_packets": 3, "n_modes": 3,
                                          "basis": "cantilever"}))
    names = [p.name for p in study_figures(zipped, "z", tmp_path / "z")]
    assert "z-spectrum.png" in names and not [n for n in names if "loci" in n]
    assert len([n for n in names if n.startswith("z-safe-")]) == MAX_DESIGNS

    slow = with_mode_forces(evaluate_frame(pd.DataFrame({"speed": [1e-6], "n_blades": 12,
                                                         "n_packets": 3, "n_modes": 3})),
                            MetricOptions(), mode_shapes=True)
    fig = zzenf_diagram(slow.iloc[0], MetricOptions(), "near standstill")
    assert max(len(line.get_xdata()) for line in fig.axes[0].lines) <= MAX_ZIGZAG + 1
    plt.close(fig)


def test_panels_in_the_order_the_study_lists_them() -> None:
    """property: Fig. 13 lists n_p = 12 as (a) and 6 as (b); its panels come in that order,
    not sorted by value, whatever order the rows arrive in."""
    from pipeline.grid.studyfile import load_study

    study = load_study(Path(__file__).resolve().parents[2] / "studies" / "fig13-packets.toml")
    frame = pd.concat([study.chunk(i) for i in range(study.n_chunks)]).iloc[::-1]
    groups = panel_groups(frame, ["n_packets"])
    assert [values for values, _ in groups] == [(12,), (6,)]


def test_plot_of_incomplete_results_warns(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """unit: a results directory holding fewer designs than its study (a chunk file
    deleted) still plots, status 0, with a ``warning:`` on stderr naming the counts, from
    the study file and from the directory; complete results plot without one."""
    study = tmp_path / "p.toml"
    study.write_text('name = "p"\nchunk_size = 2\n[model]\nbasis = "cantilever"\n'
                     "n_modes = 3\n[parameters]\nn_blades = 12\nn_packets = 3\n"
                     "speed = [0.0, 2.0, 4.0, 6.0]\n")
    assert main(["run", str(study), "--workers", "1", "--no-progress",
                 "--results", str(tmp_path)]) == 0
    assert main(["plot", str(study), "--results", str(tmp_path)]) == 0
    assert "warning" not in capsys.readouterr().err
    next((tmp_path / "p").glob("*.parquet")).unlink()
    for target in ([str(study), "--results", str(tmp_path)], [str(tmp_path / "p")]):
        assert main(["plot", *target]) == 0
        err = capsys.readouterr().err
        assert "warning:" in err and "2 of the study's 4 designs" in err
