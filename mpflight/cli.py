"""The ``mpflight`` command: one subcommand per job, each defined next to the code it runs.

Every subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``; this file only
lists them. Subcommand modules keep their module-level imports light (argparse, pathlib) and
import heavy dependencies (jsbsim, scipy, piqp) inside ``run``, so ``mpflight --help`` is instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: name -> (module, one-line help). A group (``mpqp solve|eval``) is one module whose
#: ``add_arguments`` adds its own subparsers.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sim_bridge.cli", "fly the Aerosonde in JSBSim and speak MAVLink (lockstep, realtime, hold-trim)"),
    "trim": ("sim_bridge.trim_cmd", "trim the Aerosonde for wings-level level flight and print it"),
    "linearize": ("sim_bridge.linearize_cmd", "trim, linearise (wind as disturbance), print modes, write the model"),
    "log": ("companion.logcli", "look into an MCAP flight log: info, export CSV, recover a damaged log"),
    "mission": ("companion.flight.mission_cli", "check, plan and convert mission files (QGC WPL 110, .plan)"),
    "companion": ("companion.cli", "run the companion (mission, guidance, autopilot, wind estimation, MCAP log) over MAVLink"),
    "fly": ("mpflight.fly", "fly a mission end to end: bridge + companion, upload over MAVLink, summary"),
    "sitl": ("mpflight.sitl", "start the bridge and the companion and wait for a GCS to upload and start a mission"),
    "mpqp": ("companion.mpqp_cli", "multi-parametric QP: solve a problem file, evaluate a solution"),
    "thesis": ("companion.thesis_part1", "reproduce the thesis: part1 = error sets, explicit MHE, tube MPC"),
    "build": ("companion.flight.build_cmd", "build and cache the explicit MPC autopilot (offline)"),
    "replay": ("companion.replay_cli", "replay a flight log through the companion: reproduce it, or what-if another estimator/parameters"),
    "report": ("companion.report", "figures (PNG) and a one-page summary of a flight log"),
    "bench": ("mpflight.bench", "measure every performance figure with its comparison; write docs/performance.md"),
    "faults": ("mpflight.faults", "a UDP proxy that drops, delays, duplicates, reorders, corrupts and cuts datagrams (seeded)"),
    "study": ("mpflight.study", "the thesis Part 2 studies: control (12 flights) and wind (KF vs MHE, cases 1.A-2.C)"),
    "fuzz": ("mpflight.fuzz", "send random and mutated MAVLink datagrams to a UDP port (seeded), print the counts"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mpflight", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        module = importlib.import_module(module_name)
        module.add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    from contract.threads import one_blas_thread
    one_blas_thread()     # before any subcommand loads numpy (contract/threads.py says why)
    parser = build_parser()
    args = parser.parse_args(argv)
    module = importlib.import_module(args._module)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
