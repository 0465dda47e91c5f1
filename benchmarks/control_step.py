"""Per-call CPU cost of the companion's control step and estimator, optionally against another commit.

Run: ``PYTHONPATH=. python benchmarks/control_step.py [--duration 60] [--repeat 5] [--against REV]``.

An in-process flight of the default mission (``tests/inprocess_loop``: JSBSim bridge and
``Core``, MPC autopilot, MHE wind) records the inputs of every call of the autopilot
(``MpcController.step``, 20 Hz: the state vector and body wind from the measurements, both
MPCs), of the navigator (``Navigator.update``, 20 Hz: planning, guidance, mission progress, on a
copy taken at 5 s), of guidance alone (``MissionGuidance.update``, the same calls) and of the
wind estimator (``EstimatorWindSource.on_frame`` at 120 Hz with ``estimate()`` at 20 Hz, on a
fresh source); then each is replayed and timed with ``time.process_time`` (the least of
``--repeat`` replays). "control step" is navigator + autopilot: what the core's control frame
spends in the flight stack (its own ``_nav_state``, telemetry and logging besides).

Two replays: *warm*, the calls back to back in a tight loop (a lower bound), and *cold*, each
call timed alone after six JSBSim steps and a 4 MiB memory sweep, as in the flight, where the
physics and the link run between two control steps and evict the caches (each call's own
``process_time`` pair, about 0.1 us, is included).

With ``--against REV`` both trees run in this one process: a temporary git worktree of REV is
imported beside this tree (each tree's modules swapped into ``sys.modules`` while it runs),
each records its own flight, and the replays alternate between the two (this tree, REV, this
tree, ...), so both see the same machine load; the table shows both and REV / this tree.
"""
from __future__ import annotations

import argparse
import copy
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: the project's top-level packages, imported once per tree
PACKAGES = ("benchmarks", "companion", "contract", "mpflight", "sim_bridge", "tests")
ROWS = ("autopilot (MpcController.step)", "navigator (Navigator.update)",
        "guidance alone (MissionGuidance.update)", "control step (navigator + autopilot)",
        "wind estimator frame (on_frame 120 Hz, estimate 20 Hz)")


def _record(duration_s: float) -> dict:
    """The calls of a flight of ``duration_s`` s, the snapshots to replay them on, and the
    objects the cold replay steps between calls (``fdm``)."""
    from benchmarks.full_loop import _loop
    from companion.flight.mission_files import load_mission
    from companion.wind_source import make_wind_source
    from tests.inprocess_loop import DEFAULT_MISSION, run_frames

    mission = load_mission(DEFAULT_MISSION)
    tmp = tempfile.mkdtemp(prefix="control-step-")
    sc, fdm, encoder, link, core, _ = _loop(mission, str(Path(tmp) / "c.mcap"), "mpc", False)
    ctl_calls, nav_calls, wind_calls = [], [], []
    ctl_step, nav_update, wind_frame = core.controller.step, core.nav.update, core.wind.on_frame

    def ctl(dt, meas, nav, sp, wind):
        ctl_calls.append((dt, copy.deepcopy(meas), nav, sp, None if wind is None else wind.copy()))
        return ctl_step(dt, meas, nav, sp, wind)

    def nav(dt, state, wind):
        nav_calls.append((dt, state, tuple(wind)))
        return nav_update(dt, state, wind)

    def frame(meas, kinds):
        wind_calls.append((copy.deepcopy(meas), kinds))
        return wind_frame(meas, kinds)

    core.controller.step, core.wind.on_frame = ctl, frame
    frames = int(duration_s * sc.physics_rate_hz)
    warm = min(frames // 2, int(5 * sc.physics_rate_hz))
    run_frames(core, fdm, encoder, link, warm)
    navigator = core.nav
    navigator.update = nav
    snapshot = _copy_navigator(navigator)     # the navigator as the recorded calls found it
    del snapshot.update                       # (its class's method, not the recorder)
    run_frames(core, fdm, encoder, link, frames - warm, first=warm)
    core.log.close()
    shutil.rmtree(tmp, ignore_errors=True)
    controller = core.controller
    controller.step = ctl_step
    return {"controller": controller, "ctl": ctl_calls, "navigator": snapshot, "nav": nav_calls,
            "wind": wind_calls, "fdm": fdm, "make_wind": make_wind_source}


def _copy_navigator(navigator):
    """A deep copy of ``navigator`` sharing its link-side vehicle and parameter registry (the
    replays' MISSION_ITEM_REACHED and MISSION_CURRENT go to the recorded flight's vehicle)."""
    shared = (navigator.vehicle, navigator.params)
    return copy.deepcopy(navigator, {id(o): o for o in shared})


class Tree:
    """One source tree's recorded flight and replays; ``modules`` its imported project modules
    (swapped into ``sys.modules`` while it runs)."""

    def __init__(self, root: Path, duration_s: float, modules: dict | None = None):
        self.root, self.modules = root, modules
        with self.active():
            self.rec = _record(duration_s)

    @contextmanager
    def active(self):
        """This tree's modules in ``sys.modules`` (and its root first on ``sys.path``)."""
        if self.modules is None:          # the tree this script runs from
            yield
            return
        others = {k: sys.modules.pop(k) for k in list(sys.modules) if k.split(".")[0] in PACKAGES}
        sys.modules.update(self.modules)
        sys.path.insert(0, str(self.root))
        try:
            yield
        finally:
            sys.path.remove(str(self.root))
            self.modules.update({k: sys.modules.pop(k) for k in list(sys.modules)
                                 if k.split(".")[0] in PACKAGES})
            sys.modules.update(others)

    def replay(self, cold: bool) -> dict[str, float]:
        """CPU microseconds per call of each row (one replay)."""
        with self.active():
            return self._replay(cold)

    def _replay(self, cold: bool) -> dict[str, float]:
        import numpy as np
        rec = self.rec
        sweep = np.ones(1 << 19)           # 4 MiB
        fdm = rec["fdm"]

        def evict() -> None:
            for _ in range(6):
                fdm.step()
            sweep.sum()

        def timed(calls, call) -> float:
            total = 0.0
            if cold:
                for args in calls:
                    evict()
                    t0 = time.process_time()
                    call(*args)
                    total += time.process_time() - t0
            else:
                t0 = time.process_time()
                for args in calls:
                    call(*args)
                total = time.process_time() - t0
            return 1e6 * total / len(calls)

        navigator = _copy_navigator(rec["navigator"])
        guidance = copy.deepcopy(rec["navigator"].guidance)
        gcalls = [(dt, (s.north, s.east), (s.vn, s.ve), s.airspeed, w) for dt, s, w in rec["nav"]]
        source = rec["make_wind"]("mhe")
        out = {ROWS[0]: timed(rec["ctl"], rec["controller"].step),
               ROWS[1]: timed(rec["nav"], navigator.update),
               ROWS[2]: timed(gcalls, guidance.update)}
        out[ROWS[3]] = out[ROWS[0]] + out[ROWS[1]]
        if not cold:
            t0 = time.process_time()
            for k, args in enumerate(rec["wind"]):
                source.on_frame(*args)
                if k % 6 == 0:
                    source.estimate()
            out[ROWS[4]] = 1e6 * (time.process_time() - t0) / len(rec["wind"])
        return out


def _import_tree(root: Path, duration_s: float) -> Tree:
    """A :class:`Tree` of another checkout, its modules imported apart from this tree's."""
    mine = {k: sys.modules.pop(k) for k in list(sys.modules) if k.split(".")[0] in PACKAGES}
    try:
        tree = Tree(root, duration_s, modules={})
    finally:
        sys.modules.update(mine)
    return tree


def measure(trees: list[Tree], repeat: int) -> dict[str, list[dict[str, float]]]:
    """{"warm"/"cold": per tree, the least CPU us per call of each row over ``repeat``
    replays}, the trees' replays alternating."""
    out = {}
    for mode in ("warm", "cold"):
        best = [dict() for _ in trees]
        for _ in range(repeat):
            for tree, b in zip(trees, best):
                for k, v in tree.replay(mode == "cold").items():
                    b[k] = min(v, b.get(k, v))
        out[mode] = best
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds recorded")
    ap.add_argument("--repeat", type=int, default=5, help="replays per part (the least CPU counts)")
    ap.add_argument("--against", metavar="REV", help="also measure git revision REV, interleaved")
    args = ap.parse_args()
    from contract.threads import one_blas_thread
    one_blas_thread()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        trees = [Tree(ROOT, args.duration)]
        if args.against:
            old = Path(tmp) / "rev"
            subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old), args.against],
                           cwd=ROOT, check=True)
            try:
                trees.append(_import_tree(old, args.duration))
                results = measure(trees, args.repeat)
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                               check=False)
        else:
            results = measure(trees, args.repeat)
    print(f"control step benchmark: {args.duration:.0f} s recorded, default mission, least of "
          f"{args.repeat} replays{' alternating between the trees' if args.against else ''}, "
          f"{os.cpu_count()} CPUs, load average {load0:.2f} before / {os.getloadavg()[0]:.2f} after")
    for mode, per_tree in results.items():
        head = f"{mode + ': CPU us per call':58} {'this tree':>10}"
        if args.against:
            head += f" {args.against[:12]:>12} {'ratio':>6}"
        print("\n" + head)
        for name in ROWS:
            if name not in per_tree[0]:
                continue
            line = f"{name:58} {per_tree[0][name]:10.1f}"
            if args.against:
                then = per_tree[1][name]
                line += f" {then:12.1f} {then / per_tree[0][name]:5.2f}x"
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
