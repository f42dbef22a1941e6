"""A moto S3 server for the object-store tests (grid and search): the ``s3`` fixture
starts it on a free loopback port and points the pipeline (driver, Dask workers,
subprocesses) and pandas at it through the environment."""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest

from pipeline import objstore


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def s3() -> Iterator[str]:
    """A moto S3 server on a free loopback port; its endpoint URL. The environment points
    the pipeline (driver and Dask workers) and pandas at it."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
            break
        assert time.monotonic() < deadline and proc.poll() is None, "moto did not start"
        time.sleep(0.1)
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
           "AWS_DEFAULT_REGION": "us-east-1",
           objstore.OPTIONS_ENV: json.dumps({"client_kwargs": {"endpoint_url": endpoint}})}
    import s3fs

    try:
        with pytest.MonkeyPatch.context() as patch:  # restores the environment after
            for key, value in env.items():
                patch.setenv(key, value)
            s3fs.S3FileSystem.clear_instance_cache()
            s3fs.S3FileSystem(client_kwargs={"endpoint_url": endpoint}).mkdir("bucket")
            yield endpoint
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def fs() -> Any:
    """An s3fs filesystem on the server of the ``s3`` fixture (listings not cached)."""
    import s3fs

    fs = s3fs.S3FileSystem(**objstore.storage_options())
    fs.invalidate_cache()
    return fs
