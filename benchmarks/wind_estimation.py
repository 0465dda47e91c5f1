"""Wind-estimation study: horizontal RMS wind error after 20 s, per wind case and estimator option.

In-process JSBSim flights (``tests/wind_flight.py``: straight legs and three turns, the bridge's
default seeded sensors) in steady wind; every option runs on the same recorded messages.
Run: ``PYTHONPATH=. python benchmarks/wind_estimation.py [--seeds 1 2 3] [--duration 110]``.
Prints one table of RMS errors (m/s) and the solve times per fix (wall clock, microseconds: mean,
99th percentile, max; on a shared machine the max is whatever the scheduler did).
"""
from __future__ import annotations

import argparse

import numpy as np

from companion.flight.wind import WindEstimator
from contract.linear_model import SHIPPED_MODEL, LinearModel
from tests.wind_flight import feed, fly, scenario_for

CASES = ((6.0, 270.0), (6.0, 45.0), (10.0, 0.0), (10.0, 135.0))
OPTIONS = {
    "mhe (default)": {},
    "kf (default)": {"estimator": "kf"},
    "mhe no-latency-align": {"gnss_latency_s": 0.0},
    "mhe alpha=0": {"solve_alpha": False},
    "mhe no roll gate": {"gate_roll_rate": 0.0},
    "mhe walk 0.03": {"walk_sigma": 0.03},
    "mhe walk 0.003": {"walk_sigma": 0.003},
    "thesis mhe": {"model": "thesis"},
    "thesis kf": {"model": "thesis", "estimator": "kf"},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=110.0)
    args = ap.parse_args()
    rms = {name: [] for name in OPTIONS}
    solve = {name: [] for name in OPTIONS}
    header = "case (seed)      " + "".join(f"{n:>22s}" for n in OPTIONS)
    print(header)
    for seed in args.seeds:
        for speed, frm in CASES:
            flight = fly(scenario_for(speed, frm, seed=seed), args.duration)
            row = f"{speed:4.0f}@{frm:<5.0f} ({seed})  "
            for name, opts in OPTIONS.items():
                lm = LinearModel.load(SHIPPED_MODEL) if opts.get("model") == "thesis" else None
                track = feed(flight, WindEstimator(linear_model=lm, **opts))
                r = track.horizontal_rms(20.0)
                rms[name].append(r)
                solve[name] += [e.solve_time_s for e in track.estimates if e.steps and
                                e.status != "predicted"]
                row += f"{r:22.3f}"
            print(row)
    print("mean             " + "".join(f"{np.mean(v):22.3f}" for v in rms.values()))
    print("worst            " + "".join(f"{np.max(v):22.3f}" for v in rms.values()))
    print("solve mean (us)  " + "".join(f"{1e6 * np.mean(v):22.0f}" for v in solve.values()))
    print("solve p99 (us)   " + "".join(f"{1e6 * np.percentile(v, 99):22.0f}" for v in solve.values()))
    print("solve max (us)   " + "".join(f"{1e6 * np.max(v):22.0f}" for v in solve.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
