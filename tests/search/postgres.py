"""A throw-away PostgreSQL server for the shared-storage tests.

:func:`start_server` runs ``initdb`` and ``pg_ctl start`` in a fresh temporary directory
on a free loopback port (as the unprivileged user ``nobody`` when the tests run as root:
PostgreSQL refuses to run as root) and :func:`stop_server` stops it and removes the
directory. The binaries are looked up on ``PATH`` and in ``/usr/lib/postgresql/*/bin``
(where the Debian package puts them; ``.ci/run`` installs it when missing).
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path


def find_binaries() -> Path | None:
    """The directory holding ``initdb``, ``pg_ctl`` and ``postgres``, or ``None``."""
    found = shutil.which("initdb")
    candidates = [str(Path(found).resolve().parent)] if found else []
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    for c in candidates:
        if all(os.access(Path(c) / b, os.X_OK) for b in ("initdb", "pg_ctl", "postgres")):
            return Path(c)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    """A running throw-away server: its binaries, data directory, port and URL."""

    bin: Path
    base: Path
    port: int
    user: str | None

    @property
    def data(self) -> Path:
        return self.base / "data"

    @property
    def url(self) -> str:
        return f"postgresql+psycopg2://pb@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout,
                              user=self.user, cwd=self.base, check=False)

    def start(self) -> None:
        """Start (or restart after :meth:`stop`) the server and wait until it accepts."""
        opts = f"-p {self.port} -h 127.0.0.1 -k {self.base}"
        proc = self._run(str(self.bin / "pg_ctl"), "-D", str(self.data), "-l",
                         str(self.base / "log"), "-o", opts, "-w", "-t", "60", "start")
        if proc.returncode != 0:
            log = (self.base / "log").read_text() if (self.base / "log").exists() else ""
            raise RuntimeError(f"pg_ctl start failed: {proc.stdout}{proc.stderr}{log}")

    def stop(self, mode: str = "fast") -> None:
        self._run(str(self.bin / "pg_ctl"), "-D", str(self.data), "-m", mode, "-w", "stop")


def start_server() -> Server:
    """initdb + start on a free loopback port; trust authentication for user ``pb``."""
    binaries = find_binaries()
    if binaries is None:
        raise FileNotFoundError("PostgreSQL server binaries (initdb, pg_ctl, postgres)")
    user = "nobody" if os.geteuid() == 0 else None
    base = Path(tempfile.mkdtemp(prefix="pb-pg-"))
    if user is not None:
        pw = pwd.getpwnam(user)
        os.chown(base, pw.pw_uid, pw.pw_gid)
    server = Server(binaries, base, free_port(), user)
    proc = server._run(str(binaries / "initdb"), "-D", str(server.data), "-U", "pb",
                       "-A", "trust", "-E", "UTF8", "--no-sync")
    if proc.returncode != 0:
        shutil.rmtree(base, ignore_errors=True)
        raise RuntimeError(f"initdb failed: {proc.stdout}{proc.stderr}")
    with open(server.data / "postgresql.conf", "a") as fh:
        fh.write("fsync = off\nmax_connections = 200\nshared_buffers = 32MB\n")
    server.start()
    return server


def stop_server(server: Server) -> None:
    with contextlib.suppress(Exception):
        server.stop("immediate")
    shutil.rmtree(server.base, ignore_errors=True)


def fresh_database(server: Server, name: str) -> str:
    """Create database ``name`` and return its URL (each test gets its own)."""
    import sqlalchemy

    engine = sqlalchemy.create_engine(server.url, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}"')
        conn.exec_driver_sql(f'CREATE DATABASE "{name}"')
    engine.dispose()
    return server.url.rsplit("/", 1)[0] + f"/{name}"
