"""``mpflight faults`` (also ``python -m mpflight.faults``): a fault-injecting UDP proxy.

It sits between two MAVLink endpoints (bridge and companion, or a GCS and the companion) and
passes datagrams both ways, dropping, delaying with jitter, duplicating, reordering, corrupting
(bit flips) them with seeded probabilities, and cutting the link for a scheduled time::

    # the companion listens on 14561; the bridge is told to send to the proxy on 14571
    mpflight faults --listen 127.0.0.1:14571 --target 127.0.0.1:14561 \\
        --drop 0.10 --jitter-ms 20 --duplicate 0.01 --reorder 0.01 --seed 7

Directions: ``up`` is listen -> target (what the client sends), ``down`` is target -> the last
client address the proxy heard from. Each direction draws from its own ``numpy`` Generator
spawned from ``--seed`` (printed, with the counters, on exit), a fixed number of draws per
datagram, so the same seed and the same datagrams give the same decisions.

Per datagram, in this order: inside the cut window it is dropped (``cut``); else dropped with
probability ``drop``; else corrupted with probability ``corrupt`` (1 to ``corrupt_bits`` bit
flips at uniform positions), delayed by ``delay + U(0, jitter)`` seconds, held back for
reordering with probability ``reorder`` (released right after the next datagram of the same
direction, or after ``reorder_hold_s``), and sent twice with probability ``duplicate``.
Time is the proxy's clock: wall seconds since start, or whatever a caller passes to
:meth:`FaultProxy.step` (a step function, e.g. simulation time), so a cut can be scheduled in
either.

Both sockets get the receive buffer the harness's ground station uses
(``mpflight.gcs_client.RECEIVE_BUFFER_BYTES``), so a burst while the proxy's thread stalls is
not lost beyond the seeded faults; datagrams the kernel still drops for a full buffer are
counted as ``kernel_dropped`` in the direction's counters (on Linux, the receiving socket's
drop count, ``SO_MEMINFO``'s ``SK_MEMINFO_DROPS``, read when the counters are asked for), a key
present only once there was such a drop.
"""
from __future__ import annotations

import argparse
import heapq
import sys
from collections import Counter
from dataclasses import dataclass

Address = tuple[str, int]
DIRECTIONS = ("up", "down")
#: uniform draws per datagram: drop, corrupt, corrupt bit count, jitter, reorder, duplicate,
#: then MAX_FLIPS bit positions (always drawn, so the stream position never depends on the data)
MAX_FLIPS = 8
DRAWS = 6 + MAX_FLIPS
#: Linux's socket option returning the socket's ``sk_meminfo`` (``socket`` does not name it;
#: include/uapi/asm-generic/socket.h): SK_MEMINFO_VARS = 9 uint32, SK_MEMINFO_DROPS the last
#: (include/uapi/linux/sock_diag.h)
SO_MEMINFO = 55
SK_MEMINFO_VARS = 9
SK_MEMINFO_DROPS = 8


@dataclass(frozen=True)
class FaultConfig:
    """Fault probabilities (per datagram, 0..1) and times (seconds)."""
    drop: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_hold_s: float = 0.05
    corrupt: float = 0.0
    corrupt_bits: int = 1
    cut_start_s: float | None = None
    cut_duration_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"fault {name}={value}: a probability must be in [0, 1]")
        for name in ("delay_s", "jitter_s", "reorder_hold_s", "cut_duration_s"):
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"fault {name}={value}: must be >= 0 s")
        if not 1 <= self.corrupt_bits <= MAX_FLIPS:
            raise ValueError(f"fault corrupt_bits={self.corrupt_bits}: must be 1..{MAX_FLIPS}")

    def in_cut(self, now_s: float) -> bool:
        start = self.cut_start_s
        return start is not None and start <= now_s < start + self.cut_duration_s


def flip_bits(data: bytes, positions: list[int]) -> bytes:
    """``data`` with the bits at ``positions`` (0 = LSB of byte 0) inverted."""
    out = bytearray(data)
    for pos in positions:
        out[pos // 8] ^= 1 << (pos % 8)
    return bytes(out)


class FaultChannel:
    """One direction of the proxy: decides each datagram's fate and when it leaves.

    :meth:`submit` takes a datagram at time ``now_s``; :meth:`due` returns, in order, the
    datagrams whose release time has come. ``decisions`` records one tuple per datagram
    (index, fate, release time, flipped bit positions) for reproducibility checks.
    """

    def __init__(self, config: FaultConfig, rng) -> None:
        self.config = config
        self.rng = rng
        self.counters: Counter[str] = Counter()
        self.decisions: list[tuple] = []
        self._queue: list[tuple[float, int, bytes]] = []   # (release time, order, data)
        self._order = 0
        self._held: tuple[float, bytes] | None = None       # (deadline, data) waiting to reorder

    def _push(self, when: float, data: bytes) -> None:
        heapq.heappush(self._queue, (when, self._order, data))
        self._order += 1

    def submit(self, data: bytes, now_s: float) -> None:
        """Decide the fate of one datagram received at ``now_s``."""
        cfg = self.config
        u = self.rng.random(DRAWS)
        index = self.counters["received"]
        self.counters["received"] += 1
        if cfg.in_cut(now_s):
            self.counters["cut"] += 1
            self.decisions.append((index, "cut"))
            return
        if u[0] < cfg.drop:
            self.counters["dropped"] += 1
            self.decisions.append((index, "drop"))
            return
        flips: list[int] = []
        if u[1] < cfg.corrupt and data:
            count = 1 + int(u[2] * cfg.corrupt_bits)
            flips = [int(v * len(data) * 8) for v in u[6:6 + count]]
            data = flip_bits(data, flips)
            self.counters["corrupted"] += 1
        when = now_s + cfg.delay_s + cfg.jitter_s * u[3]
        if when > now_s:
            self.counters["delayed"] += 1
        copies = 2 if u[5] < cfg.duplicate else 1
        self.counters["duplicated"] += copies - 1
        fate = "pass"
        if u[4] < cfg.reorder and self._held is None:
            self.counters["reordered"] += 1
            self._held = (when + cfg.reorder_hold_s, data)
            copies -= 1
            fate = "hold"
        elif self._held is not None:
            # the held one goes right after this one
            held_data = self._held[1]
            self._held = None
            for _ in range(copies):
                self._push(when, data)
            self._push(when, held_data)
            copies = 0
        for _ in range(copies):
            self._push(when, data)
        self.decisions.append((index, fate, round(when - now_s, 9), copies, tuple(flips)))

    def due(self, now_s: float) -> list[bytes]:
        """Datagrams to send now, in release order."""
        if self._held is not None and self._held[0] <= now_s:
            self._push(self._held[0], self._held[1])
            self._held = None
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(heapq.heappop(self._queue)[2])
        self.counters["sent"] += len(out)
        return out

    def next_due(self) -> float | None:
        """The earliest pending release time (None when nothing waits)."""
        times = [self._queue[0][0]] if self._queue else []
        if self._held is not None:
            times.append(self._held[0])
        return min(times, default=None)


def make_channels(config: FaultConfig, seed: int) -> dict[str, FaultChannel]:
    """One channel per direction, each with its own Generator spawned from ``seed``."""
    import numpy as np

    children = np.random.SeedSequence(seed).spawn(len(DIRECTIONS))
    return {d: FaultChannel(config, np.random.default_rng(s)) for d, s in zip(DIRECTIONS, children)}


class FaultProxy:
    """UDP proxy: datagrams to ``listen`` go to ``target`` and the answers back (see module doc).

    ``step(now_s)`` does one round without blocking: read both sockets, decide, send what is
    due. ``run()`` loops on the wall clock until ``stop`` is non-empty or ``duration_s`` passed.
    """

    def __init__(self, listen: Address, target: Address, config: FaultConfig, seed: int,
                 config_down: FaultConfig | None = None) -> None:
        import socket

        from mpflight.gcs_client import RECEIVE_BUFFER_BYTES

        self.seed = seed
        self.target = target
        self.client: Address | None = None
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for sock in (self.front, self.back):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
            sock.setblocking(False)
        self._closed_drops: dict[str, int] | None = None    # the counts read when closed
        self.front.bind(listen)
        self.back.bind((listen[0], 0))
        self.channels = make_channels(config, seed)
        if config_down is not None:
            self.channels["down"].config = config_down
        self.errors: Counter[str] = Counter()

    @property
    def address(self) -> Address:
        return self.front.getsockname()

    def counters(self) -> dict[str, dict[str, int]]:
        """Each direction's channel counters, with ``kernel_dropped`` when the kernel dropped
        datagrams arriving at that direction's socket (exact up to now, also after close)."""
        drops = self.kernel_drops()
        out = {}
        for d, c in self.channels.items():
            out[d] = dict(c.counters)
            if drops[d]:
                out[d]["kernel_dropped"] = drops[d]
        return out

    def kernel_drops(self) -> dict[str, int]:
        """Datagrams the kernel dropped per direction (``up``: the listening socket, ``down``:
        the one facing the target); 0 where the platform does not tell."""
        if self._closed_drops is not None:
            return dict(self._closed_drops)
        return {"up": _socket_drops(self.front), "down": _socket_drops(self.back)}

    def _read(self, sock, direction: str, now_s: float) -> int:
        n = 0
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except BlockingIOError:
                return n
            except ConnectionResetError:
                self.errors["icmp_errors"] += 1
                continue
            if direction == "up":
                self.client = addr
            self.channels[direction].submit(data, now_s)
            n += 1

    def _send(self, sock, data: bytes, addr: Address | None) -> None:
        if addr is None:
            self.errors["no_client_yet"] += 1
            return
        try:
            sock.sendto(data, addr)
        except OSError:
            self.errors["send_errors"] += 1

    def step(self, now_s: float) -> int:
        """Read, decide and send what is due at ``now_s``; returns datagrams read."""
        n = self._read(self.front, "up", now_s) + self._read(self.back, "down", now_s)
        for data in self.channels["up"].due(now_s):
            self._send(self.back, data, self.target)
        for data in self.channels["down"].due(now_s):
            self._send(self.front, data, self.client)
        return n

    def run(self, duration_s: float | None = None, stop: list | None = None) -> None:
        """Serve on the wall clock (seconds since this call) until stopped."""
        import select
        import time

        stop = stop if stop is not None else []
        t0 = time.monotonic()
        while not stop:
            now = time.monotonic() - t0
            if duration_s is not None and now >= duration_s:
                break
            waits = [c.next_due() for c in self.channels.values()]
            wake = min((w - now for w in waits if w is not None), default=0.2)
            try:
                select.select([self.front, self.back], [], [], min(max(wake, 0.0), 0.2))
            except InterruptedError:
                pass
            self.step(time.monotonic() - t0)

    def close(self) -> None:
        if self._closed_drops is None:
            self._closed_drops = self.kernel_drops()
        self.front.close()
        self.back.close()


def _socket_drops(sock) -> int:
    """The kernel's count of datagrams dropped at ``sock`` (Linux ``SK_MEMINFO_DROPS``: full
    receive buffer, bad checksum, ...); 0 elsewhere."""
    import socket
    import struct

    if not sys.platform.startswith("linux"):
        return 0
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * SK_MEMINFO_VARS)
    except OSError:         # a kernel without SO_MEMINFO (before 4.6, some sandboxes)
        return 0
    return struct.unpack(f"{SK_MEMINFO_VARS}I", raw)[SK_MEMINFO_DROPS]


SPEC_KEYS = {"drop": ("drop", 1.0), "delay_ms": ("delay_s", 1e-3), "jitter_ms": ("jitter_s", 1e-3),
             "duplicate": ("duplicate", 1.0), "reorder": ("reorder", 1.0),
             "corrupt": ("corrupt", 1.0), "cut_at": ("cut_start_s", 1.0),
             "cut_for": ("cut_duration_s", 1.0)}


def parse_spec(text: str) -> FaultConfig:
    """``"drop=0.1,jitter_ms=20,duplicate=0.01,reorder=0.01"`` -> FaultConfig (keys: SPEC_KEYS)."""
    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or key not in SPEC_KEYS:
            raise ValueError(f"link faults {text!r}: {part!r} is not KEY=VALUE with KEY one of "
                             + ", ".join(SPEC_KEYS))
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"link faults {text!r}: {key}={value!r} is not a number") from None
        field_name, scale = SPEC_KEYS[key]
        values[field_name] = number * scale
    return FaultConfig(**values)


class ProxyThreads:
    """Fault proxies served by daemon threads (for ``mpflight fly --link-faults``).

    Each :meth:`start` puts a proxy in front of a loopback port and returns the proxy's port;
    the links' seeds are ``seed + k`` for the k-th proxy started.
    """

    def __init__(self, config: FaultConfig, seed: int) -> None:
        self.config, self.seed = config, seed
        self.proxies: dict[str, FaultProxy] = {}
        self._stop: list = []
        self._threads: list = []

    def start(self, name: str, target_port: int) -> int:
        import threading

        from contract.mavlink import LOOPBACK

        proxy = FaultProxy((LOOPBACK, 0), (LOOPBACK, target_port), self.config,
                           self.seed + len(self.proxies))
        self.proxies[name] = proxy
        thread = threading.Thread(target=proxy.run, kwargs={"stop": self._stop}, daemon=True,
                                  name=f"faults-{name}")
        thread.start()
        self._threads.append(thread)
        return proxy.address[1]

    def stop(self) -> None:
        self._stop.append(1)
        for thread in self._threads:
            thread.join(timeout=2.0)
        for proxy in self.proxies.values():
            proxy.close()

    def counters(self) -> dict:
        return {name: {"seed": p.seed, **p.counters()} for name, p in self.proxies.items()}


def summary(proxy: FaultProxy) -> str:
    """One line per direction: the seed and every counter."""
    lines = [f"seed={proxy.seed}"]
    for d, c in proxy.counters().items():
        lines.append(f"{d}: " + " ".join(f"{k}={v}" for k, v in sorted(c.items())))
    if proxy.errors:
        lines.append("errors: " + " ".join(f"{k}={v}" for k, v in sorted(proxy.errors.items())))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", required=True, metavar="[HOST:]PORT",
                        help="where the proxy listens (the client sends here; 0: any free port)")
    parser.add_argument("--target", required=True, metavar="[HOST:]PORT",
                        help="where the proxy forwards to")
    parser.add_argument("--drop", type=float, default=0.0, help="drop probability")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="fixed delay, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="extra delay U(0, jitter), ms")
    parser.add_argument("--duplicate", type=float, default=0.0, help="duplicate probability")
    parser.add_argument("--reorder", type=float, default=0.0, help="reorder probability")
    parser.add_argument("--corrupt", type=float, default=0.0, help="corruption probability")
    parser.add_argument("--corrupt-bits", type=int, default=1, help="flip 1..N bits (default 1)")
    parser.add_argument("--cut-at", type=float, default=None, metavar="S",
                        help="cut the link at this wall time (s since start)")
    parser.add_argument("--cut-for", type=float, default=0.0, metavar="S", help="cut duration, s")
    parser.add_argument("--only", choices=DIRECTIONS, default=None,
                        help="apply the faults in one direction only (the other passes clean)")
    parser.add_argument("--seed", type=int, default=None,
                        help="random seed (default: drawn from the OS, printed)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this wall time (default: until SIGTERM/SIGINT)")


def config_from(args: argparse.Namespace) -> FaultConfig:
    return FaultConfig(drop=args.drop, delay_s=args.delay_ms / 1000, jitter_s=args.jitter_ms / 1000,
                       duplicate=args.duplicate, reorder=args.reorder, corrupt=args.corrupt,
                       corrupt_bits=args.corrupt_bits, cut_start_s=args.cut_at,
                       cut_duration_s=args.cut_for)


def run(args: argparse.Namespace) -> int:
    import secrets

    from contract.mavlink import LOOPBACK, parse_address
    from companion.process import install_stop_handlers

    try:
        config = config_from(args)
        listen = parse_address(args.listen)
        target = parse_address(args.target)
    except ValueError as exc:
        print(f"mpflight faults: {exc}", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else secrets.randbits(32)
    clean = FaultConfig()
    up, down = config, config
    if args.only == "up":
        down = clean
    elif args.only == "down":
        up = clean
    try:
        proxy = FaultProxy(listen or (LOOPBACK, 0), target, up, seed, config_down=down)
    except OSError as exc:
        print(f"mpflight faults: cannot bind {args.listen}: {exc}", file=sys.stderr)
        return 1
    stop: list = []
    install_stop_handlers(stop)
    print(f"READY listen={proxy.address[1]} target={target[0]}:{target[1]} seed={seed}", flush=True)
    try:
        proxy.run(args.duration, stop)
    finally:
        proxy.close()
    print(summary(proxy), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mpflight.faults", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

