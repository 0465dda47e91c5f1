"""GCS parameters that retune the running vehicle: EST_TYPE / EST_HORIZON switch the companion's
wind estimator in flight (issue 6, item 1), over MAVLink against a real pair."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

import contract.mavlink as contract
from companion.logread import open_log
from mpflight.harness import DEFAULT_MISSION, start_sitl

SWITCH_AT_S = 40.0     # sim s: the MHE has long converged in the 6 m/s wind
AFTER_S = 40.0         # sim s flown with the new estimator


def _param_set(gcs, name: str, value: float) -> None:
    gcs.client.send(mavlink2.MAVLink_param_set_message(
        contract.SYSTEM_ID, contract.COMP_AUTOPILOT, name.encode(), value,
        mavlink2.MAV_PARAM_TYPE_REAL32))


def _wind_records(log):
    return [(m.log_time_ns * 1e-9, json.loads(m.data)) for m in open_log(log).messages(
        "/estimator/wind")]


def test_est_type_switches_the_running_estimator_to_the_kalman_filter(tmp_path):
    log = tmp_path / "switch.mcap"
    with start_sitl(wind="6@270", seed=3, log=log) as gcs:     # the log is read once it ended
        gcs.fly(DEFAULT_MISSION)
        gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= SWITCH_AT_S,
                         timeout=SWITCH_AT_S + 10)
        t_set = gcs.sim_time_s
        _param_set(gcs, "EST_TYPE", 1.0)
        echo = gcs.wait_message("PARAM_VALUE", lambda m: m.param_id == "EST_TYPE", timeout=5)
        assert echo.param_value == 1.0
        assert gcs.wait_statustext(r"^Wind estimator KF: restarted$", timeout=5)
        gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= t_set + AFTER_S,
                         timeout=AFTER_S + 10)
    records = _wind_records(log)
    before = [r for t, r in records if t < t_set - 1.0]
    after = [(t, r) for t, r in records if t > t_set + 1.0]
    assert before and {r["estimator"] for r in before} == {"mhe"}
    assert after and {r["estimator"] for _, r in after} == {"kf"}
    # the new filter estimates the 6 m/s westerly (NED (0, +6, 0) blowing towards the east)
    # again within 20 s of the switch: east within 1.5 m/s, north within 1.5 m/s
    settled = [r for t, r in after if t > t_set + 20.0]
    assert settled
    for r in settled[-20:]:
        north, east = r["wind_ned_mps"][:2]
        assert abs(east - 6.0) < 1.5 and abs(north) < 1.5, r["wind_ned_mps"]
    events = [json.loads(m.data) for m in open_log(log).messages("/companion/event")]
    assert {"event": "wind_estimator", "estimator": "kf", "horizon": 10,
            "parameter": "EST_TYPE"} in events


def test_reconfigure_restarts_only_for_a_new_kind_or_a_new_mhe_horizon():
    from companion.wind_source import EstimatorWindSource
    source = EstimatorWindSource("mhe", 10)
    first = source.estimator
    assert not source.reconfigure("mhe", 10) and source.estimator is first
    assert source.reconfigure("mhe", 20) and source.estimator.config.horizon == 20
    assert source.reconfigure("kf", 20) and source.estimator.config.estimator == "kf"
    kf = source.estimator
    assert not source.reconfigure("kf", 30) and source.estimator is kf   # no horizon in a KF
    assert source.horizon == 30 and source.name == "kf"


def test_the_parameters_read_the_estimator_the_companion_started_with():
    from companion.controllers import PidController
    from companion.core import Core
    from companion.wind_source import EstimatorWindSource
    core = Core(PidController(), wind=EstimatorWindSource("kf", 15))
    assert core.registry.get("EST_TYPE") == 1 and core.registry.get("EST_HORIZON") == 15


@pytest.fixture()
def build_cache(tmp_path):
    """A cache folder holding only the default build (copied: nothing is built here)."""
    from companion.flight.autopilot import Autopilot
    folder = Autopilot.load(log=open(os.devnull, "w")).info.folder
    shutil.copytree(folder, tmp_path / folder.name)
    return tmp_path


def test_a_weight_multiplier_solves_its_axis_online_with_the_new_weights_and_back(build_cache):
    import numpy as np
    from companion.flight.autopilot import (BUILT, ONLINE, Autopilot, Setpoint,
                                            longitudinal_mpc, scaled_weights)
    from companion.flight.state import STATE_NAMES
    from companion.theory.mpc import OnlineMPC

    ap = Autopilot.load(cache=build_cache, log=open(os.devnull, "w"))
    assert not ap.info.built
    x = np.array([ap.model.trim[n] for n in STATE_NAMES])
    ref = Setpoint(airspeed=23.0, altitude=ap.model.trim["h"] + 2.0, bank=0.05)  # no limit active
    built = ap.step(x, ref)
    assert not built.lon.fallback and not built.lat.fallback       # the explicit laws
    assert ap.retune({"MPC_Q_ALT": 4.0}) == {"lon": ONLINE}       # no build for these weights
    assert ap.retune({"MPC_Q_ALT": 4.0}) == {}                     # nothing changed
    cmd = ap.step(x, ref)
    assert cmd.lon.fallback and cmd.lon.region == -1 and not cmd.lat.fallback
    # the longitudinal input is the online solution of the MPC whose altitude weight is x4 ...
    mpc = longitudinal_mpc(ap.model, scaled_weights(ap.config, {"MPC_Q_ALT": 4.0}))
    theta = cmd.lon.theta
    du = mpc.first_input(OnlineMPC(mpc).solve(theta), theta)
    # plus the steady turn's input trim at the bank reference (docs/autopilot.md, "Turns"),
    # clipped once, as Axis.solve does
    turn = ap._turn.offsets(ref.bank, ap.model.trim["airspeed"])[3:]
    assert np.allclose(cmd.lon.u, ap.lon.u_trim + np.clip(du + turn, ap.lon.u_lo, ap.lon.u_hi),
                       atol=1e-9)
    # ... which is not what the built weights give at the same parameter
    z0 = ap.lon.law.twin.solve(theta)
    du0 = ap.lon.mpc.first_input(z0, theta)
    assert np.abs(np.clip(du, ap.lon.u_lo, ap.lon.u_hi)
                  - np.clip(du0, ap.lon.u_lo, ap.lon.u_hi)).max() > 1e-4
    assert ap.retune({"MPC_Q_ALT": 1.0}) == {"lon": BUILT}         # back at the build's weights
    assert not ap.step(x, ref).lon.fallback


def test_mpc_weight_parameter_over_mavlink_moves_the_axis_online_and_the_flight_goes_on(tmp_path):
    log = tmp_path / "weights.mcap"
    with start_sitl(seed=4, log=log) as gcs:
        gcs.fly(DEFAULT_MISSION)
        gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= 20.0, timeout=30)
        t_set = gcs.sim_time_s
        _param_set(gcs, "MPC_R_AIL", 3.0)
        assert gcs.wait_statustext(r"^MPC lat: online \(new weights\)$", timeout=5)
        gcs.wait_waypoint(1, max_dist=60, timeout=120)              # it still flies the mission
        t_reached = gcs.sim_time_s
        _param_set(gcs, "MPC_R_AIL", 1.0)
        assert gcs.wait_statustext(r"^MPC lat: explicit law again$", timeout=5)
        t_back = gcs.sim_time_s
        gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= t_back + 5,
                         timeout=15)
    out = [(m.log_time_ns * 1e-9, json.loads(m.data)) for m in open_log(log).messages(
        "/mpc/output")]
    lat = [(t, r["source"]) for t, r in out if r["controller"] == "mpc_lat"]
    lon = {r["source"] for t, r in out if r["controller"] == "mpc_lon" and t > t_set + 0.2}
    assert {s for t, s in lat if t_set + 0.2 < t < t_reached} == {"online"}
    assert {s for t, s in lat if t > t_back + 0.2} == {"explicit"}
    assert lon == {"explicit"}                                    # the other axis unchanged


def _param_read(gcs, name: str) -> float:
    gcs.client.send(mavlink2.MAVLink_param_request_read_message(
        contract.SYSTEM_ID, contract.COMP_AUTOPILOT, name.encode(), -1))
    return gcs.wait_message("PARAM_VALUE", lambda m: m.param_id == name, timeout=5).param_value


def test_set_parameters_survive_a_killed_companion_and_act_again(tmp_path):
    """As ArduPilot keeps its parameters in EEPROM: the store holds them, the restarted
    companion sets them again (with their effects) and reports them."""
    with start_sitl(seed=6, log=tmp_path / "kept.mcap") as gcs:
        new_log = _set_kill_restart(gcs)
    estimators = {json.loads(m.data)["estimator"] for m in open_log(new_log).messages(
        "/estimator/wind")}
    sources = {json.loads(m.data)["source"] for m in open_log(new_log).messages("/mpc/output")
               if json.loads(m.data)["controller"] == "mpc_lat"}
    assert estimators == {"kf"} and sources == {"explicit"}     # built for MPC_R_AIL=2 at start
    keys = [dict(open_log(log).metadata())["controllers"]["key"]
            for log in (tmp_path / "kept.mcap", new_log)]
    assert keys[0] != keys[1]                                      # another build
    # the restarted companion's log replays byte for byte: the replay restores the attached
    # store, parameters and their effects included
    from companion.replay import replay
    result = replay(str(new_log))
    assert result.matches, result.difference and result.difference.describe()
    assert result.compared > 1_000


def _set_kill_restart(gcs) -> Path:
    gcs.fly(DEFAULT_MISSION)
    gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= 10.0, timeout=20)
    for name, value in (("AIRSPEED_CRUISE", 25.0), ("EST_TYPE", 1.0), ("MPC_R_AIL", 2.0)):
        _param_set(gcs, name, value)
        gcs.wait_message("PARAM_VALUE", lambda m, n=name: m.param_id == n, timeout=5)
    gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= 15.0, timeout=10)
    gcs.kill_companion()
    new_log = gcs.restart_companion()
    assert _param_read(gcs, "AIRSPEED_CRUISE") == 25.0
    assert "Restored 3 parameters" in gcs.client.statustexts      # said at start, with the mission
    assert _param_read(gcs, "EST_TYPE") == 1.0 and _param_read(gcs, "MPC_R_AIL") == 2.0
    assert _param_read(gcs, "MPC_R_ELEV") == 1.0                       # never set: the default
    t0 = gcs.sim_time_s
    gcs.wait_message("GLOBAL_POSITION_INT", lambda m: gcs.sim_time_s >= t0 + 10, timeout=20)
    return new_log


def test_a_build_for_stored_weights_flies_them_explicitly(build_cache):
    """``mpflight build --set`` (the real command) solves the explicit laws for scaled weights,
    which an autopilot loaded with those weights (a restarted vehicle's stored MPC_*) flies
    explicitly; the default weights are then the ones it solves online."""
    import numpy as np
    from companion.flight.autopilot import (BUILT, ONLINE, Autopilot, Setpoint, lateral_mpc,
                                            scaled_weights)
    from companion.flight.state import STATE_NAMES
    from companion.theory.mpc import OnlineMPC

    done = subprocess.run([sys.executable, "-m", "mpflight", "build", "--cache", str(build_cache),
                           "--set", "MPC_R_RUD=2"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("built: ") and "weights x MPC_R_RUD=2" in done.stdout
    ap = Autopilot.load(cache=build_cache, log=open(os.devnull, "w"), weights={"MPC_R_RUD": 2.0})
    assert not ap.info.built                                       # the command's build
    x = np.array([ap.model.trim[n] for n in STATE_NAMES])
    ref = Setpoint(airspeed=23.0, altitude=ap.model.trim["h"] + 2.0, bank=0.2)
    assert ap.retune({"MPC_R_RUD": 2.0}) == {}                     # what it was built for
    cmd = ap.step(x, ref)
    assert cmd.lat.region >= 0 and not cmd.lat.fallback and not cmd.lon.fallback
    # that explicit law is the online solution with the scaled weights (1e-6)
    mpc = lateral_mpc(ap.model, scaled_weights(ap.base, {"MPC_R_RUD": 2.0}))
    theta = cmd.lat.theta
    du = np.clip(mpc.first_input(OnlineMPC(mpc).solve(theta), theta), ap.lat.u_lo, ap.lat.u_hi)
    assert np.allclose(cmd.lat.u, ap.lat.u_trim + du, atol=1e-6)
    assert ap.retune({"MPC_R_RUD": 1.0}) == {"lat": ONLINE}        # the default is new here
    assert ap.step(x, ref).lat.fallback
    assert ap.retune({"MPC_R_RUD": 2.0}) == {"lat": BUILT}


@pytest.mark.parametrize("item, what", [("AIRSPEED_CRUISE=3", "not a weight parameter"),
                                        ("MPC_R_AIL=x", "expected PARAM=VALUE"),
                                        ("MPC_R_AIL=0", "outside [0.0001, 10000]")])
def test_build_refuses_a_bad_set_naming_it_and_builds_nothing(tmp_path, item, what):
    done = subprocess.run([sys.executable, "-m", "mpflight", "build", "--cache", str(tmp_path),
                           "--set", item], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and what in done.stderr and item.split("=")[0] in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_stale_or_out_of_range_stored_weights_are_refused_by_name_not_built(tmp_path):
    """A store from another version holds MPC_Q_COURSE (removed) and MPC_R_AIL=0 (out of range):
    the restarted companion builds its explicit laws without them (as it would have crashed
    building for them), sets the good parameter, and says which it refused."""
    import argparse

    from companion import cli
    from companion.flight.autopilot import AutopilotConfig
    from companion.store import StateStore, VehicleState, store_path

    StateStore(store_path(tmp_path)).write(VehicleState(params={
        "MPC_Q_COURSE": 2.0, "MPC_R_AIL": 0.0, "FS_GCS_TIMEOUT": 30.0}), force=True)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    core, _ = cli.build(parser.parse_args(["--no-log", "--state-dir", str(tmp_path),
                                           "--estimator", "none"]))
    autopilot = core.controller.autopilot
    assert autopilot.config.lat_R == AutopilotConfig().lat_R          # built as default
    assert core.registry.get("MPC_R_AIL") == 1.0 and core.registry.get("FS_GCS_TIMEOUT") == 30.0
    texts = "".join(m.text for m in core.nav.vehicle._outbox       # 50-character chunks
                    if m.get_type() == "STATUSTEXT")
    assert "Restored 1 parameters, refused MPC_Q_COURSE MPC_R_AIL" in texts, texts
