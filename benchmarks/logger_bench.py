"""Flight-log write speed for typical lockstep MAVLink traffic, both MCAP writers, as a table.

    PYTHONPATH=. python benchmarks/logger_bench.py [--frames N] [--repeats R] [--flight LOG.mcap]

Traffic: ``tests.log_traffic`` (HIL_SENSOR in and HIL_ACTUATOR_CONTROLS out every 4 ms frame plus
the lower-rate telemetry), pre-packed and pre-parsed, so only logging is timed. For each
compression (zstd, lz4, none) and each MCAP writer of ``companion.logger.WRITERS`` (``foxglove``:
foxglove-sdk's native writer, the log's default; ``mcap``: the mcap package's Python ``Writer``)
it times:

- ``mavlink``: ``FlightLog.mavlink`` as the companion calls it (raw bytes + decoded JSON: two MCAP
  messages per MAVLink message);
- ``raw only``: the same calls with ``msg=None`` (raw bytes only: the cost of the JSON side);
- ``bare``: the writer alone with the same raw bytes (mcap ``Writer.add_message``, foxglove's
  native channel ``log``), the library's ceiling.

Every (compression, writer, mode) runs once per repeat, round-robin, so a change in machine load
hits every row; the best wall time and the best CPU time (``time.process_time``) of the repeats
are kept. ``vs mcap`` is the mcap writer's best wall time over this row's, same compression and
mode, measured in this run. Files go to a temporary directory.

``--flight LOG.mcap`` adds the real use: every ``FlightLog`` call of a logged flight (each MAVLink
frame with its parsed message, each internal and truth topic with its payload and schema, in the
log's order), replayed through both writers the same way, deferred and drained after each frame's
answer as the companion process does. With ``--against TREE`` (another checkout, e.g.
``git worktree add /tmp/base main``) the same calls also go through TREE's ``FlightLog`` (its
``companion/logger.py`` loaded by path into this process; foxglove writer), interleaved with this
tree's, and the two logs' messages are compared (topic, log time, bytes): the row
``foxglove (against)`` and its ratio.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.logger import COMPRESSIONS, WRITERS, FlightLog  # noqa: E402
from tests.log_traffic import frames  # noqa: E402

MODES = ("mavlink", "raw only", "bare")


def _flightlog(path: str, logged: list, compression: str, writer: str, decoded: bool) -> None:
    with FlightLog(path, metadata={"bench": "1"}, compression=compression, writer=writer) as log:
        for f in logged:
            log.mavlink(f.direction, f.raw, f.msg if decoded else None, f.time_ns, f.peer)


def _bare(path: str, logged: list, compression: str, writer: str) -> None:
    sink = WRITERS[writer](path, chunk_size=1024 * 1024, compression=compression)
    emit = sink.channel("/mavlink/in/raw", "mavlink", None, {})
    for f in logged:
        emit(f.raw, f.time_ns)
    sink.close()


def _timed(run, *args) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    run(*args)
    return time.perf_counter() - wall, time.process_time() - cpu


def measure(n_frames: int, repeats: int) -> tuple[int, int, list[dict]]:
    """Log ``n_frames`` frames of the traffic in every compression, writer and mode, best of
    ``repeats``. Returns (MAVLink messages, raw bytes, rows), a row a dict with compression,
    writer, mode, wall_s, cpu_s, mcap_messages, file_bytes."""
    logged = list(frames(n_frames, seed=1))
    n = len(logged)
    records = {"mavlink": 2 * n, "raw only": n, "bare": n}
    best: dict[tuple[str, str, str], list[float]] = {}
    sizes: dict[tuple[str, str, str], int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        for _ in range(repeats):
            for compression in COMPRESSIONS:
                for writer in WRITERS:
                    for mode in MODES:
                        if mode == "bare":
                            wall, cpu = _timed(_bare, path, logged, compression, writer)
                        else:
                            wall, cpu = _timed(_flightlog, path, logged, compression, writer,
                                               mode == "mavlink")
                        key = (compression, writer, mode)
                        prev = best.get(key, [float("inf"), float("inf")])
                        best[key] = [min(prev[0], wall), min(prev[1], cpu)]
                        sizes[key] = os.path.getsize(path)
    rows = [{"compression": c, "writer": w, "mode": m, "wall_s": t[0], "cpu_s": t[1],
             "mcap_messages": records[m], "file_bytes": sizes[(c, w, m)]}
            for (c, w, m), t in best.items()]
    return n, sum(len(f.raw) for f in logged), rows


def flight_calls(path: str) -> tuple[list[tuple], float]:
    """The ``FlightLog`` calls that wrote the log ``path``, in order, and its simulated seconds.

    A call is ``("mavlink", direction, raw, msg, time_ns, peer)`` (msg re-parsed from the raw
    frame; its decoded-JSON message is what that call writes, so it is skipped) or
    ``("topic", name, schema_name, payload, time_ns, schema)``; ``("drain",)`` after each frame
    sent to the bridge."""
    import orjson
    from pymavlink.dialects.v20 import common as mavlink

    from companion.logread import open_log

    reader = open_log(path)
    parser = mavlink.MAVLink(None)
    calls: list[tuple] = []
    for m in reader.messages():
        if m.topic.startswith("/mavlink/"):
            if m.topic.endswith("/raw"):
                msg = parser.decode(bytearray(m.data))
                calls.append(("mavlink", m.direction, m.data, msg, m.log_time_ns, m.peer))
                if m.direction == "out" and m.peer == "bridge":
                    calls.append(("drain",))
            continue
        calls.append(("topic", m.topic, m.schema.name, m.json(), m.log_time_ns,   # every topic
                      orjson.loads(m.schema.data)))                             # has a schema
    return calls, reader.info.duration_s


def _logger_of(tree: str):
    """``companion/logger.py`` of another source tree, loaded by path (for ``--against``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("logger_against",
                                                  Path(tree) / "companion" / "logger.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _messages(path: str) -> list[tuple]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, c.metadata, m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _replay(path: str, calls: list[tuple], compression: str, writer: str,
            log_class=FlightLog) -> None:
    with log_class(path, metadata={"bench": "1"}, compression=compression, writer=writer,
                   defer=True) as log:
        for call in calls:
            kind = call[0]
            if kind == "mavlink":
                log.mavlink(*call[1:])
            elif kind == "topic":
                log.topic(call[1], call[2], call[3], call[4], schema=call[5])
            else:
                log.drain()


def measure_flight(path: str, repeats: int,
                   against: str | None = None) -> tuple[int, float, list[dict]]:
    """Replay the calls of the flight log ``path`` through both writers (zstd), and through
    ``against``'s logger (foxglove), best of ``repeats`` interleaved. Returns (MCAP messages
    written, simulated s, rows as :func:`measure`)."""
    calls, sim_s = flight_calls(path)
    runs = [(w, w, FlightLog) for w in WRITERS]
    if against:
        runs.append(("foxglove (against)", "foxglove", _logger_of(against).FlightLog))
    n_messages = sum(2 if c[0] == "mavlink" and c[3] is not None else 1
                     for c in calls if c[0] != "drain")
    best: dict[str, list[float]] = {}
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "flight.mcap")
        kept = {}
        for _ in range(repeats):
            for name, writer, log_class in runs:
                wall, cpu = _timed(_replay, out, calls, "zstd", writer, log_class)
                prev = best.get(name, [float("inf"), float("inf")])
                best[name] = [min(prev[0], wall), min(prev[1], cpu)]
                sizes[name] = os.path.getsize(out)
                if writer == "foxglove":
                    kept[name] = _messages(out)
        if against and kept["foxglove"] != kept["foxglove (against)"]:
            raise AssertionError(f"{against}'s logger wrote other messages than this tree's")
    rows = [{"compression": "zstd", "writer": w, "mode": "flight", "wall_s": t[0], "cpu_s": t[1],
             "mcap_messages": n_messages, "file_bytes": sizes[w]} for w, t in best.items()]
    return n_messages, sim_s, rows


#: the columns of :func:`table_rows`
COLUMNS = ["compression", "writer", "mode", "MAVLink msg/s", "MCAP msg/s", "us/MCAP msg",
           "CPU us/MCAP msg", "file KiB", "vs mcap"]


def table_rows(n: int, rows: list[dict]) -> list[list[str]]:
    """The rows of :func:`measure` as text cells under :data:`COLUMNS` (``vs mcap``: the mcap
    writer's wall time over this row's, same compression and mode)."""
    wall = {(r["compression"], r["writer"], r["mode"]): r["wall_s"] for r in rows}
    out = []
    for r in rows:
        t, m = r["wall_s"], r["mcap_messages"]
        out.append([r["compression"], r["writer"], r["mode"], f"{n / t:,.0f}", f"{m / t:,.0f}",
                    f"{t / m * 1e6:.2f}", f"{r['cpu_s'] / m * 1e6:.2f}",
                    f"{r['file_bytes'] / 1024:,.0f}",
                    f"{wall[(r['compression'], 'mcap', r['mode'])] / t:.2f}"])
    return out


def logging_ms_per_sim_s(rows: list[dict], n_frames: int, writer: str) -> float:
    """Wall ms of ``FlightLog.mavlink`` (zstd, raw + decoded) per simulated second of traffic."""
    row = next(r for r in rows if (r["compression"], r["writer"], r["mode"]) == ("zstd", writer, "mavlink"))
    return row["wall_s"] / (n_frames * 0.004) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4000, help="physics frames (4 ms each)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--flight", metavar="LOG.mcap", help="also replay this flight log's calls")
    parser.add_argument("--against", metavar="TREE",
                        help="with --flight: also replay through this source tree's logger")
    args = parser.parse_args()
    n, raw_bytes, rows = measure(args.frames, args.repeats)
    print(f"{n} MAVLink messages ({args.frames} frames = {args.frames * 0.004:.0f} s simulated, "
          f"{raw_bytes / n:.0f} bytes a message on average), best of {args.repeats}; "
          f"load average {os.getloadavg()[0]:.2f}")
    widths = [12, 9, 9, 14, 11, 12, 16, 9, 8]
    print(" ".join(f"{c:<{w}}" if k < 3 else f"{c:>{w}}" for k, (c, w) in enumerate(zip(COLUMNS, widths))))
    for cells in table_rows(n, rows):
        print(" ".join(f"{c:<{w}}" if k < 3 else f"{c:>{w}}" for k, (c, w) in enumerate(zip(cells, widths))))
    for writer in WRITERS:
        ms = logging_ms_per_sim_s(rows, args.frames, writer)
        print(f"{writer}, zstd, raw + decoded: {ms:.1f} ms of logging per simulated second of this "
              f"traffic, so logging alone allows at most {1e3 / ms:.0f}x real time")
    if args.flight:
        n_flight, sim_s, flight = measure_flight(args.flight, args.repeats, args.against)
        print(f"\nreal use: every FlightLog call of {args.flight} ({sim_s:.1f} s simulated, "
              f"{n_flight / sim_s:,.0f} MCAP messages a simulated second), deferred, zstd")
        print(f"{'writer':<9} {'wall ms/sim s':>14} {'CPU ms/sim s':>13} {'us/MCAP msg':>12} "
              f"{'CPU us/MCAP msg':>16} {'vs mcap (wall)':>15} {'vs mcap (CPU)':>14}")
        mcap = next(r for r in flight if r["writer"] == "mcap")
        for r in flight:
            print(f"{r['writer']:<9} {r['wall_s'] / sim_s * 1e3:>14.2f} {r['cpu_s'] / sim_s * 1e3:>13.2f} "
                  f"{r['wall_s'] / n_flight * 1e6:>12.2f} {r['cpu_s'] / n_flight * 1e6:>16.2f} "
                  f"{mcap['wall_s'] / r['wall_s']:>15.2f} {mcap['cpu_s'] / r['cpu_s']:>14.2f}")
        if args.against:
            this, other = (next(r for r in flight if r["writer"] == w)
                           for w in ("foxglove", "foxglove (against)"))
            print(f"{args.against}'s logger over this tree's (same messages, checked): CPU "
                  f"{other['cpu_s'] / this['cpu_s']:.2f}x, wall {other['wall_s'] / this['wall_s']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
