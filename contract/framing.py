"""Cutting a UDP datagram into MAVLink 2 frames: the one fast path both sides use.

A datagram from the bridge or a GCS is almost always nothing but whole, unsigned MAVLink 2
frames. Such a datagram is cut by the frames' length bytes and each frame decoded with
pymavlink's own ``MAVLink.decode`` (what its byte parser calls once it has found a frame), which
skips the byte parser's per-byte bookkeeping. Anything else (signed frames, MAVLink 1, garbage,
a frame that fails its CRC) returns None here, and the caller gives the whole datagram to
pymavlink's robust byte parser, so malformed input is judged and counted exactly as pymavlink
judges it.
"""
from __future__ import annotations

import contract.mavlink  # noqa: F401  (MAVLINK20 before pymavlink is imported)
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["split_plain_v2", "decode_plain_v2", "frame_crc", "crc_ok"]

#: MAVLink 2 frame: 10 header bytes, payload, 2 CRC bytes (no signature)
_V2_OVERHEAD = mavlink2.HEADER_LEN_V2 + 2


def split_plain_v2(data: bytes) -> list[bytes] | None:
    """``data`` cut into its frames if it is nothing but whole, unsigned MAVLink 2 frames
    (magic 0xFD, incompat_flags 0, lengths adding up exactly); else None. It only cuts: CRCs
    are checked by the decoder."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if n - i < _V2_OVERHEAD or data[i] != mavlink2.PROTOCOL_MARKER_V2 or data[i + 2]:
            return None
        end = i + data[i + 1] + _V2_OVERHEAD
        if end > n:
            return None
        frames.append(data[i:end])
        i = end
    return frames


def decode_plain_v2(mav: mavlink2.MAVLink, data: bytes) -> list[mavlink2.MAVLink_message] | None:
    """The messages of a datagram of plain MAVLink 2 frames, each decoded by ``mav.decode``
    (frames of unknown ids come back as pymavlink's ``MAVLink_unknown``); None when the
    datagram is anything else or a frame fails to decode (let the byte parser judge it)."""
    frames = split_plain_v2(data)
    if frames is None:
        return None
    try:
        msgs = [mav.decode(bytearray(frame)) for frame in frames]
    except Exception:  # noqa: BLE001 - bad CRC etc.: the byte parser classifies it
        return None
    mav.total_bytes_received += len(data)
    mav.total_packets_received += len(msgs)
    return msgs


def frame_crc(body: bytes, crc_extra: int) -> int:
    """MAVLink's checksum of a frame: CRC-16/MCRF4XX (X.25, initial 0xFFFF) over ``body`` (the
    header after the magic byte, then the payload) followed by the message's CRC extra byte."""
    return mcrf4xx(body + bytes((crc_extra,)), 0xFFFF)


def crc_ok(frame: bytes, crc_extra: int) -> bool:
    """True if a plain MAVLink 2 frame (one of :func:`split_plain_v2`'s) carries the checksum
    of its bytes for a message with ``crc_extra``: what pymavlink's decode checks first."""
    end = len(frame) - 2
    return frame_crc(frame[1:end], crc_extra) == frame[end] | frame[end + 1] << 8
