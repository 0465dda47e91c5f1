"""Helpers of the standard-client tests (MAVSDK-Python, MAVProxy) through ``mpflight sitl``.

- :func:`sitl_process`: ``mpflight sitl`` as a subprocess (what a user types), telemetry sent to
  a given loopback port where the client listens; stopped (SIGTERM, then SIGKILL) on every exit.
  :func:`spawn` starts such a child (also MAVProxy).
- :func:`gcs_sent` / :func:`describe`: what the client actually sent to the vehicle, read back
  from the companion's MCAP log (``/mavlink/in/raw`` frames from the ``gcs`` peer, decoded), as
  labels such as ``COMMAND_LONG(MAV_CMD_COMPONENT_ARM_DISARM 1)``.
- :func:`vehicle_sent`: the messages the vehicle sent to the GCS (``/mavlink/out/raw``).
- :func:`distance_m`: horizontal distance between two positions (degrees), m.
- :func:`mavsdk_system`: MAVSDK-Python as a ground station, listening on a UDP port, with the
  vehicle it discovered.
"""
from __future__ import annotations

import contextlib
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, AsyncIterator, Iterator

from pymavlink.dialects.v20 import common as mavlink2

from mpflight.pair import READY_TIMEOUT_S, Child, _die_with_parent

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "missions" / "default.plan"
WAYPOINTS = ROOT / "missions" / "default.waypoints"
#: wall-clock guard of ``mpflight sitl`` itself (it stops after this long even if orphaned)
SITL_WALL_LIMIT_S = 1200
#: simulated seconds watched after RTL: more than one loiter circle (2 pi 115 m / 23 m/s = 31 s)
RTL_WATCH_S = 40.0
#: RTL ends on the circle through home (radius max(LOITER_RADIUS 80 m, the planner's turn
#: radius at cruise, about 115 m here)): it passes over home once a circle and stays within
#: its diameter
HOME_PASS_M = 25.0
HOME_CIRCLE_MAX_M = 300.0
#: not counted as "commands": periodic link keep-alives every GCS sends
KEEPALIVE = {"HEARTBEAT"}
#: commands that only ask for messages: left out of a GCS's "commands" (MAVProxy asks for
#: HOME_POSITION every 2 s of wall time until it has one: a GCS that starts after the vehicle's
#: first frame misses the HOME_POSITION sent when home was set)
MESSAGE_REQUESTS = ("MAV_CMD_REQUEST_MESSAGE", "MAV_CMD_SET_MESSAGE_INTERVAL",
                    "MAV_CMD_GET_HOME_POSITION")


@dataclass(frozen=True)
class Sitl:
    """A started ``mpflight sitl``: the port a GCS sends to, its MCAP log, the process."""
    gcs_port: int
    log: Path
    child: Child


@contextlib.contextmanager
def sitl_process(tmp_path: Path, client_port: int, *extra: str) -> Iterator[Sitl]:
    """``mpflight sitl --gcs-target 127.0.0.1:<client_port> --log <tmp>/sitl.mcap EXTRA...``
    (lockstep, the default mission's home as the start). Waits for its ``SITL gcs=`` line."""
    log = tmp_path / "sitl.mcap"
    child = spawn("mpflight sitl", [
        sys.executable, "-m", "mpflight", "sitl", "--mission", str(WAYPOINTS),
        "--gcs-target", f"127.0.0.1:{client_port}", "--log", str(log),
        "--duration", str(SITL_WALL_LIMIT_S), *extra])
    try:
        line = _first_line(child, READY_TIMEOUT_S)
        assert line.startswith("SITL gcs="), f"mpflight sitl did not start: {line!r}"
        fields = dict(kv.split("=", 1) for kv in line.split()[1:])
        yield Sitl(int(fields["gcs"]), log, child)
    finally:
        child.stop(grace_s=20.0)


def spawn(name: str, argv: list[str], stdin: int = subprocess.DEVNULL,
          cwd: Path = ROOT) -> Child:
    """Start ``argv`` in ``cwd`` (default the repository root), stdout piped for the caller,
    stderr collected (:class:`mpflight.pair.Child`: ``stop`` is SIGTERM, then SIGKILL); it gets
    SIGTERM if this process dies."""
    proc = subprocess.Popen(argv, cwd=cwd, stdin=stdin, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_die_with_parent)
    return Child(name, proc)


@contextlib.asynccontextmanager
async def mavsdk_system(gcs_port: int, timeout_s: float) -> AsyncIterator[Any]:
    """MAVSDK (component type GROUND_STATION) on ``udpin://127.0.0.1:<gcs_port>``; yields the
    first autopilot it discovers within ``timeout_s`` (wall) seconds."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        assert system is not None, "MAVSDK did not discover the vehicle"
        yield system


def _first_line(child: Child, timeout_s: float) -> str:
    import selectors
    with selectors.DefaultSelector() as sel:
        sel.register(child.proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            return f"(no output within {timeout_s:g} s)"
    line = child.proc.stdout.readline()
    if not line:
        return f"(exited {child.proc.wait()}: {''.join(child.stderr[-20:])})"
    return line


def _decode_frames(log: Path, direction: str) -> Iterator[tuple[int, Any]]:
    """(sim time ns, pymavlink message) of the logged GCS-link frames of ``direction``."""
    from companion.link.wire import make_mav
    from companion.logread import open_log

    mav = make_mav()
    for t_ns, peer, raw in open_log(log).mavlink_frames(direction):
        if peer != "gcs":
            continue
        try:
            msg = mav.decode(bytearray(raw))
        except Exception:   # a malformed frame the companion counted and ignored
            continue
        yield t_ns, msg


def label(msg: Any) -> str:
    """A short description of one GCS message: commands with their id name and params 1-3,
    SET_MODE with its custom_mode, parameter requests with the name, others by type."""
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        cmd = mavlink2.enums["MAV_CMD"].get(msg.command)
        name = cmd.name if cmd is not None else str(msg.command)
        params = " ".join(f"{p:g}" for p in (msg.param1, msg.param2, msg.param3))
        return f"{kind}({name} {params})"
    if kind == "SET_MODE":
        return f"SET_MODE(base {msg.base_mode} custom {msg.custom_mode})"
    if kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
        return f"{kind}({msg.param_id})"
    if kind == "MISSION_COUNT":
        return f"MISSION_COUNT({msg.count})"
    return kind


def gcs_sent(log: Path) -> list[tuple[int, Any]]:
    """(sim time ns, message) of everything the GCS sent but its HEARTBEATs, in order."""
    return [(t, m) for t, m in _decode_frames(log, "in") if m.get_type() not in KEEPALIVE]


def vehicle_sent(log: Path) -> list[tuple[int, Any]]:
    """(sim time ns, message) of everything the vehicle sent to the GCS, in order."""
    return list(_decode_frames(log, "out"))


def describe(messages: list[tuple[int, Any]]) -> str:
    """Labels in order, runs of the same label folded as ``LABEL xN``."""
    runs: list[list] = []
    for _, msg in messages:
        text = label(msg)
        if runs and runs[-1][0] == text:
            runs[-1][1] += 1
        else:
            runs.append([text, 1])
    return ", ".join(text if n == 1 else f"{text} x{n}" for text, n in runs)


def commands(messages: list[tuple[int, Any]]) -> list[tuple[int, str, tuple[float, ...]]]:
    """(sim time ns, MAV_CMD name, params 1-7) of the COMMAND_LONG/INT messages, in order."""
    out = []
    for t, m in messages:
        if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            cmd = mavlink2.enums["MAV_CMD"].get(m.command)
            p = (m.param1, m.param2, m.param3, m.param4)
            out.append((t, cmd.name if cmd else str(m.command), p))
    return out


def check_over_home(home: tuple[float, float], positions: list[tuple[float, float]]) -> None:
    """The (lat, lon) ``positions`` (degrees) watched after RTL: at least 10, one within
    :data:`HOME_PASS_M` of ``home``, none beyond :data:`HOME_CIRCLE_MAX_M`."""
    assert len(positions) >= 10, len(positions)
    dist = [distance_m(*home, lat, lon) for lat, lon in positions]
    assert min(dist) <= HOME_PASS_M, f"RTL: never within {HOME_PASS_M} m of home: {min(dist):.0f} m"
    assert max(dist) <= HOME_CIRCLE_MAX_M, f"RTL: {max(dist):.0f} m from home"


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Horizontal distance (m) from (lat1, lon1) to (lat2, lon2), degrees."""
    from companion.flight.geo import LocalFrame
    north, east = LocalFrame(lat1, lon1, 0.0).to_ne(lat2, lon2)
    return math.hypot(north, east)


def acks(messages: list[tuple[int, Any]]) -> list[tuple[int, str, int]]:
    """(sim time ns, MAV_CMD name, MAV_RESULT) of the vehicle's COMMAND_ACKs, in order."""
    out = []
    for t, m in messages:
        if m.get_type() == "COMMAND_ACK":
            cmd = mavlink2.enums["MAV_CMD"].get(m.command)
            out.append((t, cmd.name if cmd else str(m.command), m.result))
    return out


def describe_acks(messages: list[tuple[int, Any]]) -> str:
    """The vehicle's COMMAND_ACKs as ``MAV_CMD_X: RESULT`` in order."""
    names = {k: v.name.removeprefix("MAV_RESULT_") for k, v in mavlink2.enums["MAV_RESULT"].items()}
    return ", ".join(f"{name.removeprefix('MAV_CMD_')}: {names.get(r, r)}"
                     for _, name, r in acks(messages))


def mode_changes(messages: list[tuple[int, Any]]) -> list[tuple[int, int]]:
    """(sim time ns, custom_mode) of the vehicle's HEARTBEATs where custom_mode changed."""
    out: list[tuple[int, int]] = []
    for t, m in messages:
        if m.get_type() == "HEARTBEAT" and (not out or out[-1][1] != m.custom_mode):
            out.append((t, m.custom_mode))
    return out


def first_time(messages: list[tuple[int, Any]], kind: str, cond=lambda m: True) -> int | None:
    """Sim time (ns) of the first message of type ``kind`` meeting ``cond``, None if none."""
    return next((t for t, m in messages if m.get_type() == kind and cond(m)), None)


def check_upload(sent: list[tuple[int, Any]], expected: list[tuple[int, int, int, int, float]],
                 item_type: str = "MISSION_ITEM_INT") -> None:
    """One MISSION_COUNT of ``len(expected)``; every item sent once or more with (command,
    frame, x, y, z) as ``expected`` (x, y degE7 for positions); the download asked for every
    item (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT for each seq)."""
    kinds = [m.get_type() for _, m in sent]
    assert [m.count for _, m in sent if m.get_type() == "MISSION_COUNT"] == [len(expected)]
    wire = {m.seq: m for _, m in sent if m.get_type() == item_type}
    assert sorted(wire) == list(range(len(expected))), sorted(wire)
    got = [(m.command, m.frame, m.x, m.y, m.z) for _, m in sorted(wire.items())]
    for seq, (have, want) in enumerate(zip(got, expected)):
        assert have[:2] == want[:2] and abs(have[2] - want[2]) <= 1 and \
            abs(have[3] - want[3]) <= 1 and abs(have[4] - want[4]) < 1e-3, (seq, have, want)
    assert "MISSION_REQUEST_LIST" in kinds
    assert {m.seq for _, m in sent if m.get_type() == "MISSION_REQUEST_INT"} == \
        set(range(len(expected)))


def check_flight_commands(sent: list[tuple[int, Any]], answered: list[tuple[int, Any]],
                          expected: list[tuple[str, tuple[float, ...]]]) -> None:
    """The GCS's commands, message requests left out, are exactly ``expected`` ((MAV_CMD name,
    leading params), in order), each answered ACCEPTED; no MISSION_START or SET_MODE; the
    vehicle's mode went LOITER -> AUTO -> RTL; the last command came after the vehicle's
    "Mission complete"."""
    from companion.link.vehicle import Mode

    kinds = {m.get_type() for _, m in sent}
    assert "MISSION_START" not in kinds and "SET_MODE" not in kinds
    story = [(t, name, p) for t, name, p in commands(sent)
             if name not in MESSAGE_REQUESTS]
    got = [(name, p[:len(want)]) for (_, name, p), (_, want) in zip(story, expected)]
    assert len(story) == len(expected) and got == expected, story
    names = {name for name, _ in expected}
    results = [r for _, name, r in acks(answered) if name in names]
    assert results == [mavlink2.MAV_RESULT_ACCEPTED] * len(expected), results
    modes = [mode for _, mode in mode_changes(answered)]
    assert modes == [int(Mode.LOITER), int(Mode.AUTO), int(Mode.RTL)], modes
    t_complete = first_time(answered, "STATUSTEXT", lambda m: "Mission complete" in m.text)
    assert t_complete is not None and t_complete < story[-1][0]
