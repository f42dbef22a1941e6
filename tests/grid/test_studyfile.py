"""Study files: expansion, determinism, chunking and validation errors."""

from __future__ import annotations

import itertools
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import StudyError
from pipeline.grid.studyfile import load_study, parse_study

STUDIES = Path(__file__).resolve().parents[2] / "studies"
SHIPPED = sorted(STUDIES.glob("*.toml"))


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def all_designs(study) -> pd.DataFrame:
    return pd.concat([study.chunk(i) for i in range(study.n_chunks)], ignore_index=True)


# ------------------------------------------------------------------------- expansion


def test_full_factorial_order_matches_itertools_product(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
        chunk_size = 7
        [parameters]
        n_packets = [4, 6, 8]
        hub_radius = { linspace = [0.0, 4.0, 3] }
        shroud_stiffness = { logspace = [1.0, 100.0, 3] }
        speed = { values = [0.0, 5.0] }
        thickness_taper = 0.2
    """))
    assert study.n_designs == study.n_enumerated == 3 * 3 * 3 * 2
    frame = all_designs(study)
    expected = list(itertools.product([4, 6, 8], [0.0, 2.0, 4.0], [1.0, 10.0, 100.0],
                                      [0.0, 5.0]))
    got = list(frame[["n_packets", "hub_radius", "shroud_stiffness", "speed"]]
               .itertuples(index=False, name=None))
    np.testing.assert_allclose(np.array(got, dtype=float), np.array(expected, dtype=float))
    assert frame["design_id"].tolist() == list(range(54))
    assert (frame["thickness_taper"] == 0.2).all()
    # defaults of the model fill the rest
    assert (frame["n_blades"] == 48).all() and (frame["disc_stiffness"] == 2e6).all()
    assert frame["n_blades"].dtype == np.int64 and frame["speed"].dtype == np.float64


def test_zip_integer_range_and_derived_blades(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
        [parameters]
        blades_per_packet = { from = 2, to = 6, step = 2 }
        speed = [1.0, 2.0]
        [[zip]]
        n_packets = [4, 6]
        shroud_position = [1.0, 0.7]
    """))
    frame = all_designs(study)
    assert study.n_designs == 2 * 3 * 2
    # zip block comes first (slowest), then parameter axes in file order
    assert frame["n_packets"].tolist()[:6] == [4] * 6
    assert frame.loc[frame.n_packets == 6, "shroud_position"].eq(0.7).all()
    assert (frame["n_blades"] == frame["n_packets"] * np.tile(np.repeat([2, 4, 6], 2), 2)).all()


@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_samples_are_deterministic_and_random_access(tmp_path: Path, method: str) -> None:
    text = f"""
        chunk_size = 37
        indivisible = "skip"
        [sample]
        method = "{method}"
        n = 300
        seed = 11
        [sample.ranges]
        speed = [0.0, 10.0]
        shroud_stiffness = {{ low = 1.0, high = 100.0, scale = "log" }}
        n_packets = [2, 12]
        [parameters]
        hub_radius = [0.0, 4.0]
    """
    a = load_study(write(tmp_path, text))
    b = load_study(write(tmp_path, text.replace("chunk_size = 37", "chunk_size = 1000"),
                         "b.toml"))
    fa, fb = all_designs(a), all_designs(b)
    pd.testing.assert_frame_equal(fa, fb)  # values of a design id do not depend on chunking
    assert a.n_designs == len(fa) and a.n_enumerated == 600
    assert fa["speed"].between(0.0, 10.0).all()
    assert fa["shroud_stiffness"].between(1.0, 100.0).all()
    assert set(fa["n_packets"]) <= set(range(2, 13))
    assert (48 % fa["n_packets"] == 0).all()  # skip policy
    # random access: any subset of ids decodes to the same values
    ids = fa["design_id"].to_numpy()[::17][::-1]
    sub = a.designs(ids).set_index("design_id")
    pd.testing.assert_frame_equal(sub.sort_index(), fa.set_index("design_id").loc[sorted(ids)])
    sample = a.blocks[0].sample
    assert sample is not None
    u = sample.unit(np.arange(300, dtype=np.int64))
    assert u.shape == (300, 3) and ((u >= 0) & (u < 1)).all()
    if method == "lhs":  # one point per stratum in every dimension
        for j in range(3):
            assert sorted(np.floor(u[:, j] * 300).astype(int)) == list(range(300))


def test_skip_policy_keeps_ids_stable(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
        chunk_size = 4
        indivisible = "skip"
        [parameters]
        n_blades = [24, 30]
        n_packets = [4, 5, 6]
        speed = [0.0, 1.0, 2.0]
    """))
    frame = all_designs(study)
    ok = [(nb, npk) for nb in (24, 30) for npk in (4, 5, 6) if nb % npk == 0]
    assert study.n_designs == len(ok) * 3 == len(frame)
    assert sum(study.chunk_design_count(i) for i in range(study.n_chunks)) == study.n_designs
    assert (frame.n_blades % frame.n_packets == 0).all()
    # ids are positions in the full product, skipped ones simply absent
    expected = [i for i, (nb, npk, _) in enumerate(
        itertools.product((24, 30), (4, 5, 6), range(3))) if nb % npk == 0]
    assert frame.design_id.tolist() == expected


def test_hash_is_canonical(tmp_path: Path) -> None:
    base = """
        name = "h"
        description = "one"
        [parameters]
        speed = { linspace = [0, 10, 11] }
        [search]
        objective = "anything: parsed elsewhere"
    """
    a = load_study(write(tmp_path, base, "a.toml"))
    b = load_study(write(tmp_path, base.replace('"one"', '"two"')
                         .replace("[0, 10, 11]", "[0.0, 10.0, 11]"), "b.toml"))
    c = load_study(write(tmp_path, base.replace("11]", "12]"), "c.toml"))
    assert a.definition_hash == b.definition_hash  # description, int/float spelling
    assert a.definition_hash != c.definition_hash
    assert a.file_sha256 != b.file_sha256
    assert len(a.definition_hash) == 64


def test_shipped_studies_load() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"table2", "fig04-speed", "fig07-disc-stiffness", "fig08-shroud-stiffness",
            "fig09-shroud-position", "fig10-hub-radius", "fig11-taper-separate",
            "fig12-taper-together", "fig13-packets", "fig14-blades", "grid-million"} <= names
    from pipeline.search import is_search_file, load_search

    for path in SHIPPED:  # a search file is read by the search parser
        study = load_search(path) if is_search_file(path) else load_study(path)
        assert study.name == path.stem
    t2 = load_study(STUDIES / "table2.toml")
    assert t2.model["basis"] == "cantilever" and t2.model["n_modes"] == 5
    frame = t2.chunk(0)
    assert frame[["thickness_taper", "width_taper"]].values.tolist() == [
        [0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5]]
    f14 = all_designs(load_study(STUDIES / "fig14-blades.toml"))
    assert set(map(tuple, f14[["n_blades", "n_packets"]].drop_duplicates().values)) == {
        (24, 4), (24, 6)}


def test_grid_million_chunks_are_lazy() -> None:
    study = load_study(STUDIES / "grid-million.toml")
    assert study.n_designs == 1_000_000
    last = study.chunk(study.n_chunks - 1)
    assert last["design_id"].iloc[-1] == 999_999
    assert len(last) == study.chunk_size
    assert set(last["n_blades"] % last["n_packets"]) == {0}
    mid = study.chunk(study.n_chunks // 2)
    assert mid["design_id"].is_monotonic_increasing and len(mid) == study.chunk_size


# ------------------------------------------------------------------------ bad files

BAD = {
    "toml-syntax": ("[parameters\nspeed = 1", "<toml>", None),
    "unknown-top-key": ("chunksize = 10", "chunksize", "10"),
    "unknown-parameter": ("[parameters]\nsped = 5", "parameters.sped", "did you mean"),
    "out-of-range": ("[parameters]\nthickness_taper = 1.2", "parameters.thickness_taper",
                     "1.2"),
    "wrong-type": ('[parameters]\nspeed = "fast"', "parameters.speed", "'fast'"),
    "bool-number": ("[parameters]\nhub_radius = true", "parameters.hub_radius", "True"),
    "non-integer-blades": ("[parameters]\nn_blades = 48.5", "parameters.n_blades", "48.5"),
    "linspace-arity": ("[parameters]\nspeed = { linspace = [0, 10] }",
                       "parameters.speed.linspace", "[0, 10]"),
    "linspace-count": ("[parameters]\nspeed = { linspace = [0, 10, 0] }",
                       "parameters.speed.linspace.num", "0"),
    "logspace-nonpositive": ("[parameters]\nshroud_stiffness = { logspace = [0, 10, 3] }",
                             "parameters.shroud_stiffness.logspace", "[0, 10, 3]"),
    "empty-list": ("[parameters]\nspeed = []", "parameters.speed", "[]"),
    "repeated-values": ("[parameters]\nspeed = [1.0, 1.0]", "parameters.speed", "[1.0, 1.0]"),
    "zip-lengths": ("[[zip]]\nthickness_taper = [0.1, 0.2]\nwidth_taper = [0.1]", "zip[0]",
                    "thickness_taper"),
    "given-twice": ("[parameters]\nspeed = [1.0, 2.0]\n[[zip]]\nspeed = [3.0]\nhub_radius = [1.0]",
                    "parameters.speed", "zip[0].speed"),
    "indivisible-reject": ("[parameters]\nn_blades = 48\nn_packets = [8, 5]",
                           "parameters.n_packets", "5"),
    "bad-policy": ('indivisible = "drop"', "indivisible", "'drop'"),
    "sample-method": ('[sample]\nmethod = "halton"\nn = 4\nseed = 1\n[sample.ranges]\n'
                      "speed = [0, 1]", "sample.method", "'halton'"),
    "sample-no-seed": ('[sample]\nmethod = "sobol"\nn = 4\n[sample.ranges]\nspeed = [0, 1]',
                       "sample.seed", "reproducible"),
    "sample-bounds": ('[sample]\nmethod = "random"\nn = 4\nseed = 1\n[sample.ranges]\n'
                      "speed = [5, 1]", "sample.ranges.speed", "[5, 1]"),
    "sample-equal-bounds": ('[sample]\nmethod = "random"\nn = 4\nseed = 1\n[sample.ranges]\n'
                            "speed = [1.0, 1.0]", "sample.ranges.speed", "[1.0, 1.0]"),
    "chunk-size": ("chunk_size = 0", "chunk_size", "0"),
    "store-n-sets": ("[store]\nn_sets = 9\n[model]\nbasis = 'cantilever'\nn_modes = 5",
                     "store.n_sets", "9"),
    "store-tolerance": ("[store]\ncluster_tolerance = -1.0", "store.cluster_tolerance", "-1.0"),
    "model-basis": ('[model]\nbasis = "chebyshev"', "model.basis", "'chebyshev'"),
    "model-method": ('[model]\nmethod = "fast"', "model.method", "'fast'"),
    "enriched-few-modes": ('[model]\nbasis = "enriched"\nn_modes = 2', "model.n_modes", "2"),
    "blades-twice": ("[parameters]\nn_blades = 48\nblades_per_packet = 6",
                     "parameters.blades_per_packet", "n_blades"),
    "bad-name": ('name = "../escape"', "name", "'../escape'"),
    "range-on-float": ("[parameters]\nspeed = { from = 0, to = 5 }", "parameters.speed.from",
                       "linspace"),
    "integer-linspace": ("[parameters]\nn_packets = { linspace = [2, 12, 4] }",
                         "parameters.n_packets.linspace", "[2, 12, 4]"),
    "unknown-store-key": ("[store]\nmodes = true", "store.modes", "mode_shapes"),
    "orders-list-zero": ("[store]\nresonance_orders = [1, 0, 92]",
                         "store.resonance_orders[1]", "0"),
    "orders-repeated": ("[store]\nresonance_orders = [1, 2, 2]", "store.resonance_orders",
                        "repeated"),
    "orders-empty": ("[store]\nresonance_orders = []", "store.resonance_orders", "[]"),
    "threshold-high": ("[store]\nexcitation_threshold = 2.0", "store.excitation_threshold",
                       "2.0"),
    "mode-forces-text": ("[store]\nmode_forces = 'yes'", "store.mode_forces", "yes"),
    "nothing-left": ('indivisible = "skip"\n[parameters]\nn_blades = 7\nn_packets = [2, 3]',
                     "indivisible", "no design"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_study_names_file_key_and_value(tmp_path: Path, case: str) -> None:
    text, key, fragment = BAD[case]
    path = write(tmp_path, text, f"{case}.toml")
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(StudyError) as info:
        load_study(path)
    message = str(info.value)
    assert str(path) in message
    assert key in message, message
    if fragment is not None:
        assert fragment in message, message
    assert info.value.key.startswith(key.split(".")[0])
    assert sorted(tmp_path.rglob("*")) == before  # a bad study writes nothing


def test_missing_file_is_a_study_error(tmp_path: Path) -> None:
    with pytest.raises(StudyError, match="cannot read study file"):
        load_study(tmp_path / "absent.toml")


def test_study_error_pickles() -> None:
    import pickle

    with pytest.raises(StudyError) as info:
        parse_study("[parameters]\nspeed = -1.0", path="x.toml")
    again = pickle.loads(pickle.dumps(info.value))
    assert str(again) == str(info.value) and again.key == "parameters.speed"


def test_study_error_without_value_pickles() -> None:
    import pickle

    with pytest.raises(StudyError) as info:
        parse_study("[parameters]\nsped = 1.0", path="x.toml")
    again = pickle.loads(pickle.dumps(info.value))
    assert str(again) == str(info.value)


def test_search_table_is_kept_not_parsed(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
        [parameters]
        speed = [1.0, 2.0]
        [search]
        trials = 10
        [search.objectives]
        anything = "goes"
    """))
    assert study.kind == "search" and study.search["trials"] == 10
    assert "search" not in study.definition
    plain = load_study(write(tmp_path, "[parameters]\nspeed = [1.0, 2.0]\n", "plain.toml"))
    assert plain.kind == "grid" and plain.definition_hash != "" and plain.search is None


def test_zip_group_may_not_repeat_a_design(tmp_path: Path) -> None:
    """unit: a [[zip]] group listing the same combination twice is refused (the design
    would be stored under two ids)."""
    text = ("name = \"z\"\n[parameters]\nspeed = [1.0, 2.0]\n[[zip]]\n"
            "thickness_taper = [0.1, 0.2, 0.1]\nwidth_taper = [0.0, 0.3, 0.0]\n")
    with pytest.raises(StudyError, match=r"zip\[0\].*rows 0 and 2 .*same design"):
        parse_study(text)


@pytest.mark.parametrize("name", ["study\n", "a/b", "", " x", "x" * 129])
def test_bad_names_are_refused(name: str) -> None:
    """unit: a study name with a trailing newline (or any character that is not a
    letter, digit, '.', '_' or '-') never becomes a directory name."""
    with pytest.raises(StudyError, match="name"):
        parse_study(f"name = {name!r}\n".replace("'", '"').replace("\n\"", '\\n"'))


def test_absurd_study_sizes_are_refused_up_front(monkeypatch: pytest.MonkeyPatch) -> None:
    """unit: 10¹² designs are counted, not enumerated, and refused at once unless the
    limit is raised explicitly ($PIPELINE_MAX_DESIGNS)."""
    text = ('name = "big"\n[parameters]\nspeed = { linspace = [0.0, 10.0, 10000] }\n'
            "hub_radius = { linspace = [0.0, 5.0, 10000] }\n"
            "shroud_stiffness = { linspace = [1.0, 100.0, 10000] }\n")
    with pytest.raises(StudyError, match="more than 1,000,000,000 designs"):
        parse_study(text)
    monkeypatch.setenv("PIPELINE_MAX_DESIGNS", str(10**12))
    assert parse_study(text).n_designs == 10**12
    monkeypatch.setenv("PIPELINE_MAX_DESIGNS", "lots")
    with pytest.raises(StudyError, match="PIPELINE_MAX_DESIGNS"):
        parse_study(text)


def test_store_engine_order_lists_and_safe_options(tmp_path: Path) -> None:
    """unit: ``resonance_orders`` takes K (1..K) or a list (kept sorted in the
    definition); the excitation threshold and ``mode_forces`` enter the definition (and
    the hash) only when not at their defaults."""
    base = "name = \"x\"\n[parameters]\nspeed = [1.0, 2.0]\n"
    plain = load_study(write(tmp_path, base, "p.toml"))
    listed = load_study(write(tmp_path, base + "[store]\nresonance_orders = [92, 1, 2]\n",
                              "l.toml"))
    same = load_study(write(tmp_path, base + "[store]\nexcitation_threshold = 0.1\n",
                            "s.toml"))
    other = load_study(write(tmp_path, base + "[store]\nexcitation_threshold = 0.2\n"
                             "mode_forces = true\n", "o.toml"))
    assert listed.options.resonance_orders == (1, 2, 92)
    assert listed.definition["store"]["resonance_orders"] == [1, 2, 92]
    assert "excitation_threshold" not in plain.definition["store"]
    assert same.definition_hash == plain.definition_hash
    assert other.definition_hash != plain.definition_hash
    assert other.options.excitation_threshold == 0.2 and other.options.mode_forces


def test_a_study_file_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    """unit: a UTF-8 byte-order mark (as some editors write) is skipped; it used to be a
    TOML syntax error at line 1, column 1."""
    path = tmp_path / "bom.toml"
    path.write_bytes(b'\xef\xbb\xbfname = "bom"\n[parameters]\nn_blades = 12\nn_packets = 3\n')
    assert load_study(path).name == "bom"
