"""The MAVLink parameter protocol, vehicle side, over a typed registry of tunables.

PARAM_REQUEST_LIST -> every PARAM_VALUE; PARAM_REQUEST_READ (by name, or by index when
``param_index >= 0``) -> PARAM_VALUE; PARAM_SET -> PARAM_VALUE with the value now in force.
A set that is out of range, not finite, or not an integer for an INT32 parameter is refused:
the current value is echoed and a STATUSTEXT warning names the limit. Unknown names get a
STATUSTEXT and no PARAM_VALUE (as the protocol says).

Every parameter goes on the wire as MAV_PARAM_TYPE_REAL32, integer ones included (their values
are small integers, exact in a float). The clients disagree on how an INT32 rides in the float:
MAVSDK reinterprets the bytes for any autopilot but ArduPilot, pymavlink/MAVProxy cast the
number; a REAL32 reads the same in both. The registry still types each parameter and refuses a
non-integer for an integer one. MAVFTP (FILE_TRANSFER_PROTOCOL) is answered with a NAK so
MAVProxy falls back to PARAM_REQUEST_LIST.

Values are stored in the units the registry states (degrees where a GCS user expects them, as
in ``BANK_LIMIT_DEG``); ``Registry.si(name)`` gives SI/radians for the flight stack.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Callable, Iterable

from companion.flight.planner import SpeedConfig
from companion.link.wire import Message, Peer, mavlink2, statustext

M = mavlink2

REAL32 = M.MAV_PARAM_TYPE_REAL32
INT32 = M.MAV_PARAM_TYPE_INT32
WIRE_TYPE = REAL32  # see the module docstring
PARAM_ID_LEN = 16

#: MAVFTP opcodes/errors used to refuse a session (https://mavlink.io/en/services/ftp.html)
FTP_OPCODE_NAK = 129
FTP_ERR_FAIL = 1


@dataclass(frozen=True)
class Param:
    """A tunable: name (<= 16 chars), MAV_PARAM_TYPE, default, limits, units, description.

    ``to_si`` multiplies the stored value into SI units (pi/180 for degrees).
    """
    name: str
    type: int
    default: float
    min: float
    max: float
    units: str
    description: str
    to_si: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= PARAM_ID_LEN:
            raise ValueError(f"parameter name {self.name!r} must be 1..{PARAM_ID_LEN} characters")
        if self.type not in (REAL32, INT32):
            raise ValueError(f"parameter {self.name}: type must be REAL32 or INT32")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"parameter {self.name}: default {self.default} outside "
                             f"[{self.min}, {self.max}]")

    def check(self, value: float) -> str | None:
        """None if ``value`` is acceptable, else why not."""
        if not math.isfinite(value):
            return f"{self.name}: {value} is not a finite number"
        if self.type == INT32 and value != int(value):
            return f"{self.name}: {value} is not an integer"
        if not self.min <= value <= self.max:
            return f"{self.name}: {value:g} outside [{self.min:g}, {self.max:g}] {self.units}"
        return None


DEG = math.pi / 180.0
#: the airspeed envelope's defaults (the aircraft's: ``SpeedConfig``)
SPEED = SpeedConfig()


def default_params() -> list[Param]:
    """The tunables a user changes in flight (defaults for the Aerosonde, thesis ch. 11)."""
    return [
        Param("AIRSPEED_CRUISE", REAL32, 23.0, 15.0, 35.0, "m/s", "cruise airspeed"),
        Param("AIRSPEED_MIN", REAL32, SPEED.min_airspeed, 15.0, 30.0, "m/s",
              "lowest commanded airspeed (true at 1000 m; the same dynamic pressure elsewhere)"),
        Param("AIRSPEED_MAX", REAL32, SPEED.max_airspeed, 18.0, 50.0, "m/s",
              "highest commanded airspeed"),
        Param("BANK_LIMIT_DEG", REAL32, 30.0, 5.0, 45.0, "deg",
              "bank angle limit (sets the Dubins turn radius)", DEG),
        Param("PITCH_LIMIT_DEG", REAL32, 15.0, 5.0, 30.0, "deg", "pitch angle limit", DEG),
        Param("CLIMB_RATE_MAX", REAL32, 3.0, 0.5, 8.0, "m/s", "max climb/descent rate"),
        Param("WP_RADIUS", REAL32, 30.0, 5.0, 200.0, "m", "waypoint acceptance radius"),
        Param("LOITER_RADIUS", REAL32, 80.0, 30.0, 500.0, "m", "loiter and RTL circle radius"),
        Param("MPC_Q_AIRSPD", REAL32, 1.0, 0.0, 1e4, "1", "MPC weight multiplier: airspeed error"),
        Param("MPC_Q_ALT", REAL32, 1.0, 0.0, 1e4, "1", "MPC weight multiplier: altitude error"),
        Param("MPC_Q_ROLL", REAL32, 1.0, 0.0, 1e4, "1", "MPC weight multiplier: bank angle error"),
        Param("MPC_R_ELEV", REAL32, 1.0, 1e-4, 1e4, "1", "MPC weight multiplier: elevator move"),
        Param("MPC_R_AIL", REAL32, 1.0, 1e-4, 1e4, "1", "MPC weight multiplier: aileron move"),
        Param("MPC_R_RUD", REAL32, 1.0, 1e-4, 1e4, "1", "MPC weight multiplier: rudder move"),
        Param("MPC_R_THR", REAL32, 1.0, 1e-4, 1e4, "1", "MPC weight multiplier: throttle move"),
        Param("EST_TYPE", INT32, 0, 0, 1, "enum", "wind estimator: 0 MHE, 1 Kalman filter (switches the running one)"),
        Param("EST_HORIZON", INT32, 10, 2, 100, "steps", "MHE estimation horizon (restarts a running MHE)"),
        Param("FS_GCS_ACTION", INT32, 0, 0, 1, "enum",
              "on GCS heartbeat loss: 0 continue mission, 1 RTL (docs/robustness.md)"),
        Param("FS_GCS_TIMEOUT", REAL32, 20.0, 1.0, 600.0, "s",
              "GCS heartbeat loss timeout (simulation time)"),
    ]


ChangeCallback = Callable[[str, float], None]


def parse_assignments(items: list[str]) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` (command-line ``--set``) -> {NAME: value}; ValueError naming a
    bad item. The names are not checked here (the caller knows which it takes)."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: expected PARAM=VALUE with a number") from None
    return out


def acceptable(values: dict[str, float], names, what: str = "a known parameter"
               ) -> tuple[dict[str, float], dict[str, str]]:
    """Those of ``values`` named in ``names`` (each ``what``) that a GCS could set (in their
    parameter's range), and the others with the reason each is refused: checked before a value
    is used outside the registry (explicit laws built for stored or ``--set`` weights)."""
    registry, names = Registry(), set(names)
    kept: dict[str, float] = {}
    refused: dict[str, str] = {}
    for name, value in values.items():
        error = (f"not {what} (one of {', '.join(sorted(names))})" if name not in names
                 else registry.set(name, value))
        if error is None:
            kept[name] = value
        else:
            refused[name] = error
    return kept, refused


#: the wind estimators by EST_TYPE value (``companion.core.Core`` switches them)
EST_TYPES = ("mhe", "kf")


class Registry:
    """Typed parameter values in a fixed order (the PARAM_VALUE index)."""

    def __init__(self, params: Iterable[Param] | None = None) -> None:
        self.params: list[Param] = list(default_params() if params is None else params)
        self._index = {p.name: k for k, p in enumerate(self.params)}
        if len(self._index) != len(self.params):
            raise ValueError("duplicate parameter names")
        self.values = {p.name: float(p.default) for p in self.params}
        self._callbacks: list[ChangeCallback] = []

    def __len__(self) -> int:
        return len(self.params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        return self._index[name]

    def get(self, name: str) -> float:
        return self.values[name]

    def si(self, name: str) -> float:
        """The value in SI units (radians for ``*_DEG``)."""
        return self.values[name] * self.params[self._index[name]].to_si

    def non_defaults(self) -> dict[str, float]:
        """{name: value} of the parameters set away from their defaults (what a vehicle
        store keeps)."""
        return {p.name: self.values[p.name] for p in self.params
                if self.values[p.name] != p.default}

    def on_change(self, callback: ChangeCallback) -> None:
        """Call ``callback(name, value)`` (registry units) after every accepted change."""
        self._callbacks.append(callback)

    def set(self, name: str, value: float) -> str | None:
        """Set ``name``; returns None on success or the reason it was refused."""
        param = self.params[self._index[name]]
        error = param.check(value)
        if error is not None:
            return error
        value = float(int(value)) if param.type == INT32 else float(value)
        if value != self.values[name]:
            self.values[name] = value
            for callback in self._callbacks:
                callback(name, value)
        return None


def _param_id(msg: Message) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class ParamServer:
    """Deterministic parameter-protocol state machine (``handle(msg, now_us)``)."""

    def __init__(self, mav: mavlink2.MAVLink, registry: Registry | None = None) -> None:
        self.mav = mav
        self.registry = registry if registry is not None else Registry()
        self.counters: Counter[str] = Counter()

    def handle(self, msg: Message, now_us: int) -> list[Message]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.value(p.name) for p in self.registry.params]
        if kind == "PARAM_REQUEST_READ":
            return self._on_read(msg)
        if kind == "PARAM_SET":
            return self._on_set(msg)
        if kind == "FILE_TRANSFER_PROTOCOL":
            return self._on_ftp(msg)
        return []

    def value(self, name: str) -> Message:
        """PARAM_VALUE for ``name`` (its current value, count and index; always REAL32)."""
        return self.mav.param_value_encode(name.encode("ascii"), self.registry.get(name),
                                           WIRE_TYPE, len(self.registry),
                                           self.registry.index(name))

    def _on_read(self, msg: Message) -> list[Message]:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.registry):
                self.counters["read_bad_index"] += 1
                return []
            return [self.value(self.registry.params[msg.param_index].name)]
        name = _param_id(msg)
        if name not in self.registry:
            self.counters["read_unknown"] += 1
            return []
        return [self.value(name)]

    def _on_set(self, msg: Message) -> list[Message]:
        name = _param_id(msg)
        if name not in self.registry:
            self.counters["set_unknown"] += 1
            return statustext(self.mav, M.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
        error = self.registry.set(name, float(msg.param_value))
        if error is not None:
            self.counters["set_refused"] += 1
            return [self.value(name)] + statustext(self.mav, M.MAV_SEVERITY_WARNING,
                                                   f"Refused {error}")
        self.counters["set_accepted"] += 1
        return [self.value(name)]

    def _on_ftp(self, msg: Message) -> list[Message]:
        """NAK every MAVFTP request (no file server): MAVProxy then uses the param protocol."""
        request = bytes(msg.payload)
        seq = int.from_bytes(request[0:2], "little")
        session, opcode = request[2], request[3]
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        reply[2] = session
        reply[3] = FTP_OPCODE_NAK
        reply[4] = 1            # size of data
        reply[5] = opcode       # req_opcode
        reply[12] = FTP_ERR_FAIL
        peer = Peer.of(msg)
        self.counters["ftp_nak"] += 1
        return [self.mav.file_transfer_protocol_encode(0, peer.system, peer.component,
                                                       list(reply))]
