"""The log's decoded JSON of a MAVLink message, byte for byte, against an independent encoding.

``FlightLog.mavlink`` builds each message's JSON through a compiled per-route writer (raw frame,
field dict, orjson); the expected bytes here are ``encode_json`` of a dict made the plain way:
every field by ``getattr`` in ``fieldnames`` order, then the frame's system id, component id and
sequence. Random payloads (seeded numpy generator, seed below) of EVERY message type of the
dialect, decoded as the companion decodes them (so random float bits give NaN, infinities and
subnormals, arrays and char strings appear), on both directions and peers, deferred and not;
plus messages packed from Python values (numpy floats and arrays among them), as the core's
outbound messages are.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.link.wire import make_mav, pack
from companion.logger import FlightLog, encode_json
from contract.framing import codec, frame_crc
from pymavlink.dialects.v20 import common as M

SEED = 20261214
ALL_CLASSES = sorted(M.mavlink_map.values(), key=lambda c: c.id)
LINKS = [("in", "bridge"), ("in", "gcs"), ("out", "bridge"), ("out", "gcs")]


def _expected(msg, raw: bytes) -> bytes:
    fields = {name: getattr(msg, name) for name in msg.fieldnames}
    fields.update(_sysid=raw[5], _compid=raw[6], _seq=raw[4])
    return encode_json(fields)


def _random_frames(rng: np.random.Generator) -> list[tuple[bytes, object]]:
    """(frame, message) pairs: a few random payloads of every class, decoded as the companion
    decodes them (the constructor refusing some random strings: those are skipped)."""
    out = []
    for cls in ALL_CLASSES:
        lean = codec(cls.id)
        for _ in range(4):
            payload = rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes()
            head = bytes((253, len(payload), 0, 0, *(int(x) for x in rng.integers(0, 256, 3)),
                          cls.id & 0xFF, cls.id >> 8 & 0xFF, cls.id >> 16))
            frame = head + payload + struct.pack("<H", frame_crc(head[1:] + payload,
                                                                 cls.crc_extra))
            try:
                msg = lean.decode(frame)
            except Exception:  # noqa: BLE001 - e.g. a char field that is not UTF-8
                continue
            out.append((frame, msg))
    return out


def _packed_frames() -> list[tuple[bytes, object]]:
    """Messages packed from Python values as the core packs its own (numpy values included)."""
    mav = make_mav()
    msgs = [
        mav.hil_actuator_controls_encode(123456, [np.float64(0.25), -0.5, 1e-7, 0.6] + [0.0] * 12,
                                         128, 1),
        mav.attitude_encode(1000, np.float64(0.1), float("nan"), float("inf"), -0.0, 3e38, 3e-8),
        mav.wind_cov_encode(5, np.float32(1.5), -2.25, 0.0, 0.04, 0.01, 1000.0, 1.0, 1.0),
        mav.statustext_encode(M.MAV_SEVERITY_INFO, b"Mission, item 3: reached"),
        mav.param_value_encode(b"MPC_Q_ALT", 2.5, M.MAV_PARAM_TYPE_REAL32, 40, 7),
        mav.heartbeat_encode(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, 217, 3, 4),
    ]
    return [(pack(mav, m), m) for m in msgs]


@pytest.mark.parametrize("defer", [False, True])
def test_decoded_json_bytes_equal_an_independent_encoding(tmp_path, defer) -> None:
    rng = np.random.default_rng(SEED)
    pairs = _random_frames(rng) + _packed_frames()
    assert len({type(m) for _, m in pairs}) >= len(ALL_CLASSES) - 5   # nearly every type
    assert any(type(m).__name__.endswith("statustext_message") for _, m in pairs)
    path = tmp_path / f"json-{defer}.mcap"
    expected = []
    with FlightLog(str(path), metadata={}, defer=defer) as log:
        for k, (raw, msg) in enumerate(pairs):
            direction, peer = LINKS[k % len(LINKS)]
            log.mavlink(direction, raw, msg, 1000 * k, peer)
            expected.append((f"/mavlink/{direction}/{msg.msgname}", peer, 1000 * k,
                             _expected(msg, raw)))
            if defer and k % 7 == 0:
                log.drain()
    with open(path, "rb") as f:
        got = [(c.topic, c.metadata["peer"], m.log_time, m.data)
               for _, c, m in make_reader(f).iter_messages(log_time_order=False)
               if not c.topic.endswith("/raw")]
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g == e
    blob = b"".join(e[3] for e in expected)
    assert b"null" in blob and b"[" in blob and b'"' in blob   # NaN/inf, arrays, strings seen
