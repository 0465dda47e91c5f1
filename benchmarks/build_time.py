"""``mpflight build --force`` time: what a first ``mpflight fly`` (a fresh machine, CI, a changed
controller configuration) waits for before it flies.

Run: ``PYTHONPATH=. python benchmarks/build_time.py [--tree DIR ...] [--rounds 2]``. Each
``--tree`` is a checkout of this project (default: this one); to compare with the main branch::

    git worktree add --detach /tmp/build-base main
    PYTHONPATH=. python benchmarks/build_time.py --tree /tmp/build-base --tree . --rounds 2

Every round builds both controllers once in each tree in turn (interleaved, so the machine's
drifting load hits every tree alike), each into a fresh temporary cache folder, in a child
process (``PYTHONPATH`` = the tree). The table shows per build the wall and CPU seconds of the
whole command (``RUSAGE_CHILDREN``: imports, the two mp-QP solves, the saves) and each
controller's region count and solve seconds as the command prints them.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def build_once(tree: Path) -> tuple[float, float, dict[str, tuple[int, float]]]:
    """(wall s, CPU s, {controller: (regions, solve s)}) of one ``mpflight build --force``."""
    cache = tempfile.mkdtemp(prefix="mpflight-build-")
    try:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "mpflight", "build", "--force", "--cache", cache],
                             cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                             capture_output=True, text=True, check=True).stdout
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    axes = {}
    for line in out.splitlines():
        parts = line.split()
        if parts and parts[0] in ("lon", "lat"):
            axes[parts[0]] = (int(parts[1]), float(parts[2]))
    return wall, cpu, axes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", action="append", type=Path, default=None,
                        help="a checkout of the project (repeatable; default: this one)")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args(argv)
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"mpflight build --force, {args.rounds} rounds interleaved, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f} before")
    print(f"{'tree':<40} {'round':>5} {'wall s':>7} {'CPU s':>7} {'lon regions':>11} "
          f"{'lon s':>6} {'lat regions':>11} {'lat s':>6}")
    for rnd in range(args.rounds):
        for tree in trees:
            wall, cpu, axes = build_once(tree)
            (lon_n, lon_s), (lat_n, lat_s) = axes["lon"], axes["lat"]
            print(f"{str(tree):<40} {rnd:>5} {wall:>7.2f} {cpu:>7.2f} {lon_n:>11} {lon_s:>6.2f} "
                  f"{lat_n:>11} {lat_s:>6.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
