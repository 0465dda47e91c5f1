"""The explicit-MPC autopilot (issue 6 item 5; issue 8's property line): closed loop in-process
against JSBSim, the explicit law against its piqp twin, random states, the build cache."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.flight.autopilot import (DEFAULT_MODEL, Autopilot, AutopilotConfig, Setpoint,
                                        air_relative_disturbance, cache_key, lateral_mpc,
                                        longitudinal_mpc)
from companion.flight.state import state_from_measurements, wind_to_body
from companion.theory.mpc import OnlineMPC
from companion.theory.mpqp import OnlineQP
from contract.linear_model import LinearModel
from tests.autopilot_cases import small_config

DEG = math.pi / 180


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mpflight-cache")


@pytest.fixture(scope="module")
def autopilot(cache):
    return Autopilot.load(cache=cache, log=open("/dev/null", "w"))


# ----------------------------------------------------------------------------------------------
# closed loop against JSBSim (120 Hz physics, the autopilot at 20 Hz on the true state)
# ----------------------------------------------------------------------------------------------

CLIMB_START, CLIMB_RATE, CLIMB = 1.0, 2.0, 20.0      # s, m/s, m: a 20 m climb ramp
SPEED_STEP_T, TURN_T, END_T = 25.0, 45.0, 75.0       # +2 m/s at 25 s, heading 0 -> 90 deg at 45 s


def scenario(t: float) -> Setpoint:
    """The guidance a mission would give: a ramped climb, an airspeed step, a heading change."""
    climbing = CLIMB_START < t < CLIMB_START + CLIMB / CLIMB_RATE
    h = 1000.0 + float(np.clip((t - CLIMB_START) * CLIMB_RATE, 0.0, CLIMB))
    return Setpoint(airspeed=25.0 if t >= SPEED_STEP_T else 23.0, altitude=h,
                    climb_rate=CLIMB_RATE if climbing else 0.0,
                    heading=math.pi / 2 if t >= TURN_T else 0.0)


#: white 1-sigma noise at the 20 Hz control samples (reference/sensors.md): GPS velocity NED m/s,
#: attitude rad (roll, pitch 0.3 deg, heading 1 deg), gyro 0.005 rad/s/sqrt(Hz) over 10 Hz,
#: baro 0.3 m, pitot 0.04 m/s; plus a constant wind-estimate error NED m/s (an estimator's
#: 0.3 m/s goal, issue 6)
SENSOR_NOISE = {"vel": np.array([0.1, 0.1, 0.2]), "att": np.radians([0.3, 0.3, 1.0]),
                "gyro": 0.005 * math.sqrt(10.0), "alt": 0.3, "airspeed": 0.04,
                "wind_error": np.array([0.2, -0.2, 0.0])}


def measure(st, rng: np.random.Generator | None):
    """(state, wind_body, airspeed) as the companion would measure them; exact if rng is None."""
    vel, att, gyro, alt, wind, V = (st.vel_ned, st.euler, st.omega_body, st.alt_m, st.wind_ned,
                                    st.airspeed)
    if rng is not None:
        n = SENSOR_NOISE
        vel, att = vel + rng.normal(0, n["vel"]), att + rng.normal(0, n["att"])
        gyro, alt = gyro + rng.normal(0, n["gyro"], 3), alt + rng.normal(0, n["alt"])
        wind, V = wind + n["wind_error"], V + rng.normal(0, n["airspeed"])
    return state_from_measurements(vel, att, gyro, alt), wind_to_body(wind, att), V


def fly(ap: Autopilot, wind_ned, end: float = END_T, ref=scenario,
        noise_seed: int | None = None) -> dict[str, np.ndarray]:
    """Fly ``ref`` for ``end`` s; with ``noise_seed`` the measurements are noisy (SENSOR_NOISE)."""
    from sim_bridge.fdm import AerosondeFDM
    from sim_bridge.trim import start_trimmed, trim
    fdm = AerosondeFDM()
    start_trimmed(fdm, trim(23.0, 1000.0, wind_ned=wind_ned, fdm=fdm), 0.0, 0.0)
    ap.reset()
    rng = None if noise_seed is None else np.random.default_rng(noise_seed)
    rows, thetas, frames = [], {"lon": [], "lat": []}, round(ap.dt / fdm.dt)
    for k in range(round(end / ap.dt)):
        st = fdm.state()
        x, wind_body, airspeed = measure(st, rng)
        cmd = ap.step(x, ref(k * ap.dt), wind_body, airspeed)
        fdm.set_controls(cmd.controls)
        for _ in range(frames):
            fdm.step()
        rows.append([k * ap.dt, st.airspeed, st.alt_m, st.alpha, st.beta, *st.euler,
                     *cmd.controls, cmd.lon.infeasible + cmd.lat.infeasible,
                     cmd.lon.fallback + cmd.lat.fallback, cmd.lon.solve_time_s,
                     cmd.lat.solve_time_s])
        thetas["lon"].append(cmd.lon.theta)
        thetas["lat"].append(cmd.lat.theta)
    a = np.array(rows)
    keys = ("t", "V", "h", "alpha", "beta", "phi", "theta", "psi", "c0", "c1", "c2", "c3",
            "infeasible", "fallback", "time_lon", "time_lat")
    return dict(zip(keys, a.T)) | {f"theta_{k}": np.array(v) for k, v in thetas.items()}


def window(log, t0, t1):
    return (log["t"] >= t0) & (log["t"] < t1)


#: NED wind (blowing towards) by meteorological name SPEED@FROM_DEG
WINDS = {"calm": (0.0, 0.0, 0.0), "10@0": (-10.0, 0.0, 0.0), "10@90": (0.0, -10.0, 0.0),
         "10@180": (10.0, 0.0, 0.0), "10@270": (0.0, 10.0, 0.0)}


def step_metrics(log) -> dict[str, float]:
    """The numbers the closed-loop test bounds (and the benchmark prints), SI / deg."""
    climb_end = CLIMB_START + CLIMB / CLIMB_RATE
    h_err, V_err = log["h"] - 1020.0, log["V"] - 25.0
    psi_err = (log["psi"] - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    ramp = window(log, CLIMB_START + 2, climb_end)
    h_ref = 1000.0 + (log["t"][ramp] - CLIMB_START) * CLIMB_RATE
    turn = window(log, TURN_T, END_T)
    return {
        "climb_lag_m": float(np.abs(log["h"][ramp] - h_ref).max()),
        "climb_overshoot_m": float(h_err[window(log, climb_end, SPEED_STEP_T)].max()),
        "h_err_after_8s_m": float(np.abs(h_err[window(log, climb_end + 8, SPEED_STEP_T)]).max()),
        "h_steady_m": float(h_err[window(log, SPEED_STEP_T - 3, SPEED_STEP_T)].mean()),
        "V_overshoot": float(V_err[window(log, SPEED_STEP_T, TURN_T)].max()),
        "V_err_after_8s": float(np.abs(V_err[window(log, SPEED_STEP_T + 8, TURN_T)]).max()),
        "V_steady": float(V_err[window(log, TURN_T - 3, TURN_T)].mean()),
        "psi_overshoot_deg": float(np.degrees(psi_err[turn].max())),
        "psi_err_after_15s_deg": float(np.degrees(np.abs(psi_err[window(log, TURN_T + 15, END_T)]).max())),
        "h_err_turn_m": float(np.abs(h_err[turn]).max()),
        "V_err_turn": float(np.abs(log["V"][turn] - 25.0).max()),
        "alpha_max_deg": float(np.degrees(log["alpha"].max())),
        "beta_max_deg": float(np.degrees(np.abs(log["beta"]).max())),
        "phi_max_deg": float(np.degrees(np.abs(log["phi"]).max())),
        "theta_max_deg": float(np.degrees(log["theta"].max())),
        "fallbacks": float(log["fallback"].sum()),
        "infeasible": float(log["infeasible"].sum()),
    }


@pytest.mark.parametrize("wind", list(WINDS))
def test_closed_loop_climb_speed_step_and_turn(autopilot, wind):
    log = fly(autopilot, WINDS[wind])
    m = step_metrics(log)
    # climb (ramp, 2 m/s): lag under 3 m, overshoot under 2 m, within 1 m from 8 s after the
    # ramp ends, no steady offset
    assert m["climb_lag_m"] < 3.0 and m["climb_overshoot_m"] < 2.0
    assert m["h_err_after_8s_m"] < 1.0 and abs(m["h_steady_m"]) < 0.3
    # airspeed +2 m/s: overshoot under 0.8 m/s, within 0.3 m/s after 8 s, steady error < 0.05
    assert m["V_overshoot"] < 0.8 and m["V_err_after_8s"] < 0.3 and abs(m["V_steady"]) < 0.05
    # heading 90 deg: overshoot under 3 deg, within 1.5 deg after 15 s; altitude within 3 m and
    # airspeed within 0.5 m/s through the turn
    assert m["psi_overshoot_deg"] < 3.0 and m["psi_err_after_15s_deg"] < 1.5
    assert m["h_err_turn_m"] < 3.0 and m["V_err_turn"] < 0.5
    # envelope and actuators
    cfg = autopilot.config
    assert log["alpha"].min() > cfg.alpha_min and log["alpha"].max() < cfg.alpha_max
    assert np.abs(log["phi"]).max() < cfg.bank_limit + 2 * DEG
    assert np.abs(log["beta"]).max() < cfg.beta_max
    assert cfg.pitch_min < log["theta"].min() and log["theta"].max() < cfg.pitch_max
    assert log["infeasible"].sum() == 0
    controls = np.column_stack([log[f"c{i}"] for i in range(4)])
    assert np.all(np.isfinite(controls))
    assert np.all(controls >= [-1, -1, -1, 0]) and np.all(controls <= 1)
    # the explicit law decides nearly every step (the rest: the piqp twin, counted)
    assert log["fallback"].sum() <= 0.01 * 2 * len(log["t"])


def test_closed_loop_with_noisy_sensors(autopilot):
    """The same scenario on noisy measurements (SENSOR_NOISE, seed 64) in 10 m/s wind: the
    level-flight altitude and airspeed stay close (goal: altitude RMS <= 1.5 m at 10 m/s)."""
    log = fly(autopilot, WINDS["10@270"], noise_seed=64)
    m = step_metrics(log)
    level = window(log, CLIMB_START + CLIMB / CLIMB_RATE + 8, SPEED_STEP_T)
    h_rms = float(np.sqrt(np.mean((log["h"][level] - 1020.0) ** 2)))
    cruise = window(log, SPEED_STEP_T + 8, TURN_T)
    V_rms = float(np.sqrt(np.mean((log["V"][cruise] - 25.0) ** 2)))
    assert h_rms < 0.6 and V_rms < 0.4       # the airspeed carries the 0.28 m/s wind error
    assert m["psi_err_after_15s_deg"] < 2.0 and m["h_err_turn_m"] < 3.0
    assert m["beta_max_deg"] < 3.0 and m["phi_max_deg"] < 37.0 and m["infeasible"] == 0
    # the noise reaches the surfaces, but moderately: step-to-step change RMS (normalised)
    for i in range(4):
        assert np.std(np.diff(log[f"c{i}"])) < 0.1


def test_wind_as_measured_disturbance_can_be_switched_off(autopilot):
    """Issue 9 compares with and without the wind parameter: without it (pitot airspeed only)
    the MPC holds zero GROUND-relative sideslip velocity, so a 10 m/s crosswind shows up as
    sideslip; with it, the aircraft flies coordinated. Still never infeasible."""
    off = Autopilot(autopilot.model, replace(autopilot.config, use_wind=False), autopilot.lon,
                    autopilot.lat, autopilot.info)
    with_wind, without = (step_metrics(fly(ap, WINDS["10@270"])) for ap in (autopilot, off))
    assert with_wind["beta_max_deg"] < 2.0 and without["beta_max_deg"] > 10.0
    assert without["infeasible"] == 0
    autopilot.reset()


def test_bank_reference_is_tracked_without_offset(autopilot):
    """A bank sequence (+20, -30, 0 deg): no steady bank error (integral action)."""
    def ref(t):
        bank = 20 * DEG if t < 10 else (-30 * DEG if t < 20 else 0.0)
        return Setpoint(airspeed=23.0, altitude=1000.0, bank=bank)
    log = fly(autopilot, (0.0, 0.0, 0.0), end=30.0, ref=ref)
    for t0, t1, bank in ((6, 10, 20), (16, 20, -30), (26, 30, 0)):
        w = window(log, t0, t1)
        assert np.abs(log["phi"][w] - bank * DEG).max() < 1.0 * DEG
    assert np.abs(log["phi"]).max() < 32 * DEG        # overshoot past -30 deg under 2 deg


# ----------------------------------------------------------------------------------------------
# the explicit law against its online twin
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("axis", ["lon", "lat"])
def test_explicit_law_equals_online_twin(autopilot, axis):
    ax = getattr(autopilot, axis)
    problem = ax.mpc.to_mpqp()
    lo, hi = -problem.b_t[problem.n_theta:], problem.b_t[:problem.n_theta]
    thetas = np.random.default_rng(61).uniform(lo, hi, size=(1000, problem.n_theta))
    twin, exact = OnlineMPC(ax.mpc), OnlineQP(problem, "daqp")
    m = ax.mpc.B.shape[1]
    err_twin = err_exact = 0.0
    inside = 0
    for theta in thetas:
        z = ax.solution.evaluate(theta)
        assert z is not None                   # the soft problem is feasible on the whole box
        inside += 1
        err_twin = max(err_twin, float(np.max(np.abs(z[:m] - twin.solve(theta)[:m]))))
        err_exact = max(err_exact, float(np.max(np.abs(z - exact.solve(theta)))))
    assert inside == len(thetas)
    assert err_twin < 1e-6                     # piqp (interior point) at its tolerances
    assert err_exact < 1e-8                    # daqp (active set) is exact


def test_hinted_walk_gives_the_full_searchs_region_and_bits_on_a_flight(autopilot):
    """The autopilot's hot path (the walk from the previous region, docs/mpqp.md) against the
    full table search with the same hint, at every parameter of a noisy flight (climb, speed
    step, turn), both axes: the same region and bitwise the same z; the walk, not the table
    scan, resolved all hint misses but a few."""
    log = fly(autopilot, WINDS["10@270"], noise_seed=5)
    for axis in ("lon", "lat"):
        sol = getattr(autopilot, axis).solution
        hint, misses, walked = -1, 0, 0
        for theta in log[f"theta_{axis}"]:
            z, r = sol.evaluate_region(theta, hint, "table")
            ref = sol.table.locate_one(theta, hint)
            assert r == ref >= 0
            assert np.array_equal(z, sol.regions[r].K.dot(theta) + sol.regions[r].k)
            if hint >= 0 and not sol.table.contains(hint, theta):
                misses += 1
                walked += sol.walk.evaluate(theta, hint)[1] == r
            hint = r
        assert misses >= 5 and walked >= 0.9 * misses, axis


# ----------------------------------------------------------------------------------------------
# the safety net: random states within and beyond the envelope (issue 8's property line)
# ----------------------------------------------------------------------------------------------

def test_random_states_give_finite_commands_within_limits(autopilot):
    rng = np.random.default_rng(62)                          # seed recorded here
    model = autopilot.model
    trim = np.array([model.trim[n] for n in model.states])
    # half-widths: 3x the explicit boxes, so about half the draws leave them (twin decides)
    span = np.array([12.0, 9.0, 2.0, 1.2, 40.0, 9.0, 4.5, 2.4, 2.4, math.pi])
    autopilot.reset()
    before = dict(autopilot.counters)
    for k in range(10_000):
        x = trim + rng.uniform(-span, span)
        if k % 500 == 0:
            x[rng.integers(10)] = rng.choice([np.nan, np.inf, -np.inf])
        ref = Setpoint(airspeed=rng.uniform(15, 35), altitude=1000 + rng.uniform(-50, 50),
                       climb_rate=rng.uniform(-5, 5), bank=rng.uniform(-1.5, 1.5))
        wind = rng.uniform(-20, 20, 3) if k % 3 else None
        cmd = autopilot.step(x, ref, wind)
        c = cmd.controls
        assert np.all(np.isfinite(c)), (k, x, c)
        assert np.all(c >= [-1, -1, -1, 0]) and np.all(c <= 1), (k, c)
        assert abs(cmd.bank_ref) <= autopilot.config.bank_limit + 1e-12
    counts = {k: autopilot.counters[k] - before[k] for k in before}
    assert counts["steps"] == 10_000
    assert counts["infeasible"] == 0              # soft envelope limits: always feasible
    assert counts["fallbacks"] > 1000             # the twin really decided the outside draws
    autopilot.reset()


def test_twin_failure_holds_the_last_input_and_is_counted(autopilot, monkeypatch):
    model = autopilot.model
    trim = np.array([model.trim[n] for n in model.states])
    ref = Setpoint(airspeed=23.0, altitude=1000.0, bank=0.0)
    autopilot.reset()
    x = trim.copy()
    x[model.states.index("p")] = 2.9                  # beyond the lateral box: the twin decides
    good = autopilot.step(x, ref, None)
    assert good.lat.fallback and not good.lat.infeasible
    monkeypatch.setattr(autopilot.lat.law.twin, "solve", lambda theta: None)
    before = autopilot.counters["infeasible"]
    held = autopilot.step(x, ref, None)
    assert held.lat.infeasible and autopilot.counters["infeasible"] == before + 1
    assert np.array_equal(held.lat.u, good.lat.u) and np.all(np.isfinite(held.controls))
    autopilot.reset()


# ----------------------------------------------------------------------------------------------
# pieces
# ----------------------------------------------------------------------------------------------

def test_steady_target_is_a_coordinated_turn_and_a_steady_climb():
    model = LinearModel.load(DEFAULT_MODEL)
    cfg = AutopilotConfig()
    lat = lateral_mpc(model, cfg)
    Sx0, Sd, Xs, Us = lat._selectors(lat.A.shape[0])
    theta = np.zeros(lat.n_theta)
    theta[-1] = 20 * DEG                                  # phi_ref
    xs, us = Xs @ theta, Us @ theta
    assert np.max(np.abs((lat.A - np.eye(5)) @ xs + lat.B @ us + lat.G @ Sd @ theta)) < 1e-9
    assert abs(xs[0]) < 1e-9 and abs(xs[3] - 20 * DEG) < 1e-12      # v_a = 0, phi = phi_ref
    V, g = model.trim["airspeed"], 9.80665
    assert xs[2] == pytest.approx(g * 20 * DEG / V, rel=0.03)      # linear turn rate g phi / V
    lon = longitudinal_mpc(model, cfg)
    _, Sd, Xs, Us = lon._selectors(lon.A.shape[0])
    theta = np.zeros(lon.n_theta)
    theta[-2] = -2.0                                      # s: a 2 m/s climb-rate reference
    xs, us = Xs @ theta, Us @ theta
    assert abs(xs[0]) < 1e-9 and abs(xs[4]) < 1e-9      # airspeed and altitude on target
    assert np.max(np.abs((lon.A - np.eye(7)) @ xs + lon.B @ us + lon.G @ Sd @ theta)) < 1e-9
    assert us[1] > 0.05                                  # climbing takes throttle


def test_air_relative_states_leave_the_wind_on_the_kinematic_rows_only():
    """The formulation's premise: with x_a = x - S w, G_a = A S + G - S vanishes on the
    aerodynamic rows; on h it is the wind's climb rate (sin theta wind_u - cos theta wind_w)."""
    model = LinearModel.load(DEFAULT_MODEL)
    Ga = air_relative_disturbance(model)
    aero = [model.states.index(n) for n in ("u", "w", "q", "v", "p", "r")]
    assert np.abs(Ga[aero]).max() < 1e-4
    h, th = model.states.index("h"), model.trim["theta"]
    assert Ga[h] / model.dt == pytest.approx([math.sin(th), 0.0, -math.cos(th)], abs=2e-3)


def test_state_from_measurements_rotates_into_body_axes():
    from sim_bridge.fdm import body_to_ned
    rng = np.random.default_rng(63)
    for _ in range(50):
        att = rng.uniform([-1, -0.5, -3], [1, 0.5, 3])
        v_body = rng.uniform(-30, 30, 3)
        v_ned = body_to_ned(*att) @ v_body
        x = state_from_measurements(v_ned, att, [0.1, 0.2, 0.3], 1234.0)
        assert np.allclose(x[[0, 5, 1]], v_body, atol=1e-12)       # u, v, w
        assert np.allclose(x[[8, 3, 9]], att) and np.allclose(x[[6, 2, 7]], [0.1, 0.2, 0.3])
        assert x[4] == 1234.0
        assert np.allclose(wind_to_body(v_ned, att), v_body, atol=1e-12)


def test_cache_hit_loads_without_rebuilding(autopilot, cache, capsys):
    again = Autopilot.load(cache=cache)
    assert not again.info.built and "building" not in capsys.readouterr().err
    assert again.info.key == autopilot.info.key
    assert again.info.regions == autopilot.info.regions
    model = LinearModel.load(DEFAULT_MODEL)
    cfg = AutopilotConfig()

    def key(c):
        return cache_key(model, c, [longitudinal_mpc(model, c).to_mpqp(),
                                    lateral_mpc(model, c).to_mpqp()])
    assert key(cfg) == autopilot.info.key
    assert key(replace(cfg, use_wind=False)) == key(cfg)          # run-time only
    assert key(replace(cfg, lat_R=(9.0, 8.0))) != key(cfg)        # a weight: rebuild
    assert key(replace(cfg, bank_limit=30 * DEG)) != key(cfg)     # a limit: rebuild
    model.Ad[0, 0] += 1e-6
    assert cache_key(model, cfg, []) != cache_key(LinearModel.load(DEFAULT_MODEL), cfg, [])


def test_damaged_cache_is_rebuilt(tmp_path, capsys):
    cfg = small_config()                        # a small build: one step, boxes a tenth wide
    first = Autopilot.load(config=cfg, cache=tmp_path)
    assert first.info.built and "building" in capsys.readouterr().err
    (first.info.folder / "lat.npz").write_bytes(b"PK\x03\x04 truncated")
    again = Autopilot.load(config=cfg, cache=tmp_path)
    err = capsys.readouterr().err
    assert again.info.built and "cache miss" in err
    assert again.info.regions == first.info.regions
    # its intact lon law is built again, not "reused" from the damaged build itself
    assert again.info.reused == {} and "reused" not in err
    assert not Autopilot.load(config=cfg, cache=tmp_path).info.reused
    assert not Autopilot.load(config=cfg, cache=tmp_path).info.built


def test_a_changed_axis_rebuilds_that_axis_only(tmp_path, capsys):
    """A per-axis cache: another lateral weight is a new build (its own key and folder), whose
    longitudinal law is the first build's, reused rather than solved again; --force solves both."""
    cfg = small_config()
    first = Autopilot.load(config=cfg, cache=tmp_path)
    capsys.readouterr()
    other = Autopilot.load(config=replace(cfg, lat_R=(9.0, 8.0)), cache=tmp_path)
    err = capsys.readouterr().err
    assert other.info.built and other.info.key != first.info.key
    assert f"lon: {first.info.regions['lon']} regions, the same problem as in " \
           f"{first.info.folder.name}: reused" in err
    assert "lat: " in err and "lat: " + str(other.info.regions["lat"]) + " regions in" in err
    assert (other.info.folder / "lon.npz").read_bytes() == (first.info.folder / "lon.npz").read_bytes()
    # the copied axis is reported as such, its source's solve time only labelled so
    from companion.controllers import MpcController
    from companion.flight.build_cmd import axis_table
    assert first.info.reused == {} and other.info.reused == {"lon": first.info.folder.name}
    lon_line, lat_line = axis_table(other.info)[1:]
    assert lon_line.split()[2] == "-" and lon_line.endswith(
        f"reused from {first.info.folder.name} (solved there in {first.info.seconds['lon']:.2f} s)")
    assert "reused" not in lat_line and float(lat_line.split()[2]) == round(other.info.seconds["lat"], 2)
    meta = MpcController(other).metadata()
    assert meta["build_seconds"] == {"lat": other.info.seconds["lat"]}
    assert meta["reused"] == {"lon": {"from": first.info.folder.name,
                                      "solve_seconds": first.info.seconds["lon"]}}
    hit = Autopilot.load(config=replace(cfg, lat_R=(9.0, 8.0)), cache=tmp_path)
    assert not hit.info.built and hit.info.reused == other.info.reused     # kept in meta.json
    forced = Autopilot.load(config=replace(cfg, lat_R=(9.0, 8.0)), cache=tmp_path, force=True)
    assert "reused" not in capsys.readouterr().err and forced.info.reused == {}


def test_build_command_reports_and_caches(cache, capsys):
    from mpflight.cli import main
    assert main(["build", "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("cached: ") and "lon" in out and "lat" in out
    assert main(["build", "--cache", str(cache), "--model", str(cache / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err


def test_control_on_floats_is_bitwise_step(cache):
    """``Autopilot.control`` (the control loop's float path, fed by ``state_and_wind_floats``)
    and ``Autopilot.step`` (arrays in, ``Command`` out) are one computation: two autopilots fed
    the same draws (inside and outside the explicit boxes, NaN and infinite states and winds, no
    wind) give identical controls, records (but the solve times), counters and integrators."""
    from companion.flight.state import state_and_wind_floats
    devnull = open("/dev/null", "w")
    floats, arrays = (Autopilot.load(cache=cache, log=devnull) for _ in range(2))
    rng = np.random.default_rng(64)                          # seed recorded here
    trim = np.array([floats.model.trim[n] for n in floats.model.states])
    span = np.array([8.0, 6.0, 1.0, 0.6, 30.0, 6.0, 3.0, 1.6, 1.2, math.pi])
    for k in range(3000):
        vel, att = rng.uniform(-30, 30, 3), rng.uniform([-1, -0.5, -3], [1, 0.5, 3])
        gyro, alt = rng.uniform(-1, 1, 3), 1000.0 + rng.uniform(-40, 40)
        wind = rng.uniform(-15, 15, 3) if k % 4 else None
        if k % 97 == 0 and wind is not None:
            wind[rng.integers(3)] = rng.choice([np.nan, np.inf])
        x_list, w_list = state_and_wind_floats(vel, att, gyro, alt, wind)
        x_arr, w_arr = np.array(x_list), None if w_list is None else np.array(w_list)
        if k % 2:                                          # away from the measured states
            x_list = (trim + rng.uniform(-span, span)).tolist()
            x_arr = np.array(x_list)
        if k % 211 == 0:
            x_list[rng.integers(10)] = math.nan
            x_arr = np.array(x_list)
        ref = Setpoint(rng.uniform(15, 35), 1000 + rng.uniform(-50, 50), rng.uniform(-5, 5),
                       rng.uniform(-1.0, 1.0))
        controls, records = floats.control(x_list, ref, w_list)
        cmd = arrays.step(x_arr, ref, w_arr)
        assert controls == cmd.controls.tolist(), k
        strip = [{k: v for k, v in r.items() if k != "solve_time_s"} for r in records]
        assert strip == [{k: v for k, v in r.items() if k != "solve_time_s"}
                         for r in cmd.records()], k
    assert floats.counters == arrays.counters and floats._xi == arrays._xi
    assert floats.counters["fallbacks"] > 100        # the twin's answers were compared too


def test_listed_walk_is_the_walk_bitwise(autopilot):
    """``RegionWalk.lists`` (the autopilot's law) answers the region and the z of
    ``RegionWalk.evaluate``, as floats, bitwise; from good, neighbouring and wrong hints."""
    rng = np.random.default_rng(65)                          # seed recorded here
    for ax in (autopilot.lon, autopilot.lat):
        sol = ax.solution
        arrays = sol.walk.with_fallback(lambda th: sol.evaluate_region(th, -1, "table"))
        lo, hi = ax.mpc._theta_box()
        hits = 0
        for _ in range(2000):
            theta = rng.uniform(lo, hi) * rng.choice([0.1, 0.3, 1.2])   # in, near, past
            hint = int(rng.integers(-1, len(sol.regions)))
            z_list, r_list = ax.evaluate(theta, hint)
            z_arr, r_arr = arrays.evaluate(theta, hint)
            assert r_list == r_arr
            assert (z_list is None) == (z_arr is None)
            if z_arr is not None:
                assert type(z_list) is list and z_list == z_arr.tolist()
                hits += 1
        assert hits > 400, hits


def test_axis_solve_equals_the_law_written_on_arrays(autopilot):
    """``Axis.solve`` (the float-list step the control loop calls) against the same law written
    here on arrays: the region and z of the full table search (no hint), the twin's z where it
    finds none, the first move (``first_input`` for delta-u axes, z's head otherwise), clipped
    to the input limits, plus trim; on 500 seeded draws per axis inside the explicit box (most
    of them explicit) and around it. Tolerance 1e-12 (the walk's z is the table's bit for bit:
    test_hinted_walk_gives_the_full_searchs_region_and_bits_on_a_flight)."""
    rng = np.random.default_rng(65)                          # seed recorded here
    for ax in (autopilot.lon, autopilot.lat):
        ax.reset()
        lo, hi = ax.mpc._theta_box()
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        explicit = 0
        for k in range(500):
            theta = mid + half * rng.uniform(-1.0, 1.0, lo.size) * (0.95 if k % 5 else 1.3)
            u, region, infeasible, _, _, _ = ax.solve(theta.tolist())
            z, want = ax.solution.evaluate_region(theta, -1, "table")
            if z is None:
                z = ax.law.twin.solve(theta)
            du = ax.mpc.first_input(z, theta) if ax.mpc.delta_u else z[:len(ax._u_trim)]
            ref = np.clip(du, ax._u_lo, ax._u_hi) + np.asarray(ax._u_trim)
            assert region == want and not infeasible, (ax.name, k)
            assert np.abs(np.asarray(u) - ref).max() <= 1e-12, (ax.name, k, u, ref)
            explicit += region >= 0
        assert explicit >= 300, (ax.name, explicit)


# ----------------------------------------------------------------------------------------------
# turns: the longitudinal law on deviations from the steady coordinated turn
# ----------------------------------------------------------------------------------------------

def test_steady_turn_offsets_are_a_steady_turn_of_jsbsim():
    """``SteadyTurn.offsets`` against the nonlinear model: JSBSim put into the coordinated turn
    at +-25 and +-32 deg of bank (turn rates of g tan(phi) / V; the trim's airspeed, pitch and
    alpha but for the offset dw; the trim's inputs plus d delta_e, d delta_t) has body
    accelerations u', w' and q' under 0.06 (m/s^2, rad/s^2), each at most a fifth of the
    wings-level trim's banked into the same turn (w' 0.96-1.67 m/s^2 there: the lift the turn
    lacks), and climbs at the offsets' ds within 0.02 m/s (ds, what the wings-level altitude
    row misses, goes to the law's vertical-rate disturbance s). Either way round: the offsets
    are not even in the bank (the yaw rate's pitching moment, A_q,r = 0.95 1/s, changes sign
    with the turn); at -35 deg the elevator the turn needs, -25.5 deg, is beyond its 25 deg
    limit. Zero at wings level."""
    from companion.flight.steady_turn import SteadyTurn
    from sim_bridge.fdm import AerosondeFDM, AirState
    from sim_bridge.linearize import controls_from_inputs
    from sim_bridge.trim import evaluate
    model = LinearModel.load(DEFAULT_MODEL)
    t, turn, fdm = model.trim, SteadyTurn(model), AerosondeFDM()
    assert turn.offsets(0.0, 23.0) == [0.0] * 5
    V, g, theta = t["airspeed"], 9.80665, t["theta"]

    def accelerations_and_climb(phi: float, offsets: list[float]) -> tuple[np.ndarray, float]:
        dw, _, _, d_e, d_t = offsets
        rate = g * math.tan(phi) / V
        omega = rate * np.array([-math.sin(theta), math.sin(phi) * math.cos(theta),
                                 math.cos(phi) * math.cos(theta)])
        u, v, w = t["u"], t["v"], t["w"] + dw
        state = AirState(lat_rad=0.0, lon_rad=0.0, alt_m=1000.0,
                         euler=np.array([phi, theta, 0.0]), vel_air_body=np.array([u, v, w]),
                         omega_body=omega)
        controls = controls_from_inputs(np.array([t["delta_e"] + d_e, t["delta_a"],
                                                  t["delta_r"], t["delta_t"] + d_t]))
        a = evaluate(fdm, state, controls, (0.0, 0.0, 0.0))
        h_dot = (u * math.sin(theta) - v * math.sin(phi) * math.cos(theta)
                 - w * math.cos(phi) * math.cos(theta))
        return np.abs(a[[0, 2, 4]]), h_dot

    for bank in (25 * DEG, 32 * DEG, -25 * DEG, -32 * DEG):
        offsets = turn.offsets(bank, V)
        trimmed, climb = accelerations_and_climb(bank, offsets)
        level, _ = accelerations_and_climb(bank, [0.0] * 5)
        assert np.all(trimmed < 0.06), (bank, trimmed)
        assert np.all(trimmed <= 0.2 * level), (bank, trimmed, level)
        assert climb == pytest.approx(offsets[2], abs=0.02), (bank, climb, offsets)


def test_turn_trim_holds_the_altitude_through_bank_steps(autopilot):
    """Bank steps of +30 and -30 deg (20 s each) on the true state in calm air: with the
    longitudinal law on deviations from the steady turn the altitude stays within 0.6 m of
    its setpoint; on wings-level deviations (``turn_trim`` off: the law before) it lost 1.85 m,
    measured in the same run (bound: more than 1.2 m)."""
    off = Autopilot(autopilot.model, replace(autopilot.config, turn_trim=False), autopilot.lon,
                    autopilot.lat, autopilot.info)

    def ref(t):
        bank = 30 * DEG if 5 <= t < 25 else (-30 * DEG if 35 <= t < 55 else 0.0)
        return Setpoint(airspeed=23.0, altitude=1000.0, bank=bank)
    clipped0 = autopilot.counters["clipped"]
    with_trim, without = (np.abs(fly(ap, (0.0, 0.0, 0.0), end=65.0, ref=ref)["h"] - 1000.0).max()
                          for ap in (autopilot, off))
    print(f"\nbank steps +-30 deg: altitude error max {with_trim:.2f} m with the turn trim, "
          f"{without:.2f} m without")
    assert with_trim < 0.6 and without > 1.2
    # the input limits stay those about wings-level trim: at 30 deg the law's input plus the
    # turn's elevator offset is still inside them, up to the offsets' rounding at a limit
    # (CLIP_REPORT_TOL; from about 35 deg the clip decides, docs/autopilot.md "Turns")
    assert autopilot.counters["clipped"] == clipped0
    autopilot.reset()


def test_axis_input_offset_is_added_before_the_clip_and_held_as_flown(autopilot):
    """``Axis.solve(theta, offset)``: the law's first move plus the offset, clipped to the
    input limits; the input held on a failure is that clipped sum, not the sum plus the offset
    again."""
    ax = autopilot.lon
    ax.reset()
    theta = [0.0] * ax.mpc.n_theta
    base = ax.solve(theta)[0]
    shifted = ax.solve(theta, [0.01, -0.02])[0]
    assert shifted == pytest.approx([base[0] + 0.01, base[1] - 0.02], abs=1e-12)
    hi = ax._u_hi[1] - ax._u_trim[1] + 1.0                 # far beyond the throttle's limit
    clipped = ax.solve(theta, [0.0, hi])
    assert clipped[0][1] == pytest.approx(ax._u_trim[1] + ax._u_hi[1]) and clipped[4]
    assert ax._last[1] == pytest.approx(ax._u_hi[1])
    held = ax.solve([math.nan] * ax.mpc.n_theta, [0.01, 0.01])
    assert held[2] and held[0] == clipped[0]
    ax.reset()


def test_the_airspeed_envelope_is_inside_the_explicit_box(autopilot):
    """Every airspeed guidance may command at 1000 m (``SpeedConfig``: 22..30 m/s there) is a
    setpoint r_u = V cos(alpha) - u_trim inside the longitudinal law's box, within the setpoint
    clamp (0.98 of it), for every alpha in the soft limits. The box was [-3, 5] m/s: 28 m/s and
    up fell back, 690 steps of the jump_speed mission in 8@300 (tests/test_climb_envelope.py).
    Lower down the floor is lower (21.1 m/s at 150 m) and at a high alpha its r_u would leave the
    box: the setpoint is clamped to the box edge (about 21 m/s), as e_h and s are, so the law,
    not the online twin, flies it."""
    from companion.flight.autopilot import Setpoint
    from companion.flight.planner import SpeedConfig
    cfg, envelope = AutopilotConfig(), SpeedConfig()
    t = LinearModel.load(DEFAULT_MODEL).trim
    lo, hi = (0.98 * b for b in cfg.lon_ru_box)
    cos_lo = min(math.cos(cfg.alpha_min), math.cos(cfg.alpha_max))
    assert envelope.max_airspeed * 1.0 - t["u"] < hi
    assert envelope.floor(1000.0) * cos_lo - t["u"] > lo
    x = [t["u"], t["w"], 0.0, t["theta"], 1000.0, t["v"], 0.0, 0.0, 0.0, 0.0]
    inside = 25.0 * t["u"] / math.hypot(t["u"], t["w"]) - t["u"]      # at the trim alpha
    for v_ref, r_u in ((15.0, lo), (40.0, hi), (25.0, inside)):
        lon = autopilot._mpc_states(x, Setpoint(v_ref, 1000.0), [0.0, 0.0, 0.0])[0]
        assert lon[8] == pytest.approx(r_u, abs=1e-9), v_ref
