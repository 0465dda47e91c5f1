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

With ``--frame S``: the companion's whole per-frame work besides control, over the recorded
datagrams of S simulated seconds (default mission, seed 1, 8 m/s wind): ``Parser.parse``, then
``Core.handle`` with the MPC autopilot, the MHE wind estimator and a deferred ``FlightLog``
drained after each datagram (its writes done: the MCAP file is written) and closed, in CPU ms per
simulated second, parted into parse, handle (minus the wind estimator and the control step:
``MpcController.step`` and ``Navigator.update``, timed by wrappers and taken out), wind
(``on_frame`` + ``estimate``) and the log's drains; the control step is printed apart. With
``--against TREE`` the same is run alternately in this tree and in TREE (another checkout, e.g.
``git worktree add /tmp/base main``), each in a fresh process (``--rounds`` each, least CPU
kept), on the same recorded datagrams, and the two are compared; ``--frame-log PATH`` keeps each
side's log for a comparison of their messages. It prints only that table.

Instruction counts (deterministic, whatever the machine's load): the per-frame loop runs inside
``functools.reduce`` and the control step inside ``operator.call``, so callgrind can count the
first without the second::

    python benchmarks/link_path.py --record 11 /tmp/grams.pkl
    valgrind --tool=callgrind --toggle-collect=functools_reduce --toggle-collect=_operator_call \
        python benchmarks/link_path.py --frame-child /tmp/grams.pkl /tmp/x.mcap

(``Collected`` is the count; run it with each tree on PYTHONPATH. Under valgrind the log flushes
every wall second, so its chunk compression weighs more than in a normal run.)
"""
from __future__ import annotations

import argparse
import functools
import math
import operator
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


def _datagrams(sim_s: float, parts=None, wind_speed: float = 0.0) -> list[bytes]:
    """The bridge's datagrams of ``sim_s`` simulated seconds of the in-process loop
    (``tests/inprocess_loop.py``, default mission, seed 1), the core started with
    ``parts()``'s (controller, wind source) (None: the default core)."""
    from companion.flight.mission_files import load_mission
    from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, encoder, link = bridge_for(mission, wind_speed=wind_speed)
    grams: list[bytes] = []
    flush = link.flush

    def record() -> None:
        flush()
        grams.append(link.datagram)
    link.flush = record
    core = started_core(mission, *(parts() if parts else ()))
    run_frames(core, fdm, encoder, link, int(sim_s * sc.physics_rate_hz))
    return grams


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
    from tests.inprocess_loop import DEFAULT_MISSION, started_core

    mission = load_mission(DEFAULT_MISSION)
    grams = _datagrams(sim_s)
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


FRAME_PARTS = ("parse", "handle", "wind", "drain", "control")


def frame_path(grams_path: str, log_path: str) -> dict[str, float]:
    """CPU ms per simulated second of the parts of ``--frame`` (module docstring), one pass."""
    import pickle

    from contract.threads import one_blas_thread
    one_blas_thread()
    from companion.controllers import MpcController
    from companion.flight.mission_files import load_mission
    from companion.link.endpoint import Parser
    from companion.logger import FlightLog
    from companion.wind_source import make_wind_source
    from tests.inprocess_loop import DEFAULT_MISSION, started_core

    with open(grams_path, "rb") as f:
        grams = pickle.load(f)
    clock = time.process_time
    log = FlightLog(log_path, metadata={"benchmark": "link_path --frame"}, defer=True)
    controller, wind = MpcController(), make_wind_source("mhe")
    core = started_core(load_mission(DEFAULT_MISSION), controller, wind, log)
    spent = dict.fromkeys(FRAME_PARTS, 0.0)

    def timed(obj, name: str, part: str) -> None:
        fn = getattr(obj, name)
        # the control step through operator.call: callgrind's toggle (module docstring)
        through = operator.call if part == "control" else (lambda f, *a, **k: f(*a, **k))

        def call(*a, **k):
            t0 = clock()
            try:
                return through(fn, *a, **k)
            finally:
                spent[part] += clock() - t0
        setattr(obj, name, call)
    timed(controller, "step", "control")
    timed(core.nav, "update", "control")
    timed(wind, "on_frame", "wind")
    timed(wind, "estimate", "wind")
    parser = Parser()

    def frame(_: None, g: bytes) -> None:
        t0 = clock()
        received = parser.parse(g)
        t1 = clock()
        for r in received:
            core.handle(r.raw, r.msg, "bridge")
        t2 = clock()
        log.drain()
        t3 = clock()
        spent["parse"] += t1 - t0
        spent["handle"] += t2 - t1
        spent["drain"] += t3 - t2
    functools.reduce(frame, grams, None)   # callgrind's other toggle (module docstring)
    t0 = clock()
    log.close()
    spent["drain"] += clock() - t0
    spent["handle"] -= spent["control"] + spent["wind"]
    sim_s = len(grams) / 120.0
    return {k: 1000 * v / sim_s for k, v in spent.items()}


def _record(sim_s: float, path: str) -> None:
    """The bridge's datagrams of ``sim_s`` of the in-process loop (MPC, MHE, 8 m/s), pickled."""
    import pickle

    from companion.controllers import MpcController
    from companion.wind_source import make_wind_source

    grams = _datagrams(sim_s, lambda: (MpcController(), make_wind_source("mhe")), 8.0)
    with open(path, "wb") as f:
        pickle.dump(grams, f)


def frame_table(sim_s: float, rounds: int, against: str | None, keep_log: str | None) -> None:
    """``--frame``: record, then time this tree (and ``against``) in fresh processes."""
    import json
    import subprocess
    import tempfile

    here = str(Path(__file__).resolve().parents[1])
    trees = [("this tree", here)] + ([("against", str(Path(against).resolve()))] if against else [])
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        grams = os.path.join(tmp, "grams.pkl")
        _record(sim_s, grams)
        best = {name: dict.fromkeys(FRAME_PARTS, math.inf) for name, _ in trees}
        mine = {name: math.inf for name, _ in trees}
        for _ in range(rounds):
            for k, (name, tree) in enumerate(trees):
                log = f"{keep_log}.{k}.mcap" if keep_log else os.path.join(tmp, f"{k}.mcap")
                out = subprocess.run(
                    [sys.executable, __file__, "--frame-child", grams, log], cwd=tree,
                    env=dict(os.environ, PYTHONPATH=tree), check=True, capture_output=True,
                    text=True).stdout
                parts = json.loads(out.splitlines()[-1])
                for p in FRAME_PARTS:
                    best[name][p] = min(best[name][p], parts[p])
                mine[name] = min(mine[name], sum(parts[p] for p in FRAME_PARTS if p != "control"))
    print(f"\ncompanion per-frame work besides control over {sim_s:.0f} s of recorded datagrams, "
          f"CPU ms per simulated second (least of {rounds} alternating fresh processes each), "
          f"load average {load0:.2f} before / {os.getloadavg()[0]:.2f} after")
    print(f"{'part':36}" + "".join(f"{name:>12}" for name, _ in trees)
          + ("  against / this" if against else ""))
    for p in FRAME_PARTS[:-1] + ("total (least pass)", "control (apart)"):
        key = {"total (least pass)": None, "control (apart)": "control"}.get(p, p)
        vals = [mine[n] if key is None else best[n][key] for n, _ in trees]
        ratio = f"  {vals[1] / vals[0]:14.2f}" if against else ""
        print(f"{p:36}" + "".join(f"{v:12.2f}" for v in vals) + ratio)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="calls a batch")
    ap.add_argument("--rounds", type=int, default=7, help="alternating batches a side")
    ap.add_argument("--loop", type=float, default=0.0,
                    help="also time parse + handle over this many simulated seconds")
    ap.add_argument("--loop-only", action="store_true", help="only the --loop timing")
    ap.add_argument("--frame", type=float, default=0.0,
                    help="also time the per-frame work besides control over this many "
                         "simulated seconds (module docstring)")
    ap.add_argument("--against", help="with --frame: another source tree to compare with")
    ap.add_argument("--frame-log", help="with --frame: keep the logs as PATH.<k>.mcap")
    ap.add_argument("--frame-child", nargs=2, metavar=("GRAMS", "LOG"),
                    help="time one pass over recorded datagrams (a JSON line; see --record)")
    ap.add_argument("--record", nargs=2, metavar=("S", "GRAMS"),
                    help="record the loop's datagrams of S simulated seconds to GRAMS and stop")
    args = ap.parse_args()
    if args.record:
        _record(float(args.record[0]), args.record[1])
        return 0
    if args.frame_child:
        import json
        print(json.dumps(frame_path(*args.frame_child)))
        return 0
    if args.frame > 0:
        frame_table(args.frame, max(1, args.rounds), args.against, args.frame_log)
        return 0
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
