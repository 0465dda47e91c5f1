"""Per-call CPU cost of the companion's control step and estimator, optionally against another commit.

Run: ``PYTHONPATH=. python benchmarks/control_step.py [--duration 60] [--repeat 3] [--against REV]``.

An in-process flight of the default mission (``tests/inprocess_loop``: JSBSim bridge and
``Core``, MPC autopilot, MHE wind) records the inputs of every call of the autopilot
(``MpcController.step``, 20 Hz), of guidance (``MissionGuidance.update`` from a snapshot taken
at 5 s, 20 Hz) and of the wind estimator (``EstimatorWindSource.on_frame`` at 120 Hz with
``estimate()`` at 20 Hz, on a fresh source); then each is replayed in a tight loop and timed
with ``time.process_time`` (best of ``--repeat``). A tight loop runs warmer than the flight
(where JSBSim and the link run between the calls): these are lower bounds, the in-flight rows
are in ``benchmarks/full_loop.py``.

With ``--against REV`` the same measurement also runs in a temporary git worktree of REV, the
two interleaved (this tree, REV, this tree, ...; each in a fresh process), and the table shows
both and their ratio, measured in the same run on the same machine load.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(os.environ.get("CONTROL_STEP_ROOT", Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(ROOT))


def _record(duration_s: float):
    """(controller, controller calls, guidance snapshot, guidance calls, wind calls) of a flight."""
    from benchmarks.full_loop import _loop
    from companion.flight.mission_files import load_mission
    from tests.inprocess_loop import DEFAULT_MISSION, run_frames

    mission = load_mission(DEFAULT_MISSION)
    with tempfile.TemporaryDirectory() as tmp:
        sc, fdm, encoder, link, core, _ = _loop(mission, str(Path(tmp) / "c.mcap"), "mpc", False)
        ctl_calls, nav_calls, wind_calls = [], [], []
        ctl_step, nav_update, wind_frame = core.controller.step, core.nav.update, core.wind.on_frame

        def ctl(dt, meas, nav, sp, wind):
            ctl_calls.append((dt, copy.deepcopy(meas), nav, sp, None if wind is None else wind.copy()))
            return ctl_step(dt, meas, nav, sp, wind)

        def nav(dt, state, wind):
            nav_calls.append((dt, (state.north, state.east), (state.vn, state.ve), state.airspeed,
                              tuple(wind)))
            return nav_update(dt, state, wind)

        def frame(meas, kinds):
            wind_calls.append((copy.deepcopy(meas), kinds))
            return wind_frame(meas, kinds)

        core.controller.step, core.wind.on_frame = ctl, frame
        frames = int(duration_s * sc.physics_rate_hz)
        warm = min(frames // 2, int(5 * sc.physics_rate_hz))
        run_frames(core, fdm, encoder, link, warm)
        snapshot = copy.deepcopy(core.nav.guidance)
        core.nav.update = nav
        run_frames(core, fdm, encoder, link, frames - warm, first=warm)
        controller = core.controller
        controller.step = ctl_step
    return controller, ctl_calls, snapshot, nav_calls, wind_calls


def measure(duration_s: float, repeat: int) -> dict[str, float]:
    """CPU microseconds per call of each part (best of ``repeat`` replays)."""
    from companion.wind_source import make_wind_source

    controller, ctl_calls, snapshot, nav_calls, wind_calls = _record(duration_s)

    def best(run) -> float:
        times = []
        for _ in range(repeat):
            times.append(run())
        return min(times)

    def autopilot() -> float:
        t0 = time.process_time()
        for call in ctl_calls:
            controller.step(*call)
        return (time.process_time() - t0) / len(ctl_calls)

    def guidance() -> float:
        g = copy.deepcopy(snapshot)
        t0 = time.process_time()
        for call in nav_calls:
            g.update(*call)
        return (time.process_time() - t0) / len(nav_calls)

    def wind() -> float:
        source = make_wind_source("mhe")
        t0 = time.process_time()
        for k, call in enumerate(wind_calls):
            source.on_frame(*call)
            if k % 6 == 0:
                source.estimate()
        return (time.process_time() - t0) / len(wind_calls)

    return {"autopilot step (MpcController.step, 20 Hz)": 1e6 * best(autopilot),
            "guidance step (MissionGuidance.update, 20 Hz)": 1e6 * best(guidance),
            "wind estimator frame (on_frame at 120 Hz, estimate at 20 Hz)": 1e6 * best(wind)}


def _child(root: Path, args: argparse.Namespace) -> dict[str, float]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--json", "--duration",
           str(args.duration), "--repeat", str(args.repeat)]
    env = dict(os.environ, CONTROL_STEP_ROOT=str(root), PYTHONPATH=str(root))
    out = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds recorded")
    ap.add_argument("--repeat", type=int, default=3, help="replays per part (the least CPU counts)")
    ap.add_argument("--against", metavar="REV", help="also measure git revision REV, interleaved")
    ap.add_argument("--passes", type=int, default=2, help="with --against: interleaved passes")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.json:
        print(json.dumps(measure(args.duration, args.repeat)))
        return 0
    load0 = os.getloadavg()[0]
    if not args.against:
        rows = {k: (v, None) for k, v in measure(args.duration, args.repeat).items()}
    else:
        with tempfile.TemporaryDirectory() as tmp:
            old = Path(tmp) / "rev"
            subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old), args.against],
                           cwd=ROOT, check=True)
            try:
                here, there = [], []
                for _ in range(max(1, args.passes)):
                    here.append(_child(ROOT, args))
                    there.append(_child(old, args))
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                               check=False)
        rows = {k: (min(h[k] for h in here), min(t[k] for t in there)) for k in here[0]}
    print(f"control step benchmark: {args.duration:.0f} s recorded, default mission, best of "
          f"{args.repeat} replays{f' x {args.passes} interleaved passes' if args.against else ''}, "
          f"{os.cpu_count()} CPUs, load average {load0:.2f} before / {os.getloadavg()[0]:.2f} after")
    head = f"{'part':62} {'CPU us / call':>14}"
    if args.against:
        head += f" {args.against[:12]:>14} {'ratio':>6}"
    print(head)
    for name, (now, then) in rows.items():
        line = f"{name:62} {now:14.1f}"
        if then is not None:
            line += f" {then:14.1f} {then / now:5.2f}x"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
