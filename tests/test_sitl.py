"""``mpflight sitl`` started as a user starts it, and a separate GCS: upload, arm, start, and
every item reached.

``mpflight sitl`` runs as a real subprocess; the GCS (the harness's client,
``mpflight.harness.attach_sitl``, in this test process) knows only the port it prints. The
mission (two waypoints and RTL) is uploaded with the mission protocol (home set first), started
with MISSION_START, and MISSION_ITEM_REACHED must arrive for items 0, 1, 2, followed by
MISSION_CURRENT with state COMPLETE within 600 s of the simulation time the vehicle reports.
A second GCS attached after the flight (the vehicle has flown longer than attach_sitl's first
wait) counts its waits from the first time stamp it sees, and notices when the process ends.
"""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mpflight.harness import ATTACH_HEARTBEAT_S, SitlError, SitlTimeout, attach_sitl

ROOT = Path(__file__).resolve().parent.parent
SHORT = """QGC WPL 110
0\t0\t0\t16\t0\t0\t0\t0\t52.0722\t-0.6161\t100\t1
1\t0\t3\t16\t0\t0\t0\t0\t52.0767\t-0.6161\t900\t1
2\t0\t3\t16\t0\t0\t0\t0\t52.0767\t-0.6087\t920\t1
3\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""
SIM_LIMIT_S = 600.0


def test_gcs_uploads_and_starts_a_mission_and_every_item_is_reached(tmp_path):
    path = tmp_path / "short.waypoints"
    path.write_text(SHORT)
    log = tmp_path / "sitl.mcap"
    # no --gcs-target: the vehicle answers the GCS that speaks to the printed port
    proc = subprocess.Popen([sys.executable, "-m", "mpflight", "sitl", "--mission", str(path),
                             "--gcs-target", "none", "--log", str(log)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("SITL gcs="), line + proc.stderr.read()
        fields = dict(kv.split("=", 1) for kv in line.split()[1:])
        assert Path(fields["log"]) == log
        with attach_sitl(int(fields["gcs"]), log, process=proc) as gcs:
            hb = gcs.wait_message("HEARTBEAT", timeout=5.0)
            assert hb.type == mavlink2.MAV_TYPE_FIXED_WING
            assert hb.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
            gcs.fly(path)
            gcs.wait_mission_complete(timeout=SIM_LIMIT_S)
            assert gcs.sim_time_s < SIM_LIMIT_S, "done within 600 s since the vehicle's boot"
            seen = gcs.client.seen
            assert sorted(set(gcs.client.reached)) == [0, 1, 2]
            assert seen.get("HOME_POSITION", 0) >= 1
            assert seen.get("WIND_COV", 0) > 0 and seen.get("NAV_CONTROLLER_OUTPUT", 0) > 0
            flown = gcs.sim_time_s
        assert flown > ATTACH_HEARTBEAT_S + 10.0
        with attach_sitl(int(fields["gcs"]), log, process=proc) as late:
            _late_gcs_checks(late, flown, log)
            proc.send_signal(signal.SIGTERM)
            # the pair stops in wall time while lockstep runs on: 5 s of simulated time can pass
            # first, so the wait starts once the process has ended (a wait then says so)
            proc.wait(30)
            with pytest.raises(SitlError, match="a process ended"):
                late.wait_message("HEARTBEAT", lambda m: False, timeout=5.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert rc == 0
    from mcap.reader import make_reader
    with open(log, "rb") as f:
        assert make_reader(f).get_summary() is not None, "the companion closed its log"


def _late_gcs_checks(late, flown_s: float, log: Path) -> None:
    """A 3 s wait for the next HEARTBEAT (1 Hz) is met although the vehicle's clock is far past
    3 s; an unmet 2 s wait ends after 2-3 s of simulated time, naming the log."""
    late.wait_message("HEARTBEAT", timeout=3.0)
    assert late.sim_time_s >= flown_s
    sim0 = late.sim_time_s
    with pytest.raises(SitlTimeout) as failure:
        late.wait_altitude(5000.0, tol=1.0, timeout=2.0)
    assert 2.0 <= late.sim_time_s - sim0 <= 3.0, late.sim_time_s - sim0
    assert str(log) in str(failure.value)
