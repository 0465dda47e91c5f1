"""A study of the longitudinal MPC's horizon N and control horizon Nu (issue 6, item 5).

Run (each step reads what the previous one wrote under ``--out``, default
``/tmp/lon-horizon``; the cells' controllers are cached under ``--out``/cache)::

    PYTHONPATH=. python benchmarks/lon_horizon.py build            # every cell of the grid
    PYTHONPATH=. python benchmarks/lon_horizon.py fly --cells 4x1,8x1,4x2,12x1,16x1
    PYTHONPATH=. python benchmarks/lon_horizon.py time --cells 4x1,8x1,4x2,12x1,16x1
    PYTHONPATH=. python benchmarks/lon_horizon.py gains --cells 4x1,4x2,8x1,12x1,16x1

(``fly`` needs the cells built, ``time`` the 4x1 cell's calm s1 and windy s7 flights; the
results of docs/autopilot.md, "Horizon and move blocking", took about 15 min of building, of
which 10 in the five cells stopped at 120 s, and 7 min of flights.)

A cell ``NxNu`` is ``AutopilotConfig(lon_N=N, lon_Nu=Nu)``, all else the default. Move
blocking is what ``companion/theory/mpc.py`` defines: the first Nu moves free, then the last
free one held to the end of the horizon (u_k = u_{Nu-1}, k >= Nu); the DARE terminal cost
stays.

``build``: each cell's ``Autopilot.load(force=True)`` in a child process (stopped after
``--timeout`` s, default 120: reported as a runaway); per cell the longitudinal regions, its
mp-QP solve seconds (wall, ``Solution.seconds``), the child's CPU seconds for both axes (the
lateral law, 0.2 s, included), the coverage of the 300 seeded samples.

``fly``: ``mpflight fly`` of the default mission per cell on five scenarios (calm seed 1,
``--wind 10@270 --seed 2``, ``--scenario missions/windy.toml`` seeds 7, 1, 3), scenario-major
so that the cells alternate under the same machine load. The cell reaches the companion
process through a throw-away ``sitecustomize`` (in ``--out``/hook, first on ``PYTHONPATH``)
that defaults ``lon_N``/``lon_Nu`` of ``AutopilotConfig`` to the cell's (env
``LON_HORIZON_CELL``); each log's ``controllers`` cache key is checked to be the one ``build``
recorded for the cell. Summaries are kept, so a rerun flies only what is missing.

``time``: the longitudinal law as the control step calls it (``Axis.evaluate``: the walk from
the last region, the table scan when the walk finds none) on the closed-loop parameters of
the 4x1 cell's calm and windy seed 7 logs, every cell on the same sequence, the cells
alternating over ``--rounds`` rounds; median and p99 per call (``perf_counter``) and CPU
seconds per round (``process_time``), and the share of parameters outside the law.

``gains``: the cells' unconstrained laws (the region at theta = 0) against the LQR gain.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GRID = [(n, nu) for n in (4, 8, 12, 16) for nu in (1, 2, 3) if nu <= n]
BASELINE = (4, 1)
#: name -> mpflight fly arguments
FLIGHTS = {
    "calm s1": ["--seed", "1"],
    "10@270 s2": ["--wind", "10@270", "--seed", "2"],
    "windy s7": ["--scenario", "missions/windy.toml", "--seed", "7"],
    "windy s1": ["--scenario", "missions/windy.toml", "--seed", "1"],
    "windy s3": ["--scenario", "missions/windy.toml", "--seed", "3"],
}
HOOK = '''"""Throw-away hook of benchmarks/lon_horizon.py: AutopilotConfig's lon_N, lon_Nu default
to $LON_HORIZON_CELL ("N,Nu") in this process."""
import os
_cell = os.environ.get("LON_HORIZON_CELL")
if _cell:
    from companion.flight import autopilot as _ap
    _n, _nu = (int(v) for v in _cell.split(","))
    _init = _ap.AutopilotConfig.__init__

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("lon_N", _n)
        kwargs.setdefault("lon_Nu", _nu)
        _init(self, *args, **kwargs)
    _ap.AutopilotConfig.__init__ = __init__
'''


def parse_cells(text: str) -> list[tuple[int, int]]:
    """``"4x1,8x2"`` -> [(4, 1), (8, 2)]."""
    cells = []
    for item in text.split(","):
        n, _, nu = item.strip().partition("x")
        cells.append((int(n), int(nu)))
    return cells


def label(cell: tuple[int, int]) -> str:
    return f"{cell[0]}x{cell[1]}"


# ----------------------------------------------------------------------------------------------
# build
# ----------------------------------------------------------------------------------------------

def build_one(n: int, nu: int, cache: str) -> None:
    """Child process: build (forced) the autopilot of cell (n, nu) into ``cache``; one JSON line."""
    from dataclasses import replace

    from companion.flight.autopilot import Autopilot, AutopilotConfig
    cfg = replace(AutopilotConfig(), lon_N=n, lon_Nu=nu)
    cpu0 = time.process_time()
    ap = Autopilot.load(config=cfg, cache=cache, force=True, log=sys.stderr)
    info = ap.info
    print(json.dumps({"regions": info.regions["lon"], "solve_s": info.seconds["lon"],
                      "cpu_s": time.process_time() - cpu0, "coverage": info.coverage["lon"],
                      "key": info.key, "folder": str(info.folder)}))


SOLVED = re.compile(r"lon: (\d+) regions in ([\d.]+) s")


def build(args) -> int:
    out = Path(args.out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    results = _load(out / "build.json")
    cells = parse_cells(args.cells) if args.cells else GRID
    for cell in cells:
        if label(cell) not in results or args.again:
            results[label(cell)] = build_cell(cell, cache, args.timeout)
        row = results[label(cell)]
        if "walk_s" not in row and not row.get("runaway"):
            row["walk_s"] = walk_time(row["folder"], args.timeout)
        _save(out / "build.json", results)
        print(label(cell), row, flush=True)
    print_build(results)
    return 0


def build_cell(cell: tuple[int, int], cache: Path, timeout: float) -> dict:
    """``Autopilot.load(force=True)`` of ``cell`` in a child stopped after ``timeout`` s: on a
    stop, the lon solve's regions and seconds if it printed them (the rest was the walk)."""
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, __file__, "_build_one", str(cell[0]), str(cell[1]),
                               str(cache)], capture_output=True, text=True, timeout=timeout,
                              check=True)
        row = json.loads(done.stdout.strip().splitlines()[-1])
    except subprocess.TimeoutExpired as stopped:
        err = stopped.stderr or b""
        found = SOLVED.search(err.decode() if isinstance(err, bytes) else err)
        row = {"runaway": True}
        if found:
            row.update(regions=int(found.group(1)), solve_s=float(found.group(2)))
    row["wall_s"] = time.perf_counter() - t0
    return row


def walk_time(folder: str, timeout: float) -> float | None:
    """Seconds to load the lon law cached in ``folder`` (a build's) and build its region walk
    (what every companion start pays, ``Axis``), in a child; None beyond ``timeout``."""
    try:
        done = subprocess.run([sys.executable, __file__, "_walk_one", folder],
                              capture_output=True, text=True, timeout=timeout, check=True)
    except subprocess.TimeoutExpired:
        return None
    return float(done.stdout.strip().splitlines()[-1])


def walk_one(folder: str) -> None:
    """Child process: print the seconds of ``Solution.load`` + ``.walk`` of the lon law in
    ``folder``."""
    from companion.theory.mpqp import Solution
    t0 = time.perf_counter()
    _ = Solution.load(Path(folder) / "lon.npz").walk
    print(time.perf_counter() - t0)


def print_build(results: dict) -> None:
    print("\n| N x Nu | regions | lon solve s | walk s (each start) | build wall s | build CPU s "
          "| coverage | build under 30 s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in sorted(results.items(), key=lambda kv: parse_cells(kv[0])[0]):
        if r.get("runaway"):
            solved = (f"{r['regions']} | {r['solve_s']:.1f} | not done" if "regions" in r
                      else "- | not done | -")
            print(f"| {name} | {solved} | stopped at {r['wall_s']:.0f} | - | - | no |")
            continue
        walk = "stopped" if r["walk_s"] is None else f"{r['walk_s']:.1f}"
        print(f"| {name} | {r['regions']} | {r['solve_s']:.1f} | {walk} | {r['wall_s']:.1f} | "
              f"{r['cpu_s']:.1f} | {r['coverage']:.3f} | {'yes' if r['wall_s'] < 30 else 'no'} |")


# ----------------------------------------------------------------------------------------------
# fly
# ----------------------------------------------------------------------------------------------

def _hook(out: Path) -> Path:
    hook = out / "hook"
    hook.mkdir(parents=True, exist_ok=True)
    (hook / "sitecustomize.py").write_text(HOOK)
    return hook


def fly_one(out: Path, cell: tuple[int, int], flight: str) -> dict:
    """One ``mpflight fly`` of ``flight`` with cell ``cell``; its summary (kept on disk)."""
    stem = f"{label(cell)}_{flight.replace(' ', '_').replace('@', 'at')}"
    summary = out / "flights" / f"{stem}.json"
    log = out / "flights" / f"{stem}.mcap"
    if summary.exists():
        return json.loads(summary.read_text())
    summary.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": f"{_hook(out)}{os.pathsep}{ROOT}",
           "MPFLIGHT_CACHE": str(out / "cache"), "LON_HORIZON_CELL": f"{cell[0]},{cell[1]}"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-m", "mpflight", "fly", *FLIGHTS[flight], "--log", str(log),
                    "--summary", str(summary)], cwd=ROOT, env=env, check=False,
                   stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = json.loads(summary.read_text())
    _check_cell(out, log, cell)
    result["cpu_s"] = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    result["throttle_idle"], result["throttle_full"] = throttle_shares(log)
    summary.write_text(json.dumps(result, indent=1))
    return result


def throttle_shares(log: Path, tol: float = 1e-3) -> tuple[float, float]:
    """Shares of the longitudinal MPC's steps (``/mpc/output``) with the throttle within
    ``tol`` of idle (0) and of full (1)."""
    from companion.logread import FlightLogReader
    idle = full = n = 0
    for _, rec in FlightLogReader(log).json_messages("/mpc/output"):
        if rec.get("controller") == "mpc_lon":
            n += 1
            idle += rec["u"][1] <= tol
            full += rec["u"][1] >= 1.0 - tol
    return idle / max(n, 1), full / max(n, 1)


def _check_cell(out: Path, log: Path, cell: tuple[int, int]) -> None:
    """The log's controllers are the cell's: their cache key (``controllers`` metadata) is the
    one ``build`` recorded for the cell (the hook took effect)."""
    from companion.logread import FlightLogReader
    want = _load(out / "build.json")[label(cell)]["key"]
    meta = dict(FlightLogReader(log).metadata()).get("controllers", {})
    if meta.get("key") != want:
        raise SystemExit(f"{log}: controllers {meta.get('key')}, not cell {label(cell)}'s {want}")


def fly(args) -> int:
    out = Path(args.out)
    cells = parse_cells(args.cells)
    flights = [f.strip() for f in args.flights.split(",")] if args.flights else list(FLIGHTS)
    results: dict = {}
    for flight in flights:
        for cell in cells:
            results.setdefault(label(cell), {})[flight] = fly_one(out, cell, flight)
            r = results[label(cell)][flight]
            print(f"{label(cell)} {flight}: alt {r['altitude_rms_m']:.3f} "
                  f"as {r['airspeed_rms_mps']:.3f} xt {r['cross_track_rms_m']:.3f}", flush=True)
    print_flights(results, flights)
    return 0


def print_flights(results: dict, flights: list[str]) -> None:
    cols = [("altitude RMS m", "altitude_rms_m", "{:.3f}"),
            ("airspeed RMS m/s", "airspeed_rms_mps", "{:.3f}"),
            ("cross-track RMS m", "cross_track_rms_m", "{:.3f}"),
            ("fallbacks", "mpc_fallbacks", "{}"),
            ("pitch violations", None, "{}"),
            ("sim s", "sim_seconds", "{:.1f}"),
            ("realtime factor", "realtime_factor", "{:.1f}"),
            ("CPU s", "cpu_s", "{:.1f}"),
            ("throttle idle / full", None, "{:.2f} / {:.2f}")]
    print("\n| flight | N x Nu | " + " | ".join(c[0] for c in cols) + " | completed |")
    print("|---|---|" + "---|" * (len(cols) + 1))
    for flight in flights:
        for name, per in results.items():
            r = per[flight]
            extra = {"pitch violations": (r["constraint_violations"]["pitch"],),
                     "throttle idle / full": (r["throttle_idle"], r["throttle_full"])}
            vals = [fmt.format(*extra[name]) if key is None else fmt.format(r[key])
                    for name, key, fmt in cols]
            print(f"| {flight} | {name} | " + " | ".join(vals) + f" | {r['completed']} |")


# ----------------------------------------------------------------------------------------------
# time
# ----------------------------------------------------------------------------------------------

def _thetas(out: Path) -> list[list[float]]:
    """The longitudinal parameters of the baseline cell's calm and windy seed 7 flights."""
    from companion.logread import FlightLogReader
    thetas = []
    for flight in ("calm_s1", "windy_s7"):
        log = out / "flights" / f"{label(BASELINE)}_{flight}.mcap"
        for _, rec in FlightLogReader(log).json_messages("/mpc/output"):
            if rec.get("controller") == "mpc_lon" and all(map(math.isfinite, rec["x"])):
                thetas.append([float(v) for v in rec["x"]])
    return thetas


def time_laws(args) -> int:
    from dataclasses import replace

    import numpy as np

    from companion.flight.autopilot import Autopilot, AutopilotConfig
    out = Path(args.out)
    cells = parse_cells(args.cells)
    thetas = [np.array(t) for t in _thetas(out)]
    laws = {}
    for cell in cells:
        cfg = replace(AutopilotConfig(), lon_N=cell[0], lon_Nu=cell[1])
        laws[cell] = Autopilot.load(config=cfg, cache=out / "cache", log=sys.stderr).lon.evaluate
    times = {cell: [] for cell in cells}
    cpu = {cell: [] for cell in cells}
    outside = {}
    for _ in range(args.rounds):
        for cell, law in laws.items():
            hint, miss, clock = -1, 0, time.perf_counter
            c0 = time.process_time()
            for theta in thetas:
                t0 = clock()
                _, region = law(theta, hint)
                times[cell].append(clock() - t0)
                if region >= 0:
                    hint = region
                else:
                    miss += 1
            cpu[cell].append(time.process_time() - c0)
            outside[cell] = miss / len(thetas)
    print(f"\n{len(thetas)} parameters (4x1 calm s1 + windy s7 logs), {args.rounds} rounds, "
          "cells alternating")
    print("| N x Nu | median us | p99 us | CPU s per round (min) | outside the law |")
    print("|---|---|---|---|---|")
    for cell in cells:
        t = np.array(times[cell]) * 1e6
        print(f"| {label(cell)} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} | "
              f"{min(cpu[cell]):.3f} | {outside[cell]:.4f} |")
    return 0


def gains(args) -> int:
    """The unconstrained longitudinal law of each cell (its region at theta = 0: K's first
    move, the u_a and theta columns) beside the LQR gain of the same (A, B, C'QC, R)."""
    from dataclasses import replace

    import numpy as np

    from companion.flight.autopilot import (DEFAULT_MODEL, Autopilot, AutopilotConfig,
                                            longitudinal_mpc)
    from companion.theory.tube import lqr
    from contract.linear_model import LinearModel
    out = Path(args.out)
    mpc = longitudinal_mpc(LinearModel.load(DEFAULT_MODEL), AutopilotConfig())
    Q = mpc.C.T @ mpc.Q @ mpc.C
    lqr_gain, _ = lqr(mpc.A, mpc.B, Q, mpc.R)
    print("| law | throttle on u_a | throttle on theta | elevator on u_a | elevator on theta |")
    print("|---|---|---|---|---|")
    rows = [("LQR", lqr_gain)]
    for cell in parse_cells(args.cells):
        cfg = replace(AutopilotConfig(), lon_N=cell[0], lon_Nu=cell[1])
        sol = Autopilot.load(config=cfg, cache=out / "cache", log=sys.stderr).lon.solution
        rows.append((label(cell), sol.regions[sol.locate(np.zeros(sol.n_theta))].K[:2]))
    for name, K in rows:
        print(f"| {name} | {K[1, 0]:.3f} | {K[1, 3]:.3f} | {K[0, 0]:.3f} | {K[0, 3]:.3f} |")
    return 0


# ----------------------------------------------------------------------------------------------

def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def _save(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=1))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_build_one":
        build_one(int(argv[1]), int(argv[2]), argv[3])
        return 0
    if argv and argv[0] == "_walk_one":
        walk_one(argv[1])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/lon-horizon")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("build")
    p.add_argument("--cells", help="e.g. 4x1,8x2 (default: the grid N 4,8,12,16 x Nu 1,2,3)")
    p.add_argument("--timeout", type=float, default=120.0)
    p.add_argument("--again", action="store_true", help="build cells already in build.json again")
    p = sub.add_parser("fly")
    p.add_argument("--cells", required=True)
    p.add_argument("--flights", help="comma-separated names of FLIGHTS (default: all five)")
    p = sub.add_parser("time")
    p.add_argument("--cells", required=True)
    p.add_argument("--rounds", type=int, default=5)
    p = sub.add_parser("gains")
    p.add_argument("--cells", required=True)
    args = parser.parse_args(argv)
    return {"build": build, "fly": fly, "time": time_laws, "gains": gains}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
