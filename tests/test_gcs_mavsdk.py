"""MAVSDK-Python 4 (native library, from PyPI), unchanged, against the demo vehicle server.

Needs ``mavsdk``: the ``clients`` extra, which the ``test`` extra includes.
Waits are on MAVSDK's own replies with wall-clock guards, never on sleeps.
"""
from __future__ import annotations

import asyncio


from mavsdk.asyncio.plugins.action import ActionAsync  # the clients extra
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from tests.clients_sitl import mavsdk_system
from tests.gcs_fake import demo_server

WAYPOINTS = [(63.4400, 10.3951, 120.0), (63.4400, 10.4200, 140.0), (63.4305, 10.4200, 120.0),
             (63.4250, 10.4000, 100.0), (63.4305, 10.3951, 100.0), (63.4350, 10.3900, 110.0)]


async def _session(gcs_port: int) -> dict:
    out = {}
    async with mavsdk_system(gcs_port, timeout_s=10.0) as system:
        param, mission = ParamAsync(system), MissionAsync(system)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        out["cruise_before"] = await param.get_param_float("AIRSPEED_CRUISE")
        await param.set_param_float("AIRSPEED_CRUISE", 25.0)
        out["cruise_after"] = await param.get_param_float("AIRSPEED_CRUISE")
        out["param_count"] = len((await param.get_all_params()).float_params)
        items = [MissionItem(latitude_deg=la, longitude_deg=lo, relative_altitude_m=alt,
                             is_fly_through=True, acceptance_radius_m=30.0,
                             vehicle_action=MissionItem.VehicleAction(0))
                 for la, lo, alt in WAYPOINTS]
        await mission.upload_mission(MissionPlan(items))
        got = (await mission.download_mission()).mission_items
        out["downloaded"] = [(i.latitude_deg, i.longitude_deg, i.relative_altitude_m) for i in got]
        out["home"] = await telemetry.home()
        await action.arm()
        await mission.start_mission()
        async for progress in mission.subscribe_mission_progress():
            out["progress"] = (progress.current, progress.total)
            break
        await mission.set_current_mission_item(3)
        await action.return_to_launch()
        await action.hold()
    return out


def test_mavsdk_discovers_reads_params_uploads_downloads_arms_starts_and_rtls():
    with demo_server() as gcs_port:
        out = asyncio.run(asyncio.wait_for(_session(gcs_port), timeout=45))
    assert out["cruise_before"] == 23.0 and out["cruise_after"] == 25.0
    assert out["param_count"] >= 15
    assert len(out["downloaded"]) == len(WAYPOINTS)
    for (la, lo, alt), (la2, lo2, alt2) in zip(WAYPOINTS, out["downloaded"]):
        assert abs(la - la2) < 1e-6 and abs(lo - lo2) < 1e-6 and abs(alt - alt2) < 1e-3
    assert abs(out["home"].latitude_deg - 63.4305) < 1e-6
    assert out["progress"][1] == len(WAYPOINTS)
