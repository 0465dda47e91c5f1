"""MAVLink-level tests: the bridge as a separate process, a pymavlink client in this process.

The client (``sim_bridge.lockstep_client``) answers every HIL_SENSOR with the trim controls, so
runs are comparable. Times are simulation times; wall-clock timeouts are generous, because the
behaviour under test is the protocol, not the speed of a shared machine (the benchmark measures
that). Except where a test is about timeouts, the lockstep timeout is 5 s so a busy machine can
never cause a re-send.
"""
import contextlib
import math
import os
import re
import socket
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.frames import BARO_FLAGS, DIFF_FLAGS, IMU_FLAGS, MAG_FLAGS, frame_time_us
from sim_bridge.lockstep_client import LockstepClient

FS = 120.0
KEEP = ("HIL_SENSOR", "HIL_GPS", "ATTITUDE", "HIL_STATE_QUATERNION", "WIND_COV", "SYS_STATUS",
        "GLOBAL_POSITION_INT", "VFR_HUD", "HEARTBEAT")


@pytest.fixture(scope="module")
def trim_controls():
    from sim_bridge.scenario import Scenario
    from sim_bridge.trim import trim
    return trim(lat_deg=Scenario().start.lat_deg).controls


def _start(client, *args, timeout="5"):
    cmd = [sys.executable, "-m", "sim_bridge", *args, "--lockstep-timeout", timeout,
           "--port", "127.0.0.1:0", "--target", f"127.0.0.1:{client.port}"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc):
    out, err = proc.communicate(timeout=120)
    m = re.search(r"counters (.*)", err)
    counters = dict((k, int(v)) for k, v in (kv.split("=") for kv in m.group(1).split())) if m else {}
    return proc.returncode, err, counters


@contextlib.contextmanager
def _bridge(client, *args, timeout="5"):
    """Run the bridge for ``client`` during the block; the yielded dict then holds its exit code
    ``rc``, stderr ``err`` and ``counters``. Nothing is left running, whatever happens."""
    proc = _start(client, *args, timeout=timeout)
    run = {}
    try:
        yield run
        run["rc"], run["err"], run["counters"] = _finish(proc)
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert run["rc"] == 0, run["err"]


def _run(trim_controls, duration, *args, timeout="5", **client_kw):
    """Run the bridge for ``duration`` simulated seconds in lockstep with a fresh client."""
    client = LockstepClient(trim_controls, keep=KEEP, **client_kw)
    with _bridge(client, "--duration", str(duration), *args, timeout=timeout) as run:
        client.serve(until_usec=frame_time_us(round(duration * FS) - 1, FS), idle_timeout_s=60.0)
    return client, run["counters"], run["err"]


class RecordingClient(LockstepClient):
    """A LockstepClient that records the stamp and wall time (perf_counter) of every answer."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.answered: list[tuple[int, float]] = []

    def answer(self, time_usec: int) -> None:
        import time
        super().answer(time_usec)
        self.answered.append((time_usec, time.perf_counter()))


def _euler(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch


@pytest.fixture(scope="module")
def three_runs(trim_controls):
    """Seed 1 twice for 60 s, seed 2 for 10 s (enough to show other noise); then seed 1 for 10 s
    with both sides sleeping in poll() at once instead of spinning first (contract.wait)."""
    return [_run(trim_controls, duration, "--seed", str(seed))
            for seed, duration in ((1, 60), (1, 60), (2, 10))] + \
        [_run(trim_controls, 10, "--seed", "1", "--lockstep-spin", "0", spin_s=0.0)]


def test_lockstep_every_frame_once_no_gaps(three_runs):
    client, counters, _ = three_runs[0]
    times = [m.time_usec for m in client.messages["HIL_SENSOR"]]
    assert times == [frame_time_us(k, FS) for k in range(7200)]   # once each, 1/120 s apart
    assert np.all(np.diff(times) > 0)
    assert set(np.diff(times)) <= {8333, 8334}                     # round(k 1e6 / 120)
    assert counters["frames"] == 7200 and counters["answers"] == 7200
    assert counters["resent_frames"] == 0 and counters["lockstep_timeouts"] == 0
    assert client.duplicates == 0
    # fields_updated: IMU every frame; magnetometer, barometer and pitot at 50 Hz each
    flags = [m.fields_updated for m in client.messages["HIL_SENSOR"]]
    assert all(f & IMU_FLAGS == IMU_FLAGS for f in flags)
    for bits in (MAG_FLAGS, BARO_FLAGS, DIFF_FLAGS):
        assert sum(f & bits == bits for f in flags) == 3000
        assert sum(f & bits != 0 for f in flags) == 3000


def test_same_seed_identical_bytes_other_seed_other_noise(three_runs):
    (a, _, _), (b, _, _), (c, _, _), (asleep, _, _) = three_runs
    for name in ("HIL_SENSOR", "HIL_GPS", "ATTITUDE", "HIL_STATE_QUATERNION"):
        assert len(a.payloads[name]) > 100
        assert a.payloads[name] == b.payloads[name], name
        # how the peers wait changes the speed, never the flight
        n = len(asleep.payloads[name])
        assert n > 10 and asleep.payloads[name] == a.payloads[name][:n], name
    assert len(c.payloads["HIL_SENSOR"]) == 1200
    differ = sum(x != y for x, y in zip(a.payloads["HIL_SENSOR"], c.payloads["HIL_SENSOR"]))
    assert differ == 1200
    for name in ("HIL_GPS", "ATTITUDE"):
        n = len(c.payloads[name])
        assert sum(x != y for x, y in zip(a.payloads[name][:n], c.payloads[name])) == n
    # truth does not depend on the sensor seed (no turbulence here): same flight, other noise
    n = len(c.payloads["HIL_STATE_QUATERNION"])
    assert a.payloads["HIL_STATE_QUATERNION"][:n] == c.payloads["HIL_STATE_QUATERNION"]


def test_telemetry_rates_and_values(three_runs):
    """60 s at the default rates; telemetry agrees with the truth within its sensors' noise."""
    client = three_runs[0][0]
    m = client.messages
    assert [len(m[n]) for n in ("HEARTBEAT", "SYS_STATUS", "VFR_HUD", "GLOBAL_POSITION_INT",
                                "WIND_COV", "HIL_STATE_QUATERNION", "HIL_GPS", "ATTITUDE")] == \
        [60, 60, 600, 600, 600, 3000, 300, 3000]
    from pymavlink.dialects.v20 import common as mavlink2
    assert all(h.type == mavlink2.MAV_TYPE_FIXED_WING for h in m["HEARTBEAT"])
    assert {h.get_srcComponent() for h in m["HEARTBEAT"]} == {200}
    assert {h.get_srcComponent() for h in m["HIL_STATE_QUATERNION"]} == {201}
    truth = {h.time_usec // 1000: h for h in m["HIL_STATE_QUATERNION"]}
    hud = [(v, truth[g.time_boot_ms]) for v, g in zip(m["VFR_HUD"], m["GLOBAL_POSITION_INT"])]
    # airspeed from 1 Pa of differential pressure noise: about 0.04 m/s at 23 m/s
    assert max(abs(v.airspeed - t.true_airspeed / 100) for v, t in hud) < 0.3
    assert max(abs(v.alt - t.alt / 1000) for v, t in hud) < 3.0           # baro
    gpi = [(g, truth[g.time_boot_ms]) for g in m["GLOBAL_POSITION_INT"]]
    north_err = [abs(g.lat - t.lat) * 1e-7 * math.pi / 180 * 6.37e6 for g, t in gpi]
    assert max(north_err) < 5.0 + 0.1 * 25                        # GNSS error + 0.1 s latency
    assert max(abs(g.relative_alt / 1000 - (t.alt / 1000 - 1000.0)) for g, t in gpi) < 3.0


def test_wire_noise_matches_the_scenario_sigmas(three_runs):
    """Sensor minus truth (HIL_STATE_QUATERNION of the same frame): defaults of sensors.md."""
    client = three_runs[0][0]
    truth = {m.time_usec: m for m in client.messages["HIL_STATE_QUATERNION"]}
    sensor = {m.time_usec: m for m in client.messages["HIL_SENSOR"]}
    common = sorted(set(truth) & set(sensor))
    n = len(common)
    assert n >= 2900                                    # 50 Hz truth for 60 s
    tol = 4.0 / math.sqrt(2 * n)
    gyro = np.array([[sensor[t].xgyro - truth[t].rollspeed, sensor[t].ygyro - truth[t].pitchspeed,
                      sensor[t].zgyro - truth[t].yawspeed] for t in common])
    accel = np.array([[sensor[t].xacc - truth[t].xacc * 9.80665e-3,
                       sensor[t].yacc - truth[t].yacc * 9.80665e-3,
                       sensor[t].zacc - truth[t].zacc * 9.80665e-3] for t in common])
    assert np.std(gyro, axis=0) == pytest.approx([0.005 * math.sqrt(FS)] * 3, rel=tol)
    assert np.all(np.abs(gyro.mean(axis=0)) < 0.002 + 4 * 0.055 / math.sqrt(n))   # turn-on bias
    assert np.std(accel, axis=0) == pytest.approx([0.03 * math.sqrt(FS)] * 3, rel=tol)
    att = {m.time_boot_ms: m for m in client.messages["ATTITUDE"]}
    pairs = [(att[t // 1000], truth[t]) for t in common if t // 1000 in att]
    assert len(pairs) >= 2900
    err = np.array([[a.roll - _euler(h.attitude_quaternion)[0],
                     a.pitch - _euler(h.attitude_quaternion)[1]] for a, h in pairs])
    tol = 4.0 / math.sqrt(2 * len(pairs))
    assert np.std(err, axis=0) == pytest.approx([math.radians(0.3)] * 2, rel=tol)
    # GNSS velocity: the fix describes the truth 0.1 s (12 frames) before it is sent
    gps = client.messages["HIL_GPS"]
    dv = np.array([[g.vn / 100 - truth[t0].vx / 100, g.ve / 100 - truth[t0].vy / 100,
                    g.vd / 100 - truth[t0].vz / 100]
                   for g in gps[1:] if (t0 := frame_time_us(round(g.time_usec * FS / 1e6) - 12, FS))
                   in truth])
    assert len(dv) >= 290
    tol = 4.0 / math.sqrt(2 * len(dv))
    assert np.std(dv, axis=0) == pytest.approx([0.1, 0.1, 0.2], rel=tol)


def test_steady_wind_truth_reads_east_ten(trim_controls):
    client, counters, _ = _run(trim_controls, 5, "--wind", "10@270")
    winds = client.messages["WIND_COV"]
    assert len(winds) == 50
    w = np.array([[m.wind_x, m.wind_y, m.wind_z] for m in winds])
    assert np.max(np.abs(w - [0.0, 10.0, 0.0])) < 0.01


def test_bad_scenario_exits_2_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[wind.gusts]]\nstart_s = 1\n[[wind.gusts]]\nduration = 2\n")
    r = subprocess.run([sys.executable, "-m", "mpflight", "sim", str(bad), "--hold-trim"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "wind.gusts[1].duration" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sim_bridge", "--wind", "6@north", "--hold-trim"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "6@north" in r.stderr


def test_garbage_input_is_counted_not_fatal(trim_controls):
    """Random bytes, a wrong-CRC frame, an unknown message id, a truncated frame and a NaN
    command arrive mid-run; the run completes and each is counted."""
    from pymavlink.dialects.v20 import common as mavlink2

    rng = np.random.default_rng(20261212)
    client = LockstepClient(trim_controls, keep=KEEP)
    with _bridge(client, "--duration", "4") as run:
        client.serve(until_usec=frame_time_us(240, FS), idle_timeout_s=60.0)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = mavlink2.MAVLink(None, 1, 1)
        good = mavlink2.MAVLink_hil_actuator_controls_message(
            frame_time_us(241, FS), [0.0] * 16, 128, 1).pack(mav)
        wrong_crc = bytearray(good)
        wrong_crc[-1] ^= 0xFF
        unknown = bytearray(mavlink2.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(mav))
        unknown[7:10] = b"\xee\xee\x00"                   # msgid 61166: not in the dialect
        nan = mavlink2.MAVLink_hil_actuator_controls_message(
            frame_time_us(241, FS), [math.nan] * 16, 128, 1).pack(mav)
        junk = [rng.bytes(int(rng.integers(1, 300))) for _ in range(20)]
        for datagram in junk + [bytes(wrong_crc), bytes(unknown), good[:10], nan]:
            sock.sendto(datagram, client.bridge)
        sock.close()
        client.serve(until_usec=frame_time_us(479, FS), idle_timeout_s=60.0)
    counters = run["counters"]
    assert counters["frames"] == 480 and counters["answers"] == 480
    assert counters["malformed"] >= 22          # 20 random datagrams, bad CRC, truncated
    assert counters["unknown"] >= 1
    assert counters["bad_commands"] == 1
    last_status = client.messages["SYS_STATUS"][-1]
    assert last_status.errors_comm >= 22 and last_status.errors_count1 >= 1


def test_five_percent_lost_answers_are_resent_and_never_deadlock(trim_controls):
    rng = np.random.default_rng(5)                     # seeded loss pattern, 5 % of 600 frames
    lost = [frame_time_us(k, FS) for k in range(600) if rng.random() < 0.05]
    assert 20 <= len(lost) <= 45
    client, counters, err = _run(trim_controls, 5, drop_first_answer_to=lost, timeout="0.15")
    assert counters["frames"] == 600 and counters["lockstep_timeouts"] == 0
    # each lost answer costs one re-send (more only if the machine stalls for 0.15 s)
    assert counters["resent_frames"] >= len(lost) and client.duplicates == counters["resent_frames"]
    assert "resent_frames=" in err


def test_dead_companion_engages_the_failsafe_which_levels_then_circles(tmp_path, trim_controls):
    sc = tmp_path / "fs.toml"
    sc.write_text("[failsafe]\nlevel_s = 2.0\ncircle_bank_deg = 20.0\n[lockstep]\nspeedup = 20.0\n"
                  "resends = 3\n")
    client = LockstepClient(trim_controls, stop_answering_at=frame_time_us(240, FS),
                            keep=("HIL_STATE_QUATERNION", "STATUSTEXT"))
    with _bridge(client, str(sc), "--duration", "14", timeout="0.25") as run:
        client.serve(until_usec=frame_time_us(14 * 120 - 1, FS), idle_timeout_s=30.0)
    counters, err = run["counters"], run["err"]
    assert counters["frames"] == 14 * 120
    assert counters["lockstep_timeouts"] == 1 and counters["link_lost"] == 1
    assert counters["failsafe_engagements"] == 1
    assert "failsafe engaged" in err
    notices = [m.text for m in client.messages["STATUSTEXT"]]
    from sim_bridge.scenario import load_scenario
    digest = load_scenario(sc).with_overrides(lockstep_timeout_s=0.25).digest()
    assert notices == [f"bridge: seed 1 scenario {digest}",
                       "bridge: lockstep timeout at t=2.000 s", "bridge: failsafe engaged"]
    truth = client.messages["HIL_STATE_QUATERNION"]
    roll = {m.time_usec / 1e6: math.degrees(_euler(m.attitude_quaternion)[0]) for m in truth}
    # engaged about 0.5 s after the last answer (t = 2 s); wings level until 2 s later
    level = [r for t, r in roll.items() if 3.5 <= t <= 4.5]
    circle = [r for t, r in roll.items() if t >= 10.0]
    assert level and max(abs(r) for r in level) < 3.0
    assert circle and abs(np.mean(circle) - 20.0) < 3.0


#: frames per stretch in which the realtime test measures the pace (0.25 s simulated)
PACE_FRAMES = 30


def test_realtime_paces_by_the_wall_clock_with_fractional_speedup(tmp_path, trim_controls):
    """``--realtime --speedup S``: never faster than the wall clock allows (the run's wall time
    is at least duration / S: a bound no load can break), and on pace, not slower: the fastest
    stretch of PACE_FRAMES frames, timed at the client, takes at most 1.5x its paced wall time
    (a loaded machine delays some stretches, after which the bridge catches up; only pacing too
    slow makes every stretch slow: a speed-up of 4 ignored would be 4x). The failsafe waits 60 s
    of simulated time for commands, so a client late under load cannot engage it (the failsafe
    in realtime mode: tests/test_bridge_loop.py)."""
    import time

    sc = tmp_path / "patient.toml"
    sc.write_text("[failsafe]\ntimeout_s = 60.0\n")
    for speedup, duration in ((4.0, 2.0), (0.8, 1.5)):
        arrivals = {}   # frame time stamp -> wall time it arrived at the client
        client = RecordingClient(trim_controls, on_message=lambda m: m.get_type() == "HIL_SENSOR"
                                 and arrivals.setdefault(m.time_usec, time.perf_counter()))
        with _bridge(client, str(sc), "--realtime", "--speedup", str(speedup), "--duration",
                     str(duration)) as run:
            client.serve(until_usec=frame_time_us(round(duration * FS) - 1, FS),
                         idle_timeout_s=30.0)
        counters, err = run["counters"], run["err"]
        wall = float(re.search(r"simulated in ([0-9.]+) s wall", err).group(1))
        expected = duration / speedup
        assert wall >= expected * 0.98, (speedup, wall)
        paced = PACE_FRAMES / FS / speedup
        stamps = [frame_time_us(k, FS) for k in range(round(duration * FS))]
        fastest = min(arrivals[b] - arrivals[a] for a, b in zip(stamps, stamps[PACE_FRAMES:])
                      if a in arrivals and b in arrivals)
        assert fastest <= 1.5 * paced, (speedup, fastest, paced)
        # every command sent was taken except those still queued at the bridge's end (a paced
        # wait takes any command, so none is stale). Each frame the bridge reads at least one
        # queued datagram and the client sends one answer a frame, so a backlog builds only
        # while the client lags behind the schedule (a stall, then a burst): the unread are at
        # most twice the client's largest lag in frames, plus the last frame's answer and one
        # in flight. The lag is measured from its answers' wall times against the frame slots
        # (the earliest answer on schedule as the origin: an over-estimate when the bridge is
        # late too), so the bound grows with the load the run met and is a few frames when it
        # met none; a bridge ignoring realtime commands, or taking one in two, fails it.
        lag = _lag_frames(client.answered, FS * speedup)
        unread = client.answers - counters["answers"]
        assert 0 <= unread <= 2 * lag + 2, (speedup, unread, lag)
        print(f"speedup {speedup}: {client.answers} commands sent, {unread} unread at the end, "
              f"client lag up to {lag} frames")


def _lag_frames(answered: list[tuple[int, float]], frames_per_wall_s: float) -> int:
    """The client's largest lag behind the frame schedule, frames (rounded up): answer wall
    times minus their frames' slots (stamp / speed-up), from the smallest such offset."""
    offsets = [wall - stamp / 1e6 * FS / frames_per_wall_s for stamp, wall in answered]
    return math.ceil((max(offsets) - min(offsets)) * frames_per_wall_s)


def test_main_job_hold_trim_prints_where_it_went():
    r = subprocess.run([sys.executable, "-m", "mpflight", "sim", "--duration", "60", "--hold-trim"],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0, r.stderr
    assert "60.0 s simulated" in r.stdout
    alt = re.search(r"altitude \(m AMSL\)\s+([-0-9.]+)\s+([-0-9.]+)\s+([-+0-9.]+)", r.stdout)
    assert alt and float(alt.group(1)) == pytest.approx(1000.0, abs=0.05)
    assert abs(float(alt.group(3))) < 5.0           # open-loop trim holds altitude
    dist = float(re.search(r"position \(deg\)(?:\s+[-0-9.]+){4}\s+([0-9.]+) m", r.stdout).group(1))
    assert 60 * 23 * 0.8 < dist < 60 * 23 * 1.1    # flew about 23 m/s for 60 s


def test_restarted_companion_brings_the_bridge_back_into_lockstep(tmp_path, trim_controls):
    """The companion falls silent after answering t = 2 s; after the re-sends (4 x 0.25 s wall)
    the link is lost and the bridge paces at 4x; once the silent one has seen 1 s of those paced
    frames (so the link is lost whatever the load: no sleep) a new companion on the same port
    answers: the bridge leaves the failsafe and steps in lockstep again, to the last frame."""
    sc = tmp_path / "restart.toml"
    sc.write_text("[lockstep]\nspeedup = 4.0\nresends = 3\n")
    first = RecordingClient(trim_controls, stop_answering_at=frame_time_us(241, FS))
    port = first.port
    with _bridge(first, str(sc), "--duration", "12", timeout="0.25") as run:
        first.serve(until_usec=frame_time_us(241 + 120, FS), idle_timeout_s=60.0)
        first.close()                                   # dies without a word
        second = RecordingClient(trim_controls, bind=("127.0.0.1", port))
        second.serve(until_usec=frame_time_us(12 * 120 - 1, FS), idle_timeout_s=30.0)
        second.close()
    c, err = run["counters"], run["err"]
    assert c["frames"] == 1440 and c["link_lost"] == 1 and c["failsafe_engagements"] == 1
    assert c["lockstep_timeouts"] == 1
    assert "back in lockstep" in err and "failsafe released" in err
    # every answer sent was taken or (lagging the paced frames) counted stale, except those still
    # in the socket when the bridge stopped reading after its last frame (a few, under load)
    unread = first.answers + second.answers - (c["answers"] + c["stale_answers"])
    assert second.answers > 300 and 0 <= unread <= 5, unread
    # stale, predicted from what the clients sent: the bridge returned at frame R taking the
    # first answer it read (whatever frame it echoed); the new companion's other answers to
    # frames up to R were queued behind it and are stale in lockstep from R + 1 on, as is every
    # second answer to one frame (a re-send under load). Those left unread at the end (above)
    # may be missing. A bridge that took a stale answer as frame R+1's, or dropped them
    # uncounted, misses the prediction; one that never re-locked fails "back in lockstep".
    back = int(re.search(r"frame (\d+) \(t=[0-9.]+ s\): companion answers again", err).group(1))
    stamps = [t for t, _ in first.answered + second.answered]
    repeats = len(stamps) - len(set(stamps))
    behind = sum(1 for t, _ in second.answered if t <= frame_time_us(back, FS)) - 1
    predicted = behind + repeats
    assert predicted - unread <= c["stale_answers"] <= predicted, (c["stale_answers"], behind,
                                                                   repeats, unread)
    print(f"back at frame {back}: {c['stale_answers']} stale ({behind} behind it, {repeats} "
          f"repeated, {unread} unread)")


def test_no_companion_in_lockstep_is_a_clear_error(tmp_path):
    sc = tmp_path / "alone.toml"
    sc.write_text("[lockstep]\nconnect_timeout_s = 0.5\n")
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))                    # a port where nobody answers
    try:
        r = subprocess.run([sys.executable, "-m", "sim_bridge", str(sc), "--port", "127.0.0.1:0",
                            "--target", f"127.0.0.1:{silent.getsockname()[1]}"],
                           capture_output=True, text=True, timeout=60)
    finally:
        silent.close()
    assert r.returncode == 1
    assert "no companion answered frame 0 within 0.5 s" in r.stderr and "--hold-trim" in r.stderr
