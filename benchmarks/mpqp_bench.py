"""Benchmark of the mp-QP solver and the explicit law (issue 4). Prints one table, measured in one run.

    PYTHONPATH=. python benchmarks/mpqp_bench.py [--trajectories 100] [--steps 15] [--repeat 3]

Per problem: region count; offline build seconds (best of ``--repeat``; with the default
1000-sample coverage check, and without it); PPOPT's quoted geometric-algorithm time where one
exists (0.11 s for 15 regions, 0.56 s for 91 regions, on a 2-core machine; PPOPT is not installed,
its numbers are quoted as a reference, not measured here); seconds to build the hyperplane tree.

Online, every method solves the same QPs: the parameters visited by closed-loop runs of the
explicit controller (``--trajectories`` seeded random feasible initial states, ``--steps`` steps
each, concatenated), which is where a control loop meets them, timed one call at a time by
``benchmarks/online_timing.py`` (``--rounds`` interleaved rounds, the timer's cost subtracted,
median per call). daqp: warm-started ``daqp.Model`` with one stacked product for cost and bounds
(``DaqpWarm``, the cheapest honest daqp call; the ratios use it), and ``daqp.solve`` from
scratch as ``OnlineQP(problem, "daqp")`` calls it (its parameter-set check included, as the
explicit law says "outside" there too); piqp as ``OnlineQP``. The explicit law (region + full
optimiser z): one call without hint by the vectorised table and by the hyperplane tree, and
``hint``: ``Solution.hinted("tree")`` given the previous call's region (``RegionWalk.law``, the
control loop's path); and, vectorised, all parameters in one call (best of 5, per parameter).
``benchmarks/explicit_speed.py`` has p99, CPU and where the time goes.

BLAS is limited to one thread (OPENBLAS_NUM_THREADS=1, set before numpy loads unless already
set): these matrices are tiny, and on a shared 2-core machine BLAS threads only add latency.
The machine's load average is printed with the table, since the build times are wall-clock.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from companion.theory.mpc import MPC  # noqa: E402
from companion.theory.mpqp import OnlineQP, solve  # noqa: E402

PPOPT_SECONDS = {("double integrator |x|<=5", 10): 0.11, ("double integrator |x|<=10", 10): 0.56}


def controllers():
    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.5], [1.0]])
    for bound in (5, 10):
        for N in (2, 5, 10):
            yield f"double integrator |x|<={bound}", N, MPC(
                A, B, N, Q=np.eye(2), R=np.eye(1), u_min=-1, u_max=1, x_min=-bound, x_max=bound,
                soft=False, x0_min=-bound, x0_max=bound)
    dt = 0.2
    A4 = np.kron(np.eye(2), np.array([[1.0, dt], [0.0, 1.0]]))
    A4[1, 2] = 0.1 * dt
    B4 = np.array([[0.5 * dt**2, 0], [dt, 0], [0, 0.5 * dt**2], [0, dt]])
    for N in (2, 3):
        yield "4-state soft MPC", N, MPC(A4, B4, N, Q=np.eye(4), R=0.1 * np.eye(2), u_min=-1,
                                         u_max=1, x_min=-1, x_max=1, x0_min=-3, x0_max=3)


def closed_loop_parameters(mpc: MPC, sol, rng, trajectories: int, steps: int) -> list[np.ndarray]:
    """States visited by the explicit law from random initial states inside the solution."""
    lo, hi = mpc._theta_box()
    out: list[np.ndarray] = []
    while len(out) < trajectories * steps:
        x = rng.uniform(lo, hi)
        if sol.locate(x) < 0:
            continue
        for _ in range(steps):
            r = sol.locate(x)
            if r < 0:
                break
            out.append(x)
            x = mpc.A @ x + mpc.B @ sol.regions[r].optimiser(x)[:mpc.B.shape[1]]
    return out


def per_point(fn, thetas: np.ndarray, repeat: int = 5) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(thetas)
        best = min(best, time.perf_counter() - t0)
    return best / len(thetas)


def online_medians(problem, sol, thetas: np.ndarray, rounds: int, seed: int) -> dict[str, float]:
    """Median seconds per call of every online method on ``thetas`` (module docstring)."""
    from benchmarks.online_timing import DaqpWarm, interleaved
    t, _ = interleaved(
        {"hint": sol.hinted("tree")},
        {"daqp": DaqpWarm(problem).solve, "daqp.solve": OnlineQP(problem, "daqp").solve,
         "piqp": OnlineQP(problem, "piqp").solve,
         "table": lambda th: sol.evaluate(th, method="table"),
         "tree": lambda th: sol.evaluate(th, method="tree")},
        thetas, rounds=rounds, seed=seed)
    out = {k: v.median for k, v in t.items()}
    out["batch"] = per_point(lambda th: sol.evaluate_batch(th, method="table"), thetas)
    out["tree-b"] = per_point(lambda th: sol.evaluate_batch(th, method="tree"), thetas)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    cols = [("problem", 27), ("N", 3), ("regions", 7), ("build s", 8), ("no-cov s", 8),
            ("PPOPT s", 7), ("tree s", 6), ("|", 1), ("daqp us", 7), (".solve us", 9), ("piqp us", 7),
            ("table us", 8), ("tree us", 7), ("hint us", 7), ("batch us", 8), ("tree-b us", 9),
            ("|", 1), ("daqp/hint", 9), (".solve/hint", 11), ("daqp/tree", 9), ("daqp/batch", 10),
            ("daqp/tree-b", 11)]
    head = " ".join(f"{c:>{w}s}" if i else f"{c:{w}s}" for i, (c, w) in enumerate(cols))
    print(f"mp-QP benchmark: {args.trajectories} closed-loop runs x {args.steps} steps per problem, "
          f"seed {args.seed}; build time best of {args.repeat}; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(head)
    print("-" * len(head))
    for name, N, mpc in controllers():
        problem = mpc.to_mpqp()
        builds = [solve(problem) for _ in range(args.repeat)]
        sol = builds[0]
        t_build = min(b.seconds for b in builds)
        t_nocov = min(solve(problem, coverage_samples=0).seconds for _ in range(args.repeat))
        t0 = time.perf_counter()
        sol.tree  # built on first use; timed here, before anything locates
        t_tree_build = time.perf_counter() - t0
        thetas = np.array(closed_loop_parameters(mpc, sol, rng, args.trajectories, args.steps))
        t = online_medians(problem, sol, thetas, args.rounds, args.seed)
        ppopt = PPOPT_SECONDS.get((name, N))
        ref = f"{ppopt:7.2f}" if ppopt else f"{'-':>7s}"
        us = {k: v * 1e6 for k, v in t.items()}
        print(f"{name:27s} {N:3d} {len(sol.regions):7d} {t_build:8.3f} {t_nocov:8.3f} {ref} {t_tree_build:6.3f} | "
              f"{us['daqp']:7.2f} {us['daqp.solve']:9.2f} {us['piqp']:7.1f} {us['table']:8.1f} "
              f"{us['tree']:7.2f} {us['hint']:7.2f} {us['batch']:8.2f} {us['tree-b']:9.2f} | "
              f"{t['daqp'] / t['hint']:9.1f} {t['daqp.solve'] / t['hint']:11.1f} "
              f"{t['daqp'] / t['tree']:9.1f} {t['daqp'] / t['batch']:10.1f} "
              f"{t['daqp'] / t['tree-b']:11.1f}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
