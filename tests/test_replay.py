"""``mpflight replay``: a default-mission flight (8 m/s wind, default sensor noise, 30 s of it)
is replayed from its log through a fresh companion core.

- no changes: every outbound frame is reproduced byte for byte, for both estimators;
- what-if ``--estimator``: another wind estimate, and a comparison whose numbers equal an
  independent computation from the two logs (relative tolerance 1e-9: same inputs, float
  summation order aside); the truth in the what-if log is the logged truth (open loop);
- ``--set``: a parameter change reaches the setpoints; bad parameters are refused by name;
- damaged logs (cut at 60 % of the bytes; a SIGKILLed companion's): replayed and reported, the
  recovered message counts printed and equal to the messages in the whole chunks the writer had
  flushed (counted independently of companion.logread).
"""
from __future__ import annotations

import json
import math
import re

import pytest

from tests.fly_helpers import fly, killed_flight
from tests.replay_helpers import FLIGHT_OPTIONS, flushed_messages, mpflight

WIND_SKIP_S = 20.0   # companion.metrics: the wind error counts after the first 20 s


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("flights")
    runs = {est: fly(tmp, est, *FLIGHT_OPTIONS, "--estimator", est) for est in ("mhe", "kf")}
    for est, run in runs.items():
        assert run.log.exists(), f"{est}: {run.stderr[-2000:]}"
        assert run.summary["sim_seconds"] >= 25.0
    return runs


def _outbound(log) -> list[tuple[str, bytes]]:
    from companion.logread import open_log
    return [(peer, raw) for _, peer, raw in open_log(log).mavlink_frames("out")]


@pytest.mark.parametrize("estimator", ["mhe", "kf"])
def test_replay_reproduces_every_outbound_message(flights, tmp_path, estimator):
    log = flights[estimator].log
    logged = _outbound(log)
    assert len(logged) > 25 * 120, "at least one answer per 120 Hz frame"
    out = tmp_path / "re.mcap"
    p = mpflight("replay", str(log), "-o", str(out), "--summary", str(tmp_path / "s.json"))
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"replay matches: {len(logged)} messages" in p.stdout
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["matches"] and s["difference"] is None and s["outbound"] == len(logged)
    assert _outbound(out) == logged, "the replay's own log holds the same outbound frames"


def _throttle_nudged(frames, index: int):
    """A copy of ``frames`` whose ``index``-th HIL_ACTUATOR_CONTROLS has its throttle changed."""
    from companion.link.wire import make_mav, pack
    from companion.replay import _decode
    m = _decode(frames[index][1])
    mav = make_mav(m.get_srcSystem(), m.get_srcComponent())
    mav.seq = m.get_seq()
    controls = list(m.controls)
    controls[3] += 0.01
    new = mav.hil_actuator_controls_encode(m.time_usec, controls, m.mode, m.flags)
    return frames[:index] + [(frames[index][0], pack(mav, new))] + frames[index + 1:]


def test_first_difference_names_index_type_and_field(flights):
    from companion.replay import first_difference
    logged = _outbound(flights["mhe"].log)
    k = next(i for i, (peer, _) in enumerate(logged) if peer == "bridge" and i > 500)
    diff = first_difference(logged, _throttle_nudged(logged, k))
    assert (diff.index, diff.type, diff.field, diff.peer) == (k, "HIL_ACTUATOR_CONTROLS", "controls", "bridge")
    assert diff.replayed[3] == pytest.approx(diff.logged[3] + 0.01, abs=1e-6)
    short = first_difference(logged, logged[:-3])
    assert short.index == len(logged) - 3 and short.replayed == "not produced by the replay"
    assert first_difference(logged, list(logged)) is None


def _wind_errors(log, truth_topic: str = "/truth/wind") -> list[float]:
    """Horizontal |estimate - latest truth| after 20 s of setpoints, computed here from scratch
    (truth: the total wind, or ``truth_topic``)."""
    from mcap.reader import make_reader
    est, truth, first_sp = [], [], None
    with open(log, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(
                topics=["/estimator/wind", truth_topic, "/guidance/setpoint"]):
            payload = json.loads(msg.data)
            if channel.topic == "/guidance/setpoint":
                first_sp = msg.log_time if first_sp is None else first_sp
            elif channel.topic == truth_topic:
                truth.append((msg.log_time, payload["wind_ned_mps"]))
            else:
                est.append((msg.log_time, payload["wind_ned_mps"]))
    errs = []
    for t, w in est:
        before = [tw for tt, tw in truth if tt <= t]
        if t >= first_sp + WIND_SKIP_S * 1e9 and before:
            errs.append(math.hypot(w[0] - before[-1][0], w[1] - before[-1][1]))
    return errs


def _mpc(log) -> tuple[int, int]:
    """(explicit-MPC steps, region changes per axis summed)."""
    from mcap.reader import make_reader
    steps, changes, last = 0, 0, {}
    with open(log, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/mpc/output"]):
            r = json.loads(msg.data)
            if not r["controller"].startswith("mpc"):
                continue
            steps += r["source"] in ("explicit", "online", "fallback")
            changes += r["controller"] in last and last[r["controller"]] != r["region"]
            last[r["controller"]] = r["region"]
    return steps, changes


def test_what_if_other_estimator_changes_the_wind_estimate_and_compares_from_the_logs(flights, tmp_path):
    from companion.logread import open_log
    log = flights["mhe"].log
    out, summary = tmp_path / "kf.mcap", tmp_path / "cmp.json"
    p = mpflight("replay", str(log), "-o", str(out), "--estimator", "kf", "--summary", str(summary))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "open loop: the aircraft's response" in p.stdout
    assert "| wind estimate horizontal RMS error vs truth (m/s) |" in p.stdout
    assert "| wind estimate horizontal RMS error vs mean wind (m/s) |" in p.stdout
    assert "first change: outbound message" in p.stdout
    old = [w for _, w in open_log(log).json_messages("/estimator/wind")]
    new = [w for _, w in open_log(out).json_messages("/estimator/wind")]
    assert {w["estimator"] for w in old} == {"mhe"} and {w["estimator"] for w in new} == {"kf"}
    n = min(len(old), len(new))
    assert n > 500
    gap = max(math.hypot(a["wind_ned_mps"][0] - b["wind_ned_mps"][0],
                         a["wind_ned_mps"][1] - b["wind_ned_mps"][1]) for a, b in zip(old[:n], new[:n]))
    assert gap > 1e-3, "another estimator, another estimate"
    truth_old = list(open_log(log).json_messages("/truth/state"))
    assert list(open_log(out).json_messages("/truth/state")) == truth_old, "open loop: logged truth"

    cmp = json.loads(summary.read_text())["comparison"]
    for key, path in (("logged", log), ("replayed", out)):
        errs = _wind_errors(path)
        assert len(errs) > 100
        rms = math.sqrt(sum(e * e for e in errs) / len(errs))
        assert cmp["wind_rms_error_mps"][key] == pytest.approx(rms, rel=1e-9)
        assert cmp["wind_max_error_mps"][key] == pytest.approx(max(errs), rel=1e-9)
        mean = _wind_errors(path, "/truth/wind_mean")
        assert cmp["wind_rms_error_mean_mps"][key] == pytest.approx(
            math.sqrt(sum(e * e for e in mean) / len(mean)), rel=1e-9)
        steps, changes = _mpc(path)
        assert cmp["mpc_steps"][key] == steps and cmp["mpc_region_changes"][key] == changes
    assert cmp["wind_rms_error_mps"]["logged"] != cmp["wind_rms_error_mps"]["replayed"]
    print(f"\nwhat-if mhe->kf: wind RMS error {cmp['wind_rms_error_mps']}")


def test_set_parameter_reaches_the_setpoints_and_bad_ones_are_refused(flights, tmp_path):
    from companion.logread import open_log
    log = flights["mhe"].log
    out = tmp_path / "fast.mcap"
    p = mpflight("replay", str(log), "-o", str(out), "--set", "AIRSPEED_CRUISE=25")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "what-if replay: AIRSPEED_CRUISE=25.0" in p.stdout
    old = {round(s["airspeed_mps"], 6) for _, s in open_log(log).json_messages("/guidance/setpoint")}
    new = {round(s["airspeed_mps"], 6) for _, s in open_log(out).json_messages("/guidance/setpoint")}
    assert old == {23.0} and new == {25.0}
    bad = mpflight("replay", str(log), "-o", str(out), "--set", "NO_SUCH_PARAM=1")
    assert bad.returncode == 2 and "NO_SUCH_PARAM: no such parameter" in bad.stderr
    bad = mpflight("replay", str(log), "-o", str(out), "--set", "AIRSPEED_CRUISE=99")
    assert bad.returncode == 2 and "AIRSPEED_CRUISE" in bad.stderr and "outside" in bad.stderr
    bad = mpflight("replay", str(log), "--estimator", "kf")
    assert bad.returncode == 2 and "-o OUT.mcap" in bad.stderr


def _check_damaged(log, tmp_path, expected: int, frames_total: int) -> None:
    """Replay and report a damaged log: recovered counts printed and equal to ``expected``."""
    p = mpflight("replay", str(log), "--summary", str(tmp_path / "d.json"))
    assert p.returncode == 0, p.stdout + p.stderr
    m = re.search(r"damaged log: recovered (\d+) messages", p.stdout)
    assert m and int(m.group(1)) == expected, p.stdout
    s = json.loads((tmp_path / "d.json").read_text())
    assert s["damaged"] and s["recovered_messages"] == expected
    assert s["compared"] == s["logged"] > 0 and s["matches"]
    assert f"replay matches: {s['logged']} messages" in p.stdout
    assert s["logged"] < frames_total
    r = mpflight("report", str(log), "-o", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stdout + r.stderr
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert f"**Damaged log**: recovered {expected} messages" in md
    from companion.report import FIGURES
    for name in FIGURES:
        assert (tmp_path / "rep" / f"{name}.png").stat().st_size > 10_000


def test_log_cut_at_60_percent_is_replayed_and_reported(flights, tmp_path):
    from companion.logread import open_log
    full = flights["kf"].log
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.6 * len(data))])
    expected = flushed_messages(full, int(0.6 * len(data)))
    assert 0 < expected < open_log(full).info.message_count
    _check_damaged(cut, tmp_path, expected, len(_outbound(full)))


def test_sigkilled_run_is_replayed_and_reported(tmp_path):
    from companion.logread import open_log

    log_path, _, before = killed_flight(tmp_path, wind="8@250", seed=4, start_mission=True,
                                        kill_after_ms=8_000)
    info = open_log(log_path).info
    assert info.damaged and info.end_time_ns >= 8e9 and info.message_count >= before
    expected = flushed_messages(log_path)
    assert expected == info.message_count > 0
    _check_damaged(log_path, tmp_path, expected, 10**9)


def test_unreadable_logs_are_refused_naming_the_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    for cmd in ("replay", "report"):
        p = mpflight(cmd, str(junk))
        assert p.returncode == 2 and str(junk) in p.stderr and "not an MCAP file" in p.stderr, p.stderr
    p = mpflight("replay", str(tmp_path / "missing.mcap"))
    assert p.returncode == 2 and "missing.mcap" in p.stderr
