"""Non-finite values into the estimators are counted and ignored, never poison the state.

A measurement y(k) holding a NaN or an infinity (a corrupt or missing sensor value) is a missing
measurement: the Kalman filter skips its correction (eq. 3.4 without the update), the MHE
predicts through it and starts its window again from that prediction (eq. 3.6 with the predicted
prior), so both equal the full-information estimate of eq. 3.6 posed without y(k). A non-finite
input u is replaced by the last finite one (zero-order hold). Whether the feedthrough D is zero
(the MHE then skips the product D u) or not makes no difference to any of this.

Tolerances: 1e-8 relative to the state's size against the dense least-squares reference (the
same as tests/test_kalman.py); the constrained and wind cases check finiteness and counters
exactly and the tracking error against the clean run with a factor stated at the assertion.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.flight.wind import WindEstimator
from companion.theory.kalman import KalmanFilter, LinearSystem, finite
from companion.theory.mhe import MovingHorizonEstimator
from estimation_cases import (batch_estimate, example_31, example_31_constraints, random_system,
                              simulate)

#: these tests feed infinities on purpose: kalman.finite's 0 * inf in its dot product makes
#: numpy note "invalid value" (documented there as expected and harmless)
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in dot:RuntimeWarning")

SEED = 4711
BAD = [math.nan, math.inf, -math.inf]
REL_TOL = 1e-8


def _systems(rng: np.random.Generator, feedthrough: bool) -> list[LinearSystem]:
    """Random systems with at least one input (so u and D matter), D random or zero."""
    out = []
    while len(out) < 4:
        s = random_system(rng)
        if s.m == 0:
            continue
        D = rng.normal(size=(s.p, s.m)) if feedthrough else None
        out.append(LinearSystem(s.A, s.B, s.G, s.C, s.Q, s.R, D))
    return out


def _close(a: np.ndarray, ref: np.ndarray) -> bool:
    return bool(np.abs(a - ref).max() < REL_TOL * max(1.0, np.abs(ref).max()))


def _corrupt(ys: list[np.ndarray], k: int, value: float, rng: np.random.Generator) -> list:
    ys = [y.copy() for y in ys]
    ys[k][rng.integers(ys[k].size)] = value
    return ys


def _make(kind: str, s: LinearSystem, x0, P0, N: int = 4):
    if kind == "kf":
        return KalmanFilter(s, x0, P0)
    return MovingHorizonEstimator(s, N, x0, P0, steady_weights=False)


@pytest.mark.parametrize("feedthrough", [False, True], ids=["D=0", "D!=0"])
@pytest.mark.parametrize("kind", ["kf", "mhe"])
def test_a_non_finite_measurement_is_a_missing_one(kind, feedthrough):
    """Every estimate after a corrupt y(k0) is the least-squares estimate without y(k0)."""
    rng = np.random.default_rng(SEED + feedthrough)
    T_END = 14
    for s, bad in zip(_systems(rng, feedthrough), BAD + [math.nan]):
        x0, P0 = rng.normal(size=s.n), np.diag(rng.uniform(0.5, 3.0, s.n))
        _, ys, us = simulate(s, T_END, rng)
        for k0 in (0, 6):     # the very first sample, and one inside a full window (N = 4)
            est = _make(kind, s, x0, P0)
            bad_ys = _corrupt(ys, k0, bad, rng)
            for T in range(T_END):
                out = est.step(bad_ys[T], us[T])
                ref = batch_estimate(s, x0, P0, ys[:T + 1], us[:T + 1],
                                     missing={k0} if T >= k0 else set())
                assert np.all(np.isfinite(out.x)) and np.all(np.isfinite(out.P))
                assert _close(out.x, ref), (kind, k0, T, out.x, ref)
                if kind == "mhe":
                    assert out.status == ("rejected" if T == k0 else "optimal"), (T, out.status)
                else:
                    assert out.rejected == (T == k0)
            assert est.rejected == 1


@pytest.mark.parametrize("kind", ["kf", "mhe"])
def test_consecutive_non_finite_measurements_are_all_skipped(kind):
    rng = np.random.default_rng(SEED + 2)
    s = _systems(rng, True)[0]
    x0, P0 = np.zeros(s.n), np.eye(s.n)
    _, ys, us = simulate(s, 16, rng)
    gap = {5, 6, 7}
    bad_ys = [np.full(s.p, np.nan) if k in gap else y for k, y in enumerate(ys)]
    est = _make(kind, s, x0, P0)
    for T in range(16):
        out = est.step(bad_ys[T], us[T])
        ref = batch_estimate(s, x0, P0, ys[:T + 1], us[:T + 1], missing={k for k in gap if k <= T})
        assert _close(out.x, ref), (T, out.x, ref)
    assert est.rejected == len(gap)


@pytest.mark.parametrize("feedthrough", [False, True], ids=["D=0", "D!=0"])
@pytest.mark.parametrize("kind", ["kf", "mhe"])
def test_a_non_finite_input_is_replaced_by_the_last_finite_one(kind, feedthrough):
    """u(k0-1) corrupt (as u_prev, and so as the feedthrough's input): the estimate is that of
    the same data with u(k0-1) = u(k0-2), held; the measurement y(k0) is still used."""
    rng = np.random.default_rng(SEED + 3 + feedthrough)
    for s, bad in zip(_systems(rng, feedthrough), BAD + [math.nan]):
        x0, P0 = rng.normal(size=s.n), np.eye(s.n)
        _, ys, us = simulate(s, 12, rng)
        k0 = 7
        bad_us = [u.copy() for u in us]
        bad_us[k0][0] = bad
        held = [u.copy() for u in us]
        held[k0] = us[k0 - 1].copy()
        est = _make(kind, s, x0, P0)
        for T in range(12):
            out = est.step(ys[T], bad_us[T])
            assert _close(out.x, batch_estimate(s, x0, P0, ys[:T + 1], held[:T + 1])), (T,)
        assert est.rejected == 0 and est.inputs_held == 1


@pytest.mark.parametrize("kind", ["kf", "mhe"])
def test_a_non_finite_feedthrough_input_counts_whatever_d_is(kind):
    """u_meas (the feedthrough's input) corrupt: held and counted alike for D = 0 (where the
    MHE skips the product D u) and D != 0; the estimates stay finite."""
    rng = np.random.default_rng(SEED + 5)
    for feedthrough in (False, True):
        s = _systems(rng, feedthrough)[0]
        _, ys, us = simulate(s, 10, rng)
        est = _make(kind, s, np.zeros(s.n), np.eye(s.n))
        for T in range(10):
            out = est.step(ys[T], us[T], np.full(s.m, np.nan) if T == 6 else us[T])
            assert np.all(np.isfinite(out.x))
        assert est.inputs_held == 1 and est.rejected == 0


def test_an_absent_input_does_not_replace_the_held_one():
    """x+ = x + u, y = x: predict(u=5), correct(y) without u_meas (None: no input for the
    feedthrough), then predict(NaN): the NaN is replaced by the last finite input, 5 (x moves by
    +5), not by the zeros the absent u_meas stood for."""
    s = LinearSystem(np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.eye(1))
    kf = KalmanFilter(s, np.zeros(1), np.eye(1))
    kf.predict([5.0])
    x = kf.correct([5.0]).x
    kf.predict([math.nan])
    assert kf.x[0] == x[0] + 5.0 and kf.inputs_held == 1


def test_finite_is_false_exactly_when_an_entry_is_nan_or_infinite():
    """finite(v, zeros) (one dot product with zeros) agrees with np.isfinite(v).all() for NaN,
    +inf, -inf at every place of vectors of 1 to 9 entries, alone or with the other signed
    infinity, and for huge finite entries whose sum would overflow (1e308 + 1e308)."""
    for n in range(1, 10):
        zeros = np.zeros(n)
        assert finite(np.full(n, 1e308), zeros) and finite(np.full(n, -1e308), zeros)
        for i in range(n):
            for bad in BAD:
                v = np.full(n, 1e308)
                v[i] = bad
                assert not finite(v, zeros), (n, i, bad)
                v[(i + 1) % n] = -bad if n > 1 else bad
                assert not finite(v, zeros), (n, i, bad)


@pytest.mark.parametrize("steady", [True, False], ids=["steady", "time-varying"])
def test_constrained_mhe_recovers_after_a_nan(steady):
    """Example 3.1 with its constraint w >= -0.01 (eq. 3.9), y(20) = NaN: every later estimate
    is finite and optimal, and over the 30 samples after the NaN the estimation error is within
    1.5x that of the clean run plus 0.05 (one sample of 60 lost moves little)."""
    rng = np.random.default_rng(SEED + 6)
    s, cons = example_31(), example_31_constraints()
    xs, ys, us = simulate(s, 60, rng, w_draw=lambda g: np.abs(g.normal(size=1)) - 0.01)
    bad_ys = _corrupt(ys, 20, math.nan, rng)
    P0 = None if steady else np.eye(2)
    clean = MovingHorizonEstimator(s, 6, np.zeros(2), P0, constraints=cons, steady_weights=steady)
    hurt = MovingHorizonEstimator(s, 6, np.zeros(2), P0, constraints=cons, steady_weights=steady)
    err_clean, err_hurt = [], []
    for T in range(60):
        a, b = clean.step(ys[T], us[T]), hurt.step(bad_ys[T], us[T])
        assert np.all(np.isfinite(b.x)) and np.all(np.isfinite(b.P))
        assert b.status == ("rejected" if T == 20 else "optimal"), (T, b.status, b.reason)
        if T > 20 + 30:
            continue
        if T > 20:
            err_clean.append(np.linalg.norm(a.x - xs[T]))
            err_hurt.append(np.linalg.norm(b.x - xs[T]))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))
    assert rms(err_hurt) <= 1.5 * rms(err_clean) + 0.05, (rms(err_hurt), rms(err_clean))
    assert hurt.rejected == 1


def _fly_straight(estimator: str, airspeed_at,
                  around_fix: Callable[[WindEstimator, Callable[[], None]], None] | None = None
                  ) -> WindEstimator:
    """20 s of level flight heading north at 20 m/s of airspeed over the ground at (14, 6, 0)
    m/s NED: the wind (blowing towards) is (-6, 6) m/s. Attitude and airspeed at 50 Hz (sample
    i at i * 20 ms, airspeed ``airspeed_at(i)``), fixes at 5 Hz. ``around_fix(est, give_fix)``,
    if given, is called for each fix instead of giving it, and must call ``give_fix()`` once."""
    est = WindEstimator(estimator=estimator)
    for i in range(1000):
        t = i * 0.02
        est.on_airspeed(t, airspeed_at(i))
        est.on_attitude(t, 0.0, 0.0, 0.0)
        if i % 10 == 0:
            def give_fix(t: float = t) -> None:
                est.on_gps(t, (14.0, 6.0, 0.0))
            if around_fix is None:
                give_fix()
            else:
                around_fix(est, give_fix)
    return est


def _overflowing_airspeed(i: int) -> float:
    """Samples 301..309 of 1e308 m/s: the window mean of the fix at sample 310 overflows."""
    return 1e308 if 301 <= i <= 309 else 20.0


@pytest.mark.parametrize("estimator", ["mhe", "kf"])
def test_wind_estimator_rejects_a_fix_whose_measurement_overflows(estimator):
    """Airspeed samples of 1e308 m/s are finite (accepted one by one), but the window mean of
    the fix at sample 310 (samples 300..310, the nine inner ones huge) overflows to inf and its
    wind triangle to NaN: that fix is counted as rejected and predicted through, and the estimate
    ends at the wind (-6, 6) m/s within 0.2 m/s as without it. (A window with a single huge sample
    would give a finite, absurd measurement: an outlier, not this test's subject.)"""
    clean = _fly_straight(estimator, lambda i: 20.0)
    hurt = _fly_straight(estimator, _overflowing_airspeed)
    for est in (clean, hurt):
        assert np.all(np.isfinite(est.estimate.wind_ned))
        assert np.all(np.isfinite(est.estimate.cov_ned))
        assert np.abs(est.estimate.wind_ned[:2] - (-6.0, 6.0)).max() < 0.2, est.estimate.wind_ned
    assert clean.diagnostics.rejected == 0 and hurt.diagnostics.rejected == 1   # one fix
    assert hurt.diagnostics.steps + hurt.diagnostics.rejected == clean.diagnostics.steps


def _spy_on_steps(monkeypatch) -> list[bool]:
    """Record, for every filter step taken, whether its y was finite."""
    seen: list[bool] = []
    for cls in (KalmanFilter, MovingHorizonEstimator):
        def step(self, y, *args, _orig=cls.step, **kw):
            seen.append(bool(np.isfinite(y).all()))
            return _orig(self, y, *args, **kw)
        monkeypatch.setattr(cls, "step", step)
    return seen


@pytest.mark.parametrize("estimator", ["mhe", "kf"])
def test_a_non_finite_fix_leaves_the_filter_untouched_and_is_predicted_through(
        estimator, monkeypatch):
    """The overflowing fix of the test above is checked before any filter sees it: no filter
    step is ever given a non-finite y, the filter object is not touched by that fix (not
    created, restarted or stepped), and the estimate it leaves is the prediction through it,
    x+ = A x, P+ = A P A' + G Q G' (eq. 3.4 without the correction; the triangle model has no
    inputs). States equal to 1e-12 (the same operations: bitwise in practice)."""
    seen = _spy_on_steps(monkeypatch)
    bad_fixes = []

    def check(est: WindEstimator, give_fix: Callable[[], None]) -> None:
        s, rejected, filt, x, P, steps = (est.system, est.diagnostics.rejected, est._filter,
                                          est._x.copy(), est._P.copy(), len(seen))
        give_fix()
        if est.diagnostics.rejected > rejected:
            bad_fixes.append(est.estimate.t_s)
            assert est._filter is filt and len(seen) == steps      # no filter call
            assert est.estimate.status == "predicted" and est.estimate.method == "rejected"
            np.testing.assert_allclose(est._x, s.A @ x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(est._P, s.A @ P @ s.A.T + s.G @ s.Q @ s.G.T,
                                       rtol=0, atol=1e-12)

    est = _fly_straight(estimator, _overflowing_airspeed, check)
    assert len(bad_fixes) == 1 and est.diagnostics.rejected == 1
    assert len(seen) == est.diagnostics.steps > 90 and all(seen)
