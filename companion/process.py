"""The companion process: one single-threaded loop over two UDP endpoints around ``Core``.

- bridge side: bound to ``--bridge-port`` (default 127.0.0.1:14561, where the bridge sends); it
  answers whoever sends (the bridge's address is learnt from its first datagram);
- GCS side: bound to ``--gcs-port`` (default any free loopback port) and sending to
  ``--gcs-target`` (default 127.0.0.1:14550, as PX4 and ArduPilot SITL do) and to every address
  a GCS has spoken from.

Every inbound frame goes through ``Core.answer`` and ``Core.complete`` (together
``Core.handle``) in arrival order; what each returns is sent at once: a frame whose command is
held is answered before the frame's other work, so in lockstep the bridge steps its physics while
the companion estimates and streams telemetry. Such a frame's answer even leaves before its
datagram is parsed (``Core.early_answer``: the answer is certain from the closing HIL_SENSOR's
header, CRC and time); ``Core.answer`` then logs it in its place. The core logs everything (``companion.logger.FlightLog``). A log opened with ``defer``
queues its writes during ``handle``; this loop carries them out (``log.drain()``) right after
the answers are sent, so in lockstep the bridge steps its physics while the companion logs.
The loop flushes the log when idle for a second (the logger flushes itself on writes after a
second of wall time), and closes it on SIGTERM/SIGINT or when ``--duration`` of simulation time
has passed.

On start it prints ``READY bridge=<port> gcs=<port> log=<path>`` on stdout (flushed), for the
programs that start it (``mpflight fly``/``sitl``, tests).
"""
from __future__ import annotations

import contextlib
import select
import signal
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from contract.wait import DEFAULT_SPIN_S, wait_readable

IDLE_FLUSH_S = 1.0


@dataclass
class ProcessResult:
    sim_time_s: float
    wall_s: float
    inbound: int
    outbound: int


class BridgeWatch:
    """Lost bridge, in WALL time (simulation time stands still without frames): no HIL_SENSOR
    for ``timeout_s`` after a first one -> ``core.on_bridge_silence`` (reported once, then a
    HEARTBEAT every ``HEARTBEAT_S``); the next HIL_SENSOR -> ``core.on_bridge_frames``."""
    HEARTBEAT_S = 1.0

    def __init__(self, core: Any, timeout_s: float) -> None:
        self.core = core
        self.timeout_s = timeout_s
        self.last_frame: float | None = None
        self._last_beat = 0.0

    def frame(self, now: float) -> list:
        out = []
        if self.core.bridge_lost and self.last_frame is not None:
            out = self.core.on_bridge_frames(now - self.last_frame)
        self.last_frame = now
        return out

    def poll(self, now: float) -> list:
        if self.last_frame is None or now - self.last_frame < self.timeout_s:
            return []
        if self.core.bridge_lost and now - self._last_beat < self.HEARTBEAT_S:
            return []
        self._last_beat = now
        return self.core.on_bridge_silence(now - self.last_frame)


def run_loop(core: Any, bridge_ep: Any, gcs_ep: Any, log: Any = None,
             duration_s: float | None = None, stop: list | None = None,
             bridge_timeout_s: float = 2.0, spin_s: float = DEFAULT_SPIN_S) -> ProcessResult:
    """Serve both endpoints until ``stop`` is non-empty or ``duration_s`` of sim time passed;
    a bridge silent for ``bridge_timeout_s`` wall seconds is reported lost (:class:`BridgeWatch`).
    Each wait spins its first ``spin_s`` (:func:`contract.wait.wait_readable`: in lockstep the
    bridge's next frame usually comes within it)."""
    stop = stop if stop is not None else []
    poller = select.poll()
    for ep in (bridge_ep, gcs_ep):
        poller.register(ep.fileno(), select.POLLIN)
    with _signal_wakeup(poller) as wake:
        return _serve(core, bridge_ep, gcs_ep, log, duration_s, stop, bridge_timeout_s, spin_s,
                      poller, wake)


@contextlib.contextmanager
def _signal_wakeup(poller: select.poll) -> Iterator[socket.socket | None]:
    """A socket the poller watches that a signal makes readable (``signal.set_wakeup_fd``), so
    SIGTERM ends the loop at once instead of after its poll timeout; None (no wake-ups) outside
    the main thread, where Python refuses it."""
    wake_r, wake_w = socket.socketpair()
    for sock in (wake_r, wake_w):
        sock.setblocking(False)
    try:
        old = signal.set_wakeup_fd(wake_w.fileno(), warn_on_full_buffer=False)
    except ValueError:
        wake_r.close(), wake_w.close()
        yield None
        return
    poller.register(wake_r.fileno(), select.POLLIN)
    try:
        yield wake_r
    finally:
        signal.set_wakeup_fd(old)
        poller.unregister(wake_r.fileno())
        wake_r.close(), wake_w.close()


def _serve(core: Any, bridge_ep: Any, gcs_ep: Any, log: Any, duration_s: float | None,
           stop: list, bridge_timeout_s: float, spin_s: float, poller: select.poll,
           wake: socket.socket | None) -> ProcessResult:
    endpoints = {"bridge": bridge_ep, "gcs": gcs_ep}
    drain = getattr(log, "drain", None)
    inbound = outbound = 0
    wall0 = time.perf_counter()
    last_write = time.monotonic()
    watch = BridgeWatch(core, bridge_timeout_s)
    while not stop:
        try:
            events = wait_readable(poller, 0.2, spin_s)
        except InterruptedError:
            continue
        fds = {fd for fd, _ in events}
        if wake is not None and wake.fileno() in fds:
            with contextlib.suppress(BlockingIOError):
                wake.recv(64)      # a signal: its handler has run, the loop condition decides
        ready = [ep for ep in (bridge_ep, gcs_ep) if ep.fileno() in fds]   # bridge first
        if bridge_ep not in ready:    # frames waiting: the bridge is there (we were slow)
            for to, frame in watch.poll(time.monotonic()):
                endpoints[to].send(frame)
                outbound += 1
        if not ready:
            if log is not None and time.monotonic() - last_write > IDLE_FLUSH_S:
                log.flush()
                last_write = time.monotonic()
            continue
        for ep in ready:
            from_bridge = ep is bridge_ep
            peer = "bridge" if from_bridge else "gcs"
            # what is waiting now (a flood is drained from the socket at once), no more: the
            # GCS and the stop are looked at between turns
            for data, addr in list(ep.read()):
                early = core.early_answer(data) if from_bridge and ep.knows(addr) else None
                if early is not None:           # sent before the datagram is even parsed
                    ep.send(early)
                    outbound += 1
                for received in ep.decode(data, addr):
                    inbound += 1
                    msg = received.msg
                    if from_bridge and msg.get_type() == "HIL_SENSOR":
                        for to, frame in watch.frame(time.monotonic()):
                            endpoints[to].send(frame)
                            outbound += 1
                    for to, frame in core.answer(received.raw, msg, peer):
                        if frame is early:      # sent already (once: a re-send goes again)
                            early = None
                            continue
                        endpoints[to].send(frame)
                        outbound += 1
                    for to, frame in core.complete():    # the bridge is stepping meanwhile
                        endpoints[to].send(frame)
                        outbound += 1
                    if drain is not None:
                        drain()   # a deferred log writes now, while the bridge steps
        last_write = time.monotonic()
        if duration_s is not None and core.now_us >= duration_s * 1e6:
            break
    return ProcessResult(core.now_us * 1e-6, time.perf_counter() - wall0, inbound, outbound)


def install_stop_handlers(stop: list) -> None:
    """SIGTERM and SIGINT end the loop cleanly (the log is closed, the summary written)."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(1))


def announce(bridge_port: int, gcs_port: int, log_path: str | None) -> None:
    print(f"READY bridge={bridge_port} gcs={gcs_port} log={log_path or '-'}", flush=True)
    sys.stdout.flush()
