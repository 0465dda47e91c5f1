"""The explicit-MPC autopilot in moderate turbulence: ``mpflight fly --scenario missions/windy.toml``
(10 m/s westerly, MIL-F-8785C moderate Dryden turbulence, two gusts, 3 % airspeed scale error).

Thresholds against the code before this change (same seeds, docs/autopilot.md "Turbulence"):

| seed 7 (the file's) | before | after | bound |
|---|---|---|---|
| fallback share | 45.7 % | 0.4 % | < 3 % |
| cross-track RMS / max, m | 5.68 / 44.7 | 2.47 / 12.0 | < 3.5 / < 20 |
| pitch samples beyond 20 deg | 311 | 6 | < 50 |
| MPC u_a, w_a, v_a minus truth, RMS m/s | 2.35, 3.20, 2.53 | 0.45, 0.24, 0.64 | < 0.7, 0.5, 1.0 |
| altitude RMS, m | 8.0 | 15.9 | < 25 (a sanity bound: seed 7 is the updraft-heavy one) |

Seed 7's air rises at 1.7 m/s on average, faster than the aircraft sinks at idle: the energy
must go into height or speed; the old law held the height better there by diving to 35-40 m/s
on states that were wrong by the gusts. On seeds 2 and 3 (``slow``) the altitude RMS went from
68.0 and 47.5 m to 8.5 and 8.0 m.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.flight.autopilot import LAT_INPUTS, LON_INPUTS, Autopilot, Setpoint
from tests.fly_helpers import ROOT, air_state_errors, fly

WINDY = ROOT / "missions" / "windy.toml"


def _check_windy(run, fallback_share: float, xt_rms: float, xt_max: float, alt_rms: float) -> dict:
    s = run.summary
    assert s is not None, run.stderr[-3000:]
    print(f"\nwindy: fallbacks {s['mpc_fallbacks']}/{s['mpc_steps']}, cross-track RMS "
          f"{s['cross_track_rms_m']:.2f} max {s['cross_track_max_m']:.2f} m, altitude RMS "
          f"{s['altitude_rms_m']:.2f} m, airspeed RMS {s['airspeed_rms_mps']:.2f} m/s, "
          f"{s['sim_seconds']:.0f} s, violations {s['constraint_violations']}")
    assert run.returncode == 0, run.stderr[-3000:]
    assert s["completed"] is True
    assert s["waypoints_reached"] == s["waypoints_total"] == 7
    assert s["mpc_infeasible"] == 0
    assert s["constraint_violations"]["actuators"] == 0
    assert s["mpc_fallbacks"] < fallback_share * s["mpc_steps"]
    assert s["cross_track_rms_m"] < xt_rms
    assert s["cross_track_max_m"] < xt_max
    assert s["altitude_rms_m"] < alt_rms
    return s


def air_state_rms(log: Path, skip_s: float = 5.0) -> tuple[float, float, float]:
    """RMS (m/s) of the MPCs' air-relative u_a, w_a and v_a minus the truth's
    (:func:`tests.fly_helpers.air_state_errors`) after ``skip_s`` seconds."""
    e, _ = air_state_errors(log, skip_s)
    assert len(e) > 1000
    return tuple(float(np.sqrt(np.mean(e[:, k] ** 2))) for k in range(3))


@pytest.fixture(scope="module")
def windy(tmp_path_factory):
    """The file's seed 7, flown once for the tests below."""
    return fly(tmp_path_factory.mktemp("windy"), "windy", "--scenario", str(WINDY))


def test_windy_scenario_is_flown_by_the_explicit_law(windy):
    """The file's seed 7: completed, < 3 % of the MPC steps on the online twin (was 45.7 %), the
    MPCs' air-relative states within 0.7/0.5/1.0 m/s RMS of the truth (were 2.35/3.20/2.53)."""
    run = windy
    s = _check_windy(run, fallback_share=0.03, xt_rms=3.5, xt_max=20.0, alt_rms=25.0)
    assert s["constraint_violations"]["pitch"] < 50
    u_err, w_err, v_err = air_state_rms(run.log)
    print(f"air-relative state error RMS: u_a {u_err:.2f}, w_a {w_err:.2f}, v_a {v_err:.2f} m/s")
    assert u_err < 0.7 and w_err < 0.5 and v_err < 1.0


def _winds(log: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(log times ns, (n, 3) winds NED m/s) of a wind topic."""
    from companion.logread import open_log
    rows = list(open_log(log).json_messages(topic))
    return (np.array([t for t, _ in rows]),
            np.array([[np.nan if x is None else x for x in m["wind_ned_mps"]] for _, m in rows]))


def _horizontal_rms(t_est, est, t_truth, truth) -> float:
    """Horizontal RMS of each estimate minus the latest truth sample at or before it."""
    i = np.searchsorted(t_truth, t_est, side="right") - 1
    d = est[:, :2] - truth[i, :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def test_truth_mean_wind_is_the_steady_wind_plus_the_gusts_in_the_frame(windy):
    """The bridge's DEBUG_VECT ``WIND_MEAN`` (component 201) in the flight log, every one: the
    steady wind plus the file's two gusts as the bridge set them on JSBSim for the step into
    that frame (at t - 1/120 s, the same one-frame hold as the total wind: sim_bridge/frames.py),
    to float32 rounding (1e-5 m/s); it goes with every WIND_COV (same frames) and is logged on
    /truth/wind_mean; WIND_COV minus it is the turbulence (> 1 m/s RMS horizontally here)."""
    from companion.logread import open_log
    from contract.wind import wind_from
    from sim_bridge.frames import frame_time_us
    from sim_bridge.scenario import load_scenario

    sc = load_scenario(WINDY)
    fs = sc.physics_rate_hz
    reader = open_log(windy.log)
    mean = [m for _, m in reader.json_messages("/mavlink/in/DEBUG_VECT") if m["name"] == "WIND_MEAN"]
    total = list(reader.json_messages("/mavlink/in/WIND_COV"))
    assert {m["_compid"] for m in mean} == {201}
    assert [m["time_usec"] for m in mean] == [m["time_usec"] for _, m in total]
    assert len(mean) > 10 * 250, "10 Hz over the flight"
    steady = wind_from(sc.wind.speed_mps, sc.wind.from_deg)
    got = np.array([[m["x"], m["y"], m["z"]] for m in mean])
    want = []
    for m in mean:
        k = round(m["time_usec"] * fs / 1e6)
        assert frame_time_us(k, fs) == m["time_usec"]
        t_set = max(k - 1, 0) / fs          # frame 0 starts in the trimmed steady wind
        want.append(steady + sum((np.array(g.velocity(t_set)) for g in sc.wind.gusts), np.zeros(3)))
    want = np.array(want)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-5)
    assert np.min(want[:, 0]) < -3.9 and np.min(want[:, 2]) < -1.9, "both gusts are in it"
    _, logged = _winds(windy.log, "/truth/wind_mean")
    np.testing.assert_array_equal(logged, got)
    turb = np.array([[m["wind_x"], m["wind_y"]] for _, m in total]) - got[:, :2]
    assert math.sqrt(np.mean(np.sum(turb * turb, axis=1))) > 1.0


def test_wind_errors_against_the_mean_and_the_total_wind_in_turbulence(windy):
    """``wind_rms_error_mps`` (against /truth/wind, the total) and ``wind_rms_error_mean_mps``
    (against /truth/wind_mean) equal their computation from the log's topics (rel 1e-9), and differ
    here (turbulence). What the estimator follows is neither: measured on seeds 7 / 2 / 3,

    | reference | 7 | 2 | 3 |
    |---|---|---|---|
    | mean wind (steady + gusts) | 2.37 | 3.43 | 3.21 |
    | total wind | 3.20 | 2.79 | 3.36 |
    | total wind, first-order low-pass tau = 20 s | 0.86 | 0.84 | 0.67 |

    JSBSim's Dryden turbulence at 1000 m has a scale length of 1750 ft, about 23 s at 23 m/s:
    much of its energy is slower than the estimator, which follows it (seed 2's turbulence
    averages 2.6 m/s east over the flight), so against the mean wind that is error. Bounds: the
    low-passed figure (the summary's ``wind_rms_error_slow_mps``) < 1.2 m/s (40 % over the
    worst seed), well below both others (< 0.5 of each); the mean-wind figure < 3.0 m/s on
    seed 7 (2.37: a regression bound only)."""
    from scipy.signal import lfilter

    from companion.logread import open_log

    s = windy.summary
    t0 = next(iter(open_log(windy.log).json_messages("/guidance/setpoint")))[0] + 20_000_000_000
    t_est, est = _winds(windy.log, "/estimator/wind")
    keep = (t_est >= t0) & ~np.isnan(est[:, 0])
    t_est, est = t_est[keep], est[keep]
    t_mean, mean = _winds(windy.log, "/truth/wind_mean")
    t_total, total = _winds(windy.log, "/truth/wind")
    e_mean = _horizontal_rms(t_est, est, t_mean, mean)
    e_total = _horizontal_rms(t_est, est, t_total, total)
    assert s["wind_rms_error_mps"] == pytest.approx(e_total, rel=1e-9)
    assert s["wind_rms_error_mean_mps"] == pytest.approx(e_mean, rel=1e-9)
    assert abs(e_mean - e_total) > 0.1
    dt = float(np.median(np.diff(t_total))) * 1e-9      # 0.1 s: WIND_COV at 10 Hz
    a = dt / (20.0 + dt)
    low = lfilter([a], [1.0, a - 1.0], total - total[0], axis=0) + total[0]
    e_low = _horizontal_rms(t_est, est, t_total, low)
    # the summary's key is this figure (its low-pass takes each sample's own dt)
    assert s["wind_rms_error_slow_mps"] == pytest.approx(e_low, rel=1e-6)
    print(f"\nwindy wind RMS error: against the mean wind {e_mean:.2f}, the total {e_total:.2f}, "
          f"the total low-passed at 20 s {e_low:.2f} m/s")
    assert e_low < 1.2 and e_low < 0.5 * e_mean and e_low < 0.5 * e_total
    assert e_mean < 3.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_windy_scenario_other_seeds(tmp_path, seed):
    """Seeds 2 and 3: altitude RMS < 15 m (was 68.0 and 47.5), cross-track max < 15 m (was 56.5
    and 20.8), fallbacks < 3 % (were 38.6 and 35.5 %)."""
    run = fly(tmp_path, "windy", "--scenario", str(WINDY), "--seed", str(seed))
    _check_windy(run, fallback_share=0.03, xt_rms=3.0, xt_max=15.0, alt_rms=15.0)


# -- the pieces, without a flight --------------------------------------------------------------

@pytest.fixture(scope="module")
def autopilot():
    return Autopilot.load()


def _lon_theta(ap: Autopilot, airspeed: float, altitude_error: float) -> list[float]:
    """The longitudinal parameter for a wings-level state at trim attitude flying ``airspeed``
    (air data from the pitot, the trim specific force) ``altitude_error`` m above the setpoint."""
    t = ap.model.trim
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0 + altitude_error, t["v"], 0.0, 0.0, 0.0, 0.0]
    accel = (0.0, 0.0, ap._air.trim_specific_force[1] * (airspeed / t["airspeed"]) ** 2)
    air = ap._air_velocity(x, airspeed, accel)
    return ap._mpc_states(x, Setpoint(23.0, 1000.0), [0.0, 0.0, 0.0], air)[0]


def test_altitude_error_is_clamped_and_yields_beyond_the_airspeed_band(autopilot):
    """e_h is clamped inside the explicit box (an altitude capture, not the twin's unbounded
    climb); beyond the band (3 m/s below, 9 m/s above the setpoint) the reference yields the
    airspeed's energy, (V^2 - V_band^2) / 2g, so the law climbs rather than dive faster."""
    ap = autopilot
    box = ap.config.lon_box[4]
    below, above = ap.config.energy_band
    assert _lon_theta(ap, 23.0, -40.0)[4] == pytest.approx(-0.98 * box)
    assert _lon_theta(ap, 23.0, 3.0)[4] == pytest.approx(3.0, abs=1e-9)
    assert _lon_theta(ap, 23.0 + above - 0.5, 3.0)[4] == pytest.approx(3.0, abs=1e-9)
    fast = 23.0 + above + 1.0
    want = 3.0 - (fast ** 2 - (23.0 + above) ** 2) / (2 * 9.80665)
    assert _lon_theta(ap, fast, 3.0)[4] == pytest.approx(want, abs=1e-6)
    # far above the band the airspeed wins however high the aircraft is
    assert _lon_theta(ap, 38.0, 40.0)[4] < 0.0
    slow = 23.0 - below - 1.0
    want = -3.0 + ((23.0 - below) ** 2 - slow ** 2) / (2 * 9.80665)
    assert _lon_theta(ap, slow, -3.0)[4] == pytest.approx(want, abs=1e-6)


def test_air_data_gives_the_pitot_speed_and_the_flow_angles(autopilot):
    """At the trim specific force the air data return the trim flow angles at the pitot's
    speed (the dynamic pressure scaling), and a normal force 1 m/s^2 beyond trim at 23 m/s is
    the model's alpha change, 1 / F_z,w = 1 / 2.96 m/s of w_a."""
    ap = autopilot
    t = ap.model.trim
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    fy0, fz0 = ap._air.trim_specific_force
    for speed in (18.0, 23.0, 35.0):
        fz = fz0 * (speed / 23.0) ** 2        # the trim lift at that dynamic pressure
        du, dv, dw = ap._air.velocity(speed, (0.0, 0.0, fz), x, [0.0] * 4)
        u, v, w = t["u"] + du, t["v"] + dv, t["w"] + dw
        assert math.sqrt(u * u + v * v + w * w) == pytest.approx(speed, abs=1e-9)
        assert math.atan2(w, u) == pytest.approx(t["alpha"], abs=2e-3)
    _, _, dw = ap._air.velocity(23.0, (0.0, 0.0, fz0 - 1.0), x, [0.0] * 4)
    zw = ap.model.A[1, 1]
    assert dw == pytest.approx(-1.0 / zw, rel=0.02)
    assert ap._air.velocity(float("nan"), (0.0, 0.0, fz0), x, [0.0] * 4) is None
    assert ap._air.velocity(3.0, (0.0, 0.0, fz0), x, [0.0] * 4) is None


def _trim_flow(ap: Autopilot, speed: float) -> list[float]:
    """The air data's answer for the trim flow angles at ``speed`` m/s: the trim body velocity
    scaled to that speed, as deviations from trim."""
    t = ap.model.trim
    scale = speed / math.sqrt(t["u"] ** 2 + t["v"] ** 2 + t["w"] ** 2)
    return [t[n] * (scale - 1.0) for n in ("u", "v", "w")]


def test_air_data_side_force_rates_and_inputs_have_the_model_signs(autopilot):
    """Cases a wrong sign or scaling fails: a side force 1 m/s^2 beyond trim is the model's
    sideslip change 1 / F_y,v (F_y,v = -0.46 1/s: a positive force is a negative v_a); a pitch
    rate's damping force scales with V q (q_bar * q / V), so the normal force it makes at 18 and
    35 m/s reads as the trim flow angles there; an elevator deflection's direct force is taken
    out, not added."""
    ap = autopilot
    m, t = ap.model, ap.model.trim
    states, inputs = list(m.states), list(m.inputs)
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    fy0, fz0 = ap._air.trim_specific_force
    y_v = m.A[states.index("v"), states.index("v")]
    for side in (1.0, -1.0):
        du, dv, dw = ap._air.velocity(23.0, (0.0, fy0 + side, fz0), x, [0.0] * 4)
        assert dv == pytest.approx(side / y_v, rel=0.02)
        u, v, w = t["u"] + du, t["v"] + dv, t["w"] + dw
        assert math.sqrt(u * u + v * v + w * w) == pytest.approx(23.0, abs=1e-9)
        assert math.atan2(w, u) == pytest.approx(math.atan2(t["w"], t["u"]), abs=1e-4)
    # the pitch rate's side and normal forces at trim: A's v,q and w,q entries, the latter
    # less the kinematic q u term
    y_q = m.A[states.index("v"), states.index("q")]
    z_q = m.A[states.index("w"), states.index("q")] - t["u"]
    v0 = math.sqrt(t["u"] ** 2 + t["v"] ** 2 + t["w"] ** 2)
    q = 0.5
    for speed in (18.0, 35.0):
        k = v0 / speed
        fy, fz = (fy0 + y_q * q * k) / k ** 2, (fz0 + z_q * q * k) / k ** 2
        xq = list(x)
        xq[states.index("q")] = q
        got = ap._air.velocity(speed, (0.0, fy, fz), xq, [0.0] * 4)
        assert got == pytest.approx(_trim_flow(ap, speed), abs=1e-9)
    d_e = 0.1
    fy = fy0 + m.B[states.index("v"), inputs.index("delta_e")] * d_e
    fz = fz0 + m.B[states.index("w"), inputs.index("delta_e")] * d_e
    got = ap._air.velocity(v0, (0.0, fy, fz), x, [d_e, 0.0, 0.0, 0.0])
    assert got == pytest.approx(_trim_flow(ap, v0), abs=1e-9)


def test_air_data_inputs_are_the_axes_last_inputs_in_their_order(autopilot):
    """The autopilot hands AirData the lon then lat axes' last input deviations (LON_INPUTS +
    LAT_INPUTS), the order AirData was built for: with each of the four inputs' direct forces
    in the specific force, the trim flow angles come back."""
    ap = autopilot
    m, t = ap.model, ap.model.trim
    states, inputs = list(m.states), list(m.inputs)
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    du = {"delta_e": 0.05, "delta_t": -0.1, "delta_a": 0.03, "delta_r": -0.04}
    fy0, fz0 = ap._air.trim_specific_force
    fy = fy0 + sum(m.B[states.index("v"), inputs.index(n)] * d for n, d in du.items())
    fz = fz0 + sum(m.B[states.index("w"), inputs.index(n)] * d for n, d in du.items())
    v0 = math.sqrt(t["u"] ** 2 + t["v"] ** 2 + t["w"] ** 2)
    ap.lon._last = [du[n] for n in LON_INPUTS]
    ap.lat._last = [du[n] for n in LAT_INPUTS]
    try:
        got = ap._air_velocity(x, v0, (0.0, fy, fz))
    finally:
        ap.reset()
    assert got == pytest.approx(_trim_flow(ap, v0), abs=1e-9)


def test_no_air_data_without_the_wind(autopilot):
    """``use_wind`` off: the MPC knows no wind, air data included (the issue 9 comparison)."""
    from dataclasses import replace
    off = Autopilot(autopilot.model, replace(autopilot.config, use_wind=False), autopilot.lon,
                    autopilot.lat, autopilot.info)
    t = autopilot.model.trim
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    assert off._air_velocity(x, 23.0, (0.0, 0.0, -9.7)) is None
    assert autopilot._air_velocity(x, 23.0, (0.0, 0.0, -9.7)) is not None


def test_no_wind_estimate_with_air_data_is_a_calm_climb_rate_feed_forward(autopilot):
    """Without a wind estimate (the estimator waiting, or a non-finite one dropped) the air data
    give the air-relative velocity and the wind is calm: the climb-rate feed-forward s is the
    setpoint's alone, however far the ground speed is from the pitot's (not the pitot-only
    along-body wind u - V cos(alpha_trim), which gave s = sin(theta) 10 m/s = 2.08 m/s here)."""
    ap = autopilot
    t = ap.model.trim
    x = [t["u"] + 10.0, t["w"], 0.0, t["theta"] + 0.1, 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    accel = (0.0, *ap._air.trim_specific_force)
    try:
        _, records = ap.control(x, Setpoint(23.0, 1000.0, climb_rate=0.5), None, 23.0, accel)
    finally:
        ap.reset()
    assert records[0]["controller"] == "mpc_lon"
    assert records[0]["x"][7] == pytest.approx(-0.5, abs=1e-12)
