"""The public MAVLink test harness (issue 8, item 1): waits in simulation time, teardown, logs.

Each test starts a real bridge/companion pair in lockstep (about 1-2 s of wall time to start, a
few seconds to fly the first leg of the default mission).
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from mpflight.harness import DEFAULT_MISSION, SitlTimeout, start_sitl

ROOT = Path(__file__).resolve().parent.parent
RUN_TIMEOUT_S = 300


def test_short_mission_reaches_waypoint_1(sitl):
    from companion.flight.mission_files import load_mission

    short = list(load_mission(DEFAULT_MISSION).items[:2])   # two legs of about 600 m
    gcs = sitl(seed=2)
    gcs.upload_mission(short)
    gcs.arm()
    gcs.start_mission()
    sim0 = gcs.sim_time_s
    dist = gcs.wait_waypoint(1, max_dist=50, timeout=120)
    # about 1200 m at 23 m/s: reached within 120 s of sim time, within 50 m of the waypoint
    assert dist is not None and dist <= 50.0
    assert gcs.client.reached[:2] == [0, 1]
    assert gcs.sim_time_s - sim0 < 120.0
    # the last item reached: the companion says the mission is complete
    assert gcs.wait_statustext(r"^Mission complete$", timeout=30) == "Mission complete"


def test_unmet_altitude_times_out_in_simulation_time_naming_the_log(tmp_path):
    log = tmp_path / "unmet.mcap"
    with start_sitl(seed=4, log=log) as gcs:
        sim0 = gcs.sim_time_s
        with pytest.raises(SitlTimeout) as failure:
            gcs.wait_altitude(5000.0, tol=1.0, timeout=15.0)   # loitering near 1000 m AMSL
        waited = gcs.sim_time_s - sim0
    text = str(failure.value)
    # GLOBAL_POSITION_INT streams at several Hz of sim time: the timeout ends within 1 s of 15 s
    assert 15.0 <= waited <= 16.0, waited
    assert "15 s of simulation time" in text and str(log) in text
    assert log.exists() and log.stat().st_size > 0


FAILING_TEST = '''
pytest_plugins = ["mpflight.harness"]
import os


def test_fails_mid_flight(sitl):
    gcs = sitl(seed=5)
    with open(os.environ["PIDS_FILE"], "w") as f:
        f.write(" ".join(map(str, gcs.pids)))
    gcs.wait_message("HEARTBEAT", timeout=2)
    assert False, "a deliberate failure"


def test_runs_after_the_failure_in_the_same_process():
    # this pytest process is alive, so its children cannot have died with it
    pids = [int(x) for x in open(os.environ["PIDS_FILE"]).read().split()]
    left = [pid for pid in pids if os.path.exists(f"/proc/{pid}")]
    assert not left, f"left behind: {left}"
'''


def _run_pytest(test_file: Path, env_extra: dict[str, str]) -> subprocess.CompletedProcess:
    import os
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path, **env_extra}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(test_file)], cwd=test_file.parent, env=env, capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)


def test_failing_test_leaves_no_process_and_names_the_log(tmp_path):
    test_file = tmp_path / "test_fails.py"
    test_file.write_text(FAILING_TEST)
    pids_file = tmp_path / "pids"
    p = _run_pytest(test_file, {"PIDS_FILE": str(pids_file)})
    assert p.returncode == 1, p.stdout + p.stderr
    assert re.search(r"\b1 failed, 1 passed\b", p.stdout), p.stdout
    pids = [int(x) for x in pids_file.read_text().split()]
    assert len(pids) == 2
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists(), f"process {pid} left behind"
    assert "mpflight SITL logs (kept)" in p.stdout
    logs = re.findall(r"\S+sitl-0\.mcap", p.stdout)
    assert logs and Path(logs[0]).exists(), p.stdout


def readme_example() -> str:
    """The python block of the README section "Writing MAVLink-level tests"."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Writing MAVLink-level tests", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_readme_example_passes_as_written(tmp_path):
    test_file = tmp_path / "test_readme_example.py"
    test_file.write_text(readme_example())
    p = _run_pytest(test_file, {})
    assert p.returncode == 0, p.stdout + p.stderr
    assert re.search(r"\b1 passed\b", p.stdout), p.stdout
