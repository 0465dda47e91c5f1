"""The vehicle's mission executive: modes, mission progress, planning and guidance in one place.

:class:`Navigator` is the flight stack's ``VehicleControl`` (``companion.link.commands``): the GCS
protocols call it (arm, set mode, start mission, RTL, loiter, set current, change speed, set home,
load mission) and it reports the vehicle's state back to the link's ``Vehicle`` (armed, mode,
MISSION_CURRENT, MISSION_ITEM_REACHED, HOME_POSITION, STATUSTEXT). Every control period the core
calls :meth:`Navigator.update` with the measured navigation state; it (re)plans with
``companion.flight.planner`` when needed and returns the guidance setpoints of
``companion.flight.guidance``. Deterministic: no clock, only the simulation time it is given.

Modes (ArduPlane numbers, docs/gcs.md): LOITER (the mode at start: an endless circle of
``LOITER_RADIUS`` whose edge passes through the aircraft, at its altitude), AUTO (the mission from
its current item; after its last item the planner's hold circle, mission state COMPLETE), RTL (a
Dubins path home, then the endless circle through home), CIRCLE (as LOITER). MANUAL and GUIDED
are refused (no pilot link, no goto yet). A mission ending with RTL is complete when the aircraft
is over home; it then loiters there (mode stays AUTO, state COMPLETE), as issue 6 asks.

Frames: local north/east metres about home (``companion.flight.geo``), altitudes AMSL, wind
(north, east) m/s the air moves with. Mission altitudes in relative frames are above home.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from companion.flight.dubins import Pose, replan_needed
from companion.flight.geo import LocalFrame
from companion.flight.guidance import (ClimbEnvelope, GuidanceConfig, GuidanceOutput,
                                       LateralConfig, LongitudinalConfig, MissionGuidance)
from companion.flight.planner import (AIRSPEED, GROUNDSPEED, PlannerConfig, SpeedConfig,
                                      SpeedSetting, plan_mission, replan)
from companion.link.commands import set_home_or_here
from companion.link.params import Registry
from companion.link.vehicle import Home, Mode, Vehicle
from companion.link.wire import mavlink2
from companion.mission import (DO_CHANGE_SPEED, DO_JUMP, FRAME_GLOBAL, NAV_LOITER_UNLIM,
                               NAV_RETURN_TO_LAUNCH, Mission, MissionItem)

M = mavlink2
ACCEPTED, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED
#: the planner's bank limit is this much below guidance's, so guidance keeps bank for corrections
PLANNER_BANK_MARGIN = math.radians(5.0)
#: replan when the wind estimate's speed exceeds the plan's by this much (m/s: its turns may
#: no longer be flyable) or falls below it by REPLAN_WEAKER_MPS (its turns are wider than needed)
REPLAN_STRONGER_MPS = 1.0
REPLAN_WEAKER_MPS = 3.0


@functools.lru_cache(maxsize=None)
def model_climb_envelope() -> ClimbEnvelope | None:
    """The climb envelope of the shipped linear-model file (the model the autopilot flies),
    read once per process; None if the file has no climb-performance record."""
    from contract.linear_model import SHIPPED_MODEL, LinearModel
    return ClimbEnvelope.from_model(LinearModel.load(SHIPPED_MODEL))


@dataclass(frozen=True)
class NavState:
    """Measured navigation state: ``north``/``east`` m about home, ``altitude`` m AMSL,
    ground velocity (north, east) m/s, ``climb_rate`` m/s up, ``airspeed`` m/s (true),
    ``lat_deg``/``lon_deg`` the same position in degrees."""
    north: float
    east: float
    altitude: float
    vn: float
    ve: float
    climb_rate: float
    airspeed: float
    lat_deg: float
    lon_deg: float

    @property
    def course(self) -> float:
        return math.atan2(self.ve, self.vn)


class Navigator:
    """Modes, mission and guidance (see the module docstring). ``params`` is the GCS parameter
    registry (AIRSPEED_CRUISE, AIRSPEED_MIN/MAX, BANK_LIMIT_DEG, LOITER_RADIUS are used).
    ``climb_envelope`` bounds guidance's climb and sink rates (``LongitudinalConfig``); by
    default the shipped linear model's (:func:`model_climb_envelope`)."""

    def __init__(self, vehicle: Vehicle, params: Registry, home: Home | None = None,
                 climb_envelope: ClimbEnvelope | None = None) -> None:
        self.vehicle = vehicle
        self.params = params
        self.climb_envelope = climb_envelope or model_climb_envelope()
        self.items: list[MissionItem] = []
        self.mission: Mission | None = None
        self.guidance: MissionGuidance | None = None
        self.reached: list[int] = []
        self.completed = False
        self.speed_override: SpeedSetting | None = None
        self._request: tuple[str, int] | None = ("loiter", 0)  # what to plan at the next update
        self._loiter_at: tuple[float, float, float, float] | None = None
        self._current_item = -1
        self._kind = "loiter"
        self._wind: tuple[float, float] = (0.0, 0.0)
        self._jumps_at_start: dict[int, int] | None = None   # DO_JUMP counters to plan with
        self._leg = None                                     # the mission leg being flown
        self.replans = 0
        self._frame: LocalFrame | None = None                 # frame(): cached while home stays
        params.on_change(lambda name, value: self._on_param(name))
        if home is not None:
            vehicle.set_home(home)
        vehicle.set_mode(Mode.LOITER)

    # -- VehicleControl ------------------------------------------------------------------
    def arm(self, arm: bool, force: bool) -> int:
        if not arm and not force:
            self.vehicle.statustext(M.MAV_SEVERITY_WARNING, "Disarm refused: in the air")
            return DENIED
        self.vehicle.set_armed(arm)
        return ACCEPTED

    def set_mode(self, mode: Mode) -> int:
        if mode in (Mode.MANUAL, Mode.GUIDED):
            return DENIED
        if mode == Mode.AUTO:
            if not self.items:
                return DENIED
            return self.start_mission(max(self.vehicle.mission_seq, 0), len(self.items) - 1)
        if mode == Mode.RTL:
            return self.rtl()
        return self.loiter(math.nan, math.nan, math.nan, math.nan, mode)

    def start_mission(self, first: int, last: int) -> int:
        if not self.items:
            return DENIED
        self.vehicle.set_mode(Mode.AUTO)
        self.reached, self.completed = [], False
        self._jumps_at_start, self._leg = None, None
        self._current_item = first - 1      # DO_* items from ``first`` on count when passed
        self.vehicle.set_mission_current(first, len(self.items), M.MISSION_STATE_ACTIVE)
        self._request = ("mission", first)
        return ACCEPTED

    def resume(self, current: int, jumps_left: dict[int, int]) -> int:
        """Fly the mission on from item ``current`` with the DO_JUMP counters where a previous
        flight left them (a restarted companion, ``companion.store``); planned from wherever the
        aircraft is at the next update."""
        result = self.start_mission(current, len(self.items) - 1)
        self._jumps_at_start = dict(jumps_left)
        return result

    def jump_counters(self) -> dict[int, int]:
        """The DO_JUMP counters (item index -> repeats left) as they stand on the mission leg
        being flown; empty before a mission was planned."""
        if self._leg is not None:
            return dict(self._leg.jumps_left)
        return dict(self._jumps_at_start or {})

    def rtl(self) -> int:
        self.vehicle.set_mode(Mode.RTL)
        self._pause_mission()
        self._request = ("rtl", 0)
        return ACCEPTED

    def loiter(self, lat_deg: float, lon_deg: float, alt_m: float, radius_m: float,
               mode: Mode = Mode.LOITER) -> int:
        self.vehicle.set_mode(mode)
        self._pause_mission()
        self._loiter_at = (lat_deg, lon_deg, alt_m, radius_m)
        self._request = ("loiter", 0)
        return ACCEPTED

    def set_current(self, seq: int) -> int:
        if not 0 <= seq < len(self.items):
            return M.MAV_RESULT_FAILED
        state = None
        self._current_item = seq
        if self.vehicle.mode == Mode.AUTO:
            self._request = ("mission", seq)
            self._jumps_at_start = None
            self.completed = False
            state = M.MISSION_STATE_ACTIVE
            self._current_item = seq - 1
        self.vehicle.set_mission_current(seq, len(self.items), state)
        return ACCEPTED

    def change_speed(self, speed_type: int, speed_mps: float) -> int:
        if speed_mps < 0:
            return ACCEPTED
        envelope = self._speed_config()
        hi = envelope.max_airspeed
        # the floor where the aircraft is (AIRSPEED_MIN holds at 1000 m: SpeedConfig.floor)
        lo = envelope.floor(self.guidance.altitude_ref.altitude) if self.guidance else \
            envelope.min_airspeed
        if speed_type == 0 and not lo <= speed_mps <= hi:
            return DENIED
        if speed_type == 1 and not 0 < speed_mps <= hi:
            return DENIED
        self.speed_override = SpeedSetting(AIRSPEED if speed_type == 0 else GROUNDSPEED, speed_mps)
        self._request_replan()      # the turns are planned at the speed flown
        return ACCEPTED

    def set_home(self, home: Home | None) -> int:
        return set_home_or_here(self.vehicle, home)

    def load_mission(self, items: list[MissionItem]) -> int:
        self.items = list(items)
        self.reached, self.completed = [], False
        self._jumps_at_start, self._leg = None, None
        self._current_item = 0
        state = M.MISSION_STATE_NOT_STARTED if items else M.MISSION_STATE_NO_MISSION
        self.vehicle.set_mission_current(0, len(items), state)
        if self.vehicle.mode == Mode.AUTO:
            if items:
                self.start_mission(0, len(items) - 1)
            else:
                self.loiter(math.nan, math.nan, math.nan, math.nan)
        return M.MAV_MISSION_ACCEPTED

    # -- flying --------------------------------------------------------------------------
    def frame(self) -> LocalFrame | None:
        """The local frame about home (None without a home); the same object while home stays."""
        h = self.vehicle.home
        if h is None:
            return None
        f = self._frame
        if f is None or (f.lat0_deg, f.lon0_deg, f.alt0) != (h.lat_deg, h.lon_deg, h.alt_amsl_m):
            f = self._frame = LocalFrame(h.lat_deg, h.lon_deg, h.alt_amsl_m)
        return f

    def update(self, dt: float, nav: NavState, wind: tuple[float, float]) -> GuidanceOutput:
        """One guidance step of ``dt`` s: plan if asked (or if the wind changed), then guide."""
        if self.guidance is not None and replan_needed(self._wind, wind, REPLAN_STRONGER_MPS,
                                                       REPLAN_WEAKER_MPS):
            self._replan(nav, wind)
        if self._request is not None:
            self._plan(nav, wind)
        g = self.guidance
        out = g.update(dt, (nav.north, nav.east), (nav.vn, nav.ve), nav.airspeed, wind,
                       self.speed_override)
        if self._request is None and self._kind == "mission":
            self._leg = out.leg
            self._progress(out)
        return out

    def _configs(self) -> tuple[PlannerConfig, GuidanceConfig]:
        bank = self.params.si("BANK_LIMIT_DEG")
        speed = self._speed_config()
        planner = PlannerConfig(bank_limit=max(bank - PLANNER_BANK_MARGIN, math.radians(5.0)),
                                loiter_radius=self.params.get("LOITER_RADIUS"), speed=speed,
                                speed_override=self.speed_override)
        guidance = GuidanceConfig(lateral=LateralConfig(bank_limit=bank),
                                  longitudinal=LongitudinalConfig(envelope=self.climb_envelope),
                                  speed=speed)
        return planner, guidance

    def _speed_config(self) -> SpeedConfig:
        """The airspeed envelope of the parameters AIRSPEED_MIN and AIRSPEED_MAX."""
        return SpeedConfig(self.params.get("AIRSPEED_MIN"), self.params.get("AIRSPEED_MAX"))

    def _plan(self, nav: NavState, wind: tuple[float, float]) -> None:
        kind, first = self._request
        self._request = None
        frame = self.frame()
        home = self.vehicle.home
        pose = Pose(nav.north, nav.east, nav.course)
        if kind == "mission":
            mission = Mission(home.lat_deg, home.lon_deg, home.alt_amsl_m, tuple(self.items))
        elif kind == "rtl":
            mission = Mission(home.lat_deg, home.lon_deg, home.alt_amsl_m,
                              (MissionItem(0, NAV_RETURN_TO_LAUNCH, frame=2),))
        else:
            mission = self._loiter_mission(nav, home, frame)
        planner, guidance = self._configs()
        plan = plan_mission(mission, pose, self.params.get("AIRSPEED_CRUISE"), wind, planner,
                            start_index=first, start_altitude=nav.altitude,
                            jumps_left=self._jumps_at_start if kind == "mission" else None)
        self.mission, self._kind, self._wind = mission, kind, tuple(wind)
        if self.guidance is None:
            self.guidance = MissionGuidance(plan, nav.altitude, guidance)
        else:
            self.guidance.config = guidance
            self.guidance.replace_plan(plan)

    def _replan(self, nav: NavState, wind: tuple[float, float]) -> None:
        g = self.guidance
        pose = Pose(nav.north, nav.east, nav.course)
        planner, g.config = self._configs()
        g.replace_plan(replan(g.plan, self.mission, pose, g.lateral.s or 0.0, wind, planner,
                              altitude_now=g.altitude_ref.altitude))
        self._wind = tuple(wind)
        self.replans += 1

    def _loiter_mission(self, nav: NavState, home: Home, frame: LocalFrame) -> Mission:
        lat, lon, alt, radius = self._loiter_at or (math.nan,) * 4
        if not math.isfinite(radius) or radius <= 0:
            radius = self.params.get("LOITER_RADIUS")
        if not (math.isfinite(lat) and math.isfinite(lon)):
            # centre to the right of the aircraft: it is on the circle already, turning right
            c = nav.course
            n, e = nav.north - radius * math.sin(c), nav.east + radius * math.cos(c)
            lat, lon = frame.to_latlon(n, e)
        alt_amsl = nav.altitude if not math.isfinite(alt) else alt + home.alt_amsl_m
        item = MissionItem(0, NAV_LOITER_UNLIM, frame=FRAME_GLOBAL, param3=radius,
                           x=lat, y=lon, z=alt_amsl)
        return Mission(home.lat_deg, home.lon_deg, home.alt_amsl_m, (item,))

    def _pause_mission(self) -> None:
        if self.items and not self.completed:
            self.vehicle.set_mission_current(max(self._current_item, 0), len(self.items),
                                             M.MISSION_STATE_PAUSED)

    def _progress(self, out: GuidanceOutput) -> None:
        """MISSION_ITEM_REACHED for the items whose legs ended (and the DO_* items passed on the
        way to the next one), MISSION_CURRENT, and COMPLETE when the hold leg begins."""
        for index in out.reached:
            self._reach(index)
        leg = out.leg
        if leg.kind == "hold":
            if not self.completed:
                self.completed = True
                for i in range(max(self._current_item, 0), len(self.items)):   # trailing DO_*
                    if self.items[i].command in (DO_JUMP, DO_CHANGE_SPEED):
                        self._reach(i)
                self.vehicle.set_mission_current(len(self.items) - 1, len(self.items),
                                                 M.MISSION_STATE_COMPLETE)
                self.vehicle.statustext(M.MAV_SEVERITY_INFO, "Mission complete")
            return
        if leg.item_index != self._current_item:
            for i in range(self._current_item + 1, leg.item_index):    # DO_* items passed
                if self.items[i].command in (DO_JUMP, DO_CHANGE_SPEED):
                    self._reach(i)
            self._current_item = leg.item_index
            self.vehicle.set_mission_current(leg.item_index, len(self.items),
                                             M.MISSION_STATE_ACTIVE)

    def _reach(self, index: int) -> None:
        self.vehicle.item_reached(index)
        self.reached.append(index)

    def _on_param(self, name: str) -> None:
        if name in ("BANK_LIMIT_DEG", "LOITER_RADIUS", "AIRSPEED_CRUISE", "AIRSPEED_MIN",
                    "AIRSPEED_MAX") and self.guidance:
            # guidance flies the new limits at once, whether or not a replan follows (none
            # does in AUTO after the mission's end)
            self.guidance.config = self._configs()[1]
            self._request_replan()

    def _request_replan(self) -> None:
        """Plan again at the next update (the mission from the current item, DO_JUMP counts
        going on, or the RTL or loiter being flown), when flying one."""
        if not self.guidance:
            return
        if self._request is None and self._kind == "mission":
            self._jumps_at_start = self.jump_counters()   # the loop counts go on
        self._request = self._request or self._replan_request()

    def _replan_request(self) -> tuple[str, int] | None:
        if self.vehicle.mode == Mode.AUTO and not self.completed:
            return ("mission", max(self._current_item, 0))
        return None if self.vehicle.mode == Mode.AUTO else (
            "rtl" if self.vehicle.mode == Mode.RTL else "loiter", 0)
