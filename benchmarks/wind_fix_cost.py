"""The wind estimator's CPU per GNSS fix, on the inputs of a seeded in-process flight.

Run: ``PYTHONPATH=. python benchmarks/wind_fix_cost.py [--duration 240] [--wind 0 10]
[--repeat 3] [--trees . /tmp/base]``. For each wind speed, one seeded flight of the default
mission (``tests/inprocess_loop.py``, MPC autopilot, MHE wind) records every call the companion
makes on its ``WindEstimator`` (on_airspeed, on_attitude, on_gps); the recording is then replayed
into a fresh ``WindEstimator`` of each tree in ``--trees`` (a subprocess each, its code on
PYTHONPATH), interleaved, ``--repeat`` times, and the least CPU of the repeats is shown:

* fix call: mean ``time.process_time`` of the calls that processed a fix (a step, a gated or a
  predicted period), the cost the control frame of a fix waits for;
* all calls: the estimator's CPU over the flight per fix;
* hash: of every estimate published (time, wind, covariance, status, method), to compare trees
  bit for bit.

The replay runs warm (nothing else between the calls): inside the flight the fix frame costs
about 3x more (caches evicted by the physics and the MPC between fixes); the ratio between trees
is the number to read.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def record(path: str, duration_s: float, wind_mps: float) -> int:
    """Fly the seeded default mission and pickle the wind estimator's calls; returns the fixes."""
    from companion.controllers import MpcController
    from companion.flight.mission_files import load_mission
    from companion.wind_source import make_wind_source
    from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, encoder, link = bridge_for(mission, wind_speed=wind_mps)
    wind = make_wind_source("mhe")
    calls: list[tuple[str, tuple]] = []
    est = wind.estimator
    for name in ("on_airspeed", "on_attitude", "on_gps"):
        def logged(*a, _fn=getattr(est, name), _name=name):
            calls.append((_name, a))
            return _fn(*a)
        setattr(est, name, logged)
    core = started_core(mission, MpcController(), wind, None)
    run_frames(core, fdm, encoder, link, int(duration_s * sc.physics_rate_hz))
    with open(path, "wb") as f:
        pickle.dump(calls, f)
    return sum(1 for name, _ in calls if name == "on_gps")


def replay(path: str) -> None:
    """Replay a recording into this tree's WindEstimator; print CPU per fix call, per fix, hash."""
    from companion.flight.wind import WindEstimator

    with open(path, "rb") as f:
        calls = pickle.load(f)
    est = WindEstimator()
    d = est.diagnostics
    out, fix_cpu = [], []
    t_all = time.process_time()
    for name, args in calls:
        k0 = d.steps + d.gated + d.dropped
        t0 = time.process_time()
        getattr(est, name)(*args)
        dt = time.process_time() - t0
        if d.steps + d.gated + d.dropped != k0:
            fix_cpu.append(dt)
        e = est.estimate
        out.append((e.t_s, e.wind_ned.tobytes(), e.cov_ned.tobytes(), e.status, e.method))
    t_all = time.process_time() - t_all
    fixes = sum(1 for name, _ in calls if name == "on_gps")
    digest = hashlib.sha256(repr(out).encode()).hexdigest()[:16]
    print(f"{sum(fix_cpu) / len(fix_cpu):.9f} {t_all / fixes:.9f} {digest} {d.steps} {d.gated}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=240.0)
    ap.add_argument("--wind", type=float, nargs="+", default=[0.0, 10.0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--trees", nargs="+", default=[str(ROOT)])
    ap.add_argument("--replay", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.replay:
        replay(args.replay)
        return 0
    sys.path.insert(0, str(ROOT))
    from contract.threads import one_blas_thread
    one_blas_thread()
    trees = [str(Path(t).resolve()) for t in args.trees]
    print(f"{'wind':>5s} {'tree':40s} {'fix call (us)':>14s} {'all calls/fix (us)':>19s} "
          f"{'ratio':>6s}  hash (steps, gated)")
    with tempfile.TemporaryDirectory() as tmp:
        for wind in args.wind:
            path = os.path.join(tmp, f"wind{wind:g}.pkl")
            fixes = record(path, args.duration, wind)
            best: dict[str, list] = {}
            for _ in range(args.repeat):
                for tree in trees:
                    env = dict(os.environ, PYTHONPATH=tree, OPENBLAS_NUM_THREADS="1")
                    res = subprocess.run([sys.executable, __file__, "--replay", path], env=env,
                                         cwd=tree, capture_output=True, text=True, check=True)
                    fix, per, digest, steps, gated = res.stdout.split()
                    row = [float(fix), float(per), digest, steps, gated]
                    if tree not in best or row[0] < best[tree][0]:
                        best[tree] = row
            first = best[trees[0]][0]
            for tree in trees:
                fix, per, digest, steps, gated = best[tree]
                print(f"{wind:5.0f} {tree[-40:]:40s} {1e6 * fix:14.0f} {1e6 * per:19.0f} "
                      f"{fix / first:6.2f}  {digest} ({steps}, {gated}; {fixes} fixes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
