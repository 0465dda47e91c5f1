"""End to end through the fault proxies (issue 8, "Done when" items 1 and 2): a seeded
fault-injecting proxy (mpflight.faults) on the bridge link and on the GCS link. The lockstep run
is ``mpflight fly --link-faults`` (the command must say how many frames were re-sent); the
realtime run is on the harness (``sitl(realtime=True, link_faults=...)``), a GCS waiting in
simulated time. Both fly for minutes of wall time, so they are ``slow``; the faults themselves
are checked in tests/test_faults.py.
"""
from __future__ import annotations

import pytest

from mpflight.harness import DEFAULT_MISSION
from tests.fly_helpers import ROOT, fly

pytestmark = pytest.mark.slow


def _faults(run) -> dict:
    assert run.summary is not None, run.stderr[-3000:]
    return run.summary["link_faults"]


def test_lockstep_with_5_percent_loss_completes_and_reports_resent_frames(tmp_path):
    rows = (ROOT / "missions" / "default.waypoints").read_text().splitlines()
    mission = tmp_path / "short.waypoints"            # two waypoints of the default, then RTL
    rows = rows[:4] + ["3" + rows[-1][1:]]
    mission.write_text("\n".join(rows) + "\n")
    run = fly(tmp_path, "lockstep5", "--link-faults", "drop=0.05", "--fault-seed", "3",
              mission=mission)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.summary["completed"] and run.summary["end_reason"] == "complete"
    faults = _faults(run)
    for link in ("bridge", "gcs"):
        for direction in ("up", "down"):
            c = faults[link][direction]
            # both ways lossy at 5 % (4.5 sigma binomial band, at least 50 datagrams)
            assert c["received"] >= 50
            p = c.get("dropped", 0) / c["received"]
            sigma = (0.05 * 0.95 / c["received"]) ** 0.5
            assert abs(p - 0.05) <= 4.5 * sigma + 1 / c["received"], (link, direction, c)
    resent = run.summary["bridge_counters"]["resent_frames"]
    assert resent > 0
    assert f"bridge re-sent {resent} frames" in run.stdout


def test_realtime_with_10_percent_loss_jitter_duplicates_and_reordering_completes(sitl):
    from companion.metrics import flight_metrics

    gcs = sitl(realtime=True, speedup=3.0, fault_seed=5,
               link_faults="drop=0.1,jitter_ms=20,duplicate=0.01,reorder=0.01")
    gcs.fly(DEFAULT_MISSION)
    gcs.wait_mission_complete(timeout=600.0)          # about 210 s of flight
    gcs.pair.stop()                                   # the companion closes its log
    summary = flight_metrics(str(gcs.log), len(gcs.items))
    assert summary["completed"] and summary["waypoints_reached"] == 7, summary
    faults = gcs.faults.counters()
    assert (faults["bridge"]["seed"], faults["gcs"]["seed"]) == (5, 6)
    for link in ("bridge", "gcs"):
        for direction in ("up", "down"):
            c = faults[link][direction]
            assert c["dropped"] > 0 and c["delayed"] == c["received"] - c["dropped"] - c.get("cut", 0)
    assert faults["bridge"]["up"]["duplicated"] > 0 and faults["bridge"]["up"]["reordered"] > 0
