"""``mpflight build [--model FILE] [--force] [--cache DIR] [--set MPC_NAME=MULTIPLIER ...]``: build
the explicit MPC autopilot offline and cache it (companion.flight.autopilot); a cache hit only
loads it. ``--set`` builds it for other weights: the GCS parameters ``MPC_*`` as multipliers
(``WEIGHT_PARAMS``), so a vehicle whose GCS sets them flies that build's explicit law rather than
the online twin (``Autopilot.retune``)."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default=None,
                        help="linear-model JSON (default: the shipped aerosonde_23ms_1000m.json)")
    parser.add_argument("--force", action="store_true", help="rebuild even when the cache holds it")
    parser.add_argument("--cache", default=None,
                        help="cache folder (default $MPFLIGHT_CACHE or ~/.cache/mpflight)")
    parser.add_argument("--set", action="append", default=[], metavar="MPC_NAME=MULTIPLIER",
                        help="build for weights times these MPC_* parameter values (repeatable), "
                             "e.g. --set MPC_Q_ALT=2")


def run(args: argparse.Namespace) -> int:
    import sys

    from contract.linear_model import LinearModelError
    from companion.flight.autopilot import Autopilot
    from companion.theory.mpqp import MpqpError
    try:
        multipliers = _multipliers(args.set)
    except ValueError as exc:
        print(f"mpflight build: {exc}", file=sys.stderr)
        return 2
    try:
        ap = Autopilot.load(model_path=args.model, cache=args.cache, force=args.force,
                            weights=multipliers)
    except (LinearModelError, MpqpError) as exc:
        print(f"mpflight build: {exc}", file=sys.stderr)
        return 2
    info = ap.info
    print(f"{'built' if info.built else 'cached'}: {info.folder}")
    print(f"key {info.key}")
    if multipliers:
        print("weights x " + " ".join(f"{k}={v:g}" for k, v in multipliers.items()))
    print("\n".join(axis_table(info)))
    return 0


def axis_table(info) -> list[str]:
    """The per-axis lines of a ``BuildInfo``: regions, solve time, coverage; an axis copied
    from another cached build shows no build time but "reused from" that build (its solve
    time there labelled as such)."""
    lines = ["controller  regions  build_s  coverage"]
    for name in ("lon", "lat"):
        line = f"{name:<10}  {info.regions[name]:>7}  "
        if name in info.reused:
            lines.append(line + f"{'-':>7}  {info.coverage[name]:>8.3f}  reused from "
                         f"{info.reused[name]} (solved there in {info.seconds[name]:.2f} s)")
        else:
            lines.append(line + f"{info.seconds[name]:>7.2f}  {info.coverage[name]:>8.3f}")
    return lines


def _multipliers(items: list[str]) -> dict[str, float]:
    """``NAME=VALUE`` items as {MPC_* name: multiplier}, each in its parameter's range
    (docs/gcs.md); ValueError naming a bad item."""
    from companion.flight.autopilot import WEIGHT_PARAMS
    from companion.link.params import acceptable, parse_assignments
    kept, refused = acceptable(parse_assignments(items), WEIGHT_PARAMS, "a weight parameter")
    for name, why in refused.items():
        raise ValueError(f"--set {name}: {why}")
    return kept
