"""Shared systems for the estimation tests: random observable systems and thesis example 3.1."""
from __future__ import annotations

import numpy as np

from companion.theory.kalman import LinearSystem
from companion.theory.mhe import Constraints, Polyhedron

#: thesis eq. 3.9
EX31_A = [[0.9962, 0.1949], [-0.1949, 0.3815]]
EX31_B = [[1.0], [1.0]]
EX31_G = [[0.03393], [0.1949]]
EX31_C = [[1.0, -3.0]]
EX31_W_MIN = -0.01
#: measurement noise standard deviation used with example 3.1 (the thesis does not give it)
EX31_V_STD = 0.1


def example_31(Q: float = 1.0, R: float = EX31_V_STD ** 2) -> LinearSystem:
    """Example 3.1 (eq. 3.9) with weights Q (process noise variance) and R."""
    return LinearSystem(EX31_A, EX31_B, EX31_G, EX31_C, [[Q]], [[R]])


def example_31_constraints() -> Constraints:
    """w >= -0.01 (eq. 3.9)."""
    return Constraints(w=Polyhedron.box([EX31_W_MIN], [np.inf]))


def random_system(rng: np.random.Generator, n: int | None = None) -> LinearSystem:
    """An observable system with 2-6 states, spectral radius in [0.5, 1.05], random Q, R."""
    n = int(rng.integers(2, 7)) if n is None else n
    m, q, p = int(rng.integers(0, 3)), int(rng.integers(1, n + 1)), int(rng.integers(1, n))
    while True:
        A = rng.normal(size=(n, n))
        A *= rng.uniform(0.5, 1.05) / np.abs(np.linalg.eigvals(A)).max()
        Lq, Lr = rng.normal(size=(q, q)), rng.normal(size=(p, p))
        s = LinearSystem(A, rng.normal(size=(n, m)), rng.normal(size=(n, q)),
                         rng.normal(size=(p, n)), Lq @ Lq.T + 0.1 * np.eye(q),
                         Lr @ Lr.T + 0.1 * np.eye(p))
        if s.observable():
            return s


def simulate(system: LinearSystem, steps: int, rng: np.random.Generator, x0=None,
             w_draw=None, inputs: bool = True):
    """Truth, measurements and inputs: lists x[k], y[k], u[k-1] (u[0] unused)."""
    x = np.zeros(system.n) if x0 is None else np.asarray(x0, dtype=float)
    Lq, Lr = np.linalg.cholesky(system.Q), np.linalg.cholesky(system.R)
    xs, ys, us = [], [], []
    for k in range(steps):
        u = rng.normal(size=system.m) if (inputs and k > 0) else np.zeros(system.m)
        if k > 0:
            w = w_draw(rng) if w_draw is not None else Lq @ rng.normal(size=system.q)
            x = system.A @ x + system.B @ u + system.G @ w
        xs.append(x)
        ys.append(system.C @ x + Lr @ rng.normal(size=system.p))
        us.append(u)
    return xs, ys, us


def batch_estimate(system: LinearSystem, x0, P0, ys, us, missing=()) -> np.ndarray:
    """Full-information estimate of eq. 3.6 by a dense least-squares solve (independent of the
    filters): stack x0 and w(0..T-1), minimise the weighted residuals, project to x(T).
    ``us[k]`` is u(k-1) (``us[0]`` only the feedthrough's input of y(0)); the samples k in
    ``missing`` have no measurement term (a missing y(k) adds nothing to the cost). The
    feedthrough D u(k-1) is subtracted."""
    n, q, T = system.n, system.q, len(ys) - 1
    nz = n + T * q
    Sx = np.zeros(((T + 1) * n, nz))
    off = np.zeros((T + 1) * n)
    Sx[:n, :n] = np.eye(n)
    for k in range(T):
        Sx[(k + 1) * n:(k + 2) * n] = system.A @ Sx[k * n:(k + 1) * n]
        Sx[(k + 1) * n:(k + 2) * n, n + k * q:n + (k + 1) * q] += system.G
        off[(k + 1) * n:(k + 2) * n] = system.A @ off[k * n:(k + 1) * n] + system.B @ us[k + 1]
    def whiten(M):
        return np.linalg.cholesky(np.linalg.inv(M)).T
    rows, rhs = [np.hstack([whiten(P0), np.zeros((n, T * q))])], [whiten(P0) @ x0]
    for k in range(T):
        sel = np.zeros((q, nz)); sel[:, n + k * q:n + (k + 1) * q] = np.eye(q)
        rows.append(whiten(system.Q) @ sel); rhs.append(np.zeros(q))
    for k in range(T + 1):
        if k in missing:
            continue
        Wr = whiten(system.R)
        rows.append(Wr @ system.C @ Sx[k * n:(k + 1) * n])
        rhs.append(Wr @ (ys[k] - system.D @ us[k] - system.C @ off[k * n:(k + 1) * n]))
    z = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return Sx[-n:] @ z + off[-n:]
