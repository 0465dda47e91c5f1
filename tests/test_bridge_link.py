"""The bridge link's fast paths give exactly what pymavlink gives.

``encode`` must produce the bytes of ``msg.pack(mav)`` for every message the bridge sends, and
``MavlinkLink.receive`` must take, count and drop datagrams exactly as a fresh pymavlink parser
per datagram does, whatever the bytes (random values from seeded generators, derandomised
hypothesis runs); a lockstep answer it decodes itself (``ActuatorControls``) carries the field
values pymavlink's message has.
"""
import math
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import contract.mavlink as contract
from pymavlink.dialects.v20 import common as mavlink2
from contract.framing import decode_plain_v2
from sim_bridge.mavlink_io import ActuatorControls, MavlinkLink, encode, encode_values

# the messages the bridge sends, with a generator of random field values for each
_U8, _U16, _I16 = (0, 255), (0, 65535), (-32768, 32767)
_U32, _I32, _U64 = (0, 2**32 - 1), (-2**31, 2**31 - 1), (0, 2**64 - 1)


def _args(rng, spec):
    out = []
    for s in spec:
        if s == "f":
            out.append(float(rng.choice([0.0, -0.0, 1.0])) if rng.random() < 0.2
                       else float(rng.standard_normal() * 10.0 ** int(rng.integers(-3, 6))))
        elif s == "q":
            out.append([float(x) for x in rng.standard_normal(4)])
        elif s == "c":
            out.append([float(x) for x in rng.standard_normal(16)])
        else:
            lo, hi = s
            out.append(0 if rng.random() < 0.2 else
                       int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo >= 0 else np.int64)))
    return out


SENT = {
    mavlink2.MAVLink_hil_sensor_message: [_U64] + ["f"] * 13 + [_U32, _U8],
    mavlink2.MAVLink_hil_gps_message: [_U64, _U8, _I32, _I32, _I32, _U16, _U16, _U16, _I16, _I16,
                                       _I16, _U16, _U8, _U8, _U16],
    mavlink2.MAVLink_attitude_message: [_U32] + ["f"] * 6,
    mavlink2.MAVLink_global_position_int_message: [_U32, _I32, _I32, _I32, _I32, _I16, _I16,
                                                   _I16, _U16],
    mavlink2.MAVLink_vfr_hud_message: ["f", "f", _I16, _U16, "f", "f"],
    mavlink2.MAVLink_sys_status_message: [_U32, _U32, _U32, _U16, _U16, _I16, (-128, 127),
                                          _U16, _U16, _U16, _U16, _U16, _U16, _U32, _U32, _U32],
    mavlink2.MAVLink_heartbeat_message: [_U8, _U8, _U8, _U32, _U8, _U8],
    mavlink2.MAVLink_hil_state_quaternion_message: [_U64, "q", "f", "f", "f", _I32, _I32, _I32,
                                                    _I16, _I16, _I16, _U16, _U16, _I16, _I16,
                                                    _I16],
    mavlink2.MAVLink_wind_cov_message: [_U64] + ["f"] * 8,
    mavlink2.MAVLink_hil_actuator_controls_message: [_U64, "c", _U8, _U64],
}


@pytest.mark.parametrize("cls", list(SENT), ids=lambda c: c.msgname)
def test_encode_is_pymavlink_pack_byte_for_byte(cls):
    rng = np.random.default_rng(20261213)
    for i in range(300):
        mav = mavlink2.MAVLink(None, int(rng.integers(0, 256)), int(rng.integers(0, 256)))
        mav.seq = int(rng.integers(0, 256))
        msg = cls(*_args(rng, SENT[cls]))
        seq = mav.seq
        expected = msg.pack(mav)          # pack does not advance the sequence number
        assert encode(msg, mav) == expected, (cls.msgname, i)
        assert mav.seq == (seq + 1) % 256, "encode advances the sender's sequence number"


def test_encode_leaves_char_fields_and_signing_to_pymavlink():
    mav = mavlink2.MAVLink(None, 1, 200)
    text = mavlink2.MAVLink_statustext_message(4, b"bridge: seed 1 scenario 0123abcd")
    expected = text.pack(mav)
    assert encode(text, mav) == expected and mav.seq == 1
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1000
    msg = mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    signed = encode(msg, mav)
    assert len(signed) == len(msg.get_payload()) + 12 + 13 and signed[2] == 1   # signed flag


def _reference(data: bytes):
    """(messages, malformed, unknown) of a fresh robust pymavlink parser, as the link counts."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:
        return [], 1, 0
    good = [m for m in msgs if not isinstance(m, (mavlink2.MAVLink_unknown,
                                                  mavlink2.MAVLink_bad_data))]
    bad = sum(isinstance(m, mavlink2.MAVLink_bad_data) for m in msgs) + (parser.buf_len() > 0)
    unknown = sum(isinstance(m, mavlink2.MAVLink_unknown) for m in msgs)
    return good, bad, unknown


def _same(a, b):
    assert a.get_type() == b.get_type()
    if isinstance(a, ActuatorControls):       # the lockstep fast path: pymavlink's field values
        _same_values(a._asdict(), {key: getattr(b, key) for key in b.get_fieldnames()})
        return
    _same_values(a.to_dict(), b.to_dict())
    assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq(), a.get_crc()) == \
        (b.get_srcSystem(), b.get_srcComponent(), b.get_seq(), b.get_crc())
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())


def _same_values(a: dict, b: dict):
    assert a.keys() == b.keys()
    for key, x in a.items():
        y = b[key]
        if isinstance(x, list):
            assert np.array_equal(np.array(x), np.array(y), equal_nan=True), key
        else:
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), key


def _answer(rng) -> bytes:
    mav = mavlink2.MAVLink(None, 1, int(rng.integers(0, 256)))
    mav.seq = int(rng.integers(0, 256))
    controls = [float(x) for x in rng.standard_normal(16)]
    if rng.random() < 0.3:
        controls[4:] = [0.0] * 12             # trailing zeros: a truncated payload on the wire
    if rng.random() < 0.1:
        controls[int(rng.integers(0, 4))] = math.nan
    return mavlink2.MAVLink_hil_actuator_controls_message(
        int(rng.integers(0, 2**40)), controls, 128, 1).pack(mav)


def _variants(rng, good: bytes):
    """The answer itself and corruptions of it: one flipped bit, a cut, bytes appended, a wrong
    length byte, another message id, two frames in one datagram."""
    flipped = bytearray(good)
    flipped[int(rng.integers(0, len(good)))] ^= 1 << int(rng.integers(0, 8))
    relength = bytearray(good)
    relength[1] = (relength[1] + int(rng.integers(1, 255))) % 256
    other_id = bytearray(good)
    other_id[7] = int(rng.integers(0, 256))
    return [good, bytes(flipped), good[:int(rng.integers(1, len(good)))],
            good + rng.bytes(int(rng.integers(1, 20))), bytes(relength), bytes(other_id),
            good + good]


@pytest.fixture
def pair():
    link = MavlinkLink((contract.LOOPBACK, 0), None)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind((contract.LOOPBACK, 0))
    yield link, sender
    link.close()
    sender.close()


def _receive_all(link, sender, data):
    sender.sendto(data, link.address)
    before = (link.counters.malformed, link.counters.unknown)
    got = link.receive(5.0)
    return got, link.counters.malformed - before[0], link.counters.unknown - before[1]


def test_received_answers_and_corruptions_are_what_pymavlink_makes_of_them(pair):
    link, sender = pair
    rng = np.random.default_rng(13)
    fast = plain = 0
    for _ in range(150):
        for data in _variants(rng, _answer(rng)):
            want, bad, unknown = _reference(data)
            got, got_bad, got_unknown = _receive_all(link, sender, data)
            assert (got_bad, got_unknown) == (bad, unknown), data.hex()
            assert len(got) == len(want), data.hex()
            for a, b in zip(got, want):
                _same(a, b)
            took_fast = len(got) == 1 and isinstance(got[0], ActuatorControls)
            fast += took_fast
            plain += not took_fast and decode_plain_v2(mavlink2.MAVLink(None), data) is not None
    assert fast >= 150                            # the unchanged answers took the fast path
    assert plain > 0                              # and datagrams of several answers were checked


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.binary(min_size=0, max_size=120))
def test_any_bytes_after_a_valid_header_are_judged_as_pymavlink_judges_them(pair_bytes):
    header = struct.pack("<BBBBBBBHB", 253, len(pair_bytes), 0, 0, 7, 1, 1, 93, 0)
    data = header + pair_bytes
    want, bad, unknown = _reference(data)
    link = MavlinkLink((contract.LOOPBACK, 0), None)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        got, got_bad, got_unknown = _receive_all(link, sender, data)
    finally:
        link.close()
        sender.close()
    assert (got_bad, got_unknown, len(got)) == (bad, unknown, len(want))
    for a, b in zip(got, want):
        _same(a, b)


def test_receive_waits_for_one_datagram_and_learns_the_peer(pair):
    link, sender = pair
    assert link.receive(0.0) == [] and link.receive(0.01) == []
    rng = np.random.default_rng(2)
    a, b = _answer(rng), _answer(rng)
    sender.sendto(a, link.address)
    sender.sendto(b, link.address)
    first, second = link.receive(1.0), link.receive(0.0)      # one datagram per call
    assert [m.time_usec for m in first + second] == \
        [_reference(a)[0][0].time_usec, _reference(b)[0][0].time_usec]
    assert link.target == sender.getsockname() and link.counters.rx_datagrams == 2


def _frame_datagram(t_usec: int) -> bytes:
    mav = mavlink2.MAVLink(None, 1, 200)
    att = mavlink2.MAVLink_attitude_message(t_usec // 1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    sensor = mavlink2.MAVLink_hil_sensor_message(t_usec, *[0.5] * 13, 0x3F)
    return att.pack(mav) + sensor.pack(mav)


def test_lean_client_finds_the_hil_sensor_by_framing_and_falls_back_on_garbage():
    from sim_bridge.lockstep_client import hil_sensor_frames
    data = _frame_datagram(8333)
    frames = hil_sensor_frames(data)
    assert len(frames) == 1 and data.endswith(frames[0])
    assert mavlink2.MAVLink(None).decode(bytearray(frames[0])).time_usec == 8333
    assert hil_sensor_frames(data[:-1]) is None                  # truncated
    assert hil_sensor_frames(b"\x00" + data) is None             # not a frame boundary
    assert hil_sensor_frames(_frame_datagram(1)[:30]) is None


def test_lean_client_answers_valid_frames_only(pair):
    """The lean client (no kept messages, no callback) answers each HIL_SENSOR, echoing its
    time, and does not answer one whose CRC is wrong."""
    from sim_bridge.lockstep_client import LockstepClient
    link, _ = pair
    client = LockstepClient([0.1, -0.2, 0.3, 0.7])
    try:
        good = _frame_datagram(16667)
        corrupt = bytearray(_frame_datagram(25000))
        corrupt[-5] ^= 0x10
        link.target = ("127.0.0.1", client.port)
        for data in (good, bytes(corrupt), _frame_datagram(33333)):
            link.send_raw(data)
        client.serve(until_usec=33333, idle_timeout_s=5.0)
        answers = [link.receive(2.0) for _ in range(2)]
    finally:
        client.close()
    assert client.answers == 2 and link.receive(0.05) == []
    assert [a[0].time_usec for a in answers] == [16667, 33333]
    assert answers[0][0].controls[:4] == pytest.approx([0.1, -0.2, 0.3, 0.7])
    assert answers[0][0].flags == contract.LOCKSTEP_FLAG


@pytest.mark.parametrize("cls", [mavlink2.MAVLink_hil_sensor_message,
                                 mavlink2.MAVLink_attitude_message,
                                 mavlink2.MAVLink_hil_state_quaternion_message],
                         ids=lambda c: c.msgname)
def test_encode_values_in_constructor_order_is_pack_for_the_per_frame_messages(cls):
    """FrameEncoder passes these three by value, in the constructor's order, arrays flattened."""
    rng = np.random.default_rng(7)
    mav = mavlink2.MAVLink(None, 1, 200)
    for _ in range(200):
        mav.seq = int(rng.integers(0, 256))
        args = _args(rng, SENT[cls])
        flat = [x for a in args for x in (a if isinstance(a, list) else [a])]
        expected = cls(*args).pack(mav)
        assert encode_values(cls, mav, *flat) == expected
    mav.signing.sign_outgoing = True
    with pytest.raises(ValueError, match="sign"):
        encode_values(cls, mav, *flat)


def test_the_lockstep_clients_answer_is_what_pymavlink_packs():
    """The client packs its HIL_ACTUATOR_CONTROLS from values in wire order (not the
    constructor's): byte for byte pymavlink's ``pack``, sequence numbers included."""
    from sim_bridge.lockstep_client import LockstepClient

    rng = np.random.default_rng(11)
    for _ in range(50):
        controls = [float(x) for x in rng.standard_normal(int(rng.integers(1, 17)))]
        if rng.random() < 0.3:
            controls[-1] = 0.0                    # trailing zeros: a truncated payload
        client = LockstepClient(controls)
        try:
            client.mav.seq = int(rng.integers(0, 256))
            mav = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_AUTOPILOT)
            mav.seq = client.mav.seq
            t_usec = int(rng.integers(0, 2**40))
            expected = mavlink2.MAVLink_hil_actuator_controls_message(
                t_usec, client.controls, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
                contract.LOCKSTEP_FLAG).pack(mav)
            assert client.answer_bytes(t_usec) == expected
            assert client.mav.seq == (mav.seq + 1) % 256     # as MAVLink.send advances it
        finally:
            client.close()


def test_each_component_numbers_its_frames_in_sequence():
    """MAVLink's seq counts each sender's frames (mod 256), so a receiver can count losses."""
    link = MavlinkLink((contract.LOOPBACK, 0), None)
    try:
        seqs = [link.queue_values(mavlink2.MAVLink_attitude_message, 1, *([0.0] * 6))[4]
                for _ in range(300)]
        truth = link.queue_values(mavlink2.MAVLink_attitude_message, 1, *([0.0] * 6), truth=True)
    finally:
        link.close()
    assert seqs == [k % 256 for k in range(300)]
    assert truth[4] == 0, "the truth component has its own counter"
