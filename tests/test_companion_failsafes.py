"""The companion's lost-GCS failsafe (FS_GCS_ACTION / FS_GCS_TIMEOUT, in simulation time; in
process against the real bridge frame loop) and lost-bridge detection (wall clock; the real
companion process fed HIL_SENSOR frames by the test, which then falls silent)."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

import contract.mavlink as contract
from companion.flight.mission_files import load_mission
from companion.link.endpoint import Parser
from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

HZ = 120
TIMEOUT_S = 2.0
#: the companion's lost-bridge timeout (wall clock): a stall of the test's sender this long
#: would be a loss the test did not make; the silence lasts it plus 3.5 s
BRIDGE_TIMEOUT_S = 1.0


def _heartbeat():
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    raw = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
    (received,) = Parser().parse(raw)
    return raw, received.msg


def _texts(sent) -> list[str]:
    p = Parser()
    return [r.msg.text for peer, f in sent if peer == "gcs" for r in p.parse(f)
            if r.msg.get_type() == "STATUSTEXT"]


def _fly(action: int, heartbeats: bool = True):
    """1 s with a GCS HEARTBEAT every 0.25 s, then silence until the loss, then one HEARTBEAT.
    Returns (core, sim us of the last heartbeat, sim us of the loss, statustexts)."""
    mission = load_mission(DEFAULT_MISSION)
    sc, fdm, enc, link = bridge_for(mission, seed=2)
    core = started_core(mission)
    assert core.registry.set("FS_GCS_TIMEOUT", TIMEOUT_S) is None
    assert core.registry.set("FS_GCS_ACTION", action) is None
    raw, hb = _heartbeat()
    sent, k, last_hb = [], 0, None
    for _ in range(4):
        if heartbeats:
            sent += core.handle(raw, hb, "gcs")
            last_hb = core.now_us
        sent += run_frames(core, fdm, enc, link, HZ // 4, first=k)
        k += HZ // 4
    lost_at = None
    while k < 6 * HZ and lost_at is None:
        sent += run_frames(core, fdm, enc, link, 1, first=k)
        if core.counters["gcs_lost"]:
            lost_at = core.now_us
        k += 1
    if lost_at is not None:
        sent += core.handle(raw, hb, "gcs")
        sent += run_frames(core, fdm, enc, link, 12, first=k)
    return core, last_hb, lost_at, _texts(sent)


@pytest.mark.parametrize("action, mode", [(0, "AUTO"), (1, "RTL")])
def test_lost_gcs_after_the_timeout_in_sim_time_then_regained(action, mode):
    core, last_hb, lost_at, texts = _fly(action)
    assert lost_at is not None
    # measured in simulation time; the check runs every control step (50 ms)
    silence_s = (lost_at - last_hb) * 1e-6
    assert TIMEOUT_S < silence_s <= TIMEOUT_S + 0.05 + 1 / HZ
    what = "RTL" if action else "continuing"
    assert f"GCS lost: no heartbeat for 2 s, {what}" in texts
    assert core.nav.vehicle.mode.name == mode           # RTL stays after the GCS is back
    assert texts[-1] == f"GCS regained, mode {mode}"
    assert core.gcs_loss.losses == 1 and not core.gcs_loss.lost


def test_no_gcs_ever_seen_is_no_lost_gcs():
    core, _, lost_at, texts = _fly(1, heartbeats=False)
    assert lost_at is None and core.nav.vehicle.mode.name == "AUTO"
    assert not any("GCS" in t for t in texts)


def _hil_sensor(mav, t_us: int) -> bytes:
    return mav.hil_sensor_encode(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1000.0,
                                 2.0, 100.0, 15.0, 0x1FFF, 0).pack(mav)


def test_lost_bridge_is_reported_heartbeats_go_on_and_frames_pick_up_again(tmp_path):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.005)
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "--bridge-port", "127.0.0.1:0", "--gcs-port",
         "127.0.0.1:0", "--gcs-target", f"127.0.0.1:{gcs.getsockname()[1]}",
         "--controller", "pid", "--estimator", "none", "--log", str(tmp_path / "lost.mcap"),
         "--no-state", "--bridge-timeout", str(BRIDGE_TIMEOUT_S)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bridge = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ready = dict(kv.split("=", 1) for kv in proc.stdout.readline().split()[1:])
        target = ("127.0.0.1", int(ready["bridge"]))
        mav = mavlink2.MAVLink(None, srcSystem=contract.SYSTEM_ID,
                               srcComponent=contract.COMP_SENSORS)
        parser = Parser()
        seen: list[tuple[float, object]] = []

        def listen(seconds: float, t_us: int | None = None) -> int | None:
            """Receive for ``seconds`` of wall time, sending a frame every 10 ms if ``t_us``."""
            start = time.monotonic()
            end, sent_us = start + seconds, 0
            while time.monotonic() < end:
                # one 10 ms frame per 10 ms of wall time (sim time runs at real time)
                while t_us is not None and sent_us <= (time.monotonic() - start) * 1e6:
                    bridge.sendto(_hil_sensor(mav, t_us), target)
                    t_us += 10_000
                    sent_us += 10_000
                try:
                    data = gcs.recv(65535)
                except socket.timeout:
                    continue
                seen.extend((time.monotonic(), r.msg) for r in parser.parse(data))
            return t_us

        t_us = listen(1.0, 1_000_000)
        silent_from = time.monotonic()
        listen(BRIDGE_TIMEOUT_S + 3.5)                    # the bridge falls silent
        back_at = time.monotonic()
        listen(2.5, t_us)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        bridge.close()
        gcs.close()
    assert proc.returncode == 0, err

    kinds = [(t, m.get_type(), m) for t, m in seen]
    lost = [i for i, (_, k, m) in enumerate(kinds) if k == "STATUSTEXT"
            and m.text.startswith("Bridge lost")]
    back = [i for i, (_, k, m) in enumerate(kinds) if k == "STATUSTEXT"
            and m.text.startswith("Bridge regained after ")]
    texts = [m.text for _, k, m in kinds if k == "STATUSTEXT"]
    assert len(lost) == 1 and len(back) == 1 and lost[0] < back[0], texts
    # the timeout plus the loop's 0.2 s poll; up to 1 s more on a loaded machine (the last frame
    # left up to 10 ms before silent_from)
    assert BRIDGE_TIMEOUT_S - 0.02 <= kinds[lost[0]][0] - silent_from <= BRIDGE_TIMEOUT_S + 1.2
    assert kinds[back[0]][0] >= back_at
    # in the order sent: while the bridge is lost the wall-clock heartbeat goes on (1 Hz, at
    # least 2 in the 2.3-3.3 s between the notices) and says CRITICAL; after it is regained the
    # streams run on simulation time again (1 Hz HEARTBEAT), no longer CRITICAL
    beats = [m for _, k, m in kinds[lost[0]:back[0]] if k == "HEARTBEAT"]
    assert len(beats) >= 2 and all(m.system_status == mavlink2.MAV_STATE_CRITICAL for m in beats)
    after = [m for _, k, m in kinds[back[0]:] if k == "HEARTBEAT"]
    assert after and all(m.system_status != mavlink2.MAV_STATE_CRITICAL for m in after)
    assert "bridge_lost=1" in err
    # the wall-clock observations are logged as inputs: the log still replays byte for byte
    from companion.replay import replay
    result = replay(str(tmp_path / "lost.mcap"))
    assert result.matches, result.difference and result.difference.describe()
    assert result.compared > 100      # every frame sent, the lost-bridge notices included
