"""The wind estimator (``companion.flight.wind.WindEstimator``) behind the core's WindSource.

Per frame the core hands over the latest measurements and which messages arrived: a new pitot
sample (HIL_SENSOR with the differential-pressure bit of ``fields_updated``) goes in with
``on_airspeed`` (the airspeed ``companion.measure`` computed from its pressures, as
``on_pressures`` would), an ATTITUDE with ``on_attitude`` (angles and rates: the rates drive the roll
gate, ``WindConfig.gate_roll_rate``), a HIL_GPS fix with ``on_gps``, all stamped
with the frame's simulation time (the bridge stamps a frame's messages with the frame's time).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.flight.wind import WindConfig, WindEstimator
from companion.measure import DIFF_PRESSURE_UPDATED, Measurements


class EstimatorWindSource:
    """``WindSource`` over a :class:`WindEstimator` of kind ``"mhe"`` or ``"kf"``, the MHE
    over ``horizon`` steps (``WindConfig.horizon``)."""

    def __init__(self, kind: str, horizon: int = WindConfig.horizon) -> None:
        self._start(kind, int(horizon))

    def _start(self, kind: str, horizon: int) -> None:
        self.name, self.horizon = kind, horizon
        self.estimator = WindEstimator(estimator=kind, horizon=horizon)

    def reconfigure(self, kind: str, horizon: int) -> bool:
        """Switch to a new estimator of ``kind`` over ``horizon`` (the GCS parameters EST_TYPE
        and EST_HORIZON); True if that restarted it (a new kind, or a new MHE horizon): it
        starts from its prior, as at take-off, and estimates again after its first fixes."""
        horizon = int(horizon)
        if kind == self.name and (kind != "mhe" or horizon == self.horizon):
            self.horizon = horizon
            return False
        self._start(kind, horizon)
        return True

    def on_frame(self, meas: Measurements, kinds: frozenset[str]) -> None:
        t = meas.time_us * 1e-6
        est = self.estimator
        if meas.fields_updated & DIFF_PRESSURE_UPDATED:
            # meas.airspeed_mps is on_pressures' true_airspeed of the same three values
            est.on_airspeed(t, meas.airspeed_mps)
        if "ATTITUDE" in kinds and meas.attitude is not None:
            est.on_attitude(t, *meas.attitude, meas.attitude_rates)   # rates: the roll gate
        if "HIL_GPS" in kinds and meas.gps is not None:
            est.on_gps(meas.gps.time_us * 1e-6, meas.gps.vel_ned)

    def estimate(self) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | None:
        e = self.estimator.estimate
        if e.status == "waiting" or not math.isfinite(e.t_s):
            return None
        return e.wind_ned, e.cov_ned, {"status": e.status, "method": e.method,
                                       "solve_time_s": e.solve_time_s, "steps": e.steps,
                                       "t_estimate_s": e.t_s}


def make_wind_source(kind: str) -> EstimatorWindSource:
    return EstimatorWindSource(kind)
