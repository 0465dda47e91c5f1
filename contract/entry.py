"""What the child processes' entry points (``python -m companion``, ``python -m sim_bridge``)
share at their end.

:func:`exit_now` ends the process without the interpreter's teardown. Freeing numpy, scipy,
JSBSim and every module's objects took 0.2-0.4 s of wall time per process after its last line
(measured by ``benchmarks/startup.py``'s stop phase), which every ``mpflight fly`` and every
test that starts a pair waited for. The entry points call it only after their ``run`` returned,
when everything the run opened is closed (the companion's log, state store and sockets, the
bridge's link: closed explicitly in their ``finally`` blocks, never left to a finaliser).
"""
from __future__ import annotations

import os
import sys


def exit_now(code: int) -> None:
    """Flush stdout and stderr, then end the process with ``code`` (``os._exit``: no atexit
    handlers, no finalisers)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
