"""Waiting for the lockstep peer's next datagram: spin for a moment, then sleep in ``poll()``.

In lockstep the bridge and the companion take turns every physics frame, so each frame costs one
UDP round trip between two processes on top of both sides' work. A process asleep in ``poll()``
pays the kernel's wake-up when the datagram comes; on the 2-core development VM that made a bare
Python ping-pong of lockstep-sized datagrams cost about 55 us a round trip, against about 12 us
when both sides first poll without sleeping (``benchmarks/bridge_lockstep.py`` measures both in
one run). At 120 Hz, 100x real time leaves 83 us a frame for everything.

So a lockstep waiter first polls with a zero timeout for up to ``spin_s`` (wall clock), giving its
core away between tries (``os.sched_yield``: any other runnable process on that core runs first,
so the spin takes the core only from idleness, not from the machine's other work), and only then
sleeps in ``poll()`` for the rest of its timeout. ``spin_s = 0`` is the plain ``poll()``.
Both sides use this one function: the bridge (``lockstep.spin_s`` in the scenario,
``mpflight sim --lockstep-spin``), the companion (``mpflight companion --lockstep-spin``) and the
trivial lockstep client.
"""
from __future__ import annotations

import os
import select
import time

__all__ = ["DEFAULT_SPIN_S", "MAX_SPIN_S", "wait_readable"]

#: How long a lockstep waiter spins before sleeping, s. Longer than the bridge's frame work and
#: the companion's usual answer (tens to a few hundred us), short against a frame (8.3 ms at 120 Hz).
DEFAULT_SPIN_S = 500e-6
#: The longest spin either side accepts, s (beyond it a waiter would just burn a core).
MAX_SPIN_S = 0.1


def wait_readable(poller: select.poll, timeout_s: float, spin_s: float = 0.0
                  ) -> list[tuple[int, int]]:
    """``poller.poll()``'s (fd, event) list for the first events within ``timeout_s`` (wall
    clock, s; [] when none came), spinning the first ``min(spin_s, timeout_s)`` of it."""
    if spin_s > 0.0 and timeout_s > 0.0:
        start = time.perf_counter()
        end = start + min(spin_s, timeout_s)
        while True:
            ready = poller.poll(0)
            if ready:
                return ready
            now = time.perf_counter()
            if now >= end:
                break
            os.sched_yield()
        timeout_s -= now - start
    return poller.poll(max(timeout_s, 0.0) * 1000.0)
