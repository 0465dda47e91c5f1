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
from sim_bridge.sensors import quat_to_dcm
from tests.fly_helpers import ROOT, fly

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


def air_state_errors(log: Path, skip_s: float = 5.0) -> tuple[float, float, float]:
    """RMS (m/s) of the MPCs' air-relative u_a, w_a (/mpc/output mpc_lon x[0:2]) and v_a
    (mpc_lat x[0]) minus the truth's (body-axis velocity over the air: /truth/state minus
    /truth/wind, deviations from the model's trim), after ``skip_s`` seconds."""
    from companion.logread import open_log
    from contract.linear_model import LinearModel
    from companion.flight.autopilot import DEFAULT_MODEL
    trim = LinearModel.load(DEFAULT_MODEL).trim
    reader = open_log(log)
    truth = list(reader.json_messages("/truth/state"))
    wind = list(reader.json_messages("/truth/wind"))
    t_truth = np.array([t for t, _ in truth])
    t_wind = np.array([t for t, _ in wind])
    errors = []
    lon = None
    for t, rec in reader.json_messages("/mpc/output"):
        if rec["controller"] == "mpc_lon":
            lon = rec
            continue
        if rec["controller"] != "mpc_lat" or lon is None or t < skip_s * 1e9:
            continue
        st = truth[np.searchsorted(t_truth, t, "right") - 1][1]
        w = wind[np.searchsorted(t_wind, t, "right") - 1][1]["wind_ned_mps"]
        u, v, wb = quat_to_dcm(st["q"]).T @ (np.asarray(st["v_ned_mps"]) - np.asarray(w))
        errors.append((lon["x"][0] - (u - trim["u"]), lon["x"][1] - (wb - trim["w"]),
                       rec["x"][0] - (v - trim["v"])))
    e = np.array(errors)
    assert len(e) > 1000
    return tuple(float(np.sqrt(np.mean(e[:, k] ** 2))) for k in range(3))


def test_windy_scenario_is_flown_by_the_explicit_law(tmp_path):
    """The file's seed 7: completed, < 3 % of the MPC steps on the online twin (was 45.7 %), the
    MPCs' air-relative states within 0.7/0.5/1.0 m/s RMS of the truth (were 2.35/3.20/2.53)."""
    run = fly(tmp_path, "windy", "--scenario", str(WINDY))
    s = _check_windy(run, fallback_share=0.03, xt_rms=3.5, xt_max=20.0, alt_rms=25.0)
    assert s["constraint_violations"]["pitch"] < 50
    u_err, w_err, v_err = air_state_errors(run.log)
    print(f"air-relative state error RMS: u_a {u_err:.2f}, w_a {w_err:.2f}, v_a {v_err:.2f} m/s")
    assert u_err < 0.7 and w_err < 0.5 and v_err < 1.0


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
