"""Full-loop speed: the real-time factor with logging on, and where the time goes.

Run: ``PYTHONPATH=. python benchmarks/full_loop.py [--duration 60] [--repeat 3] [--fly]``. Prints
two tables, every number measured in this run on this machine (the header reports its load);
each run is repeated, interleaved, and the pass with the least total CPU time is shown (the load
of a shared machine only ever adds time).

1. In one process, the bridge's frame loop and the companion's ``Core`` are run back to back on
   the default mission (datagrams handed over in memory instead of UDP), timing each part with
   ``time.process_time`` (CPU seconds per simulated second, and the share of the total):
   physics (JSBSim step, state read, controls set), bridge sensors + MAVLink encoding, MAVLink
   (companion parsing, protocol state machines, telemetry, answer encoding; and the bridge's
   parse of the answers, shown on its own line), estimation (the wind estimator's per-frame
   work), control (navigator, guidance, autopilot), logging (FlightLog). The in-process
   real-time factor is simulated time / total CPU time: what two processes on two idle cores
   would approach, minus the UDP round trip. The timing wrappers cost CPU themselves (about
   2 us a wrapped call, half of it inside the timed window), so the same loop runs again
   without them and its real-time factor is printed too; in that run the log is deferred and
   drained after each answer, as in the companion process, and the CPU of those drains (log
   writes done while the bridge would be stepping) is printed. From that run's per-frame CPU
   times, the two-process critical path: the companion answers a frame (``Core.answer``), then
   finishes it (``Core.complete``, the log drain) while the bridge parses the answer, steps and
   sends the next frame, so each frame costs the companion's part before the answer plus the
   longer of the other two; the sum over frames is what two processes on two idle cores
   approach without UDP.
2. The library floor: what the companion's MAVLink + logging share would still cost if all of
   its own code were free: the MCAP messages written and MAVLink frames decoded and packed per
   simulated second (from the log's statistics), times the per-call CPU cost of the log's MCAP
   writer (foxglove-sdk's native channel ``log``) and pymavlink's ``decode`` and ``encode`` +
   ``pack`` measured in this run (warm, in a tight loop: a lower bound of their cost inside the
   loop); the ``mcap`` package's ``Writer.add_message`` (the log's writer before) is printed
   below it for comparison.
3. With ``--fly``: ``mpflight fly`` itself (two processes, lockstep over UDP), its wall real-time
   factor from the summary.

Goal (issue 6): >= 100x real time.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from contract.threads import one_blas_thread  # noqa: E402

one_blas_thread()   # as every mpflight process runs (before numpy loads)


class Timed:
    """Wraps an object; every call of one of its methods adds its CPU time to ``self.total``."""

    def __init__(self, inner, methods: tuple[str, ...]):
        self._inner = inner
        self.total = 0.0
        for name in methods:
            setattr(self, name, self._wrap(getattr(inner, name)))

    def _wrap(self, fn):
        def call(*a, **k):
            t0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                self.total += time.process_time() - t0
        return call

    def __getattr__(self, name):
        return getattr(self._inner, name)


def _loop(mission, log_path: str, controller_name: str, wrap: bool, defer: bool = False):
    """(sc, fdm, encoder, link, core, parts) of a fresh bridge and core; with ``wrap`` the log,
    controller, wind estimator and navigator are wrapped in :class:`Timed`; ``defer``: the log
    queues its writes until drained (as the companion process opens it)."""
    from companion.controllers import MpcController, PidController
    from companion.logger import FlightLog
    from companion.wind_source import make_wind_source
    from tests.inprocess_loop import bridge_for, started_core

    sc, fdm, encoder, link = bridge_for(mission)
    log = FlightLog(log_path, metadata={"benchmark": "full_loop"}, defer=defer)
    controller = MpcController() if controller_name == "mpc" else PidController()
    wind = make_wind_source("mhe")
    if wrap:
        log = Timed(log, ("mavlink", "topic", "truth", "location"))
        controller = Timed(controller, ("step",))
        wind = Timed(wind, ("on_frame", "estimate"))
        wind.name = "mhe"
    core = started_core(mission, controller, wind, log)
    if wrap:
        core.nav = Timed(core.nav, ("update",))
    return sc, fdm, encoder, link, core, (log, controller, wind)


def in_process(duration_s: float, log_path: str, controller_name: str = "mpc",
               extra: dict[str, float] | None = None) -> dict[str, float]:
    """CPU seconds per part (the parts add up to the total; ``_wall``, ``_sim`` besides);
    ``extra`` (optional) receives ``bridge parse``, the part of "MAVLink" spent by the bridge
    parsing the answers (``mpflight bench`` shows the same parts)."""
    from collections import Counter

    from companion.flight.mission_files import load_mission
    from tests.inprocess_loop import DEFAULT_MISSION, run_frames

    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, encoder, link, core, (log, controller, wind) = _loop(mission, log_path,
                                                                  controller_name, True)
    t: Counter[str] = Counter()
    frames = int(duration_s * sc.physics_rate_hz)
    wall0 = time.perf_counter()
    run_frames(core, fdm, encoder, link, frames, timer=lambda name, s: t.update({name: s}))
    wall = time.perf_counter() - wall0
    log._inner.close()
    companion_other = t["companion"] - log.total - controller.total - wind.total - core.nav.total
    parts = {
        "physics (JSBSim step + state)": t["physics"],   # setting the controls included
        "bridge sensors + MAVLink encode": t["bridge"],
        "MAVLink (companion parse, protocols, telemetry; bridge parse)":
            companion_other + t["answer parse"],
        "estimation (wind estimator, MHE)": wind.total,
        "control: navigator (planning, guidance)": core.nav.total,
        f"control: autopilot ({controller_name})": controller.total,
        "logging (FlightLog)": log.total,
    }
    if extra is not None:
        extra["bridge parse"] = t["answer parse"]
    parts["_wall"] = wall
    parts["_sim"] = frames / sc.physics_rate_hz
    return parts


def uninstrumented(duration_s: float, log_path: str, controller_name: str = "mpc") -> dict[str, float]:
    """The same loop without timing wrappers, its log deferred and drained after each answer as
    in the companion process: total CPU, CPU of the drains (the log writes done after the
    answer), wall and simulated seconds."""
    from companion.flight.mission_files import load_mission
    from tests.inprocess_loop import DEFAULT_MISSION, run_frames

    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, encoder, link, core, (log, _, _) = _loop(mission, log_path, controller_name, False,
                                                      defer=True)
    drained = [0.0]

    def drain() -> None:
        t0 = time.process_time()
        log.drain()
        drained[0] += time.process_time() - t0

    frame: dict[str, float] = {}
    path = [0.0]

    def timer(name: str, s: float) -> None:
        frame[name] = s
        if name == "answer parse":     # the frame's last part: its critical path
            pre = frame["companion before the answer"]
            post = frame["companion"] - pre
            bridge = frame["physics"] + frame["bridge"] + s
            path[0] += pre + max(post, bridge)

    frames = int(duration_s * sc.physics_rate_hz)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    run_frames(core, fdm, encoder, link, frames, after_answer=drain, timer=timer)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    log.close()
    return {"cpu": cpu, "drain": drained[0], "wall": wall, "sim": frames / sc.physics_rate_hz,
            "path": path[0]}


def _per_call_us(fn, n: int) -> float:
    """CPU microseconds per call of ``fn()``, the best of three batches of ``n`` calls."""
    best = math.inf
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, time.process_time() - t0)
    return 1e6 * best / n


def _mcap_write_us(writer_name: str, n_channels: int, payloads: list[bytes], tmp: str) -> float:
    """CPU us per message of one of ``companion.logger.WRITERS`` (zstd, 1 MiB chunks), writing
    ``payloads`` round-robin on ``n_channels`` JSON channels."""
    from companion.logger import WRITERS

    sink = WRITERS[writer_name](os.path.join(tmp, f"floor-{writer_name}.mcap"),
                                chunk_size=1024 * 1024, compression="zstd")
    schema = sink.schema("s", "jsonschema", b"{}")
    emits = [sink.channel(f"/c{k}", "json", schema, {}) for k in range(n_channels)]
    state = {"k": 0}

    def add() -> None:
        k = state["k"] = state["k"] + 1
        emits[k % n_channels](payloads[k % len(payloads)], k)

    us = _per_call_us(add, 20000)
    sink.close()
    return us


def library_floor(log_path: str, sim_s: float) -> list[tuple[str, float, float]]:
    """(what, count per simulated second, CPU us per call) of the library calls the companion
    cannot avoid: counts from the log's statistics, costs measured now. A last row, not part of
    the floor, is the ``mcap`` package's writer for comparison (count per simulated second, us)."""
    from mcap.reader import make_reader

    from companion.link.wire import make_mav, pack

    with open(log_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        count_on = lambda topic: sum(summary.statistics.channel_message_counts.get(c.id, 0)
                                     for c in summary.channels.values() if c.topic == topic)
        n_in, n_out = count_on("/mavlink/in/raw"), count_on("/mavlink/out/raw")
        sizes = [len(m.data) for _, _, m in reader.iter_messages()]
        n_mcap = summary.statistics.message_count
    payloads = [bytes(n) for n in sizes[:: max(1, len(sizes) // 2000)]]
    with tempfile.TemporaryDirectory() as tmp:
        native, python = (_mcap_write_us(w, len(summary.channels), payloads, tmp)
                          for w in ("foxglove", "mcap"))

    mav = make_mav()
    sensor = pack(mav, mav.hil_sensor_encode(1, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4,
                                             1013.0, 0.5, 420.0, 15.0, 0x1FFF))
    decoder = make_mav(0, 0)
    controls = [0.1, -0.2, 0.0, 0.6] + [0.0] * 12
    return [
        ("MCAP messages written (foxglove-sdk native log, the FlightLog's writer)", n_mcap / sim_s, native),
        ("MAVLink frames decoded (pymavlink decode, HIL_SENSOR)", n_in / sim_s,
         _per_call_us(lambda: decoder.decode(bytearray(sensor)), 5000)),
        ("MAVLink frames packed (pymavlink encode + pack, HIL_ACTUATOR_CONTROLS)", n_out / sim_s,
         _per_call_us(lambda: pack(mav, mav.hil_actuator_controls_encode(1, controls, 0, 1)), 5000)),
        ("(not in the floor) the same with the mcap package's Writer.add_message", n_mcap / sim_s, python),
    ]


def fly_run(duration_hint: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "s.json"
        cmd = [sys.executable, "-m", "mpflight", "fly", "--log", str(Path(tmp) / "f.mcap"),
               "--summary", str(summary)]
        subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
        return json.loads(summary.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (in-process)")
    ap.add_argument("--fly", action="store_true", help="also time mpflight fly on the default mission")
    ap.add_argument("--controller", choices=("mpc", "pid"), default="mpc")
    ap.add_argument("--repeat", type=int, default=3,
                    help="passes of each run, interleaved; the pass with the least CPU is shown "
                         "(the machine's load only ever adds time; default %(default)s)")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    runs, plains, extras = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        log_path = str(Path(tmp) / "bench.mcap")
        for _ in range(max(1, args.repeat)):
            extras.append({})
            runs.append(in_process(args.duration, log_path, args.controller, extras[-1]))
            plains.append(uninstrumented(args.duration, str(Path(tmp) / "plain.mcap"),
                                         args.controller))
        floor = library_floor(log_path, runs[0]["_sim"])
    best = min(range(len(runs)), key=lambda i: sum(v for k, v in runs[i].items() if k[0] != "_"))
    parts, bridge_parse = runs[best], extras[best]["bridge parse"]
    plain = min(plains, key=lambda r: r["cpu"])
    sim, wall = parts.pop("_sim"), parts.pop("_wall")
    total = sum(parts.values())
    print(f"full loop benchmark: {sim:.0f} s simulated, default mission, {args.controller} autopilot, MHE wind, "
          f"least-CPU pass of {len(runs)}, {os.cpu_count()} CPUs, load average {load0:.2f} before / "
          f"{os.getloadavg()[0]:.2f} after")
    print(f"{'part':64} {'CPU ms / sim s':>15} {'share':>7}")
    for name, cpu in parts.items():
        print(f"{name:64} {1000 * cpu / sim:15.2f} {100 * cpu / total:6.1f}%")
        if name.startswith("MAVLink"):
            print(f"{'  of which the bridge parsing the answers':64} {1000 * bridge_parse / sim:15.2f} "
                  f"{100 * bridge_parse / total:6.1f}%")
    print(f"{'total':64} {1000 * total / sim:15.2f} {100.0:6.1f}%")
    print(f"in-process real-time factor: {sim / total:.1f}x per CPU second, {sim / wall:.1f}x wall "
          f"(one process, no UDP, timed parts); without the timing wrappers "
          f"{plain['sim'] / plain['cpu']:.1f}x per CPU second, {plain['sim'] / plain['wall']:.1f}x wall; "
          f"goal >= 100x")
    print(f"deferred log writes (done after the answer, off the lockstep path when a core is free): "
          f"{1000 * plain['drain'] / plain['sim']:.2f} CPU ms / sim s of "
          f"{1000 * plain['cpu'] / plain['sim']:.2f}")
    print(f"two-process critical path (each frame: the companion up to its answer, then the longer "
          f"of the companion's rest and the bridge's next frame; no UDP): "
          f"{1000 * plain['path'] / plain['sim']:.2f} CPU ms / sim s = "
          f"{plain['sim'] / plain['path']:.1f}x, the bound two idle cores approach")
    companion = sum(v for k, v in parts.items() if k.startswith(("MAVLink", "logging"))) - bridge_parse
    print(f"\nlibrary floor of the companion's MAVLink + logging share "
          f"({1000 * companion / sim:.2f} CPU ms / sim s in this run):")
    print(f"{'library call':72} {'per sim s':>9} {'us/call':>8} {'ms/sim s':>9}")
    floor_ms = 0.0
    for name, rate, us in floor[:-1]:
        floor_ms += rate * us / 1000
        print(f"{name:72} {rate:9.0f} {us:8.2f} {rate * us / 1000:9.2f}")
    print(f"{'floor':72} {'':9} {'':8} {floor_ms:9.2f}  "
          f"({100 * floor_ms / (1000 * companion / sim):.0f}% of that share)")
    name, rate, us = floor[-1]
    print(f"{name:72} {rate:9.0f} {us:8.2f} {rate * us / 1000:9.2f}")
    if args.fly:
        s = fly_run(args.duration)
        print(f"mpflight fly (2 processes, lockstep UDP): {s['sim_seconds']:.0f} s simulated in "
              f"{s['wall_seconds']:.1f} s wall = {s['realtime_factor']:.1f}x real time "
              f"(startup included), completed={s['completed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
