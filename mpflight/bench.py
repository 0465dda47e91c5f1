"""``mpflight bench``: every performance figure next to its comparison, measured in one run.

Sections (``--only`` picks some): ``qp`` explicit MPC vs daqp, piqp and osqp on the autopilot's
own QPs; ``mpqp`` mp-QP build time and regions vs PPOPT on the double-integrator problems;
``mhe`` MHE vs Kalman step time; ``sitl`` real-time factor and its breakdown; ``mcap`` logging
throughput. The measuring functions live in ``benchmarks/`` (one script per part, each runnable on
its own); this module runs them with one set of sizes, prints the machine and versions, and
writes the Markdown page (``-o docs/performance.md``). It needs a source checkout (it imports
``benchmarks/`` and ``tests/`` helpers from the repository root).

BLAS threads are pinned to 1 (the matrices are tiny; see ``tests/conftest.py``): if numpy was
loaded before that could be set, the command re-executes itself with the variables set.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from contract.threads import BLAS_VARS

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("qp", "mpqp", "mhe", "sitl", "mcap")
VERSIONED = ("numpy", "scipy", "daqp", "piqp", "osqp", "ppopt", "jsbsim", "pymavlink", "mcap",
             "zstandard", "lz4")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="small sizes (about a minute): a smoke run, not figures to quote")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="write the Markdown page here (e.g. docs/performance.md)")
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma-separated sections to run (default all: {','.join(SECTIONS)})")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this run, as written on the page."""
    parts = ["mpflight", "bench"] + (["--quick"] if args.quick else [])
    if args.only != ",".join(SECTIONS):
        parts += ["--only", args.only]
    if args.seed:
        parts += ["--seed", str(args.seed)]
    if args.output is not None:
        parts += ["-o", str(args.output)]
    return " ".join(parts)


def _pin_blas(args: argparse.Namespace) -> None:
    """Set the BLAS thread variables to 1; re-execute if numpy is already loaded without them."""
    if all(os.environ.get(v) == "1" for v in BLAS_VARS):
        return
    os.environ.update({v: "1" for v in BLAS_VARS})
    if "numpy" in sys.modules:   # OpenBLAS read its thread count at load: start again
        sys.stdout.flush()
        argv = command_line(args).split()[1:]
        os.execve(sys.executable, [sys.executable, "-m", "mpflight", *argv],
                  dict(os.environ, PYTHONPATH=os.pathsep.join(
                      p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)))


def run(args: argparse.Namespace) -> int:
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        print(f"mpflight bench: unknown section(s) {', '.join(unknown)} (choose from "
              f"{', '.join(SECTIONS)})", file=sys.stderr)
        return 2
    _pin_blas(args)
    if not (ROOT / "benchmarks").is_dir():
        print(f"mpflight bench: needs a source checkout ({ROOT / 'benchmarks'} not found)",
              file=sys.stderr)
        return 2
    sys.path.insert(0, str(ROOT))
    from mpflight import bench_sections as bs

    page = bs.Page(command_line(args), args.quick)
    page.add(bs.machine())
    for name in sections:
        t0, load0 = time.perf_counter(), os.getloadavg()[0]
        print(f"mpflight bench: {name} ...", file=sys.stderr, flush=True)
        body = getattr(bs, f"section_{name}")(args.quick, args.seed)
        page.add(body + f"\n_Section measured in {time.perf_counter() - t0:.0f} s; load average "
                        f"{load0:.2f} at its start, {os.getloadavg()[0]:.2f} at its end._\n")
    text = page.text()
    print(text)
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
        print(f"mpflight bench: wrote {args.output}", file=sys.stderr)
    return 0
