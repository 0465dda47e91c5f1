"""A small pymavlink ground station: what ``mpflight fly`` (and the tests) use to fly a mission.

It talks to the companion exactly as any GCS does: system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER),
MAVLink 2 over UDP, the standard mission protocol (MISSION_COUNT -> MISSION_REQUEST_INT /
MISSION_REQUEST -> MISSION_ITEM_INT -> MISSION_ACK), COMMAND_LONG with COMMAND_ACK, HEARTBEAT
at 1 Hz of wall time. It binds its own loopback port first (``address``) so the companion can be
told where to send. Every received message is kept in ``seen`` (type -> count) and reached items
in ``reached``; ``poll`` feeds the callbacks. Timeouts are wall-clock seconds.
With ``signing_key`` (32 bytes, ``companion.link.signing.load_key``) every message it sends is
MAVLink 2 signed on link ``signing_link_id``; what it receives is not verified.
"""
from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import contract.mavlink as contract
from pymavlink.dialects.v20 import common as mavlink2

from companion.mission import Mission, MissionItem

GCS_SYSTEM = 255
#: wall seconds without an answer before the upload re-sends its last message
UPLOAD_RESEND_S = 0.5
GCS_COMPONENT = 190
#: the socket's receive buffer, bytes: at 60x lockstep the vehicle's telemetry comes at about 1500
#: datagrams a wall second, and the kernel's default buffer (about 200 small datagrams) would
#: drop some while the process that polls stalls for 0.1 s on a loaded machine (the kernel caps
#: it at net.core.rmem_max)
RECEIVE_BUFFER_BYTES = 4 << 20


class GcsError(RuntimeError):
    """The vehicle did not answer as the protocol says (names the step)."""


@dataclass
class GcsClient:
    """A UDP ground station bound to ``bind`` talking to the vehicle at ``vehicle`` (host, port)."""
    vehicle: tuple[str, int] | None = None
    bind: tuple[str, int] = (contract.LOOPBACK, 0)
    reached: list[int] = field(default_factory=list)
    seen: dict[str, int] = field(default_factory=dict)
    mission_state: int = 0
    last_time_ms: int = 0
    signing_key: bytes | None = field(default=None, repr=False)
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sock.bind(self.bind)
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.mav.robust_parsing = True
        if self.signing_key is not None:
            from companion.link.signing import setup_signing
            setup_signing(self.mav, self.signing_key, sign_outgoing=True,
                          link_id=self.signing_link_id)
        self._last_heartbeat = 0.0
        self.statustexts: list[str] = []

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()

    # -- transport -----------------------------------------------------------------------
    def send(self, msg: mavlink2.MAVLink_message) -> None:
        if self.vehicle is None:
            raise GcsError("no vehicle address yet")
        self.sock.sendto(msg.pack(self.mav), self.vehicle)
        self.mav.seq = (self.mav.seq + 1) % 256

    def poll(self, timeout_s: float = 0.0) -> list[mavlink2.MAVLink_message]:
        """Messages from the vehicle (system 1) that arrive within ``timeout_s``; sends the
        1 Hz GCS HEARTBEAT on the way."""
        now = time.monotonic()
        if self.vehicle is not None and now - self._last_heartbeat >= 1.0:
            self._last_heartbeat = now
            self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS,
                                                mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        ready, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        out: list[mavlink2.MAVLink_message] = []
        while ready:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                continue
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - garbage on a test port is not our problem
                continue
            for m in msgs:
                if m.get_type() in ("BAD_DATA",) or m.get_srcSystem() != contract.SYSTEM_ID:
                    continue
                if self.vehicle is None:
                    self.vehicle = addr
                self._note(m)
                out.append(m)
        return out

    def _note(self, m: mavlink2.MAVLink_message) -> None:
        kind = m.get_type()
        self.seen[kind] = self.seen.get(kind, 0) + 1
        if kind == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        elif kind == "MISSION_CURRENT":
            self.mission_state = m.mission_state
        elif kind == "STATUSTEXT":
            self.statustexts.append(m.text)
        elif kind == "GLOBAL_POSITION_INT":
            self.last_time_ms = m.time_boot_ms

    def wait_for(self, kind: str | Iterable[str], timeout_s: float,
                 match: Callable[[mavlink2.MAVLink_message], bool] = lambda m: True):
        """The first message of type ``kind`` matching ``match`` within ``timeout_s``, or None."""
        kinds = {kind} if isinstance(kind, str) else set(kind)
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            for m in self.poll(min(left, 0.2)):
                if m.get_type() in kinds and match(m):
                    return m

    # -- protocols -----------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> int:
        """COMMAND_LONG to the vehicle; returns the COMMAND_ACK result (raises GcsError if none)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.send(self.mav.command_long_encode(contract.SYSTEM_ID, contract.COMP_AUTOPILOT,
                                                   command, attempt, *p))
            ack = self.wait_for("COMMAND_ACK", timeout_s / retries, lambda m: m.command == command)
            if ack is not None:
                return ack.result
        raise GcsError(f"no COMMAND_ACK for command {command}")

    def upload(self, items: list[MissionItem], timeout_s: float = 10.0) -> int:
        """Upload ``items`` (seq from 0) with the mission protocol; returns the MISSION_ACK type."""
        m = self.mav
        last = m.mission_count_encode(contract.SYSTEM_ID, contract.COMP_AUTOPILOT, len(items),
                                      mavlink2.MAV_MISSION_TYPE_MISSION)
        self.send(last)
        deadline = time.monotonic() + timeout_s
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            for msg in self.poll(0.2):
                kind = msg.get_type()
                if kind == "MISSION_ACK":
                    return msg.type
                if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.seq < len(items):
                    last = self._item_message(items[msg.seq], kind == "MISSION_REQUEST_INT")
                    self.send(last)
                    quiet_since = time.monotonic()
            if time.monotonic() - quiet_since > UPLOAD_RESEND_S:
                # a lost datagram on a lossy link (the vehicle's own retries run on sim time,
                # which may stand still before the start): send the last message again
                self.send(last)
                quiet_since = time.monotonic()
        raise GcsError("mission upload: no MISSION_ACK")

    def _item_message(self, it: MissionItem, as_int: bool) -> mavlink2.MAVLink_message:
        args = (contract.SYSTEM_ID, contract.COMP_AUTOPILOT, it.seq, it.frame, it.command,
                it.current, it.autocontinue, it.param1, it.param2, it.param3, it.param4)
        x = 0.0 if math.isnan(it.x) else it.x
        y = 0.0 if math.isnan(it.y) else it.y
        if as_int:
            return self.mav.mission_item_int_encode(*args, int(round(x * 1e7)), int(round(y * 1e7)),
                                                    it.z, mavlink2.MAV_MISSION_TYPE_MISSION)
        return self.mav.mission_item_encode(*args, x, y, it.z, mavlink2.MAV_MISSION_TYPE_MISSION)

    def fly_mission(self, mission: Mission, timeout_s: float = 10.0) -> None:
        """Set home, upload, arm, start: the sequence ``mpflight fly`` performs."""
        result = self.command(mavlink2.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, mission.home_lat,
                              mission.home_lon, mission.home_alt, timeout_s=8.0, retries=8)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise GcsError(f"DO_SET_HOME refused (result {result})")
        ack = self.upload(list(mission.items), timeout_s)
        if ack != mavlink2.MAV_MISSION_ACCEPTED:
            raise GcsError(f"mission upload refused (MISSION_ACK {ack}): {self.statustexts[-1:]}")
        for what, cmd, params in (("arm", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
                                  ("start", mavlink2.MAV_CMD_MISSION_START, (0, 0))):
            result = self.command(cmd, *params, timeout_s=8.0, retries=8)   # lossy links
            if result != mavlink2.MAV_RESULT_ACCEPTED:
                raise GcsError(f"{what} refused (result {result})")
