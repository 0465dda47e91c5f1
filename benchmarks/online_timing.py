"""Timing one online call at a time, as a control loop makes it: the measuring method shared by
``benchmarks/explicit_speed.py``, ``benchmarks/mpqp_bench.py`` and ``mpflight bench``.

Every method runs over the same parameter sequence (closed-loop parameters, in their order), in
``rounds``; in each round the methods take turns in a seeded random order, each running the whole
sequence once, so slow drifts of the machine's load fall on all of them alike. Each call is timed
with ``time.perf_counter``; the cost of the timer itself (the median of an empty interval timed
by the same loop, measured in every round) is subtracted from every per-call figure, wall and CPU.
CPU time is ``time.process_time`` around each method's pass (minus the empty loop's), divided by
the calls: it leaves out time the process lost to others. One untimed pass of each method first
(builds lazy structures, warms caches and the solvers' working sets).

Two kinds of method: a *law* ``law(theta, hint) -> (z, region)`` is called with the previous
call's region as hint (the explicit law in a control loop; the first call of each pass has none),
a *solver* ``solve(theta) -> z`` is called alone (its own state, e.g. daqp's working set, carries
over from call to call and from pass to pass, as in a control loop).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass
class Timing:
    """Per-call seconds of one method: ``samples`` (rounds x calls, timer cost subtracted),
    ``cpu`` (mean CPU seconds per call, timer cost subtracted)."""

    samples: np.ndarray
    cpu: float

    @property
    def median(self) -> float:
        return float(np.median(self.samples))

    @property
    def p99(self) -> float:
        return float(np.percentile(self.samples, 99))


class DaqpWarm:
    """daqp as a control loop calls it: ``daqp.Model`` set up once (Q factorised once), then per
    call one stacked product ``[H; F] theta + [c; b]`` for the linear cost and the bounds,
    ``Model.update(f, bupper)`` and ``Model.solve()``, warm-started from the previous call's
    working set. ``primal_tol`` 1e-10 as :class:`companion.theory.mpqp.OnlineQP`; the
    parameter set is not checked. ``solve`` returns z or None when daqp reports no solution."""

    def __init__(self, problem):
        import daqp
        p = problem
        self._n = p.Q.shape[0]
        self._G = np.ascontiguousarray(np.vstack([p.H, p.F]))
        self._g0 = np.concatenate([p.c, p.b])
        self._model = daqp.Model()
        self._model.setup(np.ascontiguousarray(p.Q), p.c.copy(), np.ascontiguousarray(p.A),
                          p.b.copy(), np.full(p.n_constraints, -1e30))
        self._model.settings = {"primal_tol": 1e-10}

    def solve(self, theta: np.ndarray) -> np.ndarray | None:
        g = self._G.dot(theta)
        g += self._g0
        n = self._n
        self._model.update(f=g[:n], bupper=g[n:])
        x, _, flag, _ = self._model.solve()
        return x if flag >= 1 else None


def _pass_law(law, thetas, out) -> float:
    pc, hint = time.perf_counter, -1
    c0 = time.process_time()
    for i, theta in enumerate(thetas):
        t0 = pc()
        hint = law(theta, hint)[1]
        out[i] = pc() - t0
    return time.process_time() - c0


def _pass_solve(solve, thetas, out) -> float:
    pc = time.perf_counter
    c0 = time.process_time()
    for i, theta in enumerate(thetas):
        t0 = pc()
        solve(theta)
        out[i] = pc() - t0
    return time.process_time() - c0


def _pass_empty(thetas, out) -> float:
    pc = time.perf_counter
    c0 = time.process_time()
    for i, theta in enumerate(thetas):
        t0 = pc()
        out[i] = pc() - t0
    return time.process_time() - c0


def interleaved(laws: dict[str, Callable], solvers: dict[str, Callable], thetas: np.ndarray,
                rounds: int = 10, seed: int = 0) -> tuple[dict[str, Timing], float]:
    """Time every law and solver on ``thetas`` (n, d), interleaved in ``rounds`` (module
    docstring). Returns (name -> :class:`Timing`, the timer's cost in seconds per call)."""
    rng = np.random.default_rng(seed)
    runs = {k: (_pass_law, f) for k, f in laws.items()} | \
        {k: (_pass_solve, f) for k, f in solvers.items()}
    n = len(thetas)
    buf = np.empty(n)
    for run, f in runs.values():
        run(f, thetas, buf)
    wall = {k: np.empty((rounds, n)) for k in runs}
    cpu = {k: 0.0 for k in runs}
    empty_wall, empty_cpu = np.empty(rounds), 0.0
    names = list(runs)
    for rnd in range(rounds):
        empty_cpu += _pass_empty(thetas, buf)
        empty_wall[rnd] = np.median(buf)
        for j in rng.permutation(len(names)):
            name = names[j]
            run, f = runs[name]
            cpu[name] += run(f, thetas, wall[name][rnd])
    timer = float(np.median(empty_wall))
    out = {k: Timing(wall[k].ravel() - timer, (cpu[k] - empty_cpu) / (rounds * n))
           for k in runs}
    return out, timer
