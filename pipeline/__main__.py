"""``python -m pipeline``: see :mod:`pipeline.cli`."""

import os
import sys

try:
    from pipeline.cluster import check_interrupt, remembered_interrupts

    # from before the heavy imports: a Ctrl-C that lands in an import's callback (importlib's
    # module-lock callback) is swallowed there and would let the command run on
    with remembered_interrupts():
        from pipeline.cli import main

        check_interrupt()
        status = main()
except KeyboardInterrupt:  # Ctrl-C while the command line itself is still importing
    print("interrupted: rerun the same command to resume", file=sys.stderr)
    status = 130
if status == 130:
    # a cluster interrupted while starting is closed again by distributed's atexit hook,
    # which reports its half-started workers as a traceback: nothing for a user to act on
    sys.stderr.flush()
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stderr.fileno())
sys.exit(status)
