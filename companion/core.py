"""The companion's deterministic core: every inbound MAVLink message -> the outbound messages.

``Core.handle(raw, msg, peer)`` is the entry point (``Core.answer`` then ``Core.complete``, and
``Core.early_answer`` before a datagram's parse, for the process: below). It is called for every
inbound frame, from the bridge (``peer="bridge"``) or a ground station (``peer="gcs"``), in arrival order, and
returns ``[(peer, frame_bytes), ...]`` to send. Its behaviour depends only on the messages and
on the simulation time carried by the bridge's HIL_SENSOR ``time_usec`` (never the wall clock),
so a replay of the logged inbound frames (``/mavlink/in/raw``, in log order) reproduces every
outbound frame byte for byte. Wall-clock values (solve times) go into the log's internals
topics only, never into a message.

Per HIL_SENSOR frame (120 Hz by default), in this order:

1. the frame's measurements (``companion.measure``) go to the wind estimator (if any);
2. every ``control_period_us`` of simulation time (50 ms, the linear model's dt: every 6th
   frame at 120 Hz) navigation (position from the latest GPS fix propagated over its age plus
   the receiver latency), the navigator (modes, mission, Dubins planning, guidance) and the
   autopilot run; between control steps the last command is held;
3. exactly one HIL_ACTUATOR_CONTROLS answers the frame: ``time_usec`` echoed, ``flags`` =
   lockstep, ``mode`` has SAFETY_ARMED when armed. A re-sent frame (same ``time_usec``) gets
   the same bytes again; an older frame is counted and ignored;
4. the GCS streams due at that time (``companion.link``).

The answer depends neither on 1 on a frame without a control step, nor on 4, nor on a control
step's telemetry, log records (/guidance/setpoint, /mpc/output, /estimator/..., logged just after
the answer at the same time) and state file, so ``Core.answer`` returns it as soon as it is known
(at once on such a held frame, after 1 and the step itself on a control frame) and
``Core.complete`` does the rest: the companion process sends the answer in between, and in
lockstep the bridge steps its physics while the companion works. ``Core.handle`` is both.

With ``hold_until_start`` the first frame is not answered until a mission has been started, so
the bridge waits in lockstep (re-sending frame 0) while a GCS uploads, arms and starts: the
flight then does not depend on how long the upload took in wall time (``mpflight fly``).

Truth (component 201: HIL_STATE_QUATERNION, WIND_COV the total wind, DEBUG_VECT ``WIND_MEAN``
the wind without turbulence) is logged on /truth/... and never used.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

import contract.mavlink as contract
from contract.framing import codec, hil_sensor_frames
from companion.flight.failsafe import LOST, RTL, GcsLossDetector
from companion.flight.guidance import GuidanceOutput
from companion.flight.mission_files import validate_mission
from companion.link.gcs import GcsLink
from companion.link.params import EST_TYPES, Registry
from companion.link.vehicle import Home, Mode, Telemetry
from companion.link.wire import make_mav, mavlink2, pack
from companion.measure import Measurements
from companion.mission import POSITION_COMMANDS, RELATIVE_FRAMES
from companion.navigator import Navigator, NavState
from companion.store import StateStore, VehicleState

M = mavlink2
Outbound = list[tuple[str, bytes]]
#: a HIL_SENSOR time beyond this (about 31 years of sim time) is malformed: it would overflow
#: the log's nanosecond times (found by tests/test_fuzz_ports.py)
MAX_SIM_US = 10**15
#: the answer, HIL_ACTUATOR_CONTROLS: framed from its payload struct (``contract.framing``), the
#: bytes and message object of pymavlink's encode + pack (tests/test_framing.py)
_ANSWER = codec(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
_SENSOR = codec(M.MAVLINK_MSG_ID_HIL_SENSOR)
_ANSWER_STRUCT = M.MAVLink_hil_actuator_controls_message.unpacker
_UNUSED_CONTROLS = [0.0] * 12
_BRIDGE_COMPONENTS = (contract.COMP_SENSORS, contract.COMP_TRUTH)
#: /companion/event: one record per event (restart, lost/regained GCS or bridge; docs/topics.md)
EVENT_SCHEMA = {"type": "object", "properties": {"event": {"type": "string"}},
                "required": ["event"], "additionalProperties": True}


@dataclass(frozen=True)
class CoreConfig:
    """``control_period_us``: autopilot/guidance period (sim us); ``gps_latency_s``: age of a
    GPS fix when it arrives (reference/sensors.md); ``home``: home position (None: the first GPS
    fix); ``hold_until_start``: see the module docstring; ``signing_key``: the GCS link's
    MAVLink 2 signing key (``companion.link.signing``; kept out of the repr); ``home_item``:
    ArduPilot's mission numbering towards the GCS (``GcsLink(home_item=True)``, docs/gcs.md)."""
    control_period_us: int = 50_000
    gps_latency_s: float = 0.1
    home: Home | None = None
    hold_until_start: bool = False
    signing_key: bytes | None = field(default=None, repr=False)
    home_item: bool = False


class Controller(Protocol):
    """The autopilot as the core drives it. ``step`` returns the four normalised contract
    controls and one diagnostics record per sub-controller (the /mpc/output payload)."""
    name: str

    def step(self, dt: float, meas: Measurements, nav: NavState, setpoint: GuidanceOutput,
             wind_ned: np.ndarray | None) -> tuple[list[float], list[dict[str, Any]]]: ...


class WindSource(Protocol):
    """The wind estimator as the core drives it: fed every frame (``kinds``: the measurement
    message types that arrived since the last frame), queried at the control rate."""
    name: str

    def on_frame(self, meas: Measurements, kinds: frozenset[str]) -> None: ...

    def estimate(self) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | None:
        """(wind NED m/s blowing towards, 3x3 covariance (m/s)^2, diagnostics) or None."""


class Core:
    """See the module docstring. ``log``: a ``companion.logger.FlightLog`` or None."""

    def __init__(self, controller: Controller, config: CoreConfig = CoreConfig(), *,
                 wind: WindSource | None = None, log: Any = None,
                 registry: Registry | None = None, store: StateStore | None = None) -> None:
        self.config = config
        self.controller = controller
        self.wind = wind
        self.log = log
        self.registry = registry if registry is not None else Registry()
        if hasattr(wind, "reconfigure"):      # EST_TYPE / EST_HORIZON say what is running
            self.registry.set("EST_TYPE", float(EST_TYPES.index(wind.name)))
            self.registry.set("EST_HORIZON", float(wind.horizon))
        self._restoring = False
        self.registry.on_change(self._on_param)
        self.link = GcsLink(lambda v: Navigator(v, self.registry, config.home),
                            validate=validate_mission, registry=self.registry,
                            signing_key=config.signing_key, home_item=config.home_item)
        self.nav: Navigator = self.link.control
        self.bridge_mav = make_mav()
        self.meas = Measurements()
        self.counters: Counter[str] = Counter()
        self.now_us = 0
        self.controls = [0.0, 0.0, 0.0, 0.0]
        self.last_setpoint: GuidanceOutput | None = None
        self._frame_us: int | None = None
        self._answer: bytes | None = None
        self._kinds: set[str] = set()
        #: (time_usec, wind not fed yet) of a frame answered by answer() whose other work
        #: waits for complete()
        self._deferred: tuple[int, bool] | None = None
        #: (time_usec, bytes, message) of the answer early_answer gave, until answer()
        #: reaches its frame
        self._early: tuple[int, bytes, Any] | None = None
        #: a control step's report for _after_answer (() when it failed), None: no step
        self._stepped: tuple | None = None
        self._next_control_us = 0
        self._logged_items: list | None = None
        self._mission_state: tuple | None = None
        #: the on-disk vehicle state (``companion.store``), written on every change
        self.store = store
        self.gcs_loss = GcsLossDetector()
        self.bridge_lost = False
        #: resumed mid-flight: answer no frame before the measurements can fly the aircraft
        #: (the bridge's failsafe flies it meanwhile), rather than send neutral controls
        self._answer_when_ready = False

    # -- the entry point -----------------------------------------------------------------
    def handle(self, raw: bytes, msg: Any, peer: str) -> Outbound:
        """Process one inbound frame (exact bytes ``raw``, decoded ``msg``) from ``peer``:
        :meth:`answer` then :meth:`complete`, the outbound of both in order."""
        out = self.answer(raw, msg, peer)
        return out + self.complete() if self._deferred is not None else out

    def early_answer(self, datagram: bytes) -> bytes | None:
        """The answer to the new frame that closes a bridge ``datagram``, before the datagram
        is parsed, when it is certain: the datagram is plain MAVLink 2 frames of which only the
        last is a HIL_SENSOR, from the bridge's sensors component, with a good CRC and a
        plausible time later than the last frame's, no control step is due at that time, and
        the companion may answer. The
        other messages of a frame (GPS, ATTITUDE, telemetry, truth) change nothing the answer
        depends on (the held command, the armed flag, whether to answer). The caller sends
        it, then hands the datagram's messages to :meth:`answer` as usual, which logs that
        very answer where it belongs and returns the same bytes object (not to be sent
        again). None: not certain, :meth:`answer` decides."""
        if self._early is not None or self._deferred is not None or not self._may_answer() \
                or not self.meas.ready:
            return None
        sensors = hil_sensor_frames(datagram)
        if not sensors or len(sensors) != 1 or not datagram.endswith(sensors[0]):
            return None                     # one frame per datagram, HIL_SENSOR closing it
        last = sensors[0]
        if last[5] != contract.SYSTEM_ID or last[6] != contract.COMP_SENSORS:
            return None
        values = _SENSOR.unpack(last)
        if values is None:
            return None
        t_us = values[0]                    # time_usec, the first field on the wire
        if not (self._frame_us is None or self._frame_us < t_us) or t_us > MAX_SIM_US \
                or t_us >= self._next_control_us:
            return None
        frame, msg = self._frame_answer(t_us)
        self._early = (t_us, frame, msg)
        self.counters["early_answers"] += 1
        return frame

    def answer(self, raw: bytes, msg: Any, peer: str) -> Outbound:
        """The first part of :meth:`handle`: what can be sent at once. For a new frame whose
        command is held (no control step due at its time) that is the answer alone, and the
        frame's other work (the wind estimator's ``on_frame``, the GCS streams) waits for
        :meth:`complete`, which the caller must call before the next inbound message. The
        work and the log records happen in the same order either way (the answer depends on
        neither), so the companion process can send the answer first and let the bridge step
        its physics meanwhile. On a control frame the estimator and the step come first (the
        step needs the frame) and only the GCS streams wait."""
        kind = msg.get_type()
        if peer == "bridge":
            if msg.get_srcSystem() != contract.SYSTEM_ID \
                    or msg.get_srcComponent() not in _BRIDGE_COMPONENTS:
                self.counters["bridge_wrong_source"] += 1    # not the bridge's identity: ignored
                return []
            if kind == "HIL_SENSOR":
                t_us = int(msg.time_usec)
                if not 0 <= t_us <= MAX_SIM_US:
                    self.counters["bridge_bad_time"] += 1    # logged at the current time, ignored
                    self._log_mavlink("in", raw, msg, peer)
                    return []
                if t_us > self.now_us:
                    self.now_us = t_us
        self._log_mavlink("in", raw, msg, peer)
        if peer == "gcs":
            out = self._send_gcs(self.link.handle(msg, self.now_us))
            self._log_mission_state()
            self._save_state()
            return out
        try:
            return self._on_bridge(msg, kind)
        except (ArithmeticError, ValueError) as exc:
            # implausible sensor values must not stop the vehicle, nor the lockstep: a new frame
            # is still answered once, with the last command held
            self._count_bad_values(exc)
            t_us = int(msg.time_usec) if kind == "HIL_SENSOR" else None
            if t_us is None or t_us == self._frame_us or not self._may_answer():
                return []
            self._frame_us, self._answer = t_us, None
            return self._answer_frame(t_us)

    def _count_bad_values(self, exc: Exception) -> None:
        self.counters["bridge_bad_values"] += 1
        self.counters[f"bridge_bad_values_{type(exc).__name__}"] += 1

    # -- bridge side ---------------------------------------------------------------------
    def _on_bridge(self, msg: Any, kind: str) -> Outbound:
        if msg.get_srcComponent() == contract.COMP_TRUTH:
            self._log_truth(msg)
            return []
        kind = self.meas.update(msg, kind)
        if kind is None:
            self.counters["bridge_ignored"] += 1
            return []
        if kind != "HIL_SENSOR":
            self._kinds.add(kind)
            return []
        return self._on_frame(int(msg.time_usec))

    def _on_frame(self, t_us: int) -> Outbound:
        if self._frame_us is not None and t_us < self._frame_us:
            self.counters["stale_frames"] += 1
            return []
        if t_us == self._frame_us:
            self.counters["resent_frames"] += 1
            if self._answer is not None:
                self._log_raw_out(self._answer, "bridge")
                return [("bridge", self._answer)]
            return self._answer_frame(t_us) if self._may_answer() else []
        self._frame_us, self._answer = t_us, None
        self._kinds.add("HIL_SENSOR")
        if t_us < self._next_control_us and self._may_answer():
            self._deferred = (t_us, True)  # held command: answer now, the rest in complete()
            return self._answer_frame(t_us, streams=False)
        self._feed_wind()
        if not self._may_answer():
            return []
        self._deferred = (t_us, False)     # a control step: the streams in complete()
        return self._answer_frame(t_us, streams=False)

    def complete(self) -> Outbound:
        """The rest of a new frame :meth:`answer` answered (nothing otherwise): the GCS
        streams due, after the wind estimator's ``on_frame`` when the command was held."""
        if self._deferred is None:
            return []
        (t_us, feed_wind), self._deferred = self._deferred, None
        if feed_wind:
            self._feed_wind()
        return self._after_answer(t_us)

    def _feed_wind(self) -> None:
        """The frame's measurements (and the kinds that arrived since the last) to the wind
        estimator. Implausible values it cannot take are counted (``bridge_bad_values``), and
        the frame is answered all the same, held or a control frame."""
        kinds = frozenset(self._kinds)
        self._kinds.clear()
        if self.wind is not None:
            try:
                self.wind.on_frame(self.meas, kinds)
            except (ArithmeticError, ValueError) as exc:
                self._count_bad_values(exc)

    def _may_answer(self) -> bool:
        if self._answer_when_ready and not self.meas.ready:
            return False
        return not self.config.hold_until_start or self.nav.vehicle.mode == Mode.AUTO

    def _answer_frame(self, t_us: int, streams: bool = True) -> Outbound:
        if t_us >= self._next_control_us:
            self._next_control_us = (t_us // self.config.control_period_us + 1) \
                * self.config.control_period_us
            self._check_gcs_loss(t_us)
            if self.meas.ready:
                self._stepped = self._guarded(self._control_step, t_us) or ()
        early, self._early = self._early, None
        if early is not None and early[0] == t_us:
            _, self._answer, msg = early
        else:
            if early is not None:     # early_answer's certainty failed: a bug (tests check)
                self.counters["early_answer_unused"] += 1
            self._answer, msg = self._frame_answer(t_us)
        self._log_mavlink("out", self._answer, msg, "bridge")
        out: Outbound = [("bridge", self._answer)]
        return out + self._after_answer(t_us) if streams else out

    def _frame_answer(self, t_us: int) -> tuple[bytes, Any]:
        """(bytes, message) of the HIL_ACTUATOR_CONTROLS answering frame ``t_us`` with the
        current command (the next sequence number of the bridge link)."""
        controls = self.controls + _UNUSED_CONTROLS
        mode = M.MAV_MODE_FLAG_SAFETY_ARMED if self.nav.vehicle.armed else 0
        return _ANSWER.pack(
            self.bridge_mav, _ANSWER_STRUCT.pack(t_us, contract.LOCKSTEP_FLAG, *controls, mode),
            (t_us, controls, mode, contract.LOCKSTEP_FLAG))

    def _after_answer(self, t_us: int) -> Outbound:
        """A frame's work that its answer does not wait for: after a control step its
        telemetry and log records and the state file, then the GCS streams due."""
        stepped, self._stepped = self._stepped, None
        if stepped is not None:
            if stepped:
                self._guarded(self._publish_step, *stepped)
            self._save_state()
        gcs = self.link.tick(t_us)
        return self._send_gcs(gcs) if gcs else []

    # -- one control step ----------------------------------------------------------------
    def _guarded(self, part: Any, *args: Any) -> Any:
        """``part(*args)``, a piece of the control step. A failing step is a bug, but it must
        never stop the answers: the last command is held, the failure counted
        (``control_errors``) and reported once per kind; returns None then."""
        try:
            return part(*args)
        except Exception as err:  # noqa: BLE001 - see docstring
            self.counters["control_errors"] += 1
            key = f"control_error_{type(err).__name__}"
            if not self.counters[key]:
                self.nav.vehicle.statustext(M.MAV_SEVERITY_CRITICAL,
                                            f"control step failed: {type(err).__name__}: {err}")
            self.counters[key] += 1
            return None

    def _control_step(self, t_us: int) -> tuple:
        """The new command (``self.controls``); returns what :meth:`_publish_step` reports."""
        dt = self.config.control_period_us * 1e-6
        wind_est = self.wind.estimate() if self.wind is not None else None
        if wind_est is not None and not all(map(math.isfinite, wind_est[0])):
            wind_est = None
        wind_ned = None if wind_est is None else np.asarray(wind_est[0], dtype=float)
        wind_ne = (0.0, 0.0) if wind_ned is None else (float(wind_ned[0]), float(wind_ned[1]))
        nav = self._nav_state(t_us)
        setpoint = self.nav.update(dt, nav, wind_ne)
        t0 = time.perf_counter()
        controls, records = self.controller.step(dt, self.meas, nav, setpoint, wind_ned)
        solve = time.perf_counter() - t0
        self.controls = [float(c) if math.isfinite(c) else 0.0 for c in controls]
        self.last_setpoint = setpoint
        return t_us, nav, setpoint, wind_est, records, solve

    def _publish_step(self, t_us: int, nav: NavState, setpoint: GuidanceOutput, wind_est,
                      records, solve: float) -> None:
        """A control step's telemetry (for the GCS streams) and log records."""
        self._publish(nav, setpoint, wind_est)
        if self.log is not None:
            self._log_step(t_us, nav, setpoint, wind_est, records, solve)
            self._log_mission_state()

    def _nav_state(self, t_us: int) -> NavState:
        """Position from the last GPS fix, propagated with its velocity over its age."""
        fix = self.meas.gps
        vehicle = self.nav.vehicle
        if vehicle.home is None:
            vehicle.set_home(Home(fix.lat_deg, fix.lon_deg, fix.alt_m))
        frame = self.nav.frame()
        age = (t_us - fix.time_us) * 1e-6 + self.config.gps_latency_s
        n, e = frame.to_ne(fix.lat_deg, fix.lon_deg)
        vn, ve, vd = fix.vel_ned
        n, e = n + vn * age, e + ve * age
        lat, lon = frame.to_latlon(n, e)
        return NavState(n, e, self.meas.pressure_alt_m, vn, ve, -vd, self.meas.airspeed_mps,
                        lat, lon)

    def _publish(self, nav: NavState, sp: GuidanceOutput, wind_est) -> None:
        roll, pitch, yaw = self.meas.attitude
        p, q, r = self.meas.gyro
        lat = sp.lateral
        w = wind_est[0] if wind_est is not None else (math.nan,) * 3
        cov = wind_est[1] if wind_est is not None else np.full((3, 3), math.nan)
        home_alt = self.nav.vehicle.home.alt_amsl_m
        self.nav.vehicle.publish(Telemetry(
            roll=roll, pitch=pitch, yaw=yaw, roll_rate=p, pitch_rate=q, yaw_rate=r,
            lat_deg=nav.lat_deg, lon_deg=nav.lon_deg, alt_amsl_m=nav.altitude,
            alt_rel_m=nav.altitude - home_alt, vn=nav.vn, ve=nav.ve, vd=-nav.climb_rate,
            airspeed=nav.airspeed, groundspeed=math.hypot(nav.vn, nav.ve),
            throttle=self.controls[contract.CH_THROTTLE],
            wind_n=float(w[0]), wind_e=float(w[1]), wind_d=float(w[2]),
            wind_var_horiz=float(cov[0][0] + cov[1][1]), wind_var_vert=float(cov[2][2]),
            nav_roll=lat.bank, nav_pitch=0.0, nav_bearing=lat.heading,
            target_bearing=math.atan2(lat.target[1] - nav.east, lat.target[0] - nav.north),
            wp_dist_m=math.hypot(sp.leg.target[0] - nav.north, sp.leg.target[1] - nav.east),
            alt_error_m=sp.altitude - nav.altitude, aspd_error_mps=sp.airspeed - nav.airspeed,
            xtrack_error_m=lat.cross_track))

    # -- failsafes -----------------------------------------------------------------------
    def _check_gcs_loss(self, t_us: int) -> None:
        """Lost GCS (``companion.flight.failsafe``): STATUSTEXT on loss and on regain, RTL on
        loss when ``FS_GCS_ACTION`` is 1 and the vehicle is armed (and not in RTL already)."""
        change = self.gcs_loss.update(t_us, self.link.last_gcs_heartbeat_us(),
                                      self.registry.get("FS_GCS_TIMEOUT"))
        if change is None:
            return
        v = self.nav.vehicle
        if change == LOST:
            self.counters["gcs_lost"] += 1
            act = int(self.registry.get("FS_GCS_ACTION")) == RTL and v.armed
            what = "RTL" if act else "continuing"
            v.statustext(M.MAV_SEVERITY_WARNING, f"GCS lost: no heartbeat for "
                         f"{self.registry.get('FS_GCS_TIMEOUT'):g} s, {what}")
            if act and v.mode != Mode.RTL:
                self.nav.rtl()
        else:
            v.statustext(M.MAV_SEVERITY_INFO, f"GCS regained, mode {v.mode.name}")
        self._event(f"gcs_{change}", mode=v.mode.name)

    def on_bridge_silence(self, silent_s: float) -> Outbound:
        """The process loop saw no HIL_SENSOR for ``silent_s`` s of WALL time (it cannot be
        measured in simulation time: that stands still): the first call reports the lost bridge
        (STATUSTEXT, log event, ``counters["bridge_lost"]``, system status CRITICAL), every call
        returns a HEARTBEAT so a GCS still sees the vehicle. The wall clock is an input here:
        every call is logged (events ``bridge_lost``, then ``bridge_silent``), and a replay
        makes the same calls at the same places (``companion.replay.feed``)."""
        v = self.nav.vehicle
        if not self.bridge_lost:
            self.bridge_lost = True
            self.counters["bridge_lost"] += 1
            v.system_status = M.MAV_STATE_CRITICAL
            v.statustext(M.MAV_SEVERITY_CRITICAL,
                         f"Bridge lost: no sensor frames for {silent_s:.1f} s")
            self._event("bridge_lost", silent_wall_s=silent_s)
        else:
            self._event("bridge_silent", silent_wall_s=silent_s)
        return self._send_gcs(v.drain(self.now_us)
                              + [v.message(M.MAVLINK_MSG_ID_HEARTBEAT, self.now_us)])

    def on_bridge_frames(self, silent_s: float) -> Outbound:
        """Sensor frames arrive again after a lost bridge (``silent_s`` wall seconds without)."""
        if not self.bridge_lost:
            return []
        self.bridge_lost = False
        v = self.nav.vehicle
        v.system_status = None
        v.statustext(M.MAV_SEVERITY_INFO, f"Bridge regained after {silent_s:.1f} s")
        self._event("bridge_regained", silent_wall_s=silent_s)
        return self._send_gcs(v.drain(self.now_us))

    # -- the vehicle state on disk (companion.store) ---------------------------------------
    def vehicle_state(self, clean_exit: bool = False) -> VehicleState:
        """What the store records now (see ``companion.store``)."""
        nav, v = self.nav, self.nav.vehicle
        h = v.home
        return VehicleState(tuple(nav.items), None if h is None else (h.lat_deg, h.lon_deg,
                                                                     h.alt_amsl_m),
                            max(v.mission_seq, 0) if nav.items else 0, nav.jump_counters(),
                            v.armed, v.mode.name, nav.completed, clean_exit, self.now_us,
                            self.registry.non_defaults())

    def _save_state(self, clean_exit: bool = False) -> None:
        if self.store is None or self._restoring:
            return
        try:
            self.store.write(self.vehicle_state(clean_exit), force=clean_exit)
        except OSError as exc:     # a full disk must not stop the vehicle
            self.counters["store_errors"] += 1
            if self.counters["store_errors"] == 1:
                self.nav.vehicle.statustext(M.MAV_SEVERITY_ERROR,
                                            f"State store write failed: {exc.strerror or exc}")

    def close_store(self) -> None:
        """A clean exit (SIGTERM/SIGINT/--duration): the state is saved with ``clean_exit``,
        so the next start keeps the mission but does not fly on (``VehicleState.resumes_flight``)."""
        self._save_state(clean_exit=True)

    def restore(self, state: VehicleState, source: str = "") -> None:
        """Start from a stored state: mission, home, current item and DO_JUMP counters; armed
        and mode too unless the last companion stopped on purpose. Armed in AUTO, the mission
        is flown on from the current item, planned from wherever the aircraft is when the first
        sensor frame arrives. An explicit home (``CoreConfig.home``) wins over the store's
        only after a clean exit."""
        nav, v = self.nav, self.nav.vehicle
        refused = self._restore_params(state.params)
        if state.home is not None and (not state.clean_exit or self.config.home is None):
            v.set_home(Home(*state.home))
        if state.items:
            self.link.missions.set_items(state.items)
            nav.load_mission(list(state.items))
        fly_on = state.resumes_flight()
        if fly_on:
            v.set_armed(True)
            nav.resume(state.current, state.jumps_left)
            self._answer_when_ready = True
            what = f"resuming AUTO at item {state.current}"
        else:
            if state.items:
                nav.set_current(state.current)
            if not state.clean_exit:
                v.set_armed(state.armed)
                self._restore_mode(state.mode)
            what = f"mode {v.mode.name}, {'armed' if v.armed else 'disarmed'}"
        text = f"Restored {len(state.items)} mission items: {what}"
        v.statustext(M.MAV_SEVERITY_INFO, text)
        if state.params:
            kept = len(state.params) - len(refused)
            v.statustext(M.MAV_SEVERITY_INFO if not refused else M.MAV_SEVERITY_WARNING,
                         f"Restored {kept} parameters" + (f", refused {' '.join(refused)}"
                                                          if refused else ""))
        self.counters["state_restored"] += 1
        self._event("state_restored", text=text, store=source, clean_exit=state.clean_exit,
                    params=state.params, params_refused=refused)
        if self.store is not None:
            self._save_state()

    def _restore_params(self, params: dict[str, float]) -> list[str]:
        """Set the stored parameters as a GCS would (their effects follow: a new estimator, a
        retuned axis); returns the names refused (unknown here, or out of range)."""
        refused = []
        self._restoring = True      # no store writes from the callbacks of a half-restored state
        try:
            for name, value in params.items():
                if name not in self.registry or self.registry.set(name, value) is not None:
                    refused.append(name)
        finally:
            self._restoring = False
        return refused

    def store_refused(self, reason: str) -> None:
        """The store file found at start was refused (``reason`` names the file and key)."""
        self.counters["state_refused"] += 1
        self.nav.vehicle.statustext(M.MAV_SEVERITY_WARNING,
                                    f"Stored state refused, starting without it: {reason}")
        self._event("state_refused", text=reason)

    def _restore_mode(self, name: str) -> None:
        if name == "RTL":
            self.nav.rtl()
        elif name in ("LOITER", "CIRCLE"):
            self.nav.loiter(math.nan, math.nan, math.nan, math.nan, Mode[name])

    # -- GCS side ------------------------------------------------------------------------
    def _send_gcs(self, msgs: list) -> Outbound:
        out: Outbound = []
        for msg in msgs:
            frame = pack(self.link.mav, msg)
            self._log_mavlink("out", frame, msg, "gcs")
            out.append(("gcs", frame))
        return out

    # -- logging -------------------------------------------------------------------------
    def _time_ns(self) -> int:
        return self.now_us * 1000

    def _log_mavlink(self, direction: str, raw: bytes, msg: Any, peer: str) -> None:
        if self.log is not None:
            self.log.mavlink(direction, raw, msg, self._time_ns(), peer)

    def _log_raw_out(self, raw: bytes, peer: str) -> None:
        if self.log is not None:
            self.log.mavlink("out", raw, None, self._time_ns(), peer)

    def _log_truth(self, msg: Any) -> None:
        if self.log is None:
            return
        t = self._time_ns()
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
            self.log.truth("state", {
                "q": list(msg.attitude_quaternion),
                "omega_radps": [msg.rollspeed, msg.pitchspeed, msg.yawspeed],
                "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
                "v_ned_mps": [msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01],
                "airspeed_mps": msg.true_airspeed * 0.01}, t)
            self.log.location("/truth/location", lat, lon, alt, t)
        elif kind == "WIND_COV":
            self.log.truth("wind", {"wind_ned_mps": [msg.wind_x, msg.wind_y, msg.wind_z]}, t)
        elif kind == "DEBUG_VECT" and msg.name == contract.WIND_MEAN_NAME:
            self.log.truth("wind_mean", {"wind_ned_mps": [msg.x, msg.y, msg.z]}, t)

    def _on_param(self, name: str, value: float) -> None:
        """EST_TYPE and EST_HORIZON switch the running wind estimator (it restarts from its
        prior); the MPC_* weights retune the autopilot (``MpcController.retune``); the other
        parameters are the navigator's (``Navigator._on_param``). Every change is stored
        (``companion.store``: a restarted companion keeps it)."""
        self._save_state()
        if name.startswith("MPC_"):
            self._retune_controller(name)
            return
        if name not in ("EST_TYPE", "EST_HORIZON") or not hasattr(self.wind, "reconfigure"):
            return
        kind = EST_TYPES[int(self.registry.get("EST_TYPE"))]
        horizon = int(self.registry.get("EST_HORIZON"))
        if self.wind.reconfigure(kind, horizon):
            what = f"{kind.upper()}" + (f", horizon {horizon}" if kind == "mhe" else "")
            self.nav.vehicle.statustext(M.MAV_SEVERITY_INFO, f"Wind estimator {what}: restarted")
            self._event("wind_estimator", estimator=kind, horizon=horizon, parameter=name)

    def _retune_controller(self, name: str) -> None:
        if not hasattr(self.controller, "retune"):
            return
        weights = {p.name: self.registry.get(p.name) for p in self.registry.params
                   if p.name.startswith("MPC_")}
        for axis, law in self.controller.retune(weights).items():
            self.nav.vehicle.statustext(M.MAV_SEVERITY_INFO, f"MPC {axis}: {law}")
            self._event("mpc_weights", axis=axis, law=law, parameter=name, weights=weights)

    def _event(self, event: str, **fields: Any) -> None:
        """A ``/companion/event`` record (docs/topics.md)."""
        if self.log is not None:
            self.log.topic("/companion/event", "mpflight.Event", {"event": event, **fields},
                           self._time_ns(), schema=EVENT_SCHEMA)

    def _log_mission_state(self) -> None:
        """Mission state on change, waypoints when a new mission was installed."""
        if self.log is None:
            return
        nav, v = self.nav, self.nav.vehicle
        if nav.items is not self._logged_items:
            self._logged_items = nav.items
            self._log_waypoints()
        home = None if v.home is None else [v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m]
        state = (v.mission_seq, nav.reached[-1] if nav.reached else -1, v.mode.name, v.armed,
                 len(nav.items), nav.completed, len(nav.reached), tuple(home or ()))
        if state != self._mission_state:
            self._mission_state = state
            self.log.topic("/mission/state", "mpflight.MissionState", {
                "current": state[0], "reached": state[1], "mode": state[2], "armed": state[3],
                "count": state[4], "completed": state[5],
                "reached_items": list(nav.reached), "home": home}, self._time_ns())

    def _log_waypoints(self) -> None:
        home = self.nav.vehicle.home
        for item in self.nav.items:
            if item.command in POSITION_COMMANDS and home is not None:
                alt = item.z + home.alt_amsl_m if item.frame in RELATIVE_FRAMES else item.z
                self.log.location("/mission/waypoints", item.x, item.y, alt, self._time_ns())

    def _log_step(self, t_us: int, nav: NavState, sp: GuidanceOutput, wind_est, records,
                  solve_s: float) -> None:
        t = t_us * 1000
        log = self.log
        lat = sp.lateral
        path_n, path_e = lat.path_point
        log.topic("/guidance/setpoint", "mpflight.GuidanceSetpoint", {
            "airspeed_mps": sp.airspeed, "altitude_m": sp.altitude, "climb_rate_mps": sp.climb_rate,
            "course_rad": lat.course, "heading_rad": lat.heading, "roll_rad": lat.bank,
            "cross_track_m": lat.cross_track, "leg": sp.leg.item_index, "leg_kind": sp.leg.kind,
            "s_m": lat.s, "path_ne_m": [path_n, path_e], "path_heading_rad": lat.path_heading,
            "path_curvature": lat.path_curvature}, t)
        for rec in records:
            log.topic("/mpc/output", "mpflight.MpcOutput", rec, t)
        if wind_est is not None:
            w, cov, diag = wind_est
            log.topic("/estimator/wind", "mpflight.WindEstimate", {
                "wind_ned_mps": [float(x) for x in w], "covariance": np.asarray(cov).tolist(),
                "estimator": self.wind.name, **diag}, t)
        log.topic("/estimator/state", "mpflight.EstimatorState", {
            "estimator": "navigation", "names": ["north", "east", "altitude", "vn", "ve",
                                                 "climb_rate", "airspeed"],
            "x": [nav.north, nav.east, nav.altitude, nav.vn, nav.ve, nav.climb_rate,
                  nav.airspeed], "covariance": None, "solve_time_s": solve_s}, t)
        log.location("/location", nav.lat_deg, nav.lon_deg, nav.altitude, t)
