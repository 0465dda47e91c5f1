"""``mpflight sim`` (also ``python -m sim_bridge``): fly the Aerosonde in JSBSim and speak MAVLink.

Examples::

    mpflight sim --duration 60 --hold-trim          # no companion: trimmed, open loop, a table
    mpflight sim missions/windy.toml --wind 6@270   # lockstep with a companion on 127.0.0.1:14561
    mpflight sim --realtime --speedup 0.5           # paced by the wall clock, half speed

Exit codes: 0 done, 1 the bridge could not run (no companion, trim failed), 2 bad input
(scenario file or command line).
"""
from __future__ import annotations

import argparse
import math
import sys

from contract.mavlink import DEFAULT_BRIDGE_PORT, DEFAULT_COMPANION_PORT, LOOPBACK

#: duration of a --hold-trim run when none is given, s
HOLD_TRIM_DEFAULT_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", default=None,
                        help="scenario TOML file (default: built-in defaults = missions/default.toml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds to run (default: until interrupted; "
                             f"{HOLD_TRIM_DEFAULT_S:g} with --hold-trim)")
    parser.add_argument("--wind", default=None, metavar="SPEED@FROM",
                        help="steady wind, m/s @ degrees true it blows FROM (6@270: a westerly)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (overrides the file)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--hold-trim", action="store_true",
                      help="no companion: hold the trim inputs open-loop, run as fast as possible, "
                           "print where the aircraft went")
    mode.add_argument("--realtime", action="store_true",
                      help="pace frames by the wall clock instead of lockstep")
    parser.add_argument("--speedup", type=float, default=None, metavar="X",
                        help="with --realtime: the pace, X times real time, fractional allowed "
                             "(default 1); in lockstep: at most X times real time")
    parser.add_argument("--lockstep-timeout", type=float, default=None, metavar="S",
                        help="wall-clock wait for each frame's answer before re-sending (default 0.1)")
    parser.add_argument("--lockstep-spin", type=float, default=None, metavar="S",
                        help="first part of each lockstep wait spent polling instead of sleeping "
                             "(default 0.0005; 0: sleep at once)")
    parser.add_argument("--port", default=None, metavar="[HOST:]PORT",
                        help=f"address the bridge binds (default {LOOPBACK}:{DEFAULT_BRIDGE_PORT}, "
                             "with --hold-trim any free port; port 0: any free)")
    parser.add_argument("--target", default=None, metavar="HOST:PORT",
                        help=f"where the bridge sends (default {LOOPBACK}:{DEFAULT_COMPANION_PORT}; "
                             "with --hold-trim nowhere unless given; '-': read HOST:PORT from "
                             "the first line of stdin once JSBSim is trimmed, so a program can "
                             "start the bridge while its companion is still binding)")


def _scenario_from(args: argparse.Namespace):
    """Scenario file + command-line overrides; raises ScenarioError / ValueError."""
    from contract.wind import parse_speed_from
    from sim_bridge.scenario import load_scenario

    sc = load_scenario(args.scenario)
    speed, from_deg = parse_speed_from(args.wind) if args.wind is not None else (None, None)
    return sc.with_overrides(seed=args.seed, wind_speed_mps=speed, wind_from_deg=from_deg,
                             lockstep=False if args.realtime else None, speedup=args.speedup,
                             lockstep_timeout_s=args.lockstep_timeout,
                             lockstep_spin_s=args.lockstep_spin)


#: ``--target`` value: read the target from stdin (``_target_from_stdin``)
TARGET_FROM_STDIN = "-"


def _addresses(args: argparse.Namespace) -> tuple[tuple[str, int], tuple[str, int] | None]:
    """(bind, target). A --hold-trim run needs no peer: any free port, and it sends nowhere
    unless --target is given (so it never disturbs a companion that is running). With
    ``--target -`` the target is None here and read later (:func:`_target_from_stdin`)."""
    from sim_bridge.mavlink_io import parse_address

    port = args.port or (f"{LOOPBACK}:0" if args.hold_trim else f"{LOOPBACK}:{DEFAULT_BRIDGE_PORT}")
    if args.target == TARGET_FROM_STDIN:
        return parse_address(port), None
    if args.target is not None:
        return parse_address(port), parse_address(args.target)
    return parse_address(port), None if args.hold_trim else (LOOPBACK, DEFAULT_COMPANION_PORT)


def _target_from_stdin() -> tuple[str, int]:
    """``--target -``: the first line of stdin, ``HOST:PORT`` (``mpflight.pair`` writes it once
    the companion has bound its port: the bridge's JSBSim start and trim run meanwhile).
    Raises ValueError naming what came instead."""
    from sim_bridge.mavlink_io import parse_address

    print("mpflight sim: trimmed, reading the target HOST:PORT from stdin", file=sys.stderr,
          flush=True)
    line = sys.stdin.readline().strip()
    if not line:
        raise ValueError("--target -: stdin ended before a HOST:PORT line")
    return parse_address(line)


def run(args: argparse.Namespace) -> int:
    import logging
    import signal

    from sim_bridge.mavlink_io import MavlinkLink
    from sim_bridge.scenario import ScenarioError

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    try:
        sc = _scenario_from(args)
        bind, target = _addresses(args)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    except (ScenarioError, ValueError) as exc:
        print(f"mpflight sim: {exc}", file=sys.stderr)
        return 2
    mode = "hold-trim" if args.hold_trim else ("lockstep" if sc.lockstep.enabled else "realtime")
    duration = args.duration
    if duration is None and mode == "hold-trim":
        duration = HOLD_TRIM_DEFAULT_S

    from sim_bridge.bridge import Bridge, BridgeError, start_vehicle

    try:
        fdm, tp = start_vehicle(sc)
        if args.target == TARGET_FROM_STDIN:
            target = _target_from_stdin()
        link = MavlinkLink(bind, target)
    except ValueError as exc:
        print(f"mpflight sim: {exc}", file=sys.stderr)
        return 2
    except (BridgeError, OSError) as exc:
        print(f"mpflight sim: {exc}", file=sys.stderr)
        return 1
    bridge = Bridge(sc, fdm, link, tp.controls, tp.theta, mode)
    signal.signal(signal.SIGTERM, lambda *_: setattr(bridge, "stop_requested", True))
    host, port = link.address
    to = f"{target[0]}:{target[1]}" if target else "nowhere"
    print(f"mpflight sim: {mode}, scenario {sc.source} ({sc.digest()}), seed {sc.seed}, "
          f"{sc.physics_rate_hz:g} Hz, "
          f"bound {host}:{port}, sending to {to}", file=sys.stderr, flush=True)
    try:
        result = bridge.run(duration)
    except BridgeError as exc:
        print(f"mpflight sim: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        result = None
    finally:
        link.close()
    counters = bridge.all_counters()
    if result is not None and mode == "hold-trim":
        print(summary_table(result, sc))
    elif result is not None:
        print(f"mpflight sim: {result.sim_time_s:.3f} s simulated in {result.wall_s:.3f} s wall "
              f"({result.realtime_factor:.1f}x real time), {result.cpu_s:.3f} s CPU",
              file=sys.stderr)
    print("mpflight sim: counters " + " ".join(f"{k}={v}" for k, v in counters.items()),
          file=sys.stderr)
    return 0


def summary_table(result, sc) -> str:
    """Where a run went: start and end position, distance, altitude, airspeed, attitude."""
    s, e = result.start, result.end
    r_earth = 6371000.0
    dn = (e.lat_rad - s.lat_rad) * r_earth
    de = (e.lon_rad - s.lon_rad) * r_earth * math.cos(s.lat_rad)
    deg = [math.degrees(a) for a in (*s.euler, *e.euler)]
    lines = [
        f"mpflight sim: {result.sim_time_s:.1f} s simulated in {result.wall_s:.2f} s wall "
        f"({result.realtime_factor:.0f}x real time), seed {sc.seed}, trim inputs held open-loop",
        f"{'':22}{'start':>24}{'end':>24}{'change':>14}",
        f"{'position (deg)':22}{math.degrees(s.lat_rad):>12.6f}{math.degrees(s.lon_rad):>12.6f}"
        f"{math.degrees(e.lat_rad):>12.6f}{math.degrees(e.lon_rad):>12.6f}"
        f"{math.hypot(dn, de):>12.1f} m",
        f"{'  north, east (m)':22}{0.0:>12.1f}{0.0:>12.1f}{dn:>12.1f}{de:>12.1f}",
        f"{'altitude (m AMSL)':22}{s.alt_m:>24.1f}{e.alt_m:>24.1f}{e.alt_m - s.alt_m:>+14.2f}",
        f"{'airspeed (m/s)':22}{s.airspeed:>24.2f}{e.airspeed:>24.2f}"
        f"{e.airspeed - s.airspeed:>+14.2f}",
        f"{'roll, pitch (deg)':22}{deg[0]:>12.1f}{deg[1]:>12.1f}{deg[3]:>12.1f}{deg[4]:>12.1f}",
        f"{'heading (deg)':22}{deg[2] % 360:>24.1f}{deg[5] % 360:>24.1f}"
        f"{(deg[5] - deg[2] + 180) % 360 - 180:>+14.1f}",
    ]
    return "\n".join(lines)
