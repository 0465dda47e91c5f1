"""The vehicle towards ground stations: one deterministic state machine over all GCS protocols.

:class:`GcsLink` dispatches every decoded inbound message to the vehicle, mission, parameter and
command state machines and collects what they answer; ``tick(now_us)`` adds the periodic streams
and protocol retries. Both take SIMULATION time and return unpacked messages in a deterministic
order; :meth:`GcsLink.encode` packs them (advancing the MAVLink sequence number), so replaying the
same inbound messages at the same times reproduces the outbound bytes exactly.
"""
from __future__ import annotations

from collections import Counter
from typing import Callable, Iterable

from companion.link.commands import CommandServer, InMemoryVehicleControl, VehicleControl
from companion.link.mission_protocol import MissionServer, Validator
from companion.link.params import ParamServer, Registry
from companion.link.signing import is_signed, requires_signature, setup_signing
from companion.link.vehicle import DEFAULT_RATES_HZ, Mode, Vehicle, mode_from_request
from companion.link.wire import (Message, Peer, addressed_to, make_mav, mavlink2, pack,
                                 statustext)

M = mavlink2

MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                              "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                              "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"})
PARAM_MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                            "FILE_TRANSFER_PROTOCOL"})
COMMAND_MESSAGES = frozenset({"COMMAND_LONG", "COMMAND_INT"})


class GcsLink:
    """All GCS-facing protocols of the vehicle (system 1, component 1 by default).

    ``make_control(vehicle)`` builds the flight stack's ``VehicleControl`` (it reports state
    back to the :class:`Vehicle` it is given); by default an :class:`InMemoryVehicleControl`.
    ``validate`` is the flight stack's mission validator (``validate(items) -> list[str]``),
    injected so this package does not import the flight stack. ``home_item=True`` numbers the
    mission as ArduPilot does (wire item 0 is home), for MAVProxy and WPL-file workflows; the
    default is the MAVLink/PX4 numbering MAVSDK uses (docs/gcs.md). ``rates_hz`` overrides
    the stream rates (message id -> Hz of sim time; 0 turns a stream off), e.g. lower rates for
    a run at 100x real time, where the default streams cost about 1 ms of wall time per
    simulated second (``benchmarks/gcs_link.py``).

    ``signing_key`` (32 bytes, ``companion.link.signing``): sign everything sent, and obey
    messages that command or change the vehicle only when correctly signed. The others are
    refused and counted (``counters["unsigned_refused"]``, per type in ``refused_unsigned``):
    COMMAND_LONG/INT get COMMAND_ACK(DENIED), mission writes MISSION_ACK(DENIED), and a
    STATUSTEXT (at most one a second of sim time) names the message type and sender, never
    the key. Only signed GCS HEARTBEATs count for GCS-loss detection. Signed output carries a
    wall-clock timestamp, so it is not byte-reproducible as unsigned output is.
    """

    def __init__(self, make_control: Callable[[Vehicle], VehicleControl] = InMemoryVehicleControl,
                 *, validate: Validator | None = None, registry: Registry | None = None,
                 mode: Mode = Mode.LOITER, mav: mavlink2.MAVLink | None = None,
                 home_item: bool = False, rates_hz: dict[int, float] | None = None,
                 signing_key: bytes | None = None, signing_link_id: int = 0) -> None:
        self.mav = mav if mav is not None else make_mav()
        self.signed_only = signing_key is not None
        if signing_key is not None:
            setup_signing(self.mav, signing_key, sign_outgoing=True, link_id=signing_link_id)
        self.refused_unsigned: Counter[str] = Counter()
        self._refusal_text_us: int | None = None
        rates = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self.vehicle = Vehicle(self.mav, mode=mode, rates_hz=rates,
                               mission_seq_offset=int(home_item))
        control = make_control(self.vehicle)
        self.control = control
        self.missions = MissionServer(self.mav, control, validate=validate,
                                      current=lambda: self.vehicle.mission_seq,
                                      home_item=home_item, home=lambda: self.vehicle.home)
        self.params = ParamServer(self.mav, registry)
        self.commands = CommandServer(self.mav, self.vehicle, control, self.missions)
        self.counters: Counter[str] = Counter()
        #: last HEARTBEAT time (sim us) per GCS peer, for GCS-loss detection by the flight stack
        self.gcs_heartbeats: dict[Peer, int] = {}

    def handle(self, msg: Message, now_us: int) -> list[Message]:
        """Answer one decoded inbound message received at simulation time ``now_us``.

        A handler that raises is a bug, but a malformed message must never stop the vehicle:
        the exception is counted in ``counters["handler_errors"]`` (tests assert it stays 0),
        a STATUSTEXT reports it, and the message is dropped.
        """
        try:
            return self._dispatch(msg, now_us)
        except Exception as err:  # noqa: BLE001 - see docstring
            self.counters["handler_errors"] += 1
            return statustext(self.mav, M.MAV_SEVERITY_ERROR,
                              f"Dropped {msg.get_type()}: {type(err).__name__}")

    def _dispatch(self, msg: Message, now_us: int) -> list[Message]:
        kind = msg.get_type()
        self.counters["in"] += 1
        if self.signed_only and not is_signed(msg):
            if requires_signature(msg) and addressed_to(msg, self.mav.srcSystem,
                                                        self.mav.srcComponent):
                return self._refuse_unsigned(msg, now_us)
            if kind == "HEARTBEAT":
                self.counters["unsigned_heartbeats"] += 1
                return self.vehicle.drain(now_us)
        if kind == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                self.gcs_heartbeats[Peer.of(msg)] = now_us
            return self.vehicle.drain(now_us)
        if kind == "BAD_DATA":
            self.counters["bad_data"] += 1
            return []
        if kind in COMMAND_MESSAGES:
            out = self.commands.handle(msg, now_us)
        elif not addressed_to(msg, self.mav.srcSystem, self.mav.srcComponent):
            self.counters["not_for_us"] += 1
            return []
        elif kind in MISSION_MESSAGES:
            out = self.missions.handle(msg, now_us)
        elif kind in PARAM_MESSAGES:
            out = self.params.handle(msg, now_us)
        elif kind == "SET_MODE":
            out = self._on_set_mode(msg)
        else:
            self.counters["ignored"] += 1
            out = []
        return out + self.vehicle.drain(now_us)

    def tick(self, now_us: int) -> list[Message]:
        """Periodic streams and protocol timeouts/retries due at simulation time ``now_us``."""
        return self.missions.tick(now_us) + self.vehicle.tick(now_us)

    def encode(self, msgs: Iterable[Message]) -> list[bytes]:
        """Pack messages in order with the vehicle's identity and sequence numbers."""
        return [pack(self.mav, msg) for msg in msgs]

    def last_gcs_heartbeat_us(self) -> int | None:
        return max(self.gcs_heartbeats.values(), default=None)

    def _refuse_unsigned(self, msg: Message, now_us: int) -> list[Message]:
        """Refuse an unsigned/wrongly signed commanding message (see the class docstring)."""
        kind = msg.get_type()
        self.counters["unsigned_refused"] += 1
        self.refused_unsigned[kind] += 1
        sender = Peer.of(msg)
        out: list[Message] = []
        if kind in COMMAND_MESSAGES:
            out.append(self.mav.command_ack_encode(msg.command, M.MAV_RESULT_DENIED, 0, 0,
                                                   sender.system, sender.component))
        elif kind in MISSION_MESSAGES:
            out.append(self.mav.mission_ack_encode(sender.system, sender.component,
                                                   M.MAV_MISSION_DENIED,
                                                   getattr(msg, "mission_type", 0)))
        if self._refusal_text_us is None or now_us - self._refusal_text_us >= 1_000_000:
            self._refusal_text_us = now_us
            out += statustext(self.mav, M.MAV_SEVERITY_WARNING,
                              f"Refused unsigned {kind} from {sender.system}/{sender.component}")
        return out + self.vehicle.drain(now_us)

    def _on_set_mode(self, msg: Message) -> list[Message]:
        """Legacy SET_MODE (no acknowledgement in the protocol; the HEARTBEAT shows the result)."""
        mode = mode_from_request(msg.custom_mode)
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode is None:
            self.counters["set_mode_refused"] += 1
            return []
        self.control.set_mode(mode)
        return [self.vehicle.message(M.MAVLINK_MSG_ID_HEARTBEAT, 0)]
