"""Start the bridge and the companion as two processes on free loopback ports, and stop them.

Used by ``mpflight fly`` and ``mpflight sitl``. The scenario the bridge flies is written as a
TOML file next to the log (:func:`flight_scenario`): the user's scenario file if one is given
(``--scenario``), with the start over the mission's home, at the first waypoint's altitude and the
cruise airspeed, heading for the first waypoint (take-off is out of scope), and the wind,
turbulence and seed asked for on the command line. Both children are ended by :meth:`Pair.stop` (SIGTERM, then
SIGKILL after a grace period), which ``with Pair(...)`` calls on any exit, Ctrl-C included.
"""
from __future__ import annotations

import math
import os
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
    altitude, heading for it (degrees, m AMSL, m/s, degrees true)."""
    from companion.flight.geo import LocalFrame
    from sim_bridge.scenario import Start

    first = next((it for it in mission.items if it.command in POSITION_COMMANDS), None)
    if first is None:
        return Start(mission.home_lat, mission.home_lon, mission.home_alt + 100.0, airspeed, 0.0)
    n, e = LocalFrame(mission.home_lat, mission.home_lon, mission.home_alt).to_ne(first.x, first.y)
    heading = math.degrees(math.atan2(e, n)) % 360.0 if math.hypot(n, e) > 1.0 else 0.0
    return Start(mission.home_lat, mission.home_lon, mission.altitude_amsl(first), airspeed,
                 heading)


def flight_scenario(start: "Start", *, base: Path | None = None, seed: int | None = None,
                    wind: tuple[float, float] | None = None, turbulence: str | None = None,
                    realtime: bool = False, speedup: float = 1.0) -> tuple[str, "Scenario"]:
    """The scenario the bridge flies, as a complete scenario file's text and as the ``Scenario``.

    It is the scenario file ``base`` (docs/bridge.md keys; None: the built-in defaults) with
    the start put over the mission (``start``), lockstep and speed-up as the command line asks,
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


def _drain(stream, sink: list[str]) -> None:
    for line in iter(stream.readline, ""):
        sink.append(line)


@dataclass
class Child:
    """A started child process with its stderr collected by a thread."""
    name: str
    proc: subprocess.Popen
    stderr: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        threading.Thread(target=_drain, args=(self.proc.stderr, self.stderr), daemon=True).start()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, grace_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def _die_with_parent() -> None:
    """Linux: the child gets SIGTERM when the parent dies, even by SIGKILL (no orphans)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(name: str, args: list[str]) -> Child:
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen([sys.executable, "-m", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    return Child(name, proc)


def _ready_line(child: Child, timeout_s: float = READY_TIMEOUT_S) -> dict[str, str]:
    """Wait for ``READY key=value ...`` on the child's stdout; a ``FOXGLOVE <url>`` line before
    it (the companion's live view) is returned as ``foxglove=<url>``."""
    deadline = time.monotonic() + timeout_s
    extra: dict[str, str] = {}
    while time.monotonic() < deadline:
        line = child.proc.stdout.readline()
        if not line:
            break
        if line.startswith("FOXGLOVE "):
            extra["foxglove"] = line.split()[1]
        if line.startswith("READY"):
            return {**extra, **dict(kv.split("=", 1) for kv in line.split()[1:])}
    child.stop(1.0)
    raise RuntimeError(f"{child.name} did not start: {''.join(child.stderr[-20:])}")


class Pair:
    """The companion and the bridge, started in that order (the bridge sends to the companion)."""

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
        self.companion = _spawn("companion", ["companion", "--bridge-port", "127.0.0.1:0",
                                              *self.companion_args])
        self.ports = _ready_line(self.companion)
        for name in ("bridge", "gcs"):
            if name in self.via:
                self.ports[f"{name}_via"] = str(self.via[name](int(self.ports[name])))
        bridge_port = self.ports.get("bridge_via", self.ports["bridge"])
        self.bridge = _spawn("bridge", ["sim_bridge", str(self.scenario_path), "--port",
                                        "127.0.0.1:0", "--target",
                                        f"127.0.0.1:{bridge_port}", *self.bridge_args])
        return self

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
                                              "--gcs-port", f"127.0.0.1:{gcs}", *extra_args])
        ready = _ready_line(self.companion)
        if (ready["bridge"], ready["gcs"]) != (bridge, gcs):
            raise RuntimeError(f"restarted companion bound other ports: {ready}")
        return ready

    @property
    def gcs_port(self) -> int:
        return int(self.ports.get("gcs_via", self.ports["gcs"]))

    def alive(self) -> bool:
        return all(c is not None and c.alive() for c in (self.companion, self.bridge))

    def stop(self) -> None:
        """Bridge first (it prints its counters), then the companion (it closes its log)."""
        for child in (self.bridge, self.companion):
            if child is not None:
                child.stop()

    def bridge_counters(self) -> dict[str, int]:
        """The counters the bridge printed at exit (``mpflight sim: counters k=v ...``)."""
        for line in reversed(self.bridge.stderr if self.bridge else []):
            if "counters" in line:
                return {k: int(v) for k, v in (kv.split("=") for kv in line.split("counters", 1)[1].split())}
        return {}

    def __enter__(self) -> "Pair":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
