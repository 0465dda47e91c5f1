"""UDP endpoint and parser: exact bytes out, bad input counted, never a crash."""
from __future__ import annotations

import select
import socket

import numpy as np

from companion.link.endpoint import Parser, UdpEndpoint
from companion.link.wire import make_mav, pack

FUZZ_SEED = 20261212


def _frames(n):
    mav = make_mav(255, 190)
    return [pack(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            for _ in range(n)]


def test_parser_returns_exact_frame_bytes_and_counts_garbage():
    a, b = _frames(2)
    p = Parser()
    got = p.parse(b"\x00\x01junk" + a + b + b[:7])
    assert [r.raw for r in got] == [a, b]
    assert got[0].msg.get_type() == "COMMAND_LONG" and got[0].msg.get_srcSystem() == 255
    assert p.counters["bad_bytes"] == 6 and p.counters["truncated_bytes"] == 7
    corrupted = bytearray(a)
    corrupted[12] ^= 0xFF
    assert p.parse(bytes(corrupted)) == [] and p.counters["crc_errors"] == 1
    # a truncated tail is not glued onto the next datagram
    assert [r.raw for r in p.parse(b)] == [b]


def test_unknown_message_id_is_counted():
    mav = make_mav(255, 190)
    frame = bytearray(pack(mav, mav.heartbeat_encode(6, 8, 0, 0, 0)))
    frame[7:10] = (40000).to_bytes(3, "little")  # msgid 40000 is in no dialect we load
    p = Parser()
    assert p.parse(bytes(frame)) == [] and p.counters["unknown_ids"] == 1


def test_fuzzed_datagrams_never_crash_and_never_invent_messages():
    rng = np.random.default_rng(FUZZ_SEED)
    good = _frames(50)
    p = Parser()
    decoded = 0
    for k in range(3000):
        if k % 2:
            data = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        else:  # mutate a valid frame: flip 1-4 bytes, truncate, or duplicate
            data = bytearray(good[k % 50])
            for pos in rng.integers(0, len(data), int(rng.integers(1, 5))):
                data[pos] ^= int(rng.integers(1, 256))
            data = bytes(data[: int(rng.integers(1, len(data) + 1))]) if k % 3 == 0 else bytes(data)
        for r in p.parse(data):
            decoded += 1
            assert r.raw in data
    counted = sum(p.counters[k] for k in ("bad_bytes", "crc_errors", "unknown_ids", "malformed",
                                          "truncated_bytes"))
    print(f"fuzz seed {FUZZ_SEED}: {p.counters['datagrams']} datagrams, decoded {decoded}, "
          f"{dict(p.counters)}")
    assert p.counters["datagrams"] == 3000 and counted > 1000
    # a mutated frame may still be valid only if the flips cancelled out in the CRC: rare
    assert decoded <= 30


def test_endpoint_sends_to_default_remote_and_answers_whoever_spoke():
    gcs_default = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_default.bind(("127.0.0.1", 0))
    gcs_default.settimeout(2.0)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(2.0)
    with UdpEndpoint(remote=gcs_default.getsockname()) as ep:
        assert ep.address[0] == "127.0.0.1"
        (frame,) = _frames(1)
        ep.send(frame)
        assert gcs_default.recvfrom(1000)[0] == frame
        other.sendto(frame + b"\xff\xff", ep.address)
        assert select.select([ep], [], [], 2.0)[0], "datagram did not arrive"
        got = ep.receive()
        assert [r.raw for r in got] == [frame]
        assert got[0].addr == other.getsockname()
        ep.send(frame)
        assert gcs_default.recvfrom(1000)[0] == frame
        assert other.recvfrom(1000)[0] == frame
        assert ep.counters["bad_bytes"] == 2
    gcs_default.close()
    other.close()


def test_only_valid_mavlink_teaches_a_remote_and_learning_is_bounded():
    from companion.link import endpoint as ep_mod
    (frame,) = _frames(1)
    socks = []
    with UdpEndpoint(remote=None) as ep:
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk.bind(("127.0.0.1", 0))
        junk.sendto(b"\x00" * 40, ep.address)
        assert select.select([ep], [], [], 2.0)[0]
        assert ep.receive() == [] and ep.remotes == []
        junk.close()
        for _ in range(ep_mod.MAX_LEARNED_REMOTES + 3):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.sendto(frame, ep.address)
            socks.append(s)
            assert select.select([ep], [], [], 2.0)[0]
            assert len(ep.receive()) == 1
        assert ep.remotes == [s.getsockname() for s in socks[-ep_mod.MAX_LEARNED_REMOTES:]]
        assert ep.counters["remotes_dropped"] == 3
    for s in socks:
        s.close()


def test_parser_state_per_sender_is_bounded():
    from companion.link import endpoint as ep_mod
    (frame,) = _frames(1)
    p = Parser()
    for port in range(ep_mod.MAX_PARSERS + 5):
        assert len(p.parse(frame, ("127.0.0.1", 10000 + port))) == 1
    assert p.counters["parsers_dropped"] == 5


def test_plain_datagrams_decode_as_pymavlink_parses_them_and_bad_ones_fall_back():
    """Datagrams of whole unsigned MAVLink 2 frames take the frame-by-frame fast path; the
    result must equal pymavlink's byte parser's, and a bad frame anywhere must be classified
    by that parser exactly as before (the good frames around it kept)."""
    from contract.framing import split_plain_v2

    mav = make_mav(1, 200)
    frames = [pack(mav, mav.heartbeat_encode(6, 8, 0, 0, 0)),
              pack(mav, mav.hil_sensor_encode(123456, 0.1, -0.2, -9.8, 0.01, 0.02, 0.03,
                                              0.2, 0.0, 0.4, 1013.0, 0.5, 420.0, 15.0, 0x1FFF)),
              pack(mav, mav.statustext_encode(6, b"hi"))]
    data = b"".join(frames)
    assert split_plain_v2(data) == frames
    assert split_plain_v2(data[:-1]) is None and split_plain_v2(b"\x00" + data) is None
    reference = make_mav(0, 0).parse_buffer(data)
    got = Parser().parse(data)
    assert [r.raw for r in got] == frames
    assert [r.msg.to_dict() for r in got] == [m.to_dict() for m in reference]
    assert [r.msg.get_header().__dict__ for r in got] == [m.get_header().__dict__ for m in reference]
    bad = bytearray(frames[1])
    bad[14] ^= 0x55
    p = Parser()
    got = p.parse(frames[0] + bytes(bad) + frames[2])
    assert [r.raw for r in got] == [frames[0], frames[2]]
    assert p.counters["crc_errors"] == 1 and p.counters["messages"] == 2
