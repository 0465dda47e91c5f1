"""The explicit-MPC autopilot: build (region counts, seconds), per-step time of the explicit law
against its piqp twin on the same parameters, and the closed-loop step numbers against JSBSim.

    PYTHONPATH=. python benchmarks/autopilot.py [--winds calm,10@270,15@270]

The closed loop is the test's scenario (tests/test_autopilot.py: 20 m climb ramp at 2 m/s,
+2 m/s airspeed at 25 s, heading 0 -> 90 deg at 45 s), flown on the true state at 20 Hz.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from companion.flight.autopilot import Autopilot
from companion.theory.mpc import OnlineMPC


def _wind(name: str):
    if name == "calm":
        return (0.0, 0.0, 0.0)
    from contract.wind import parse_wind
    return tuple(parse_wind(name))


class OsqpQP:
    """osqp on the same condensed QP as :class:`OnlineQP` (z, H theta + c, b + F theta; the
    parameter box not enforced), set up once and updated each call, warm-started as a control
    loop would. ``settings`` go to ``OSQP.setup`` (defaults: osqp's own). ``solve`` returns z or
    None when osqp does not report solved."""

    def __init__(self, problem, **settings):
        import osqp
        import scipy.sparse as sp
        self.problem, self._solved = problem, osqp.SolverStatus.OSQP_SOLVED
        m = problem.n_constraints
        self._osqp = osqp.OSQP()
        self._osqp.setup(P=sp.triu(problem.Q, format="csc"), q=problem.c.copy(),
                         A=sp.csc_matrix(problem.A), l=np.full(m, -np.inf), u=problem.b.copy(),
                         verbose=False, **settings)

    def solve(self, theta: np.ndarray) -> np.ndarray | None:
        p = self.problem
        self._osqp.update(q=p.H @ theta + p.c, u=p.b + p.F @ theta)
        res = self._osqp.solve()
        return np.array(res.x) if res.info.status_val == self._solved else None


def solver_times(ap: Autopilot, thetas: np.ndarray, axis: str, solvers: dict | None = None
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Seconds per parameter: the axis's explicit law from the previous region
    (``Solution.hinted("table")``: the walk from it, the table scan when it finds none; NaN where
    outside; the autopilot calls its float-list variant ``Axis.evaluate``, the same regions and
    z) and each online solver (name -> ``solve(theta)``;
    default the piqp twin), interleaved so that all see the same machine load. Returns
    (times, answers): name -> seconds (n,), and solver name -> z (n, nz), NaN rows where None."""
    ax = getattr(ap, axis)
    solvers = solvers or {"piqp": OnlineMPC(ax.mpc).solve}
    out = {"explicit": np.empty(len(thetas))} | {k: np.empty(len(thetas)) for k in solvers}
    answers = {k: np.full((len(thetas), ax.mpc.to_mpqp().Q.shape[0]), np.nan) for k in solvers}
    law, hint = ax.solution.hinted("table"), -1
    for i, theta in enumerate(thetas):
        t0 = time.perf_counter()
        _, region = law(theta, hint)
        out["explicit"][i] = time.perf_counter() - t0 if region >= 0 else np.nan
        hint = region
        for name, solve in solvers.items():
            t0 = time.perf_counter()
            z = solve(theta)
            out[name][i] = time.perf_counter() - t0
            if z is not None:
                answers[name][i] = z
    return out, answers


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--winds", default="calm,10@0,10@90,10@180,10@270,15@270")
    args = parser.parse_args()
    sys.path.insert(0, ".")
    from tests.test_autopilot import fly, step_metrics
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        ap = Autopilot.load(cache=cache, force=True)
        total = time.perf_counter() - t0
    info = ap.info
    print(f"\nbuild (fresh cache, {total:.1f} s in all)\n")
    print("| controller | parameters | regions | build s | coverage |\n|---|---|---|---|---|")
    for k in ("lon", "lat"):
        print(f"| {k} | {getattr(ap, k).mpc.n_theta} | {info.regions[k]} | {info.seconds[k]:.2f} | "
              f"{info.coverage[k]:.3f} |")
    rows, timing = [], {"lon": ([], []), "lat": ([], [])}
    for name in args.winds.split(","):
        log = fly(ap, _wind(name))
        rows.append((name, step_metrics(log)))
        for k in ("lon", "lat"):
            t, _ = solver_times(ap, log[f"theta_{k}"], k)
            timing[k][0].extend(t["explicit"][np.isfinite(t["explicit"])])
            timing[k][1].extend(t["piqp"])
    print("\nper-step time on the closed-loop parameters: explicit law (point location + affine "
          "law, where it decided) and the piqp twin, microseconds\n")
    print("| controller | explicit median | explicit p99 | twin median | twin p99 | twin/explicit (median) |")
    print("|---|---|---|---|---|---|")
    for k, (e, t) in timing.items():
        e, t = np.array(e) * 1e6, np.array(t) * 1e6
        print(f"| {k} | {np.median(e):.0f} | {np.percentile(e, 99):.0f} | {np.median(t):.0f} | "
              f"{np.percentile(t, 99):.0f} | {np.median(t) / np.median(e):.1f} |")
    keys = list(rows[0][1])
    print("\nclosed loop against JSBSim (see tests/test_autopilot.py::step_metrics)\n")
    print("| metric | " + " | ".join(n for n, _ in rows) + " |")
    print("|---" * (len(rows) + 1) + "|")
    for key in keys:
        print(f"| {key} | " + " | ".join(f"{m[key]:.2f}" for _, m in rows) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
