"""SAFE and interference (ZZENF) diagrams (pipeline.plots.safe)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.evaluate import evaluate_frame
from pipeline.metrics import MetricOptions
from pipeline.model.excitation import excited_harmonic
from pipeline.plots.grid import study_figures
from pipeline.plots.safe import zigzag


def test_zigzag_folds_orders_onto_nodal_diameters() -> None:
    """analytic: order k puts nodal diameter k folded into 0..n/2 on the blades: the line
    rises to n/2 and comes back (k and n − k, and k + n, alike)."""
    n = 10
    np.testing.assert_array_equal(zigzag(np.arange(0, 21), n),
                                  [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0, 1, 2, 3, 4, 5, 4, 3, 2, 1,
                                   0])
    np.testing.assert_array_equal(excited_harmonic(np.arange(1, 9), 4), [1, 2, 1, 0, 1, 2, 1, 0])


def _label_boxes(fig: object) -> list[object]:
    """The drawn white boxes of the axes' labels (orders and excited pairs), at the dpi
    the figure is saved at (safe_figure saves it at its own)."""
    fig.canvas.draw()  # type: ignore[attr-defined]
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    return [(t.get_text(), t.get_bbox_patch().get_window_extent(renderer))
            for t in fig.axes[0].texts]  # type: ignore[attr-defined]


def _markers(fig: object) -> list[tuple[float, float, float]]:
    """(x, y, half-width) in pixels of the markers the labels must not hide, read from
    the drawn axes: the red engine-order crosses and dots, the orange rings; the
    half-width is half the marker's size and of its line, from the artist itself."""
    from matplotlib.colors import to_rgba

    ax = fig.axes[0]  # type: ignore[attr-defined]
    px = fig.dpi / 72.0  # type: ignore[attr-defined]
    red = to_rgba("tab:red")
    out = []
    for c in ax.collections:
        faces = c.get_facecolor()
        if not (len(faces) == 0 or np.allclose(faces[0], red)):  # the rings, the crosses
            continue  # the modes: labels may cover them
        half = (np.sqrt(c.get_sizes()[0]) + c.get_linewidths()[0]) / 2
        out += [(x, y, half * px) for x, y in ax.transData.transform(c.get_offsets())]
    for line in ax.lines:
        if line.get_marker() == "o":  # the stored orders on the zig-zag
            half = (line.get_markersize() + line.get_markeredgewidth()) / 2
            out += [(x, y, half * px) for x, y in ax.transData.transform(line.get_xydata())]
    return out


def test_label_placer_moves_labels_clear_of_each_other_and_the_edges() -> None:
    """property: ten labels at one point, and one at the axes' right edge, all land on
    free offsets: no two boxes overlap and every box is inside the axes."""
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    from pipeline.plots.labels import LabelPlacer, above, beside

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    fig.tight_layout()
    placer = LabelPlacer(ax)
    for k in range(10):
        placer.place(f"{k}E", (0.5, 0.5), beside(9.0, 6, 11.0), fontsize=7)
    placer.place("a long label at the edge", (1.0, 0.2), above(14.0, 3, 11.0), fontsize=7,
                 bbox={"boxstyle": "round,pad=0.15", "fc": "white"})
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    boxes = [Text.get_window_extent(t, renderer) for t in ax.texts]  # text, not leader
    bounds = ax.get_window_extent(renderer)
    for a, box in enumerate(boxes):
        assert bounds.contains(box.x0, box.y0) and bounds.contains(box.x1, box.y1)
        for other in boxes[a + 1:]:
            assert not box.overlaps(other)
    plt.close(fig)


def test_safe_diagram_labels_do_not_overlap() -> None:
    """property: in the drawn SAFE diagrams of the quick start's design (γ = 1: orders 3
    and 5 both at h = 3, 2 units apart on an axis to 80; "5E" sat on "3E" before), of a
    12-packet row and of a 24-packet row with 30 orders (13 columns, many excited pairs
    side by side), no two labels overlap (orders and excited pairs) and each lies inside
    the axes, measured at the dpi the figure is saved at, and none hides an engine-order
    cross or dot or an excited pair's ring; the interference (ZZENF) diagrams of the same
    designs likewise."""
    import matplotlib.pyplot as plt

    from pipeline.plots.safe import FIGURE_DPI, safe_diagram, with_mode_forces, zzenf_diagram

    options = MetricOptions(resonance_orders=30)  # 23E, 24E, 25E at h = 1, 0, 1 (n_p = 24)
    designs = pd.DataFrame({"n_blades": 48, "n_packets": [8, 12, 24], "speed": 1.0,
                            "hub_radius": 4.0, "shroud_stiffness": 10.0})
    rows = with_mode_forces(evaluate_frame(designs, options), options, mode_shapes=True)
    for _, row in rows.iterrows():
        for draw in (safe_diagram, zzenf_diagram):
            fig = draw(row, options, "test")
            assert fig.dpi == FIGURE_DPI
            labels = _label_boxes(fig)
            assert sum(text.endswith("E") for text, _ in labels) >= 5
            if draw is safe_diagram:
                assert any("%" in text for text, _ in labels)  # an excited pair's label
            inside = fig.axes[0].get_window_extent()
            for a, (text, box) in enumerate(labels):
                assert inside.contains(box.x0, box.y0) and inside.contains(box.x1, box.y1)
                for other_text, other in labels[a + 1:]:
                    assert not box.overlaps(other), (draw.__name__, text, other_text)
            markers = _markers(fig)
            assert len(markers) >= 5
            for text, box in labels:
                for x, y, half in markers:
                    assert (box.x1 <= x - half or box.x0 >= x + half or box.y1 <= y - half
                            or box.y0 >= y + half), (draw.__name__, text, x, y)
            plt.close(fig)


def test_small_study_gets_a_safe_and_interference_diagram_per_design(tmp_path: Path) -> None:
    """unit: with at most 12 designs every design gets a SAFE and a ZZENF figure, named by
    its n, n_p and speed (and the varying parameters), each a real image."""
    frame = pd.DataFrame({"n_blades": 40, "n_packets": [8, 8, 10], "speed": [3.0, 4.0, 4.0]})
    options = MetricOptions(resonance_orders=20)
    result = evaluate_frame(frame, options)
    written = study_figures(result, "bs", tmp_path, options=options)
    names = sorted(p.name for p in written)
    for kind in ("safe", "zzenf"):
        for tag in ("n40-np8-g3", "n40-np8-g4", "n40-np10-g4"):
            assert any(n.startswith(f"bs-{kind}-{tag}") for n in names), (kind, tag, names)
    assert all(p.stat().st_size > 10_000 for p in written)


def test_physical_designs_are_named_by_their_inputs_in_their_units() -> None:
    """unit: titles and file names of physical designs name the inputs the designer gave,
    in readable units (k_S in kN/m, a_S in mm), not the dimensionless groups derived from
    them; the panels of a physical study are the inputs that vary (a thickness, not the
    β_S and slenderness it changes); titles are wrapped between parameters."""
    from pipeline.plots.grid import panel_keys
    from pipeline.plots.safe import panel_tag, parameter_text, value_text, wrap_parameters

    assert value_text("shroud_spring_rate", 229376.0) == "229.4 kN/m"
    assert value_text("shroud_spring_distance", 0.2) == "200 mm"
    assert value_text("youngs_modulus", 210e9) == "210 GPa"
    assert value_text("rpm", 6000.0) == "6000 rpm"
    assert value_text("density", 7850.0) == "7850 kg/m³"
    assert value_text("shroud_stiffness", 10.0) == "10"
    assert parameter_text("shroud_spring_distance", 0.2) == "a_S = 200 mm"
    assert parameter_text("rpm", 6000.0) == "6000 rpm"
    assert parameter_text("shroud_position", 0.8) == "ξ_S = 0.8"
    assert panel_tag(["n_packets", "shroud_spring_rate", "shroud_spring_distance"],
                     [8, 229376.0, 0.2]) == "np8-kS229.376kNpm-aS200mm"
    assert panel_tag(["n_packets", "shroud_stiffness"], [12, 20.0]) == "np12-kS20"
    assert panel_tag(["shroud_spring_rate"], [100010.0]) == "kS100.01kNpm"  # not kS100kNpm
    blade = {"n_blades": 12, "n_packets": 3, "n_modes": 3, "basis": "cantilever",
             "blade_length": "0.25 m", "chord": "40 mm", "youngs_modulus": "210 GPa",
             "density": "7850 kg/m^3", "disc_radius": "0.5 m"}
    # the thickness varies; the springs are their default dimensionless groups, so their
    # rates in N/m follow the thickness (functions of it, not inputs of their own)
    rows = [{**blade, "thickness": h, "rpm": r} for h in ("6 mm", "8 mm")
            for r in ("3000 rpm", "6000 rpm")]
    frame = evaluate_frame(pd.DataFrame(rows))
    assert frame["disc_spring_rate"].nunique() == 2  # varies, as a function of h
    assert panel_keys(frame, "rpm") == ["thickness"]
    given = evaluate_frame(pd.DataFrame([{**row, "shroud_spring_rate": k} for row in rows
                                         for k in ("100 kN/m", "200 kN/m")]))
    assert panel_keys(given, "rpm") == ["thickness", "shroud_spring_rate"]
    assert "thickness" not in panel_keys(frame, "speed")  # dimensionless: the groups
    text = wrap_parameters(", ".join(f"p{i} = {i}" for i in range(30)), width=40)
    assert all(len(line) <= 41 for line in text.split("\n"))
    assert text.replace(",\n", ", ") == ", ".join(f"p{i} = {i}" for i in range(30))
