"""The explicit law against daqp and piqp, one call at a time as a control loop makes it (issue 4's
online goal: explicit at least 5x faster than daqp). Prints one table, measured in one run.

    PYTHONPATH=. python benchmarks/explicit_speed.py [--trajectories 100] [--steps 15] [--rounds 10] [--quick]

Problems: the mp-QPs of ``benchmarks/mpqp_bench.py`` (double integrator, 4-state soft MPC up to
1285 regions) at the parameters their explicit controllers visit in closed loop from seeded random
initial states (the trajectories concatenated), and the autopilot's two QPs
(``companion/flight/autopilot.py``) at the parameters it met flying tests/test_autopilot.py's
scenario against JSBSim (``mpflight bench``'s ``qp`` section's flights).

Methods, all on the same parameters, timed by ``benchmarks/online_timing.py`` (interleaved
rounds, the timer's cost subtracted from every figure, median and p99 over rounds x calls, CPU):

* ``expl``: the explicit law as a control loop calls it, ``Solution.hinted(method)(theta, hint)``
  with the previous call's region as hint (``RegionWalk.law``: the hint region's facet test,
  the walk across facets on a miss, the full search when the walk finds no region; the
  autopilot's QPs with the table, the others with the tree); region and full z. (The
  autopilot itself calls the walk's float-list variant, ``Axis.evaluate`` =
  ``RegionWalk.lists``, which gives its float pipeline z as a list in fewer numpy calls: cheaper
  with a flight's cold caches, docs/autopilot.md, and 0.4-0.7 us dearer in this warm loop.)
* ``daqp``: :class:`benchmarks.online_timing.DaqpWarm`, daqp's ``Model`` set up once and
  warm-started from the previous call's working set, the linear cost and bounds formed by one
  stacked product (the cheapest honest daqp call found: the figure the ratios use).
* ``daqp.solve``: ``OnlineQP(problem, "daqp", parameter_set=False)``, the project's online twin:
  ``daqp.solve`` from scratch each call, H theta + c and b + F theta formed apart.
* ``piqp``: ``OnlineQP(problem, "piqp", parameter_set=False)`` (set up once, updated each call).

``err`` is the largest |z_daqp - z_daqp.solve| over the parameters (the warm start changes no
answer). The path columns count how the explicit law answered: the hint region's plain-float
law (``float``: test and z in Python floats), the hint region's stacked product (``hint``), the walk (a hint miss resolved by
crossing facets), the full search (no hint, or the walk gave up). BLAS runs on one thread.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import io  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.online_timing import DaqpWarm, interleaved  # noqa: E402


def paths(sol, law, thetas: np.ndarray) -> tuple[float, float, float, float]:
    """Fractions of calls answered by the float test, the hint's stacked product, the walk, the
    full search (from the previous call's region, as the timed law ran)."""
    walk, hint, counts = sol.walk, -1, np.zeros(4)
    for theta in thetas:
        fast = walk._floats[hint] if hint >= 0 else None
        if fast is not None and fast(theta.tolist()) is not None:
            counts[0] += 1
        elif hint >= 0 and sol.table.contains(hint, theta):
            counts[1] += 1
        elif hint >= 0 and walk.evaluate(theta, hint)[1] >= 0:
            counts[2] += 1
        else:
            counts[3] += 1
        hint = law(theta, hint)[1]
    return tuple(counts / max(len(thetas), 1))


def breakdown(sol, law, problem, theta: np.ndarray, repeat: int = 25, number: int = 2000) -> list:
    """Where a hint hit's time goes, against daqp's warm call, at one parameter: each piece timed
    by ``timeit`` (best of ``repeat`` runs of ``number`` calls, the pieces taking turns), ns."""
    import timeit
    r = law(theta, -1)[1]
    walk = sol.walk
    M, c, m, _, _ = walk._data[r]
    fast = walk._floats[r]
    dq = DaqpWarm(problem)
    dq.solve(theta)
    g = dq._G.dot(theta) + dq._g0
    n = dq._n
    env = {"law": law, "theta": theta, "r": r, "M": M, "c": c, "m": m,
           "v": M.dot(theta) - c, "y": M.dot(theta), "tol": sol.tol, "fast": fast,
           "t": theta.tolist(), "dq": dq, "g": g, "n": n, "model": dq._model}
    pieces = [("explicit: the whole hinted call (a hit)", "law(theta, r)"),
              ("  theta.tolist()", "theta.tolist()")]
    if fast is not None:
        pieces += [(f"  the float law (test and z; {m} rows padded)", "fast(t)")]
    pieces += [("  (stacked) M_r theta", "M.dot(theta)"),
               ("  (stacked) minus c_r", "y - c"),
               ("  (stacked) argmax of the residuals", "v[:m].argmax()"),
               ("  (stacked) z, a view", "v[m:]"),
               ("daqp: the whole warm call", "dq.solve(theta)"),
               ("  [H; F] theta + [c; b]", "dq._G.dot(theta) + dq._g0"),
               ("  Model.update(f, bupper)", "model.update(f=g[:n], bupper=g[n:])"),
               ("  Model.solve()", "model.solve()")]
    best = {code: np.inf for _, code in pieces}
    for _ in range(repeat):
        for _, code in pieces:
            best[code] = min(best[code], timeit.timeit(code, globals=env, number=number) / number)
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
        yield (f"autopilot {axis}", ax.solution, ax.solution.hinted("table"), ax.mpc.to_mpqp(),
               thetas[axis])


def warm_error(problem, thetas: np.ndarray) -> float:
    """Largest |z| difference between the warm daqp and daqp.solve over ``thetas``."""
    from companion.theory.mpqp import OnlineQP
    warm, cold = DaqpWarm(problem), OnlineQP(problem, "daqp", parameter_set=False)
    err = 0.0
    for theta in thetas:
        a, b = warm.solve(theta), cold.solve(theta)
        if (a is None) != (b is None):
            return np.inf
        if a is not None:
            err = max(err, float(np.abs(a - b).max()))
    return err


def main() -> None:
    from companion.theory.mpqp import OnlineQP
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="skip the 1285-region problem")
    args = ap.parse_args()
    load0, t_start = os.getloadavg(), time.perf_counter()
    rows, timers, last = [], [], {}
    for name, sol, law, problem, thetas in problems(args):
        t, timer = interleaved(
            {"expl": law},
            {"daqp": DaqpWarm(problem).solve,
             "daqp.solve": OnlineQP(problem, "daqp", parameter_set=False).solve,
             "piqp": OnlineQP(problem, "piqp", parameter_set=False).solve},
            thetas, rounds=args.rounds, seed=args.seed)
        timers.append(timer)
        rows.append((name, len(sol.regions), sol.n_theta, len(thetas), t,
                     warm_error(problem, thetas), paths(sol, law, thetas)))
        if name in ("double integrator |x|<=10 N=10", "autopilot lon"):
            last[name] = (sol, law, problem, thetas[len(thetas) // 2])
    load1 = os.getloadavg()
    print(f"explicit law vs daqp/piqp, one call at a time; seed {args.seed}; {args.rounds} "
          f"interleaved rounds; load average {load0[0]:.2f} at start, {load1[0]:.2f} at end, on "
          f"{os.cpu_count()} cores; {time.perf_counter() - t_start:.0f} s")
    print(f"timer cost (median empty perf_counter interval) {1e9 * min(timers):.0f}-"
          f"{1e9 * max(timers):.0f} ns, subtracted from every figure; us per call")
    head = (f"{'problem':32s} {'reg':>4s} {'d':>2s} {'points':>6s} | {'expl':>5s} {'p99':>5s} "
            f"{'cpu':>5s} | {'daqp':>5s} {'p99':>5s} {'cpu':>5s} {'err':>7s} | {'.solve':>6s} "
            f"{'piqp':>5s} | {'x med':>5s} {'x cpu':>5s} {'x p99':>5s} {'x .solve':>8s} | "
            f"paths float/hint/walk/full %")
    print(head)
    print("-" * len(head))
    for name, regions, d, n, t, err, (fl, hit, walk, full) in rows:
        e, q = t["expl"], t["daqp"]
        print(f"{name:32s} {regions:4d} {d:2d} {n:6d} | {1e6 * e.median:5.2f} {1e6 * e.p99:5.1f} "
              f"{1e6 * e.cpu:5.2f} | {1e6 * q.median:5.2f} {1e6 * q.p99:5.1f} {1e6 * q.cpu:5.2f} "
              f"{err:7.1e} | {1e6 * t['daqp.solve'].median:6.2f} {1e6 * t['piqp'].median:5.1f} | "
              f"{q.median / e.median:5.1f} {q.cpu / e.cpu:5.1f} {q.p99 / e.p99:5.1f} "
              f"{t['daqp.solve'].median / e.median:8.1f} | "
              f"{100 * fl:.0f} / {100 * hit:.0f} / {100 * walk:.0f} / {100 * full:.1f}")
    for name, args_ in last.items():
        print(f"\nwhere the time goes ({name}, one parameter; best of 25 x 2000 calls, ns):")
        for label, ns in breakdown(*args_):
            print(f"  {label:44s} {ns:7.0f}")


if __name__ == "__main__":
    main()
