"""The companion core in process against the real bridge frame loop (no UDP): lockstep answers,
re-sent and stale frames, hold-until-start, and truth never reaching control."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

import contract.mavlink as contract
from companion.flight.mission_files import load_mission
from companion.link.endpoint import Parser
from companion.wind_source import make_wind_source
from tests.inprocess_loop import DEFAULT_MISSION, bridge_for, run_frames, started_core

FRAMES = 600   # 5 s at 120 Hz


@pytest.fixture(scope="module")
def mission():
    return load_mission(DEFAULT_MISSION)


def _decode(frames):
    p = Parser()
    return [r.msg for _, f in frames for r in p.parse(f)]


def test_one_lockstep_answer_per_frame_with_echoed_time_and_armed_flag(mission):
    sc, fdm, enc, link = bridge_for(mission, seed=3)
    core = started_core(mission, wind=make_wind_source("mhe"))
    sent = run_frames(core, fdm, enc, link, FRAMES)
    answers = _decode([s for s in sent if s[0] == "bridge"])
    assert len(answers) == FRAMES
    from sim_bridge.frames import frame_time_us
    assert [a.time_usec for a in answers] == [frame_time_us(k, sc.physics_rate_hz) for k in range(FRAMES)]
    assert all(a.get_type() == "HIL_ACTUATOR_CONTROLS" for a in answers)
    assert all(a.flags == contract.LOCKSTEP_FLAG for a in answers)
    assert all(a.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED for a in answers)
    controls = [tuple(a.controls[:4]) for a in answers]
    # the command changes only every 6th frame (autopilot at 20 Hz, held between)
    changes = [k for k in range(1, FRAMES) if controls[k] != controls[k - 1]]
    assert changes and all(k % 6 == 0 for k in changes)
    assert all(-1 <= c[0] <= 1 and -1 <= c[1] <= 1 and -1 <= c[2] <= 1 and 0 <= c[3] <= 1
               for c in controls)
    gcs = {m.get_type() for m in _decode([s for s in sent if s[0] == "gcs"])}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "WIND_COV",
            "NAV_CONTROLLER_OUTPUT", "SYS_STATUS", "MISSION_CURRENT"} <= gcs


def test_resent_frame_gets_the_same_bytes_and_an_old_frame_nothing(mission):
    sc, fdm, enc, link = bridge_for(mission)
    core = started_core(mission)
    run_frames(core, fdm, enc, link, 10)
    last = [r for r in Parser().parse(link.datagram) if r.msg.get_type() == "HIL_SENSOR"][0]
    first_answer = core._answer
    again = core.handle(last.raw, last.msg, "bridge")
    assert again == [("bridge", first_answer)]
    old = last.msg
    old.time_usec -= 8333
    assert core.handle(old.pack(mavlink2.MAVLink(None, 1, 200)), old, "bridge") == []
    assert core.counters["stale_frames"] == 1 and core.counters["resent_frames"] == 1


def test_hold_until_start_answers_nothing_until_the_mission_starts(mission):
    from companion.controllers import PidController
    from companion.core import Core, CoreConfig

    sc, fdm, enc, link = bridge_for(mission)
    core = Core(PidController(), CoreConfig(hold_until_start=True))
    sent = run_frames(core, fdm, enc, link, 3)
    assert [s for s in sent if s[0] == "bridge"] == []
    core.nav.load_mission(list(mission.items))
    core.nav.start_mission(0, len(mission.items) - 1)
    sent = run_frames(core, fdm, enc, link, 3, first=3)
    assert len([s for s in sent if s[0] == "bridge"]) == 3


def test_truth_messages_change_no_outbound_byte(mission):
    """Feeding bogus truth (component 201) on top of the same sensor stream changes nothing."""
    def run(with_truth: bool):
        sc, fdm, enc, link = bridge_for(mission, seed=4)
        core = started_core(mission, wind=make_wind_source("mhe"))
        mav = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_TRUTH)

        def inject(k):
            if not with_truth:
                return []
            m = mavlink2.MAVLink_wind_cov_message(k, 30.0, -30.0, 5.0, 0, 0, 0, 0, 0)
            q = mavlink2.MAVLink_hil_state_quaternion_message(
                k, [0.0, 1.0, 0.0, 0.0], 3, 3, 3, 0, 0, 0, 999, 999, 999, 0, 0, 0, 0, 0)
            return [(m.pack(mav), m), (q.pack(mav), q)]
        return run_frames(core, fdm, enc, link, 240, inject=inject)
    assert run(True) == run(False)


def test_a_failing_control_step_holds_the_last_command_and_keeps_answering(mission):
    class Broken:
        name = "broken"
        calls = 0

        def step(self, *args):
            Broken.calls += 1
            if Broken.calls > 3:
                raise RuntimeError("boom")
            return [0.1, -0.6, 0.0, 0.7], []

    sc, fdm, enc, link = bridge_for(mission)
    core = started_core(mission, controller=Broken())
    sent = run_frames(core, fdm, enc, link, 60)
    answers = _decode([s for s in sent if s[0] == "bridge"])
    assert len(answers) == 60
    assert all(tuple(a.controls[:4]) == tuple(answers[-1].controls[:4]) for a in answers[20:])
    assert abs(answers[-1].controls[0] - 0.1) < 1e-6
    assert core.counters["control_errors"] == 10 - 3
    texts = [m.text for m in _decode([s for s in sent if s[0] == "gcs"]) if m.get_type() == "STATUSTEXT"]
    assert sum("control step failed" in t for t in texts) == 1


def test_a_frame_with_impossible_sensor_values_is_still_answered_once(mission):
    """Zero static pressure (no air) in a HIL_SENSOR: the frame gets exactly one finite answer
    (lockstep goes on), the next good frame is answered as usual."""
    from companion.flight.wind import true_airspeed

    assert true_airspeed(100.0, 0.0, 288.0) != true_airspeed(100.0, 0.0, 288.0)   # NaN
    sc, fdm, enc, link = bridge_for(mission)
    core = started_core(mission, wind=make_wind_source("mhe"))
    run_frames(core, fdm, enc, link, 12)
    good = [r for r in Parser().parse(link.datagram) if r.msg.get_type() == "HIL_SENSOR"][0].msg
    bad = good
    bad.time_usec += 8333
    bad.abs_pressure, bad.temperature = 0.0, -300.0
    out = core.handle(bad.pack(mavlink2.MAVLink(None, 1, 200)), bad, "bridge")
    answers = _decode([o for o in out if o[0] == "bridge"])
    assert len(answers) == 1 and answers[0].time_usec == bad.time_usec
    assert all(-1 <= c <= 1 for c in answers[0].controls[:4])


def test_the_wind_estimator_gets_the_attitude_rates_and_gates_roll_manoeuvres(mission):
    """ATTITUDE's rollspeed reaches the wind estimator, so fixes taken while the aircraft rolls
    into the default mission's turns (faster than gate_roll_rate = 0.1 rad/s) are gated, as in
    the estimator study (docs/wind.md); a few, not most of them: at most a quarter (measured
    101 of 499 fixes; 100 of 500 before the descents followed the idle glide, when the bound,
    a fifth, sat on the measured value)."""
    sc, fdm, enc, link = bridge_for(mission, seed=2, wind_speed=6.0, wind_from=270.0)
    wind = make_wind_source("mhe")
    core = started_core(mission, wind=wind)
    run_frames(core, fdm, enc, link, 120 * 120)
    diag = wind.estimator.diagnostics
    assert all(math.isfinite(v) for v in core.meas.attitude_rates)
    assert 1 <= diag.gated <= 0.25 * diag.steps, (diag.gated, diag.steps)
    wind_ned, _, _ = wind.estimate()
    assert abs(wind_ned[1] - 6.0) < 0.5 and abs(wind_ned[0]) < 0.5     # still the 6 m/s westerly


class _SpyWind:
    """A wind source that records, per frame, whether the answer had already left when its
    ``on_frame`` ran (it estimates nothing: the core flies on calm air)."""
    name = "spy"

    def __init__(self):
        self.calls = 0

    def on_frame(self, meas, kinds):
        self.calls += 1

    def estimate(self):
        return None


def test_a_held_frame_is_answered_before_its_other_work_and_a_control_frame_after(mission):
    """``Core.answer`` returns the lone answer of a frame whose command is held (5 frames in
    6), before the wind estimator sees the frame and before the GCS streams (``complete``
    does them); on a control frame the estimator runs first (the step needs the frame), the
    streams still after. The
    outbound of answer + complete is what ``handle`` returns (tests/test_replay.py compares
    the companion process, which uses the split, with ``handle`` byte for byte)."""
    sc, fdm, enc, link = bridge_for(mission)
    wind = _SpyWind()
    core = started_core(mission, wind=wind)
    reference = started_core(mission, wind=_SpyWind())
    held = control = 0
    from_core = Parser()
    for k in range(120):
        enc.send_frame(k, fdm.state())
        for r in Parser().parse(link.datagram):
            if r.msg.get_type() != "HIL_SENSOR":
                assert core.handle(r.raw, r.msg, "bridge") == reference.handle(r.raw, r.msg,
                                                                               "bridge")
                continue
            before = wind.calls
            first = core.answer(r.raw, r.msg, "bridge")
            assert [peer for peer, _ in first] == ["bridge"]   # the streams wait
            if wind.calls == before:       # answered first: the work waits for complete()
                held += 1
            else:
                control += 1
            rest = core.complete()
            assert wind.calls == before + 1 and core._deferred is None
            assert first + rest == reference.handle(r.raw, r.msg, "bridge")
            for a in from_core.parse(first[0][1]):
                fdm.set_controls(list(a.msg.controls[:4]))
        fdm.step()
    assert (held, control) == (100, 20)


def test_early_answers_are_the_answers_handle_gives_and_are_logged_in_place(mission, tmp_path):
    """``Core.early_answer`` answers the held frames (5 in 6 once the measurements are ready)
    from the datagram's bytes alone; the outbound of the whole run (bytes, sequence numbers)
    and the log's records equal those of the same seeded run through ``Core.handle`` alone,
    and no early answer goes unused (``early_answer_unused``: its certainty failed)."""
    from companion.logger import FlightLog
    from companion.logread import open_log

    def run(early: bool):
        sc, fdm, enc, link = bridge_for(mission, seed=5)
        log = FlightLog(str(tmp_path / f"{early}.mcap"), metadata={"test": "early"})
        core = started_core(mission, wind=make_wind_source("mhe"), log=log)
        if not early:
            core.early_answer = lambda datagram: None
        sent = run_frames(core, fdm, enc, link, 240)
        log.close()
        return core, sent, list(open_log(tmp_path / f"{early}.mcap").messages())

    (core, sent, logged), (_, sent_ref, logged_ref) = run(True), run(False)
    assert sent == sent_ref

    def record(m):   # the wall-clock solve times aside (docs/topics.md), everything
        if m.topic.startswith("/mavlink/"):
            return m.topic, m.log_time_ns, m.data
        return m.topic, m.log_time_ns, {k: v for k, v in m.json().items() if k != "solve_time_s"}
    assert [record(m) for m in logged] == [record(m) for m in logged_ref]
    assert core.counters["early_answer_unused"] == 0
    assert core.counters["early_answers"] >= 240 * 5 // 6 - 12
    # a control step's records follow the answer's, at the same log time
    order = [(m.log_time_ns, m.topic) for m in logged
             if m.topic in ("/mavlink/out/HIL_ACTUATOR_CONTROLS", "/guidance/setpoint")]
    steps = [k for k, (t, topic) in enumerate(order) if topic == "/guidance/setpoint"]
    assert len(steps) >= 30
    assert all(order[k - 1] == (order[k][0], "/mavlink/out/HIL_ACTUATOR_CONTROLS") for k in steps)


def test_early_answer_only_for_a_datagram_that_its_one_hil_sensor_closes(mission):
    """Two HIL_SENSORs in one datagram (two frames, or one twice), or a HIL_SENSOR that is not
    the last frame: no early answer (``Core.answer`` decides, as ``handle`` would); the
    bridge's own datagram of a held frame: one."""
    sc, fdm, enc, link = bridge_for(mission)
    core = started_core(mission, wind=make_wind_source("mhe"))
    run_frames(core, fdm, enc, link, 13)          # frame 13 is held (control at 12, 18)
    enc.send_frame(13, fdm.state())
    own = link.datagram
    sensor = [r.raw for r in Parser().parse(own) if r.msg.get_type() == "HIL_SENSOR"][0]
    fdm.step()
    enc.send_frame(14, fdm.state())
    later = [r.raw for r in Parser().parse(link.datagram) if r.msg.get_type() == "HIL_SENSOR"][0]
    hb = mavlink2.MAVLink(None, contract.SYSTEM_ID, contract.COMP_SENSORS)
    heartbeat = hb.heartbeat_encode(1, 0, 0, 0, 0).pack(hb)
    made = core.counters["early_answers"]          # by run_frames, as the process would
    for datagram in (sensor + later, sensor + sensor, own + heartbeat):
        assert core.early_answer(datagram) is None
    assert core.counters["early_answers"] == made
    assert core.early_answer(own) is not None and core.counters["early_answers"] == made + 1
