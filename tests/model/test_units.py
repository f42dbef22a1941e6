"""Engineering units (pipeline.model.units): physical designs onto the dimensionless model.

The worked example of docs/model.md ("Engineering units") is the blade used throughout:
l = 0.5 m, b₀ = 0.1 m, h₀ = 10 mm, E = 210 GPa, ρ = 7850 kg/m³, r = 0.8 m, 3000 rpm.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipeline.cli import main
from pipeline.errors import DesignError
from pipeline.evaluate import evaluate_frame
from pipeline.model import make_designs, solve
from pipeline.model.units import (
    COUNTERPARTS,
    bending_stiffness,
    hertz,
    mass_per_length,
    physical_designs,
    quantity,
    slenderness,
    time_scale,
    to_model,
    to_physical,
)

BLADE = {"blade_length": "0.5 m", "chord": "0.1 m", "thickness": "10 mm",
         "youngs_modulus": "210 GPa", "density": "7850 kg/m^3"}
EXAMPLE = {**BLADE, "disc_radius": "0.8 m", "rpm": "3000 rpm"}


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_worked_example_by_hand() -> None:
    """analytic: the docs' worked example to its printed digits: EI₀ = 1750 N m²,
    ρ₀ = 7.85 kg/m, T = 16.744 ms, γ = 5.2602, δ = 1.6, S = 173.21, β_S = 10 for
    k_S = 1.4e5 N/m, ξ_S = 0.8 for a_S = 0.4 m."""
    ei0 = bending_stiffness(210e9, 0.1, 0.01)
    rho0 = mass_per_length(7850.0, 0.1, 0.01)
    t = time_scale(rho0, ei0, 0.5)
    assert f"{ei0:.6g}" == "1750" and f"{rho0:.4g}" == "7.85"
    assert f"{t * 1e3:.3f}" == "16.744"
    assert f"{slenderness(0.5, 0.1, 0.01):.2f}" == "173.21"
    model, phys = to_model({**EXAMPLE, "shroud_spring_rate": "1.4e5 N/m",
                            "shroud_spring_distance": "0.4 m"})
    assert phys is not None
    assert f"{float(model['speed'][0]):.4f}" == "5.2602"
    assert float(model["hub_radius"][0]) == pytest.approx(1.6, rel=1e-15)
    assert float(model["shroud_stiffness"][0]) == pytest.approx(10.0, rel=1e-14)
    assert float(model["shroud_position"][0]) == pytest.approx(0.8, rel=1e-15)
    assert phys.time_scale_s[0] == pytest.approx(t, rel=1e-15)
    # the default disc spring β_D = 2e6 at ξ_D = 0.1 is k_D = 2.8e10 N/m at 50 mm
    assert phys.columns["disc_spring_rate"][0] == pytest.approx(2.8e10, rel=1e-14)
    assert phys.columns["disc_spring_distance"][0] == pytest.approx(0.05, rel=1e-15)


def test_cantilever_fundamental_in_hz() -> None:
    """analytic: the example blade alone, not rotating, no springs, is the uniform
    cantilever: f₁ = 1.8751²/(2π T) = 3.5160/(2π · 0.016744 s) = 33.42 Hz."""
    designs, phys = physical_designs(**BLADE, rpm=0, disc_spring_rate=0,
                                     shroud_spring_rate=0, n_blades=1, n_packets=1)
    assert phys is not None
    f_hz = phys.hertz([solve(designs).design(0)["frequency"]])[0]
    assert f_hz is not None
    assert f"{f_hz[0]:.2f}" == "33.42"
    beta1 = 1.8751040687119611
    assert f_hz[0] == pytest.approx(beta1**2 / (2 * math.pi * phys.time_scale_s[0]),
                                    rel=1e-7)


def test_physical_and_dimensionless_spellings_agree() -> None:
    """exactness: a physical design and its dimensionless spelling (γ, δ, β, ξ computed
    by hand) give the same frequencies to rounding; frequencies_hz = ωT/(2πT) exactly."""
    t = math.sqrt(7.85 * 0.5**4 / 1750.0)
    gamma = 3000 * 2 * math.pi / 60 * t
    physical = pd.DataFrame({**{k: [v] for k, v in EXAMPLE.items()}, "n_blades": [12],
                             "n_packets": [3], "shroud_spring_rate": ["140 kN/m"],
                             "shroud_spring_distance": ["400 mm"], "thickness_taper": [0.2]})
    dimensionless = pd.DataFrame({"n_blades": [12], "n_packets": [3], "speed": [gamma],
                                  "hub_radius": [1.6], "shroud_stiffness": [10.0],
                                  "shroud_position": [0.8], "thickness_taper": [0.2]})
    a = evaluate_frame(physical)
    b = evaluate_frame(dimensionless)
    np.testing.assert_allclose(a["frequencies"][0], b["frequencies"][0], rtol=1e-12)
    for name in ("set1_min", "set1_width", "resonance_margin", "set2_clusters"):
        assert a[name][0] == pytest.approx(b[name][0], rel=1e-10)
    assert a["time_scale_s"][0] == pytest.approx(t, rel=1e-15)
    assert a["rpm"][0] == 3000.0
    assert np.array_equal(a["frequencies_hz"][0],
                          a["frequencies"][0] / (2.0 * np.pi * a["time_scale_s"][0]))
    assert "frequencies_hz" not in b.columns and "rpm" not in b.columns


def test_dimensionless_rows_and_columns_unchanged() -> None:
    """exactness: a table without physical columns gives exactly the columns and values
    it gave before units existed (the same call path, no physical columns added)."""
    frame = pd.DataFrame({"n_blades": [12, 12], "n_packets": [3, 4], "speed": [1.0, 2.0]})
    out = evaluate_frame(frame)
    assert not {"frequencies_hz", "rpm", "time_scale_s", "blade_length"} & set(out.columns)
    designs = make_designs(n_blades=[12, 12], n_packets=[3, 4], speed=[1.0, 2.0])
    direct = solve(designs)
    np.testing.assert_array_equal(out["frequencies"][1][:12],
                                  np.sort(direct.design(1)["frequency"])[:12])


def test_mixed_table_rows() -> None:
    """unit: physical and dimensionless rows in one table: a row without physical values
    has NaN physical columns and a null frequencies_hz."""
    frame = pd.DataFrame({**{k: [v, None] for k, v in EXAMPLE.items()},
                          "speed": [None, 5.0], "n_blades": 6, "n_packets": 2})
    out = evaluate_frame(frame)
    assert out["rpm"].tolist()[0] == 3000.0 and math.isnan(out["rpm"][1])
    assert out["frequencies_hz"][1] is None
    assert out["speed"][1] == 5.0 and out["speed"][0] == pytest.approx(5.260241525842, 1e-12)


@pytest.mark.parametrize("name,spellings", [
    ("blade_length", [0.5, "0.5", "0.5 m", "50 cm", "500 mm", "0.5 meter", "0.5m"]),
    ("youngs_modulus", [2.1e11, "210 GPa", "2.1e11 Pa", "210e9 N/m^2", "210000 MPa",
                        "210 kN/mm**2"]),
    ("density", [7850, "7850 kg/m^3", "7850 kg/m³", "7.85 g/cm^3", "7850 kg/m**3"]),
    ("rpm", [3000, "3000", "3000 rpm", "3000 RPM", "3000 rev/min", "50 rev/s",
             "3000 revolutions per minute", f"{100 * math.pi} rad/s", "18000 deg/s"]),
    ("shroud_spring_rate", [1.4e5, "1.4e5 N/m", "140 kN/m", "140 N/mm", "1.4e5 kg/s^2"]),
])
def test_equivalent_spellings_give_the_same_design(name: str, spellings: list[object]
                                                    ) -> None:
    """property: every spelling of one value gives the same number (to rounding) and so
    the same dimensionless design."""
    values = [quantity(name, s) for s in spellings]
    np.testing.assert_allclose(values, values[0], rtol=1e-14)
    rows = [to_model({**EXAMPLE, name: s})[0] for s in spellings]
    for row in rows[1:]:
        for key in ("speed", "hub_radius", "slenderness"):
            np.testing.assert_allclose(row[key], rows[0][key], rtol=1e-14)


@pytest.mark.parametrize("field,value,words", [
    ("blade_length", "-0.5 m", "a length > 0"),
    ("blade_length", 0, "a length > 0"),
    ("youngs_modulus", "0 GPa", "a pressure > 0"),
    ("rpm", "3000 m", "m is not an angular speed"),
    ("rpm", "50 Hz", "needs an angle"),
    ("rpm", "3000 1/min", "needs an angle"),
    ("density", "7850 kg/m^2", "is not a density"),
    ("chord", "0.1 furlongz", "unknown unit"),
    ("thickness", "ten mm", "unknown unit"),
    ("disc_radius", "nan m", "a length >= 0"),
    ("shroud_spring_rate", "1e5 N", "is not a spring rate"),
    # pint would read juxtaposition as a product and evaluate arithmetic: 0 rpm, 400 N/m
    ("rpm", "3 000 rpm", "no digit groups"),
    ("rpm", "3 000", "no digit groups"),
    ("shroud_spring_rate", "1 400 N/m", "no digit groups"),
    ("disc_radius", "0 .8 m", "no digit groups"),
    ("rpm", "2*1500 rpm", "no digit groups or arithmetic"),
    ("shroud_spring_rate", "1e5 N/m * 0", "no arithmetic"),
    ("rpm", "1_000 rpm", "one number, then its unit"),
    ("rpm", "\uff13\uff10\uff10\uff10 rpm", "plain number"),  # full-width digits
    ("rpm", "rpm", "plain number"),
    ("rpm", "3000 %", "one number, then its unit"),
])
def test_bad_values_are_refused_naming_field(field: str, value: object, words: str) -> None:
    """unit: bad units, wrong dimensions and unphysical values name field and value."""
    with pytest.raises(DesignError) as err:
        physical_designs(**{**EXAMPLE, field: value})
    assert err.value.field == field and err.value.value == value
    assert words in str(err.value) and field in str(err.value)


@pytest.mark.parametrize("extra,both", [
    ({"speed": 5.0}, ("rpm", "speed")),
    ({"hub_radius": 1.0}, ("disc_radius", "hub_radius")),
    ({"shroud_spring_rate": "1e5 N/m", "shroud_stiffness": 10.0},
     ("shroud_spring_rate", "shroud_stiffness")),
    ({"disc_spring_distance": "5 cm", "disc_position": 0.1},
     ("disc_spring_distance", "disc_position")),
    ({"slenderness": 70.0}, ("slenderness", "blade_length")),
])
def test_mixtures_are_refused_naming_both(extra: dict[str, object],
                                          both: tuple[str, str]) -> None:
    """unit: a quantity given in both spellings is refused, the message naming both."""
    with pytest.raises(DesignError) as err:
        physical_designs(**EXAMPLE, **extra)
    assert all(name in str(err.value) for name in both)


def test_incomplete_blade_and_spring_beyond_tip_refused() -> None:
    """unit: a physical value without the whole blade, and a spring beyond the tip."""
    with pytest.raises(DesignError, match="density") as err:
        physical_designs(**{k: v for k, v in EXAMPLE.items() if k != "density"})
    assert err.value.field == "density"
    assert str(err.value).startswith("missing density (design row 0): needed with ")
    with pytest.raises(DesignError, match="shroud_spring_distance") as err:
        physical_designs(**EXAMPLE, shroud_spring_distance="0.6 m")
    assert "blade_length (0.5 m)" in str(err.value)


def test_hertz_is_the_plain_formula() -> None:
    """exactness: hertz(ωT, T) is ωT / (2π T), bit for bit."""
    f = np.array([1.0, 3.5, 22.4])
    assert np.array_equal(hertz(f, 0.0167), f / (2.0 * np.pi * 0.0167))


# ------------------------------------------------------------------ command line


def test_solve_json_physical(tmp_path: Path) -> None:
    """unit: `solve --json` with the documented flags reports frequencies_hz, rpm and
    time_scale_s beside the dimensionless values; `--thickness` is h₀, never the taper."""
    args = ["solve", "--n-blades", "6", "--n-packets", "2", "--blade-length", "0.5",
            "--chord", "0.1 m", "--thickness", "0.01", "--youngs-modulus", "210 GPa",
            "--density", "7850", "--disc-radius", "0.8", "--rpm", "3000",
            "--shroud-spring-rate", "1.4e5 N/m", "--shroud-spring-distance", "0.4 m",
            "--json"]
    proc = run_cli(*args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["rpm"] == 3000.0
    assert out["time_scale_s"] == pytest.approx(0.016743868813901, rel=1e-12)
    assert out["parameters"]["thickness_taper"] == 0.0
    assert out["parameters"]["shroud_position"] == pytest.approx(0.8)
    assert out["physical"]["thickness"] == 0.01
    f, hz = np.asarray(out["frequencies"]), np.asarray(out["frequencies_hz"])
    assert np.array_equal(hz, f / (2.0 * np.pi * out["time_scale_s"]))
    plain = run_cli("solve", "--n-blades", "6", "--n-packets", "2", "--json", cwd=tmp_path)
    assert "frequencies_hz" not in json.loads(plain.stdout)


@pytest.mark.parametrize("args,words", [
    (["--rpm", "3000 m"], ["rpm", "3000 m"]),
    (["--rpm", "3000", "--speed", "5"], ["rpm", "speed"]),
    (["--youngs-modulus", "0"], ["youngs_modulus"]),
    (["--blade-length", "-1"], ["blade_length", "-1"]),
    (["--thickness", "0.01"], ["blade_length"]),  # needs the whole blade, not a taper
])
def test_bad_physical_options_exit_2(args: list[str], words: list[str],
                                     tmp_path: Path) -> None:
    """unit: bad physical options exit 2 naming the field (and value), no traceback,
    nothing written."""
    base = [] if args[0] == "--thickness" else [
        "--blade-length", "0.5", "--chord", "0.1", "--thickness", "0.01",
        "--youngs-modulus", "2.1e11", "--density", "7850"]
    given = dict(zip(base[::2], base[1::2], strict=True))
    given.update(dict(zip(args[::2], args[1::2], strict=True)))
    flat = [x for kv in given.items() for x in kv]
    proc = run_cli("solve", *flat, "--json", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert all(w in proc.stderr for w in words), proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not any(tmp_path.iterdir())


def test_designs_table_physical(tmp_path: Path) -> None:
    """unit: `solve --designs` reads physical columns with unit strings (CSV) and writes
    the physical columns and frequencies_hz; a bad unit exits 2 and writes nothing."""
    src = tmp_path / "d.csv"
    table = pd.DataFrame({**{k: [v, v] for k, v in BLADE.items()}, "n_blades": 6,
                          "n_packets": 2, "rpm": ["0 rpm", "3000 rpm"]})
    table.to_csv(src, index=False)
    dst = tmp_path / "o.parquet"
    assert main(["solve", "--designs", str(src), "--output", str(dst)]) == 0
    out = pd.read_parquet(dst)
    assert out["rpm"].tolist() == [0.0, 3000.0] and out["speed"][0] == 0.0
    assert out["blade_length"].tolist() == [0.5, 0.5]
    np.testing.assert_array_equal(out["frequencies_hz"][1],
                                  out["frequencies"][1] / (2 * np.pi * out["time_scale_s"][1]))
    table.assign(rpm=["0 rpm", "3000 m"]).to_csv(src, index=False)
    bad = tmp_path / "bad.parquet"
    proc = run_cli("solve", "--designs", str(src), "--output", str(bad))
    assert proc.returncode == 2 and "rpm" in proc.stderr and "3000 m" in proc.stderr
    assert "design row 1" in proc.stderr and not bad.exists()
    table.assign(speed=[1.0, 2.0]).to_parquet(tmp_path / "mix.parquet")
    proc = run_cli("solve", "--designs", str(tmp_path / "mix.parquet"), "--output", str(bad))
    assert proc.returncode == 2 and "rpm" in proc.stderr and "speed" in proc.stderr
    assert not bad.exists()


@given(length=st.floats(0.05, 2.0), chord=st.floats(0.005, 0.3),
       thickness=st.floats(0.001, 0.05), modulus=st.floats(1e9, 4e11),
       density=st.floats(1e3, 2e4), radius=st.floats(0.0, 3.0), rpm=st.floats(0.0, 2e4),
       rate=st.floats(0.0, 1e9), where=st.floats(0.05, 1.0))
def test_conversions_invert(length: float, chord: float, thickness: float, modulus: float,
                            density: float, radius: float, rpm: float, rate: float,
                            where: float) -> None:
    """property: converting a physical design to γ, δ, β, ξ and back gives the physical
    values again (to rounding), for any blade."""
    given_values = {"disc_radius": radius, "rpm": rpm, "disc_spring_rate": rate,
                    "shroud_spring_rate": rate / 3, "disc_spring_distance": where * length,
                    "shroud_spring_distance": length}
    model, phys = to_model({"blade_length": length, "chord": chord, "thickness": thickness,
                            "youngs_modulus": modulus, "density": density, **given_values})
    assert phys is not None
    ei0, t = phys.columns["bending_stiffness"], phys.time_scale_s
    for name, value in given_values.items():
        back = to_physical(name, np.asarray(model[COUNTERPARTS[name]]), length, ei0, t)
        np.testing.assert_allclose(back, value, rtol=1e-12, atol=1e-300)
    assert phys.columns["rpm"][0] == rpm  # the given value itself is reported


def test_a_blade_whose_time_scale_vanishes_is_refused() -> None:
    """bad input: E = 1e300 with ρ = 1e-300 is each in range, but T = sqrt(ρ₀l⁴/EI₀)
    underflows to 0 (every rpm became γ = 0, frequencies in Hz NaN): refused naming
    youngs_modulus and T."""
    with pytest.raises(DesignError, match=r"youngs_modulus.*T = sqrt"):
        physical_designs(**{**EXAMPLE, "youngs_modulus": 1e300, "density": 1e-300})
