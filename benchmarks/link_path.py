"""The companion's per-frame MAVLink path: lean decode and answer framing against pymavlink's.

    PYTHONPATH=. python benchmarks/link_path.py [--calls 20000] [--rounds 7] [--loop 30]

Prints one table, every number measured in this run (the header reports the machine's load):
CPU microseconds per call (``time.process_time``) of

- decoding one frame of each of the main message types the bridge sends the companion every
  simulated second (HIL_SENSOR 120 Hz, ATTITUDE and HIL_STATE_QUATERNION 50 Hz, ...), by pymavlink's
  ``MAVLink.decode`` (what ``contract.framing`` used before) and by ``PlainV2Codec.decode``;
- framing the lockstep answer (HIL_ACTUATOR_CONTROLS, 120 Hz): pymavlink's ``*_encode`` +
  ``pack`` against ``PlainV2Codec.pack`` from the payload struct;

the two sides of a row measured in alternating batches (``--rounds`` each, the least CPU kept:
the load of a shared machine only adds time), their ratio, and the CPU milliseconds a simulated
second of the default loop spends on each at the rates in the first column.

With ``--loop S``: the bridge's datagrams of S simulated seconds of the in-process loop
(``tests/inprocess_loop.py``, default mission) are recorded, then fed to fresh cores, timing
``Parser.parse`` and ``Core.handle`` apart, with the control step stubbed out (its navigator and
autopilot are not the link's cost) and without and with a deferred log (its queued writes
dropped): the companion's own per-frame MAVLink path, in CPU ms per simulated second (least of
``--rounds``). ``--loop-only`` skips the table, so the script can time an older source tree
that has no lean codec (``PYTHONPATH=<tree> python benchmarks/link_path.py --loop 30
--loop-only``, from this tree).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

# appended, not inserted: with --loop-only, PYTHONPATH may name another tree to time
sys.path.append(str(Path(__file__).resolve().parents[1]))

from companion.link.wire import make_mav, pack  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

CONTROLS = [0.1, -0.2, 0.0, 0.6] + [0.0] * 12


def _frames() -> list[tuple[str, float, bytes]]:
    """(name, frames per simulated second, frame) of the bridge's messages, sample values."""
    mav = make_mav(1, 200)
    return [
        ("HIL_SENSOR", 120, pack(mav, mav.hil_sensor_encode(
            1_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.5, 420.0,
            15.0, 0x1FFF))),
        ("ATTITUDE", 50, pack(mav, mav.attitude_encode(1000, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03))),
        ("HIL_STATE_QUATERNION (truth)", 50, pack(mav, mav.hil_state_quaternion_encode(
            1_000_000, [0.99, 0.01, 0.02, 0.1], 0.01, 0.02, 0.03, 520_000_000, 100_000_000,
            450_000, 2300, 10, -20, 2300, 2300, 0, 0, -981))),
        ("HIL_GPS", 5, pack(mav, mav.hil_gps_encode(
            1_000_000, 3, 520_000_000, 100_000_000, 450_000, 100, 100, 2300, 2300, 10, -20,
            4500, 12))),
        ("HIL_ACTUATOR_CONTROLS (the bridge parsing the answer)", 120, pack(
            make_mav(), make_mav().hil_actuator_controls_encode(1_000_000, CONTROLS, 128, 1))),
    ]


def _cpu_us(fn, calls: int) -> float:
    t0 = time.process_time()
    for _ in range(calls):
        fn()
    return 1e6 * (time.process_time() - t0) / calls


def _pair(old, new, calls: int, rounds: int) -> tuple[float, float]:
    """Least CPU us per call of ``old`` and ``new``, measured in alternating batches."""
    best_old = best_new = math.inf
    for _ in range(rounds):
        best_old = min(best_old, _cpu_us(old, calls))
        best_new = min(best_new, _cpu_us(new, calls))
    return best_old, best_new


def loop_path(sim_s: float, rounds: int) -> dict[str, float]:
    """CPU ms per simulated second of ``Parser.parse`` and of ``Core.handle`` (control step
    stubbed; log None, then deferred with its writes dropped), least of ``rounds``."""
    import tempfile

    from companion.controllers import PidController
    from companion.flight.mission_files import load_mission
    from companion.link.endpoint import Parser
    from companion.logger import FlightLog
    from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, encoder, link = bridge_for(mission)
    grams: list[bytes] = []
    flush = link.flush

    def record() -> None:
        flush()
        grams.append(link.datagram)
    link.flush = record
    run_frames(started_core(mission), fdm, encoder, link, int(sim_s * sc.physics_rate_hz))
    best = {"parse": math.inf, "handle, no log": math.inf, "handle, log deferred": math.inf}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            for logged in (False, True):
                log = FlightLog(f"{tmp}/{k}.mcap", metadata={}, defer=True) if logged else None
                core = started_core(mission, PidController(), None, log)
                core._control_step = lambda t_us: None
                parser = Parser()
                t0 = time.process_time()
                parsed = [parser.parse(g) for g in grams]
                t1 = time.process_time()
                for received in parsed:
                    for r in received:
                        core.handle(r.raw, r.msg, "bridge")
                    if log is not None:
                        log._pending.clear()
                t2 = time.process_time()
                best["parse"] = min(best["parse"], t1 - t0)
                key = "handle, log deferred" if logged else "handle, no log"
                best[key] = min(best[key], t2 - t1)
                if log is not None:
                    log.close()
    return {k: 1000 * v / sim_s for k, v in best.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="calls a batch")
    ap.add_argument("--rounds", type=int, default=7, help="alternating batches a side")
    ap.add_argument("--loop", type=float, default=0.0,
                    help="also time parse + handle over this many simulated seconds")
    ap.add_argument("--loop-only", action="store_true", help="only the --loop timing")
    args = ap.parse_args()
    if not args.loop_only:
        table(args.calls, args.rounds)
    if args.loop > 0:
        rounds = max(1, args.rounds // 2)
        print(f"\ncompanion per-frame path over {args.loop:.0f} s of the loop's datagrams, CPU ms "
              f"per simulated second (least of {rounds}), load average {os.getloadavg()[0]:.2f}:")
        for name, ms in loop_path(args.loop, rounds).items():
            print(f"{name:40} {ms:8.2f}")
    return 0


def table(calls: int, rounds: int) -> None:
    """The per-call table of the module docstring."""
    from contract.framing import codec

    load0 = os.getloadavg()[0]
    rows = []
    decoder = make_mav(0, 0)
    for name, rate, frame in _frames():
        lean = codec(frame[7] | frame[8] << 8 | frame[9] << 16)
        old, new = _pair(lambda: decoder.decode(bytearray(frame)), lambda: lean.decode(frame),
                         calls, rounds)
        rows.append((f"decode {name}", rate, old, new))
    cls = M.MAVLink_hil_actuator_controls_message
    answer, mav_old, mav_new = codec(cls.id), make_mav(), make_mav()
    old, new = _pair(
        lambda: pack(mav_old, mav_old.hil_actuator_controls_encode(1, CONTROLS, 128, 1)),
        lambda: answer.pack(mav_new, cls.unpacker.pack(1, 1, *CONTROLS, 128),
                            (1, CONTROLS, 128, 1)),
        calls, rounds)
    rows.append(("frame the answer HIL_ACTUATOR_CONTROLS", 120, old, new))
    print(f"companion MAVLink path, CPU us per call (process_time, least of {rounds} "
          f"alternating batches of {calls}), {os.cpu_count()} CPUs, load average "
          f"{load0:.2f} before / {os.getloadavg()[0]:.2f} after")
    print(f"{'call':62} {'per sim s':>9} {'pymavlink':>9} {'lean':>7} {'ratio':>6} "
          f"{'ms/sim s before':>15} {'after':>6}")
    total_old = total_new = 0.0
    for name, rate, old, new in rows:
        total_old += rate * old / 1000
        total_new += rate * new / 1000
        print(f"{name:62} {rate:9.0f} {old:9.2f} {new:7.2f} {old / new:5.2f}x "
              f"{rate * old / 1000:15.3f} {rate * new / 1000:6.3f}")
    print(f"{'total':62} {'':9} {'':9} {'':7} {total_old / total_new:5.2f}x "
          f"{total_old:15.3f} {total_new:6.3f}")


if __name__ == "__main__":
    sys.exit(main())
