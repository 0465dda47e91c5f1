"""Wind estimation in flight (issue 6 item 6): WindEstimator on the bridge's default noisy sensors.

In-process JSBSim flights (tests/wind_flight.py: straight legs and turns of 20-25 deg bank, the
bridge's frame encoder with the default seeded sensors, seeds in CASES), messages decoded as the
companion decodes them. Target (issue 6): horizontal RMS wind error after 20 s <= 0.3 m/s in
steady 6 and 10 m/s wind for the default estimator; MHE and Kalman filter printed side by side.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion.flight.wind import (WindConfig, WindEstimator, air_velocity_ned, euler_to_dcm,
                                   polygon_bound, true_airspeed)
from contract.linear_model import SHIPPED_MODEL, LinearModel
from tests.wind_flight import feed, fly, scenario_for


DURATION_S = 80.0          # two turns (15-30 s right, 45-62 s left) and three straight legs
TARGET_RMS = 0.3           # m/s, issue 6
#: (wind speed m/s, from deg, sensor seed): a different seed per case, so four noise realisations
CASES = ((6.0, 270.0, 1), (6.0, 45.0, 2), (10.0, 0.0, 3), (10.0, 135.0, 4))
SEEDS = {(speed, frm): seed for speed, frm, seed in CASES}
_flights: dict = {}


def flight(speed: float, frm: float):
    key = (speed, frm)
    if key not in _flights:
        _flights[key] = fly(scenario_for(speed, frm, seed=SEEDS[key]), DURATION_S)
    return _flights[key]


# -- the measurement equations -----------------------------------------------------------------

def test_true_airspeed_from_pressures():
    # ISA at 1000 m: p 89874.6 Pa, T 281.65 K, rho 1.11164 kg/m^3; q for 23 m/s
    rho = 89874.6 / (287.05287 * 281.65)
    assert true_airspeed(0.5 * rho * 23.0 ** 2, 89874.6, 281.65) == pytest.approx(23.0, abs=1e-9)
    assert true_airspeed(-3.0, 89874.6, 281.65) == 0.0


@pytest.mark.parametrize("roll,pitch,yaw,alpha", [
    (0.0, 0.11, 0.3, 0.11), (0.45, 0.09, -2.0, 0.12), (-0.4, 0.02, 3.0, 0.08),
    (0.3, -0.05, 1.0, 0.06)])
def test_air_velocity_recovers_alpha_and_direction(roll, pitch, yaw, alpha):
    """b = Va (cos a, 0, sin a) rotated to NED gives v_D; the solver must return that a and b."""
    va = 23.0
    air = euler_to_dcm(roll, pitch, yaw) @ (va * np.array([math.cos(alpha), 0.0, math.sin(alpha)]))
    got, a = air_velocity_ned(va, roll, pitch, yaw, air[2])
    assert a == pytest.approx(alpha, abs=1e-12)
    assert np.allclose(got, air, atol=1e-9)


def test_level_flight_air_velocity_is_horizontal():
    got, a = air_velocity_ned(23.0, 0.0, 0.11, 0.5, 0.0)
    assert a == pytest.approx(0.11)
    assert np.allclose(got, [23.0 * math.cos(0.5), 23.0 * math.sin(0.5), 0.0], atol=1e-12)


def test_polygon_bound_circumscribes_the_circle():
    poly = polygon_bound(8.0)
    ang = np.linspace(0, 2 * math.pi, 721)
    on_circle = 8.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    assert poly.violation(on_circle) <= 1e-12
    assert poly.violation(on_circle * 1.02) > 0   # at most 2 % (1/cos(pi/16) = 1.0196) outside


def test_bad_config_and_bad_input():
    with pytest.raises(ValueError, match="'ukf'"):
        WindConfig(estimator="ukf")
    with pytest.raises(ValueError, match="walk_sigma"):
        WindConfig(walk_sigma=-1.0)
    est = WindEstimator()
    est.on_gps(1.0, (math.nan, 0.0, 0.0))
    est.on_attitude(1.0, math.inf, 0.0, 0.0)
    est.on_pressures(1.0, 300.0, -5.0, 280.0)
    assert est.diagnostics.rejected == 3
    assert est.estimate.status == "waiting" and np.all(np.isfinite(est.estimate.wind_ned))


def test_out_of_order_and_wild_time_stamps():
    """Repeated or older fixes are counted and ignored; a fix stamped 1e9 s ahead neither stalls
    the loop (at most MAX_PREDICTED_STEPS predictions) nor produces NaN."""
    est = WindEstimator()
    synthetic_stream(est, (2.0, 1.0, 0.0), 5.0)
    steps = est.diagnostics.steps
    est.on_gps(4.0, (20.0, 0.0, 0.0))             # older than the last fix
    est.on_gps(5.0, (20.0, 0.0, 0.0))             # the same stamp again
    est.on_attitude(1.0, 0.0, 0.1, 0.0)           # older than the last attitude sample
    assert est.diagnostics.rejected == 3 and est.diagnostics.steps == steps
    est.on_gps(1e9, (20.0, 0.0, 0.0))
    est.on_attitude(1e9, 0.0, 0.1, 0.0, (0.0, 0.0, 0.0))
    assert est.diagnostics.dropped <= 302          # the capped gap, and one period into the fix
    assert np.all(np.isfinite(est.estimate.wind_ned)) and np.all(np.isfinite(est.estimate.cov_ned))


def synthetic_stream(est: WindEstimator, wind, t_end: float, yaw_rate: float = 0.2,
                     roll_rate=lambda t: 0.0, latency: float = 0.1) -> list:
    """Exact samples of a level flight at 23 m/s turning at ``yaw_rate`` (rad/s) in ``wind``:
    ATTITUDE and airspeed at 50 Hz, GNSS at 5 Hz carrying the velocity of ``latency`` s before
    its stamp. Returns every estimate published after a fix."""
    va, pitch = 23.0, 0.11
    out = []
    for k in range(int(t_end * 50) + 1):
        t = k / 50.0
        est.on_airspeed(t, va)
        est.on_attitude(t, 0.0, pitch, (yaw_rate * t + math.pi) % (2 * math.pi) - math.pi,
                        (roll_rate(t), 0.0, yaw_rate))
        if k % 10 == 0:
            tm = t - latency
            air = euler_to_dcm(0.0, pitch, yaw_rate * tm) @ (va * np.array([math.cos(pitch), 0.0,
                                                                              math.sin(pitch)]))
            out.append(est.on_gps(t, air + np.asarray(wind)))
    return out


def test_latency_alignment_on_exact_samples():
    """Turning at 0.2 rad/s, a 0.1 s old velocity taken with the current heading is
    23 x 0.02 = 0.46 m/s off; aligned, the exact samples give the wind to 0.02 m/s. (A fast walk,
    so the estimate follows each pseudo-measurement instead of averaging the error around.)"""
    wind = (3.0, -4.0, 0.0)
    good = synthetic_stream(WindEstimator(estimator="kf", walk_sigma=5.0), wind, 10.0)[-1]
    bad = synthetic_stream(WindEstimator(estimator="kf", walk_sigma=5.0, gnss_latency_s=0.0),
                           wind, 10.0)[-1]
    assert np.linalg.norm(good.wind_ned[:2] - wind[:2]) < 0.02
    assert np.linalg.norm(bad.wind_ned[:2] - wind[:2]) > 0.3


def test_fixes_in_a_roll_are_gated():
    est = WindEstimator()
    outs = synthetic_stream(est, (5.0, 0.0, 0.0), 20.0, yaw_rate=0.0,
                            roll_rate=lambda t: 0.3 if 10.0 <= t < 12.0 else 0.0)
    gated = [e for e in outs if e.method == "gated"]
    assert 8 <= est.diagnostics.gated <= 11 and gated and all(e.status == "predicted" for e in gated)
    assert outs[-1].status == "optimal"
    assert np.linalg.norm(outs[-1].wind_ned[:2] - (5.0, 0.0)) < 0.02


# -- in flight ---------------------------------------------------------------------------------

def test_wind_rms_after_20s_mhe_and_kf_side_by_side():
    rows, failures = [], []
    for speed, frm, seed in CASES:
        f = flight(speed, frm)
        res = {}
        for kind in ("mhe", "kf"):
            track = feed(f, WindEstimator(estimator=kind))
            res[kind] = track.horizontal_rms(20.0)
            est = [e for e in track.estimates if e.status != "waiting"]
            assert all(np.all(np.isfinite(e.wind_ned)) and np.all(np.isfinite(e.cov_ned))
                       for e in est)
            if kind == "mhe":
                assert not any(e.fallback for e in est)
        lm = LinearModel.load(SHIPPED_MODEL)
        for kind in ("mhe", "kf"):   # the thesis variant, reported (its turns are not linear)
            track = feed(f, WindEstimator(model="thesis", estimator=kind, linear_model=lm))
            assert np.all(np.isfinite(track.est))
            res["thesis " + kind] = track.horizontal_rms(20.0)
        rows.append(f"{speed:4.0f} m/s from {frm:5.0f} deg, seed {seed}   MHE {res['mhe']:.3f}   "
                    f"KF {res['kf']:.3f}   (thesis model: MHE {res['thesis mhe']:.3f}   "
                    f"KF {res['thesis kf']:.3f})")
        if res[WindConfig().estimator] > TARGET_RMS:
            failures.append(rows[-1])
    print("\nhorizontal RMS wind error after 20 s (m/s), default sensors; wind-triangle model "
          "(the default) and the thesis's augmented aircraft model")
    print("\n".join(rows))
    assert not failures, f"above {TARGET_RMS} m/s: {failures}"


def test_estimate_direction_and_speed_converge():
    """Not only small RMS: after the first turn the speed and direction are right at each step."""
    track = feed(flight(10.0, 135.0), WindEstimator())
    sel = track.t >= 35.0
    speed = np.hypot(track.est[sel, 0], track.est[sel, 1])
    assert np.all(np.abs(speed - 10.0) < 0.5)
    err_dir = np.degrees(np.arctan2(track.est[sel, 1], track.est[sel, 0]) -
                         np.arctan2(track.truth[sel, 1], track.truth[sel, 0]))
    assert np.all(np.abs((err_dir + 180) % 360 - 180) < 3.0)


@pytest.mark.parametrize("kind,model", [("mhe", "triangle"), ("kf", "triangle"),
                                        ("mhe", "thesis")])
def test_gps_dropout_predicts_and_widens_then_recovers(kind, model):
    drop = (35.0, 40.0)
    lm = LinearModel.load(SHIPPED_MODEL) if model == "thesis" else None
    track = feed(flight(10.0, 0.0), WindEstimator(estimator=kind, model=model, linear_model=lm),
                 drop=drop)
    assert np.all(np.isfinite(track.est))
    during = [e for e in track.estimates if drop[0] + 0.4 < e.t_s < drop[1] - 0.1]
    assert during and all(e.status == "predicted" for e in during)
    traces = [np.trace(e.cov_ned[:2, :2]) for e in during]
    assert all(b > a for a, b in zip(traces, traces[1:]))       # widening every period
    assert during[-1].dropped >= 22                                # 5 s at 5 Hz, less the edges
    after = [e for e in track.estimates if e.t_s > drop[1] + 2.0 and e.status != "predicted"]
    assert after and np.trace(after[0].cov_ned[:2, :2]) < traces[-1]
    if model == "triangle":
        assert track.horizontal_rms(20.0) <= TARGET_RMS


def test_mhe_constraints_hold_where_the_kf_breaks_them():
    """A 10 m/s wind against a bound of 8 m/s: the MHE's estimate stays in the bound's polygon
    at every step (tolerance 1e-6 m/s), the unconstrained KF's goes beyond it."""
    f = flight(10.0, 0.0)
    bound = polygon_bound(8.0)
    mhe = feed(f, WindEstimator(max_wind_mps=8.0))
    kf = feed(f, WindEstimator(estimator="kf", max_wind_mps=8.0))
    steps = [e for e in mhe.estimates if e.status not in ("waiting", "predicted")]
    assert steps and not any(e.fallback for e in steps)
    assert bound.violation(np.array([e.wind_ned[:2] for e in steps])) <= 1e-6
    assert bound.violation(kf.est[kf.t >= 20.0, :2]) > 1.0
    assert any(e.method in ("active-set", "piqp") for e in steps)


def test_body_wind_is_the_ned_wind_rotated():
    est = WindEstimator()
    track = feed(flight(6.0, 270.0), est)
    w = est.estimate.wind_ned
    body = est.wind_body(0.2, 0.1, 1.0)
    assert np.allclose(euler_to_dcm(0.2, 0.1, 1.0) @ body, w, atol=1e-12)
    assert np.linalg.norm(body) == pytest.approx(np.linalg.norm(w))
    assert track.estimates[-1].steps > 0


@pytest.mark.parametrize("kind", ["mhe", "kf"])
def test_thesis_model_on_the_straight_leg(kind):
    """The thesis variant (linear aircraft model + body-axis wind walks, airspeed the only
    air-relative output) is right near its trim: on the straight leg 35-45 s, RMS <= 0.35 m/s;
    its MHE keeps |wind_w| within the bound (3 m/s) at every step, without fallbacks."""
    f = flight(10.0, 0.0)
    est = WindEstimator(model="thesis", estimator=kind,
                        linear_model=LinearModel.load(SHIPPED_MODEL))
    track = feed(f, est)
    sel = (track.t > 35.0) & (track.t < 45.0)
    err = track.est[sel, :2] - track.truth[sel, :2]
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) <= 0.35
    steps = [e for e in track.estimates if e.steps and e.status != "predicted"]
    assert not any(e.fallback for e in steps)
    if kind == "mhe":
        assert max(abs(e.state[-1]) for e in steps) <= 3.0 + 1e-6


def test_thesis_model_needs_the_linear_model():
    with pytest.raises(ValueError, match="linear_model"):
        WindEstimator(model="thesis")
