"""``mpflight fly [MISSION]``: fly a mission end to end and summarise it.

Examples::

    mpflight fly                                        # missions/default.waypoints, calm, seed 1
    mpflight fly missions/default.plan --wind 10@270 --seed 3 --summary out.json
    mpflight fly --turbulence light --estimator kf --log logs/run.mcap
    mpflight fly --realtime --speedup 5                 # paced by the wall clock, 5x
    mpflight fly --speedup 5                            # lockstep, at most 5x real time

The mission file is validated first (a bad file is refused, naming the line or item, before
anything starts). Then the companion and the bridge start on free loopback ports, a small
pymavlink GCS (``mpflight.gcs_client``) sets home, uploads the mission, arms and starts it, and
waits until the companion reports the mission complete (or the simulated-time limit). Both
processes are stopped on every exit. The summary (``companion.metrics``, computed from the log)
is printed and, with ``--summary``, written as JSON. Exit status 0 when the mission was
completed with every item reached, 1 when not, 2 for bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from importlib import resources
from pathlib import Path

#: the shipped default mission (installed with the package as the `missions` data folder)
DEFAULT_MISSION = Path(str(resources.files("missions") / "default.waypoints"))
TURBULENCE = ("none", "light", "moderate", "severe")
#: after the mission is complete, the longest wait for an item's MISSION_ITEM_REACHED not seen
#: yet (wall s: a lost datagram, or an item the mission completed without reaching)
TAIL_CAP_S = 0.5


def add_common(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``fly`` and ``sitl``."""
    parser.add_argument("--scenario", default=None, metavar="FILE",
                        help="bridge scenario TOML (wind, gusts, turbulence, sensor noise, rates: "
                             "docs/bridge.md; e.g. missions/windy.toml); the start is always "
                             "over the mission, and --wind, --turbulence, --seed replace the "
                             "file's values")
    parser.add_argument("--wind", default=None, metavar="SPEED@FROM_DEG",
                        help="steady wind, m/s @ degrees true it blows FROM (default: the "
                             "scenario's; calm)")
    parser.add_argument("--turbulence", choices=TURBULENCE, default=None,
                        help="Dryden turbulence severity (default: the scenario's; none)")
    parser.add_argument("--seed", type=int, default=None,
                        help="random seed of the bridge's sensors and turbulence (default: the "
                             "scenario's; 1)")
    parser.add_argument("--realtime", action="store_true", help="pace by the wall clock instead of lockstep")
    parser.add_argument("--speedup", type=float, default=None, metavar="X",
                        help="with --realtime: the pace, X times real time; in lockstep: at most "
                             "X times real time, as PX4's PX4_SIM_SPEED_FACTOR (default: the "
                             "--scenario file's lockstep.speedup / lockstep.pace, built in 1 / "
                             "0 = as fast as it goes)")
    parser.add_argument("--estimator", choices=("mhe", "kf"), default="mhe", help="wind estimator")
    parser.add_argument("--controller", choices=("mpc", "pid"), default="mpc",
                        help="autopilot: explicit MPC (default) or the PID baseline")
    parser.add_argument("--no-wind-in-mpc", action="store_true",
                        help="leave the wind estimate out of the MPC model (the estimator still runs)")
    parser.add_argument("--log", default=None, metavar="PATH",
                        help="MCAP log (default logs/<timestamp>-<mission>.mcap)")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing key for the GCS link (docs/robustness.md)")
    parser.add_argument("--foxglove", default=None, metavar="[HOST:]PORT",
                        help="watch the flight live in Foxglove: the log served over WebSocket "
                             "(e.g. 8765; docs/log.md)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", nargs="?", default=None, metavar="MISSION",
                        help="QGC WPL 110 or .plan file (default missions/default.waypoints)")
    add_common(parser)
    parser.add_argument("--summary", default=None, metavar="PATH", help="write the summary JSON here")
    parser.add_argument("--link-faults", default=None, metavar="SPEC",
                        help="fault-injecting proxies on both links, e.g. drop=0.1,jitter_ms=20,duplicate=0.01,reorder=0.01 (docs/robustness.md)")
    parser.add_argument("--fault-seed", type=int, default=1, metavar="N",
                        help="seed of the link faults (bridge link N, GCS link N+1; default 1)")
    parser.add_argument("--max-sim-s", type=float, default=3600.0, metavar="S",
                        help="give up after this much simulated time (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=3600.0, metavar="S",
                        help="give up after this much wall time (default %(default)s)")


def prepare(args: argparse.Namespace, mission_path: Path):
    """Validate the inputs; returns (mission, scenario, log_path, scenario text): the scenario
    the bridge will fly (``mpflight.pair.flight_scenario``: ``args.scenario``'s file, if any,
    with the command line's start, wind, turbulence and seed). Raises ValueError
    (MissionFileError and ScenarioError included) naming what is wrong."""
    from companion.cli import default_log_path
    from companion.flight.mission_files import load_mission
    from contract.wind import parse_speed_from
    from mpflight.pair import flight_scenario, start_state

    mission = load_mission(mission_path)
    wind = parse_speed_from(args.wind) if getattr(args, "wind", None) is not None else None
    if args.speedup is not None and not (math.isfinite(args.speedup) and args.speedup > 0):
        raise ValueError(f"--speedup must be a positive number, got {args.speedup}")
    log_path = Path(args.log) if args.log else default_log_path(str(mission_path))
    cruise = mission.cruise_speed or 23.0
    base = getattr(args, "scenario", None)
    text, scenario = flight_scenario(start_state(mission, cruise),
                                     base=Path(base) if base else None, seed=args.seed,
                                     wind=wind, turbulence=args.turbulence,
                                     realtime=args.realtime, speedup=args.speedup)
    return mission, scenario, log_path, text


def setup(args: argparse.Namespace, prog: str):
    """(mission path, mission, log path, scenario path, scenario) with the scenario written, or
    an exit code (2) after printing what is wrong."""
    from companion.flight.mission_files import MissionFileError

    mission_path = Path(args.mission) if args.mission else DEFAULT_MISSION
    try:
        mission, flown, log_path, scenario = prepare(args, mission_path)
    except (MissionFileError, ValueError, OSError) as exc:
        print(f"mpflight {prog}: {exc}", file=sys.stderr)
        return 2
    log_path.parent.mkdir(parents=True, exist_ok=True)
    scenario_path = log_path.with_suffix(".scenario.toml")
    scenario_path.write_text(scenario)
    return mission_path, mission, log_path, scenario_path, flown


def companion_args(args: argparse.Namespace, flown, mission_path: Path, mission, log_path: Path,
                   gcs_target: str, hold: bool) -> list[str]:
    """The companion's command line; ``flown``: the bridge's ``Scenario`` (its seed, wind,
    turbulence and pace go into the log's run metadata)."""
    home = f"{mission.home_lat!r},{mission.home_lon!r},{mission.home_alt!r}"
    wind = f"{flown.wind.speed_mps:g}@{flown.wind.from_deg:g}"
    # each run its own vehicle state next to its log (runs sharing a log directory must not
    # start from each other's missions; a restarted companion is given the same options)
    out = ["--gcs-port", "127.0.0.1:0", "--gcs-target", gcs_target, "--home", home,
           "--mission", str(mission_path), "--log", str(log_path),
           "--state-dir", str(log_path.with_suffix(".state")), "--estimator", args.estimator,
           "--controller", args.controller,
           "--meta", f"seed={flown.seed}", "--meta", f"wind={wind}",
           "--meta", f"turbulence={flown.wind.turbulence.severity}",
           "--meta", f"realtime={args.realtime}",
           "--meta", f"speedup={flown.lockstep.pace or 'unpaced'}" if flown.lockstep.enabled
           else f"speedup={flown.lockstep.speedup}"]
    if getattr(args, "signing_key", None):
        out += ["--signing-key", str(args.signing_key)]
    if getattr(args, "foxglove", None):
        out += ["--foxglove", str(args.foxglove)]
    if getattr(args, "no_wind_in_mpc", False):
        out.append("--no-wind-in-mpc")
    if getattr(args, "home_item", False):
        out.append("--home-item")
    if args.realtime:     # frames come a wall-clock slot apart: nothing to spin for
        out += ["--lockstep-spin", "0"]
    return out + (["--hold-until-start"] if hold else [])


class Progress:
    """A one-line progress bar on stderr (simulated time, items reached), only on a terminal."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.enabled = sys.stderr.isatty()
        self._last = 0.0

    def show(self, sim_s: float, reached: int) -> None:
        now = time.monotonic()
        if not self.enabled or now - self._last < 0.2:
            return
        self._last = now
        width = 30
        done = int(width * reached / max(self.total, 1))
        sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {reached}/{self.total} items, "
                         f"{sim_s:7.1f} s simulated ")
        sys.stderr.flush()

    def end(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def fly(pair, client, mission, max_sim_s: float, timeout_s: float) -> dict:
    """Upload, arm, start and follow the flight; returns what the GCS saw."""
    from pymavlink.dialects.v20 import common as mavlink2

    client.vehicle = ("127.0.0.1", pair.gcs_port)
    client.fly_mission(mission)
    progress = Progress(len(mission.items))
    deadline = time.monotonic() + timeout_s
    reason = "timeout"
    try:
        while time.monotonic() < deadline:
            client.poll(0.2)
            sim_s = client.last_time_ms / 1000.0
            progress.show(sim_s, len(set(client.reached)))
            if client.mission_state == mavlink2.MISSION_STATE_COMPLETE:
                reason = "complete"
                break
            if sim_s >= max_sim_s:
                reason = "sim time limit"
                break
            if not pair.alive():
                reason = "a process ended"
                break
        # a MISSION_ITEM_REACHED still in flight (none, unless the link lost or reordered one)
        end = time.monotonic() + TAIL_CAP_S
        items = {it.seq for it in mission.items}
        while reason == "complete" and not items <= set(client.reached) \
                and time.monotonic() < end:
            client.poll(0.02)
    finally:
        progress.end()
    return {"end_reason": reason, "gcs_reached": sorted(set(client.reached)),
            "gcs_messages": dict(client.seen)}


def run(args: argparse.Namespace) -> int:
    from mpflight.gcs_client import GcsClient, GcsError
    from mpflight.pair import Pair

    ready = setup(args, "fly")
    if isinstance(ready, int):
        return ready
    mission_path, mission, log_path, scenario_path, flown = ready
    from companion.link.signing import SigningKeyError, load_key

    try:
        key = load_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        print(f"mpflight fly: {exc}", file=sys.stderr)
        return 2
    faults = _link_faults(args)
    if isinstance(faults, int):
        return faults
    client = GcsClient(signing_key=key)
    # through a proxy, telemetry must go only to the proxy (which forwards it to the client)
    gcs_target = "none" if faults else f"127.0.0.1:{client.address[1]}"
    pair = Pair(companion_args(args, flown, mission_path, mission, log_path, gcs_target,
                               hold=not args.realtime), scenario_path)
    route_through(pair, faults)
    wall0 = time.perf_counter()
    seen: dict = {}
    try:
        pair.start()
        seen["startup_seconds"] = time.perf_counter() - wall0
        if "foxglove" in pair.ports:
            print(f"mpflight fly: Foxglove live view at {pair.ports['foxglove']}", file=sys.stderr)
        seen.update(fly(pair, client, mission, args.max_sim_s, args.timeout))
    except (GcsError, RuntimeError) as exc:
        print(f"mpflight fly: {exc}", file=sys.stderr)
        seen["end_reason"] = f"error: {exc}"
    except KeyboardInterrupt:
        seen["end_reason"] = "interrupted"
    finally:
        pair.stop()
        client.close()
        if faults:
            faults.stop()
            seen["link_faults"] = faults.counters()
    wall = time.perf_counter() - wall0
    return finish(args, mission, log_path, wall, pair, seen)


def route_through(pair, faults) -> None:
    """Put the fault proxies (``mpflight.faults.ProxyThreads``, or None: nothing) on the pair's
    bridge link and GCS link; they start with the pair (``Pair.via``)."""
    if faults:
        pair.via = {"bridge": lambda port: faults.start("bridge", port),
                    "gcs": lambda port: faults.start("gcs", port)}


def _link_faults(args: argparse.Namespace):
    """The proxies of ``--link-faults`` (not started yet), None, or exit code 2 on a bad spec."""
    if not getattr(args, "link_faults", None):
        return None
    from mpflight.faults import ProxyThreads, parse_spec

    try:
        return ProxyThreads(parse_spec(args.link_faults), args.fault_seed)
    except ValueError as exc:
        print(f"mpflight fly: {exc}", file=sys.stderr)
        return 2


def _fault_line(summary: dict) -> str:
    """What the link faults did and what the lockstep had to re-send."""
    bc = summary.get("bridge_counters", {})
    parts = [f"link faults: bridge re-sent {bc.get('resent_frames', 0)} frames, "
             f"{bc.get('lockstep_timeouts', 0)} lockstep timeouts"]
    for link, c in summary["link_faults"].items():
        for direction in ("up", "down"):
            d = c.get(direction, {})
            parts.append(f"{link} {direction} (seed {c['seed']}): " + " ".join(
                f"{k}={v}" for k, v in sorted(d.items())))
    return "\n".join(parts)


def finish(args, mission, log_path: Path, wall_s: float, pair, seen: dict) -> int:
    from companion.metrics import flight_metrics, summary_table

    try:
        summary = flight_metrics(str(log_path), len(mission.items))
    except Exception as exc:  # noqa: BLE001 - a missing/garbled log must still give a summary
        print(f"mpflight fly: cannot read the log {log_path}: {exc}", file=sys.stderr)
        summary = flight_metrics(None, len(mission.items))
    summary["wall_seconds"] = wall_s
    summary["realtime_factor"] = summary["sim_seconds"] / wall_s if wall_s > 0 else 0.0
    summary["bridge_counters"] = pair.bridge_counters()
    summary.update(seen)
    print(summary_table(summary))
    if "link_faults" in summary:
        print(_fault_line(summary))
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2, allow_nan=False,
                                                 default=_json_safe) + "\n")
    if pair.companion is not None and pair.companion.proc.returncode not in (0, None):
        print("mpflight fly: companion: " + "".join(pair.companion.stderr[-10:]), file=sys.stderr)
    return 0 if summary["completed"] else 1


def _json_safe(obj):
    return str(obj)
