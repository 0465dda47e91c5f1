"""A trivial lockstep peer for the bridge: answers every HIL_SENSOR with fixed controls.

Stands in for the companion in tests and benchmarks: it binds a UDP port, learns the bridge's
address from the first datagram, and answers each new HIL_SENSOR frame with one
HIL_ACTUATOR_CONTROLS echoing its ``time_usec`` (lockstep flag set, armed). It can keep the raw
payload bytes of every message it receives, per message type, to compare runs byte for byte.

Unless it keeps messages or has an ``on_message`` callback it is lean, as a peer that needs only
each frame's time would be: it walks the datagram's MAVLink 2 frames by their length bytes and,
of the HIL_SENSOR frames only, checks the CRC and reads ``time_usec`` (the payload's first field,
``contract.framing.PlainV2Codec.unpack``);
a datagram it cannot walk exactly (a bad length, garbage) goes to the full parser. The answer
is packed with the bridge's encoder (``sim_bridge.mavlink_io.encode_values``: the bytes
pymavlink's ``pack`` gives).
"""
from __future__ import annotations

import select
import socket
import time
from collections import defaultdict
from typing import Callable, NamedTuple, Sequence

import contract.mavlink as contract
from contract.framing import codec, hil_sensor_frames
from contract.wait import DEFAULT_SPIN_S, wait_readable
from pymavlink.dialects.v20 import common as mavlink2
from sim_bridge.mavlink_io import encode_values

__all__ = ["LockstepClient", "hil_sensor_frames"]

_HIL_SENSOR_ID = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
_HIL_SENSOR = codec(_HIL_SENSOR_ID)
_ACTUATORS = mavlink2.MAVLink_hil_actuator_controls_message


class SensorStamp(NamedTuple):
    """A HIL_SENSOR of which the lean client read only the time (its CRC checked)."""
    time_usec: int

    @staticmethod
    def get_type() -> str:
        return "HIL_SENSOR"


class LockstepClient:
    """Answers the bridge's frames; ``controls`` are [ail, elev, rud, thr] (contract order)."""

    def __init__(self, controls: Sequence[float], bind: tuple[str, int] = (contract.LOOPBACK, 0),
                 keep: Sequence[str] = (), on_message: Callable | None = None,
                 drop_first_answer_to: Sequence[int] = (), stop_answering_at: int | None = None,
                 spin_s: float = DEFAULT_SPIN_S) -> None:
        """``keep``: message types whose payloads and messages are kept; ``on_message(m)`` is
        called for every message; the first answer to each frame stamped in
        ``drop_first_answer_to`` is not sent (a lost datagram); from the frame stamped
        ``stop_answering_at`` on nothing is answered (a dead companion), messages still read;
        ``spin_s``: see :meth:`serve`."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)
        self.spin_s = spin_s
        self.controls = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        self.mav = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_AUTOPILOT)
        self.keep = set(keep)
        self.payloads: dict[str, list[bytes]] = defaultdict(list)
        self.messages: dict[str, list] = defaultdict(list)
        self.on_message = on_message
        self.bridge: tuple[str, int] | None = None
        self.last_answered: int | None = None
        self.answers = 0
        self.duplicates = 0
        self._drop = set(drop_first_answer_to)
        self._stop_at = stop_answering_at

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    def answer(self, time_usec: int) -> None:
        """Send the HIL_ACTUATOR_CONTROLS for the frame stamped ``time_usec``."""
        self.sock.sendto(self.answer_bytes(time_usec), self.bridge)
        self.answers += 1

    def answer_bytes(self, time_usec: int) -> bytes:
        """The HIL_ACTUATOR_CONTROLS frame answering ``time_usec`` (lockstep flag, armed), next
        in the client's sequence: ``msg.pack(mav)``'s bytes, packed from the values in wire
        order (time_usec, flags, controls[16], mode)."""
        return encode_values(_ACTUATORS, self.mav, time_usec, contract.LOCKSTEP_FLAG,
                             *self.controls, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    def _messages(self, parser: mavlink2.MAVLink, data: bytes) -> list:
        """The messages of a datagram the client looks at (lean: the stamps of its HIL_SENSORs
        whose CRC holds; a corrupted frame has nothing to answer)."""
        if not (self.keep or self.on_message):
            frames = hil_sensor_frames(data)
            if frames is not None:   # time_usec is HIL_SENSOR's first payload field
                return [SensorStamp(t[0]) for t in map(_HIL_SENSOR.unpack, frames)
                        if t is not None]
        return parser.parse_buffer(data) or []

    def serve(self, until_usec: int | None = None, idle_timeout_s: float = 5.0) -> None:
        """Answer frames until one stamped >= ``until_usec`` was answered, or the bridge has
        been silent for ``idle_timeout_s`` (wall clock; it ended). Each wait spins its first
        ``spin_s`` (:mod:`contract.wait`), as the companion's does."""
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        while True:
            if not wait_readable(self._poll, idle_timeout_s, self.spin_s):
                return
            try:
                data, peer = self.sock.recvfrom(65535)
            except OSError:        # an ICMP error from an earlier send: not a datagram
                continue
            self.bridge = peer
            for m in self._messages(parser, data):
                name = m.get_type()
                if name in self.keep:
                    self.payloads[name].append(bytes(m.get_payload()))
                    self.messages[name].append(m)
                if self.on_message is not None:
                    self.on_message(m)
                if name != "HIL_SENSOR":
                    continue
                if self.last_answered is not None and m.time_usec <= self.last_answered:
                    self.duplicates += 1   # a re-sent frame: answer it again, idempotently
                done = until_usec is not None and m.time_usec >= until_usec
                if self._stop_at is not None and m.time_usec >= self._stop_at:
                    pass
                elif m.time_usec in self._drop:
                    self._drop.discard(m.time_usec)
                else:
                    self.answer(m.time_usec)
                self.last_answered = m.time_usec
                if done:
                    return


def _main() -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=contract.DEFAULT_COMPANION_PORT)
    p.add_argument("--controls", type=float, nargs=4, default=(0.0, 0.0, 0.0, 0.0),
                   metavar=("AIL", "ELEV", "RUD", "THR"))
    p.add_argument("--idle-timeout", type=float, default=5.0)
    a = p.parse_args()
    client = LockstepClient(a.controls, bind=(contract.LOOPBACK, a.port))
    t0 = time.perf_counter()
    client.serve(idle_timeout_s=a.idle_timeout)
    print(f"answered {client.answers} frames ({client.duplicates} re-sent) in "
          f"{time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
