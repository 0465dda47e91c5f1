"""``mpflight sitl``: the bridge and the companion, waiting for a ground station.

Examples::

    mpflight sitl                                   # GCS telemetry to 127.0.0.1:14550
    mpflight sitl --wind 6@270 --gcs-target 127.0.0.1:14551 --duration 600
    mpflight sitl --home-item                       # ArduPilot mission numbering, for MAVProxy
    mavproxy.py --master=udpin:127.0.0.1:14550      # then: wp load ..., arm throttle, mode auto

The aircraft starts airborne over home (of ``--mission``'s file, default the default mission:
the start state that ``mpflight fly`` uses) and loiters there (mode LOITER) until a GCS uploads
a mission and starts it (MISSION_START or mode AUTO). Lockstep runs from the start, so the
simulation runs as fast as the loop goes while it waits (use ``--realtime`` for a human at a
GCS). It prints ``SITL gcs=<port> log=<path>`` (and ``foxglove=ws://...`` with ``--foxglove``)
on stdout once both processes are up (the port
a GCS sends to; the companion also answers any GCS that sends from elsewhere) and runs until
Ctrl-C, SIGTERM or ``--duration`` seconds of wall time.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

from contract.mavlink import DEFAULT_GCS_PORT, LOOPBACK


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mpflight.fly import add_common
    parser.add_argument("--mission", default=None, metavar="FILE",
                        help="mission whose home and first waypoint set the start (default missions/default.waypoints)")
    add_common(parser)
    parser.add_argument("--gcs-target", default=f"{LOOPBACK}:{DEFAULT_GCS_PORT}", metavar="HOST:PORT",
                        help="where telemetry goes before a GCS speaks (default %(default)s)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this many wall seconds (default: until interrupted)")
    parser.add_argument("--home-item", action="store_true",
                        help="ArduPilot's mission numbering (item 0 is home): for MAVProxy and WPL files; "
                             "leave it off for MAVSDK and QGroundControl .plan workflows (docs/gcs.md)")


def run(args: argparse.Namespace) -> int:
    from mpflight.fly import companion_args, setup
    from mpflight.pair import Pair

    ready = setup(args, "sitl")
    if isinstance(ready, int):
        return ready
    mission_path, mission, log_path, scenario_path, flown = ready
    pair = Pair(companion_args(args, flown, mission_path, mission, log_path, args.gcs_target, hold=False),
                scenario_path)
    stop: list = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    t0 = time.monotonic()
    try:
        pair.start()
        live = f" foxglove={pair.ports['foxglove']}" if "foxglove" in pair.ports else ""
        print(f"SITL gcs={pair.gcs_port} log={log_path}{live}", flush=True)
        while not stop and pair.alive():
            if args.duration is not None and time.monotonic() - t0 > args.duration:
                break
            time.sleep(0.2)
    except RuntimeError as exc:
        print(f"mpflight sitl: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        pair.stop()
    return 0
