"""The bridge's frame loop: lockstep with the companion, realtime pacing, or open-loop trim hold.

Frame k is: read the FDM state, send frame k's messages (:mod:`sim_bridge.frames`), obtain the
controls for frame k, apply them, set the wind of frame k (steady + gusts), step JSBSim once.

- **lockstep** (default): the controls of frame k come from the HIL_ACTUATOR_CONTROLS whose
  ``time_usec`` echoes frame k's. If none arrives within ``lockstep.timeout_s`` (wall clock) the
  frame's HIL_SENSOR is re-sent (same bytes), up to ``lockstep.resends`` times; then the bridge
  keeps the last command, logs it, counts a lockstep timeout and treats the link as lost: it goes
  on paced by the wall clock (``lockstep.speedup``), still sending every frame, and returns to
  lockstep as soon as an answer echoing the current frame arrives. If no answer has come for
  ``failsafe.timeout_s`` of simulation time, the failsafe flies (:mod:`sim_bridge.failsafe`).
  Before frame 0 is answered the bridge waits up to ``lockstep.connect_timeout_s`` for a companion.
  With ``lockstep.pace`` > 0 a lockstep frame also waits for its wall-clock slot, ``(k - k0)
  dt / pace`` after frame k0 (the first answered one, or the first after a lost link's end), so
  the flight runs at most ``pace`` times real time (PX4's lockstep speed factor): the same
  commands and physics, only slower (the scenario's digest, which frame 0's STATUSTEXT
  carries, records the pace).
- **realtime**: frame k starts at wall time ``k dt / speedup``; the latest command received is
  applied whatever its ``time_usec``; ``failsafe.timeout_s`` without one engages the failsafe.
- **hold-trim**: no companion; the trim controls are held and frames run as fast as they can.
"""
from __future__ import annotations

import logging
import math
import time
import zlib
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from sim_bridge.failsafe import Failsafe
from sim_bridge.frames import FrameEncoder, frame_time_us
from sim_bridge.mavlink_io import ActuatorControls, MavlinkLink, mavlink2
from sim_bridge.scenario import TURBULENCE_SEVERITIES, Scenario, Turbulence

__all__ = ["BridgeError", "BridgeCounters", "RunResult", "Bridge", "configure_turbulence",
           "turbulence_seed", "start_vehicle", "MODES"]

log = logging.getLogger("sim_bridge")

MODES = ("lockstep", "realtime", "hold-trim")
_FT = 0.3048


class BridgeError(RuntimeError):
    """The bridge cannot run (no companion, trim failed); the CLI exits with code 1."""


@dataclass
class BridgeCounters:
    """The loop's counters, reported at exit and in SYS_STATUS (``docs/bridge.md``)."""
    frames: int = 0
    answers: int = 0              # lockstep answers / realtime commands applied
    stale_answers: int = 0        # HIL_ACTUATOR_CONTROLS echoing another frame (e.g. duplicates)
    resent_frames: int = 0        # HIL_SENSOR re-sends after a lockstep timeout
    lockstep_timeouts: int = 0    # frames given up on (last command kept)
    link_lost: int = 0            # transitions into the lost-link state
    failsafe_engagements: int = 0
    bad_commands: int = 0         # HIL_ACTUATOR_CONTROLS with non-finite controls
    ignored_messages: int = 0     # valid messages the bridge has no use for (HEARTBEAT, ...)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class RunResult:
    """What a run did: first and last FDM states, counters, and the wall time it took."""
    frames: int
    sim_time_s: float
    wall_s: float
    start: Any
    end: Any
    counters: dict[str, int]
    cpu_s: float = 0.0            # CPU time of this process over the frames


    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_s if self.wall_s > 0 else math.inf


def turbulence_seed(seed: int) -> int:
    """JSBSim's ``atmosphere/randomseed`` for scenario ``seed`` (its own stream, 31 bits)."""
    ss = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(b"turbulence"),))
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def configure_turbulence(exec_: Any, turbulence: Turbulence, seed: int) -> None:
    """Switch on JSBSim's MIL-spec Dryden turbulence (turb-type 3) seeded from ``seed``.

    Verified deterministic on JSBSim 1.3.3: same ``randomseed``, same gust history.
    """
    if turbulence.severity == "none":
        return
    index, w20 = TURBULENCE_SEVERITIES[turbulence.severity]
    if turbulence.wind_at_20ft_mps >= 0.0:
        w20 = turbulence.wind_at_20ft_mps
    exec_["atmosphere/randomseed"] = turbulence_seed(seed)
    exec_["atmosphere/turb-type"] = 3
    exec_["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20 / _FT
    exec_["atmosphere/turbulence/milspec/severity"] = index


#: JSBSim's MIL-F-8785C turbulence (FGWinds, turb-type 3, on the altitude above sea level): the
#: low-altitude model, its intensity from the wind at 20 ft, below 1000 ft; a blend up to 2000
#: ft; above it the medium/high-altitude model, whose intensity is the severity's alone
#: (isotropic sigma from the probability-of-exceedance table, scale length 1750 ft). m.
HIGH_ALTITUDE_TURBULENCE_M = 2000 * _FT


def start_vehicle(scenario: Scenario) -> tuple[Any, Any]:
    """Trim at the scenario's airspeed, altitude, heading and steady wind, start the FDM there
    (turbulence configured); returns (fdm, trim point). Raises BridgeError if trim fails."""
    from sim_bridge.fdm import AerosondeFDM
    from sim_bridge.trim import start_trimmed, trim
    from contract.wind import wind_from

    st = scenario.start
    wind = wind_from(scenario.wind.speed_mps, scenario.wind.from_deg)
    dt = 1.0 / scenario.physics_rate_hz
    tp = trim(st.airspeed_mps, st.alt_m, wind_ned=wind, heading_rad=math.radians(st.heading_deg),
              dt=dt, lat_deg=st.lat_deg)
    if not tp.converged:
        raise BridgeError(f"trim did not converge at {st.airspeed_mps} m/s, {st.alt_m} m "
                          f"(residual {tp.residual:.3g})")
    fdm = AerosondeFDM(dt=dt)
    start_trimmed(fdm, tp, st.lat_deg, st.lon_deg)
    configure_turbulence(fdm.exec, scenario.wind.turbulence, scenario.seed)
    _warn_unused_wind_at_20ft(scenario.wind.turbulence, st.alt_m)
    return fdm, tp


def _warn_unused_wind_at_20ft(turbulence: Turbulence, alt_m: float) -> None:
    """A given ``wind_at_20ft_mps`` changes nothing at a start above
    ``HIGH_ALTITUDE_TURBULENCE_M``: say so, naming the key (a flight that descends below it
    would use it)."""
    if (turbulence.severity != "none" and turbulence.wind_at_20ft_mps >= 0.0
            and alt_m > HIGH_ALTITUDE_TURBULENCE_M):
        log.warning(f"wind.turbulence.wind_at_20ft_mps = {turbulence.wind_at_20ft_mps:g} has no "
                    f"effect at the start altitude {alt_m:.0f} m: above "
                    f"{HIGH_ALTITUDE_TURBULENCE_M:.0f} m (2000 ft) above sea level JSBSim's "
                    f"MIL-F-8785C model takes the turbulence intensity from the severity alone "
                    f"(docs/bridge.md)")


def _sleep_until(deadline: float) -> None:
    """Sleep until ``deadline`` (``time.perf_counter`` seconds); at once if it has passed."""
    left = deadline - time.perf_counter()
    if left > 0.0:
        time.sleep(left)


class Bridge:
    """Runs frames of ``fdm`` (an ``AerosondeFDM`` or anything with ``state``, ``set_controls``,
    ``set_steady_wind_ned``, ``step``) and talks to the companion through ``link``."""

    def __init__(self, scenario: Scenario, fdm: Any, link: MavlinkLink, trim_controls: np.ndarray,
                 trim_pitch_rad: float, mode: str = "lockstep") -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.sc = scenario
        self.fdm = fdm
        self.link = link
        self.mode = mode
        self.fs = scenario.physics_rate_hz
        self.encoder = FrameEncoder(scenario, link)
        self.encoder.status_counters = self._status_counters
        self.failsafe = Failsafe(scenario.failsafe, trim_controls, trim_pitch_rad)
        self.command = np.asarray(trim_controls, dtype=float).copy()
        self.counters = BridgeCounters()
        self.stop_requested = False
        self._steady_wind = np.asarray(getattr(fdm, "steady_wind_ned", np.zeros(3)), dtype=float)
        self.encoder.mean_wind_ned = tuple(self._steady_wind.tolist())
        self._last_command_t = 0.0
        self._lost_since: tuple[int, float] | None = None   # (frame, wall time) the link was lost

    # ------------------------------------------------------------------ the loop
    def run(self, duration_s: float | None) -> RunResult:
        """Run ``duration_s`` seconds of simulation (None: until :attr:`stop_requested`)."""
        n = math.inf if duration_s is None else round(duration_s * self.fs)
        start = self.fdm.state()
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        k = 0
        # the seed and the scenario's digest go into the flight log with frame 0
        self._queue_statustext(mavlink2.MAV_SEVERITY_INFO,
                               f"seed {self.sc.seed} scenario {self.sc.digest()}")
        read, send = self.fdm.state, self.encoder.send_frame
        set_controls, step, counters = self.fdm.set_controls, self.fdm.step, self.counters
        gusts = self.sc.wind.gusts
        pace = self.sc.lockstep.pace if self.mode == "lockstep" else 0.0
        anchor: tuple[int, float] | None = None   # (frame, wall time) the pace counts from
        while k < n and not self.stop_requested:
            state = start if k == 0 else read()
            sensor_bytes = send(k, state)
            answered = False
            if k == 0 and self.mode == "lockstep":
                self._connect(sensor_bytes)
                answered = True
                wall0, cpu0 = time.perf_counter(), time.process_time()
            set_controls(self._controls_for(k, state, sensor_bytes, wall0, answered))
            if pace:
                if self._lost_since is not None:     # paced as a lost link; back: re-anchor
                    anchor = None
                elif anchor is None:
                    anchor = (k, time.perf_counter())
                else:
                    _sleep_until(anchor[1] + (k - anchor[0]) / (self.fs * pace))
            if gusts:
                self._apply_wind(k / self.fs)
            step()
            k += 1
            counters.frames = k
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        self.counters.failsafe_engagements = self.failsafe.engagements
        return RunResult(k, k / self.fs, wall, start, self.fdm.state(), self.all_counters(), cpu)

    def all_counters(self) -> dict[str, int]:
        """Bridge and link counters in one dict."""
        out = self.counters.as_dict()
        out["failsafe_engagements"] = self.failsafe.engagements
        out.update(self.link.counters.as_dict())
        return out

    def _status_counters(self) -> dict[str, int]:
        c = self.link.counters
        return {"malformed": c.malformed, "unknown": c.unknown,
                "lockstep_timeouts": self.counters.lockstep_timeouts,
                "resent_frames": self.counters.resent_frames,
                "failsafe_engagements": self.failsafe.engagements}

    def _notice(self, text: str, short: str) -> None:
        """Log ``text`` and tell the companion in a STATUSTEXT (WARNING) with the next frame, so
        it reaches the flight log too."""
        log.warning(text)
        self._queue_statustext(mavlink2.MAV_SEVERITY_WARNING, short)

    def _queue_statustext(self, severity: int, text: str) -> None:
        self.link.queue(mavlink2.MAVLink_statustext_message(
            severity, f"bridge: {text}"[:50].encode()))

    def _apply_wind(self, t_s: float) -> None:
        """Steady wind plus the scenario's gusts at ``t_s`` (called only when it has gusts), set
        on JSBSim's ``atmosphere/wind-*-fps`` for the step from ``t_s``; the next frame's truth
        reports it as the mean wind (``FrameEncoder.mean_wind_ned``, DEBUG_VECT ``WIND_MEAN``)."""
        w = self._steady_wind.copy()
        for g in self.sc.wind.gusts:
            w += g.velocity(t_s)
        self.fdm.set_steady_wind_ned(w)
        self.encoder.mean_wind_ned = tuple(w.tolist())

    # ------------------------------------------------------------------ controls per mode
    def _controls_for(self, k: int, state: Any, sensor_bytes: bytes, wall0: float,
                      answered: bool) -> np.ndarray:
        """Frame k's controls: the companion's, the last kept, or the failsafe's."""
        t_s = k / self.fs
        if self.mode == "hold-trim":
            return self.command
        if answered:
            pass
        elif self.mode == "lockstep" and self._lost_since is None:
            if not self._lockstep_answer(k, sensor_bytes):
                self._lose_link(k)
        else:
            self._paced_receive(k, wall0)
        if t_s - self._last_command_t > self.sc.failsafe.timeout_s:
            if not self.failsafe.active:
                self._notice(f"t={t_s:.3f} s: no actuator command for "
                             f"{t_s - self._last_command_t:.2f} s: failsafe engaged (trim, wings "
                             f"level, then circle)", "failsafe engaged")
            self.failsafe.engage(t_s)
        if self.failsafe.engaged_at is not None:    # failsafe.active, without the call
            return self.failsafe.controls(t_s, state.euler, state.omega_body)
        return self.command

    def _connect(self, sensor_bytes: bytes) -> None:
        """Wait for the companion's first answer to frame 0, re-sending frame 0 meanwhile."""
        ls = self.sc.lockstep
        deadline = time.perf_counter() + ls.connect_timeout_s
        t_us = frame_time_us(0, self.fs)
        while True:
            if self._wait_for(t_us, min(deadline, time.perf_counter() + ls.timeout_s),
                              spin_s=ls.spin_s):
                return
            if self.stop_requested:
                return
            if time.perf_counter() >= deadline:
                raise BridgeError(f"no companion answered frame 0 within "
                                  f"{ls.connect_timeout_s:g} s (sending to {self.link.target}); "
                                  f"start one, or fly without one: mpflight sim --hold-trim")
            self.link.send_raw(sensor_bytes)

    def _lockstep_answer(self, k: int, sensor_bytes: bytes) -> bool:
        """Wait for frame k's answer, re-sending its HIL_SENSOR on each timeout."""
        ls = self.sc.lockstep
        t_us = self.encoder.t_us            # frame k's, sent just now
        for attempt in range(ls.resends + 1):
            if self._wait_for(t_us, time.perf_counter() + ls.timeout_s, spin_s=ls.spin_s):
                return True
            if attempt < ls.resends:
                self.link.send_raw(sensor_bytes)
                self.counters.resent_frames += 1
        self.counters.lockstep_timeouts += 1
        self._notice(f"frame {k} (t={k / self.fs:.3f} s): no lockstep answer after {ls.resends} "
                     f"re-sends; keeping the last command, pacing by the wall clock until the "
                     f"companion answers", f"lockstep timeout at t={k / self.fs:.3f} s")
        return False

    def _lose_link(self, k: int) -> None:
        self._lost_since = (k, time.perf_counter())
        self.counters.link_lost += 1

    def _paced_receive(self, k: int, wall0: float) -> None:
        """Realtime / lost link: receive until frame k's wall-clock slot ends.

        With the link lost, any valid command (whatever frame it echoes: a restarted companion
        may lag a frame or two behind the paced frames) shows the companion is back."""
        speedup = self.sc.lockstep.speedup
        k0, w0 = self._lost_since if self._lost_since is not None else (0, wall0)
        deadline = w0 + (k - k0 + 1) / self.fs / speedup
        t_us = frame_time_us(k, self.fs)
        if self.mode == "realtime":
            self._wait_for(t_us, deadline, any_frame=True, until_deadline=True)
        elif self._wait_for(t_us, deadline, any_frame=True):
            self._notice(f"frame {k} (t={k / self.fs:.3f} s): companion answers again; back in "
                         f"lockstep", "back in lockstep")
            self._lost_since = None

    def _wait_for(self, t_us: int, deadline: float, any_frame: bool = False,
                  until_deadline: bool = False, spin_s: float = 0.0) -> bool:
        """Receive until ``deadline`` (wall clock); True if a command was taken for frame ``t_us``.

        Only an answer echoing ``t_us`` counts, unless ``any_frame``; returns at the first one
        unless ``until_deadline`` (realtime: the latest command received wins). Lockstep waits
        spin their first ``spin_s`` (:mod:`contract.wait`); paced ones sleep.
        """
        took = False
        while True:
            for m in self.link.receive(deadline - time.perf_counter(), spin_s):
                if type(m) is not ActuatorControls and m.get_type() != "HIL_ACTUATOR_CONTROLS":
                    self.counters.ignored_messages += 1
                    continue
                controls = m.controls[:4]
                if not all(map(math.isfinite, controls)):
                    self.counters.bad_commands += 1
                    continue
                if not any_frame and (m.time_usec != t_us or took):
                    self.counters.stale_answers += 1
                    continue
                self._take(controls, t_us)
                took = True
            if (took and not until_deadline) or time.perf_counter() >= deadline:
                return took

    def _take(self, controls: list[float], t_us: int) -> None:
        self.command = controls
        self._last_command_t = t_us / 1e6
        self.counters.answers += 1
        if self.failsafe.engaged_at is not None:
            self._notice(f"t={t_us / 1e6:.3f} s: actuator commands are back: failsafe released",
                         "failsafe released")
            self.failsafe.release()
