"""The default mission in calm air (``mpflight fly``, seed 1) with the air data and the turn
trim: why the altitude RMS rose from 0.39 to 0.51 m with the air data, and that it is back.

The air data are not at fault: against the truth, in calm air, their w_a is off by 0.11 m/s RMS
and -0.02 m/s on average, the wind-estimate path's (ground velocity minus the estimated wind) by
0.28 m/s RMS, +0.18 m/s on average in the turns. That turn error was the GPS velocity's age
(0.1 s latency plus the 5 Hz hold: +0.17 m/s of it): the lagging velocity vector points out of
the turn, which in a bank is partly along body z, and the law read it as a sink and pitched up.
It hid the longitudinal law's own loss in turns: a wings-level model, which reads the turn's
steady pitch rate as the nose rising and lacks the lift the bank takes. The turn trim
(``companion.flight.steady_turn``) removes that loss at its cause (docs/autopilot.md, "Turns"):

| default mission, calm, seed 1 | altitude RMS / max, m | airspeed RMS, m/s |
|---|---|---|
| wind-estimate path (before the air data) | 0.39 / 1.29 | 0.76 |
| air data (before this change) | 0.51 / 1.73 | 0.78 |
| air data and turn trim | 0.40 / 1.15 | 0.93 |
| and guidance's climb envelope (descents the idle glide can fly) | 0.30 / 0.94 | 0.027 |
| bound | <= 0.42 / < 1.4 | (test_fly: < 2) |
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from tests.fly_helpers import air_state_errors


@pytest.fixture(scope="module")
def calm(calm_flight):
    return calm_flight        # tests/conftest.py: the session's calm flight, seed 1


def test_calm_altitude_rms_is_back_with_the_air_data(calm):
    """Altitude RMS <= 0.42 m (0.40; 0.51 with the air data on the wings-level law, 0.39
    before the air data), max < 1.4 m (1.15; 1.73), the mission completed without fallbacks."""
    s = calm.summary
    assert s is not None and calm.returncode == 0, calm.stderr[-3000:]
    print(f"\ncalm: altitude RMS {s['altitude_rms_m']:.3f} m, max {s['altitude_max_m']:.2f} m, "
          f"airspeed RMS {s['airspeed_rms_mps']:.3f} m/s, cross-track RMS "
          f"{s['cross_track_rms_m']:.2f} m")
    assert s["completed"] is True and s["mpc_fallbacks"] == 0 and s["mpc_infeasible"] == 0
    assert s["altitude_rms_m"] <= 0.42
    assert s["altitude_max_m"] < 1.4


def test_air_data_have_no_bias_against_the_truth_in_calm_air(calm):
    """In calm air, on the wings-level steps (true bank under 2 deg: the air data away from
    the turns; :func:`tests.fly_helpers.air_state_errors` adds the turn trim's offset back
    anyway), the air data's mean error is
    under 0.05 m/s in u_a and w_a (measured -0.01, -0.02: the accelerometer's turn-on bias,
    at most 0.05 m/s^2, is 0.017 m/s of w_a through F_z,w = -2.96 1/s) and under 0.15 m/s in
    v_a (-0.05); w_a's RMS error under 0.2 m/s (0.11; the wind-estimate path's: 0.28), u_a's
    under 0.1 (0.05; 0.13)."""
    errors, bank = air_state_errors(calm.log)
    level = np.abs(bank) < math.radians(2.0)
    assert level.sum() > 1000
    mean = errors[level].mean(axis=0)
    rms = np.sqrt(np.mean(errors[level] ** 2, axis=0))
    print(f"\nair data minus truth, wings level ({level.sum()} steps): mean u_a {mean[0]:+.3f}, "
          f"w_a {mean[1]:+.3f}, v_a {mean[2]:+.3f} m/s; RMS {rms[0]:.3f}, {rms[1]:.3f}, "
          f"{rms[2]:.3f} m/s")
    assert abs(mean[0]) < 0.05 and abs(mean[1]) < 0.05 and abs(mean[2]) < 0.15
    assert rms[0] < 0.1 and rms[1] < 0.2
