"""The fault-injecting UDP proxy (mpflight.faults) over real loopback sockets.

Statistics are checked against binomial sampling tolerance (4.5 sigma: a correct proxy fails
about once in 150 000 runs; a wrong probability by a few percent fails always at these N).
The proxy is driven by an explicit step clock so the runs do not depend on the machine's load.
"""
from __future__ import annotations

import math
import socket
import subprocess
import sys

import pytest

from companion.link.endpoint import UdpEndpoint
from companion.link.wire import make_mav, pack
from mpflight.faults import FaultConfig, FaultProxy, flip_bits, make_channels, summary
from mpflight.gcs_client import RECEIVE_BUFFER_BYTES
from tests.test_gcs_client import DATAGRAM_COST_BYTES, _kernel_cap, assert_receive_buffer

SEED = 20261212
N = 3000


def _within(count: int, n: int, p: float, sigmas: float = 4.5) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


class Pair:
    """A client socket -> proxy -> a server socket, stepped by hand."""

    def __init__(self, config: FaultConfig, seed: int = SEED, server=None) -> None:
        self.server = server or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if server is None:
            self.server.bind(("127.0.0.1", 0))
            self.server.setblocking(False)
        target = (server.address if hasattr(server, "address") else self.server.getsockname())
        self.proxy = FaultProxy(("127.0.0.1", 0), target, config, seed)
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client.setblocking(False)

    def received(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.server.recv(65535))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.proxy.close()
        self.client.close()
        self.server.close()


def _pump(pair: Pair, datagrams: list[bytes], dt: float = 0.001) -> list[bytes]:
    """Send each datagram at t = k*dt through the proxy; return what the server got, in order."""
    got: list[bytes] = []
    t = 0.0
    for k, data in enumerate(datagrams):
        t = k * dt
        pair.client.sendto(data, pair.proxy.address)
        # loopback delivery is immediate but not synchronous: read until it is in
        for _ in range(100):
            if pair.proxy.step(t):
                break
        got += pair.received()
    for j in range(1, 200):                       # release what is still delayed or held
        pair.proxy.step(t + j * 0.01)
        got += pair.received()
    return got


def _numbered(n: int) -> list[bytes]:
    return [k.to_bytes(4, "big") + b"payload" for k in range(n)]


def test_drop_and_duplicate_rates_match_the_probabilities():
    pair = Pair(FaultConfig(drop=0.2, duplicate=0.1))
    try:
        got = _pump(pair, _numbered(N))
    finally:
        pair.close()
    c = pair.proxy.channels["up"].counters
    assert c["received"] == N
    assert _within(c["dropped"], N, 0.2)
    assert _within(c["duplicated"], N - c["dropped"], 0.1)
    ids = [int.from_bytes(g[:4], "big") for g in got]
    assert len(got) == c["sent"] == N - c["dropped"] + c["duplicated"]
    assert len(set(ids)) == N - c["dropped"]


def test_corruption_rate_and_bit_flips():
    data = _numbered(N)
    pair = Pair(FaultConfig(corrupt=0.3, corrupt_bits=3))
    try:
        got = _pump(pair, data)
    finally:
        pair.close()
    changed = [g for g, d in zip(got, data) if g != d]
    assert len(got) == N
    assert _within(len(changed), N, 0.3)
    for g, d in zip(got, data):
        flipped = sum(bin(a ^ b).count("1") for a, b in zip(g, d))
        assert flipped <= 3      # two flips of the same bit cancel, so 0 is possible


def test_jitter_and_reorder():
    pair = Pair(FaultConfig(delay_s=0.002, jitter_s=0.020, reorder=0.05))
    try:
        got = _pump(pair, _numbered(N), dt=0.001)
    finally:
        pair.close()
    ids = [int.from_bytes(g[:4], "big") for g in got]
    assert sorted(ids) == list(range(N))         # nothing lost, nothing doubled
    c = pair.proxy.channels["up"].counters
    assert c["delayed"] == N
    # a held datagram is never held while another is: at most one in two is held
    assert 0.5 * N * 0.05 < c["reordered"] <= N * 0.05 + 4.5 * math.sqrt(N * 0.05)
    out_of_order = sum(1 for a, b in zip(ids, ids[1:]) if b < a)
    assert out_of_order > c["reordered"]           # the 20 ms jitter reorders too


def test_a_held_datagram_goes_right_after_the_next_one():
    ch = make_channels(FaultConfig(reorder=1.0, reorder_hold_s=1.0), 1)["up"]
    ch.submit(b"a", 0.0)              # held
    ch.submit(b"b", 0.1)              # passes, releases a after it
    ch.submit(b"c", 0.2)              # held again
    assert ch.due(0.5) == [b"b", b"a"]
    assert ch.due(1.1) == []
    assert ch.due(1.2) == [b"c"]      # held past its deadline: released alone


def test_same_seed_same_decisions_other_seed_others():
    cfg = FaultConfig(drop=0.1, delay_s=0.001, jitter_s=0.02, duplicate=0.05, reorder=0.05,
                      corrupt=0.05, corrupt_bits=4)

    def run(seed: int):
        pair = Pair(cfg, seed)
        try:
            got = _pump(pair, _numbered(500))
        finally:
            pair.close()
        return pair.proxy.channels["up"].decisions, got

    first, again, other = run(5), run(5), run(6)
    assert first == again
    assert first[0] != other[0]
    # the two directions draw from independent streams
    chans = make_channels(cfg, 5)
    assert [chans["up"].rng.random() for _ in range(3)] != [chans["down"].rng.random() for _ in range(3)]


def test_scheduled_cut_on_the_step_clock():
    pair = Pair(FaultConfig(cut_start_s=1.0, cut_duration_s=0.5))
    try:
        got = _pump(pair, _numbered(2000), dt=0.001)    # t = 0 .. 2 s
    finally:
        pair.close()
    ids = {int.from_bytes(g[:4], "big") for g in got}
    assert ids == set(range(1000)) | set(range(1500, 2000))
    assert pair.proxy.channels["up"].counters["cut"] == 500


def test_both_directions_pass_answers_back_to_the_client():
    pair = Pair(FaultConfig())
    try:
        pair.client.sendto(b"ping", pair.proxy.address)
        for _ in range(100):
            if pair.proxy.step(0.0):
                break
        assert pair.received() == [b"ping"]
        pair.server.sendto(b"pong", pair.proxy.back.getsockname())
        for _ in range(100):
            if pair.proxy.step(0.001):
                break
        pair.client.settimeout(2.0)
        assert pair.client.recv(100) == b"pong"
        assert pair.proxy.counters()["down"]["sent"] == 1
    finally:
        pair.close()


def test_corrupted_mavlink_frames_are_rejected_by_crc_and_counted():
    """Every frame gets 1-2 flipped bits: the receiver's CRC-16 (or header checks) rejects
    all of them, counts them, and does not raise."""
    n = 600
    mav = make_mav(255, 190)
    frames = [pack(mav, mav.heartbeat_encode(6, 8, 0, 0, 0)) for _ in range(n)]
    frames += [pack(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
               for _ in range(n)]
    endpoint = UdpEndpoint(("127.0.0.1", 0), None)
    pair = Pair(FaultConfig(corrupt=1.0, corrupt_bits=2), server=endpoint)
    accepted = []
    try:
        for k, frame in enumerate(frames):
            pair.client.sendto(frame, pair.proxy.address)
            for _ in range(100):
                if pair.proxy.step(k * 0.001):
                    break
            accepted += endpoint.receive()
        for _ in range(50):
            accepted += endpoint.receive()
    finally:
        pair.close()
    c = endpoint.counters
    flips = [d[-1] for d in pair.proxy.channels["up"].decisions]
    intact = sum(1 for f in flips if len(f) == 2 and f[0] == f[1])   # same bit twice
    assert c["datagrams"] == 2 * n
    assert len(accepted) == intact
    assert intact < 0.05 * n
    assert c["messages"] == intact
    assert c["crc_errors"] > n                    # most flips land in header/payload/CRC


def test_flip_bits():
    assert flip_bits(b"\x00\x00", [0, 15]) == b"\x01\x80"


@pytest.mark.parametrize("bad", [["--drop", "1.5"], ["--jitter-ms", "-1"]])
def test_cli_refuses_bad_options(bad):
    proc = subprocess.run([sys.executable, "-m", "mpflight.faults", "--listen", "0",
                           "--target", "9", *bad], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "fault" in proc.stderr


def test_cli_prints_seed_and_counters():
    proc = subprocess.run([sys.executable, "-m", "mpflight.faults", "--listen", "0", "--target",
                           "9", "--seed", "42", "--duration", "0.3", "--drop", "0.5"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "seed=42" in proc.stdout.splitlines()[0]
    assert proc.stdout.splitlines()[-3] == "seed=42"


def test_link_fault_spec():
    from mpflight.faults import parse_spec
    cfg = parse_spec("drop=0.1, jitter_ms=20,duplicate=0.01,reorder=0.01,cut_at=3,cut_for=2")
    assert cfg == FaultConfig(drop=0.1, jitter_s=0.02, duplicate=0.01, reorder=0.01,
                              cut_start_s=3.0, cut_duration_s=2.0)
    for bad, word in (("drop", "KEY=VALUE"), ("loss=0.1", "KEY=VALUE"), ("drop=x", "not a number"),
                      ("drop=2", "probability")):
        with pytest.raises(ValueError, match=word):
            parse_spec(bad)


def test_proxy_threads_forward_on_the_wall_clock():
    from mpflight.faults import ProxyThreads
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(5.0)
    threads = ProxyThreads(FaultConfig(delay_s=0.05), seed=9)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = threads.start("bridge", server.getsockname()[1])
        client.sendto(b"x", ("127.0.0.1", port))
        assert server.recv(10) == b"x"
    finally:
        threads.stop()
        client.close()
        server.close()
    assert threads.counters() == {"bridge": {"seed": 9, "up": {"received": 1, "delayed": 1,
                                                                "sent": 1, "duplicated": 0},
                                             "down": {"sent": 0}}}


def _big_socket():
    """A loopback socket with the GCS client's receive buffer."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _burst_size() -> int:
    """Datagrams filling half the buffer asked for (tests/test_gcs_client.py's sizing): about
    ten times what a default buffer (net.core.rmem_default, 208 KiB here) holds."""
    return min(RECEIVE_BUFFER_BYTES, _kernel_cap()) // DATAGRAM_COST_BYTES


def _drain(sock) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


def test_a_burst_beyond_a_default_buffer_passes_a_clean_proxy_both_ways():
    """The whole burst is sent before the proxy reads one (a stalled proxy thread at 60x
    lockstep); with 0 faults every datagram must arrive, in order, each way. Where
    net.core.rmem_max is raised, fails with the kernel's default receive buffer (about a tenth
    of the burst gets through); where it is the stock 208 KiB the burst fits a default buffer,
    so the buffer the proxy's sockets got is asserted too."""
    n = _burst_size()
    server, client = _big_socket(), _big_socket()
    proxy = FaultProxy(("127.0.0.1", 0), server.getsockname(), FaultConfig(), SEED)
    data = _numbered(n)
    try:
        for sock in (proxy.front, proxy.back):
            assert_receive_buffer(sock)
        for d in data:
            client.sendto(d, proxy.address)
        proxy.step(0.0)
        assert _drain(server) == data
        for d in data:
            server.sendto(d, proxy.back.getsockname())
        proxy.step(0.001)
        assert _drain(client) == data
        counters = proxy.counters()
        assert counters["up"]["sent"] == counters["down"]["sent"] == n
        assert "kernel_dropped" not in counters["up"] and "kernel_dropped" not in counters["down"]
        print(f"burst of {n} datagrams each way, all delivered")
    finally:
        proxy.close()
        client.close()
        server.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_MEMINFO is Linux's")
def test_datagrams_the_kernel_drops_for_a_full_buffer_are_counted():
    """A proxy whose listening socket has the smallest buffer the kernel grants (a few KiB)
    takes a burst of 200 and nothing after it: most are dropped by the kernel, and the count
    equals exactly what was sent minus what was read, both right after the read and in the
    counters (and summary) after close."""
    server = _big_socket()
    proxy = FaultProxy(("127.0.0.1", 0), server.getsockname(), FaultConfig(), SEED)
    proxy.front.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
    client = _big_socket()
    sent = 200
    try:
        for d in _numbered(sent):
            client.sendto(d, proxy.address)
        for _ in range(100):
            if proxy.step(0.0):
                break
        up = proxy.counters()["up"]
        assert 0 < up["received"] < 100                   # the small buffer did overflow
        assert up["kernel_dropped"] == sent - up["received"]
        assert "kernel_dropped" not in proxy.counters()["down"]
        assert len(_drain(server)) == up["sent"] == up["received"]
    finally:
        proxy.close()
        client.close()
        server.close()
    assert proxy.counters()["up"]["kernel_dropped"] == sent - up["received"]
    assert f"kernel_dropped={sent - up['received']}" in summary(proxy)
