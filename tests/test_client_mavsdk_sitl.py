"""MAVSDK-Python 4 (native library, unchanged) flies the default mission through ``mpflight sitl``.

Issue 8, item 5. ``mpflight sitl`` (lockstep, MAVLink numbering: item 0 is the first item to
fly) sends its telemetry to the port where MAVSDK listens (``udpin://``). MAVSDK discovers the
vehicle, reads parameters, imports the shipped ``missions/default.plan`` with its own
``mission_raw.import_qgroundcontrol_mission`` (and reads ``default.waypoints`` with its WPL
importer, compared, not flown), uploads the .plan's items, downloads it and compares, arms,
starts the mission, follows ``mission_raw`` progress to the end (the mission's last item is
RTL: complete over home), switches to RTL with ``action.return_to_launch`` and sees the vehicle
circle over home. Then the companion's MCAP log says what MAVSDK sent.

Waits are on MAVSDK's own replies and on the simulated time the vehicle reports (ATTITUDE
``time_boot_ms``, which MAVSDK gives as ``timestamp_us``); wall-clock timeouts only guard
against a hang. In lockstep, simulated time runs as fast as the pair goes (several times real
time here), while MAVSDK's timeouts are wall clock: the vehicle answers within milliseconds.
"""
from __future__ import annotations

import asyncio

from mavsdk.asyncio.plugins.action import ActionAsync   # the `clients` extra
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.flight.mission_files import load_mission
from tests.clients_sitl import (PLAN, RTL_WATCH_S, WAYPOINTS, check_flight_commands,
                                check_over_home, check_upload, describe, describe_acks, gcs_sent,
                                mavsdk_system, sitl_process, vehicle_sent)
from tests.gcs_fake import free_udp_port

#: wall-clock guard of the whole MAVSDK session (the flight is about 210 s simulated)
SESSION_WALL_S = 900


def _sim_s(att) -> float:
    return att.timestamp_us * 1e-6


async def _collect(gen, sink: list) -> None:
    async for value in gen:
        sink.append(value)


async def _wait_for(what: str, cond, period_s: float = 0.05, timeout_s: float = SESSION_WALL_S):
    """Poll ``cond()`` (a state check on what the subscriptions collected) until true."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not cond():
        assert loop.time() < end, f"MAVSDK: {what} not seen within {timeout_s:g} s wall"
        await asyncio.sleep(period_s)


async def _session(gcs_port: int) -> dict:
    out: dict = {}
    async with mavsdk_system(gcs_port, timeout_s=60.0) as system:
        param, raw = ParamAsync(system), MissionRawAsync(system)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        texts, progress, attitude, positions = [], [], [], []
        tasks = [asyncio.ensure_future(_collect(gen, sink)) for gen, sink in (
            (telemetry.subscribe_status_text(), texts),
            (raw.subscribe_mission_progress(), progress),
            (telemetry.subscribe_attitude_euler(), attitude),
            (telemetry.subscribe_position(), positions))]
        try:
            out["params"] = {p.name: p.value for p in (await param.get_all_params()).float_params}
            out["cruise"] = await param.get_param_float("AIRSPEED_CRUISE")
            imported = await raw.import_qgroundcontrol_mission(str(PLAN))
            items = list(imported.mission_items)
            out["imported"] = items
            out["imported_wpl"] = list(
                (await raw.import_mission_planner_mission(str(WAYPOINTS))).mission_items)
            await raw.upload_mission(items)
            out["downloaded"] = list(await raw.download_mission())
            out["home"] = await telemetry.home()
            await action.arm()
            await raw.start_mission()
            await _wait_for("mission complete",
                            lambda: any("Mission complete" in t.text for t in texts))
            out["progress"] = [(p.current, p.total) for p in progress]
            out["finished"] = await raw.is_mission_finished()
            await _wait_for("attitude", lambda: attitude)
            t_rtl = _sim_s(attitude[-1])
            n_pos = len(positions)
            await action.return_to_launch()
            await _wait_for(f"{RTL_WATCH_S:g} s simulated after RTL",
                            lambda: _sim_s(attitude[-1]) - t_rtl >= RTL_WATCH_S)
            out["rtl_positions"] = positions[n_pos:]
        finally:
            for task in tasks:
                task.cancel()
    return out


def test_mavsdk_flies_the_default_plan_through_mpflight_sitl(tmp_path):
    client_port = free_udp_port()
    with sitl_process(tmp_path, client_port) as sitl:
        out = asyncio.run(asyncio.wait_for(_session(client_port), timeout=SESSION_WALL_S))
    mission = load_mission(PLAN)
    # parameters: the vehicle's whole table (docs/gcs.md), read as floats
    assert len(out["params"]) == 19 and out["cruise"] == 23.0
    # MAVSDK's own .plan importer: 7 items, item 0 the first waypoint (no home item)
    imported, downloaded = out["imported"], out["downloaded"]
    assert len(imported) == len(mission.items) == 7
    for ours, theirs in zip(mission.items, imported):
        assert theirs.command == ours.command and theirs.frame == ours.frame
        assert abs(theirs.x - round(ours.x * 1e7)) <= 1 and abs(theirs.y - round(ours.y * 1e7)) <= 1
    # its WPL importer reads default.waypoints as the same items after the file's home row 0,
    # which it keeps for a vehicle that is not ArduPilot: uploaded without --home-item, that
    # row would be flown as a first waypoint at home's AMSL altitude (docs/gcs.md)
    wpl = [(i.command, i.frame, i.x, i.y, i.z) for i in out["imported_wpl"]]
    assert wpl[0] == (16, 0, round(mission.home_lat * 1e7), round(mission.home_lon * 1e7),
                      mission.home_alt)
    assert wpl[1:] == [(i.command, i.frame, i.x, i.y, i.z) for i in imported]
    # the download gives back what was uploaded (seq, command, frame, position, params)
    def fields(i):
        return (i.seq, i.command, i.frame, i.x, i.y, i.z, i.param1, i.param2, i.param3, i.param4,
                i.autocontinue)
    assert [fields(i) for i in downloaded] == [fields(i) for i in imported]
    assert abs(out["home"].latitude_deg - mission.home_lat) < 1e-6
    # progress to the end: every item became current, the last one (RTL) included
    currents = [c for c, total in out["progress"] if total == 7]
    assert set(range(7)) <= set(currents), out["progress"]
    assert out["progress"][-1] == (7, 7) and out["finished"], out["progress"]
    # after RTL the vehicle circles over home
    rtl = out["rtl_positions"]
    check_over_home((mission.home_lat, mission.home_lon),
                    [(p.latitude_deg, p.longitude_deg) for p in rtl])
    # what MAVSDK sent, from the companion's log, and what the vehicle answered
    sent, answered = gcs_sent(sitl.log), vehicle_sent(sitl.log)
    print("MAVSDK sent:", describe(sent))
    print("vehicle answered MAVSDK:", describe_acks(answered))
    print("MAVSDK mission progress:", out["progress"], "finished:", out["finished"])
    assert "PARAM_REQUEST_LIST" in {m.get_type() for _, m in sent}
    check_upload(sent, [(i.command, i.frame, i.x, i.y, i.z) for i in imported])
    # PX4's mode encoding, which MAVSDK uses for a generic autopilot: DO_SET_MODE main mode 4
    # (AUTO) with sub-mode 4 (MISSION) to start, 5 (RTL) to return; the vehicle reads them as
    # ArduPlane's AUTO (10) and RTL (11) (docs/gcs.md)
    check_flight_commands(sent, answered, [("MAV_CMD_COMPONENT_ARM_DISARM", (1,)),
                                           ("MAV_CMD_DO_SET_MODE", (1, 4, 4)),
                                           ("MAV_CMD_DO_SET_MODE", (129, 4, 5))])
