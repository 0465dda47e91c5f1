"""The bridge's MAVLink 2 link: one non-blocking UDP socket, pymavlink for encoding and parsing.

The bridge sends from two component ids of system 1 (``contract.mavlink``): sensors (200) and
truth (201), each with its own sequence counter. Every datagram received is parsed on its own
(a fresh parser per datagram, so a truncated frame cannot swallow the next datagram); bytes that
are not a valid MAVLink frame (bad CRC, bad magic, truncated) count as ``malformed``, frames with
an id this dialect does not know count as ``unknown``; both are dropped, never raised.

Speed (the lockstep loop exchanges one datagram each way per physics frame): messages are framed
by :func:`encode`, which gives exactly the bytes of pymavlink's ``msg.pack(mav)`` (its message
classes' payload layout and CRC extra, fastcrc's MCRF4XX CRC: ``contract.framing``'s codec, the
companion's too) without pymavlink's per-call header object and buffer copies, about 5x faster. A datagram that is one HIL_ACTUATOR_CONTROLS
frame (every lockstep answer) is CRC-checked and unpacked with the message's struct
(:func:`decode_actuator_controls`, a quarter of pymavlink's decode); any other datagram of plain
MAVLink 2 frames is cut by length and decoded frame by frame by the lean decoder of
:func:`contract.framing.decode_plain_v2` (the companion's path: the same message objects as
pymavlink's ``decode``, proven in tests/test_framing.py); anything else goes through pymavlink's
byte parser.
"""
from __future__ import annotations

import operator
import select
import socket
from dataclasses import dataclass, fields
from typing import Callable, NamedTuple

import contract.mavlink as contract  # sets MAVLINK20 before pymavlink is imported
from contract.framing import codec, decode_plain_v2
from contract.mavlink import parse_address  # noqa: F401  (re-exported for the bridge CLI)
from contract.wait import wait_readable
from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["LinkCounters", "MavlinkLink", "parse_address", "mavlink2", "encode", "encode_values",
           "ActuatorControls", "decode_actuator_controls"]


def _payload_values(cls: type) -> Callable[[mavlink2.MAVLink_message], tuple] | None:
    """A function giving the payload values of a ``cls`` message in wire order, arrays
    flattened (the arguments of ``cls.unpacker.pack`` in pymavlink's ``pack``); None for a
    message with a char field (pymavlink packs those from private attributes: left to it)."""
    if "char" in cls.fieldtypes:
        return None
    get = operator.attrgetter(*cls.ordered_fieldnames)
    lengths = cls.array_lengths
    if not any(lengths):
        return get if len(lengths) > 1 else (lambda m: (get(m),))

    def values(m: mavlink2.MAVLink_message) -> tuple:
        out: list = []
        for n, v in zip(lengths, get(m)):
            if n:
                out.extend(v[:n])
            else:
                out.append(v)
        return tuple(out)
    return values


_VALUES: dict[type, Callable | None] = {}


def encode(msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink) -> bytes:
    """The MAVLink 2 frame of ``msg`` from ``mav``'s system, component and sequence number,
    which it then advances (as ``MAVLink.send`` does; each component counts its own frames):
    byte for byte ``msg.pack(mav)`` (payload trailing zeros stripped, CRC-16/MCRF4XX over header
    and payload plus the message's CRC extra). Signed links and char fields are left to
    pymavlink."""
    cls = type(msg)
    try:
        values = _VALUES[cls]
    except KeyError:
        values = _VALUES[cls] = _payload_values(cls)
    if values is None or mav.signing.sign_outgoing:
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return data
    return encode_values(cls, mav, *values(msg))


def encode_values(cls: type, mav: mavlink2.MAVLink, *values) -> bytes:
    """The MAVLink 2 frame of a ``cls`` message whose payload values are ``values`` in wire
    order, arrays flattened (``cls.ordered_fieldnames``; for HIL_SENSOR, ATTITUDE and
    HIL_STATE_QUATERNION that is the constructor's order): :func:`encode` without building the
    message object (``contract.framing.PlainV2Codec.frame``). Unsigned ``mav`` only."""
    return codec(cls.id).frame(mav, cls.unpacker.pack(*values))


_ACTUATORS = mavlink2.MAVLink_hil_actuator_controls_message
_ACTUATORS_ID = bytes((_ACTUATORS.id & 0xFF, (_ACTUATORS.id >> 8) & 0xFF, _ACTUATORS.id >> 16))
_ACTUATORS_CODEC = codec(_ACTUATORS.id)
_new_tuple = tuple.__new__     # a named tuple without its __new__'s argument handling


class ActuatorControls(NamedTuple):
    """A HIL_ACTUATOR_CONTROLS as :func:`decode_actuator_controls` gives it: the fields of
    pymavlink's message, with its values, and its ``get_type``."""
    time_usec: int
    controls: list[float]
    mode: int
    flags: int

    @staticmethod
    def get_type() -> str:
        return "HIL_ACTUATOR_CONTROLS"


def decode_actuator_controls(data: bytes) -> ActuatorControls | None:
    """The HIL_ACTUATOR_CONTROLS in ``data`` if ``data`` is exactly one plain (unsigned)
    MAVLink 2 frame of it whose CRC checks, as every lockstep answer is; else None (anything
    else goes to pymavlink). The payload is read as pymavlink's decode reads it
    (``contract.framing.PlainV2Codec.unpack``: wire order time_usec, flags, controls[16],
    mode)."""
    if (len(data) < 12 or data[0] != mavlink2.PROTOCOL_MARKER_V2 or data[2]
            or data[1] + 12 != len(data) or data[7:10] != _ACTUATORS_ID):
        return None
    v = _ACTUATORS_CODEC.unpack(data)
    return None if v is None else _new_tuple(ActuatorControls, (v[0], list(v[2:18]), v[18], v[1]))


@dataclass
class LinkCounters:
    """What the link saw; reported at exit and (capped to 16 bits) in SYS_STATUS."""
    tx_messages: int = 0      # messages sent (re-sends included)
    tx_errors: int = 0        # sendto failures (e.g. nobody listening: ICMP port unreachable)
    rx_datagrams: int = 0
    rx_messages: int = 0      # valid, known messages
    malformed: int = 0        # bad CRC, bad framing, truncated frames
    unknown: int = 0          # valid framing, message id not in the dialect

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class MavlinkLink:
    """UDP endpoint bound to ``bind`` that sends to ``target``.

    If ``target`` is None the link answers whoever spoke to it last (nothing is sent before).
    """

    def __init__(self, bind: tuple[str, int], target: tuple[str, int] | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)
        self.target = target
        self.counters = LinkCounters()
        self.sensors = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_SENSORS)
        self.truth = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_TRUTH)
        self._decoder = mavlink2.MAVLink(None)   # decodes whole frames (keeps no stream state)
        self._queued: list[bytes] = []

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port), useful after binding port 0."""
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()

    def queue(self, msg: mavlink2.MAVLink_message, truth: bool = False) -> bytes:
        """Encode ``msg`` from the sensors (or truth) component and queue it for :meth:`flush`;
        returns its bytes."""
        data = encode(msg, self.truth if truth else self.sensors)
        self._queued.append(data)
        return data

    def queue_values(self, cls: type, *values, truth: bool = False) -> bytes:
        """:meth:`queue` for a ``cls`` message given by its payload values in wire order
        (:func:`encode_values`)."""
        return self.queuer(cls, truth)(*values)

    def queuer(self, cls: type, truth: bool = False) -> Callable[..., bytes]:
        """:meth:`queue_values` for ``cls`` from the sensors (or truth) component with the
        look-ups done once: a function of the payload values that frames them, queues the frame
        and returns its bytes (the frame loop's per-message call)."""
        frame, pack = codec(cls.id).frame, cls.unpacker.pack
        mav, queued = (self.truth if truth else self.sensors), self._queued

        def queue(*values) -> bytes:
            data = frame(mav, pack(*values))
            queued.append(data)
            return data
        return queue

    def flush(self) -> None:
        """Send everything queued as one datagram (one frame's messages travel together)."""
        if self._queued and self.target is not None:
            self.send_raw(b"".join(self._queued))
            self.counters.tx_messages += len(self._queued) - 1
        self._queued.clear()

    def send_raw(self, data: bytes) -> None:
        """Send already encoded bytes (a re-sent frame keeps its sequence number)."""
        if self.target is None:
            return
        try:
            self.sock.sendto(data, self.target)
            self.counters.tx_messages += 1
        except OSError:
            self.counters.tx_errors += 1

    def receive(self, timeout_s: float = 0.0, spin_s: float = 0.0
                ) -> list[mavlink2.MAVLink_message]:
        """The valid, known messages of the next datagram that arrives within ``timeout_s``
        (0: only one already queued); [] if none came (or it held none). A lockstep answer
        (one HIL_ACTUATOR_CONTROLS frame) comes back as an :class:`ActuatorControls`, any
        other message as pymavlink's. The first ``spin_s``
        of the wait spins (:func:`contract.wait.wait_readable`: lockstep)."""
        if timeout_s > 0.0 and not wait_readable(self._poll, timeout_s, spin_s):
            return []
        data = self._recv()
        return [] if data is None else self.decode(data)

    def decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """The valid, known messages of one received datagram, counted as :meth:`receive`
        counts them (a lockstep answer as an :class:`ActuatorControls`)."""
        self.counters.rx_datagrams += 1
        command = decode_actuator_controls(data)
        if command is not None:
            self.counters.rx_messages += 1
            return [command]
        msgs = decode_plain_v2(self._decoder, data)
        return self._parse(data) if msgs is None else self._keep_valid(msgs)

    def _recv(self) -> bytes | None:
        """One queued datagram, or None (nothing queued, or an ICMP error). Until the link has a
        target its first sender becomes it; after that the sender is not asked for (``recv``:
        turning the address into a string cost more than the rest of the call)."""
        try:
            if self.target is not None:
                return self.sock.recv(65535)
            data, self.target = self.sock.recvfrom(65535)
            return data
        except BlockingIOError:
            return None
        except OSError:  # ICMP errors surface here on Linux: not a message, not fatal
            self.counters.tx_errors += 1
            return None

    def _parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corruptions despite robust_parsing
            self.counters.malformed += 1
            return []
        if parser.buf_len() > 0:  # a truncated frame left over
            self.counters.malformed += 1
        return self._keep_valid(msgs)

    def _keep_valid(self, msgs: list[mavlink2.MAVLink_message]) -> list[mavlink2.MAVLink_message]:
        """The valid, known messages; the others counted (``unknown``, ``malformed``)."""
        good = []
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_unknown):
                self.counters.unknown += 1
            elif isinstance(m, mavlink2.MAVLink_bad_data):
                self.counters.malformed += 1
            else:
                good.append(m)
        self.counters.rx_messages += len(good)
        return good
