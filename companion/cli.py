"""``mpflight companion`` (also ``python -m companion``): the vehicle's mind as a process.

Examples::

    mpflight companion                                  # bridge on 127.0.0.1:14561, GCS -> :14550
    mpflight companion --home 52.0722,-0.6161,100 --log logs/run.mcap
    mpflight companion --bridge-port 0 --gcs-port 0 --gcs-target none   # free ports, no GCS

It prints ``READY bridge=<port> gcs=<port> log=<path>`` once bound. Exit codes: 0 stopped
(SIGTERM/SIGINT or --duration), 2 bad input (option, mission file), 1 could not run (port in use).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from contract.mavlink import DEFAULT_COMPANION_PORT, DEFAULT_GCS_PORT, LOOPBACK, parse_address
from contract.wait import DEFAULT_SPIN_S, MAX_SPIN_S

CONTROLLERS = ("mpc", "pid")
ESTIMATORS = ("mhe", "kf", "none")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bridge-port", default=f"{LOOPBACK}:{DEFAULT_COMPANION_PORT}",
                        metavar="[HOST:]PORT", help="address the bridge sends to (default %(default)s; 0: any free)")
    parser.add_argument("--gcs-port", default=f"{LOOPBACK}:0", metavar="[HOST:]PORT",
                        help="address ground stations send to (default %(default)s: any free port)")
    parser.add_argument("--gcs-target", default=f"{LOOPBACK}:{DEFAULT_GCS_PORT}", metavar="HOST:PORT",
                        help="where telemetry goes before a GCS speaks ('none': nowhere; default %(default)s)")
    parser.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                        help="home, degrees and m AMSL (default: the mission file's, else the first GPS fix)")
    parser.add_argument("--mission", default=None, metavar="FILE",
                        help="mission file: attached to the log, its home used (it is flown once a GCS uploads and starts it)")
    parser.add_argument("--log", default=None, metavar="PATH",
                        help="MCAP log (default logs/<timestamp>-<mission>.mcap)")
    parser.add_argument("--no-log", action="store_true", help="write no log")
    parser.add_argument("--foxglove", default=None, metavar="[HOST:]PORT",
                        help="also serve the log live to Foxglove over WebSocket here (port 0: any "
                             "free; host default 127.0.0.1); prints FOXGLOVE ws://HOST:PORT")
    parser.add_argument("--estimator", choices=ESTIMATORS, default="mhe",
                        help="wind estimator (default %(default)s; falls back to none when unavailable)")
    parser.add_argument("--controller", choices=CONTROLLERS, default="mpc",
                        help="autopilot: the explicit MPC (built and cached on first use) or the PID baseline (default %(default)s)")
    parser.add_argument("--no-wind-in-mpc", action="store_true",
                        help="MPC only: leave the wind estimate out of the MPC model (use_wind off: ground velocities taken as air-relative)")
    parser.add_argument("--hold-until-start", action="store_true",
                        help="do not answer the first sensor frame until a mission is started (mpflight fly)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this much simulation time (default: until SIGTERM/SIGINT)")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing key (32 raw bytes or 64 hex digits): sign telemetry, obey only signed commands (docs/robustness.md)")
    parser.add_argument("--home-item", action="store_true",
                        help="number the GCS mission as ArduPilot does (wire item 0 is home), for MAVProxy and WPL workflows (docs/gcs.md)")
    parser.add_argument("--state-dir", default=None, metavar="DIR",
                        help="where the vehicle state (mission, home, current item, armed, mode) is kept across restarts "
                             "(default: the log's directory; none with --no-log; docs/robustness.md)")
    parser.add_argument("--no-state", action="store_true", help="keep no vehicle state on disk")
    parser.add_argument("--bridge-timeout", type=float, default=2.0, metavar="S",
                        help="wall seconds without a sensor frame before the bridge counts as lost (default %(default)s)")
    parser.add_argument("--lockstep-spin", type=float, default=DEFAULT_SPIN_S, metavar="S",
                        help="first part of each wait for a frame spent polling instead of "
                             "sleeping, wall s (default %(default)s; 0: sleep at once)")
    parser.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                        help="extra run metadata for the log (repeatable), e.g. seed=3 wind=6@270")


def _parse_home(text: str):
    from companion.link.vehicle import Home
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--home {text!r}: expected LAT,LON,ALT (degrees, degrees, m AMSL)") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 <= alt <= 10000):
        raise ValueError(f"--home {text!r}: out of range")
    return Home(lat, lon, alt)


def default_log_path(mission: str | None, when: str | None = None) -> Path:
    """``logs/<UTC timestamp>-<mission stem>.mcap`` (the timestamp names the file only)."""
    import time
    stamp = when or time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path("logs") / f"{stamp}-{Path(mission).stem if mission else 'nomission'}.mcap"


def _metadata(args: argparse.Namespace) -> dict[str, str]:
    meta = {"program": "mpflight companion", "controller": args.controller,
            "estimator": args.estimator, "mission": args.mission or "",
            "home": args.home or "", "hold_until_start": str(args.hold_until_start),
            "signing": "on" if getattr(args, "signing_key", None) else "off",
            "wind_in_mpc": str(not getattr(args, "no_wind_in_mpc", False)),
            "home_item": str(getattr(args, "home_item", False))}
    for kv in args.meta:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise ValueError(f"--meta {kv!r}: expected KEY=VALUE")
        meta[key] = value
    return meta


def build(args: argparse.Namespace):
    """(core, log, home, mission_text) from the options; raises ValueError on bad input."""
    from companion.core import Core, CoreConfig
    from companion.flight.mission_files import load_mission
    from companion.link.vehicle import Home
    from companion.link.signing import load_key
    from companion.logger import FlightLog

    home = _parse_home(args.home) if args.home else None
    key_file = getattr(args, "signing_key", None)     # (absent in a replay's options)
    key = load_key(key_file) if key_file else None    # SigningKeyError is a ValueError
    mission_bytes = None
    if args.mission:
        mission = load_mission(args.mission)          # MissionFileError names the line/item
        mission_bytes = Path(args.mission).read_bytes()
        if home is None:
            home = Home(mission.home_lat, mission.home_lon, mission.home_alt)
    wind = make_estimator(args.estimator)
    path = None if args.no_log else (Path(args.log) if args.log else
                                     default_log_path(args.mission))
    store, state = open_store(args, path)
    # the explicit laws are built for the stored MPC_* weights (a replay passes those of the
    # store its log started from)
    params = getattr(args, "stored_params", None)
    if params is None:
        params = {} if state is None else state.params
    controller = make_controller(args.controller, not getattr(args, "no_wind_in_mpc", False),
                                 _weights(params))
    log = None
    if not args.no_log:
        # defer: run_loop drains it after sending each answer (companion.process)
        live = parse_address(args.foxglove) if getattr(args, "foxglove", None) else None
        log = FlightLog(str(path), metadata=_metadata(args), defer=True, live=live)
        if live is not None:
            print(f"FOXGLOVE ws://{live[0]}:{log.live_port}", flush=True)
        if mission_bytes is not None:
            media = "application/json" if mission_bytes.lstrip()[:1] == b"{" else "text/plain"
            log.attach(Path(args.mission).name, mission_bytes, media)
        log.metadata("controllers", {**controller.metadata(),
                                     "wind_estimator": wind.name if wind else "none"})
        if state is not None:
            log.attach(store.path.name, store.path.read_bytes(), "application/json")
    core = Core(controller, CoreConfig(home=home, hold_until_start=args.hold_until_start,
                                       signing_key=key,
                                       home_item=getattr(args, "home_item", False)),
                wind=wind, log=log, store=store)
    if state is not None:
        core.restore(state, str(store.path))
    elif store is not None and store.refused is not None:
        core.store_refused(store.refused)
    return core, log


def state_dir(args: argparse.Namespace, log_path) -> Path | None:
    """``--state-dir``, else the log's directory; None with ``--no-state`` or ``--no-log``."""
    if getattr(args, "no_state", False):
        return None
    if getattr(args, "state_dir", None):
        return Path(args.state_dir)
    return None if log_path is None else Path(log_path).parent


def open_store(args: argparse.Namespace, log_path):
    """(store, loaded state or None), the store beside ``log_path`` unless ``--state-dir``. A
    damaged or foreign store file is refused with a message naming the file and the key, set
    aside as ``<name>.refused``, and the companion starts without it (``store.refused`` holds
    the reason)."""
    from companion.store import StateStore, StoreError, store_path

    directory = state_dir(args, log_path)
    if directory is None:
        return None, None
    store = StateStore(store_path(directory))
    try:
        state = store.load()
    except StoreError as exc:
        store.refused = str(exc)
        bad = store.set_aside()
        print(f"mpflight companion: {exc}; starting without the stored state (file moved to "
              f"{bad})", file=sys.stderr)
        return store, None
    if state is not None:
        print(f"mpflight companion: vehicle state from {store.path}: {len(state.items)} mission "
              f"items, current {state.current}, "
              + ("resuming the flight (armed, AUTO)" if state.resumes_flight() else
                 "mission kept, disarmed" if state.clean_exit else
                 f"mode {state.mode}, {'armed' if state.armed else 'disarmed'}"), file=sys.stderr)
    return store, state


def _weights(params: dict[str, float]) -> dict[str, float]:
    """The stored weight multipliers an explicit law can be built for: those the registry
    accepts (a stale or out-of-range one is left at 1 here, and refused by name when the core
    restores the parameters: ``Core.restore``)."""
    from companion.flight.autopilot import WEIGHT_PARAMS
    from companion.link.params import acceptable
    return acceptable({k: v for k, v in params.items() if k.startswith("MPC_")}, WEIGHT_PARAMS)[0]


def make_controller(name: str, use_wind: bool = True, weights: dict[str, float] | None = None):
    """The autopilot by name; ``use_wind`` (MPC only) feeds the wind estimate to the MPC model
    (``AutopilotConfig.use_wind``, a run-time field: the cached controllers are the same);
    ``weights``: MPC_* multipliers the explicit laws are built for (``Autopilot.load``)."""
    from companion.controllers import MpcController, PidController
    if name != "mpc":
        return PidController()
    from companion.flight.autopilot import Autopilot, AutopilotConfig
    return MpcController(Autopilot.load(config=AutopilotConfig(use_wind=use_wind),
                                        weights=weights))


def make_estimator(name: str):
    """The wind estimator by name; None when there is none (``none``, or not available yet)."""
    if name == "none":
        return None
    try:
        from companion.wind_source import make_wind_source
    except ImportError:
        print(f"mpflight companion: wind estimator {name!r} not available: flying without one",
              file=sys.stderr)
        return None
    return make_wind_source(name)


def _refusals(refused) -> str:
    """The unsigned commanding messages refused (signing on), per type, for the exit line."""
    if not refused:
        return ""
    return "; refused unsigned " + " ".join(f"{k}={v}" for k, v in sorted(refused.items()))


def run(args: argparse.Namespace) -> int:
    from companion.flight.mission_files import MissionFileError
    from companion.link.endpoint import UdpEndpoint
    from companion.process import announce, install_stop_handlers, run_loop

    try:
        bridge_bind = parse_address(args.bridge_port)
        gcs_bind = parse_address(args.gcs_port)
        gcs_target = None if args.gcs_target == "none" else parse_address(args.gcs_target)
        if args.foxglove and args.no_log:
            raise ValueError("--foxglove serves the log: it cannot go with --no-log")
        if not args.bridge_timeout > 0:
            raise ValueError(f"--bridge-timeout must be a positive number of seconds, got "
                             f"{args.bridge_timeout}")
        if not 0.0 <= args.lockstep_spin <= MAX_SPIN_S:
            raise ValueError(f"--lockstep-spin must be between 0 and {MAX_SPIN_S:g} s, got "
                             f"{args.lockstep_spin}")
        core, log = build(args)
    except (MissionFileError, ValueError, OSError) as exc:
        print(f"mpflight companion: {exc}", file=sys.stderr)
        return 2
    try:
        bridge_ep = UdpEndpoint(bridge_bind, None)
        gcs_ep = UdpEndpoint(gcs_bind, gcs_target, signing_key=core.config.signing_key)
    except OSError as exc:
        print(f"mpflight companion: cannot bind: {exc}", file=sys.stderr)
        if log is not None:
            log.close()
        return 1
    stop: list = []
    install_stop_handlers(stop)
    announce(bridge_ep.address[1], gcs_ep.address[1], log.path if log else None)
    try:
        result = run_loop(core, bridge_ep, gcs_ep, log, args.duration, stop,
                          bridge_timeout_s=args.bridge_timeout, spin_s=args.lockstep_spin)
    finally:
        core.close_store()
        if log is not None:
            log.close()
        bridge_ep.close()
        gcs_ep.close()
    print(f"mpflight companion: {result.sim_time_s:.2f} s simulated in {result.wall_s:.2f} s wall, "
          f"{result.inbound} messages in, {result.outbound} out; counters "
          + " ".join(f"{k}={v}" for k, v in sorted(core.counters.items()))
          + _refusals(core.link.refused_unsigned), file=sys.stderr)
    for name, counters in (("gcs endpoint", gcs_ep.counters), ("bridge endpoint", bridge_ep.counters),
                           ("gcs link", core.link.counters)):
        print(f"mpflight companion: {name} " + " ".join(f"{k}={v}" for k, v in sorted(counters.items())),
              file=sys.stderr)
    return 0
