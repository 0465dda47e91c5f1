"""The sections of ``mpflight bench`` (heavy imports; loaded by :mod:`mpflight.bench` in ``run``).

Each ``section_NAME(quick, seed) -> str`` measures with the functions of ``benchmarks/`` and
returns a Markdown section. Times are wall clock (``time.perf_counter``) unless a column says
CPU; microseconds (us) per call unless stated.
"""
from __future__ import annotations

import contextlib
import importlib.metadata
import importlib.util
import io
import os
import platform
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


class Page:
    """The Markdown page: a header (the command, the date) and the sections in order."""

    def __init__(self, command: str, quick: bool):
        self.parts = [
            "# Performance\n",
            "Every figure on this page was measured in one run of one process (the lockstep rows "
            "start the bridge as a second process), each next to its comparison, by\n",
            f"```\n{command}\n```\n",
            f"run at {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC"
            + (" with `--quick` (small sizes: a smoke run, not figures to quote)" if quick else "")
            + ". Regenerate with the same command from a source checkout (it imports the "
            "measuring functions of `benchmarks/` and the closed-loop scenario of `tests/`); "
            "`--only qp,mpqp,mhe,sitl,mcap` picks sections, `--quick` shrinks every size. "
            "PPOPT is measured when the optional extra is installed (`pip install -e .[ppopt]`), "
            "osqp comes with the `bench` extra. BLAS runs on one thread. The scripts under "
            "`benchmarks/` measure each part in more detail on their own.\n"]

    def add(self, section: str) -> None:
        self.parts.append(section)

    def text(self) -> str:
        return "\n".join(self.parts)


def table(head: list[str], rows: list[list]) -> str:
    """A Markdown table; floats are formatted by the caller, ``|`` in a cell is escaped."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    from mpflight.bench import BLAS_VARS, VERSIONED
    load = os.getloadavg()
    rows = [["CPU", cpu_model()], ["cores", os.cpu_count()],
            ["load average (1, 5, 15 min) at start", ", ".join(f"{x:.2f}" for x in load)],
            ["OS", platform.platform()], ["Python", platform.python_version()],
            ["BLAS threads", ", ".join(f"{v}={os.environ.get(v)}" for v in BLAS_VARS)]]
    rows += [[name, _version(name)] for name in VERSIONED]
    note = ""
    if load[0] > 0.5 * (os.cpu_count() or 1):
        note = ("\nThe machine was loaded (load average above half its cores) when this run "
                "started: other jobs share it, so wall-clock figures are pessimistic; ratios "
                "measured in the same run (interleaved where the table says so) are the figures "
                "to compare.\n")
    return "## Machine and versions\n\n" + table(["what", "value"], rows) + note


def _us(x) -> str:
    return f"{1e6 * x:.1f}"


# ------------------------------------------------------------------------------------------------
# explicit MPC vs online QP solvers on the autopilot's QPs
# ------------------------------------------------------------------------------------------------

def _autopilot_parameters(ap, quick: bool, seed: int) -> tuple[dict[str, np.ndarray], list[str]]:
    """Parameters the autopilot met in closed loop: tests/test_autopilot.py's scenario (climb,
    speed step, 90 deg turn) flown against JSBSim on noisy measurements, in a few winds."""
    from benchmarks.autopilot import _wind
    from tests.test_autopilot import END_T, fly
    winds = ["calm", "10@270"] if quick else ["calm", "10@0", "10@270", "15@270"]
    thetas: dict[str, list] = {"lon": [], "lat": []}
    for i, name in enumerate(winds):
        log = fly(ap, _wind(name), end=30.0 if quick else END_T, noise_seed=seed + i)
        for k in thetas:
            thetas[k].append(log[f"theta_{k}"])
    return {k: np.vstack(v) for k, v in thetas.items()}, winds


def section_qp(quick: bool, seed: int) -> str:
    from benchmarks.autopilot import OsqpQP, solver_times
    from benchmarks.online_timing import DaqpWarm
    from companion.flight.autopilot import Autopilot
    from companion.theory.mpqp import OnlineQP

    ap = Autopilot.load(log=io.StringIO())
    thetas, winds = _autopilot_parameters(ap, quick, seed)
    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000, "polishing": True}
    out = ["## Explicit MPC vs online QP solvers, on the autopilot's own QPs\n",
           f"The longitudinal and lateral condensed QPs of `companion/flight/autopilot.py`, at the "
           f"parameters the autopilot met flying the closed-loop test's scenario "
           f"(`tests/test_autopilot.py`: climb, speed step, 90 deg turn) against JSBSim on noisy "
           f"measurements (seeds {seed}..{seed + len(winds) - 1}) in the winds "
           f"{', '.join(winds)}. Per parameter, one after the other (so all see the same "
           "machine load): the axis's explicit law (`Solution.hinted('table')`: from the "
           "previous region, one stacked product gives the facet test and the affine law, a miss "
           "walks to the neighbour across the most violated facet, docs/mpqp.md; the autopilot "
           "calls its float-list variant `Axis.evaluate`), daqp and piqp "
           "(forming H theta + c and b + F theta included, as `OnlineQP`: `daqp.solve` from "
           "scratch each call), daqp warm (`daqp.Model` set up once, updated and warm-started "
           "from the previous working set each call, cost and bounds by one stacked product: "
           "`benchmarks/online_timing.py`), osqp with its default "
           f"settings and with tight ones ({', '.join(f'{k}={v}' for k, v in tight.items())}), "
           "both warm-started. Error: max-norm of z minus daqp's z (daqp at 1e-10 is the exact "
           "solution here), median and worst over the parameters.\n"]
    for axis in ("lon", "lat"):
        ax = getattr(ap, axis)
        problem = ax.mpc.to_mpqp()
        solvers = {"daqp": OnlineQP(problem, "daqp", parameter_set=False).solve,
                   "daqp warm": DaqpWarm(problem).solve,
                   "piqp": OnlineQP(problem, "piqp", parameter_set=False).solve,
                   "osqp default": OsqpQP(problem).solve,
                   "osqp tight": OsqpQP(problem, **tight).solve}
        th = thetas[axis]
        times, answers = solver_times(ap, th, axis, solvers)
        exact = answers["daqp"]
        z_explicit = ax.solution.evaluate_batch(th, method="table")
        answers = {"explicit": z_explicit} | answers
        t_explicit = np.nanmedian(times["explicit"])
        rows = []
        for name, t in times.items():
            ok = np.isfinite(t)
            err = np.abs(answers[name] - exact).max(axis=1)
            both = np.isfinite(err)
            misses = int((~np.isfinite(answers[name][:, 0])).sum())
            rows.append([name, _us(np.median(t[ok])), _us(np.percentile(t[ok], 99)),
                         f"{np.median(t[ok]) / t_explicit:.1f}",
                         f"{misses}" + (" outside" if name == "explicit" else " failed"),
                         f"{np.median(err[both]):.1e}", f"{err[both].max():.1e}"])
        out.append(f"**{axis}**: {problem.Q.shape[0]} decision variables, {problem.n_constraints} "
                   f"constraints, {problem.H.shape[1]} parameters, "
                   f"{len(ax.solution.regions)} regions; {len(th)} parameters.\n")
        out.append(table(["method", "median us", "p99 us", "median / explicit", "no answer",
                          "median error", "max error"], rows))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------
# mp-QP build vs PPOPT
# ------------------------------------------------------------------------------------------------

def _ppopt_build(problem, repeat: int):
    """(regions, best seconds) of PPOPT's geometric algorithm on ``problem``, or None when
    PPOPT is not installed."""
    if importlib.util.find_spec("ppopt") is None:
        return None
    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
    from ppopt.mpqp_program import MPQP_Program
    best, regions = np.inf, 0
    for _ in range(repeat):
        with contextlib.redirect_stdout(io.StringIO()):   # PPOPT prints its starting active set
            t0 = time.perf_counter()
            prog = MPQP_Program(problem.A, problem.b.reshape(-1, 1), problem.c.reshape(-1, 1),
                                problem.H, problem.Q, problem.A_t, problem.b_t.reshape(-1, 1),
                                problem.F)
            sol = solve_mpqp(prog, mpqp_algorithm.geometric)
            best = min(best, time.perf_counter() - t0)
        regions = len(sol.critical_regions)
    return regions, best


def _ppopt_solvers() -> str:
    from ppopt.solver import default_solver_options
    return ", ".join(f"{k} {v}" for k, v in default_solver_options().items() if k in ("lp", "qp"))


def section_mpqp(quick: bool, seed: int) -> str:
    from benchmarks.mpqp_bench import PPOPT_SECONDS, controllers
    from companion.theory.mpqp import solve

    repeat = 1 if quick else 3
    have_ppopt = importlib.util.find_spec("ppopt") is not None
    rows = []
    for name, N, mpc in controllers():
        if not name.startswith("double integrator"):
            continue
        problem = mpc.to_mpqp()
        builds = [solve(problem, seed=seed) for _ in range(repeat)]
        nocov = min(solve(problem, coverage_samples=0, seed=seed).seconds for _ in range(repeat))
        ours = min(b.seconds for b in builds)
        pp = _ppopt_build(problem, repeat)
        quoted = PPOPT_SECONDS.get((name, N))
        rows.append([name, N, len(builds[0].regions), f"{ours:.3f}", f"{nocov:.3f}",
                     "-" if pp is None else pp[0], "-" if pp is None else f"{pp[1]:.3f}",
                     "-" if pp is None else f"{pp[1] / nocov:.1f}",
                     "-" if quoted is None else f"{quoted:.2f}"])
    ppopt_note = (f"PPOPT {_version('ppopt')} is installed and was measured in this run (its "
                  "geometric algorithm, the problem handed over unchanged: the same arrays, "
                  "PPOPT's own redundancy removal included in its time; its sub-solvers "
                  f"{_ppopt_solvers()})." if have_ppopt else
                  "PPOPT is not installed, so its columns are skipped (`pip install "
                  "mpflight[ppopt]` to measure it); the quoted column is PPOPT's published time "
                  "for its geometric algorithm on a 2-core machine, a reference only.")
    return ("## mp-QP build time and regions vs PPOPT\n\n"
            "The double-integrator MPC problems of `benchmarks/mpqp_bench.py` (A = [[1, 1], [0, 1]], "
            "B = [0.5, 1]', Q = I, R = 1, |u| <= 1, |x| <= bound, horizon N). Build seconds are the "
            f"best of {repeat}: ours with the default 1000-sample coverage check and without it "
            "(the like-for-like figure against PPOPT, which has none). "
            f"{ppopt_note}\n\n"
            + table(["problem", "N", "regions", "build s", "no-coverage s", "PPOPT regions",
                     "PPOPT s", "PPOPT / ours (no-cov)", "PPOPT quoted s"], rows))


# ------------------------------------------------------------------------------------------------
# MHE vs Kalman
# ------------------------------------------------------------------------------------------------

def _ms(times) -> list[str]:
    t = np.asarray(times) * 1e3
    return [f"{np.median(t[:, 0]):.3f}", f"{np.percentile(t[:, 0], 99):.3f}",
            f"{np.median(t[:, 1]):.3f}"]


def _wind_estimator(quick: bool, seed: int) -> str:
    """The flight's wind estimator (MHE, its default, and its Kalman option) on JSBSim flights:
    per-fix solve time (the estimator's own clock) and horizontal RMS error after 20 s."""
    from benchmarks.wind_estimation import CASES
    from companion.flight.wind import WindEstimator
    from tests.wind_flight import feed, fly, scenario_for
    cases, duration = (CASES[:1], 40.0) if quick else (CASES, 110.0)
    times: dict[str, list[float]] = {"mhe": [], "kf": []}
    rms: dict[str, list[float]] = {"mhe": [], "kf": []}
    for speed, frm in cases:
        flight = fly(scenario_for(speed, frm, seed=seed + 1), duration)
        for name in times:
            track = feed(flight, WindEstimator(estimator=name))
            times[name] += [e.solve_time_s for e in track.estimates
                            if e.steps and e.status != "predicted"]
            rms[name].append(track.horizontal_rms(20.0))
    kf_median = np.median(times["kf"])
    rows = [[label, len(times[k]), _us(np.median(times[k])), _us(np.percentile(times[k], 99)),
             f"{np.median(times[k]) / kf_median:.1f}", f"{np.mean(rms[k]):.3f}",
             f"{np.max(rms[k]):.3f}"]
            for k, label in (("kf", "Kalman filter"), ("mhe", "MHE (default)"))]
    winds = ", ".join(f"{v:g}@{d:g}" for v, d in cases)
    return ("**The flight's wind estimator** (`companion/flight/wind.py`, as in "
            "`benchmarks/wind_estimation.py`): in-process JSBSim flights with the bridge's "
            f"default seeded sensors (seed {seed + 1}), {duration:g} s each, winds {winds}; both "
            "estimators on the same recorded messages. Time per fix by the estimator's own clock "
            "(wall, us); horizontal wind RMS error after 20 s, m/s.\n\n"
            + table(["estimator", "fixes", "median us", "p99 us", "median / Kalman",
                     "mean RMS m/s", "worst RMS m/s"], rows))


def section_mhe(quick: bool, seed: int) -> str:
    from benchmarks.mhe_bench import HORIZONS, scenario, time_kalman, time_online
    steps = 300 if quick else 2000
    horizons = HORIZONS[:1] if quick else HORIZONS
    system, cons, ys, us = scenario(seed + 1, steps)
    tk = np.asarray(time_kalman(system, ys, us))
    k_med = np.median(tk[:, 0])
    rows = [["Kalman filter (steady gain)", "-"] + _ms(tk) + ["1.0", ""]]
    for N in horizons:
        mhe, t, methods, _ = time_online(system, cons, ys, us, N)
        t = np.asarray(t)
        rows.append(["MHE (online, constrained)", N] + _ms(t)
                     + [f"{np.median(t[:, 0]) / k_med:.1f}",
                        ", ".join(f"{k} {v}" for k, v in sorted(methods.items()))])
    return ("## MHE vs Kalman filter: time per estimator step\n\n"
            + _wind_estimator(quick, seed) + "\n**The estimators alone** "
            f"(`benchmarks/mhe_bench.py`'s model): a seeded (seed {seed + 1}) random stable 6-state "
            "system with 3 wind disturbances estimated as random-walk states (n = 9, 4 outputs), "
            "|wind| <= 12 and |increment| <= 0.25 as MHE constraints, gusts that make them active; "
            f"{steps} steps. Times per `step()` in ms (wall clock; CPU time in the last time column, "
            "which leaves out preemption), MHE over its steady phase (after the window fills); the "
            "paths column counts how each MHE step was solved.\n\n"
            + table(["estimator", "N", "wall median ms", "wall p99 ms", "CPU median ms",
                     "median / Kalman", "paths"], rows))


# ------------------------------------------------------------------------------------------------
# SITL real-time factor
# ------------------------------------------------------------------------------------------------

def _fly(quick: bool) -> str:
    """``mpflight fly`` end to end (two processes, lockstep over UDP, startup included)."""
    if quick:
        return "`mpflight fly` end to end is left out of `--quick` runs.\n"
    from benchmarks.full_loop import fly_run
    s = fly_run(0.0)
    return (f"**`mpflight fly` end to end** (two processes, lockstep over UDP, default mission, "
            f"startup included): {s['sim_seconds']:.0f} s simulated in {s['wall_seconds']:.1f} s "
            f"wall = **{s['realtime_factor']:.1f}x real time**; completed: {s['completed']}, "
            f"{s.get('mpc_infeasible', '?')} infeasible MPC steps, "
            f"{s.get('mpc_fallbacks', '?')} fallbacks.\n")


def _full_loop(duration: float, quick: bool) -> str:
    if importlib.util.find_spec("benchmarks.full_loop") is None:
        return ("The full loop's breakdown (`benchmarks/full_loop.py`, companion + bridge + "
                "logging) is not in this checkout yet, so only the bridge's rows are shown.\n")
    from benchmarks.full_loop import in_process
    with tempfile.TemporaryDirectory() as tmp:
        parts = in_process(duration, str(Path(tmp) / "bench.mcap"))
    sim, wall = parts.pop("_sim"), parts.pop("_wall")
    total = sum(parts.values())
    rows = [[name, f"{1000 * cpu / sim:.2f}", f"{100 * cpu / total:.1f} %"]
            for name, cpu in parts.items()]
    rows.append(["**total**", f"{1000 * total / sim:.2f}", "100 %"])
    return (f"**Full loop, in one process** (`benchmarks/full_loop.py`): bridge frame loop and "
            f"companion core back to back on the default mission, MPC autopilot, MHE wind, "
            f"logging on; {sim:.0f} s simulated. Real-time factor {sim / total:.1f}x per CPU "
            f"second, {sim / wall:.1f}x wall (no UDP round trip). Where the CPU time goes:\n\n"
            + table(["part", "CPU ms per simulated s", "share"], rows) + "\n" + _fly(quick))


def _fresh_lockstep(duration: float, controls, spin_s: float | None = None) -> list:
    """``benchmarks.bridge_lockstep.lockstep`` with its client in a fresh process, as a user's
    would be: in this big process (every section's data loaded) the same client measured 72x
    against 115x alone."""
    import json
    import subprocess
    import sys
    spin = "" if spin_s is None else f", {spin_s!r}"
    code = ("import json; from benchmarks.bridge_lockstep import lockstep; "
            f"print(json.dumps(lockstep({duration!r}, {[float(c) for c in controls]!r}{spin})))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"lockstep benchmark child failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def section_sitl(quick: bool, seed: int) -> str:
    from benchmarks.bridge_lockstep import RATE, free_running
    from sim_bridge.scenario import Scenario
    from sim_bridge.trim import trim
    duration = 5.0 if quick else 60.0
    free = free_running(round(duration * RATE))
    controls = trim(lat_deg=Scenario().start.lat_deg).controls
    wall_fps, cpu_fps, answers, bridge_us, client_us = _fresh_lockstep(duration, controls)
    asleep_fps, asleep_cpu_fps, *_ = _fresh_lockstep(duration, controls, 0.0)
    rows = [[name, f"{w:.0f}", f"{w / RATE:.1f}", f"{c / RATE:.1f}"] for name, w, c in free]
    rows.append(["lockstep, trivial client (2 processes, UDP)", f"{wall_fps:.0f}",
                 f"{wall_fps / RATE:.1f}", f"{cpu_fps / RATE:.1f}"])
    rows.append(["the same, both sides sleeping at once (`--lockstep-spin 0`)", f"{asleep_fps:.0f}",
                 f"{asleep_fps / RATE:.1f}", f"{asleep_cpu_fps / RATE:.1f}"])
    return ("## SITL real-time factor\n\n"
            + _full_loop(duration, quick) + "\n"
            f"**Bridge** (`benchmarks/bridge_lockstep.py`): {duration:g} s simulated at "
            f"{RATE:g} Hz each row, one run each. Real-time factor = simulated time / wall time "
            "(what a user sees) and / CPU time of the processes involved (what an idle core per "
            "process approaches). In lockstep both sides first poll for 0.5 ms before they sleep "
            "(`lockstep.spin_s`, docs/bridge.md), which counts as CPU; the last row sleeps at "
            f"once. Spinning, the bridge spent {bridge_us:.0f} us of CPU a frame and the client "
            f"{client_us:.0f} us ({answers} frames answered).\n\n"
            + table(["loop", "frames/s", "x real time (wall)", "x real time (CPU)"], rows))


# ------------------------------------------------------------------------------------------------
# MCAP logging throughput
# ------------------------------------------------------------------------------------------------

def section_mcap(quick: bool, seed: int) -> str:
    from benchmarks.logger_bench import COLUMNS, logging_ms_per_sim_s, measure, table_rows
    n_frames, repeats = (500, 1) if quick else (4000, 3)
    n, raw_bytes, rows = measure(n_frames, repeats)
    ms = {w: logging_ms_per_sim_s(rows, n_frames, w) for w in ("foxglove", "mcap")}
    return ("## MCAP logging throughput\n\n"
            f"`benchmarks/logger_bench.py`: {n} MAVLink messages of typical lockstep traffic "
            f"({n_frames} frames of 4 ms, {raw_bytes / n:.0f} bytes a message), best of {repeats}, "
            "with each MCAP writer: `foxglove` (foxglove-sdk's native writer, the log's) and `mcap` "
            "(the mcap package's Python writer). `mavlink` is `FlightLog.mavlink` as the companion "
            "calls it (raw bytes + decoded JSON: two MCAP messages each), `raw only` without the "
            "JSON, `bare` the writer alone with the same bytes (the library's ceiling); `vs mcap` "
            "is the mcap writer's time over the row's, measured in the same run.\n\n"
            + table(COLUMNS, table_rows(n, rows))
            + f"\nWith zstd, raw + decoded, logging costs {ms['foxglove']:.1f} ms per simulated "
              f"second of this traffic ({ms['mcap']:.1f} with the mcap writer): logging alone "
              f"allows at most {1e3 / ms['foxglove']:.0f}x real time.\n")
