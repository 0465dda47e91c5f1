"""``mpflight bench``: one quick run writes the page with every section and its comparison.

The quick run takes about 10 s on an idle 2-core machine (30 s loaded), so it is in the default run.
"""
from __future__ import annotations

import importlib.util
import re
import subprocess
import sys

import pytest

from mpflight.cli import main

HEADINGS = ("## Machine and versions", "## Explicit MPC vs online QP solvers",
            "## mp-QP build time and regions vs PPOPT", "## MHE vs Kalman filter",
            "## SITL real-time factor", "## MCAP logging throughput")


def tables(section: str) -> list[list[list[str]]]:
    """The Markdown tables of ``section``: rows of cells, header and rule left out."""
    out, current = [], []
    for line in section.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            current.append(cells)
        elif current:
            out.append(current[2:])
            current = []
    return out


def sections(page: str) -> dict[str, str]:
    parts = re.split(r"(?m)^(?=## )", page)
    return {h: next(p for p in parts if p.startswith(h)) for h in HEADINGS}


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("bench") / "performance.md"
    proc = subprocess.run([sys.executable, "-m", "mpflight", "bench", "--quick", "-o", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = out.read_text()
    assert text.strip() in proc.stdout   # the page is also printed
    return text


def test_page_has_every_section_and_the_command(page):
    assert "mpflight bench --quick -o " in page
    s = sections(page)            # raises StopIteration if a heading is missing
    machine = dict(tables(s["## Machine and versions"])[0])
    assert int(machine["cores"]) >= 1 and machine["Python"].count(".") == 2
    assert "OPENBLAS_NUM_THREADS=1" in machine["BLAS threads"]   # pinned, even if numpy loaded first
    for pkg in ("numpy", "daqp", "piqp", "osqp", "jsbsim", "mcap"):
        assert re.match(r"\d+\.\d+", machine[pkg]), (pkg, machine[pkg])


def test_qp_section_compares_every_solver_on_both_axes(page):
    lon, lat = tables(sections(page)["## Explicit MPC vs online QP solvers"])
    for rows in (lon, lat):
        by = {r[0]: r for r in rows}
        assert list(by) == ["explicit", "daqp", "daqp warm", "piqp", "osqp default", "osqp tight"]
        for name, r in by.items():
            median, p99 = float(r[1]), float(r[2])
            assert 0 < median <= p99, r
        # the explicit law is the QP's exact solution (to 1e-6 in z), daqp is the reference
        assert float(by["explicit"][6]) <= 1e-6 and by["explicit"][4] == "0 outside"
        assert float(by["daqp"][6]) == 0.0 and float(by["daqp"][3]) > 0
        # the warm-started daqp.Model gives the same answers (to 1e-9) with none failed
        assert float(by["daqp warm"][6]) <= 1e-9 and by["daqp warm"][4] == "0 failed"
        # tight osqp is at least as close as osqp's defaults (1e-3 tolerances)
        assert float(by["osqp tight"][6]) <= float(by["osqp default"][6])


def test_mpqp_section_builds_the_double_integrators_and_handles_ppopt(page):
    s = sections(page)["## mp-QP build time and regions vs PPOPT"]
    (rows,) = tables(s)
    assert len(rows) == 6 and all(r[0].startswith("double integrator |x|<=") for r in rows)
    assert all(int(r[2]) > 0 and float(r[3]) > 0 and float(r[4]) > 0 for r in rows)
    if importlib.util.find_spec("ppopt") is None:
        assert "PPOPT is not installed" in s and all(r[5] == r[6] == "-" for r in rows)
    else:   # the same problem: the same partition
        assert all(r[5] == r[2] for r in rows)
    quoted = [r for r in rows if r[8] != "-"]
    assert [(r[1], r[8]) for r in quoted] == [("10", "0.11"), ("10", "0.56")]


def test_mhe_sitl_and_mcap_sections_have_their_rows(page):
    s = sections(page)
    flight, mhe = tables(s["## MHE vs Kalman filter"])
    (kf_row, mhe_row) = flight   # the flight's estimator, both options on the same messages
    assert kf_row[0] == "Kalman filter" and mhe_row[0] == "MHE (default)"
    assert int(kf_row[1]) == int(mhe_row[1]) > 0
    assert float(mhe_row[5]) < 1.0 and float(kf_row[5]) < 1.0   # m/s: a wind estimate, not noise
    assert mhe[0][0].startswith("Kalman") and mhe[1][0].startswith("MHE")
    assert float(mhe[1][2]) > 0 and float(mhe[1][5]) > 0
    *full, sitl = tables(s["## SITL real-time factor"])
    (breakdown,) = full            # benchmarks/full_loop.py is in the tree: its breakdown is shown
    parts = {r[0]: float(r[1]) for r in breakdown}
    assert {"physics (JSBSim step + state)", "logging (FlightLog)", "**total**"} <= set(parts)
    assert abs(sum(v for k, v in parts.items() if k != "**total**") - parts["**total**"]) < 0.05
    lockstep = next(r for r in sitl if r[0].startswith("lockstep"))
    assert float(lockstep[2]) > 0 and float(lockstep[3]) > 0
    asleep = next(r for r in sitl if "sleeping at once" in r[0])   # the wait without the spin
    assert float(asleep[2]) > 0 and float(asleep[3]) > 0
    (mcap,) = tables(s["## MCAP logging throughput"])
    assert {(r[0], r[1], r[2]) for r in mcap} == {(c, w, m) for c in ("zstd", "lz4", "none")
                                                  for w in ("foxglove", "mcap")
                                                  for m in ("mavlink", "raw only", "bare")}
    assert all(float(r[8]) == 1.0 for r in mcap if r[1] == "mcap")


def test_unknown_section_is_refused_by_name(capsys):
    assert main(["bench", "--only", "mcap,warp"]) == 2
    assert "unknown section(s) warp" in capsys.readouterr().err
