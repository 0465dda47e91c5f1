"""Autopilots as the core drives them (``companion.core.Controller``).

- :class:`MpcController`: the explicit-MPC autopilot (``companion.flight.autopilot``), the
  default: the state vector from the measurements (``companion.flight.state``: GPS ground
  velocity, AHRS attitude, gyro rates, baro altitude), the wind estimate rotated into body axes
  (the thesis's G input), guidance's airspeed, altitude, climb rate and bank references.
- :class:`PidController`: the classical stand-in (``companion.flight.pid_autopilot``), the
  baseline.

Each ``step`` returns the four normalised contract controls and diagnostics records in the
``/mpc/output`` form (docs/topics.md): ``controller``, ``x``, ``u``, ``region``, ``source``,
``infeasible``, ``solve_time_s``.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from companion.flight.autopilot import Autopilot, Setpoint
from companion.flight.guidance import GuidanceOutput
from companion.flight.pid_autopilot import PidAutopilot, PidTrim
from companion.flight.state import state_and_wind_floats
from companion.measure import Measurements
from companion.navigator import NavState


class MpcController:
    """The explicit-MPC autopilot behind the core's Controller interface."""
    name = "mpc"

    def __init__(self, autopilot=None) -> None:
        self.autopilot = autopilot if autopilot is not None else Autopilot.load()

    def metadata(self) -> dict[str, Any]:
        """Controller hashes, region counts and build times for the log's ``controllers`` record."""
        info = self.autopilot.info
        return {"autopilot": "mpc", "key": info.key, "regions": info.regions,
                "build_seconds": {k: s for k, s in info.seconds.items() if k not in info.reused},
                "reused": {k: {"from": src, "solve_seconds": info.seconds[k]}
                           for k, src in info.reused.items()},
                "built_now": info.built, "config": self.autopilot.config.digest(),
                "runtime": self.autopilot.config.runtime()}

    def retune(self, multipliers: dict[str, float]) -> dict[str, str]:
        """The GCS's ``MPC_*`` weight multipliers (``Autopilot.retune``)."""
        return self.autopilot.retune(multipliers)

    def step(self, dt: float, meas: Measurements, nav: NavState, setpoint: GuidanceOutput,
             wind_ned: np.ndarray | None) -> tuple[list[float], list[dict[str, Any]]]:
        state, wind_body = state_and_wind_floats(meas.gps.vel_ned, meas.attitude, meas.gyro,
                                                 nav.altitude, wind_ned)
        ref = Setpoint(setpoint.airspeed, setpoint.altitude, setpoint.climb_rate,
                       setpoint.lateral.bank)
        if not self.autopilot.config.use_wind:      # no wind knowledge: no air data either
            return self.autopilot.control(state, ref, wind_body)
        return self.autopilot.control(state, ref, wind_body, meas.airspeed_mps, meas.accel)


class PidController:
    """The PID stand-in behind the core's Controller interface."""
    name = "pid"

    def __init__(self, trim: PidTrim | None = None) -> None:
        self.pid = PidAutopilot(trim or PidTrim())

    def step(self, dt: float, meas: Measurements, nav: NavState, setpoint: GuidanceOutput,
             wind_ned: np.ndarray | None) -> tuple[list[float], list[dict[str, Any]]]:
        roll, pitch, _ = meas.attitude
        p, q, r = meas.gyro
        t0 = time.perf_counter()
        u = self.pid.step(dt, roll=roll, pitch=pitch, p=p, q=q, r=r, airspeed=nav.airspeed,
                          altitude=nav.altitude, climb_rate=nav.climb_rate,
                          roll_ref=setpoint.lateral.bank, altitude_ref=setpoint.altitude,
                          climb_rate_ref=setpoint.climb_rate, airspeed_ref=setpoint.airspeed)
        rec = {"controller": "pid", "x": [roll, pitch, p, q, r, nav.airspeed, nav.altitude],
               "u": u, "region": -1, "source": "pid", "infeasible": False,
               "solve_time_s": time.perf_counter() - t0}
        return u, [rec]

    def metadata(self) -> dict[str, Any]:
        return {"autopilot": "pid"}
