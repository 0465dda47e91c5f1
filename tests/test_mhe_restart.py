"""MovingHorizonEstimator.restart: a restarted estimator is a fresh one with the new prior."""
from __future__ import annotations

import numpy as np
import pytest

from companion.theory.kalman import LinearSystem
from companion.theory.mhe import Constraints, MovingHorizonEstimator, Polyhedron


def _system() -> LinearSystem:
    """A damped oscillator with an input, both states measured; box-constrained state."""
    A = np.array([[0.98, 0.1], [-0.1, 0.95]])
    return LinearSystem(A=A, B=np.array([[0.0], [0.1]]), G=np.eye(2), C=np.eye(2),
                        Q=0.01 * np.eye(2), R=0.09 * np.eye(2))


@pytest.mark.parametrize("arrival", ["smoothed", "filtered"])
def test_restart_equals_a_fresh_estimator(arrival):
    rng = np.random.default_rng(7)    # seed recorded here
    s = _system()
    cons = Constraints(x=Polyhedron.box([-0.6, -0.6], [0.6, 0.6]))
    ys = rng.normal(0.0, 0.5, (60, 2)) + 0.6
    us = rng.normal(0.0, 1.0, 60)
    used = MovingHorizonEstimator(s, 6, np.zeros(2), np.eye(2), constraints=cons, arrival=arrival)
    for k in range(30):
        used.step(ys[k], us[k - 1] if k else None)
    x0, P0 = np.array([0.3, -0.2]), np.diag([0.5, 0.2])
    used.restart(x0, P0)
    fresh = MovingHorizonEstimator(s, 6, x0, P0, constraints=cons, arrival=arrival)
    methods = set()
    for k in range(30, 60):
        u = us[k - 1] if k > 30 else None
        a, b = used.step(ys[k], u), fresh.step(ys[k], u)
        methods.add(b.method)
        assert a.T == b.T
        assert np.allclose(a.x, b.x, atol=1e-9) and np.allclose(a.P, b.P, atol=1e-12)
    assert methods - {"unconstrained"}, "the box never bound: the test would not see stale stages"


def _same(a, b) -> None:
    """Bitwise-equal steps: estimate, window, covariances, how it was solved."""
    assert a.T == b.T and (a.status, a.method) == (b.status, b.method)
    for name in ("x", "x_window", "w", "v", "P", "arrival_P"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("arrival,steady", [("smoothed", True), ("filtered", True),
                                            ("smoothed", False)])
def test_restarts_from_recurring_priors_equal_fresh_estimators(arrival, steady):
    """The start-up work kept per P0 (stages, Riccati steps) gives the very bits a fresh
    estimator computes, for priors seen again after up to 11 others (beyond the 8 kept) too."""
    rng = np.random.default_rng(11)    # seed recorded here
    s = _system()
    cons = Constraints(x=Polyhedron.box([-0.6, -0.6], [0.6, 0.6]))
    priors = [np.diag([0.5 + 0.1 * i, 0.2]) for i in range(12)]
    order = [0, 1, 0, 2, 3, 1, 4, 5, 6, 7, 8, 9, 10, 11, 0, 11, 2]
    used = MovingHorizonEstimator(s, 6, np.zeros(2), priors[0], constraints=cons,
                                  arrival=arrival, steady_weights=steady)
    methods = set()
    for i in order:
        x0 = rng.normal(0.0, 0.3, 2)
        used.restart(x0, priors[i])
        fresh = MovingHorizonEstimator(s, 6, x0, priors[i], constraints=cons, arrival=arrival,
                                       steady_weights=steady)
        for k in range(int(rng.integers(3, 10))):   # restarts inside and after the first window
            y, u = rng.normal(0.5, 0.5, 2), (rng.normal(0.0, 1.0) if k else None)
            a, b = used.step(y, u), fresh.step(y, u)
            _same(a, b)
            methods.add(a.method)
    assert methods - {"unconstrained"}, "the box never bound: active-set solves not exercised"


def test_filtered_start_uses_p0_even_after_the_full_window_stage_was_built():
    """Full information (eq. 3.6) up to T = N whatever the steady full-window stage holds."""
    rng = np.random.default_rng(5)    # seed recorded here
    s = _system()
    P0 = np.diag([2.0, 0.7])
    plain = MovingHorizonEstimator(s, 4, np.zeros(2), P0, arrival="filtered")
    primed = MovingHorizonEstimator(s, 4, np.zeros(2), P0, arrival="filtered")
    primed.full_window_stage()
    for k in range(8):
        y, u = rng.normal(0.0, 0.5, 2), (rng.normal() if k else None)
        _same(plain.step(y, u), primed.step(y, u))


def test_filtered_full_windows_are_weighted_by_the_steady_covariance_not_p0():
    """With steady weights the full window's prior is weighted by the DARE's P(k|k-1) (the
    reported arrival_P), whatever P0 weighted the start: x(T|T) = K theta of the steady law."""
    rng = np.random.default_rng(8)    # seed recorded here
    s = _system()
    est = MovingHorizonEstimator(s, 4, np.zeros(2), np.diag([5.0, 3.0]), arrival="filtered")
    K, _ = MovingHorizonEstimator(s, 4, np.zeros(2), arrival="filtered").unconstrained_law()
    for k in range(12):
        res = est.step(rng.normal(0.0, 0.5, 2), rng.normal() if k else None)
        if res.T > est.N:
            assert np.allclose(res.arrival_P, est._ss.P_pred, atol=0)
            assert np.allclose(res.x, K @ est.last_theta, rtol=0, atol=1e-12)
