"""Linear Kalman filter (thesis section 3.1, eq. 3.4-3.5) and the Riccati recursions the MHE uses.

System (thesis eq. 3.1-3.2), discrete time, any consistent units:

    x[k+1] = A x[k] + B u[k] + G w[k],     w ~ N(0, Q)
    y[k]   = C x[k] + D u[k] + v[k],       v ~ N(0, R)

Conventions used throughout ``companion.theory``: ``P_pred`` is the a-priori covariance
P(k|k-1), ``P_filt`` the a-posteriori P(k|k). A prior given to a filter or estimator is the
a-priori mean and covariance of x[0] *before* y[0] is used (the thesis's x_0, P_0 of eq. 3.6).
The feedthrough D u is subtracted from y on entry, so nothing downstream sees D.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


class ModelError(ValueError):
    """A system description that cannot be used; the message names the matrix."""


def _as_matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    arr = np.atleast_2d(np.asarray(value, dtype=float))
    if arr.shape != shape:
        raise ModelError(f"matrix {name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"matrix {name} has non-finite entries")
    return arr


@dataclass(frozen=True)
class LinearSystem:
    """x+ = A x + B u + G w, y = C x + D u + v with w ~ Q (q x q), v ~ R (p x p) (eq. 3.1-3.2).

    B may have zero columns (no input). D defaults to zero. Q and R must be symmetric positive
    definite (the weights of eq. 3.6-3.7 are their inverses).
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    D: np.ndarray | None = None

    def __post_init__(self) -> None:
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        n = A.shape[0]
        B = np.asarray(self.B, dtype=float).reshape(n, -1)
        G = np.asarray(self.G, dtype=float).reshape(n, -1)
        C = np.atleast_2d(np.asarray(self.C, dtype=float))
        p, m, q = C.shape[0], B.shape[1], G.shape[1]
        values = {"A": (A, (n, n)), "B": (B, (n, m)), "G": (G, (n, q)), "C": (C, (p, n)),
                  "Q": (self.Q, (q, q)), "R": (self.R, (p, p)),
                  "D": (np.zeros((p, m)) if self.D is None else self.D, (p, m))}
        for key, (val, shape) in values.items():
            object.__setattr__(self, key, _as_matrix(key, val, shape))
        for key in ("Q", "R"):
            M = getattr(self, key)
            if not np.allclose(M, M.T, atol=1e-12 * max(1.0, np.abs(M).max())):
                raise ModelError(f"matrix {key} is not symmetric")
            if np.linalg.eigvalsh(M).min() <= 0:
                raise ModelError(f"matrix {key} is not positive definite")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def q(self) -> int:
        return self.G.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    def observable(self) -> bool:
        """Rank test of the observability matrix [C; CA; ...; CA^(n-1)] (assumption 3.1)."""
        return np.linalg.matrix_rank(observability_matrix(self.A, self.C, self.n)) == self.n


def observability_matrix(A: np.ndarray, C: np.ndarray, N: int) -> np.ndarray:
    """O = [C; C A; ...; C A^(N-1)] (the O of eq. 3.11), shape (N p, n)."""
    blocks, Ak = [], np.eye(A.shape[0])
    for _ in range(N):
        blocks.append(C @ Ak)
        Ak = A @ Ak
    return np.vstack(blocks) if blocks else np.zeros((0, A.shape[0]))


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def kalman_gain(P_pred: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K = P(k|k-1) C' (C P(k|k-1) C' + R)^-1 (eq. 3.4)."""
    S = C @ P_pred @ C.T + R
    return np.linalg.solve(S, C @ P_pred).T


def correct_covariance(P_pred: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """P(k|k) = (I - K C) P(k|k-1) (eq. 3.4, second line of eq. 3.12)."""
    K = kalman_gain(P_pred, C, R)
    return _sym(P_pred - K @ C @ P_pred)


def predict_covariance(P_filt: np.ndarray, A: np.ndarray, GQG: np.ndarray) -> np.ndarray:
    """P(k+1|k) = A P(k|k) A' + G Q G' (eq. 3.4, third line of eq. 3.12)."""
    return _sym(A @ P_filt @ A.T + GQG)


@dataclass(frozen=True)
class SteadyState:
    """Steady-state Kalman quantities from the DARE (eq. 3.5, in its filtering form).

    P_pred = A P_pred A' - A P_pred C'(C P_pred C' + R)^-1 C P_pred A' + G Q G'; P_filt and
    the gain K follow from eq. 3.4 with P(k|k-1) = P_pred.
    """

    P_pred: np.ndarray
    P_filt: np.ndarray
    K: np.ndarray


def steady_state(system: LinearSystem) -> SteadyState:
    """Solve the filtering DARE (the dual of eq. 3.5: A -> A', B -> C')."""
    GQG = system.G @ system.Q @ system.G.T
    P_pred = _sym(sla.solve_discrete_are(system.A.T, system.C.T, GQG, system.R))
    return SteadyState(P_pred, correct_covariance(P_pred, system.C, system.R),
                       kalman_gain(P_pred, system.C, system.R))


def smoothed_covariance(A: np.ndarray, P_filt: list[np.ndarray],
                        P_pred: list[np.ndarray]) -> np.ndarray:
    """Backward Riccati (Rauch-Tung-Striebel) recursion of eq. 3.12.

    ``P_filt[i]`` = P(k0+i | k0+i) for i = 0..L and ``P_pred[i]`` = P(k0+i+1 | k0+i) for
    i = 0..L-1. Starting from P(k0+L | k0+L) and running

        P(k|T) = P(k|k) + P(k|k) A' P(k+1|k)^-1 (P(k+1|T) - P(k+1|k)) P(k+1|k)^-1 A P(k|k)

    backwards returns P(k0 | k0+L): the covariance of the smoothed window-start state that
    weights the smoothed arrival cost (the P(T-N|T-1) of eq. 3.10 with k0 = T-N, L = N-1).
    """
    P_s = P_filt[-1]
    for i in range(len(P_filt) - 2, -1, -1):
        J = np.linalg.solve(P_pred[i], A @ P_filt[i]).T  # P(k|k) A' P(k+1|k)^-1
        P_s = _sym(P_filt[i] + J @ (P_s - P_pred[i]) @ J.T)
    return P_s


def steady_smoothed_covariance(system: LinearSystem, N: int,
                               steady: SteadyState | None = None) -> np.ndarray:
    """P(T-N | T-1) in steady state: eq. 3.12 run N-1 steps back from the DARE's P(k|k)."""
    ss = steady or steady_state(system)
    return smoothed_covariance(system.A, [ss.P_filt] * N, [ss.P_pred] * (N - 1))


@dataclass(frozen=True)
class KalmanEstimate:
    """One filter output at time k: x(k|k) and P(k|k), the prior x(k|k-1), P(k|k-1), the gain;
    for a rejected y(k), x(k|k) = x(k|k-1) and P(k|k) = P(k|k-1)."""

    x: np.ndarray
    P: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray
    K: np.ndarray
    innovation: np.ndarray
    rejected: bool = False   # y(k) was not finite: no correction (K = 0, innovation NaN)


class KalmanFilter:
    """Time-varying (eq. 3.4) or steady-state (DARE gain, eq. 3.5) linear Kalman filter.

    ``step(y, u_prev)`` at time k: predict with u(k-1) (skipped at k = 0, where the prior is
    the a-priori x(0|-1), P(0|-1)), then correct with y(k). ``u_meas`` is the input in effect
    when y(k) was taken, for the feedthrough D (defaults to ``u_prev``).
    With ``steady=True`` the covariance stays at the DARE solution and the gain is constant.

    Bad values are counted and ignored: a y(k) with a non-finite entry is a missing measurement
    (no correction, x(k|k) = x(k|k-1); counted in ``rejected``), a non-finite input is replaced
    by the last finite one (zero-order hold; counted in ``inputs_held``).
    """

    def __init__(self, system: LinearSystem, x0, P0=None, *, steady: bool = False) -> None:
        self.system = system
        self.steady = steady
        self._ss = steady_state(system) if steady else None
        self._GQG = system.G @ system.Q @ system.G.T
        self.x = np.asarray(x0, dtype=float).reshape(system.n)
        if steady:
            self.P = self._ss.P_pred.copy()
        else:
            if P0 is None:
                raise ModelError("a time-varying Kalman filter needs P0")
            self.P = _as_matrix("P0", P0, (system.n, system.n))
        self._is_prior = True  # x, P currently hold x(k|k-1), P(k|k-1)
        self.k = -1
        self._inputs = HeldInput(system.m)
        self._zero_y = np.zeros(system.p)   # for finite()
        self.rejected = 0

    @property
    def inputs_held(self) -> int:
        """Inputs with a non-finite entry, replaced by the last finite one."""
        return self._inputs.held

    def predict(self, u=None) -> None:
        """Time update: x(k+1|k) = A x(k|k) + B u(k), P(k+1|k) = A P A' + G Q G' (eq. 3.4)."""
        self._predict(self._inputs(u))

    def _predict(self, u: np.ndarray) -> None:
        s = self.system
        self.x = s.A @ self.x + s.B @ u
        self.P = self._ss.P_pred.copy() if self.steady else predict_covariance(self.P, s.A, self._GQG)
        self._is_prior = True

    def correct(self, y, u_meas=None) -> KalmanEstimate:
        """Measurement update with y(k) (eq. 3.4); returns the a-posteriori estimate."""
        return self._correct(y, self._inputs(u_meas))

    def _correct(self, y, u: np.ndarray) -> KalmanEstimate:
        s = self.system
        y = np.asarray(y, dtype=float).reshape(s.p)
        x_pred, P_pred = self.x, self.P
        self._is_prior = False
        self.k += 1
        if not finite(y, self._zero_y):
            self.rejected += 1
            return KalmanEstimate(x_pred.copy(), P_pred.copy(), x_pred.copy(), P_pred.copy(),
                                  np.zeros((s.n, s.p)), np.full(s.p, np.nan), True)
        y = y - s.D @ u
        if self.steady:
            K, P = self._ss.K, self._ss.P_filt.copy()
        else:
            K = kalman_gain(P_pred, s.C, s.R)
            P = _sym(P_pred - K @ s.C @ P_pred)
        e = y - s.C @ x_pred
        self.x, self.P = x_pred + K @ e, P
        return KalmanEstimate(self.x.copy(), P.copy(), x_pred.copy(), P_pred.copy(), K, e)

    def step(self, y, u_prev=None, u_meas=None) -> KalmanEstimate:
        """Predict with u(k-1) (unless this is the first measurement) and correct with y(k)."""
        u = self._inputs(u_prev)
        if not self._is_prior:
            self._predict(u)
        return self._correct(y, u if u_meas is None else self._inputs(u_meas))


def finite(v: np.ndarray, zeros: np.ndarray) -> bool:
    """True if every entry of the float vector ``v`` is finite; ``zeros`` is ``np.zeros(v.size)``.

    ``v.dot(zeros)`` sums the products 0 * v_i: each is (+-)0 for a finite v_i, however large,
    and NaN for a NaN, +inf or -inf (0 * inf is NaN), and one NaN makes the sum NaN, so the dot
    is finite exactly when every entry is. One BLAS call and no temporary: about 0.3 us against
    1.3 us for ``np.isfinite(v).all()`` (which builds a boolean array); the estimators' hot path.
    An infinite entry makes numpy note the 0 * inf with a RuntimeWarning ("invalid value
    encountered in dot"; once per process under Python's default filter): expected, harmless."""
    return math.isfinite(v.dot(zeros))


class HeldInput:
    """Inputs u as m-vectors (None: zero), a non-finite one replaced by the last finite one
    (zero-order hold; zero before any) and counted in ``held``: bad input never reaches a state.
    None says nothing about the input (a call that has none, e.g. ``KalmanFilter.correct(y)``
    without ``u_meas``): it gives zeros and leaves the held input as it was."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.last = np.zeros(m)
        self._zero = np.zeros(m)   # for finite()
        self.held = 0

    def __call__(self, u) -> np.ndarray:
        m = self.m
        if not m:   # no inputs: nothing to check or hold
            return self.last
        if u is None:
            return np.zeros(m)
        u = np.array(u, dtype=float).reshape(m)   # a private copy: the caller may reuse its array
        if not finite(u, self._zero):
            self.held += 1
            return self.last
        self.last = u
        return u
