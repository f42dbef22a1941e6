"""Search files (:mod:`pipeline.search.file`): every key checked, bad files exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.errors import SearchError
from pipeline.search import parse_search
from tests.search.helpers import BASE, TINY, cli, tiny

# --------------------------------------------------------------------- file validation


BAD_FILES = [
    ("[serch]\ntrials = 3\n", "serch", "did you mean 'search'"),
    ("[search]\ntrials = 0\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.trials", "= 0"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.9, high = 0.3 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.space.shroud_position.high", "0.3"),
    ("[search]\n[search.space]\nshroud_stiffness = { low = 0.0, high = 10.0, log = true }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.space.shroud_stiffness.low", "log scale"),
    ("[search]\n[search.space]\nn_packets = { low = 1, high = 6 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.space.n_packets", "5"),
    ("[search]\n[search.space]\nthickness_taper = { low = 0.0, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.space.thickness_taper", "1.0"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margn'\ndirection = 'maximize'\n",
     "search.objectives[0].metric", "resonance_margn"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nexpr = \"__import__('os').getcwd()\"\ndirection = 'maximize'\n",
     "search.objectives[0].expr", "__import__"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'up'\n",
     "search.objectives[0].direction", "'up'"),
    ("[search]\nsampler = 'tpee'\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler", "did you mean 'tpe'"),
    ("[search]\nsampler = { name = 'tpe', n_startup = 3 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.n_startup", "n_startup_trials"),
    ("[search]\nsampler = { name = 'tpe', n_startup_trials = -5 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.n_startup_trials", "-5"),
    ("[search]\nsampler = { name = 'tpe', n_ei_candidates = 0 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.n_ei_candidates", "0"),
    ("[search]\nsampler = { name = 'tpe', prior_weight = -1.0 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.prior_weight", "-1.0"),
    ("[search]\nsampler = { name = 'tpe', gamma = 0.5 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.gamma", "0.5"),
    ("[search]\nsampler = { name = 'tpe', weights = 3 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.weights", "3"),
    ("[search]\nsampler = { name = 'random', seed = 3 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.sampler.seed", "RandomSampler takes none; the seed is search.seed"),
    ("[search]\nsampler = { name = 'nsga3', dividing_parameter = 0 }\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\nshroud_stiffness = { low = 1.0, high = 9.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n"
     "[[search.objectives]]\nmetric = 'set1_width'\ndirection = 'minimize'\n",
     "search.sampler.dividing_parameter", ">= 1"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n"
     "[[search.enqueue]]\nshroud_position = 0.1\n", "search.enqueue[0].shroud_position", "0.1"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[search.operating]\nspeed = { low = 1.0, high = 2.0, num = 1 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.operating.speed.num", "one point cannot span"),
    ("[search]\ntrials = 1\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n"
     "[[search.enqueue]]\nshroud_position = 0.4\n[[search.enqueue]]\nshroud_position = 0.5\n",
     "search.enqueue", "at most search.trials = 1"),
    ("[search]\non_failure = 'penalise'\n[search.space]\n"
     "shroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.penalty", "one value per objective"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[search.operating]\nspeed = [1.0, -2.0]\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n",
     "search.operating.speed", "-2.0"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n",
     "search.objectives", "is required"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.3, high = 1.0 }\n"
     "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n"
     "[[search.constraints]]\nexpr = 'shroud_position.real'\n",
     "search.constraints[0].expr", "attribute access"),
]


@pytest.mark.parametrize(("body", "key", "shown"), BAD_FILES,
                         ids=[b[1] for b in BAD_FILES])
def test_bad_search_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 body: str, key: str, shown: str) -> None:
    """unit: exit 2, one message naming the file, the key and the value; nothing written."""
    path = tmp_path / "bad.toml"
    base = BASE if "n_packets =" in body else BASE.replace("n_blades = 12",
                                                           "n_blades = 12\nn_packets = 4")
    path.write_text(base.format(name="bad") + body)
    root = tmp_path / "results"
    assert main(["search", str(path), "--workers", "1", "--results", str(root)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and key in err and shown in err, err
    assert not root.exists()


def test_bad_search_file_other_kinds(tmp_path: Path) -> None:
    """unit: TOML syntax, a list under [parameters], a grid-only key: SearchError, key named."""
    cases = {
        "[search\n": "<toml>",
        "[parameters]\nshroud_position = [0.5, 1.0]\n[search]\n": "parameters.shroud_position",
        "[[zip]]\nspeed = [1, 2]\n[search]\n": "zip",
        "[search]\n[search.space]\nshroud_position = [0.5, 1.0]\n[[search.objectives]]\n"
        "metric = 'resonance_margin'\ndirection = 'max'\n": "search.objectives[0].direction",
        "[search]\n[search.space]\nshroud_position = [0.5, 1.0]\n[[search.objectives]]\n"
        "metric = 'set1_min'\ndirection = 'minimize'\n[parameters]\nn_blades = 12\n":
        "parameters.n_packets",
    }
    for body, key in cases.items():
        with pytest.raises(SearchError) as info:
            parse_search(body, path=tmp_path / "x.toml")
        assert info.value.key == key and "x.toml" in str(info.value)


def test_cli_bad_search_subprocess(tmp_path: Path) -> None:
    """unit: the real command line exits 2 with the message on stderr."""
    path = tiny(tmp_path, extra="")
    path.write_text(path.read_text().replace("num = 3", "num = 0"))
    proc = cli("search", str(path), "--workers", "1", "--results", str(tmp_path / "r"))
    assert proc.returncode == 2
    assert "search.operating.speed.num" in proc.stderr and "= 0" in proc.stderr




def test_search_file_can_fix_the_coupled_model(tmp_path: Path) -> None:
    """unit: string parameters other than basis (coupling) are accepted as fixed values."""
    text = TINY.format(name="coupled", trials=4, seed=0, batch=2).replace(
        "n_blades = 12", 'n_blades = 12\ncoupling = "stretch"\nslenderness = 50.0')
    search = parse_search(text, path=tmp_path / "coupled.toml")
    assert search is not None
    bad = text.replace('coupling = "stretch"', "coupling = 3")
    with pytest.raises(SearchError, match="coupling"):
        parse_search(bad, path=tmp_path / "bad.toml")


def test_engine_orders_beyond_the_cap_exit_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """unit: resonance_orders = 10^12 (a typo, where each design would allocate TiB of
    orders mid-search) is refused up front: exit 2, the key and the value named, nothing
    written."""
    path = tmp_path / "bad.toml"
    body = TINY.format(name="bad", trials=2, seed=0, batch=2)
    assert "resonance_orders = 4" in body
    path.write_text(body.replace("resonance_orders = 4", "resonance_orders = 1000000000000"))
    root = tmp_path / "results"
    assert main(["search", str(path), "--workers", "1", "--results", str(root)]) == 2
    err = capsys.readouterr().err
    assert "resonance_orders" in err and "1000000000000" in err and "1000" in err, err
    assert not root.exists()


@pytest.mark.parametrize("sampler", [
    "{ name = 'tpe', n_startup_trials = 0, n_ei_candidates = 1, prior_weight = 0.0 }",
    "{ name = 'nsga3', dividing_parameter = 1, population_size = 4 }",
])
def test_sampler_options_at_their_bounds_are_taken(sampler: str, tmp_path: Path) -> None:
    """unit: the least valid value of each bounded sampler option is accepted (the bounds
    refuse only what optuna fails on, or ignores, mid-search)."""
    body = TINY.format(name="ok", trials=2, seed=0, batch=2).replace(
        "[search]\n", f"[search]\nsampler = {sampler}\n", 1)
    if "nsga3" in sampler:
        body += ("[[search.objectives]]\nmetric = 'set1_width'\ndirection = 'minimize'\n")
    search = parse_search(body, path=tmp_path / "ok.toml")
    assert search.sampler in ("tpe", "nsga3")


@pytest.mark.parametrize("body,key", [
    ("[search]\nsampler = { name = 'tpe', prior_weight = nan }\n", "search.sampler.prior_weight"),
    ("[search]\n[search.space]\nshroud_position = { low = 0.5, high = 1.0, step = 1e-300 }\n",
     "search.space.shroud_position.step"),
])
def test_options_that_failed_mid_search_are_refused(tmp_path: Path, body: str,
                                                    key: str) -> None:
    """bad input: a NaN sampler option (it could not even be recorded: a JSON traceback)
    and a step cutting a range into more than 1e9 steps (optuna's decimal grid failed
    mid-search, leaving files) are refused when the file is read, naming the key."""
    text = BASE.format(name="x").replace("n_blades = 12", "n_blades = 12\nn_packets = 3") \
        + body.replace("[search]\n", "[search]\ntrials = 2\n", 1)
    if "search.space" not in body:
        text += "[search.space]\nshroud_position = { low = 0.5, high = 1.0 }\n"
    text += "[[search.objectives]]\nmetric = 'resonance_margin'\ndirection = 'maximize'\n"
    with pytest.raises(SearchError) as info:
        parse_search(text, path=tmp_path / "x.toml")
    assert info.value.key == key


@pytest.mark.parametrize("storage,words", [
    ("sqlite:///{tmp}/notdb", "is not an SQLite database"),
    ("journal:{tmp}/notdb", "is not an optuna journal"),
    ("journal:/proc/x.journal", "cannot create files in /proc"),
])
def test_storage_files_that_cannot_be_used_are_refused_before_anything_is_written(
        tmp_path: Path, storage: str, words: str) -> None:
    """bad input: ``--storage`` naming a file that is not a database or journal, or one in
    a directory where nothing can be created, exits 2 with nothing written (it used to end
    in a traceback, or write the manifest before failing)."""
    (tmp_path / "notdb").write_text("x\n")
    path = tiny(tmp_path, trials=2, batch=2)
    proc = cli("search", str(path), "--workers", "1", "--results", str(tmp_path / "r"),
               "--storage", storage.format(tmp=tmp_path))
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "r").exists()


@pytest.mark.parametrize("url,words", [
    ("postgresql+psycopg2://u@h:99999/db", "not a TCP port"),
    ("postgresql+psycopg2://u@127.0.0.1:9/db?sslmode=bogus", "invalid sslmode"),
    ("postgresql+psycopg2://u@127.0.0.1:9/db?badopt=1", "invalid connection option"),
])
def test_malformed_postgresql_urls_are_bad_input(tmp_path: Path, url: str, words: str) -> None:
    """bad input: a PostgreSQL URL libpq refuses as written (a port past 65535, a bad
    sslmode, an unknown option) exits 2 naming --storage; it was "cannot reach", status 1,
    as if the server were down."""
    pytest.importorskip("psycopg2")
    path = tiny(tmp_path, trials=2, batch=2)
    proc = cli("search", str(path), "--workers", "1", "--results", str(tmp_path / "r"),
               "--storage", url)
    assert proc.returncode == 2 and "--storage" in proc.stderr and words in proc.stderr
    assert not (tmp_path / "r").exists()
