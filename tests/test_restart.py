"""A companion SIGKILLed mid-mission and started again on the same ports and vehicle state
(issue 8, Done-when: "SIGKILL of the companion mid-mission ..."): the bridge's failsafe engages
within 1 s of simulated time, the new companion resumes at the current item and completes the
mission, and both MCAP logs are readable (the killed one by the streaming reader and after
``companion.logread.recover``). One full default-mission flight in lockstep (about 2-4 min wall).
"""
from __future__ import annotations

import json
import os
import re
import signal
import time

from mcap.reader import make_reader

from companion.flight.mission_files import load_mission
from companion.logread import open_log, recover
from companion.store import FILE_NAME
from mpflight.harness import DEFAULT_MISSION

#: "sim_bridge: t=12.342 s: no actuator command for 0.51 s: failsafe engaged (...)"
FAILSAFE_LINE = re.compile(r"t=([\d.]+) s: no actuator command for ([\d.]+) s: failsafe engaged")
#: "sim_bridge: frame 4321 (t=36.008 s): no lockstep answer after 20 re-sends; ..."
LOCKSTEP_TIMEOUT_LINE = re.compile(r"frame (\d+) \(t=([\d.]+) s\): no lockstep answer")
#: items of the default mission after which the companion is killed (waypoint 2: the 3rd item)
KILL_AFTER = 2


def _wait_bridge_line(pair, pattern: re.Pattern, wall_s: float, since: int = 0) -> re.Match:
    """The bridge's stderr line matching ``pattern`` among its lines from number ``since`` on
    (an earlier line, e.g. a lockstep timeout under load before the one waited for, does not
    count), waited for up to ``wall_s`` wall seconds (the bridge paces itself by the wall clock
    once the companion is gone)."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        for line in pair.bridge.stderr[since:]:
            m = pattern.search(line)
            if m:
                return m
        time.sleep(0.05)
    raise AssertionError(f"no bridge line {pattern.pattern!r} in {wall_s} s: "
                         f"{''.join(pair.bridge.stderr[-10:])}")


def _stored(gcs) -> dict:
    return json.loads((gcs.logs[0].with_suffix(".state") / FILE_NAME).read_text())


def test_sigkill_mid_mission_then_restart_resumes_and_completes(sitl):
    items = load_mission(DEFAULT_MISSION).items
    last = len(items) - 1                 # the RTL: "Mission complete" over home
    gcs = sitl(seed=4)
    gcs.fly(DEFAULT_MISSION)
    gcs.wait_waypoint(KILL_AFTER, max_dist=60, timeout=150)
    gcs.wait_message("MISSION_CURRENT", lambda m: m.seq == KILL_AFTER + 1, timeout=10)
    stored = _stored(gcs)                 # written before the MISSION_CURRENT went out
    assert (stored["current"], stored["armed"], stored["mode"]) == (KILL_AFTER + 1, True, "AUTO")
    assert len(stored["mission"]) == len(items) and stored["clean_exit"] is False

    gcs.wait_message("ATTITUDE", timeout=1)      # a simulated time the companion had reached
    sim_seen = gcs.sim_time_s
    # stopped first, the lockstep stands still where the companion stopped answering, whatever
    # the load (killed at once, the lockstep would run on for as long as the signal took): the
    # bridge names that frame when it gives up on it (lockstep timeout), then the kill
    stopped_at = len(gcs.pair.bridge.stderr)     # only lines after the stop count
    os.kill(gcs.pids[0], signal.SIGSTOP)
    frame, stood_t = _wait_bridge_line(gcs.pair, LOCKSTEP_TIMEOUT_LINE, wall_s=60,
                                       since=stopped_at).groups()
    gcs.kill_companion()
    m = _wait_bridge_line(gcs.pair, FAILSAFE_LINE, wall_s=20, since=stopped_at)
    engaged_t, silent_s = float(m.group(1)), float(m.group(2))
    # the bridge waited 0.5 s of simulated time (its failsafe.timeout_s) after the last command
    assert silent_s <= 1.0
    # ... and that last command was the stopped companion's answer to the frame before the one
    # the bridge stood at (t to 3 decimals, the silence to 2), after the telemetry the GCS saw
    k = int(frame)
    last_command_t = float(stood_t) * (k - 1) / k
    assert abs((engaged_t - silent_s) - last_command_t) <= 0.006, (engaged_t, silent_s, stood_t)
    assert sim_seen <= float(stood_t)
    first_log = gcs.log
    wall_kill = time.monotonic()

    gcs.restart_companion()
    print(f"stopped at sim {last_command_t:.3f} s (the GCS saw {sim_seen:.2f} s), killed; "
          f"bridge failsafe engaged at t={engaged_t:.3f} s, "
          f"{silent_s:.2f} s after the last command; new companion ready after "
          f"{time.monotonic() - wall_kill:.1f} s wall")
    cur = gcs.wait_message("MISSION_CURRENT", timeout=10, what="MISSION_CURRENT after restart")
    assert cur.seq == KILL_AFTER + 1
    # queued at start-up, so it came with the first HEARTBEAT the restart waited for
    assert "Restored 7 mission items: resuming AUTO at item 3" in gcs.client.statustexts
    gcs.client.reached.clear()
    served = gcs.download_mission()
    assert [(it.command, it.frame) for it in served] == [(it.command, it.frame) for it in items]
    assert all(abs(a.x - b.x) < 1e-6 and abs(a.y - b.y) < 1e-6 and abs(a.z - b.z) < 1e-3
               for a, b in zip(served, items) if b.command == 16)
    for n in range(KILL_AFTER + 1, last + 1):
        gcs.wait_waypoint(n, timeout=150)
    assert gcs.client.reached == list(range(KILL_AFTER + 1, last + 1))
    gcs.wait_statustext(r"^Mission complete$", timeout=60)
    print(f"resumed at item {KILL_AFTER + 1}, reached {gcs.client.reached}, mission complete "
          f"at sim {gcs.sim_time_s:.1f} s")
    back = _wait_bridge_line(gcs.pair, re.compile(r"failsafe released"), wall_s=5,
                             since=stopped_at)
    assert back is not None

    # the killed companion's log: readable by streaming, and recoverable into an indexed one
    killed = open_log(first_log)
    assert killed.info.damaged and killed.info.message_count > 1000
    # the writer flushes once a second of wall time: the recovered part ends shortly before the
    # kill, after the companion had flown on to item 2 at least
    currents = [m["current"] for _, m in killed.json_messages("/mission/state")]
    assert max(currents) >= KILL_AFTER
    fixed = first_log.with_name("recovered.mcap")
    recover(first_log, fixed)
    with open(fixed, "rb") as f:
        topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
    assert {"/mavlink/in/raw", "/mavlink/out/raw", "/mission/state"} <= topics
    # the new companion's log: complete, with the restore event and the stored state attached
    gcs.pair.stop()
    with open(gcs.log, "rb") as f:
        reader = make_reader(f)
        events = [json.loads(msg.data)
                  for _, _, msg in reader.iter_messages(topics=["/companion/event"])]
        attachments = [a.name for a in reader.iter_attachments()]
    assert events[0]["event"] == "state_restored" and events[0]["clean_exit"] is False
    assert FILE_NAME in attachments
    assert _stored(gcs)["clean_exit"] is True
    # determinism: the restarted companion's log replays byte for byte from its inbound
    # frames and the stored state it started from (attached to the log)
    from companion.replay import replay
    result = replay(str(gcs.log))
    assert result.matches, result.difference and result.difference.describe()
    assert result.compared > 10_000
