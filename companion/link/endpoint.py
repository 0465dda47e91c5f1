"""A non-blocking UDP MAVLink endpoint: bytes in and out, nothing else.

It binds to 127.0.0.1 by default and sends to a default remote (127.0.0.1:14550, where ground
stations listen for PX4 and ArduPilot SITL) and to every address valid MAVLink has come from
(the last 8), so a GCS that connects from elsewhere is answered. Each datagram is parsed with pymavlink on its own (a
frame cut off at the end of a datagram is dropped and counted, never glued to the next one).
:meth:`UdpEndpoint.receive` returns ``Received(raw, msg, addr)`` triples: the exact bytes of each
frame for the logger, and the decoded message. Malformed input (stray bytes, bad CRC, unknown
message ids, truncated frames) is counted in :attr:`UdpEndpoint.counters` and skipped; it never
raises. The endpoint keeps no time and does no protocol work.
"""
from __future__ import annotations

import errno
import socket
from collections import Counter
from typing import Iterator, NamedTuple

from contract.framing import decode_frames_v2
from contract.mavlink import DEFAULT_GCS_PORT, LOOPBACK
from companion.link.wire import Message, make_mav, mavlink2

Address = tuple[str, int]
MAX_DATAGRAM = 65535
#: per-sender parser states kept (oldest dropped first) and remotes learned besides the default
MAX_PARSERS = 64
MAX_LEARNED_REMOTES = 8
_Unknown = mavlink2.MAVLink_unknown


class Received(NamedTuple):
    """One decoded inbound frame: its exact bytes, the message, and who sent it (a named tuple:
    built for every frame, and cheaper to build than a frozen dataclass)."""
    raw: bytes
    msg: Message
    addr: Address


#: ``_new_tuple(Received, (raw, msg, addr))``: what ``Received(raw, msg, addr)`` does, without
#: the Python frame of the named tuple's generated ``__new__`` (once a frame)
_new_tuple = tuple.__new__


def _classify(bad: Message) -> str:
    reason = str(getattr(bad, "reason", ""))
    if "CRC" in reason:
        return "crc_errors"
    if "prefix" in reason:
        return "bad_bytes"
    return "malformed"


class Parser:
    """Per-datagram MAVLink 2/1 parsing with counters (shared by endpoint and fuzz tests).

    With ``signing_key`` (32 bytes) every sender's parser verifies MAVLink 2 signatures
    (``companion.link.signing``); each sender has its own replay timestamps, so a stranger's
    frames cannot push a genuine sender's timestamp. Unsigned and wrongly signed messages are
    still returned, marked unsigned (``msg._signed`` False), and counted (``unsigned``,
    ``bad_signatures``); ``GcsLink`` refuses the commanding ones.
    """

    def __init__(self, signing_key: bytes | None = None) -> None:
        self._mav: dict[Address, mavlink2.MAVLink] = {}
        self.counters: Counter[str] = Counter()
        self._key = signing_key

    def parse(self, data: bytes, addr: Address = ("", 0)) -> list[Received]:
        """Decode every complete, valid frame in ``data``; count and skip the rest."""
        mav = self._mav.get(addr)
        if mav is None:
            if len(self._mav) >= MAX_PARSERS:
                del self._mav[next(iter(self._mav))]
                self.counters["parsers_dropped"] += 1
            mav = self._mav[addr] = make_mav(0, 0)
            if self._key is not None:
                from companion.link.signing import setup_signing
                setup_signing(mav, self._key, sign_outgoing=False)
        counters = self.counters
        counters["datagrams"] += 1
        counters["bytes"] += len(data)
        pairs = decode_frames_v2(mav, data) if self._key is None else None
        if pairs is not None:   # the common case: whole plain frames, no BAD_DATA possible
            out = [_new_tuple(Received, (bytes(frame), msg, addr)) for frame, msg in pairs
                   if type(msg) is not _Unknown]
            if out:
                counters["messages"] += len(out)
            if len(out) != len(pairs):
                counters["unknown_ids"] += len(pairs) - len(out)
            return out
        msgs = self._parse_bytes(mav, data)
        out = []
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                key = _classify(msg)
                self.counters[key] += len(msg.get_msgbuf()) if key == "bad_bytes" else 1
            elif kind.startswith("UNKNOWN_"):
                self.counters["unknown_ids"] += 1
            else:
                self.counters["messages"] += 1
                if self._key is not None:
                    self._count_signature(msg)
                out.append(Received(bytes(msg.get_msgbuf()), msg, addr))
        return out

    def _parse_bytes(self, mav: mavlink2.MAVLink, data: bytes) -> list[Message]:
        """pymavlink's robust byte parser over one datagram, then its stream state reset."""
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on garbage
            self.counters["parser_exceptions"] += 1
            msgs = []
        leftover = mav.buf_len()
        if leftover:
            self.counters["truncated_bytes"] += leftover
        # reset the stream state: datagrams are independent
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return msgs

    def _count_signature(self, msg: Message) -> None:
        if msg.get_signed():
            self.counters["signed"] += 1
        elif msg.get_header().incompat_flags & mavlink2.MAVLINK_IFLAG_SIGNED:
            self.counters["bad_signatures"] += 1
        else:
            self.counters["unsigned"] += 1


class UdpEndpoint:
    """Non-blocking UDP socket speaking MAVLink (see module docstring)."""

    def __init__(self, bind: Address = (LOOPBACK, 0),
                 remote: Address | None = (LOOPBACK, DEFAULT_GCS_PORT), *,
                 signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(bind)
        self.default_remote = remote
        self.learned: list[Address] = []
        self.parser = Parser(signing_key)
        self.counters = self.parser.counters
        self._remotes = self._all_remotes()   # what send() sends to, rebuilt when one is learnt

    @property
    def remotes(self) -> list[Address]:
        """Where :meth:`send` sends: the default remote, then the learned ones."""
        return list(self._remotes)

    def _all_remotes(self) -> tuple[Address, ...]:
        first = (self.default_remote,) if self.default_remote is not None else ()
        return first + tuple(a for a in self.learned if a != self.default_remote)

    def _learn(self, addr: Address) -> None:
        """Remember a sender of valid MAVLink (garbage does not earn telemetry)."""
        if addr in self.learned:
            return
        if len(self.learned) >= MAX_LEARNED_REMOTES:
            self.learned.pop(0)
            self.counters["remotes_dropped"] += 1
        self.learned.append(addr)
        self._remotes = self._all_remotes()

    def knows(self, addr: Address) -> bool:
        """Whether :meth:`send` sends to ``addr`` already."""
        return addr in self._remotes

    @property
    def address(self) -> Address:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, max_datagrams: int = 1024) -> list[Received]:
        """Read what is waiting (without blocking) and decode it."""
        return [r for data, addr in self.read(max_datagrams) for r in self.decode(data, addr)]

    def read(self, max_datagrams: int = 1024) -> Iterator[tuple[bytes, Address]]:
        """The datagrams waiting (without blocking), not decoded yet (:meth:`decode` them),
        each yielded as soon as it is read."""
        for _ in range(max_datagrams):
            try:
                yield self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return
            except ConnectionResetError:   # ICMP port unreachable from an earlier send
                self.counters["icmp_errors"] += 1

    def decode(self, data: bytes, addr: Address) -> list[Received]:
        """The valid messages of one datagram from ``addr`` (a sender of one is learnt)."""
        decoded = self.parser.parse(data, addr)
        if decoded:
            self._learn(addr)
        return decoded

    def send(self, data: bytes) -> None:
        """Send one frame to every known remote; errors are counted, not raised."""
        for addr in self._remotes:
            try:
                self.sock.sendto(data, addr)
                self.counters["frames_sent"] += 1
            except BlockingIOError:
                self.counters["send_dropped"] += 1
            except OSError as err:
                self.counters["send_dropped" if err.errno == errno.ENOBUFS else "send_errors"] += 1

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "UdpEndpoint":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
