"""Start-up and shut-down of ``mpflight fly``: where the wall time outside the flight goes.

Run: ``PYTHONPATH=. python benchmarks/startup.py [--tree DIR ...] [--rounds 3]``. Each ``--tree``
is a checkout of this project (default: this one); to compare with the main branch::

    git worktree add /tmp/startup-base main
    PYTHONPATH=. python benchmarks/startup.py --tree /tmp/startup-base --tree . --rounds 3

Every round runs, for each tree in turn (interleaved, so the machine's drifting load hits every
tree alike), two flights of the default mission, calm, seed 1:

1. the steps of ``mpflight.fly.run`` in a child process (``PYTHONPATH`` = the tree), timed from
   outside its functions (``mpflight.pair._spawn`` is wrapped to time-stamp the children's
   starts, a thread watches the children's output every millisecond, the GCS client's
   ``fly_mission`` and ``poll`` are wrapped to stamp the upload's end and the first
   MISSION_CURRENT saying COMPLETE), phases in wall seconds: spawn -> READY of the companion
   (its READY line, or ``Pair.start``'s return in a tree whose ``Pair.start`` returns at READY);
   the bridge's spawn -> trimmed (its ``reading the target`` line with ``--target -``; a bridge
   given its target on the command line prints none: its ``mpflight sim: lockstep ... bound``
   line, printed just before it sends frame 0); start -> first frame (that ``bound`` line); the
   mission upload (``GcsClient.fly_mission``: home, upload, arm, start); the flight (upload done
   -> COMPLETE seen); the tail (COMPLETE -> ``fly`` returns); the stop (``Pair.stop``); the
   summary (``companion.metrics.flight_metrics`` reading the log); plus the CPU seconds of the
   parent and of both children (``RUSAGE_CHILDREN``);
2. ``python -m mpflight fly`` itself, end to end: its process wall time and the summary's
   ``wall_seconds`` and ``realtime_factor``.

``--start-only`` runs only the pair's start and stop (no mission, no ``mpflight fly``): many
rounds in a minute. With ``--pycache`` each tree is also run with its bytecode cached (a column
``<tree> +pyc``): ``PYTHONDONTWRITEBYTECODE=1`` (set in some environments) makes every process
compile the project's modules from source at each start. The table shows each phase's median
over the rounds, min-max in brackets. On a shared machine the load only adds time (two children
starting at once on two cores busy with other work start one after the other): the minimum is
the better estimate of an idle machine. Compare trees within one run, not across runs.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve()
#: (key, label) of the phases, in the order they happen
PHASES = (("companion_ready", "spawn -> READY, companion"),
          ("bridge_ready", "spawn -> trimmed, bridge"),
          ("first_frame", "start -> first frame"),
          ("upload", "mission upload (home, items, arm, start)"),
          ("flight", "flight (upload -> COMPLETE)"),
          ("tail", "tail (COMPLETE -> fly returns)"),
          ("stop", "stop (Pair.stop)"),
          ("summary", "summary (log read)"),
          ("total", "total (prepare -> summary)"),
          ("cpu", "CPU s, parent + children"),
          ("fly_process", "mpflight fly: process wall"),
          ("fly_wall", "mpflight fly: wall_seconds"),
          ("fly_rtf", "mpflight fly: realtime_factor"),
          ("sim", "simulated seconds"))


def one_flight(log_dir: Path, start_only: bool = False) -> dict[str, float]:
    """Fly the default mission as ``mpflight.fly.run`` does, returning the phases (wall s);
    ``start_only``: start the pair, stop it once the bridge has started (no mission)."""
    import resource

    from mpflight import fly as F
    from mpflight import pair as P
    from mpflight.gcs_client import GcsClient
    from pymavlink.dialects.v20.common import MISSION_STATE_COMPLETE as complete

    stamps: dict[str, float] = {}
    spawned: dict[str, float] = {}
    spawn = P._spawn

    def timed_spawn(name, *a, **kw):
        spawned.setdefault(name, time.monotonic())
        return spawn(name, *a, **kw)

    P._spawn = timed_spawn
    parser = argparse.ArgumentParser()
    F.add_arguments(parser)
    args = parser.parse_args(["--log", str(log_dir / "fly.mcap")])
    cpu0 = time.process_time()
    t0 = time.monotonic()
    mission_path, mission, log_path, scenario_path, flown = F.setup(args, "fly")
    client = GcsClient()
    upload, poll = client.fly_mission, client.poll

    def timed_upload(*a, **kw):
        upload(*a, **kw)
        stamps["uploaded"] = time.monotonic()

    def timed_poll(*a, **kw):
        out = poll(*a, **kw)
        if client.mission_state == complete and "complete" not in stamps:
            stamps["complete"] = time.monotonic()
        return out

    client.fly_mission, client.poll = timed_upload, timed_poll
    pair = P.Pair(F.companion_args(args, flown, mission_path, mission, log_path,
                                   f"127.0.0.1:{client.address[1]}", hold=True), scenario_path)
    watcher = threading.Thread(target=_watch_bridge, args=(pair, stamps), daemon=True)
    start = time.monotonic()
    watcher.start()
    try:
        pair.start()
        ready = time.monotonic()
        if start_only:
            watcher.join(60.0)
            flown_end = time.monotonic()
            seen = {}
        else:
            seen = F.fly(pair, client, mission, args.max_sim_s, args.timeout)
            flown_end = time.monotonic()
    finally:
        pair.stop()
        client.close()
    stopped = time.monotonic()
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = {"companion_ready": stamps.get("ready", ready) - start,
               "bridge_ready": stamps["trimmed"] - spawned["bridge"],
               "first_frame": stamps["bridge"] - start, "stop": stopped - flown_end,
               "cpu": time.process_time() - cpu0 + kids.ru_utime + kids.ru_stime}
    if start_only:
        return started
    from companion.metrics import flight_metrics
    summary = flight_metrics(str(log_path), len(mission.items))
    end = time.monotonic()
    if seen.get("end_reason") != "complete":
        raise SystemExit(f"the flight did not complete: {seen.get('end_reason')}")
    return {**started, "upload": stamps["uploaded"] - ready,
            "flight": stamps["complete"] - stamps["uploaded"],
            "tail": flown_end - stamps["complete"], "summary": end - stopped, "total": end - t0,
            "cpu": time.process_time() - cpu0 + kids.ru_utime + kids.ru_stime,
            "sim": summary["sim_seconds"]}


def _watch_bridge(pair, stamps: dict[str, float]) -> None:
    """Stamp the bridge's start line (``mpflight sim: lockstep ... bound``: frame 0 follows) as
    ``stamps["bridge"]`` and the line it prints when trimmed, before it reads its target from
    stdin (``--target -``), as ``stamps["trimmed"]``, and the companion's READY line as
    ``stamps["ready"]`` when the pair collects its stdout (else ``Pair.start`` returns at READY),
    looking every millisecond."""
    while "bridge" not in stamps:
        companion = pair.companion
        if "ready" not in stamps and any(s.startswith("READY") for s in
                                         list(getattr(companion, "stdout", None) or [])):
            stamps["ready"] = time.monotonic()
        child = pair.bridge
        lines = list(child.stderr) if child is not None else []
        now = time.monotonic()
        if "trimmed" not in stamps and any("trimmed, reading the target" in s for s in lines):
            stamps["trimmed"] = now
        if any(", bound " in s for s in lines):
            stamps["bridge"] = now
            stamps.setdefault("trimmed", now)
        time.sleep(0.001)


def fly_process(col: Column, log_dir: Path) -> dict[str, float]:
    """``python -m mpflight fly`` end to end in the column's checkout."""
    summary = log_dir / "summary.json"
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "mpflight", "fly", "--log", str(log_dir / "e2e.mcap"),
                    "--summary", str(summary)], env=col.env(), cwd=log_dir, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.monotonic() - t0
    s = json.loads(summary.read_text())
    return {"fly_process": wall, "fly_wall": s["wall_seconds"], "fly_rtf": s["realtime_factor"]}


@dataclass(frozen=True)
class Column:
    """A checkout, run as the environment says or with the bytecode cached in ``pycache``."""
    tree: Path
    pycache: Path | None = None

    @property
    def name(self) -> str:
        return (self.tree.name or str(self.tree)) + (" +pyc" if self.pycache else "")

    def env(self) -> dict[str, str]:
        env = {**os.environ, "PYTHONPATH": str(self.tree)}
        if self.pycache is not None:      # as a Python that writes bytecode runs it
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(self.pycache)
        return env

    def warm(self) -> None:
        """Compile the checkout's packages into the cache (a first run would write them)."""
        if self.pycache is not None:
            subprocess.run([sys.executable, "-m", "compileall", "-q", *PACKAGES], check=True,
                           env=self.env(), cwd=self.tree, stdout=subprocess.DEVNULL)


#: the packages of a checkout that the flight imports
PACKAGES = ("companion", "contract", "sim_bridge", "mpflight", "missions")


def measure(col: Column, start_only: bool = False) -> dict[str, float]:
    """One round of ``col``: the timed steps (in a child process) and ``mpflight fly``
    (``start_only``: only the pair's start and stop, no flight)."""
    with tempfile.TemporaryDirectory(prefix="startup-bench-") as tmp:
        out = subprocess.run([sys.executable, str(HERE), "--one", tmp,
                              *(["--start-only"] if start_only else [])], env=col.env(),
                             cwd=tmp, check=True, capture_output=True, text=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        if not start_only:
            row.update(fly_process(col, Path(tmp)))
    return row


def table(trees: list[Column], rows: dict[Column, list[dict[str, float]]]) -> str:
    width = 44
    head = f"{'phase (wall s, median [min-max])':{width}}" + "".join(
        f"{t.name:>24}" for t in trees)
    lines = [head, "-" * len(head)]
    for key, label in PHASES:
        if any(key not in r for t in trees for r in rows[t]):
            continue
        cells = []
        for t in trees:
            vals = [r[key] for r in rows[t]]
            cells.append(f"{statistics.median(vals):7.3f} [{min(vals):.2f}-{max(vals):.2f}]")
        lines.append(f"{label:{width}}" + "".join(f"{c:>24}" for c in cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", action="append", type=Path, default=None,
                        help="a checkout to measure (repeatable; default: this one)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--pycache", action="store_true",
                        help="also measure each tree with its bytecode cached (in a temporary "
                             "PYTHONPYCACHEPREFIX, PYTHONDONTWRITEBYTECODE unset): what a "
                             "Python that writes bytecode, the default, starts with")
    parser.add_argument("--start-only", action="store_true",
                        help="only start the pair and stop it once the bridge has started (the "
                             "start and stop phases, many rounds quickly)")
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one is not None:
        from contract.threads import one_blas_thread
        one_blas_thread()
        print(json.dumps(one_flight(Path(args.one), args.start_only)))
        return 0
    with tempfile.TemporaryDirectory(prefix="startup-pyc-") as cache:
        trees = []
        for i, t in enumerate(args.tree or [HERE.parent.parent]):
            trees.append(Column(t.resolve()))
            if args.pycache:
                trees.append(Column(t.resolve(), Path(cache) / str(i)))
        for col in trees:
            col.warm()
        rows: dict[Column, list[dict[str, float]]] = {t: [] for t in trees}
        print(f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs, {args.rounds} "
              f"rounds, PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')}",
              flush=True)
        for r in range(args.rounds):
            for col in trees:
                rows[col].append(measure(col, args.start_only))
                print(f"round {r + 1} {col.name}: first frame after "
                      f"{rows[col][-1]['first_frame']:.2f} s", flush=True)
    print(table(trees, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
