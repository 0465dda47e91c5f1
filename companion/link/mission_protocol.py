"""The MAVLink mission protocol, vehicle (server) side, as a deterministic state machine.

``handle(msg, now_us)`` and ``tick(now_us)`` return the messages to send; ``now_us`` is
simulation time. Implemented transactions (https://mavlink.io/en/services/mission.html):

- upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) ... <- MISSION_ITEM_INT or legacy MISSION_ITEM
  -> MISSION_ACK (sent again if the last item comes again: the client lost the ACK). Items are
  requested in order; a late/early item is answered by re-requesting the expected one; silence
  is answered by re-requesting every 250 ms, alternating with legacy MISSION_REQUEST until the
  client has answered (for clients that only know MISSION_REQUEST, e.g. older MAVProxy);
  1500 ms of silence cancel the upload (MISSION_ACK OPERATION_CANCELLED). After a legacy
  MISSION_ITEM the rest is requested with legacy MISSION_REQUEST.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT, then each MISSION_REQUEST_INT /
  MISSION_REQUEST is answered with MISSION_ITEM_INT / MISSION_ITEM; the client's MISSION_ACK ends
  it. MISSION_COUNT is re-sent every 250 ms until the first request, for 1500 ms.
- MISSION_CLEAR_ALL -> MISSION_ACK; MISSION_SET_CURRENT -> MISSION_CURRENT (from the vehicle).
- Only ``MAV_MISSION_TYPE_MISSION`` is stored. Fence and rally: downloads report 0 items, an
  upload of 0 items and a clear are accepted, a non-empty upload gets MAV_MISSION_UNSUPPORTED.

Numbering (docs/gcs.md): by default wire sequence numbers equal ``MissionItem.seq`` and item 0
is the first item to fly (MAVLink/PX4 convention; home is HOME_POSITION only). With
``home_item=True`` the server follows ArduPilot's convention instead, for GCSs that expect it
(MAVProxy, QGC WPL files): wire item 0 is home (ignored on upload, served from ``home()`` on
download) and wire item k is ``MissionItem`` k-1; DO_JUMP targets are shifted the same way.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol, Sequence

from companion import mission as mi
from companion.mission import MissionItem
from companion.link.wire import Message, Peer, deg_to_e7, e7_to_deg, mavlink2, statustext

M = mavlink2

ITEM_TIMEOUT_US = 250_000
PROTOCOL_TIMEOUT_US = 1_500_000
DEFAULT_MAX_ITEMS = 1000

#: commands whose x/y are a latitude/longitude that must be valid
POSITION_COMMANDS = frozenset({mi.NAV_WAYPOINT, mi.NAV_LOITER_UNLIM, mi.NAV_LOITER_TURNS,
                               mi.NAV_LOITER_TIME})
GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL: mi.FRAME_GLOBAL,
                 M.MAV_FRAME_GLOBAL_INT: mi.FRAME_GLOBAL,
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT: mi.FRAME_GLOBAL_RELATIVE_ALT,
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mi.FRAME_GLOBAL_RELATIVE_ALT}
#: frames accepted, and what they are stored as (the deprecated *_INT frames are normalised)
ACCEPTED_FRAMES = {**GLOBAL_FRAMES, M.MAV_FRAME_MISSION: mi.FRAME_MISSION}
INVALID_PARAM = (M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2,
                 M.MAV_MISSION_INVALID_PARAM3, M.MAV_MISSION_INVALID_PARAM4)

Validator = Callable[[Sequence[MissionItem]], list[str]]


class HomeLike(Protocol):
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


def _shift(item: MissionItem, offset: int) -> MissionItem:
    if offset == 0:
        return item
    target = item.param1 + offset if item.command == mi.DO_JUMP else item.param1
    return replace(item, seq=item.seq + offset, param1=target)


class MissionSink(Protocol):
    """What the mission server needs from the flight stack (part of ``VehicleControl``)."""

    def load_mission(self, items: list[MissionItem]) -> int:
        """Install a complete, checked mission; returns a MAV_MISSION_RESULT."""

    def set_current(self, seq: int) -> int:
        """Make item ``seq`` (in range) the current one; returns a MAV_RESULT."""


class ItemError(ValueError):
    """An uploaded item is refused; ``code`` is the MAV_MISSION_RESULT to answer with."""

    def __init__(self, code: int, text: str) -> None:
        super().__init__(text)
        self.code = code


def item_from_wire(msg: Message, count: int,
                   supported: dict[int, str] = mi.SUPPORTED_COMMANDS,
                   first_seq: int = 0) -> MissionItem:
    """Convert a MISSION_ITEM_INT or MISSION_ITEM into a MissionItem (degrees, metres).

    Raises :class:`ItemError` with the protocol's result code: UNSUPPORTED for an unknown
    command, UNSUPPORTED_FRAME, INVALID_PARAM5_X / PARAM6_Y for a NaN or out-of-range latitude /
    longitude, INVALID_PARAM7 for a non-finite altitude, INVALID_PARAMn for bad params 1-4.
    ``count`` is the wire count and ``first_seq`` the first wire item a DO_JUMP may target.
    The result keeps the wire numbering (seq, DO_JUMP target).
    """
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    where = f"item {msg.seq}"
    if msg.command not in supported:
        raise ItemError(M.MAV_MISSION_UNSUPPORTED, f"{where}: unsupported command {msg.command}")
    if msg.frame not in ACCEPTED_FRAMES:
        raise ItemError(M.MAV_MISSION_UNSUPPORTED_FRAME, f"{where}: unsupported frame {msg.frame}")
    frame = ACCEPTED_FRAMES[msg.frame]
    params = (msg.param1, msg.param2, msg.param3, msg.param4)
    for k, value in enumerate(params):
        if math.isinf(value):
            raise ItemError(INVALID_PARAM[k], f"{where}: param{k + 1} is infinite")
    x, y = (float(msg.x), float(msg.y))
    if msg.command in POSITION_COMMANDS or msg.frame in GLOBAL_FRAMES:
        if msg.command in POSITION_COMMANDS and msg.frame not in GLOBAL_FRAMES:
            raise ItemError(M.MAV_MISSION_UNSUPPORTED_FRAME,
                            f"{where}: position command in non-global frame {msg.frame}")
        if is_int:
            x, y = e7_to_deg(msg.x), e7_to_deg(msg.y)
        if msg.command in POSITION_COMMANDS:
            _check_position(where, x, y, msg.z)
    _check_command_params(where, msg.command, params, count, first_seq)
    return MissionItem(seq=msg.seq, command=msg.command, frame=frame, param1=msg.param1,
                       param2=msg.param2, param3=msg.param3, param4=msg.param4, x=x, y=y,
                       z=float(msg.z), current=0, autocontinue=int(msg.autocontinue))


def _check_position(where: str, lat: float, lon: float, alt: float) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM5_X, f"{where}: invalid latitude {lat}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM6_Y, f"{where}: invalid longitude {lon}")
    if not math.isfinite(alt):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM7, f"{where}: invalid altitude {alt}")


def _check_command_params(where: str, command: int, p: tuple, count: int,
                          first_seq: int = 0) -> None:
    """The per-command parameter checks the protocol itself makes (deeper ones: the validator)."""
    if command == mi.DO_JUMP:
        if not (math.isfinite(p[0]) and p[0] == int(p[0]) and first_seq <= p[0] < count):
            raise ItemError(M.MAV_MISSION_INVALID_PARAM1, f"{where}: DO_JUMP target {p[0]}")
        if not (math.isfinite(p[1]) and p[1] >= -1):
            raise ItemError(M.MAV_MISSION_INVALID_PARAM2, f"{where}: DO_JUMP repeat {p[1]}")
    elif command == mi.NAV_LOITER_TURNS and not (math.isfinite(p[0]) and p[0] > 0):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM1, f"{where}: LOITER_TURNS turns {p[0]}")
    elif command == mi.NAV_LOITER_TIME and not (math.isfinite(p[0]) and p[0] >= 0):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM1, f"{where}: LOITER_TIME time {p[0]}")
    elif command == mi.DO_CHANGE_SPEED and not math.isfinite(p[1]):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM2, f"{where}: DO_CHANGE_SPEED speed {p[1]}")


def item_to_wire(mav: mavlink2.MAVLink, item: MissionItem, peer: Peer, *, legacy: bool,
                 current: bool) -> Message:
    """MISSION_ITEM_INT (degE7) or, if ``legacy``, MISSION_ITEM (float degrees) for ``item``."""
    global_position = item.frame in GLOBAL_FRAMES
    args = (peer.system, peer.component, item.seq, item.frame, item.command, int(current),
            item.autocontinue, item.param1, item.param2, item.param3, item.param4)
    if legacy:
        x = item.x if math.isfinite(item.x) else 0.0
        y = item.y if math.isfinite(item.y) else 0.0
        return mav.mission_item_encode(*args, x, y, item.z, M.MAV_MISSION_TYPE_MISSION)
    if global_position:
        x, y = deg_to_e7(item.x), deg_to_e7(item.y)
    else:
        x = int(round(item.x)) if math.isfinite(item.x) else 0
        y = int(round(item.y)) if math.isfinite(item.y) else 0
    return mav.mission_item_int_encode(*args, x, y, item.z, M.MAV_MISSION_TYPE_MISSION)


@dataclass
class _Upload:
    peer: Peer
    count: int                # on the wire
    items: list[MissionItem] = field(default_factory=list)
    skipped: int = 0          # wire items not stored (ArduPilot's home item)
    last_activity_us: int = 0
    last_request_us: int = 0
    retries: int = 0
    legacy: bool = False      # the client answered with legacy MISSION_ITEM
    answered: bool = False    # the client has sent at least one item

    @property
    def next_seq(self) -> int:
        return len(self.items) + self.skipped


@dataclass
class _Download:
    peer: Peer
    count: int
    started_us: int
    last_count_us: int
    requested: bool = False
    last_activity_us: int = 0


class MissionServer:
    """Server side of the mission protocol for one vehicle (see module docstring).

    ``sink.load_mission(items) -> MAV_MISSION_RESULT`` installs an accepted mission in the
    flight stack and ``sink.set_current(seq)`` moves to an item (both are part of
    ``VehicleControl``); ``validate(items) -> list[str]`` (optional, e.g.
    ``companion.flight.mission_files.validate_mission``) is the flight stack's deeper check:
    any message refuses the upload with MAV_MISSION_INVALID and a STATUSTEXT naming it.
    ``current()`` returns the current item for the ``current`` flag of downloaded items.
    ``home_item`` selects ArduPilot's numbering (module docstring); ``home()`` then gives the
    home served as wire item 0.
    """

    def __init__(self, mav: mavlink2.MAVLink, sink: MissionSink, *,
                 validate: Validator | None = None, current: Callable[[], int] = lambda: 0,
                 max_items: int = DEFAULT_MAX_ITEMS,
                 supported: dict[int, str] = mi.SUPPORTED_COMMANDS,
                 home_item: bool = False,
                 home: Callable[[], "HomeLike | None"] = lambda: None) -> None:
        self.mav = mav
        self.sink = sink
        self.validate = validate
        self.current = current
        self.max_items = max_items
        self.supported = supported
        self.offset = 1 if home_item else 0
        self.home = home
        self.items: list[MissionItem] = []
        self.upload: _Upload | None = None
        self.download: _Download | None = None
        #: (peer, count, result) of the last finished upload, to answer a repeated last item
        self._last_upload: tuple[Peer, int, int] | None = None
        self.counters: Counter[str] = Counter()

    @property
    def count(self) -> int:
        """Number of stored mission items (not counting a home item)."""
        return len(self.items)

    @property
    def wire_count(self) -> int:
        return len(self.items) + self.offset

    def _from_wire(self, item: MissionItem) -> MissionItem:
        """Wire numbering -> stored numbering (shift seq and DO_JUMP target by the offset)."""
        return _shift(item, -self.offset)

    def _to_wire(self, item: MissionItem) -> MissionItem:
        return _shift(item, self.offset)

    def set_items(self, items: Sequence[MissionItem]) -> None:
        """Replace the stored mission without a transaction (e.g. restored from disk)."""
        self.items = [item.renumbered(k) for k, item in enumerate(items)]

    # -- dispatch ------------------------------------------------------------------------
    def handle(self, msg: Message, now_us: int) -> list[Message]:
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
        }.get(msg.get_type())
        if handler is None:
            return []
        return handler(msg, Peer.of(msg), now_us)

    def tick(self, now_us: int) -> list[Message]:
        """Protocol timeouts and retries, driven by simulation time."""
        up = self.upload
        if up is None and self.download is None:    # no transfer: nothing can time out
            return []
        out: list[Message] = []
        if up is not None:
            if now_us - up.last_activity_us >= PROTOCOL_TIMEOUT_US:
                self.upload = None
                self.counters["upload_timeouts"] += 1
                out.append(self._ack(up.peer, M.MAV_MISSION_OPERATION_CANCELLED))
                out += statustext(self.mav, M.MAV_SEVERITY_WARNING,
                                  f"Mission upload timed out at item {up.next_seq}")
            elif now_us - up.last_request_us >= ITEM_TIMEOUT_US:
                up.retries += 1
                self.counters["upload_retries"] += 1
                legacy = up.legacy or (not up.answered and up.retries % 2 == 1)
                out.append(self._request(up, now_us, legacy=legacy))
        down = self.download
        if down is not None:
            if now_us - max(down.last_activity_us, down.started_us) >= PROTOCOL_TIMEOUT_US:
                self.download = None
                self.counters["download_timeouts"] += 1
            elif not down.requested and now_us - down.last_count_us >= ITEM_TIMEOUT_US:
                down.last_count_us = now_us
                self.counters["download_retries"] += 1
                out.append(self.mav.mission_count_encode(down.peer.system, down.peer.component,
                                                         down.count, M.MAV_MISSION_TYPE_MISSION))
        return out

    # -- upload --------------------------------------------------------------------------
    def _on_count(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
            return [self._ack(peer, result, mission_type)]
        if self.upload is not None and self.upload.peer != peer:
            self.counters["upload_denied_busy"] += 1
            return [self._ack(peer, M.MAV_MISSION_DENIED)]
        self.upload = None
        if msg.count > self.max_items + self.offset:
            return [self._ack(peer, M.MAV_MISSION_NO_SPACE)]
        if msg.count <= self.offset:
            return self._install(peer, [])
        up = _Upload(peer, msg.count, last_activity_us=now_us)
        self.upload = up
        return [self._request(up, now_us, legacy=False)]

    def _request(self, up: _Upload, now_us: int, *, legacy: bool) -> Message:
        up.last_request_us = now_us
        encode = self.mav.mission_request_encode if legacy else self.mav.mission_request_int_encode
        return encode(up.peer.system, up.peer.component, up.next_seq, M.MAV_MISSION_TYPE_MISSION)

    def _on_item(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        up = self.upload
        if up is None or up.peer != peer:
            last = self._last_upload
            if up is None and last is not None and last[0] == peer and msg.seq == last[1] - 1:
                # the client did not get our MISSION_ACK and sent its last item again
                self.counters["acks_repeated"] += 1
                return [self._ack(peer, last[2])]
            self.counters["items_unexpected"] += 1
            return []
        if getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION) != M.MAV_MISSION_TYPE_MISSION:
            self.counters["items_wrong_type"] += 1
            return []
        if msg.seq >= up.count:
            self.upload = None
            return [self._ack(peer, M.MAV_MISSION_INVALID_SEQUENCE)] + statustext(
                self.mav, M.MAV_SEVERITY_WARNING,
                f"Mission item {msg.seq} beyond count {up.count}")
        up.answered = True
        up.legacy = msg.get_type() == "MISSION_ITEM"
        if msg.seq != up.next_seq:
            self.counters["items_out_of_order"] += 1
            up.last_activity_us = now_us
            return [self._request(up, now_us, legacy=up.legacy)]
        if msg.seq < self.offset:
            up.skipped += 1   # ArduPilot's home item: home is HOME_POSITION, not the upload
            up.last_activity_us = now_us
            return [self._request(up, now_us, legacy=up.legacy)]
        try:
            item = self._from_wire(item_from_wire(msg, up.count, self.supported, self.offset))
        except ItemError as err:
            self.upload = None
            self.counters["items_refused"] += 1
            return [self._ack(peer, err.code)] + statustext(
                self.mav, M.MAV_SEVERITY_WARNING, f"Mission refused: {err}")
        up.items.append(item)
        up.last_activity_us = now_us
        up.retries = 0
        if up.next_seq < up.count:
            return [self._request(up, now_us, legacy=up.legacy)]
        self.upload = None
        out = self._install(peer, up.items)
        self._last_upload = (peer, up.count, out[0].type)
        return out

    def _install(self, peer: Peer, items: list[MissionItem],
                 mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> list[Message]:
        """Validate and hand a complete mission to the flight stack; answer MISSION_ACK."""
        errors = self.validate(items) if (self.validate is not None and items) else []
        if errors:
            self.counters["missions_invalid"] += 1
            return [self._ack(peer, M.MAV_MISSION_INVALID, mission_type)] + statustext(
                self.mav, M.MAV_SEVERITY_WARNING, f"Mission refused: {errors[0]}")
        result = self.sink.load_mission(list(items))
        if result == M.MAV_MISSION_ACCEPTED:
            self.items = list(items)
            self.counters["missions_accepted"] += 1
        return [self._ack(peer, result, mission_type)]

    # -- download ------------------------------------------------------------------------
    def _on_request_list(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            return [self.mav.mission_count_encode(peer.system, peer.component, 0, mission_type)]
        self.download = (_Download(peer, self.wire_count, now_us, now_us,
                                   last_activity_us=now_us) if self.wire_count else None)
        return [self.mav.mission_count_encode(peer.system, peer.component, self.wire_count,
                                              M.MAV_MISSION_TYPE_MISSION)]

    def _on_request(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if mission_type != M.MAV_MISSION_TYPE_MISSION or msg.seq >= self.wire_count:
            self.counters["requests_invalid"] += 1
            return [self._ack(peer, M.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        down = self.download
        if down is not None and down.peer == peer:
            down.requested = True
            down.last_activity_us = now_us
        legacy = msg.get_type() == "MISSION_REQUEST"
        if msg.seq < self.offset:
            item = self._home_item()
        else:
            item = self._to_wire(self.items[msg.seq - self.offset])
        return [item_to_wire(self.mav, item, peer, legacy=legacy,
                             current=item.seq == self.current() + self.offset)]

    def _home_item(self) -> MissionItem:
        """ArduPilot's item 0: a waypoint at home, altitude AMSL (zeros if home is unknown)."""
        home = self.home()
        if home is None:
            return MissionItem(seq=0, command=mi.NAV_WAYPOINT, frame=mi.FRAME_GLOBAL, x=0.0,
                               y=0.0, z=0.0)
        return MissionItem(seq=0, command=mi.NAV_WAYPOINT, frame=mi.FRAME_GLOBAL,
                           x=home.lat_deg, y=home.lon_deg, z=home.alt_amsl_m)

    def _on_ack(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        if self.download is not None and self.download.peer == peer:
            self.download = None
        return []

    # -- clear, set current --------------------------------------------------------------
    def _on_clear_all(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if mission_type not in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            return [self._ack(peer, M.MAV_MISSION_ACCEPTED, mission_type)]
        if self.upload is not None:
            self.counters["upload_cancelled_by_clear"] += 1
            self.upload = None
        self.download = None
        return self._install(peer, [], mission_type)

    def set_current(self, wire_seq: int) -> int:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT with a wire sequence number: FAILED if
        it is not an item (ArduPilot numbering: the home item 0 means the first item)."""
        seq = max(wire_seq - self.offset, 0) if wire_seq >= 0 else -1
        if not 0 <= seq < self.count or wire_seq >= self.wire_count:
            self.counters["set_current_invalid"] += 1
            return M.MAV_RESULT_FAILED
        return self.sink.set_current(seq)

    def _on_set_current(self, msg: Message, peer: Peer, now_us: int) -> list[Message]:
        # on success the answer (MISSION_CURRENT) comes from the vehicle when the flight stack
        # reports the new current item
        result = self.set_current(msg.seq)
        if result == M.MAV_RESULT_FAILED:
            return statustext(self.mav, M.MAV_SEVERITY_WARNING,
                              f"Mission item {msg.seq} does not exist ({self.wire_count} items)")
        if result != M.MAV_RESULT_ACCEPTED:
            return statustext(self.mav, M.MAV_SEVERITY_WARNING,
                              f"Mission item {msg.seq} refused (result {result})")
        return []

    def _ack(self, peer: Peer, result: int,
             mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> Message:
        return self.mav.mission_ack_encode(peer.system, peer.component, result, mission_type)
