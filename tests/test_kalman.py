"""Kalman filter (eq. 3.4), DARE (eq. 3.5) and the backward Riccati recursion (eq. 3.12)."""
from __future__ import annotations

import numpy as np
import pytest

from companion.theory.kalman import (KalmanFilter, LinearSystem, ModelError, smoothed_covariance,
                                     correct_covariance, predict_covariance, steady_state)
from companion.theory.mhe import Constraints, build_window
from estimation_cases import batch_estimate, random_system, simulate

SEED = 31


def test_time_varying_filter_is_the_least_squares_estimate_of_eq_3_6():
    rng = np.random.default_rng(SEED)
    for _ in range(5):
        s = random_system(rng)
        P0 = np.eye(s.n) * 2.0
        x0 = rng.normal(size=s.n)
        xs, ys, us = simulate(s, 12, rng)
        kf = KalmanFilter(s, x0, P0)
        for T in range(12):
            est = kf.step(ys[T], us[T])
            ref = batch_estimate(s, x0, P0, ys[:T + 1], us[:T + 1])
            assert np.abs(est.x - ref).max() < 1e-8 * max(1.0, np.abs(ref).max())


def test_steady_state_solves_the_dare_and_is_the_limit_of_the_riccati_recursion():
    rng = np.random.default_rng(SEED + 1)
    for _ in range(10):
        s = random_system(rng)
        ss = steady_state(s)
        GQG = s.G @ s.Q @ s.G.T
        assert np.abs(predict_covariance(correct_covariance(ss.P_pred, s.C, s.R), s.A, GQG)
                      - ss.P_pred).max() < 1e-9 * np.abs(ss.P_pred).max()
        kf = KalmanFilter(s, np.zeros(s.n), np.eye(s.n))
        for _ in range(400):
            est = kf.step(np.zeros(s.p))
        assert np.abs(est.P - ss.P_filt).max() < 1e-6 * np.abs(ss.P_filt).max()
        assert np.abs(est.K - ss.K).max() < 1e-6 * max(1.0, np.abs(ss.K).max())


def test_steady_filter_uses_the_constant_gain_and_exposes_covariances():
    rng = np.random.default_rng(SEED + 2)
    s = random_system(rng, n=3)
    ss = steady_state(s)
    kf = KalmanFilter(s, np.zeros(s.n), steady=True)
    xs, ys, us = simulate(s, 5, rng)
    x_prev = None
    for T in range(5):
        est = kf.step(ys[T], us[T])
        x_pred = np.zeros(s.n) if x_prev is None else s.A @ x_prev + s.B @ us[T]
        assert np.allclose(est.x_pred, x_pred, atol=1e-12)
        assert np.allclose(est.x, x_pred + ss.K @ (ys[T] - s.C @ x_pred), atol=1e-12)
        assert np.allclose(est.P, ss.P_filt) and np.allclose(est.P_pred, ss.P_pred)
        x_prev = est.x


def test_feedthrough_is_subtracted_from_the_measurement():
    rng = np.random.default_rng(SEED + 3)
    s = random_system(rng, n=2)
    while s.m == 0:
        s = random_system(rng, n=2)
    D = rng.normal(size=(s.p, s.m))
    sd = LinearSystem(s.A, s.B, s.G, s.C, s.Q, s.R, D)
    u = rng.normal(size=s.m)
    y = rng.normal(size=s.p)
    a = KalmanFilter(s, np.zeros(s.n), steady=True).step(y - D @ u, u)
    b = KalmanFilter(sd, np.zeros(s.n), steady=True).step(y, u)
    assert np.allclose(a.x, b.x, atol=1e-14)


def test_backward_riccati_gives_the_smoothed_window_start_covariance():
    """P(k0|k0+L) from eq. 3.12 equals the x-block of the inverse of the window information
    matrix (the Hessian of eq. 3.6 over the window with the prior P(k0|k0-1))."""
    rng = np.random.default_rng(SEED + 4)
    for _ in range(5):
        s = random_system(rng)
        L = int(rng.integers(1, 8))
        P_pred0 = np.eye(s.n) * rng.uniform(0.5, 3.0)
        P_filt, P_pred = [correct_covariance(P_pred0, s.C, s.R)], []
        for _ in range(L):
            P_pred.append(predict_covariance(P_filt[-1], s.A, s.G @ s.Q @ s.G.T))
            P_filt.append(correct_covariance(P_pred[-1], s.C, s.R))
        wqp = build_window(s, L, Constraints())
        H = wqp.H_meas.copy()
        H[:s.n, :s.n] += np.linalg.inv(P_pred0)
        ref = np.linalg.inv(H)[:s.n, :s.n]
        got = smoothed_covariance(s.A, P_filt, P_pred)
        assert np.abs(got - ref).max() < 1e-9 * np.abs(ref).max()


def test_bad_systems_are_rejected_with_the_matrix_named():
    with pytest.raises(ModelError, match="matrix C"):
        LinearSystem(np.eye(2), np.zeros((2, 0)), np.eye(2), np.ones((1, 3)), np.eye(2), np.eye(1))
    with pytest.raises(ModelError, match="matrix Q is not positive definite"):
        LinearSystem(np.eye(2), np.zeros((2, 0)), np.eye(2), np.ones((1, 2)), -np.eye(2), np.eye(1))
    with pytest.raises(ModelError, match="P0"):
        KalmanFilter(LinearSystem(np.eye(2), np.zeros((2, 0)), np.eye(2), np.ones((1, 2)),
                                  np.eye(2), np.eye(1)), np.zeros(2))
