"""The Dask connection (:mod:`pipeline.cluster`): addresses checked before dialling."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.cluster import check_address
from pipeline.errors import UsageError

STUDY = Path(__file__).resolve().parents[1] / "studies" / "table2.toml"


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "127.0.0.1:8786",
                                     "tls://sched.example.org:443", "tcp://[::1]:8786"])
def test_well_formed_addresses_pass(address: str) -> None:
    check_address(address, "--scheduler")


@pytest.mark.parametrize("address", ["garbage", "tcp://host", "tcp://host:99999",
                                     "http://host:80/x", "tcp://a b:1", "", ":8786"])
def test_garbage_addresses_are_refused(address: str) -> None:
    """unit: not [PROTOCOL://]HOST:PORT is refused naming where it came from."""
    with pytest.raises(UsageError, match="--scheduler"):
        check_address(address, "--scheduler")


def test_garbage_environment_address_exits_2_at_once(tmp_path: Path) -> None:
    """unit: ``DASK_SCHEDULER_ADDRESS=garbage`` is refused (exit 2, named) without the
    40 s wait of resolving it, and nothing is written."""
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(STUDY), "--results",
                           str(tmp_path / "r"), "--no-progress"], capture_output=True,
                          text=True, timeout=120,
                          env={**os.environ, "DASK_SCHEDULER_ADDRESS": "garbage"})
    assert proc.returncode == 2
    assert "DASK_SCHEDULER_ADDRESS='garbage'" in proc.stderr and "Traceback" not in proc.stderr
    assert time.monotonic() - start < 30
    assert not (tmp_path / "r").exists()


def test_sigint_while_the_cluster_starts_is_held_back() -> None:
    """fault: a Ctrl-C while the local cluster and its client start raises nothing inside
    distributed's start-up (where it could be swallowed); it is recorded and the caller
    raises KeyboardInterrupt once the cluster exists. The handler is restored after."""
    import os
    import signal
    import time

    from pipeline.cluster import _sigint_deferred

    before = signal.getsignal(signal.SIGINT)
    with _sigint_deferred() as received:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # blocked here, the signal goes to another thread of the process;
        # its handler then runs in this one at the next bytecode: it only records
    assert received == [signal.SIGINT]
    assert signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_while_the_local_cluster_starts_closes_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: a Ctrl-C during LocalCluster's start-up surfaces as KeyboardInterrupt when
    connect() is entered, with the cluster closed and the SIGINT handler restored."""
    import signal

    import distributed

    from pipeline.cluster import connect

    made: list[distributed.LocalCluster] = []

    class Interrupted(distributed.LocalCluster):  # type: ignore[misc]
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(distributed, "LocalCluster", Interrupted)
    with pytest.raises(KeyboardInterrupt), connect(None, 1, processes=False):
        raise AssertionError("the body must not run after a Ctrl-C at start-up")
    assert len(made) == 1 and made[0].status.name == "closed"
    assert signal.getsignal(signal.SIGINT) is before


def test_a_swallowed_ctrl_c_is_raised_again() -> None:
    """fault: inside remembered_interrupts (the command line) Ctrl-C still raises
    KeyboardInterrupt, and when some code swallows it, check_interrupt raises it again;
    outside, check_interrupt raises nothing and the handler is the one from before."""
    import signal

    from pipeline.cluster import check_interrupt, remembered_interrupts

    before = signal.getsignal(signal.SIGINT)
    with remembered_interrupts():
        check_interrupt()  # nothing pressed yet
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        try:  # a library that swallows it
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        except BaseException:
            pass
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
    assert signal.getsignal(signal.SIGINT) is before
    check_interrupt()  # forgotten outside the block


def test_a_press_before_a_nested_block_stays_remembered() -> None:
    """fault: ``python -m pipeline`` opens remembered_interrupts before its imports and
    the command line opens it again: a press swallowed in between (a CI run: Ctrl-C in
    importlib's module-lock callback while importing, after which the run went on to the
    end with status 0) is still raised by check_interrupt inside the inner block, which
    changes nothing (the handler of the outer block stays until it ends)."""
    import signal

    from pipeline.cluster import check_interrupt, remembered_interrupts

    before = signal.getsignal(signal.SIGINT)
    with remembered_interrupts():
        outer = signal.getsignal(signal.SIGINT)
        try:  # swallowed, as in a callback
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        with remembered_interrupts():
            assert signal.getsignal(signal.SIGINT) is outer
            with pytest.raises(KeyboardInterrupt):
                check_interrupt()
        assert signal.getsignal(signal.SIGINT) is outer
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
    assert signal.getsignal(signal.SIGINT) is before
    check_interrupt()


def test_a_ctrl_c_in_a_callback_prints_no_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    """fault: a KeyboardInterrupt that cannot propagate (raised in a callback from C, as
    when Ctrl-C lands while llvmlite writes numba's cache: a CI run printed
    "Exception ignored in ... Traceback") is remembered, not reported; other unraisable
    exceptions still reach the hook from before, which is back afterwards."""
    import gc
    import sys

    from pipeline.cluster import check_interrupt, remembered_interrupts

    reported: list[type[BaseException] | None] = []

    def recorder(info: object) -> None:
        reported.append(info.exc_type)  # type: ignore[attr-defined]

    monkeypatch.setattr(sys, "unraisablehook", recorder)

    class Interrupted:
        def __init__(self, exc: type[BaseException]):
            self.exc = exc

        def __del__(self) -> None:  # exceptions in __del__ are unraisable, as in callbacks
            raise self.exc("from a callback")

    with remembered_interrupts():
        Interrupted(KeyboardInterrupt)
        gc.collect()
        assert reported == []
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
        Interrupted(ValueError)
        gc.collect()
        assert reported == [ValueError]
    assert sys.unraisablehook is recorder


def test_a_run_whose_ctrl_c_was_swallowed_stops(tmp_path: Path) -> None:
    """fault: a Ctrl-C swallowed during a run's start-up (here by a wrapper around the
    schema probe that catches everything) still ends the command with status 130 and the
    interrupted message, before the study is done (it ran to the end before); the same
    command then resumes and completes it."""
    from tests.grid.test_run import MEDIUM

    study = tmp_path / "swallowed.toml"
    study.write_text(MEDIUM.format(name="swallowed", n_speed=400).replace("\n    ", "\n"))
    root = tmp_path / "r"
    code = f"""
import os, signal, sys, time
import pipeline.grid.run as run
real = run.probe_schema
def swallowing(study):
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
    except BaseException:
        pass
    return real(study)
run.probe_schema = swallowing
from pipeline.cli import main
sys.exit(main(["run", {str(study)!r}, "--results", {str(root)!r}, "--workers", "1",
               "--no-progress"]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert "interrupted: rerun the same command" in proc.stderr
    assert "Traceback" not in proc.stderr
    done = len(list((root / "swallowed").glob("*.parquet")))
    assert done < 4  # 1,600 designs in 4 chunks of 400: stopped at the first one back
    again = subprocess.run([sys.executable, "-m", "pipeline", "run", str(study), "--results",
                            str(root), "--workers", "1", "--no-progress"],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    from pipeline.storage import load

    assert sorted(load(root / "swallowed")["design_id"]) == list(range(1600))


def test_local_schedulers_serve_http_on_a_free_loopback_port() -> None:
    """fault: two runs on one machine (or a run beside a notebook's cluster) each start a
    local scheduler, whose HTTP server (health, info, metrics routes) distributed binds
    even without a dashboard; the second used to warn "Port 8787 is already in use". Now
    each takes a free port, on the loopback interface only (":0" alone would listen on
    every interface)."""
    import warnings

    from pipeline.cluster import connect

    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*already in use")
        with connect(None, 1) as (first, _), connect(None, 1) as (second, _):
            assert first.submit(abs, -2).result() == 2
            assert second.submit(abs, -3).result() == 3
            for client in (first, second):
                server = client.cluster.scheduler.http_server
                bound = [s.getsockname()[:2] for s in server._sockets.values()]  # tornado's
                assert bound and all(host == "127.0.0.1" and port != 8787
                                     for host, port in bound), bound
