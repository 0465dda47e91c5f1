"""Real UDP: an unchanged pymavlink ``mavutil`` GCS in this process against the real vehicle
(bridge and companion started by the harness's ``sitl`` fixture, over the home of MISSION_6).

Every wait is on a message within ``WAIT_S`` of the simulated time the vehicle reports
(``time_boot_ms``), with a wall-clock guard only against a hang; never on sleeps.
"""
from __future__ import annotations

import time

import contract.mavlink  # noqa: F401  (MAVLINK20 before pymavlink.mavutil loads)
import pytest
from pymavlink import mavutil

from tests.gcs_fake import HOME, MISSION_6, M

SECOND_MISSION = [
    (M.MAV_CMD_NAV_WAYPOINT, 3, 0, 25, 0, 0, 63.4500, 10.3000, 150.0),
    (M.MAV_CMD_NAV_LOITER_TIME, 3, 30, 0, 60, 0, 63.4550, 10.3100, 150.0),
    (M.MAV_CMD_DO_JUMP, 2, 0, 2, 0, 0, 0.0, 0.0, 0.0),
    (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 2, 0, 0, 0, 0, 0.0, 0.0, 0.0),
]
WAIT_S = 5.0           # simulated seconds for each answer
WALL_GUARD_S = 60.0


def _scenario(tmp_path):
    """MISSION_6's home and first waypoint as a mission file: the vehicle starts over home."""
    cmd, frame, *_, lat, lon, alt = MISSION_6[0]
    path = tmp_path / "home.waypoints"
    path.write_text("QGC WPL 110\n"
                    f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]}\t{HOME[1]}\t{HOME[2]}\t1\n"
                    f"1\t0\t{frame}\t{cmd}\t0\t0\t0\t0\t{lat}\t{lon}\t{alt}\t1\n")
    return path


@pytest.fixture
def vehicle(sitl, tmp_path):
    gcs = sitl(_scenario(tmp_path), controller="pid", estimator="none")
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs.pair.gcs_port}",
                                      source_system=255, source_component=190)
    try:
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # heard
        yield conn
    finally:
        conn.close()


def _recv(conn, kinds, condition=lambda m: True):
    """The first message of a type in ``kinds`` for which ``condition`` holds, within WAIT_S of
    simulated time (counted from the first time stamp received in this wait)."""
    start_ms, wall0 = None, time.monotonic()
    while True:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is not None:
            if msg.get_type() in kinds and condition(msg):
                return msg
            t = getattr(msg, "time_boot_ms", None)
            if t is not None:
                start_ms = t if start_ms is None else start_ms
                assert t - start_ms <= WAIT_S * 1000, f"no {kinds} within {WAIT_S} s simulated"
        assert time.monotonic() - wall0 < WALL_GUARD_S, f"no {kinds}: wall-clock guard"


def _upload(conn, specs, legacy):
    conn.mav.mission_count_send(1, 1, len(specs))
    while True:
        msg = _recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        cmd, frame, p1, p2, p3, p4, lat, lon, alt = specs[msg.seq]
        if legacy:
            conn.mav.mission_item_send(1, 1, msg.seq, frame, cmd, 0, 1, p1, p2, p3, p4,
                                       lat, lon, alt)
        else:
            scale = 1e7 if frame == 3 else 1
            conn.mav.mission_item_int_send(1, 1, msg.seq, frame, cmd, 0, 1, p1, p2, p3, p4,
                                           int(round(lat * scale)), int(round(lon * scale)), alt)


def _download(conn):
    conn.mav.mission_request_list_send(1, 1)
    count = _recv(conn, ["MISSION_COUNT"]).count
    items = []
    for seq in range(count):
        conn.mav.mission_request_int_send(1, 1, seq)
        items.append(_recv(conn, ["MISSION_ITEM_INT"], lambda m, s=seq: m.seq == s))
    conn.mav.mission_ack_send(1, 1, 0)
    return items


def _command(conn, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    return _recv(conn, ["COMMAND_ACK"], lambda m: m.command == command).result


def test_pymavlink_gcs_uploads_downloads_sets_param_arms_and_starts(vehicle):
    conn = vehicle
    hb = _recv(conn, ["HEARTBEAT"], lambda m: m.get_srcSystem() == 1)
    assert hb.type == M.MAV_TYPE_FIXED_WING
    assert conn.target_system == 1 and hb.get_srcComponent() == 1

    assert _upload(conn, MISSION_6, legacy=False) == M.MAV_MISSION_ACCEPTED
    got = _download(conn)
    assert [(i.command, i.x, i.y) for i in got] == [
        (c, int(round(la * (1e7 if f == 3 else 1))), int(round(lo * (1e7 if f == 3 else 1))))
        for c, f, *_, la, lo, _alt in MISSION_6]

    assert _upload(conn, SECOND_MISSION, legacy=True) == M.MAV_MISSION_ACCEPTED
    got = _download(conn)
    assert [i.command for i in got] == [s[0] for s in SECOND_MISSION]
    assert abs(got[1].x * 1e-7 - 63.4550) < 1e-5 and got[1].param1 == 30
    assert got[2].param1 == 0 and got[2].param2 == 2

    conn.mav.param_set_send(1, 1, b"AIRSPEED_CRUISE", 25.0, M.MAV_PARAM_TYPE_REAL32)
    value = _recv(conn, ["PARAM_VALUE"], lambda m: m.param_id == "AIRSPEED_CRUISE")
    assert value.param_value == 25.0

    assert _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert _command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10) == \
        M.MAV_RESULT_ACCEPTED
    hb = _recv(conn, ["HEARTBEAT"], lambda m: m.get_srcComponent() == 1 and m.custom_mode == 10)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert mavutil.mode_string_v10(hb) == "AUTO"
