"""A fix whose measurement comes out non-finite (companion.flight.wind): checked before any
filter sees it. No filter step is ever given a non-finite y, the filter object is not touched
by that fix (not created, restarted or stepped), and the estimate it leaves is the prediction
through it, x+ = A x, P+ = A P A' + G Q G' (eq. 3.4 without the correction; the triangle model
has no inputs). Counting and the estimate at the end: tests/test_estimator_bad_values.py."""
from __future__ import annotations

import numpy as np
import pytest

from companion.theory.kalman import KalmanFilter
from companion.theory.mhe import MovingHorizonEstimator
from companion.flight.wind import WindEstimator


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
    """Level flight north at 20 m/s of air over (14, 6, 0) m/s of ground (as
    test_estimator_bad_values' straight flight); the airspeed samples 301..309 (of 1e308 m/s)
    make the window mean of the fix at sample 310 overflow. States equal to 1e-12 (the same
    operations: bitwise in practice)."""
    seen = _spy_on_steps(monkeypatch)
    est = WindEstimator(estimator=estimator)
    s = est.system
    bad_calls = 0
    for i in range(1000):
        t = i * 0.02
        est.on_airspeed(t, 1e308 if 301 <= i <= 309 else 20.0)
        est.on_attitude(t, 0.0, 0.0, 0.0)
        if i % 10 == 0:
            before = (est.diagnostics.rejected, est._filter, est._x.copy(), est._P.copy(),
                      len(seen))
            est.on_gps(t, (14.0, 6.0, 0.0))
            if est.diagnostics.rejected > before[0]:
                bad_calls += 1
                _, filt, x, P, steps = before
                assert est._filter is filt and len(seen) == steps      # no filter call
                assert est.estimate.status == "predicted" and est.estimate.method == "rejected"
                np.testing.assert_allclose(est._x, s.A @ x, rtol=0, atol=1e-12)
                np.testing.assert_allclose(est._P, s.A @ P @ s.A.T + s.G @ s.Q @ s.G.T,
                                           rtol=0, atol=1e-12)
    assert bad_calls == 1 and est.diagnostics.rejected == 1
    assert len(seen) == est.diagnostics.steps > 90 and all(seen)
