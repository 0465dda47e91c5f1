"""The aircraft's climb envelope that bounds guidance's climb and sink rates (issue 6, item 4:
"altitude changes smoothed into a flyable climb or descent").

``mpflight linearize`` writes, beside the linear model, the steady climb rates at constant
airspeed at idle and at full throttle (``meta["climb_performance"]``, from JSBSim trims at fixed
throttle: ``sim_bridge.trim.steady_climb``). Checked here: the shipped file holds what the trims
give; a JSBSim flight at idle (and at full throttle) holding 23 m/s with the elevator sinks
(climbs) at the recorded rate; the linear model alone could not have said so (its throttle
response, right near trim, is six times too steep at idle); and the calm default flight, whose
descents the record now bounds, no longer gains airspeed on them.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from contract.linear_model import SHIPPED_MODEL, LinearModel
from tests.fly_helpers import ROOT, fly

AIRSPEED = 23.0


@pytest.fixture(scope="module")
def shipped():
    return LinearModel.load(SHIPPED_MODEL)


@pytest.fixture(scope="module")
def fdm_and_trim():
    from sim_bridge.fdm import AerosondeFDM
    from sim_bridge.trim import trim
    fdm = AerosondeFDM()
    return fdm, trim(AIRSPEED, 1000.0, fdm=fdm)


def _recorded(model: LinearModel, airspeed: float) -> tuple[float, float]:
    rec = model.climb_performance()
    i = rec["airspeed"].index(airspeed)
    return rec["idle_climb_rate"][i], rec["full_throttle_climb_rate"][i]


def test_shipped_record_is_what_the_trims_give(shipped):
    """The shipped record equals a fresh ``climb_performance`` at three of its airspeeds
    (to 1e-9 m/s: the same deterministic trims), and holds 22..35 m/s (below 22 the elevator
    cannot hold the full-throttle trim)."""
    from sim_bridge.fdm import AerosondeFDM
    from sim_bridge.trim import climb_performance
    rec = shipped.climb_performance()
    assert rec["airspeed"][0] == 22.0 and rec["airspeed"][-1] == 35.0
    fresh = climb_performance(1000.0, AerosondeFDM(), airspeeds=(22.0, 23.0, 30.0))
    for k, v in enumerate(fresh["airspeed"]):
        i = rec["airspeed"].index(v)
        for key in ("idle_climb_rate", "full_throttle_climb_rate"):
            assert abs(fresh[key][k] - rec[key][i]) < 1e-9, (v, key)


def test_a_bad_or_missing_record(shipped):
    """No record: no envelope (guidance keeps its fixed limits); a malformed one is refused
    naming ``meta.climb_performance``."""
    from companion.flight.guidance import ClimbEnvelope
    from contract.linear_model import LinearModelError
    bare = copy.copy(shipped)
    bare.meta = {}
    assert bare.climb_performance() is None and ClimbEnvelope.from_model(bare) is None
    rec = shipped.climb_performance()
    for bad in ({**rec, "airspeed": rec["airspeed"][::-1]},
                {**rec, "idle_climb_rate": rec["idle_climb_rate"][:-1]},
                {k: v for k, v in rec.items() if k != "full_throttle_climb_rate"},
                {**rec, "idle_climb_rate": [math.nan] * len(rec["airspeed"])},
                {k: v for k, v in rec.items() if k != "altitude"}, {**rec, "altitude": math.inf}):
        bare.meta = {"climb_performance": bad}
        with pytest.raises(LinearModelError, match="meta.climb_performance"):
            bare.climb_performance()


def _fly_at_throttle(fdm, tp, throttle: float, seconds: float = 120.0):
    """Fly JSBSim from the level trim with the throttle fixed, the elevator holding the trim
    airspeed (pitch command from a PI law on the airspeed error, pitch and pitch-rate
    feedback), the ailerons the wings level. Returns (times s, climb rates m/s, airspeeds m/s,
    altitudes m), one sample per frame."""
    from sim_bridge.trim import start_trimmed
    start_trimmed(fdm, tp, 0.0, 0.0)
    ail0, elev0, rud0, _ = tp.controls
    integral, out = 0.0, []
    for k in range(int(seconds / fdm.dt)):
        s = fdm.state()
        err = s.airspeed - tp.airspeed
        integral += err * fdm.dt
        pitch_cmd = tp.theta + 0.1 * err + 0.03 * integral
        elev = elev0 + 2.0 * (s.theta - pitch_cmd) + 0.5 * s.q
        ail = ail0 - 1.0 * s.phi - 0.2 * s.p
        fdm.set_controls([ail, elev, rud0, throttle])
        fdm.step()
        out.append((k * fdm.dt, -s.vd, s.airspeed, s.alt_m))
    return np.array(out).T


@pytest.mark.parametrize("throttle", [0.0, 1.0])
def test_jsbsim_flies_the_recorded_climb_rate_at_the_trim_airspeed(shipped, fdm_and_trim, throttle):
    """From the level trim at 23 m/s, 1000 m, throttle cut to idle (or opened fully) and the
    airspeed held with the elevator: over the last 40 s of 120 s the airspeed stays within
    0.05 m/s of 23, and the mean climb rate is within 0.02 m/s of ``steady_climb`` at the
    window's mean altitude (measured: idle -1.599 against -1.606 at 841 m; full +3.017 against
    +3.030 at 1305 m) and within 5 % of the 1000 m record (-1.597, +3.140: the thinner air
    above costs the motor 1.7 % of its climb per 100 m, the glide 0.3 %)."""
    from sim_bridge.trim import steady_climb, trim
    fdm, tp = fdm_and_trim
    t, climb, va, alt = _fly_at_throttle(fdm, tp, throttle)
    late = t >= 80.0
    idle, full = _recorded(shipped, AIRSPEED)
    recorded = full if throttle else idle
    mean_alt = float(alt[late].mean())
    there, ok = steady_climb(AIRSPEED, throttle, trim(AIRSPEED, mean_alt, fdm=fdm), fdm)
    flown = float(climb[late].mean())
    print(f"\nthrottle {throttle:g}: JSBSim flies {flown:+.3f} m/s at {mean_alt:.0f} m "
          f"(steady trim there {there:+.3f}; record at 1000 m {recorded:+.3f}), airspeed "
          f"within {np.abs(va[late] - AIRSPEED).max():.3f} m/s of 23")
    assert ok
    assert np.abs(va[late] - AIRSPEED).max() < 0.05
    assert abs(flown - there) < 0.02
    assert abs(flown - recorded) < 0.05 * abs(recorded)


def test_the_linear_model_alone_cannot_say_the_idle_sink(shipped):
    """Why the record: the linear model's steady climb rate per unit throttle at constant
    airspeed (12.0 m/s; the u, w, q rows at rest, the airspeed deviation zero, the elevator
    free) extrapolated from the trim throttle 0.775 to idle predicts a 9.3 m/s sink, six times
    the 1.60 m/s JSBSim flies: the motor's thrust is far from linear in the throttle. To full
    throttle (0.225 away) it predicts 2.70 m/s against 3.14: within 20 %."""
    names, inputs = shipped.states, shipped.inputs
    rows = [names.index(s) for s in ("u", "w", "q")]
    cols = [names.index(s) for s in ("u", "w", "theta")]
    ie, it, ih = inputs.index("delta_e"), inputs.index("delta_t"), names.index("h")
    trim = shipped.trim
    M = np.zeros((4, 4))
    M[:3, :3] = shipped.A[np.ix_(rows, cols)]
    M[:3, 3] = shipped.B[rows, ie]
    M[3, :2] = trim["u"] / trim["airspeed"], trim["w"] / trim["airspeed"]
    z = np.linalg.solve(M, np.r_[-shipped.B[rows, it], 0.0])
    per_throttle = shipped.A[ih, cols] @ z[:3] + shipped.B[ih, it]
    idle, full = _recorded(shipped, AIRSPEED)
    linear_idle = -per_throttle * trim["delta_t"]
    linear_full = per_throttle * (1.0 - trim["delta_t"])
    print(f"\nlinear model: {per_throttle:.2f} m/s per unit throttle; idle {linear_idle:+.2f} "
          f"(JSBSim {idle:+.2f}), full {linear_full:+.2f} (JSBSim {full:+.2f}) m/s")
    assert linear_idle < 3.0 * idle
    assert abs(linear_full - full) < 0.2 * full


def test_calm_default_flight_holds_its_airspeed_on_the_descents(calm_flight):
    """The calm default mission (``mpflight fly``, seed 1; tests/conftest.py): with the sink
    rate held to 0.9 x the idle glide's (1.44 m/s at 23 m/s) instead of 2.5 m/s, the airspeed
    RMS is under 0.2 m/s (measured 0.027; 0.93 before, nearly all of it the two steep
    descents at idle, gaining up to 3.2 m/s), the altitude RMS (against the guidance's
    reference) within its bound of 0.42 m (0.30; 0.40 before), the mission completed."""
    s = calm_flight.summary
    assert s is not None and calm_flight.returncode == 0, calm_flight.stderr[-3000:]
    print(f"\ncalm: airspeed RMS {s['airspeed_rms_mps']:.3f} m/s, altitude RMS "
          f"{s['altitude_rms_m']:.3f} m, {s['sim_seconds']:.1f} s")
    assert s["completed"] is True and s["waypoints_reached"] == s["waypoints_total"]
    assert s["airspeed_rms_mps"] < 0.2
    assert s["altitude_rms_m"] <= 0.42


def test_the_airspeed_floor_is_the_slowest_airspeed_the_aircraft_holds(shipped):
    """The default airspeed floor (``SpeedConfig``, the parameter AIRSPEED_MIN) is the slowest
    airspeed of the shipped climb record, 22 m/s, where JSBSim's level trim still leaves the
    elevator a margin (measured -0.78 / -0.82 of full up at 1000 / 1305 m); at 20 m/s it does not
    trim at all (the elevator at full up, residual 0.3 / 0.46 m/s^2). The floor was 18 m/s: the
    shipped jump_speed mission's 20 m/s sank the aircraft by 270 m."""
    from companion.flight.planner import SpeedConfig
    from companion.link.params import default_params
    from sim_bridge.fdm import AerosondeFDM
    from sim_bridge.trim import trim
    floor = SpeedConfig().min_airspeed
    assert floor == shipped.climb_performance()["airspeed"][0] == 22.0
    assert SpeedConfig().floor_altitude == shipped.climb_performance()["altitude"] == 1000.0
    assert next(p for p in default_params() if p.name == "AIRSPEED_MIN").default == floor
    fdm = AerosondeFDM()
    for altitude in (1000.0, 1305.0):
        held, slow = trim(floor, altitude, fdm=fdm), trim(20.0, altitude, fdm=fdm)
        assert held.converged and held.controls[1] > -0.9, (altitude, held.controls)
        assert not slow.converged and slow.controls[1] <= -0.999, (altitude, slow.controls)
    # the floor elsewhere keeps the dynamic pressure, and with it the elevator the trim needs
    # (measured -0.7755 / -0.7752 / -0.7737 of full at 150 / 1000 / 3000 m)
    envelope = SpeedConfig()
    elevators = [trim(envelope.floor(h), h, fdm=fdm).controls[1] for h in (150.0, 1000.0, 3000.0)]
    assert max(elevators) - min(elevators) < 0.01, elevators


def test_a_mission_at_the_floor_holds_its_altitude(tmp_path):
    """The shipped jump_speed mission (22 m/s, then 25 m/s over ground, which in 8 m/s of wind
    asks for 17 m/s of airspeed downwind: the floor binds) flown by ``mpflight fly`` in lockstep:
    completed, every item reached, no infeasible step, altitude within 5 m of the guidance's
    reference at every sample (measured 2.7 m max, 0.46 m RMS; with the old 18 m/s floor 11.2 m,
    and with the mission's old 20 m/s 432 m)."""
    run = fly(tmp_path, "floor", "--wind", "8@300", "--seed", "6",
              mission=ROOT / "missions" / "jump_speed.waypoints")
    s = run.summary
    assert s is not None and run.returncode == 0, run.stderr[-3000:]
    print(f"\njump_speed, 8@300: altitude RMS {s['altitude_rms_m']:.3f} m, max "
          f"{s['altitude_max_m']:.2f} m, airspeed RMS {s['airspeed_rms_mps']:.3f} m/s, "
          f"{s['mpc_fallbacks']} fallbacks of {s['mpc_steps']}")
    assert s["completed"] is True and s["waypoints_reached"] == s["waypoints_total"]
    assert s["mpc_infeasible"] == 0
    assert s["altitude_max_m"] <= 5.0 and s["altitude_rms_m"] <= 1.0
    # the upwind groundspeed legs ask for up to 30 m/s: inside the explicit law's box since it
    # covers AIRSPEED_MAX (0 fallbacks measured; 690 of 10038 steps with the old box)
    assert s["mpc_fallbacks"] <= 0.01 * s["mpc_steps"]


def test_the_floor_keeps_its_dynamic_pressure_at_altitude(tmp_path):
    """The default mission lifted by 2000 m (2950-3100 m AMSL), calm, seed 3: guidance flies the
    cruise at the floor's 24.3 m/s there (22 m/s at 1000 m, the same dynamic pressure), where
    JSBSim's trim still leaves the elevator a margin (23 m/s needs 0.96 of full up at 3000 m,
    25 m/s 0.69). Altitude RMS within 1.5 m (measured 0.6; 49 m with the floor a fixed 22 m/s,
    flown at the cruise's 23), every item reached."""
    from companion.flight.planner import SpeedConfig
    lines = (ROOT / "missions" / "default.waypoints").read_text().splitlines()
    out = lines[:1]
    for line in lines[1:]:
        c = line.split("\t")
        if c[2] == "3":                                   # relative to home: lift by 2000 m
            c[10] = f"{float(c[10]) + 2000.0:.8f}"
        out.append("\t".join(c))
    mission = tmp_path / "high.waypoints"
    mission.write_text("\n".join(out) + "\n")
    assert 24.2 < SpeedConfig().floor(3000.0) < 24.4
    run = fly(tmp_path, "high", "--seed", "3", mission=mission)
    s = run.summary
    assert s is not None and run.returncode == 0, run.stderr[-3000:]
    print(f"\n2950-3100 m: altitude RMS {s['altitude_rms_m']:.3f} m, max {s['altitude_max_m']:.2f} m, "
          f"airspeed RMS {s['airspeed_rms_mps']:.3f} m/s, {s['mpc_clipped']} clipped")
    assert s["completed"] is True and s["waypoints_reached"] == s["waypoints_total"]
    assert s["mpc_infeasible"] == 0
    assert s["altitude_rms_m"] <= 1.5
    from companion.logread import open_log
    speeds = [(sp["airspeed_mps"], sp["altitude_m"])
              for _, sp in open_log(run.log).json_messages("/guidance/setpoint")]
    # the cruise, lifted to the floor at the reference (taken a step before the one logged)
    assert max(abs(v - SpeedConfig().floor(h)) for v, h in speeds) < 1e-3
    assert min(v for v, _ in speeds) > 24.2
