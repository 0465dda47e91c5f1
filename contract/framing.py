"""Cutting a UDP datagram into MAVLink 2 frames and decoding them: the one fast path both sides use.

A datagram from the bridge or a GCS is almost always nothing but whole, unsigned MAVLink 2
frames. Such a datagram is cut by the frames' length bytes and each frame decoded on its own,
skipping the byte parser's per-byte bookkeeping. A frame of a known message id is decoded by
:class:`PlainV2Codec`: the CRC checked with fastcrc (:func:`frame_crc`'s checksum), the payload
unpacked by the pymavlink message class's own ``unpacker`` (zero-extended when a MAVLink 2
sender truncated it), and the message object filled in without pymavlink's generic
``MAVLink.decode`` (which builds lists, slices and checks per call); the object is the one
``MAVLink.decode`` makes: same class, fields, header, ``msgbuf``, payload and CRC
(``tests/test_framing.py`` proves it over random payloads of every message type). Unknown ids go
to ``MAVLink.decode`` (``MAVLink_unknown``).
Anything else (signed frames, MAVLink 1, garbage, a frame that fails its CRC) returns None here,
and the caller gives the whole datagram to pymavlink's robust byte parser, so malformed input is
judged and counted exactly as pymavlink judges it. pymavlink's ``MAV_IGNORE_CRC`` switch is off
in every process that imports ``contract.mavlink`` (so this module): a bad CRC is malformed on
every path.

Encoding: :meth:`PlainV2Codec.frame` frames a payload packed by a message class's ``unpacker``
as pymavlink's ``msg.pack(mav)`` would (trailing zeros stripped, header, CRC): the bridge's
encoder; :meth:`PlainV2Codec.pack` also returns the message object pymavlink's encode + pack
leaves behind, for the companion's log. Both sides frame and unframe MAVLink 2 here only.
"""
from __future__ import annotations

import operator
import struct
from typing import Callable

import contract.mavlink  # noqa: F401  (MAVLINK20, MAV_IGNORE_CRC off, before pymavlink)
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["split_plain_v2", "hil_sensor_frames", "decode_frames_v2", "decode_plain_v2", "frame_crc",
           "PlainV2Codec", "codec"]

#: MAVLink 2 frame: 10 header bytes, payload, 2 CRC bytes (no signature)
_V2_OVERHEAD = mavlink2.HEADER_LEN_V2 + 2
_HEADER_LEN = mavlink2.HEADER_LEN_V2
_MAGIC = mavlink2.PROTOCOL_MARKER_V2
_MAGIC_BYTE = bytes((_MAGIC,))
_CRC = struct.Struct("<H")
_Header = mavlink2.MAVLink_header
_new = object.__new__


def split_plain_v2(data: bytes) -> list[bytes] | None:
    """``data`` cut into its frames if it is nothing but whole, unsigned MAVLink 2 frames
    (magic 0xFD, incompat_flags 0, lengths adding up exactly); else None. It only cuts: CRCs
    are checked by the decoder."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if n - i < _V2_OVERHEAD or data[i] != _MAGIC or data[i + 2]:
            return None
        end = i + data[i + 1] + _V2_OVERHEAD
        if end > n:
            return None
        frames.append(data[i:end])
        i = end
    return frames


_HIL_SENSOR_ID = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR


def hil_sensor_frames(data: bytes) -> list[bytes] | None:
    """The HIL_SENSOR frames of a datagram of plain MAVLink 2 frames (the others skipped by
    their id bytes, not decoded), or None if the datagram is not exactly such a sequence
    (:func:`split_plain_v2`). The lockstep's quick look at a frame: the lean client's and the
    companion's early answer."""
    frames = split_plain_v2(data)
    if frames is None:
        return None
    return [f for f in frames if f[7] == _HIL_SENSOR_ID and not f[8] and not f[9]]


def _field_values(cls: type) -> Callable[[tuple], tuple | list]:
    """A function from ``cls.unpacker.unpack``'s tuple (wire order, arrays flat) to the field
    values in ``cls.fieldnames`` order, as ``MAVLink.decode`` arranges them: arrays as lists
    (char arrays stay one ``bytes``), strings stripped of trailing NULs."""
    orders, lengths = cls.orders, cls.lengths
    if sum(lengths) == len(lengths) and "char" not in cls.fieldtypes:
        if len(orders) == 1:
            only = orders[0]
            return lambda t: (t[only],)
        return operator.itemgetter(*orders)
    plan = [(sum(lengths[:order]), lengths[order]) for order in orders]
    if "char" not in cls.fieldtypes:   # numeric arrays only: one expression of the tuple
        items = ", ".join(f"t[{tip}]" if n == 1 else f"list(t[{tip}:{tip + n}])"
                          for tip, n in plan)
        return eval(f"lambda t: ({items},)")  # noqa: S307 - built from integers only

    def values(t: tuple) -> list:
        out = []
        for tip, n in plan:
            v = t[tip]
            if type(v) is bytes:
                v = v.rstrip(b"\0")
            elif n != 1:
                v = list(t[tip:tip + n])
            out.append(v)
        return out
    return values


class PlainV2Codec:
    """Decoding and framing of one message class's plain MAVLink 2 frames (see the module
    docstring). Messages with char fields are built by their constructor (it derives private
    attributes from the strings); the others from a copy of the attribute dict that
    ``MAVLink.decode`` gives a message of the class (taken from pymavlink itself, once), with
    the fields, header, buffers and CRC filled in."""

    __slots__ = ("cls", "msg_id", "size", "unpack_from", "pad", "extra", "values",
                 "fieldnames", "template", "by_constructor")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.msg_id = cls.id
        self.size = cls.unpacker.size
        self.unpack_from = cls.unpacker.unpack_from
        self.pad = bytes(self.size)
        self.extra = bytes((cls.crc_extra,))
        self.values = _field_values(cls)
        self.fieldnames = tuple(cls.fieldnames)
        self.by_constructor = "char" in cls.fieldtypes
        self.template = None if self.by_constructor else dict(vars(self._reference()))

    def _reference(self) -> mavlink2.MAVLink_message:
        """A zero-payload frame of the class decoded by pymavlink (its attributes, in order)."""
        return mavlink2.MAVLink(None).decode(bytearray(self.frame(mavlink2.MAVLink(None),
                                                                  bytes(self.size))))

    def unpack(self, frame: bytes) -> tuple | None:
        """The payload values of one plain MAVLink 2 frame of this class, wire order, arrays
        flat (``cls.unpacker``'s tuple, as ``MAVLink.decode`` unpacks it: a payload cut by the
        sender zero-padded back), or None when the frame's CRC is wrong."""
        end = len(frame) - 2
        if mcrf4xx(frame[1:end] + self.extra, 0xFFFF) != frame[end] | frame[end + 1] << 8:
            return None
        if end - _HEADER_LEN >= self.size:
            return self.unpack_from(frame, _HEADER_LEN)
        return self.unpack_from(frame[:end] + self.pad, _HEADER_LEN)   # trailing zeros back

    def decode(self, frame: bytes) -> mavlink2.MAVLink_message | None:
        """The message of one plain MAVLink 2 frame of this class (as ``MAVLink.decode(
        bytearray(frame))`` gives it), or None when its CRC is wrong."""
        t = self.unpack(frame)
        if t is None:
            return None
        end = len(frame) - 2
        msgbuf = bytearray(frame)
        return self._message(self.values(t), msgbuf, msgbuf[6:end],
                             frame[end] | frame[end + 1] << 8, frame[1], frame[4], frame[5],
                             frame[6], frame[3])

    def _message(self, values, msgbuf: bytearray, payload, crc: int, mlen: int, seq: int,
                 system: int, component: int, compat_flags: int = 0) -> mavlink2.MAVLink_message:
        header = _Header(self.msg_id, 0, compat_flags, mlen, seq, system, component)
        if self.by_constructor:
            m = self.cls(*values)
            m._signed = False
            m._msgbuf, m._payload, m._crc, m._header = msgbuf, payload, crc, header
            return m
        m = _new(self.cls)
        d = m.__dict__
        d.update(self.template)
        d.update(zip(self.fieldnames, values))
        d["_header"], d["_payload"], d["_msgbuf"], d["_crc"] = header, payload, msgbuf, crc
        return m

    def frame(self, mav: mavlink2.MAVLink, payload: bytes) -> bytes:
        """The MAVLink 2 frame of a payload packed by the class's ``unpacker`` (all of it, wire
        order), from ``mav``'s system, component and sequence number, which it then advances:
        byte for byte pymavlink's ``msg.pack(mav)`` (trailing zeros stripped, CRC-16/MCRF4XX
        over header and payload plus the CRC extra). Unsigned ``mav`` only."""
        if mav.signing.sign_outgoing:
            raise ValueError("contract.framing does not sign: use pymavlink's pack")
        payload = payload.rstrip(b"\0") or payload[:1]
        seq, msg_id = mav.seq, self.msg_id
        mav.seq = (seq + 1) % 256
        body = bytes((len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFF,
                      msg_id >> 8 & 0xFF, msg_id >> 16)) + payload
        return _MAGIC_BYTE + body + _CRC.pack(mcrf4xx(body + self.extra, 0xFFFF))

    def pack(self, mav: mavlink2.MAVLink, payload: bytes,
             values) -> tuple[bytes, mavlink2.MAVLink_message]:
        """(frame, message) of :meth:`frame` whose field values are ``values``
        (``cls.fieldnames`` order): byte for byte and attribute for attribute what
        ``pack(mav, cls(*values))`` of ``companion.link.wire`` gives, and like it advances
        ``mav``'s sequence number and counters."""
        frame = self.frame(mav, payload)
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        end = len(frame) - 2
        return frame, self._message(values, bytearray(frame), frame[10:end],
                                    frame[end] | frame[end + 1] << 8, frame[1], frame[4],
                                    frame[5], frame[6])


_CODECS: dict[int, PlainV2Codec | None] = {}


def codec(msg_id: int) -> PlainV2Codec | None:
    """The (cached) codec of a message id of the dialect; None for an unknown id."""
    try:
        return _CODECS[msg_id]
    except KeyError:
        cls = mavlink2.mavlink_map.get(msg_id)
        found = _CODECS[msg_id] = None if cls is None else PlainV2Codec(cls)
        return found


def decode_frames_v2(mav: mavlink2.MAVLink,
                     data: bytes) -> list[tuple[bytes, mavlink2.MAVLink_message]] | None:
    """(frame bytes, message) of each frame of a datagram of plain MAVLink 2 frames, the
    messages as ``mav.decode`` gives them (known ids by their :class:`PlainV2Codec`, unknown ones
    by ``mav.decode``, which returns pymavlink's ``MAVLink_unknown``); None when the datagram is
    anything else or a frame fails to decode (let the byte parser judge it)."""
    frames = split_plain_v2(data)
    if frames is None:
        return None
    out = []
    for frame in frames:
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        found = _CODECS.get(msg_id) or codec(msg_id)
        try:
            if found is None:
                msg = mav.decode(bytearray(frame))
            else:
                msg = found.decode(frame)
        except Exception:  # noqa: BLE001 - bad CRC etc.: the byte parser classifies it
            return None
        if msg is None:   # bad CRC
            return None
        out.append((frame, msg))
    mav.total_bytes_received += len(data)
    mav.total_packets_received += len(out)
    return out


def decode_plain_v2(mav: mavlink2.MAVLink, data: bytes) -> list[mavlink2.MAVLink_message] | None:
    """The messages of :func:`decode_frames_v2`."""
    pairs = decode_frames_v2(mav, data)
    return None if pairs is None else [msg for _, msg in pairs]


def frame_crc(body: bytes, crc_extra: int) -> int:
    """MAVLink's checksum of a frame: CRC-16/MCRF4XX (X.25, initial 0xFFFF) over ``body`` (the
    header after the magic byte, then the payload) followed by the message's CRC extra byte."""
    return mcrf4xx(body + bytes((crc_extra,)), 0xFFFF)
