"""End to end: ``mpflight fly`` flies the default mission in lockstep with the default (noisy)
sensors; the log holds what it must; runs are deterministic; bad missions are refused; a killed
companion leaves a readable log.

The explicit-MPC autopilot (the default) flies. Thresholds (truth against the path the companion
was following, from the log): the issue 6 goals, cross-track RMS on straight legs <= 2 m and
altitude RMS <= 1.5 m; overall cross-track RMS < 3 m, max < 10 m; airspeed RMS < 2 m/s; the MHE
wind estimate's horizontal RMS error after 20 s <= 0.3 m/s.
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import pytest

from companion.metrics import SUMMARY_KEYS
from tests.fly_helpers import DEFAULT_MISSION, ROOT, actuator_frames, fly, killed_flight

XT_RMS_M, XT_STRAIGHT_RMS_M, XT_MAX_M = 3.0, 2.0, 10.0
ALT_RMS_M, ASPD_RMS_MPS = 1.5, 2.0
WIND_RMS_MPS = 0.3   # issue 6: horizontal wind RMS error after 20 s


def _check_flight(run, wind: str) -> None:
    s = run.summary
    assert s is not None, run.stderr[-3000:]
    assert run.returncode == 0, f"wind {wind}: {run.stderr[-3000:]}\n{run.stdout}"
    assert set(SUMMARY_KEYS) <= set(s)
    assert s["completed"] is True
    assert s["waypoints_total"] == 7 and s["waypoints_reached"] == 7
    assert s["gcs_reached"] == list(range(7)), "MISSION_ITEM_REACHED for every item"
    assert s["mpc_infeasible"] == 0
    assert s["constraint_violations"]["actuators"] == 0
    assert s["controllers"] == ["mpc_lat", "mpc_lon"]
    # start-up (a first controller build included: about 10 s) is the part of the wall time
    # before the flight, which no flight here flies faster than 200x real time
    assert 0.0 < s["startup_seconds"] < 60.0
    assert s["startup_seconds"] < s["wall_seconds"] - s["sim_seconds"] / 200.0
    print(f"\nwind {wind}: cross-track RMS {s['cross_track_rms_m']:.2f} m (straight "
          f"{s['cross_track_straight_rms_m']:.2f}), max {s['cross_track_max_m']:.2f} m, altitude "
          f"RMS {s['altitude_rms_m']:.2f} m, airspeed RMS {s['airspeed_rms_mps']:.2f} m/s, "
          f"{s['sim_seconds']:.0f} s simulated, {s['realtime_factor']:.1f}x real time, "
          f"violations {s['constraint_violations']}, MPC steps {s['mpc_steps']}, fallbacks "
          f"{s['mpc_fallbacks']}, clipped {s['mpc_clipped']}, wind RMS error {s['wind_rms_error_mps']}")
    assert s["cross_track_rms_m"] < XT_RMS_M
    assert s["cross_track_straight_rms_m"] < XT_STRAIGHT_RMS_M
    assert s["cross_track_max_m"] < XT_MAX_M
    assert s["altitude_rms_m"] < ALT_RMS_M
    assert s["airspeed_rms_mps"] < ASPD_RMS_MPS
    assert s["wind_rms_error_mps"] is not None and s["wind_rms_error_mps"] <= WIND_RMS_MPS
    # no turbulence: the mean wind (steady + gusts) is the total wind, to float32 rounding
    # (about 1e-6 m/s at 10 m/s)
    assert s["wind_rms_error_mean_mps"] == pytest.approx(s["wind_rms_error_mps"], abs=1e-4)


@pytest.fixture(scope="module")
def calm(calm_flight):
    return calm_flight


def test_default_mission_completes_in_calm_air(calm):
    _check_flight(calm, "calm")
    assert calm.summary["bridge_counters"]["lockstep_timeouts"] == 0


@pytest.mark.parametrize("wind", ["10@270"])
def test_default_mission_completes_in_10mps_wind(tmp_path, wind):
    _check_flight(fly(tmp_path, "wind", "--wind", wind, "--seed", "2"), wind)


@pytest.mark.slow
@pytest.mark.parametrize("wind", [f"{v}@{d}" for v in (6, 10) for d in (0, 90, 180, 270)] + ["15@270"])
def test_default_mission_wind_matrix(tmp_path, wind):
    _check_flight(fly(tmp_path, "wind", "--wind", wind, "--seed", "3"), wind)


def test_log_holds_every_inbound_message_internals_and_metadata(calm):
    from mcap.reader import make_reader

    counts: dict[tuple[str, str | None], int] = {}
    with open(calm.log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "a complete log has a summary section"
        for _, channel, _ in reader.iter_messages():
            key = (channel.topic, channel.metadata.get("peer"))
            counts[key] = counts.get(key, 0) + 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    sent = calm.summary["bridge_counters"]["tx_messages"]
    assert counts[("/mavlink/in/raw", "bridge")] == sent, "every message the bridge sent is logged"
    for topic in ("/estimator/state", "/guidance/setpoint", "/mpc/output", "/mission/state",
                  "/location", "/mission/waypoints", "/truth/state", "/truth/wind",
                  "/truth/location", "/mavlink/in/HIL_SENSOR", "/mavlink/out/HIL_ACTUATOR_CONTROLS"):
        assert sum(n for (t, _), n in counts.items() if t == topic) > 0, topic
    from companion.logread import open_log
    reader = open_log(calm.log)
    frames = [m["time_usec"] for _, m in reader.json_messages("/mavlink/in/HIL_SENSOR")]
    answers = [m["time_usec"] for _, m in reader.json_messages("/mavlink/out/HIL_ACTUATOR_CONTROLS")]
    assert answers == sorted(set(frames)), "exactly one answer per frame, time_usec echoed"
    assert len(frames) - len(answers) <= calm.summary["bridge_counters"]["resent_frames"] + 50, \
        "the extra HIL_SENSORs are re-sends (frame 0 while the upload runs, lockstep timeouts)"
    assert metadata["run"]["seed"] == "1" and metadata["run"]["wind"] == "0@270"
    assert "versions" in metadata and "controllers" in metadata
    # the run-time settings the build key leaves out are on record (the defaults here)
    runtime = json.loads(metadata["controllers"]["runtime"])
    assert runtime["turn_trim"] is True and runtime["air_data"] is True
    assert attachments == [DEFAULT_MISSION.name]


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """Three 8 s flights: seed 5 twice, seed 6 once."""
    tmp = tmp_path_factory.mktemp("short")
    return [fly(tmp, name, "--seed", seed, "--max-sim-s", "8")
            for name, seed in (("a", "5"), ("b", "5"), ("c", "6"))]


def test_same_seed_gives_byte_identical_actuator_streams(short_runs):
    fa, fb, fc = (actuator_frames(r.log) for r in short_runs)
    n = min(len(fa), len(fb), len(fc))
    assert n >= 8 * 120, "at least 8 s of frames"
    assert fa[:n] == fb[:n], "same seed: the same actuator bytes"
    assert fa[:n] != fc[:n], "another seed: other sensor noise, other commands"


def test_speedup_paces_the_lockstep_and_changes_no_byte(short_runs, tmp_path):
    """``--speedup 4`` without ``--realtime`` (PX4's lockstep speed factor): the 8 s flight of
    seed 5, start-up left out (the summary's wall minus start-up seconds), takes at least
    sim / 4 of wall time (0.98 of it: paced, on any machine) and less than 0.9 x sim (not paced
    at 1x), and its actuator stream is the unpaced run's byte for byte."""
    paced = fly(tmp_path, "paced", "--seed", "5", "--max-sim-s", "8", "--speedup", "4")
    s = paced.summary
    assert s is not None, paced.stderr[-3000:]
    flight = s["wall_seconds"] - s["startup_seconds"]
    u = short_runs[0].summary
    print(f"\npaced: {s['sim_seconds'] / flight:.2f}x flying, unpaced "
          f"{u['sim_seconds'] / (u['wall_seconds'] - u['startup_seconds']):.1f}x")
    assert 0.98 * s["sim_seconds"] / 4 <= flight < 0.9 * s["sim_seconds"]
    fa, fp = actuator_frames(short_runs[0].log), actuator_frames(paced.log)
    n = min(len(fa), len(fp))
    assert n >= 8 * 120 and fa[:n] == fp[:n]


def test_replay_of_the_logged_inbound_frames_reproduces_every_outbound_frame(short_runs):
    from companion.logread import open_log
    from tests.replay import replay

    log = short_runs[0].log
    logged = [(peer, raw) for _, peer, raw in open_log(log).mavlink_frames("out")]
    assert len(logged) > 8 * 120
    assert replay(log) == logged


@pytest.mark.parametrize("name,text,where", [
    ("header.waypoints", "QGC WPL 100\n0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1\n", "line 1"),
    ("column.waypoints", "QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1\n"
                         "1\t0\t3\t16\t0\t0\t0\t0\t52.08\t-0.61\t900\n", "line 3"),
    ("nan.waypoints", "QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1\n"
                      "1\t0\t3\t16\t0\t0\t0\t0\tnan\t-0.61\t900\t1\n", "line 3"),
    ("unknown.waypoints", "QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1\n"
                          "1\t0\t3\t999\t0\t0\t0\t0\t52.08\t-0.61\t900\t1\n", "line 3"),
])
def test_bad_mission_file_is_refused_before_anything_flies(tmp_path, name, text, where):
    path = tmp_path / name
    path.write_text(text)
    t0 = time.monotonic()
    run = fly(tmp_path, "bad", mission=path)
    assert run.returncode == 2
    assert name in run.stderr and where in run.stderr, run.stderr
    assert not run.log.exists(), "nothing started: no log"
    assert not (tmp_path / "bad.scenario.toml").exists()
    assert time.monotonic() - t0 < 20.0


def test_sigkilled_companion_leaves_a_log_readable_up_to_its_last_second(tmp_path):
    """The companion is SIGKILLed mid-flight; the log is read by the streaming reader and holds
    everything up to the sim time the GCS saw before the kill (flushed while it ran), at least
    the messages it held just before the kill (whatever chunk the kill cut)."""
    from companion.logread import open_log, recover

    log_path, seen_ms, before = killed_flight(tmp_path, wind="0@270", seed=1,
                                              start_mission=False, kill_after_ms=5_000)
    reader = open_log(log_path)
    assert reader.info.damaged
    assert reader.info.message_count >= before > 0
    assert reader.info.end_time_ns >= seen_ms * 1_000_000, \
        f"log ends at {reader.info.end_time_ns / 1e9:.2f} s, the GCS saw {seen_ms / 1e3:.2f} s"
    out = tmp_path / "k.recovered.mcap"
    recover(log_path, out)
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        assert make_reader(f).get_summary() is not None


def _processes_mentioning(text: str) -> dict[int, list[str]]:
    """pid -> argv of every process whose command line mentions ``text``."""
    found = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                argv = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                continue
            if any(text in a for a in argv):
                found[int(d.name)] = argv
    return found


def _modules(procs: dict[int, list[str]]) -> set[str]:
    """The modules run (``python -m NAME``): a child forked but not yet exec'd still shows
    its parent's command line, so counting processes would see the bridge before it runs."""
    return {argv[argv.index("-m") + 1] for argv in procs.values() if "-m" in argv[:-1]}


#: wall seconds an interrupted fly may take to end: its pair's stop waits up to
#: mpflight.pair.STOP_GRACE_S (10 s) three times (the bridge's counters, the bridge, the
#: companion) before SIGKILLs, on a loaded machine: only a hang takes longer
INTERRUPTED_EXIT_S = 120.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_fly_leaves_no_process_behind(tmp_path, sig):
    import subprocess

    log = tmp_path / f"int{int(sig)}.mcap"
    # SIGINT as a terminal's Ctrl-C delivers it: a test run started in the background by a
    # script (a CI job) inherits SIGINT ignored, and so would fly, which then flies on
    proc = subprocess.Popen([sys.executable, "-m", "mpflight", "fly", "--log", str(log)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    everyone = {"mpflight", "companion", "sim_bridge"}
    deadline = time.monotonic() + 60
    def all_running() -> bool:
        return _modules(_processes_mentioning(str(tmp_path))) == everyone
    while not all_running() and time.monotonic() < deadline:
        time.sleep(0.1)      # waiting for process start-up (wall time), not for the simulation
    if not all_running():
        proc.kill()
        pytest.fail(f"fly, companion and bridge are not all running: {proc.communicate()[1][-2000:]}")
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=INTERRUPTED_EXIT_S)
    except subprocess.TimeoutExpired:
        left = _processes_mentioning(str(tmp_path))
        proc.kill()
        pytest.fail(f"fly did not end within {INTERRUPTED_EXIT_S:g} s of {sig.name}; running: "
                    f"{left}; its stderr: {proc.communicate()[1][-3000:]}")
    deadline = time.monotonic() + 20
    while _processes_mentioning(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _processes_mentioning(str(tmp_path)) == {}
    if sig == signal.SIGINT:
        assert proc.returncode == 1, f"not completed: {err[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("wind", ["6@270", "10@270"])
def test_wind_estimate_mhe_and_kf_side_by_side(tmp_path, wind):
    """Both estimators in flight (the same mission, wind and seed): RMS error after 20 s <= 0.3."""
    errors = {}
    for est in ("mhe", "kf"):
        run = fly(tmp_path, est, "--wind", wind, "--seed", "4", "--estimator", est)
        assert run.returncode == 0, run.stderr[-2000:]
        errors[est] = run.summary["wind_rms_error_mps"]
    print(f"\nwind {wind}: horizontal wind RMS error after 20 s: MHE {errors['mhe']:.3f} m/s, "
          f"KF {errors['kf']:.3f} m/s")
    assert all(e <= WIND_RMS_MPS for e in errors.values())
