"""MAVLink-level integration tests of missions and changes: a public pytest plugin (issue 8, item 1).

Load it with ``pytest_plugins = ["mpflight.harness"]`` in a test module or the root
``conftest.py`` (an installed package also registers it through the ``pytest11`` entry point
``mpflight.harness``). It gives:

- :func:`start_sitl`, a context manager: the bridge and the companion on free loopback ports
  (lockstep, :class:`mpflight.pair.Pair`, the run prepared as ``mpflight sitl`` prepares it),
  yielding a :class:`SitlGcs` (a :class:`mpflight.gcs_client.GcsClient` with autotest-style
  waits). Both processes are stopped on every exit (SIGTERM, then SIGKILL after a grace period).
- the fixture ``sitl``: a factory, ``gcs = sitl(wind="5@270", seed=2)``, stopped at teardown;
  its logs go to the test's ``tmp_path`` and are named in a report section when the test fails.
- :func:`attach_sitl`, a context manager: a :class:`SitlGcs` for a vehicle that is already
  running (``mpflight sitl``, found by the GCS port it prints); it starts and stops nothing.

Every ``timeout`` is **simulation** seconds, read from the vehicle's telemetry (``time_boot_ms``
of its messages, which the companion stamps with the bridge's simulated time). A wall-clock cap
(``WALL_CAP_BASE_S + WALL_CAP_PER_SIM_S * timeout``) only guards against a stalled loop. A wait
that is not met raises :class:`SitlTimeout` (an ``AssertionError``) whose text names the MCAP log.
Degrees and metres at this edge (it is a test-writing API), as in mission files.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import math
import re
import time
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

import pytest

from mpflight.fly import DEFAULT_MISSION   # re-exported: the shipped default mission (a Path)

#: wall-clock safety cap of a wait: base seconds plus seconds per simulated second asked for
WALL_CAP_BASE_S = 60.0
WALL_CAP_PER_SIM_S = 5.0
#: the default timeout of a wait, simulation seconds
SIM_SECONDS = 120.0
#: attach_sitl's wait for the first HEARTBEAT (sent at 1 Hz), simulation seconds
ATTACH_HEARTBEAT_S = 10.0


class SitlTimeout(AssertionError):
    """A wait was not met within its simulated time (or the wall cap); names the log."""


class SitlError(RuntimeError):
    """The pair stopped or refused a request; names the log and the children's last stderr."""


class SitlGcs:
    """A ground station for tests, talking to one started pair.

    ``client`` is the underlying :class:`~mpflight.gcs_client.GcsClient`, ``pair`` the
    :class:`~mpflight.pair.Pair`, ``log`` the companion's MCAP log, ``sim_time_s`` the latest
    simulated time seen in telemetry (s).
    """

    def __init__(self, client, pair, log: Path, home_mission) -> None:
        self.client = client
        self.pair = pair
        self.log = Path(log)
        #: the companion logs of this pair, the first one first (one more per restart)
        self.logs: list[Path] = [self.log]
        self.home_mission = home_mission
        self.sim_time_s = 0.0
        self.items: list = []
        self.position: tuple[float, float, float] | None = None   # lat, lon deg; alt m AMSL
        self.airspeed: float | None = None
        #: item seq -> the position last reported before its MISSION_ITEM_REACHED
        self.reached_at: dict[int, tuple[float, float, float]] = {}
        #: received, not yet looked at by a wait (the rest of the batch after a wait's match)
        self._pending: collections.deque = collections.deque()
        #: a message with ``time_boot_ms`` has been seen (until then sim_time_s is unknown)
        self._time_seen = False
        #: the fault-injecting proxies (:class:`mpflight.faults.ProxyThreads`) with
        #: ``link_faults``, else None; their ``counters()`` stay readable after the stop
        self.faults = None
        self._others: list[SitlGcs] = []

    # -- what was seen -----------------------------------------------------------------
    def _poll(self, timeout_s: float):
        msgs = self.client.poll(timeout_s)
        for m in msgs:
            t = getattr(m, "time_boot_ms", None)
            if t is not None:
                self.sim_time_s = max(self.sim_time_s, t / 1000.0)
                self._time_seen = True
            kind = m.get_type()
            if kind == "GLOBAL_POSITION_INT":
                self.position = (m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0)
            elif kind == "VFR_HUD":
                self.airspeed = float(m.airspeed)
            elif kind == "MISSION_ITEM_REACHED" and self.position is not None:
                self.reached_at.setdefault(m.seq, self.position)
        return msgs

    def _fail(self, what: str) -> str:
        return f"{what}; log: {', '.join(str(p) for p in self.logs)}"

    def wait_message(self, kind: str | Iterable[str],
                     condition: Callable[[object], bool] | None = None,
                     timeout: float = SIM_SECONDS, what: str | Callable[[], str] | None = None):
        """The first message of type ``kind`` for which ``condition`` holds, within ``timeout``
        simulated seconds; raises :class:`SitlTimeout`. Looks at what arrived after the
        previous wait's match (so a message in the same datagram batch is not lost), then at
        new messages. ``what`` describes the wait in the failure message (a callable is
        evaluated then)."""
        kinds = {kind} if isinstance(kind, str) else set(kind)
        if what is None:
            what = f"wait_message({sorted(kinds)})"
        self._pending.extend(self._poll(0.0))
        # the simulated interval starts at the first time stamp seen (a GCS that attaches to
        # a running vehicle does not know its time before)
        sim0 = self.sim_time_s if self._time_seen else None
        wall0 = time.monotonic()
        wall_cap = WALL_CAP_BASE_S + WALL_CAP_PER_SIM_S * timeout
        while True:
            if not self._pending:
                self._pending.extend(self._poll(0.1))
            while self._pending:
                m = self._pending.popleft()
                if m.get_type() in kinds and (condition is None or condition(m)):
                    return m
            if sim0 is None and self._time_seen:
                sim0 = self.sim_time_s
            desc = what() if callable(what) else what
            if sim0 is not None and self.sim_time_s - sim0 >= timeout:
                raise SitlTimeout(self._fail(
                    f"{desc}: not met within {timeout:g} s of "
                    f"simulation time (sim {sim0:.1f} -> {self.sim_time_s:.1f} s)"))
            if time.monotonic() - wall0 > wall_cap:
                raise SitlTimeout(self._fail(
                    f"{desc}: wall-clock cap of {wall_cap:g} s reached at sim "
                    f"{self.sim_time_s:.1f} s (started at {sim0 or 0.0:.1f} s)"))
            if not self.pair.alive():
                raise SitlError(self._fail(f"{desc}: a process ended: {self._stderr()}"))

    def _stderr(self) -> str:
        return " | ".join(f"{c.name}: {''.join(c.stderr[-5:]).strip()}"
                          for c in (self.pair.companion, self.pair.bridge) if c is not None)

    def wait_altitude(self, alt: float, tol: float, timeout: float = SIM_SECONDS) -> float:
        """Wait until the altitude (GLOBAL_POSITION_INT.alt, m AMSL) is within ``tol`` m of
        ``alt``; returns it."""
        m = self.wait_message("GLOBAL_POSITION_INT", lambda m: abs(m.alt / 1000.0 - alt) <= tol,
                              timeout, what=self._last(f"wait_altitude({alt:g} m ± {tol:g} m)",
                                                       "altitude"))
        return m.alt / 1000.0

    def wait_airspeed(self, v: float, tol: float, timeout: float = SIM_SECONDS) -> float:
        """Wait until VFR_HUD.airspeed (m/s) is within ``tol`` of ``v``; returns it."""
        m = self.wait_message("VFR_HUD", lambda m: abs(m.airspeed - v) <= tol, timeout,
                              what=self._last(f"wait_airspeed({v:g} m/s ± {tol:g})", "airspeed"))
        return float(m.airspeed)

    def _last(self, call: str, quantity: str) -> Callable[[], str]:
        """A description evaluated at failure time, with the last value seen."""
        def text() -> str:
            if quantity == "altitude":
                last = None if self.position is None else round(self.position[2], 1)
            else:
                last = None if self.airspeed is None else round(self.airspeed, 1)
            return f"{call} (last {quantity} {last})"
        return text

    def wait_statustext(self, pattern: str, timeout: float = SIM_SECONDS) -> str:
        """Wait for a STATUSTEXT whose text matches the regular expression ``pattern``."""
        rx = re.compile(pattern)
        m = self.wait_message("STATUSTEXT", lambda m: rx.search(m.text) is not None, timeout,
                              what=f"wait_statustext({pattern!r})")
        return m.text

    def wait_mission_complete(self, timeout: float = SIM_SECONDS):
        """Wait for MISSION_CURRENT with mission_state COMPLETE (streamed, so a lossy link
        loses no more than one report of it); returns that message."""
        from pymavlink.dialects.v20 import common as mavlink2

        complete = mavlink2.MISSION_STATE_COMPLETE
        return self.wait_message("MISSION_CURRENT", lambda m: m.mission_state == complete,
                                 timeout, what="wait_mission_complete()")

    def wait_waypoint(self, n: int, max_dist: float | None = None,
                      timeout: float = SIM_SECONDS) -> float | None:
        """Wait for MISSION_ITEM_REACHED of item ``n`` (also if already reached). With
        ``max_dist`` (m), the aircraft's horizontal distance to the item when it was reported
        (from the position reported last before it was reached) must be at most that. Returns
        the distance (m), None when the item has no position."""
        if n not in self.client.reached:
            self.wait_message("MISSION_ITEM_REACHED", lambda m: m.seq == n, timeout,
                              what=f"wait_waypoint({n})")
        dist = self._distance_to(n)
        if max_dist is not None and (dist is None or dist > max_dist):
            raise SitlTimeout(self._fail(
                f"wait_waypoint({n}, max_dist={max_dist:g} m): reached at {dist} m"))
        return dist

    def _distance_to(self, n: int) -> float | None:
        from companion.flight.geo import LocalFrame
        from companion.mission import POSITION_COMMANDS

        item = next((it for it in self.items if it.seq == n), None)
        where = self.reached_at.get(n)
        if item is None or item.command not in POSITION_COMMANDS or where is None:
            return None
        lat, lon, _ = where
        north, east = LocalFrame(lat, lon, 0.0).to_ne(item.x, item.y)
        return math.hypot(north, east)

    # -- requests ----------------------------------------------------------------------
    def upload_mission(self, path_or_items: str | Path | Sequence) -> None:
        """Upload a mission file (QGC WPL 110 or .plan; its home is set first with DO_SET_HOME)
        or a list of :class:`companion.mission.MissionItem` (seq from 0)."""
        from pymavlink.dialects.v20 import common as mavlink2

        if isinstance(path_or_items, (str, Path)):
            from companion.flight.mission_files import load_mission
            mission = load_mission(Path(path_or_items))
            self._command("DO_SET_HOME", mavlink2.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0,
                          mission.home_lat, mission.home_lon, mission.home_alt)
            items = list(mission.items)
        else:
            items = list(path_or_items)
        ack = self.client.upload(items)
        if ack != mavlink2.MAV_MISSION_ACCEPTED:
            raise SitlError(self._fail(f"mission upload refused (MISSION_ACK {ack}): "
                                       f"{self.client.statustexts[-1:]}"))
        self.items = items

    def download_mission(self, timeout: float = 10.0) -> list:
        """The mission the vehicle serves (MISSION_REQUEST_LIST, MISSION_REQUEST_INT each item,
        MISSION_ACK), as :class:`companion.mission.MissionItem` (degrees; ``timeout`` simulated
        seconds per answer)."""
        from pymavlink.dialects.v20 import common as mavlink2

        from companion.mission import MissionItem
        c = self.client
        c.send(c.mav.mission_request_list_encode(1, 1))
        count = self.wait_message("MISSION_COUNT", timeout=timeout, what="MISSION_COUNT").count
        items = []
        for seq in range(count):
            c.send(c.mav.mission_request_int_encode(1, 1, seq))
            m = self.wait_message("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s, timeout,
                                  what=f"MISSION_ITEM_INT {seq}")
            scale = 1e-7 if m.frame in (mavlink2.MAV_FRAME_GLOBAL,
                                        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT) else 1.0
            items.append(MissionItem(m.seq, m.command, m.frame, m.param1, m.param2, m.param3,
                                     m.param4, m.x * scale, m.y * scale, m.z, 0, m.autocontinue))
        c.send(c.mav.mission_ack_encode(1, 1, mavlink2.MAV_MISSION_ACCEPTED))
        return items

    def _command(self, name: str, command: int, *params: float) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        result = self.client.command(command, *params, timeout_s=8.0, retries=8)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise SitlError(self._fail(f"{name} refused (COMMAND_ACK result {result})"))

    def arm(self) -> None:
        """COMPONENT_ARM_DISARM(1); raises :class:`SitlError` unless ACCEPTED."""
        from pymavlink.dialects.v20 import common as mavlink2
        self._command("arm", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def start_mission(self) -> None:
        """MISSION_START from the first item."""
        from pymavlink.dialects.v20 import common as mavlink2
        self._command("MISSION_START", mavlink2.MAV_CMD_MISSION_START, 0, 0)

    def set_mode(self, name: str) -> None:
        """DO_SET_MODE with the mode's name (MANUAL, CIRCLE, AUTO, RTL, LOITER, GUIDED:
        ArduPlane's numbers, docs/gcs.md)."""
        from pymavlink.dialects.v20 import common as mavlink2

        from companion.link.vehicle import Mode
        try:
            mode = Mode[name.upper()]
        except KeyError:
            raise ValueError(f"unknown mode {name!r}; known: {[m.name for m in Mode]}") from None
        self._command(f"set_mode({name})", mavlink2.MAV_CMD_DO_SET_MODE,
                      mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode))

    def fly(self, path: str | Path) -> None:
        """upload_mission(path), arm, start_mission: the sequence ``mpflight fly`` performs."""
        self.upload_mission(path)
        self.arm()
        self.start_mission()

    # -- restarts ----------------------------------------------------------------------
    def kill_companion(self) -> None:
        """SIGKILL the companion mid-flight (the bridge flies its failsafe meanwhile). Its log
        stays unfinished (read it with ``companion.logread``); ``logs`` lists every log."""
        self.pair.kill_companion()

    def restart_companion(self, log: str | Path | None = None) -> Path:
        """Start a new companion on the same ports with the same options and vehicle state
        (``--state-dir``), logging to ``log`` (default ``<first log>-restart<n>.mcap``);
        waits for its first HEARTBEAT (30 s of simulated time). Returns the new log."""
        new = Path(log) if log is not None else self.logs[0].with_name(
            f"{self.logs[0].stem}-restart{len(self.logs)}.mcap")
        self.pair.restart_companion(["--log", str(new)])
        self.logs.append(new)
        self.log = new
        self.wait_message("HEARTBEAT", timeout=30.0, what="first HEARTBEAT after the restart")
        return new

    @property
    def pids(self) -> list[int]:
        """Process ids of the companion and the bridge."""
        return [c.proc.pid for c in (self.pair.companion, self.pair.bridge) if c is not None]

    def another_gcs(self, signing_key: bytes | str | Path | None = None) -> "SitlGcs":
        """A second ground station (its own socket and :class:`GcsClient`, system 255) on the
        same vehicle, e.g. one without the signing key. ``signing_key``: the 32-byte key, a
        key file, or None (unsigned). The vehicle answers it once it has sent its first
        HEARTBEAT (on its first wait). Closed with this one. Not with ``link_faults``: the GCS
        link's proxy forwards telemetry to one GCS, the last that sent."""
        from mpflight.gcs_client import GcsClient

        other = SitlGcs(GcsClient(vehicle=self.client.vehicle, signing_key=_key(signing_key)),
                        self.pair, self.log, self.home_mission)
        self._others.append(other)
        return other

    def close(self) -> None:
        """Close this GCS's socket and those of :meth:`another_gcs` (the processes are
        stopped by :func:`start_sitl`)."""
        for other in self._others:
            other.close()
        self.client.close()


def _key(signing_key: bytes | str | Path | None) -> bytes | None:
    if signing_key is None or isinstance(signing_key, bytes):
        return signing_key
    from companion.link.signing import load_key
    return load_key(signing_key)


@contextlib.contextmanager
def start_sitl(scenario: str | Path | None = None, *, wind: str | None = None,
               seed: int | None = None, turbulence: str | None = None,
               scenario_file: str | Path | None = None, mission: str | Path | Sequence | None = None,
               log: str | Path | None = None, estimator: str = "mhe",
               controller: str = "mpc", signing_key: str | Path | None = None,
               realtime: bool = False, speedup: float | None = None,
               link_faults: str | None = None,
               fault_seed: int = 1, home_item: bool = False,
               foxglove: str | None = None) -> Iterator[SitlGcs]:
    """Start a pair (lockstep unless ``realtime``) and yield its :class:`SitlGcs`; stops both
    processes (and the fault proxies) on any exit.

    ``scenario``: the mission file whose home and first waypoint set the start (over home, at the
    first waypoint's altitude, heading for it, at its cruise speed: ``mpflight sitl --mission``);
    default the shipped default mission. The aircraft loiters there until a mission is started.
    ``scenario_file``: a bridge scenario TOML (wind, gusts, turbulence, sensor noise, rates;
    ``mpflight fly --scenario``). ``wind``: ``SPEED@FROM_DEG`` (m/s, degrees true it blows
    from), ``seed`` (the bridge's sensor and turbulence seed), ``turbulence``: in place of the
    scenario file's (None: the file's; without a file calm, seed 1, none). ``mission``: uploaded before yielding when given (a file, its
    home set first, or items). ``log``: the MCAP log path (default ``logs/<time>-<mission>``).
    ``estimator`` (mhe, kf, none) and ``controller`` (mpc, pid): the companion's.
    ``signing_key``: a key file (raw 32 bytes or hex, docs/robustness.md): the companion
    requires signed commands (``--signing-key``) and this GCS signs with the key.
    ``realtime``, ``speedup``: pace the bridge by the wall clock, ``speedup`` times real time
    (``mpflight fly --realtime --speedup``; default 1); without ``realtime`` a ``speedup``
    paces the lockstep at most that many times real time (None: as fast as it goes);
    timeouts stay in simulated seconds.
    ``link_faults``: a fault spec (``"drop=0.1,jitter_ms=20"``, :func:`mpflight.faults.parse_spec`)
    applied by a seeded proxy on the bridge link (seed ``fault_seed``) and one on the GCS link
    (``fault_seed + 1``), as ``mpflight fly --link-faults``; see :attr:`SitlGcs.faults`.
    ``home_item``: ArduPilot's mission numbering towards the GCS (``mpflight sitl --home-item``).
    ``foxglove``: ``[HOST:]PORT`` of a live Foxglove view of the log (``mpflight sitl
    --foxglove``; "0": any free port); its ``ws://`` URL is ``gcs.pair.ports["foxglove"]``.
    """
    from mpflight.fly import companion_args, prepare, route_through
    from mpflight.gcs_client import GcsClient
    from mpflight.pair import Pair

    scenario_path = Path(scenario) if scenario is not None else DEFAULT_MISSION
    args = argparse.Namespace(wind=wind, turbulence=turbulence, seed=seed,
                              scenario=None if scenario_file is None else str(scenario_file),
                              realtime=realtime,
                              speedup=speedup, estimator=estimator, controller=controller,
                              log=None if log is None else str(log),
                              signing_key=None if signing_key is None else str(signing_key),
                              home_item=home_item, foxglove=foxglove)
    home_mission, flown, log_path, scenario_text = prepare(args, scenario_path)
    faults = None
    if link_faults:
        from mpflight.faults import ProxyThreads, parse_spec
        faults = ProxyThreads(parse_spec(link_faults), fault_seed)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    toml = log_path.with_suffix(".scenario.toml")
    toml.write_text(scenario_text)
    client = GcsClient(signing_key=_key(signing_key))
    # through a proxy, telemetry must go only to the proxy (which forwards it to the client)
    gcs_target = "none" if faults else f"127.0.0.1:{client.address[1]}"
    pair = Pair(companion_args(args, flown, scenario_path, home_mission, log_path, gcs_target,
                               hold=False), toml)
    route_through(pair, faults)
    gcs = SitlGcs(client, pair, log_path, home_mission)
    gcs.faults = faults
    try:
        pair.start()
        client.vehicle = ("127.0.0.1", pair.gcs_port)
        gcs.wait_message("HEARTBEAT", timeout=30.0, what="first HEARTBEAT")
        if mission is not None:
            gcs.upload_mission(mission)
        yield gcs
    finally:
        pair.stop()
        if faults is not None:
            faults.stop()
        gcs.close()


class _Running:
    """Stands in for a :class:`~mpflight.pair.Pair` that someone else started: alive while
    ``process`` (when given) runs; no children of ours."""

    companion = bridge = None

    def __init__(self, gcs_port: int, process=None) -> None:
        self.gcs_port = gcs_port
        self.process = process

    def alive(self) -> bool:
        return self.process is None or self.process.poll() is None


@contextlib.contextmanager
def attach_sitl(gcs_port: int, log: str | Path | None = None, *,
                signing_key: bytes | str | Path | None = None,
                process=None) -> Iterator[SitlGcs]:
    """A :class:`SitlGcs` for a vehicle that is already running, e.g. ``mpflight sitl`` (it
    prints ``SITL gcs=<port> log=<path>``): its GCS UDP port on 127.0.0.1 and its log (named
    in failure messages). ``process`` (a ``subprocess.Popen``), when given, is watched: a wait
    raises :class:`SitlError` once it has ended. Yields after the first HEARTBEAT (within
    ``ATTACH_HEARTBEAT_S`` simulated seconds; the vehicle answers any GCS that speaks, so no
    ``--gcs-target`` is needed); closes only its socket.
    Waits count simulated time from the first time stamp this GCS receives."""
    from mpflight.gcs_client import GcsClient

    client = GcsClient(vehicle=("127.0.0.1", int(gcs_port)), signing_key=_key(signing_key))
    gcs = SitlGcs(client, _Running(int(gcs_port), process), Path(log or "(log unknown)"), None)
    try:
        gcs.wait_message("HEARTBEAT", timeout=ATTACH_HEARTBEAT_S, what="first HEARTBEAT")
        yield gcs
    finally:
        gcs.close()


_LOGS = pytest.StashKey[list]()


@pytest.fixture
def sitl(request: pytest.FixtureRequest, tmp_path: Path):
    """Factory fixture: ``gcs = sitl(scenario=None, wind=..., seed=..., mission=None)`` starts a
    pair (arguments of :func:`start_sitl`; the log defaults to ``tmp_path/sitl-<n>.mcap``) and
    returns its :class:`SitlGcs`. Every pair started is stopped at teardown, pass or fail."""
    logs = request.node.stash.setdefault(_LOGS, [])
    with contextlib.ExitStack() as stack:
        def factory(scenario=None, **kwargs) -> SitlGcs:
            kwargs.setdefault("log", tmp_path / f"sitl-{len(logs)}.mcap")
            n = len(logs)
            logs.append([Path(kwargs["log"])])      # named even if the start fails
            gcs = stack.enter_context(start_sitl(scenario, **kwargs))
            logs[n] = gcs.logs                       # the live list: restarts add theirs
            return gcs
        yield factory


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call):
    """On a failure, add a report section naming the MCAP logs of the pairs the test started."""
    outcome = yield
    report = outcome.get_result()
    logs = [p for pair_logs in item.stash.get(_LOGS, []) for p in pair_logs]
    if report.failed and logs:
        report.sections.append(("mpflight SITL logs (kept)", "\n".join(str(p) for p in logs)))
