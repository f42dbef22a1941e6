"""Set-up of the local cluster's worker processes (a Dask preload, :mod:`pipeline.cluster`).

A Ctrl-C in a terminal goes to the whole process group: the driver, which then closes the
cluster, and every worker, each of which would print its own KeyboardInterrupt and
CancelledError tracebacks before the driver's one line. The workers ignore it; the
driver stops them.
"""

from __future__ import annotations

import signal
from typing import Any


def dask_setup(worker: Any) -> None:
    """Called by Dask in each worker process, on its main thread, before it starts."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
