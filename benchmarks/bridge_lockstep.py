"""Lockstep real-time factor of the bridge with a trivial actuator client, and where the time goes.

Run: ``PYTHONPATH=. python benchmarks/bridge_lockstep.py [--duration 60] [--repeat 3] [--spin S]``.
Prints two tables; every number is measured in this run on this machine, the rounds interleaved
(free running, lockstep spinning, lockstep sleeping, parts, round trips, then again) so a change
of machine load hits all rows.

Loops (first table):

- JSBSim step: ``AerosondeFDM.step()`` alone;
- step + state: plus reading the truth (``FDMState``) every frame;
- hold-trim: the bridge loop with sensors and every MAVLink message encoded and sent, no peer;
- lockstep: the bridge as a separate process (``python -m sim_bridge``), this process answering
  every HIL_SENSOR with a HIL_ACTUATOR_CONTROLS (``sim_bridge.lockstep_client``, lean: it reads
  each frame's HIL_SENSOR time, CRC checked, and packs the answer).
  Twice: both sides waiting as they do by default (spinning ``lockstep.spin_s`` before
  sleeping, ``contract.wait``), and both sleeping in ``poll()`` at once (``--lockstep-spin 0``).

Two real-time factors per row: wall (simulated time / wall time: what a user sees; on a shared
machine it depends on the other load, which the header reports) and CPU (simulated time / CPU time
of the processes involved, bridge + client for lockstep: what an otherwise idle machine with a core
per process would approach; a spinning wait counts as CPU). The best of ``--repeat`` rounds is
reported.

Ceiling (second table): 100x real time at 120 Hz leaves 83.3 us a frame for everything, and in
lockstep the two processes run one after the other, so the bridge's frame work, the client's work
and one UDP round trip between two processes must fit in it together. Each part is timed alone in
this process (CPU time per frame), and the bridge's whole lockstep loop once with every
answer already waiting (:func:`answered_loop`: the parts plus the loop, its syscalls and the
cache misses between them); the round trip is a bare ping-pong with a child process using
datagrams of the lockstep's sizes, spinning and sleeping. What the measured lockstep costs beyond
the sum of the parts is the price of switching processes every frame (caches refilled).
"""
from __future__ import annotations

import argparse
import os
import re
import select
import socket
import subprocess
import sys
import time

from contract.wait import DEFAULT_SPIN_S, wait_readable

RATE = 120.0
BUDGET_100X_US = 1e6 / (100 * RATE)


def free_running(frames: int) -> list[tuple[str, float, float]]:
    """(name, wall frames/s, CPU frames/s) of the three in-process loops."""
    from sim_bridge.bridge import Bridge, start_vehicle
    from sim_bridge.mavlink_io import MavlinkLink
    from sim_bridge.scenario import Scenario

    sc = Scenario()
    fdm, tp = start_vehicle(sc)
    rows = []
    for name, body in (("JSBSim step", fdm.step), ("step + state", lambda: (fdm.step(), fdm.state()))):
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(frames):
            body()
        rows.append((name, frames / (time.perf_counter() - w0), frames / (time.process_time() - c0)))
    sink = MavlinkLink(("127.0.0.1", 0), None)
    link = MavlinkLink(("127.0.0.1", 0), sink.address)
    r = Bridge(sc, fdm, link, tp.controls, tp.theta, "hold-trim").run(frames / RATE)
    link.close()
    sink.close()
    rows.append(("hold-trim (sensors + MAVLink out)", r.frames / r.wall_s, r.frames / r.cpu_s))
    return rows


def lockstep(duration_s: float, controls, spin_s: float = DEFAULT_SPIN_S
             ) -> tuple[float, float, int, float, float]:
    """(wall frames/s, CPU frames/s, frames answered, bridge and client CPU us a frame) of one
    lockstep run, both sides spinning ``spin_s`` of each wait (``contract.wait``; 0: sleeping).
    Run it in a fresh process, as ``mpflight bench`` does: a client inside a big process pays
    for that process's objects (docs/bridge.md)."""
    from sim_bridge.frames import frame_time_us
    from sim_bridge.lockstep_client import LockstepClient

    client = LockstepClient(controls, spin_s=spin_s)
    bridge = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--duration", str(duration_s),
                               "--port", "127.0.0.1:0", "--target", f"127.0.0.1:{client.port}",
                               "--lockstep-spin", str(spin_s)],
                              stderr=subprocess.PIPE, text=True)
    try:
        client.serve(until_usec=0, idle_timeout_s=60.0)   # frame 0: the bridge is up
        c0 = time.process_time()
        client.serve(until_usec=frame_time_us(round(duration_s * RATE) - 1, RATE),
                     idle_timeout_s=10.0)
        client_cpu = time.process_time() - c0
    finally:
        _, err = bridge.communicate(timeout=60)
        client.close()
    m = re.search(r"simulated in ([0-9.]+) s wall .*?, ([0-9.]+) s CPU", err)
    if bridge.returncode != 0 or not m:
        raise SystemExit(f"bridge failed ({bridge.returncode}):\n{err}")
    frames = duration_s * RATE
    bridge_cpu = float(m.group(2))
    return (frames / float(m.group(1)), frames / (bridge_cpu + client_cpu), client.answers,
            bridge_cpu / frames * 1e6, client_cpu / frames * 1e6)


def _cpu_us(body, items) -> float:
    """CPU us per item of ``body(item)`` over ``items`` (one clock read around the loop)."""
    c0 = time.process_time()
    for item in items:
        body(item)
    return (time.process_time() - c0) / len(items) * 1e6


def parts(frames: int) -> tuple[dict[str, float], int, int]:
    """CPU us a frame of each part of a lockstep frame, each timed alone over ``frames`` frames
    of a trimmed flight (states, datagrams and answers recorded first), and the mean sizes
    (bytes) of a frame's datagram and of the answer.

    Bridge: physics step, state read, sensors + encoding of the frame's messages (nothing
    sent), decoding the answer (the link's lockstep fast path), setting the controls. Client: finding the frame's HIL_SENSOR and
    reading its time (CRC checked, the lean client's path), building and encoding the answer."""
    from sim_bridge.bridge import start_vehicle
    from sim_bridge.frames import FrameEncoder
    from sim_bridge.lockstep_client import LockstepClient, hil_sensor_frames
    from sim_bridge.mavlink_io import MavlinkLink, decode_actuator_controls, mavlink2
    from sim_bridge.scenario import Scenario

    class Keep(MavlinkLink):
        datagrams: list[bytes] = []

        def flush(self) -> None:
            self.datagrams.append(b"".join(self._queued))
            self._queued.clear()

    sc = Scenario()
    fdm, tp = start_vehicle(sc)
    states = []
    for _ in range(frames):
        states.append(fdm.state())
        fdm.step()
    link = Keep(("127.0.0.1", 0), None)
    enc = FrameEncoder(sc, link)
    client = LockstepClient(tp.controls)
    parser = mavlink2.MAVLink(None)
    ks = list(range(frames))
    t = {"state read": _cpu_us(lambda k: fdm.state(), ks),
         "sensors + encode": _cpu_us(lambda k: enc.send_frame(k, states[k]), ks)}
    sensors = [parser.decode(bytearray(hil_sensor_frames(d)[-1])) for d in link.datagrams]

    def answer(m):
        return client.answer_bytes(m.time_usec)
    answers = [answer(m) for m in sensors]
    commands = [decode_actuator_controls(a).controls[:4] for a in answers]
    t["answer decode"] = _cpu_us(decode_actuator_controls, answers)
    t["set controls"] = _cpu_us(fdm.set_controls, commands)
    t["physics step"] = _cpu_us(lambda k: fdm.step(), ks)
    t["client: HIL_SENSOR time (CRC checked)"] = _cpu_us(
        lambda d: client._messages(parser, d), link.datagrams)
    t["client: answer encode"] = _cpu_us(answer, sensors)
    sizes = (sum(map(len, link.datagrams)) // frames, sum(map(len, answers)) // frames)
    client.close()
    link.close()
    return t, *sizes


def answered_loop(frames: int) -> float:
    """CPU us a frame of the bridge's own lockstep loop (``Bridge.run``: state read, sensors,
    encoding, ``sendto``, the wait's poll, ``recv`` and decode of the answer, controls, wind,
    step) with every answer already waiting: a second socket of this process sends each frame's
    answer (pre-encoded, the command changing every 6th frame as the companion's does) when the
    frame is flushed, and that send's CPU is left out. The bridge's critical path in lockstep."""
    import numpy as np

    from sim_bridge.bridge import Bridge, start_vehicle
    from sim_bridge.frames import frame_time_us
    from sim_bridge.lockstep_client import LockstepClient
    from sim_bridge.mavlink_io import MavlinkLink
    from sim_bridge.scenario import Scenario

    sc = Scenario()
    fdm, tp = start_vehicle(sc)
    client = LockstepClient(tp.controls)
    rng = np.random.default_rng(6)
    answers = []
    for k in range(frames):
        if k % 6 == 0:
            client.controls[:4] = (tp.controls + 0.02 * rng.standard_normal(4)).tolist()
        answers.append(client.answer_bytes(frame_time_us(k, RATE)))
    sending = [0.0]

    class Answered(MavlinkLink):
        k = 0

        def flush(self) -> None:
            super().flush()
            c0 = time.process_time()
            if self.k < frames:
                client.sock.sendto(answers[self.k], bridge_address)
            self.k += 1
            sending[0] += time.process_time() - c0

    link = Answered(("127.0.0.1", 0), ("127.0.0.1", client.port))
    bridge_address = link.address
    r = Bridge(sc, fdm, link, tp.controls, tp.theta, "lockstep").run(frames / RATE)
    link.close()
    client.close()
    return (r.cpu_s - sending[0]) / r.frames * 1e6


def _echo(port: int, spin_s: float) -> None:
    """Child of :func:`round_trip`: answer each datagram with one of the size it names, waiting
    as the lockstep peers do (``contract.wait``, spinning ``spin_s``)."""
    sock, poller = _bound(port)
    while wait_readable(poller, 5.0, spin_s):
        data, peer = sock.recvfrom(65535)
        sock.sendto(bytes(data[0]), peer)


def _bound(port: int) -> tuple[socket.socket, select.poll]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.setblocking(False)
    poller = select.poll()
    poller.register(sock, select.POLLIN)
    return sock, poller


def round_trip(n: int, out_bytes: int, back_bytes: int, spin_s: float) -> tuple[float, float]:
    """(wall us, CPU us of this side) of a bare UDP round trip with a child process: a datagram
    of ``out_bytes`` there, ``back_bytes`` back, ``n`` times, both sides waiting as the lockstep
    peers do with ``spin_s``."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    child = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--echo", str(port),
                              "--spin", str(spin_s)])
    sock, poller = _bound(0)
    msg = bytes([min(back_bytes, 255)]) + bytes(max(out_bytes - 1, 0))
    try:
        for _ in range(200):                        # until the child listens
            sock.sendto(msg, ("127.0.0.1", port))
            if wait_readable(poller, 0.05):
                sock.recvfrom(65535)
                break
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            sock.sendto(msg, ("127.0.0.1", port))
            if not wait_readable(poller, 5.0, spin_s):
                raise SystemExit("round trip: the echo child stopped answering")
            sock.recvfrom(65535)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    finally:
        sock.close()
        child.wait(timeout=30)
    return wall / n * 1e6, cpu / n * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=int, default=3, help="rounds; the best of each row is reported")
    p.add_argument("--spin", type=float, default=DEFAULT_SPIN_S,
                   help="lockstep.spin_s of both sides (default %(default)s s)")
    p.add_argument("--echo", type=int, default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.echo is not None:
        _echo(a.echo, a.spin)
        return 0
    from sim_bridge.scenario import Scenario
    from sim_bridge.trim import trim

    frames = round(a.duration * RATE)
    load = os.getloadavg()[0]
    controls = trim(lat_deg=Scenario().start.lat_deg).controls
    free, ls, asleep, part, trips, trips_asleep = [], [], [], [], [], []
    for _ in range(a.repeat):
        free.append(free_running(frames))
        ls.append(lockstep(a.duration, controls, a.spin))
        asleep.append(lockstep(a.duration, controls, 0.0))
        part.append(parts(min(frames, 2400)))
        part[-1][0]["bridge loop, lockstep, answers waiting (CPU)"] = answered_loop(frames)
        sizes = part[-1][1], part[-1][2]
        trips.append(round_trip(min(frames, 5000), *sizes, a.spin))
        trips_asleep.append(round_trip(min(frames, 5000), *sizes, 0.0))
    rows = [(name, max(r[i][1] for r in free), max(r[i][2] for r in free))
            for i, (name, _, _) in enumerate(free[0])]
    rows.append((f"lockstep, trivial client, spin {a.spin * 1e3:g} ms", max(x[0] for x in ls),
                 max(x[1] for x in ls)))
    rows.append(("lockstep, trivial client, no spin", max(x[0] for x in asleep),
                 max(x[1] for x in asleep)))
    print(f"bridge benchmark: {a.duration:g} s simulated at {RATE:g} Hz, best of {a.repeat}, "
          f"{os.cpu_count()} CPUs, load average {load:.2f} before / {os.getloadavg()[0]:.2f} after")
    print(f"{'loop':40}{'frames/s':>10}{'x real time':>13}{'CPU frames/s':>14}{'x real time':>13}")
    for name, wall_fps, cpu_fps in rows:
        print(f"{name:40}{wall_fps:>10.0f}{wall_fps / RATE:>13.1f}{cpu_fps:>14.0f}"
              f"{cpu_fps / RATE:>13.1f}")
    bridge_us, client_us = min(x[3] for x in ls), min(x[4] for x in ls)
    print(f"lockstep frames answered per run: {[x[2] for x in ls + asleep]}; CPU a frame "
          f"(spinning counts as CPU): bridge {bridge_us:.1f} us, client {client_us:.1f} us "
          f"(best spinning runs); lockstep spinning / sleeping, wall: "
          f"{max(x[0] for x in ls) / max(x[0] for x in asleep):.2f}")
    print_ceiling(part, trips, trips_asleep, 1e6 / max(x[0] for x in ls),
                  1e6 / max(x[0] for x in asleep))
    return 0


def print_ceiling(part, trips, trips_asleep, wall_us: float, wall_asleep_us: float) -> None:
    """The second table: the 100x budget, each part's cost (best round), the sum, the measured."""
    names = list(part[0][0])
    best = {n: min(p[0][n] for p in part) for n in names}
    trip, trip_asleep = min(t[0] for t in trips), min(t[0] for t in trips_asleep)
    bridge = sum(v for n, v in best.items() if not n.startswith(("client", "bridge loop")))
    client = sum(v for n, v in best.items() if n.startswith("client"))
    print(f"\nceiling: 100x real time at {RATE:g} Hz = {BUDGET_100X_US:.1f} us a frame for bridge, "
          f"client and the exchange together (lockstep is serial); datagrams {part[0][1]} B "
          f"out, {part[0][2]} B back")
    print(f"{'part (CPU us a frame, timed alone; round trips wall)':56}{'us':>8}"
          f"{'x real time alone':>20}")
    lines = [(n, v) for n, v in best.items()]
    lines += [("bridge work (sum)", bridge), ("client work (sum)", client),
              ("bare UDP round trip, 2 processes, spinning", trip),
              ("bare UDP round trip, 2 processes, sleeping", trip_asleep),
              ("sum: bridge + client + spinning round trip", bridge + client + trip),
              ("measured lockstep, spinning: wall a frame", wall_us),
              ("sum: bridge + client + sleeping round trip", bridge + client + trip_asleep),
              ("measured lockstep, sleeping: wall a frame", wall_asleep_us)]
    for name, us in lines:
        print(f"{name:56}{us:>8.1f}{1e6 / us / RATE:>20.1f}")
    print(f"beyond the parts (caches refilled after each switch of process): spinning "
          f"{wall_us - bridge - client - trip:.1f} us a frame, sleeping "
          f"{wall_asleep_us - bridge - client - trip_asleep:.1f} us")


if __name__ == "__main__":
    sys.exit(main())
