"""In-process JSBSim flights for the wind-estimation tests and `mpflight study wind` (imports the bridge).

A flight is the bridge's own frame encoder (the default seeded sensor models, exact MAVLink
messages, quantisation included) fed by ``AerosondeFDM``, with a simple test pilot on TRUTH (the
pilot is part of the simulated world here, not of the estimator): wings-level legs and turns
from a bank-command sequence, roll and pitch held by PD loops on the trim controls, a yaw damper.
Each frame's messages are decoded back (pack, then parse) and handed to a callback as
:class:`companion.flight.wind.Measurements`-style plain values by :func:`feed`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contract.mavlink import COMP_SENSORS, COMP_TRUTH, SYSTEM_ID
from sim_bridge.bridge import start_vehicle
from sim_bridge.frames import FrameEncoder
from sim_bridge.mavlink_io import encode_values, mavlink2
from sim_bridge.scenario import Scenario, load_scenario

#: bank sequence (start time s, bank deg): straight, right turn, straight, left turn, ...
DEFAULT_BANKS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0), (15.0, 25.0), (30.0, 0.0), (45.0, -25.0), (62.0, 0.0), (75.0, 20.0),
    (95.0, 0.0))


class CaptureLink:
    """Stands in for ``MavlinkLink``: packs like the bridge, keeps the decoded sensor messages."""

    def __init__(self) -> None:
        self.sensors = mavlink2.MAVLink(None, SYSTEM_ID, COMP_SENSORS)
        self.truth = mavlink2.MAVLink(None, SYSTEM_ID, COMP_TRUTH)
        self.parser = mavlink2.MAVLink(None)
        self.messages: list = []

    def queue(self, msg, truth: bool = False) -> bytes:
        return self._keep(msg.pack(self.truth if truth else self.sensors), truth)

    def queue_values(self, cls, *values, truth: bool = False) -> bytes:
        return self._keep(encode_values(cls, self.truth if truth else self.sensors, *values), truth)

    def queuer(self, cls, truth: bool = False):
        """``MavlinkLink.queuer``: :meth:`queue_values` of ``cls`` as a function of the values."""
        return lambda *values: self.queue_values(cls, *values, truth=truth)

    def _keep(self, data: bytes, truth: bool) -> bytes:
        if not truth:
            self.messages.append(self.parser.decode(bytearray(data)))
        return data

    def flush(self) -> None:
        """The frame's datagram would go now; the messages are already kept."""


@dataclass
class Pilot:
    """Bank and pitch hold on the trim controls (truth feedback; the simulated pilot)."""

    trim: np.ndarray
    theta_trim: float
    banks: tuple[tuple[float, float], ...] = DEFAULT_BANKS

    def bank_at(self, t: float) -> float:
        cmd = 0.0
        for t0, deg in self.banks:
            if t >= t0:
                cmd = math.radians(deg)
        return cmd

    def controls(self, t: float, euler: np.ndarray, omega: np.ndarray) -> np.ndarray:
        phi, theta, _ = euler
        p, q, r = omega
        phi_cmd = self.bank_at(t)
        theta_cmd = self.theta_trim + 0.5 * (1.0 / math.cos(phi_cmd) - 1.0)
        u = self.trim.copy()
        u[0] += 1.2 * (phi_cmd - phi) - 0.15 * p
        u[1] += -2.0 * (theta_cmd - theta) + 0.3 * q
        u[2] += 0.4 * (r - 9.80665 / 23.0 * math.tan(phi) * math.cos(theta))
        return u


@dataclass
class Flight:
    """Recorded flight: per-frame decoded sensor messages and the truth the tests compare with."""

    scenario: Scenario
    frames: list = field(default_factory=list)        # per frame: list of decoded messages
    t: list = field(default_factory=list)             # frame time, s
    wind_ned: list = field(default_factory=list)      # true total wind, NED, m/s
    alpha: list = field(default_factory=list)
    beta: list = field(default_factory=list)
    euler: list = field(default_factory=list)
    controls: list = field(default_factory=list)      # the pilot's command after each frame


def scenario_for(speed_mps: float, from_deg: float, seed: int = 1, **sensor_changes) -> Scenario:
    """The default scenario with a steady wind (and optional sensor-table replacements)."""
    import dataclasses
    sc = load_scenario(None).with_overrides(seed=seed, wind_speed_mps=speed_mps,
                                            wind_from_deg=from_deg)
    if sensor_changes:
        sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, **sensor_changes))
    return sc


def fly(scenario: Scenario, duration_s: float,
        banks: tuple[tuple[float, float], ...] = DEFAULT_BANKS) -> Flight:
    """Fly ``duration_s`` seconds of the bank sequence in ``scenario``; record messages and truth."""
    fdm, tp = start_vehicle(scenario)
    link = CaptureLink()
    enc = FrameEncoder(scenario, link)
    pilot = Pilot(np.asarray(tp.controls, dtype=float), tp.theta, banks)
    out = Flight(scenario)
    fs = scenario.physics_rate_hz
    for k in range(round(duration_s * fs)):
        st = fdm.state()
        link.messages = []
        enc.send_frame(k, st)
        out.frames.append(link.messages)
        out.t.append(k / fs)
        out.wind_ned.append(np.asarray(st.wind_ned, dtype=float).copy())
        out.alpha.append(st.alpha)
        out.beta.append(st.beta)
        out.euler.append(np.asarray(st.euler, dtype=float).copy())
        cmd = pilot.controls(k / fs, st.euler, st.omega_body)
        out.controls.append(cmd)
        fdm.set_controls(cmd)
        fdm.step()
    return out


@dataclass
class Track:
    """Per-frame estimator output against truth (frames at or after ``t_from``)."""

    t: np.ndarray
    est: np.ndarray        # (k, 3) estimated wind NED
    truth: np.ndarray      # (k, 3) true wind NED
    estimates: list        # every WindEstimate published, in order

    def horizontal_rms(self, t_from: float = 20.0) -> float:
        sel = self.t >= t_from
        err = self.est[sel, :2] - self.truth[sel, :2]
        return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def feed(flight: Flight, estimator, drop: tuple[float, float] | None = None) -> Track:
    """Decode the flight's messages into ``estimator`` as the companion would; GNSS fixes stamped
    inside ``drop`` (t0, t1) seconds are withheld (a dropout)."""
    diff_bit = 0x400
    t_out, est, truth, published = [], [], [], []
    last = None
    for t, frame, wind, cmd in zip(flight.t, flight.frames, flight.wind_ned, flight.controls):
        for m in frame:
            kind = m.get_type()
            if kind == "HIL_SENSOR" and m.fields_updated & diff_bit:
                estimator.on_pressures(m.time_usec * 1e-6, m.diff_pressure * 100.0,
                                       m.abs_pressure * 100.0, m.temperature + 273.15)
            elif kind == "ATTITUDE":
                estimator.on_attitude(m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw,
                                      (m.rollspeed, m.pitchspeed, m.yawspeed))
            elif kind == "HIL_GPS":
                ts = m.time_usec * 1e-6
                if drop is None or not drop[0] <= ts < drop[1]:
                    estimator.on_gps(ts, (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01))
        estimator.on_controls(t, cmd)
        e = estimator.estimate
        if e is not last:
            published.append(e)
            last = e
        t_out.append(t)
        est.append(e.wind_ned)
        truth.append(wind)
    return Track(np.array(t_out), np.array(est), np.array(truth), published)
