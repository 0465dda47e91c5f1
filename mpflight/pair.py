"""Start the bridge and the companion as two processes on free loopback ports, and stop them.

Used by ``mpflight fly`` and ``mpflight sitl``. The scenario the bridge flies is written as a
TOML file next to the log (:func:`flight_scenario`): the user's scenario file if one is given
(``--scenario``), with the start over the mission's home, at the first waypoint's altitude and the
cruise airspeed, heading for the first waypoint (take-off is out of scope), and the wind,
turbulence and seed asked for on the command line. Both children are ended by :meth:`Pair.stop` (SIGTERM, then
SIGKILL after a grace period), which ``with Pair(...)`` calls on any exit, Ctrl-C included.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from companion.mission import POSITION_COMMANDS, Mission

if TYPE_CHECKING:
    from sim_bridge.scenario import Scenario, Start

#: the companion may build the explicit controllers first (a cache miss: about 25 s)
READY_TIMEOUT_S = 600.0


def start_state(mission: Mission, airspeed: float) -> "Start":
    """The scenario's ``[start]`` for ``mission``: over home, at the first positioned item's
    altitude, heading for it (degrees, m AMSL, m/s, degrees true), at ``airspeed`` clipped to
    the default airspeed envelope there (``SpeedConfig``: what guidance will command)."""
    from companion.flight.geo import LocalFrame
    from companion.flight.planner import SpeedConfig
    from sim_bridge.scenario import Start

    first = next((it for it in mission.items if it.command in POSITION_COMMANDS), None)
    if first is None:
        alt, heading = mission.home_alt + 100.0, 0.0
    else:
        n, e = LocalFrame(mission.home_lat, mission.home_lon,
                          mission.home_alt).to_ne(first.x, first.y)
        heading = math.degrees(math.atan2(e, n)) % 360.0 if math.hypot(n, e) > 1.0 else 0.0
        alt = mission.altitude_amsl(first)
    return Start(mission.home_lat, mission.home_lon, alt, SpeedConfig().clip(airspeed, alt),
                 heading)


def flight_scenario(start: "Start", *, base: Path | None = None, seed: int | None = None,
                    wind: tuple[float, float] | None = None, turbulence: str | None = None,
                    realtime: bool = False, speedup: float | None = None
                    ) -> tuple[str, "Scenario"]:
    """The scenario the bridge flies, as a complete scenario file's text and as the ``Scenario``.

    It is the scenario file ``base`` (docs/bridge.md keys; None: the built-in defaults) with
    the start put over the mission (``start``), lockstep and speed-up as the command line asks
    (``speedup``: realtime's pace and, in lockstep, the most times real time it may run, None:
    the file's),
    and the seed, wind (speed m/s, degrees true it blows FROM) and turbulence severity given on
    the command line in place of the file's (None: the file's), by ``Scenario.with_overrides``
    as ``mpflight sim`` applies its own. A bad ``base`` raises ``ScenarioError`` naming the
    file and key, before anything starts."""
    from sim_bridge.scenario import load_scenario

    speed, from_deg = wind if wind is not None else (None, None)
    scenario = load_scenario(base).with_overrides(
        start=start, seed=seed, wind_speed_mps=speed, wind_from_deg=from_deg, turbulence=turbulence,
        lockstep=not realtime, speedup=speedup)
    return scenario.to_toml(), scenario


#: a bridge that has read its target starts within this (JSBSim and its trim are done by then)
BRIDGE_START_TIMEOUT_S = 120.0
#: the bridge's start line (stderr), printed just before it sends frame 0
BRIDGE_STARTED = re.compile(r", bound \S+, sending to ")
#: how long ``Pair.stop`` lets a child end after SIGTERM before SIGKILL
STOP_GRACE_S = 10.0


#: how the companion's controller-build lines start (``companion.flight.autopilot``: a cache
#: miss builds the explicit laws before READY, about 10 s): relayed to the user as they come
BUILD_LINE = "mpflight: "


def _drain(stream, sink: list[str], wake: threading.Event | None = None,
           relay: str | None = None) -> None:
    """Append the stream's lines to ``sink`` until it ends, setting ``wake`` on each line and
    at the end; a line starting with ``relay`` is also written to this process's stderr."""
    for line in iter(stream.readline, ""):
        sink.append(line)
        if relay is not None and line.startswith(relay):
            sys.stderr.write(line)
            sys.stderr.flush()
        if wake is not None:
            wake.set()
    if wake is not None:
        wake.set()


@dataclass
class Child:
    """A started child process with its stderr collected by a thread (and its stdout too with
    ``read_stdout``; else the caller reads ``proc.stdout``). ``wake``, when given, is set on
    every line collected and when a stream ends (:meth:`Pair.start` waits on it)."""
    name: str
    proc: subprocess.Popen
    stderr: list[str] = field(default_factory=list)
    stdout: list[str] = field(default_factory=list)
    read_stdout: bool = False
    wake: threading.Event | None = None
    #: stderr lines starting with this are also shown on this process's stderr as they come
    relay: str | None = None
    _signalled: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        self._threads = [self._collect(self.proc.stderr, self.stderr, self.relay)]
        if self.read_stdout:
            self._threads.append(self._collect(self.proc.stdout, self.stdout))

    def _collect(self, stream, sink: list[str], relay: str | None = None) -> threading.Thread:
        thread = threading.Thread(target=_drain, args=(stream, sink, self.wake, relay),
                                  daemon=True)
        thread.start()
        return thread

    def alive(self) -> bool:
        return self.proc.poll() is None

    def collected(self, timeout_s: float = 2.0) -> None:
        """Wait until the collecting threads have read the ended child's last lines."""
        for thread in self._threads:
            thread.join(timeout_s)

    def signal(self) -> None:
        """SIGTERM, once, if it still runs (a second one could end it mid-exit, its handler
        gone)."""
        if self.proc.poll() is None and not self._signalled:
            self._signalled = True
            self.proc.send_signal(signal.SIGTERM)

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGTERM, then SIGKILL after ``grace_s``; the exit status."""
        self.signal()
        try:
            self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.collected()
        return self.proc.returncode

    def failure(self, what: str) -> str:
        """``<name> <what> (exit N): <its last stderr lines>``, once its output is read."""
        if self.alive():
            return f"{self.name} {what}: {''.join(self.stderr[-20:]).strip()}"
        self.collected()
        return (f"{self.name} {what} (exit {self.proc.returncode}): "
                f"{''.join(self.stderr[-20:]).strip()}")


def _die_with_parent() -> None:
    """Linux: the child gets SIGTERM when the parent dies, even by SIGKILL (no orphans)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(name: str, args: list[str], stdin: int = subprocess.DEVNULL,
           relay: str | None = None) -> Child:
    """``python -m ARGS...`` with stdout and stderr collected (:class:`Child`; ``relay``: the
    prefix of the stderr lines also shown as they come)."""
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen([sys.executable, "-m", *args], stdin=stdin,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    return Child(name, proc, read_stdout=True, wake=threading.Event(), relay=relay)


def _ready_fields(child: Child) -> dict[str, str] | None:
    """The fields of the child's ``READY key=value ...`` line, None before it; a ``FOXGLOVE
    <url>`` line before it (the companion's live view) is returned as ``foxglove=<url>``."""
    extra: dict[str, str] = {}
    for line in list(child.stdout):
        if line.startswith("FOXGLOVE "):
            extra["foxglove"] = line.split()[1]
        if line.startswith("READY"):
            return {**extra, **dict(kv.split("=", 1) for kv in line.split()[1:])}
    return None


def _bridge_started(child: Child) -> bool | None:
    """True once the bridge printed its start line (:data:`BRIDGE_STARTED`), else None."""
    return True if any(BRIDGE_STARTED.search(line) for line in list(child.stderr)) else None


#: how the bridge's last stderr line starts (``sim_bridge.cli``: its counters at exit)
BRIDGE_COUNTERS = "mpflight sim: counters "


def _counters_line(child: Child) -> bool | None:
    return True if any(line.startswith(BRIDGE_COUNTERS) for line in list(child.stderr)) else None


def _watch(child: Child, found, timeout_s: float, watch: tuple[Child, ...] = ()):
    """Wait on the child's output until ``found(child)`` is not None: returns (that, None), or
    (None, the one that ended first: ``child`` or one of ``watch``), or (None, None) once
    ``timeout_s`` wall seconds have passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        child.wake.clear()
        result = found(child)
        if result is not None:
            return result, None
        ended = next((c for c in (child, *watch) if not c.alive()), None)
        left = deadline - time.monotonic()
        if ended is not None or left <= 0:
            return None, ended
        child.wake.wait(min(left, 0.05))     # also a poll for the ones watched (no output)


def _await(child: Child, found, timeout_s: float, watch: tuple[Child, ...] = ()):
    """What ``found(child)`` returns (:func:`_watch`); raises RuntimeError naming the child and
    its stderr when it (or one of ``watch``) ends first or nothing is found in time."""
    result, ended = _watch(child, found, timeout_s, watch)
    if result is not None:
        return result
    if ended is None:
        raise RuntimeError(child.failure(f"did not start within {timeout_s:g} s"))
    raise RuntimeError(ended.failure("did not start" if ended is child else "ended"))


class Pair:
    """The companion and the bridge, started at the same time (their imports, the companion's
    controllers, JSBSim and its trim load in parallel); the bridge is given the companion's
    bound port (``--target -``: on its stdin) once the companion is READY, so the bridge sends
    nothing before the companion listens (the first frame is the first datagram it reads)."""

    def __init__(self, companion_args: list[str], scenario_path: Path, bridge_args: list[str] = ()):
        self.companion_args = companion_args
        self.scenario_path = scenario_path
        self.bridge_args = list(bridge_args)
        self.companion: Child | None = None
        self.bridge: Child | None = None
        self.ports: dict[str, str] = {}
        #: companions ended by ``kill_companion``
        self.killed: list[Child] = []
        #: optional detours: "bridge" / "gcs" -> f(companion port) -> the port to use instead
        #: (``mpflight fly --link-faults`` puts a fault-injecting proxy there)
        self.via: dict = {}

    def start(self) -> "Pair":
        """Start both; returns once the companion is READY and the bridge has started (about to
        send frame 0). A child that ends first, or does not start in time, stops both and raises
        RuntimeError naming it with its last stderr lines."""
        try:
            self.companion = _spawn("companion", ["companion", "--bridge-port", "127.0.0.1:0",
                                                  *self.companion_args], relay=BUILD_LINE)
            self.bridge = _spawn("bridge", ["sim_bridge", str(self.scenario_path), "--port",
                                            "127.0.0.1:0", "--target", "-", *self.bridge_args],
                                 stdin=subprocess.PIPE)
            self.ports = _await(self.companion, _ready_fields, READY_TIMEOUT_S, (self.bridge,))
            for name in ("bridge", "gcs"):
                if name in self.via:
                    self.ports[f"{name}_via"] = str(self.via[name](int(self.ports[name])))
            self._give_target(self.ports.get("bridge_via", self.ports["bridge"]))
            _await(self.bridge, _bridge_started, BRIDGE_START_TIMEOUT_S, (self.companion,))
        except BaseException:
            self.stop()
            raise
        return self

    def _give_target(self, port: str) -> None:
        """The bridge's ``--target -`` line (a bridge that ended already is reported by the
        wait for its start)."""
        stdin = self.bridge.proc.stdin
        try:
            stdin.write(f"127.0.0.1:{port}\n")
        except BrokenPipeError:
            pass
        finally:
            with contextlib.suppress(BrokenPipeError):
                stdin.close()

    def kill_companion(self) -> None:
        """SIGKILL the companion (no clean-up: its log is left unfinished, its state file as it
        was last written); kept in ``killed`` for its stderr."""
        self.companion.proc.kill()
        self.companion.proc.wait()
        self.killed.append(self.companion)

    def restart_companion(self, extra_args: list[str] = ()) -> dict[str, str]:
        """Start a new companion on the same bridge and GCS ports, with the same options plus
        ``extra_args`` (later options win: e.g. ``["--log", new_log]``); returns its READY
        fields. The old one must have ended (``kill_companion``)."""
        if self.companion is not None and self.companion.alive():
            raise RuntimeError("restart_companion: the companion is still running")
        bridge, gcs = self.ports["bridge"], self.ports["gcs"]
        self.companion = _spawn("companion", ["companion", *self.companion_args,
                                              "--bridge-port", f"127.0.0.1:{bridge}",
                                              "--gcs-port", f"127.0.0.1:{gcs}", *extra_args],
                                relay=BUILD_LINE)
        ready = _await(self.companion, _ready_fields, READY_TIMEOUT_S)
        if (ready["bridge"], ready["gcs"]) != (bridge, gcs):
            raise RuntimeError(f"restarted companion bound other ports: {ready}")
        return ready

    @property
    def gcs_port(self) -> int:
        return int(self.ports.get("gcs_via", self.ports["gcs"]))

    def alive(self) -> bool:
        return all(c is not None and c.alive() for c in (self.companion, self.bridge))

    def stop(self) -> None:
        """SIGTERM to the bridge first; once it has printed its counters (its loop is over: no
        more frames to answer), SIGTERM to the companion (it closes its log) while the bridge
        exits; then wait for both (SIGKILL after ``STOP_GRACE_S``)."""
        if self.bridge is not None:
            self.bridge.signal()
            _watch(self.bridge, _counters_line, STOP_GRACE_S)
        if self.companion is not None:
            self.companion.signal()
        for child in (self.bridge, self.companion):
            if child is not None:
                child.stop()

    def bridge_counters(self) -> dict[str, int]:
        """The counters the bridge printed at exit (``mpflight sim: counters k=v ...``)."""
        for line in reversed(self.bridge.stderr if self.bridge else []):
            if line.startswith(BRIDGE_COUNTERS):
                return {k: int(v) for k, v in (kv.split("=") for kv in line[len(BRIDGE_COUNTERS):].split())}
        return {}

    def __enter__(self) -> "Pair":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
