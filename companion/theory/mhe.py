"""Constrained linear moving horizon estimation (thesis section 3.2, eq. 3.6-3.12).

At time T the window holds the measurements y(T-L..T) and inputs u(T-L..T-1), L = min(T, N).
Decision variables are the window-start state x(T-L|T) and the noise sequence w(T-L..T-1|T);
the states are their forward projection and v(k) = y(k) - C x(k) (eq. 3.7-3.8). The cost is

    Z(x(T-L))  +  sum_k ||w(k)||^2_{Q^-1}  +  sum_k ||v(k)||^2_{R^-1}             (eq. 3.7)

with the prior (arrival cost) Z:

* full information while T <= N (remark 3.1): ||x(0) - x0||^2_{P0^-1} (eq. 3.6);
* smoothed (default, eq. 3.10-3.12, after Rao's smoothed update):
  ||x - xbar||^2_{P^-1} - ||Y - O x - Mbar U||^2_{W^-1}, where xbar = x(T-N|T-1) is the
  previous window's optimiser at index 1, P = P(T-N|T-1) the smoothed covariance of the backward
  Riccati recursion (eq. 3.12), Y = y(T-N..T-1), U = u(T-N..T-2), O = [C; CA; ...; CA^(N-1)],
  M(i,j) = C A^(i-j-1) G (j < i), Mbar the same with B, W = diag(R) + M diag(Q) M';
* filtered (option): ||x - xbar||^2_{P^-1} with xbar = A x(T-N-1|T-N-1) + B u(T-N-1) and
  P = P(T-N|T-N-1).

Weights are steady (P from the DARE, eq. 3.5) or time-varying (P from the Riccati recursion of
eq. 3.4/3.12 started at P0). The estimate at T is the forward projection of the optimiser
(step 2 of the MHE procedure after fig. 3.1). Polyhedral constraints (eq. 3.8) on every window
state, noise and residual: D_x x <= d_x, D_w w <= d_w, D_v v <= d_v.

The QP is condensed (precomputed once per window length): min 1/2 z'Hz + (F theta)'z s.t.
G z <= h0 + E theta, with theta = (xbar, Y, U) the parameters (prior, window measurements,
window inputs). Solving order each step: the unconstrained optimum (a precomputed affine map of
theta; it is the answer when no constraint is violated), then the active set of the shifted previous solution
(solved as an equality-constrained QP and accepted only if its KKT conditions hold: this is the
warm start, since piqp, an interior-point solver, takes none), then piqp (by default on the
uncondensed window, ``SparseWindow``, measured faster by benchmarks/mhe_bench.py), its answer
polished on its active set. If piqp fails (infeasible window, iteration limit), the step falls
back to the unconstrained optimum - the Kalman-equivalent update - and says so in the result.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.linalg import lapack

from companion.theory.kalman import (HeldInput, LinearSystem, ModelError, correct_covariance,
                                     finite, predict_covariance, smoothed_covariance,
                                     steady_state, steady_smoothed_covariance)

ArrivalKind = Literal["smoothed", "filtered"]
_FEAS_TOL = 1e-9   # constraint violation accepted as satisfied (absolute, in the constraint's units)
_DUAL_TOL = 1e-10  # multiplier sign tolerance in the KKT check
_WARM_CHANGES = 10  # active-set changes tried from the shifted guess before piqp is called
#: priors P0 whose start-up work (``_StartPrior``) an estimator keeps: the wind estimator restarts
#: after every gated or missed GNSS fix from P(k|k) + j Q, values that recur (in a 240 s seeded
#: flight a third of the restarts reuse one of the last 8)
_START_CACHE = 8


@dataclass(frozen=True)
class Polyhedron:
    """{z : H z <= h}; H has one row per inequality."""

    H: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        H = np.atleast_2d(np.asarray(self.H, dtype=float))
        h = np.asarray(self.h, dtype=float).reshape(-1)
        if H.shape[0] != h.shape[0]:
            raise ModelError(f"polyhedron has {H.shape[0]} rows in H but {h.shape[0]} in h")
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @staticmethod
    def box(lower, upper) -> "Polyhedron":
        """lower <= z <= upper; infinite entries add no row."""
        lo, hi = np.asarray(lower, dtype=float).reshape(-1), np.asarray(upper, dtype=float).reshape(-1)
        eye = np.eye(lo.size)
        rows = [eye[i] for i in range(lo.size) if np.isfinite(hi[i])]
        rows += [-eye[i] for i in range(lo.size) if np.isfinite(lo[i])]
        rhs = [hi[i] for i in range(lo.size) if np.isfinite(hi[i])]
        rhs += [-lo[i] for i in range(lo.size) if np.isfinite(lo[i])]
        return Polyhedron(np.array(rows).reshape(-1, lo.size), np.array(rhs))

    def violation(self, z) -> float:
        """max(H z - h) over the rows (<= 0 inside); z may be (k, dim) for k points."""
        z = np.atleast_2d(z)
        return float((z @ self.H.T - self.h).max()) if self.h.size else -np.inf


@dataclass(frozen=True)
class Constraints:
    """Constraint sets of eq. 3.8 on the estimated states, process noise and measurement noise."""

    x: Polyhedron | None = None
    w: Polyhedron | None = None
    v: Polyhedron | None = None


@dataclass(frozen=True)
class MHEResult:
    """One MHE step.

    x: estimate x(T|T); x_window (L+1, n), w (L, q), v (L+1, p) the window optimiser;
    P: the Riccati covariance P(T|T) (exact for the unconstrained problem, a guide otherwise);
    arrival_P: the covariance whose inverse weights the prior (P0 while T <= N);
    status: "optimal", "fallback" or "rejected" (y(T) was not finite: x is the prediction
    through the sample, x_window that one state, w and v empty); method: "unconstrained",
    "active-set", "piqp", "explicit" ("predict" when rejected); reason: why a fallback or a
    rejection happened ("" otherwise); solve_time in seconds (wall clock).
    """

    T: int
    x: np.ndarray
    x_window: np.ndarray
    w: np.ndarray
    v: np.ndarray
    P: np.ndarray
    arrival_P: np.ndarray
    status: str
    method: str
    reason: str
    solve_time: float
    explicit_outside: bool = False  # an explicit law was attached but theta lay outside it

    @property
    def fallback(self) -> bool:
        return self.status == "fallback"


def _block_diag(M: np.ndarray, k: int) -> np.ndarray:
    return np.kron(np.eye(k), M)


@dataclass
class WindowQP:
    """Condensed matrices of one window with L noise steps (L+1 measurements).

    z = (x_s, w_0..w_{L-1}); theta = (xbar (n), Y ((L+1) p), U (L m)). States:
    X = Sx z + Su U (rows k = 0..L). The measurement part of the cost is
    1/2 z' H_meas z + (F_meas theta)' z; the prior adds 1/2 x_s' Pi x_s - (Pi_theta theta)' x_s.
    Constraints: Gc z <= h0 + E theta.
    """

    L: int
    nz: int
    ntheta: int
    Sx: np.ndarray
    Su: np.ndarray
    H_meas: np.ndarray
    F_meas: np.ndarray
    Gc: np.ndarray
    h0: np.ndarray
    E: np.ndarray
    rows: tuple[int, int, int]  # constraint rows per step for x, w, v
    # arrival-cost pieces (smoothed), for the first N outputs of the window
    O: np.ndarray | None = None
    M: np.ndarray | None = None
    Mbar: np.ndarray | None = None


def build_window(system: LinearSystem, L: int, constraints: Constraints) -> WindowQP:
    """Condense the window problem of eq. 3.7-3.8 for L noise steps (see ``WindowQP``)."""
    A, B, G, C = system.A, system.B, system.G, system.C
    n, m, q, p = system.n, system.m, system.q, system.p
    nz, nu = n + L * q, L * m
    ntheta = n + (L + 1) * p + nu
    Sx, Su = np.zeros(((L + 1) * n, nz)), np.zeros(((L + 1) * n, nu))
    Sx[:n, :n] = np.eye(n)
    for k in range(L):
        r0, r1 = k * n, (k + 1) * n
        Sx[r1:r1 + n] = A @ Sx[r0:r1]
        Su[r1:r1 + n] = A @ Su[r0:r1]
        Sx[r1:r1 + n, n + k * q:n + (k + 1) * q] += G
        Su[r1:r1 + n, k * m:(k + 1) * m] += B
    Cb = _block_diag(C, L + 1)
    Psi, Psi_u = Cb @ Sx, Cb @ Su
    Rinv = _block_diag(np.linalg.inv(system.R), L + 1)
    Qinv = np.linalg.inv(system.Q)
    H = Psi.T @ Rinv @ Psi
    H[n:, n:] += _block_diag(Qinv, L)
    # gradient: -Psi' Rinv (Y - Psi_u U)
    F = np.zeros((nz, ntheta))
    F[:, n:n + (L + 1) * p] = -Psi.T @ Rinv
    F[:, n + (L + 1) * p:] = Psi.T @ Rinv @ Psi_u
    Gc, h0, E, rows = _constraint_rows(system, L, constraints, Sx, Su, Psi, Psi_u, ntheta)
    wqp = WindowQP(L, nz, ntheta, Sx, Su, 0.5 * (H + H.T), F, Gc, h0, E, rows)
    if L >= 1:  # smoothed arrival pieces over the first L outputs (eq. 3.11)
        wqp.O = Psi[:L * p, :n]
        wqp.M = Psi[:L * p, n:]
        wqp.Mbar = Psi_u[:L * p]
    return wqp


def _constraint_rows(system, L, cons: Constraints, Sx, Su, Psi, Psi_u, ntheta):
    n, p = system.n, system.p
    nz = Sx.shape[1]
    nY = (L + 1) * p
    G_parts, h_parts, E_parts = [], [], []
    rows = [0, 0, 0]
    if cons.x is not None:
        Dx = _block_diag(cons.x.H, L + 1)
        G_parts.append(Dx @ Sx)
        h_parts.append(np.tile(cons.x.h, L + 1))
        E = np.zeros((Dx.shape[0], ntheta))
        E[:, n + nY:] = -Dx @ Su
        E_parts.append(E)
        rows[0] = cons.x.h.size
    if cons.w is not None and L > 0:
        Dw = _block_diag(cons.w.H, L)
        Gw = np.zeros((Dw.shape[0], nz))
        Gw[:, n:] = Dw
        G_parts.append(Gw)
        h_parts.append(np.tile(cons.w.h, L))
        E_parts.append(np.zeros((Dw.shape[0], ntheta)))
    if cons.w is not None:
        rows[1] = cons.w.h.size
    if cons.v is not None:
        Dv = _block_diag(cons.v.H, L + 1)
        G_parts.append(-Dv @ Psi)
        h_parts.append(np.tile(cons.v.h, L + 1))
        E = np.zeros((Dv.shape[0], ntheta))
        E[:, n:n + nY] = -Dv
        E[:, n + nY:] = Dv @ Psi_u
        E_parts.append(E)
        rows[2] = cons.v.h.size
    if not G_parts:
        return np.zeros((0, nz)), np.zeros(0), np.zeros((0, ntheta)), tuple(rows)
    return np.vstack(G_parts), np.concatenate(h_parts), np.vstack(E_parts), tuple(rows)


def prior_terms(wqp: WindowQP, system: LinearSystem, P: np.ndarray,
                smoothed: bool, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic Pi and linear map Pi_theta of the prior: Z = x'Pi x - 2 (Pi_theta theta)'x + c.

    Full information / filtered: Pi = P^-1, Pi_theta = [P^-1, 0, 0].
    Smoothed (eq. 3.10-3.11) with W = diag(R) + M diag(Q) M' over the first N outputs:
    Pi = P^-1 - O'W^-1 O, Pi_theta = [P^-1, -O'W^-1 [I 0], O'W^-1 Mbar [I 0]].
    """
    n, p, m = system.n, system.p, system.m
    Pinv = np.linalg.inv(P)
    Pi_theta = np.zeros((n, wqp.ntheta))
    Pi_theta[:, :n] = Pinv
    if not smoothed:
        return 0.5 * (Pinv + Pinv.T), Pi_theta
    O, M, Mbar = wqp.O, wqp.M[:, :(N - 1) * system.q], wqp.Mbar[:, :(N - 1) * m]
    W = _block_diag(system.R, N) + M @ _block_diag(system.Q, N - 1) @ M.T
    OtWinv = np.linalg.solve(W, O).T
    Pi = Pinv - OtWinv @ O
    Pi_theta[:, n:n + N * p] = -OtWinv
    Pi_theta[:, n + (N + 1) * p:n + (N + 1) * p + (N - 1) * m] = OtWinv @ Mbar
    return 0.5 * (Pi + Pi.T), Pi_theta


class _Stage:
    """A window QP with its prior folded in: H, F and the precomputed maps of the lean step.

    z_u = Zmap theta is the unconstrained optimum, slack(z_u) = h0 + Smap theta; Hinv_Gt serves the equality-constrained solves
    on an active set and is computed on first need (most windows violate no constraint, and a
    stage weighted by a restart's P0 serves one step only: H^-1 Gc' is the largest solve here);
    piqp is set up on first need. The Cholesky factor and solves call LAPACK's dpotrf/dpotrs
    directly (what ``scipy.linalg.cho_factor``/``cho_solve`` call, same results to the bit,
    without their checks and dispatch, which cost several times the work on these 2-30 state
    windows; H is finite by construction)."""

    def __init__(self, wqp: WindowQP, system: LinearSystem, constraints: Constraints,
                 Pi: np.ndarray, Pi_theta: np.ndarray, backend: str) -> None:
        n = system.n
        self.wqp, self.system, self.constraints = wqp, system, constraints
        self.Pi, self.Pi_theta = Pi, Pi_theta
        self.H = wqp.H_meas.copy()
        self.H[:n, :n] += Pi
        self.F = wqp.F_meas.copy()
        self.F[:n] -= Pi_theta
        chol, info = lapack.dpotrf(self.H, lower=0, clean=0)
        if info != 0:
            raise np.linalg.LinAlgError(f"window QP Hessian (L = {wqp.L}) is not positive "
                                        f"definite (dpotrf info {info})")
        self._chol = chol
        self.Zmap = -self._cho_solve(self.F)
        if wqp.Gc.size:
            self.Smap = wqp.E - wqp.Gc @ self.Zmap
        self._Hinv_Gt: np.ndarray | None = None
        self.backend = backend
        self._piqp = None
        self._sparse: SparseWindow | None = None

    def _cho_solve(self, rhs: np.ndarray) -> np.ndarray:
        """H^-1 rhs from the Cholesky factor."""
        x, info = lapack.dpotrs(self._chol, rhs, lower=0)
        if info != 0:
            raise ValueError(f"dpotrs: illegal argument {-info}")
        return x

    @property
    def Hinv_Gt(self) -> np.ndarray:
        """H^-1 Gc' (nz x constraint rows), computed on first use."""
        if self._Hinv_Gt is None:
            self._Hinv_Gt = self._cho_solve(self.wqp.Gc.T)
        return self._Hinv_Gt

    def with_active_set(self, z_u: np.ndarray, h: np.ndarray, active: np.ndarray):
        """Equality-constrained optimum on ``active`` rows (Schur complement); None if singular."""
        Ga = self.wqp.Gc[active]
        HiGa = self.Hinv_Gt[:, active]
        S = Ga @ HiGa
        try:
            lam = np.linalg.solve(S, Ga @ z_u - h[active])
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(lam)):
            return None
        return z_u - HiGa @ lam, lam

    def piqp(self, theta: np.ndarray):
        """Solve with piqp: (status, z or None). "dense": the condensed QP on piqp's dense
        interface; "sparse": the uncondensed window (states, noises, dynamics as equalities;
        see ``SparseWindow``) on piqp's sparse interface, mapped back to z."""
        import piqp
        if self.backend == "sparse":
            if self._piqp is None:
                self._sparse = SparseWindow(self.system, self.wqp.L, self.constraints,
                                            self.Pi, self.Pi_theta)
            vec = self._sparse.vectors(theta)
            mats = self._sparse.P, self._sparse.A, self._sparse.G
        else:
            vec = self.F @ theta, None, self.wqp.h0 + self.wqp.E @ theta
            mats = np.asfortranarray(self.H), None, np.asfortranarray(self.wqp.Gc)
        if self._piqp is None:
            solver = piqp.SparseSolver() if self.backend == "sparse" else piqp.DenseSolver()
            solver.settings.verbose = False
            solver.settings.eps_abs = 1e-10
            solver.settings.eps_rel = 1e-11
            solver.setup(mats[0], vec[0], mats[1], vec[1], mats[2], None, vec[2])
            self._piqp = solver
        else:
            self._piqp.update(c=vec[0], b=vec[1], h_u=vec[2])
        status = self._piqp.solve()
        if status != piqp.PIQP_SOLVED:
            return status, None
        x = np.array(self._piqp.result.x)
        return status, (x[self._sparse.z_index] if self.backend == "sparse" else x)


class SparseWindow:
    """The window QP uncondensed, for piqp's sparse interface (banded KKT system).

    Variables v = (x_0, w_0, x_1, w_1, ..., w_{L-1}, x_L). min 1/2 v'Pv + c'v with
    P = blkdiag(C'R^-1 C + Pi, Q^-1, C'R^-1 C, ..., C'R^-1 C) and c(theta) = Cmap theta;
    equalities x_{k+1} - A x_k - G w_k = B u_k (b = Bmap theta); inequalities as in
    ``build_window`` row for row: D_x x_k <= d_x, D_w w_k <= d_w, -D_v C x_k <= d_v - D_v y_k
    (h = h0 + Hmap theta). ``z_index`` picks z = (x_0, w_0..w_{L-1}) out of v.
    Same minimiser as the condensed QP (same cost, the states eliminated there).
    """

    def __init__(self, system: LinearSystem, L: int, cons: Constraints, Pi: np.ndarray,
                 Pi_theta: np.ndarray) -> None:
        import scipy.sparse as sp
        n, q, p, m = system.n, system.q, system.p, system.m
        A, B, G, C = system.A, system.B, system.G, system.C
        step = n + q
        nv, ntheta = L * step + n, Pi_theta.shape[1]
        xi = [k * step for k in range(L + 1)]
        wi = [k * step + n for k in range(L)]
        yc = [n + k * p for k in range(L + 1)]            # theta columns of y_k
        uc = [n + (L + 1) * p + k * m for k in range(L)]  # theta columns of u_k
        CRC = C.T @ np.linalg.solve(system.R, C)
        CR = np.linalg.solve(system.R, C).T               # C' R^-1
        Qinv = np.linalg.inv(system.Q)
        P = np.zeros((nv, nv))
        Cmap = np.zeros((nv, ntheta))
        for k, i in enumerate(xi):
            P[i:i + n, i:i + n] = CRC + (Pi if k == 0 else 0.0)
            Cmap[i:i + n, yc[k]:yc[k] + p] = -CR
        Cmap[:n] -= Pi_theta
        for i in wi:
            P[i:i + q, i:i + q] = Qinv
        Aeq, Bmap = np.zeros((L * n, nv)), np.zeros((L * n, ntheta))
        for k in range(L):
            r = k * n
            Aeq[r:r + n, xi[k + 1]:xi[k + 1] + n] = np.eye(n)
            Aeq[r:r + n, xi[k]:xi[k] + n] = -A
            Aeq[r:r + n, wi[k]:wi[k] + q] = -G
            Bmap[r:r + n, uc[k]:uc[k] + m] = B
        Gs, h0, Hmap = [], [], []
        blocks = ((cons.x, xi, n, None), (cons.w, wi, q, None), (cons.v, xi, n, C))
        for poly, starts, dim, Cv in blocks:
            if poly is None:
                continue
            for k, i in enumerate(starts):
                row = np.zeros((poly.h.size, nv))
                hm = np.zeros((poly.h.size, ntheta))
                if Cv is None:
                    row[:, i:i + dim] = poly.H
                else:
                    row[:, i:i + dim] = -poly.H @ Cv
                    hm[:, yc[k]:yc[k] + p] = -poly.H
                Gs.append(row)
                h0.append(poly.h)
                Hmap.append(hm)
        self.P = sp.csc_matrix(np.triu(P))
        self.A = sp.csc_matrix(Aeq) if L else None
        self.G = sp.csc_matrix(np.vstack(Gs)) if Gs else None
        self.Cmap, self.Bmap = Cmap, Bmap
        self.h0 = np.concatenate(h0) if h0 else None
        self.Hmap = np.vstack(Hmap) if Hmap else None
        self.z_index = np.concatenate([np.arange(n)] + [np.arange(i, i + q) for i in wi])

    def vectors(self, theta: np.ndarray):
        """(c, b, h) at theta."""
        h = None if self.h0 is None else self.h0 + self.Hmap @ theta
        b = self.Bmap @ theta if self.A is not None else None
        return self.Cmap @ theta, b, h


def _time_window_indices(rows: tuple[int, int, int], L: int) -> list[tuple[int, int, int]]:
    """(start row, steps, rows per step) of the x, w, v blocks in Gc."""
    out, start = [], 0
    for r, steps in zip(rows, (L + 1, L, L + 1)):
        out.append((start, steps, r))
        start += r * steps
    return out


def shift_active(prev: np.ndarray, prev_L: int, L: int, rows, slid: bool) -> np.ndarray:
    """Map the previous window's active rows onto the new window (by time step and row)."""
    new = np.zeros(sum(r * s for _, s, r in _time_window_indices(rows, L)), dtype=bool)
    for (s0, sp, r), (n0, sn, _) in zip(_time_window_indices(rows, prev_L),
                                        _time_window_indices(rows, L)):
        if r == 0:
            continue
        old = prev[s0:s0 + sp * r].reshape(sp, r)
        if slid:
            old = old[1:]
        k = min(len(old), sn)
        new[n0:n0 + k * r] = old[:k].reshape(-1)
    return new


@dataclass
class _StartPrior:
    """What the steps T = 0..N after a (re)start compute from its P0 alone: the Riccati
    recursion of eq. 3.4 started at P(0|-1) = P0 (``P_pred[T]`` = P(T|T-1), ``P_filt[T]`` =
    P(T|T)) and the stages whose prior is weighted by P0^-1 (eq. 3.6), one per window length."""

    P_pred: list[np.ndarray] = field(default_factory=list)
    P_filt: list[np.ndarray] = field(default_factory=list)
    stages: dict[int, _Stage] = field(default_factory=dict)


class MovingHorizonEstimator:
    """Online MHE of eq. 3.7-3.8 (see the module docstring for the formulation).

    Call ``step(y, u_prev)`` once per sample: ``y`` is y(T), ``u_prev`` the input u(T-1) applied
    since the previous sample (ignored at T = 0), ``u_meas`` the input for the feedthrough D
    (defaults to ``u_prev``). ``x0``, ``P0`` are the a-priori mean and covariance of x(0); with
    ``steady_weights=True`` P0 defaults to the DARE's P(k|k-1) and the arrival weight is the
    steady one, otherwise the weights follow the time-varying Riccati recursion from P0.
    ``backend``: "sparse" (default, measured faster: the uncondensed window on piqp's sparse
    interface) or "dense" (the condensed QP on piqp's dense interface); ``warm_start=False`` skips the
    shifted-active-set guess (every window with a violated constraint goes to piqp).

    Bad values are counted and ignored, never enter the window: a y(T) with a non-finite entry
    is a missing measurement (counted in ``rejected``): the estimate is predicted through it,
    x = A x + B u, P = A P A' + G Q G' (eq. 3.4 without the correction), and the next finite
    measurement starts the window again from that prediction (``restart``; eq. 3.6 with the
    predicted prior, so the unconstrained estimate is the Kalman filter's with that sample
    missing). A non-finite input (u_prev or u_meas) is replaced by the last finite one
    (zero-order hold; counted in ``inputs_held``), whether D is zero or not.
    """

    def __init__(self, system: LinearSystem, N: int, x0, P0=None, *,
                 constraints: Constraints | None = None, arrival: ArrivalKind = "smoothed",
                 steady_weights: bool = True, backend: str = "sparse",
                 warm_start: bool = True) -> None:
        if N < 1:
            raise ModelError(f"MHE horizon N must be >= 1, got {N}")
        if arrival not in ("smoothed", "filtered"):
            raise ModelError(f"arrival must be 'smoothed' or 'filtered', got {arrival!r}")
        if backend not in ("dense", "sparse"):
            raise ModelError(f"backend must be 'dense' or 'sparse', got {backend!r}")
        self.system, self.N, self.arrival, self.backend = system, N, arrival, backend
        self.constraints = constraints or Constraints()
        self.steady_weights = steady_weights
        self.warm_start = warm_start
        self._ss = steady_state(system)
        self.x0 = np.asarray(x0, dtype=float).reshape(system.n)
        if P0 is None:
            if not steady_weights:
                raise ModelError("time-varying weights need P0")
            P0 = self._ss.P_pred
        self._GQG = system.G @ system.Q @ system.G.T
        self._dims = (system.n, system.m, system.q, system.p)
        self._feedthrough = bool(np.any(system.D))   # else y - D u = y: skip the product
        self._windows: dict[int, WindowQP] = {}
        self._stages: dict[tuple, _Stage] = {}   # steady weights, T > N: (L, smoothed?)
        self._starts: OrderedDict[bytes, _StartPrior] = OrderedDict()
        self._set_prior(P0)
        self._steady_arrival_P = (steady_smoothed_covariance(system, N, self._ss)
                                  if arrival == "smoothed" else self._ss.P_pred)
        self.T = -1
        self._Y: list[np.ndarray] = []
        self._U: list[np.ndarray] = []
        self._P_pred: list[np.ndarray] = []   # P(k|k-1), k = T-N-1..T
        self._P_filt: list[np.ndarray] = []   # P(k|k)
        self._x_hist: list[np.ndarray] = []   # x(k|k), for the filtered prior
        self._next_start: np.ndarray | None = None
        self._active: np.ndarray | None = None
        self._active_L = 0
        self.explicit = None  # an ExplicitMHE used for full windows, if set
        self.last_theta: np.ndarray | None = None
        self._inputs = HeldInput(system.m)
        self._zero_y = np.zeros(system.p)   # for finite()
        self._gap: tuple[np.ndarray, np.ndarray] | None = None   # (x, P) at a rejected sample
        self.rejected = 0

    @property
    def inputs_held(self) -> int:
        """Inputs with a non-finite entry, replaced by the last finite one."""
        return self._inputs.held

    def restart(self, x0, P0=None) -> None:
        """Start again at T = -1 from the a-priori x(0) ~ N(x0, P0) (eq. 3.6), e.g. after a gap
        in the measurements. The condensed windows and the steady stages are kept (they do not
        depend on the prior); the start-up work weighted by P0 is kept for the last
        ``_START_CACHE`` values of P0 (exact bytes), so a restart from a recent one redoes none."""
        s = self.system
        self.x0 = np.asarray(x0, dtype=float).reshape(s.n)
        if P0 is None:
            if not self.steady_weights:
                raise ModelError("time-varying weights need P0")
            P0 = self._ss.P_pred
        self._set_prior(P0)
        self.T = -1
        for buf in (self._Y, self._U, self._P_pred, self._P_filt, self._x_hist):
            buf.clear()
        self._next_start, self._active, self._active_L = None, None, 0
        self.last_theta = None
        self._gap = None

    # -- bookkeeping -----------------------------------------------------------------------
    def _set_prior(self, P0) -> None:
        """Make P0 the a-priori covariance of x(0) and look up (or open) its start-up work."""
        self.P0 = np.asarray(P0, dtype=float)
        key = self.P0.tobytes()
        start = self._starts.pop(key, None)
        if start is not None:   # its matrices are P0's; a piqp solver's warm state is not fresh
            for stage in start.stages.values():
                stage._piqp = None
        self._starts[key] = self._start = start or _StartPrior()
        if len(self._starts) > _START_CACHE:
            self._starts.popitem(last=False)

    def _window(self, L: int) -> WindowQP:
        if L not in self._windows:
            self._windows[L] = build_window(self.system, L, self.constraints)
        return self._windows[L]

    def _advance_riccati(self) -> None:
        """P(T|T-1) and P(T|T) (eq. 3.4): while T <= N taken from (or added to) the start-up
        work of P0; not needed once the window is full with steady weights (the DARE's
        covariances weight and report from there on)."""
        T, start = self.T, self._start
        if T <= self.N and T < len(start.P_pred):
            P_pred, P_filt = start.P_pred[T], start.P_filt[T]
        elif T > self.N and self.steady_weights:
            return
        else:
            P_pred = (self.P0 if T == 0 else
                      predict_covariance(self._P_filt[-1], self.system.A, self._GQG))
            P_filt = correct_covariance(P_pred, self.system.C, self.system.R)
            if T <= self.N:
                start.P_pred.append(P_pred)
                start.P_filt.append(P_filt)
        self._P_pred.append(P_pred)
        self._P_filt.append(P_filt)
        keep = self.N + 2
        del self._P_pred[:-keep], self._P_filt[:-keep]

    def _prior(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """(xbar, P, smoothed?) of the prior at the current T."""
        s, N = self.system, self.N
        if self.T <= N:
            return self.x0, self.P0, False
        if self.arrival == "smoothed":
            xbar = self._next_start
            if self.steady_weights:
                P = self._steady_arrival_P
            else:  # P(T-N | T-1): filtered P(T-N..T-1|.), predicted P(T-N+1..T-1|.)
                P = smoothed_covariance(s.A, self._P_filt[-N - 1:-1], self._P_pred[-N:-1])
            return xbar, P, True
        x_old = self._x_hist[-N - 1]  # x(T-N-1 | T-N-1)
        xbar = s.A @ x_old + s.B @ self._U[-N - 1]
        P = self._ss.P_pred if self.steady_weights else self._P_pred[-N - 1]
        return xbar, P, False

    def _make_stage(self, L: int, P: np.ndarray, smoothed: bool) -> _Stage:
        wqp = self._window(L)
        Pi, Pi_theta = prior_terms(wqp, self.system, P, smoothed, self.N)
        return _Stage(wqp, self.system, self.constraints, Pi, Pi_theta, self.backend)

    def _stage(self, L: int, P: np.ndarray, smoothed: bool) -> _Stage:
        """The stage of this step: cached while its prior weight is constant (per P0 while
        T <= N, for good with steady weights after that)."""
        if self.T <= self.N:   # full information: weighted by P0
            stages = self._start.stages
            if L not in stages:
                stages[L] = self._make_stage(L, P, smoothed)
            return stages[L]
        if not self.steady_weights:
            return self._make_stage(L, P, smoothed)
        key = (L, smoothed)
        if key not in self._stages:
            self._stages[key] = self._make_stage(L, P, smoothed)
        return self._stages[key]

    def full_window_stage(self) -> _Stage:
        """The stage used once the window is full (steady weights): what the explicit MHE solves."""
        if not self.steady_weights:
            raise ModelError("a fixed full-window QP exists only with steady weights")
        key = (self.N, self.arrival == "smoothed")
        if key not in self._stages:
            self._stages[key] = self._make_stage(self.N, self._steady_arrival_P, key[1])
        return self._stages[key]

    # -- the step --------------------------------------------------------------------------
    def step(self, y, u_prev=None, u_meas=None) -> MHEResult:
        """Process y(T) (and u(T-1)); return the estimate x(T|T) and its diagnostics."""
        t0 = time.perf_counter()
        s = self.system
        n, _, q, p = self._dims
        y = np.array(y, dtype=float).reshape(p)   # a private copy: the caller may reuse its array
        u_prev = self._inputs(u_prev)
        if not finite(y, self._zero_y):
            return self._skip(u_prev, t0)
        if self._gap is not None:
            self._resume(u_prev)
        u_meas = u_prev if u_meas is None else self._inputs(u_meas)
        L, theta, P, smoothed = self._ingest(y, u_prev, u_meas)
        stage = self._stage(L, P, smoothed)
        z = None
        if self.explicit is not None and self.T > self.N:
            z = self.explicit.evaluate_z(theta)
            outside = z is None
        else:
            outside = False
        if z is None:
            z, status, method, reason = self._solve(stage, theta, L)
        else:
            status, method, reason = "optimal", "explicit", ""
        wqp = stage.wqp
        X = (wqp.Sx @ z + wqp.Su @ theta[n + (L + 1) * p:]).reshape(L + 1, n)
        Vres = theta[n:n + (L + 1) * p].reshape(L + 1, p) - X @ s.C.T
        if L >= 1:
            self._next_start = X[1].copy()
        self._x_hist.append(X[-1].copy())
        del self._x_hist[:-(self.N + 2)]
        return MHEResult(self.T, X[-1].copy(), X, z[n:].reshape(L, q), Vres,
                         self._P_now().copy(), np.array(P, copy=True), status, method,
                         reason, time.perf_counter() - t0, outside)

    def _P_now(self) -> np.ndarray:
        """P(T|T): the DARE's once the window is full with steady weights, else the recursion's."""
        return self._ss.P_filt if self.steady_weights and self.T > self.N else self._P_filt[-1]

    def _skip(self, u_prev: np.ndarray, t0: float) -> MHEResult:
        """A rejected (non-finite) y: predict x and P through the sample (eq. 3.4 without the
        correction) from the last estimate, or from the prior of x(0) before the first."""
        self.rejected += 1
        s, (n, _, q, p) = self.system, self._dims
        if self._gap is None and self.T < 0:   # none since the (re)start: x0, P0 are its prior
            x, P = self.x0, self.P0
        else:
            x, P = self._gap or (self._x_hist[-1], self._P_now())
            x, P = s.A @ x + s.B @ u_prev, predict_covariance(P, s.A, self._GQG)
        self._gap = (x, P)
        return MHEResult(self.T, x.copy(), x.reshape(1, n).copy(), np.zeros((0, q)),
                         np.zeros((0, p)), P.copy(), P.copy(), "rejected", "predict",
                         "non-finite measurement", time.perf_counter() - t0)

    def _resume(self, u_prev: np.ndarray) -> None:
        """The first finite y after rejected ones: restart from the prediction through the gap."""
        x, P = self._gap
        s = self.system
        self.restart(s.A @ x + s.B @ u_prev, predict_covariance(P, s.A, self._GQG))

    def _ingest(self, y: np.ndarray, u_prev: np.ndarray, u_meas: np.ndarray):
        """Advance T, buffer y(T) - D u_meas and u(T-1), run the Riccati recursion; return
        (L, theta, arrival P, smoothed?) of the new window."""
        self.T += 1
        if self.T > 0:
            self._U.append(u_prev)
        if self._feedthrough:
            self._Y.append(y - self.system.D @ u_meas)
        else:   # step's private copy of y
            self._Y.append(y)
        self._advance_riccati()
        L = min(self.T, self.N)
        xbar, P, smoothed = self._prior()
        theta = np.concatenate([xbar, *self._Y[-L - 1:], *(self._U[-L:] if L else [])])
        del self._Y[:-(self.N + 2)], self._U[:-(self.N + 2)]
        self.last_theta = theta  # (xbar, Y, U) of this window: the explicit MHE's parameter
        return L, theta, P, smoothed

    def _solve(self, stage: _Stage, theta: np.ndarray, L: int):
        """(z, status, method, reason) for one window (see the module docstring for the order)."""
        wqp = stage.wqp
        z_u = stage.Zmap @ theta
        if wqp.Gc.shape[0] == 0:
            return z_u, "optimal", "unconstrained", ""
        slack = wqp.h0 + stage.Smap @ theta
        if slack.min() >= -_FEAS_TOL:
            self._remember(np.zeros(slack.size, bool), L)
            return z_u, "optimal", "unconstrained", ""
        h = wqp.h0 + wqp.E @ theta
        if self.warm_start and self._active is not None:
            guess = shift_active(self._active, self._active_L, L, wqp.rows, self.T > self.N)
            z = self._kkt(stage, z_u, h, guess, max_changes=_WARM_CHANGES)
            if z is not None:
                self._remember(guess, L)
                return z, "optimal", "active-set", ""
        return self._solve_piqp(stage, theta, h, z_u, L)

    def solve_full_window(self, theta) -> tuple[np.ndarray, str, str, str]:
        """The online solve of the full-window QP at parameter theta = (xbar, Y, U), steady
        weights: (z, status, method, reason). The reference for the explicit MHE."""
        return self._solve(self.full_window_stage(), np.asarray(theta, dtype=float), self.N)

    def _kkt(self, stage: _Stage, z_u, h, active, max_changes: int = 0) -> np.ndarray | None:
        """The optimum on ``active`` if it satisfies the KKT conditions, else None.

        With ``max_changes`` > 0, up to that many single changes are tried first (drop the row
        with the most negative multiplier, else add the most violated row): a short primal-dual
        active-set refinement of the guess. ``active`` is updated in place."""
        Gc = stage.wqp.Gc
        for _ in range(max_changes + 1):
            if not active.any():
                z, lam = z_u, np.zeros(0)
            else:
                out = stage.with_active_set(z_u, h, active)
                if out is None:
                    return None
                z, lam = out
            viol = Gc @ z - h
            idx = np.flatnonzero(active)
            if lam.size and lam.min() < -_DUAL_TOL:
                active[idx[np.argmin(lam)]] = False
            elif viol.max() > _FEAS_TOL:
                active[np.argmax(viol)] = True
            else:
                return z
        return None

    def _solve_piqp(self, stage: _Stage, theta, h, z_u, L: int):
        status, z = stage.piqp(theta)
        if z is None:
            self._active = None
            return z_u, "fallback", "unconstrained", f"piqp: {status.name}"
        scale = 1e-6 * max(1.0, np.abs(h).max())
        active = h - stage.wqp.Gc @ z < scale
        polished = self._kkt(stage, z_u, h, active, max_changes=2 * active.size)
        if polished is not None:
            z = polished
        elif (stage.wqp.Gc @ z - h).max() > 1e-7:
            self._active = None
            return z_u, "fallback", "unconstrained", "piqp solution violates the constraints"
        self._remember(active, L)
        return z, "optimal", "piqp", ""

    def _remember(self, active: np.ndarray, L: int) -> None:
        self._active, self._active_L = active, L

    def unconstrained_law(self) -> tuple[np.ndarray, np.ndarray]:
        """The unconstrained full-window MHE as one affine law (thesis section 4.1).

        Returns (K, K_start) with x(T|T) = K theta and x(T-N|T) = K_start theta, theta =
        (xbar, y(T-N..T), u(T-N..T-1)), for steady weights.
        """
        stage = self.full_window_stage()
        return affine_estimate_law(stage, self.system.n)


def affine_estimate_law(stage: _Stage, n: int) -> tuple[np.ndarray, np.ndarray]:
    """x(T|T) = K theta and x(T-N|T) = K_start theta for the unconstrained optimum z = -H^-1 F theta."""
    wqp = stage.wqp
    Zmap = stage.Zmap
    Umap = np.zeros((wqp.Su.shape[1], wqp.ntheta))
    Umap[:, wqp.ntheta - wqp.Su.shape[1]:] = np.eye(wqp.Su.shape[1])
    K = wqp.Sx[-n:] @ Zmap + wqp.Su[-n:] @ Umap
    return K, Zmap[:n]


class ExplicitMHE:
    """The full-window MHE as an mp-QP in theta = (xbar, y(T-N..T), u(T-N..T-1)), solved offline.

    Problem (``companion.theory.mpqp`` form): min 1/2 z'Hz + theta'F'z s.t. Gc z <= h0 + E theta,
    theta in the box [theta_lower, theta_upper] (the region of validity). Online, the estimate is
    a point location plus the affine map x(T|T) = Kx_r theta + kx_r of region r. Points outside
    every region (outside the box, or an infeasible window) return None and are counted in
    ``outside``; the estimator then solves online. Steady weights only (the QP must not change).
    """

    def __init__(self, estimator: MovingHorizonEstimator, theta_lower, theta_upper, *,
                 coverage_samples: int = 1000, seed: int = 0, solution=None) -> None:
        """Pose the mp-QP and solve it (``mpqp.solve``, ``seed`` for its coverage samples), or
        use a ``solution`` saved earlier (``save``/``mpqp.Solution.load``), which must have
        been built for this very problem (its recorded hash is checked)."""
        from companion.theory import mpqp
        stage = estimator.full_window_stage()
        wqp, n = stage.wqp, estimator.system.n
        lo = np.asarray(theta_lower, dtype=float).reshape(-1)
        hi = np.asarray(theta_upper, dtype=float).reshape(-1)
        if lo.size != wqp.ntheta or hi.size != wqp.ntheta or np.any(lo >= hi):
            raise ModelError(f"theta bounds must be {wqp.ntheta} values with lower < upper "
                             f"(xbar {n}, Y {(estimator.N + 1) * estimator.system.p}, "
                             f"U {estimator.N * estimator.system.m})")
        box = Polyhedron.box(lo, hi)
        Gc = wqp.Gc if wqp.Gc.size else np.zeros((1, wqp.nz))
        h0 = wqp.h0 if wqp.Gc.size else np.ones(1)
        E = wqp.E if wqp.Gc.size else np.zeros((1, wqp.ntheta))
        self.problem = mpqp.Problem(Q=stage.H, H=stage.F, c=np.zeros(wqp.nz), A=Gc, b=h0, F=E,
                                    A_t=box.H, b_t=box.h)
        if solution is None:
            solution = mpqp.solve(self.problem, coverage_samples=coverage_samples, seed=seed)
        elif solution.problem_hash != self.problem.digest():
            raise ModelError("the explicit-MHE solution was built for another problem "
                             f"(hash {solution.problem_hash[:12]}, this one "
                             f"{self.problem.digest()[:12]}): rebuild it")
        self.solution = solution
        self.seed = seed
        self.theta_lower, self.theta_upper = lo, hi
        # x(T|T) = Sx_T z + Su_T U composed with z = K theta + k, per region
        Sx_T, Su_T = wqp.Sx[-n:], wqp.Su[-n:]
        U_sel = np.zeros((wqp.Su.shape[1], wqp.ntheta))
        U_sel[:, wqp.ntheta - wqp.Su.shape[1]:] = np.eye(wqp.Su.shape[1])
        self._Kx = np.array([Sx_T @ r.K + Su_T @ U_sel for r in self.solution.regions])
        self._kx = np.array([Sx_T @ r.k for r in self.solution.regions])
        self._hint = -1
        self.outside = 0

    def save(self, path) -> None:
        """Write the solved mp-QP (``mpqp.Solution.save``; keyed by the problem's hash)."""
        self.solution.save(path)

    @property
    def n_regions(self) -> int:
        return len(self.solution.regions)

    def locate(self, theta) -> int:
        """Region index of theta, -1 outside the region of validity."""
        r = self.solution.locate(np.asarray(theta, dtype=float), self._hint)
        if r >= 0:
            self._hint = r
        return r

    def _region(self, theta) -> tuple[np.ndarray, int]:
        theta = np.asarray(theta, dtype=float)
        r = self.locate(theta)
        if r < 0:
            self.outside += 1
        return theta, r

    def evaluate_z(self, theta) -> np.ndarray | None:
        """The window optimiser z(theta), or None (counted in ``outside``) outside."""
        theta, r = self._region(theta)
        if r < 0:
            return None
        reg = self.solution.regions[r]
        return reg.K @ theta + reg.k

    def estimate(self, theta) -> np.ndarray | None:
        """x(T|T) by point location and one affine map, or None (counted) outside."""
        theta, r = self._region(theta)
        return None if r < 0 else self._Kx[r] @ theta + self._kx[r]
