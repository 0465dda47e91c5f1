"""GCS parameters that retune the running vehicle: EST_TYPE / EST_HORIZON switch the companion's
wind estimator in flight (issue 6, item 1), over MAVLink against a real pair."""
from __future__ import annotations

import json

from pymavlink.dialects.v20 import common as mavlink2

import contract.mavlink as contract
from companion.logread import open_log
from mpflight.harness import DEFAULT_MISSION

SWITCH_AT_S = 40.0     # sim s: the MHE has long converged in the 6 m/s wind
AFTER_S = 40.0         # sim s flown with the new estimator


def _param_set(gcs, name: str, value: float) -> None:
    gcs.client.send(mavlink2.MAVLink_param_set_message(
        contract.SYSTEM_ID, contract.COMP_AUTOPILOT, name.encode(), value,
        mavlink2.MAV_PARAM_TYPE_REAL32))


def _wind_records(log):
    return [(m.log_time_ns * 1e-9, json.loads(m.data)) for m in open_log(log).messages(
        "/estimator/wind")]


def test_est_type_switches_the_running_estimator_to_the_kalman_filter(sitl):
    gcs = sitl(wind="6@270", seed=3)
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
    gcs.close()
    records = _wind_records(gcs.log)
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
    events = [json.loads(m.data) for m in open_log(gcs.log).messages("/companion/event")]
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
