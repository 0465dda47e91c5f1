"""contract.framing's lean MAVLink 2 decoding and framing against pymavlink's own.

``PlainV2Codec.decode`` must give the object ``MAVLink.decode`` gives (class, every attribute in
the same order: fields, header, msgbuf, payload, CRC) for random payloads of every message type
of the dialect (so of every type the companion receives: the bridge's HIL_SENSOR, HIL_GPS,
ATTITUDE, VFR_HUD, HIL_STATE_QUATERNION, WIND_COV and a GCS's HEARTBEAT, MISSION_*, PARAM_*,
COMMAND_*, ...), truncated payloads (MAVLink 2 strips trailing zeros) and over-long ones
included; it must refuse what pymavlink refuses (a wrong CRC). ``PlainV2Codec.pack`` must give
the bytes and the message object of pymavlink's encode + pack, sequence wrap included. Random
draws from seeded numpy generators (seeds below).
"""
from __future__ import annotations

import struct

import numpy as np
import pytest

import contract.mavlink  # noqa: F401
from companion.link.wire import make_mav, pack
from contract.framing import codec, decode_plain_v2, frame_crc
from pymavlink.dialects.v20 import common as M

SEED_DECODE, SEED_PACK, SEED_DATAGRAM = 20261213, 93, 7
#: the bridge's messages, decoded on every frame: more samples
HOT = ("HIL_SENSOR", "ATTITUDE", "HIL_GPS", "HIL_STATE_QUATERNION", "WIND_COV", "VFR_HUD",
       "HIL_ACTUATOR_CONTROLS")
ALL_CLASSES = sorted(M.mavlink_map.values(), key=lambda c: c.id)


def state(msg) -> tuple:
    """Everything about a message object that can differ, NaN-safe (compared by repr):
    its class and its attributes in order, the header's attributes expanded."""
    items = [(k, vars(v) if k == "_header" else v) for k, v in vars(msg).items()]
    return type(msg), repr(items)


def frame_of(cls, payload: bytes, seq: int, system: int, component: int,
             compat_flags: int = 0) -> bytes:
    head = bytes((253, len(payload), 0, compat_flags, seq, system, component, cls.id & 0xFF,
                  cls.id >> 8 & 0xFF, cls.id >> 16))
    return head + payload + struct.pack("<H", frame_crc(head[1:] + payload, cls.crc_extra))


def random_payloads(rng: np.random.Generator, cls, n: int) -> list[bytes]:
    """Full-length, truncated (down to 0 and 1 bytes), over-long and trailing-zero payloads."""
    size = cls.unpacker.size
    out = [bytes(size), b"", b"\x01"]
    for _ in range(n):
        length = int(rng.integers(0, min(size + 8, 255) + 1))
        data = bytearray(rng.integers(0, 256, length, dtype=np.uint8).tobytes())
        if length and rng.random() < 0.3:       # a zero tail, as a stripped sender leaves
            cut = int(rng.integers(0, length))
            data[cut:] = bytes(length - cut)
        out.append(bytes(data))
    return out


@pytest.mark.parametrize("cls", ALL_CLASSES, ids=lambda c: c.msgname)
def test_decode_equals_pymavlink(cls) -> None:
    rng = np.random.default_rng([SEED_DECODE, cls.id])
    reference = M.MAVLink(None)
    lean = codec(cls.id)
    for payload in random_payloads(rng, cls, 60 if cls.msgname in HOT else 12):
        seq, system, component, compat = (int(x) for x in rng.integers(0, 256, 4))
        frame = frame_of(cls, payload, seq, system, component, compat if compat < 64 else 0)
        try:
            expected = reference.decode(bytearray(frame))
        except M.MAVError:     # e.g. a constructor refusing the values: the lean path too
            with pytest.raises(Exception):
                lean.decode(frame)
            continue
        got = lean.decode(frame)
        assert state(got) == state(expected), (cls.msgname, payload.hex())
        assert got.get_msgbuf() == bytearray(frame) and type(got.get_msgbuf()) is bytearray
        bad = frame[:-1] + bytes((frame[-1] ^ 0x5A,))
        with pytest.raises(M.MAVError):
            reference.decode(bytearray(bad))
        assert lean.decode(bad) is None


def test_datagram_decode_equals_pymavlink_and_counts() -> None:
    """Several frames a datagram (unknown ids among them) as ``MAVLink.decode`` frame by frame;
    a bad CRC anywhere gives None (the byte parser then judges the whole datagram)."""
    rng = np.random.default_rng(SEED_DATAGRAM)
    hot = [M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{n}")] for n in HOT]
    for _ in range(200):
        frames = []
        for _ in range(int(rng.integers(1, 6))):
            cls = hot[int(rng.integers(len(hot)))]
            frames.append(frame_of(cls, random_payloads(rng, cls, 1)[-1],
                                   *(int(x) for x in rng.integers(0, 256, 3))))
        if rng.random() < 0.2:   # an id the dialect does not know: MAVLink_unknown
            frames.append(bytes((253, 3, 0, 0, 1, 1, 1, 0x39, 0x30, 0x00, 1, 2, 3, 0, 0)))
        data = b"".join(frames)
        mav = M.MAVLink(None)
        msgs = decode_plain_v2(mav, data)
        expected = [M.MAVLink(None).decode(bytearray(f)) for f in frames]
        assert [state(m) for m in msgs] == [state(m) for m in expected]
        assert (mav.total_packets_received, mav.total_bytes_received) == (len(frames), len(data))
        k = int(rng.integers(len(frames)))
        broken = bytearray(frames[k])
        broken[-2] ^= 0xFF
        if k < len(frames) - 1 or len(frames[k]) != 15:   # the unknown id carries no CRC check
            assert decode_plain_v2(M.MAVLink(None), b"".join(
                frames[:k] + [bytes(broken)] + frames[k + 1:])) is None


def _controls_values(rng: np.random.Generator) -> tuple[int, list[float], int, int]:
    t_us = int(rng.integers(0, 2**63))
    controls = [float(x) for x in rng.uniform(-1.0, 1.0, 4)] + [0.0] * 12
    if rng.random() < 0.2:
        controls[int(rng.integers(4))] = 0.0
    if rng.random() < 0.1:
        controls = [0.0] * 16   # all-zero payload but for the time: stripping to 1 byte
        t_us = int(rng.integers(0, 2))
    return t_us, controls, int(rng.choice([0, M.MAV_MODE_FLAG_SAFETY_ARMED])), \
        int(rng.integers(0, 2))


def test_answer_pack_equals_pymavlink_over_sequence_wrap() -> None:
    """HIL_ACTUATOR_CONTROLS framed from its ``unpacker`` as pymavlink's encode + pack frames
    it: same bytes, same message object, same sequence numbers and counters over 600 frames
    (the sequence wraps twice)."""
    rng = np.random.default_rng(SEED_PACK)
    cls = M.MAVLink_hil_actuator_controls_message
    lean_mav, ref_mav = make_mav(), make_mav()
    lean = codec(cls.id)
    for _ in range(600):
        t_us, controls, mode, flags = _controls_values(rng)
        ref_msg = ref_mav.hil_actuator_controls_encode(t_us, controls, mode, flags)
        ref = pack(ref_mav, ref_msg)
        frame, msg = lean.pack(lean_mav, cls.unpacker.pack(t_us, flags, *controls, mode),
                               (t_us, controls, mode, flags))
        assert frame == ref
        assert state(msg) == state(ref_msg)
        assert (lean_mav.seq, lean_mav.total_packets_sent, lean_mav.total_bytes_sent) == \
            (ref_mav.seq, ref_mav.total_packets_sent, ref_mav.total_bytes_sent)
    assert ref_mav.total_packets_sent == 600 and lean_mav.seq == 600 % 256


def test_pack_refuses_a_signing_link() -> None:
    from companion.link.signing import setup_signing
    mav = make_mav()
    setup_signing(mav, bytes(range(32)), sign_outgoing=True)
    with pytest.raises(ValueError, match="sign"):
        codec(M.MAVLINK_MSG_ID_HEARTBEAT).pack(mav, bytes(9), (0, 0, 0, 0, 0, 3))
