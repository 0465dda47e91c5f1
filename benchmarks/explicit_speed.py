"""The explicit law against daqp and piqp, one call at a time as a control loop makes it (issue 4's
online goal: explicit at least 5x faster than daqp). Prints one table, measured in one run.

    PYTHONPATH=. python benchmarks/explicit_speed.py [--trajectories 100] [--steps 15] [--quick]

Problems: the mp-QPs of ``benchmarks/mpqp_bench.py`` (double integrator, 4-state soft MPC up to
1285 regions) at the parameters their explicit controllers visit in closed loop from seeded random
initial states, and the autopilot's two QPs (``companion/flight/autopilot.py``) at the parameters
it met flying tests/test_autopilot.py's scenario against JSBSim (``mpflight bench``'s ``qp``
section's flights).

The explicit law is called as a control loop calls it: ``Solution.hinted(method)(theta, hint)``
with the previous step's region as hint (the walk across facets, the full search only when the
walk finds no region; the autopilot's ``Axis.evaluate`` with the table, the others with the tree).
daqp and piqp are ``OnlineQP(problem, solver, parameter_set=False)``: forming H theta + c and
b + F theta included, the parameter box not checked (as the autopilot's twin).

Two timings, both interleaved so that all methods see the same machine load:

* per call: ``time.perf_counter`` around each call, explicit, daqp and piqp one after the other
  at each parameter (median and p99; the timer's own cost, the median of an empty interval,
  is printed, not subtracted);
* per block: the next 100 parameters through each method in turn, wall and CPU time
  (``time.process_time``) per block, divided by 100 (no timer cost per call; the CPU figure
  leaves out time lost to other processes; the fastest block is the nearest to an idle machine
  the run saw).

The path columns count how the explicit law answered: hint hit, walk (a hint miss resolved by
crossing facets), full search (no hint, or the walk gave up). BLAS runs on one thread.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import io  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

BLOCK = 100


def _timer_cost(n: int = 2000) -> float:
    pc = time.perf_counter
    t = np.empty(n)
    for i in range(n):
        t0 = pc()
        t[i] = pc() - t0
    return float(np.median(t))


def paths(sol, law, thetas: np.ndarray) -> tuple[float, float, float]:
    """Fractions of calls answered by a hint hit, by the walk, by the full search."""
    hint, counts = -1, np.zeros(3)
    for theta in thetas:
        if hint >= 0 and sol.table.contains(hint, theta):
            counts[0] += 1
        elif hint >= 0 and sol.walk.evaluate(theta, hint)[1] >= 0:
            counts[1] += 1
        else:
            counts[2] += 1
        hint = law(theta, hint)[1]
    return tuple(counts / max(len(thetas), 1))


def per_call(law, solvers: dict, thetas: np.ndarray) -> dict[str, np.ndarray]:
    """Seconds per call of each method, interleaved at every parameter."""
    pc = time.perf_counter
    out = {k: np.empty(len(thetas)) for k in ("explicit", *solvers)}
    hint = -1
    for i, theta in enumerate(thetas):
        t0 = pc()
        hint = law(theta, hint)[1]
        out["explicit"][i] = pc() - t0
        for name, solve in solvers.items():
            t0 = pc()
            solve(theta)
            out[name][i] = pc() - t0
    return out


def per_block(law, solvers: dict, thetas: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """(median wall, mean CPU, fastest block's wall) seconds per call over blocks of BLOCK
    parameters, the methods taking turns block by block; the hint runs on across the explicit
    law's blocks. The fastest block is the nearest to an idle machine this run saw."""
    hint = [-1]

    def explicit(block):
        h = hint[0]
        for theta in block:
            h = law(theta, h)[1]
        hint[0] = h

    def online(solve):
        def run(block):
            for theta in block:
                solve(theta)
        return run

    runs = {"explicit": explicit} | {k: online(s) for k, s in solvers.items()}
    wall = {k: [] for k in runs}
    cpu = {k: 0.0 for k in runs}
    for a in range(0, len(thetas) - BLOCK + 1, BLOCK):
        block = thetas[a:a + BLOCK]
        for name, run in runs.items():
            c0, t0 = time.process_time(), time.perf_counter()
            run(block)
            wall[name].append((time.perf_counter() - t0) / BLOCK)
            cpu[name] += time.process_time() - c0
    n = max(1, (len(thetas) // BLOCK) * BLOCK)
    return {k: (float(np.median(wall[k])), cpu[k] / n, float(np.min(wall[k]))) for k in runs}


def breakdown(sol, law, qp, theta: np.ndarray, repeat: int = 25, number: int = 2000) -> list:
    """Where a hint hit's time goes, against daqp's call, at one parameter: each piece timed by
    ``timeit`` (best of ``repeat`` runs of ``number`` calls, the pieces taking turns), ns."""
    import timeit
    r = law(theta, -1)[1]
    M, c, m, _, _ = sol.walk._data[r]
    v = M.dot(theta) - c
    i = v[:m].argmax()
    p = qp.problem
    f, bu = p.H @ theta + p.c, p.b + p.F @ theta
    g = {"law": law, "theta": theta, "r": r, "M": M, "c": c, "m": m, "v": v, "i": i,
         "y": M.dot(theta), "qp": qp, "p": p, "f": f, "bu": bu, "tol": sol.tol}
    pieces = [("explicit: the whole hinted call (a hit)", "law(theta, r)"),
              ("  stacked product M_r theta", "M.dot(theta)"),
              ("  minus c_r", "y - c"),
              ("  argmax of the facet residuals", "v[:m].argmax()"),
              ("  the largest residual against tol", "v[i] <= tol"),
              ("  z, a view of the rest", "v[m:]"),
              ("daqp: the whole OnlineQP.solve", "qp.solve(theta)"),
              ("  H theta + c", "p.H @ theta + p.c"),
              ("  b + F theta", "p.b + p.F @ theta"),
              ("  daqp.solve itself", "qp._daqp.solve(qp._Q, f, qp._A, bu, qp._blower, qp._sense, "
                                      "primal_tol=1e-10)")]
    best = {code: np.inf for _, code in pieces}
    for _ in range(repeat):
        for _, code in pieces:
            best[code] = min(best[code], timeit.timeit(code, globals=g, number=number) / number)
    return [(label, best[code] * 1e9) for label, code in pieces]


def problems(args):
    """(name, solution, law, mp-QP problem, thetas) for every benchmark problem."""
    from benchmarks.mpqp_bench import closed_loop_parameters, controllers
    from companion.theory.mpqp import solve
    rng = np.random.default_rng(args.seed)
    for name, N, mpc in controllers():
        if args.quick and "4-state" in name and N > 2:
            continue
        problem = mpc.to_mpqp()
        sol = solve(problem, seed=args.seed)
        law = sol.hinted("tree")
        thetas = np.array(closed_loop_parameters(mpc, sol, rng, args.trajectories, args.steps))
        yield f"{name} N={N}", sol, law, problem, thetas
    from companion.flight.autopilot import Autopilot
    from mpflight.bench_sections import _autopilot_parameters
    ap = Autopilot.load(log=io.StringIO())
    thetas, _ = _autopilot_parameters(ap, args.quick, args.seed)
    for axis in ("lon", "lat"):
        ax = getattr(ap, axis)
        yield f"autopilot {axis}", ax.solution, ax.evaluate, ax.mpc.to_mpqp(), thetas[axis]


def main() -> None:
    from companion.theory.mpqp import OnlineQP
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="skip the 1285-region problem")
    args = ap.parse_args()
    print(f"explicit law vs daqp/piqp, one call at a time; seed {args.seed}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; perf_counter interval costs "
          f"{_timer_cost() * 1e9:.0f} ns (included in the per-call figures)")
    print("per call: median / p99 us (ratio daqp/explicit);  per block of 100: wall median us "
          "(ratio), CPU mean us (ratio), fastest block us (ratio);  paths: hint hit / walk / full "
          "search %")
    head = (f"{'problem':34s} {'reg':>4s} {'d':>2s} {'points':>6s} | {'expl':>5s} {'p99':>6s} "
            f"{'daqp':>6s} {'p99':>6s} {'piqp':>6s} {'x med':>5s} {'x p99':>5s} | {'expl':>5s} "
            f"{'daqp':>6s} {'x':>5s} {'cpu e':>5s} {'cpu d':>6s} {'x':>5s} {'min e':>5s} "
            f"{'min d':>5s} {'x':>5s} | paths %")
    print(head)
    print("-" * len(head))
    for name, sol, law, problem, thetas in problems(args):
        solvers = {"daqp": OnlineQP(problem, "daqp", parameter_set=False).solve,
                   "piqp": OnlineQP(problem, "piqp", parameter_set=False).solve}
        law(thetas[0], -1)                     # the walk is built on first use: not timed
        t = {k: v * 1e6 for k, v in per_call(law, solvers, thetas).items()}
        b = {k: tuple(x * 1e6 for x in v) for k, v in per_block(law, solvers, thetas).items()}
        hit, walk, full = paths(sol, law, thetas)
        med = {k: float(np.median(v)) for k, v in t.items()}
        p99 = {k: float(np.percentile(v, 99)) for k, v in t.items()}
        print(f"{name:34s} {len(sol.regions):4d} {sol.n_theta:2d} {len(thetas):6d} | "
              f"{med['explicit']:5.2f} {p99['explicit']:6.2f} {med['daqp']:6.2f} {p99['daqp']:6.2f} "
              f"{med['piqp']:6.1f} {med['daqp'] / med['explicit']:5.1f} "
              f"{p99['daqp'] / p99['explicit']:5.1f} | {b['explicit'][0]:5.2f} {b['daqp'][0]:6.2f} "
              f"{b['daqp'][0] / b['explicit'][0]:5.1f} {b['explicit'][1]:5.2f} {b['daqp'][1]:6.2f} "
              f"{b['daqp'][1] / b['explicit'][1]:5.1f} {b['explicit'][2]:5.2f} {b['daqp'][2]:5.2f} "
              f"{b['daqp'][2] / b['explicit'][2]:5.1f} | "
              f"{100 * hit:.1f} / {100 * walk:.1f} / {100 * full:.1f}")
        if name == "autopilot lon":
            last = (sol, law, OnlineQP(problem, "daqp", parameter_set=False), thetas[len(thetas) // 2])
    print("\nwhere the time goes (autopilot lon, one parameter; best of 25 x 2000 calls, ns):")
    for label, ns in breakdown(*last):
        print(f"  {label:44s} {ns:7.0f}")


if __name__ == "__main__":
    main()
