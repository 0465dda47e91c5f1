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
FAILSAFE_LINE = re.compile(r"t=(?P<t>[\d.]+) s: no actuator command for ([\d.]+) s: "
                           r"failsafe engaged")
#: "sim_bridge: frame 4321 (t=36.008 s): no lockstep answer after 20 re-sends; ..."
LOCKSTEP_TIMEOUT_LINE = re.compile(r"frame (\d+) \(t=(?P<t>[\d.]+) s\): no lockstep answer")
#: "sim_bridge: t=40.125 s: actuator commands are back: failsafe released"
RELEASED_LINE = re.compile(r"t=(?P<t>[\d.]+) s: actuator commands are back: failsafe released")
#: items of the default mission after which the companion is killed (waypoint 2: the 3rd item)
KILL_AFTER = 2


def _wait_bridge_line(pair, pattern: re.Pattern, wall_s: float, since: int = 0) -> re.Match:
    """Waits (to pace the test only: the bounds use the log) for the bridge's stderr line
    matching ``pattern`` among its lines from number ``since`` on, up to ``wall_s`` wall seconds
    (the bridge paces itself by the wall clock once the companion is gone)."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        for line in pair.bridge.stderr[since:]:
            m = pattern.search(line)
            if m:
                return m
        time.sleep(0.05)
    raise AssertionError(f"no bridge line {pattern.pattern!r} in {wall_s} s: "
                         f"{''.join(pair.bridge.stderr[-10:])}")


def _last_before(lines: list[str], pattern: re.Pattern, t_s: float) -> tuple[int, re.Match]:
    """(index, match) of the last of ``lines`` matching ``pattern`` whose simulated time (its
    group "t") is before ``t_s``: the bridge's frames only go forward, so its lines are in the
    order of their times."""
    found = [(i, m) for i, m in enumerate(map(pattern.search, lines))
             if m and float(m.group("t")) < t_s]
    assert found, f"no bridge line {pattern.pattern!r} before t={t_s} s: {''.join(lines[-10:])}"
    return found[-1]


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
    # bridge names that frame when it gives up on it (lockstep timeout), then the kill. The
    # waits only pace the test (a line collected late from before the stop may end one early);
    # which lines are the stop's is decided at the end, from the whole stderr (_last_before)
    since = len(gcs.pair.bridge.stderr)
    os.kill(gcs.pids[0], signal.SIGSTOP)
    _wait_bridge_line(gcs.pair, LOCKSTEP_TIMEOUT_LINE, wall_s=60, since=since)
    gcs.kill_companion()
    _wait_bridge_line(gcs.pair, FAILSAFE_LINE, wall_s=20, since=since)
    first_log = gcs.log
    wall_kill = time.monotonic()

    gcs.restart_companion()
    print(f"stopped after the GCS saw sim {sim_seen:.2f} s, killed; new companion ready after "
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
    _assert_the_failsafe_followed_the_stop(gcs, sim_seen)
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


def _assert_the_failsafe_followed_the_stop(gcs, sim_seen: float) -> None:
    """With the pair stopped (the bridge's stderr complete): the stop's lockstep timeout and
    failsafe are the last such lines before the first frame the new companion received (its
    log's first HIL_SENSOR), whatever a loaded machine printed before the stop or after the
    restart, and however late the lines were collected."""
    first_new = next(iter(open_log(gcs.log).json_messages("/mavlink/in/HIL_SENSOR")))[1]
    t_new = first_new["time_usec"] * 1e-6
    lines = gcs.pair.bridge.stderr
    i_stood, stood = _last_before(lines, LOCKSTEP_TIMEOUT_LINE, t_new)
    i_engaged, m = _last_before(lines, FAILSAFE_LINE, t_new)
    engaged_t, silent_s = float(m.group("t")), float(m.group(2))
    assert i_stood < i_engaged
    # released by the new companion's commands, not before
    released = [RELEASED_LINE.search(line) for line in lines[i_engaged:]]
    assert any(r and float(r.group("t")) >= t_new for r in released), lines[i_engaged:]
    # the bridge waited 0.5 s of simulated time (its failsafe.timeout_s) after the last command
    assert silent_s <= 1.0
    # ... and that last command was the stopped companion's answer to the frame before the one
    # the bridge stood at (t to 3 decimals, the silence to 2), after the telemetry the GCS saw
    k, stood_t = int(stood.group(1)), float(stood.group("t"))
    last_command_t = stood_t * (k - 1) / k
    assert abs((engaged_t - silent_s) - last_command_t) <= 0.006, (engaged_t, silent_s, stood_t)
    assert sim_seen <= stood_t
    print(f"stopped at sim {last_command_t:.3f} s (the GCS saw {sim_seen:.2f} s); bridge "
          f"failsafe engaged at t={engaged_t:.3f} s, {silent_s:.2f} s after the last command; "
          f"the new companion's first frame t={t_new:.3f} s")


def test_the_stops_lines_are_found_among_stale_and_later_ones():
    """What the old offset could not tell apart: a lockstep timeout under load just before the
    stop (collected after the offset was read) and one after the restart; _last_before picks the
    stop's own lines by their simulated times against the new companion's first frame."""
    lines = ["sim_bridge: frame 9990 (t=83.250 s): no lockstep answer after 20 re-sends; ...\n",
             "sim_bridge: frame 9991 (t=83.258 s): companion answers again; back in lockstep\n",
             "sim_bridge: frame 10068 (t=83.900 s): no lockstep answer after 20 re-sends; ...\n",
             "sim_bridge: t=84.408 s: no actuator command for 0.51 s: failsafe engaged (...)\n",
             "sim_bridge: frame 10215 (t=85.125 s): companion answers again; back in lockstep\n",
             "sim_bridge: t=85.125 s: actuator commands are back: failsafe released\n",
             "sim_bridge: frame 10300 (t=85.833 s): no lockstep answer after 20 re-sends; ...\n"]
    i, stood = _last_before(lines, LOCKSTEP_TIMEOUT_LINE, 85.125)
    assert (i, stood.group(1)) == (2, "10068")
    i, engaged = _last_before(lines, FAILSAFE_LINE, 85.125)
    assert (i, engaged.group("t")) == (3, "84.408")
