"""In-flight wind estimation from the measured messages only (issue 6 item 6).

No MAVLink, no JSBSim, no truth: the companion decodes HIL_SENSOR (differential and absolute
pressure, temperature), HIL_GPS (ground velocity NED) and ATTITUDE (roll, pitch, yaw) and hands
the plain SI values to :class:`WindEstimator` at the rates they arrive.

Model (default ``"triangle"``, the wind triangle with wind random walks)
-----------------------------------------------------------------------
State: the horizontal wind x = (w_N, w_E), m/s, NED, blowing towards; a random walk sampled at
the GNSS period dt (thesis eq. 3.1 with A = I, B empty, G = I, Q = s_w^2 dt I):

    x[k+1] = x[k] + w[k]

Measurement: each GNSS fix gives a pseudo-measurement of the wind from the wind triangle
v_g = R(phi, theta, psi) b + W, with b the air-relative velocity in body axes (thesis eq. 3.2
with C = I, R = s_v^2 I):

    y[k] = (v_g - R b)_NE = x[k] + v[k]

b = Va (cos a, 0, sin a): zero sideslip (the pseudo-measurement PX4's wind estimator uses) and
the angle of attack a solved from the vertical channel, assuming the vertical wind is zero,
(R b)_D = v_g,D, i.e. Va (-sin theta cos a + cos theta cos phi sin a) = v_g,D
(:func:`air_velocity_ned`). With airspeed the only air-relative measurement, the vertical wind
and the angle of attack cannot be told apart, and the Aerosonde's 6-7 deg of alpha would otherwise
put up to 1.2 m/s of error into a banked turn's horizontal wind; so the vertical wind is taken
as zero (reported with a fixed variance) and the horizontal wind is estimated exactly linearly.

Because the nonlinearity sits in y, the model is linear and time-invariant, and the theory
library's MHE (``companion.theory.mhe``, eq. 3.7-3.12) and Kalman filter
(``companion.theory.kalman``, eq. 3.4) run on the SAME ``LinearSystem``; the MHE adds the
constraints: the wind inside a 16-gon circumscribing |W| <= ``max_wind_mps`` (eq. 3.8 on x) and
the random-walk step per sample within +/- ``max_step_mps`` (on w).

GNSS latency: a fix stamped t refers to t - latency; the fix waits until attitude and airspeed
samples up to t - latency + dt/2 have arrived and uses their means over
[t - latency - dt/2, t - latency + dt/2] (white attitude noise averaged, the centred window keeps
turns unbiased). Dropouts: when fixes stop, the estimate is predicted (held) and its covariance
widened by Q per missed period; the MHE restarts from that prior when fixes return. Fixes taken
while the aircraft rolls faster than ``gate_roll_rate`` are treated the same way (sideslip).

The ``"thesis"`` model (:class:`ThesisModel`: the linear aircraft model augmented with body-axis
wind random walks, airspeed the only air-relative measurement, thesis ch. 12) runs on the same
estimators, the same fix windows and the same dropout handling, for the comparison of issue 9.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from companion.theory.kalman import KalmanFilter, LinearSystem, finite
from companion.theory.mhe import Constraints, MovingHorizonEstimator, Polyhedron
from contract.atmosphere import GAS_CONSTANT_AIR

EstimatorKind = Literal["mhe", "kf"]
ModelKind = Literal["triangle", "thesis"]
_ALPHA_LIMITS = (-0.3, 0.5)       # rad; a solved angle of attack outside is clipped
#: GNSS periods predicted one by one in a gap; a longer gap jumps (the covariance then keeps
#: the widening of these steps): 60 s at 5 Hz, so a wild time stamp cannot stall the loop
MAX_PREDICTED_STEPS = 300
_ZERO3 = np.zeros(3)   # for finite()


@dataclass(frozen=True)
class WindConfig:
    """Tuning of :class:`WindEstimator`. SI units; sigmas are 1-sigma.

    ``walk_sigma``: random-walk density of each horizontal wind component, m/s/sqrt(s);
    ``meas_sigma``: pseudo-measurement noise per axis, m/s (GNSS velocity 0.1, heading noise
    averaged over a GNSS period about 0.15, sideslip and alpha in turns up to 0.2);
    ``vertical_sigma``: the variance reported for the (assumed zero) vertical wind;
    ``solve_alpha``: solve the angle of attack from the vertical channel (False: b = (Va, 0, 0),
    the cruder triangle, kept for the comparison in ``docs/wind.md``);
    ``model``: "triangle" (default) or "thesis" (:class:`ThesisModel`, which uses
    ``walk_sigma_thesis`` for its body-axis wind walk and bounds |wind_w| by
    ``max_vertical_body_mps`` in the MHE);
    ``gate_roll_rate``: a fix whose window's mean roll rate exceeds this (rad/s; 0 = never) is
    not used but predicted through, like a dropout (triangle model only): rolling in and out of
    turns the aircraft sideslips (up to 4 deg for a second here) and the zero-sideslip triangle
    would call that wind.
    """

    estimator: EstimatorKind = "mhe"
    model: ModelKind = "triangle"
    gnss_period_s: float = 0.2
    gnss_latency_s: float = 0.1
    horizon: int = 10
    walk_sigma: float = 0.01
    meas_sigma: float = 0.25
    initial_sigma: float = 10.0
    vertical_sigma: float = 0.5
    max_wind_mps: float = 30.0
    max_step_mps: float = 3.0
    min_airspeed_mps: float = 10.0
    solve_alpha: bool = True
    walk_sigma_thesis: float = 0.5
    max_vertical_body_mps: float = 3.0
    gate_roll_rate: float = 0.1

    def __post_init__(self) -> None:
        if self.estimator not in ("mhe", "kf"):
            raise ValueError(f"wind estimator must be 'mhe' or 'kf', got {self.estimator!r}")
        if self.model not in ("triangle", "thesis"):
            raise ValueError(f"wind model must be 'triangle' or 'thesis', got {self.model!r}")
        for name in ("gnss_period_s", "walk_sigma", "meas_sigma", "initial_sigma",
                     "vertical_sigma", "max_wind_mps", "max_step_mps", "walk_sigma_thesis",
                     "max_vertical_body_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"wind config {name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.gnss_latency_s) and self.gnss_latency_s >= 0):
            raise ValueError(f"wind config gnss_latency_s must be >= 0, got {self.gnss_latency_s!r}")
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"wind config horizon must be an integer >= 1, got {self.horizon!r}")


@dataclass(frozen=True)
class WindEstimate:
    """One estimator output.

    t_s: the time the estimate refers to (the fix's measurement time, s of simulation time);
    wind_ned: (3,) m/s blowing towards (down component assumed 0); cov_ned: (3, 3) m^2/s^2;
    status: "waiting" (no fix yet), "optimal", "fallback" (MHE solver failed: the unconstrained,
    Kalman-equivalent update was used), "predicted" (no fix: held, covariance widened);
    method: how the MHE step was solved (or "kf"; "predict", "gated", "rejected" when
    predicted: a missed, a roll-gated or a non-finite fix); solve_time_s: wall-clock s;
    steps: estimator steps taken; dropped: GNSS periods predicted without a fix;
    airspeed_mps, alpha_rad: the window's airspeed and solved angle of attack (triangle);
    state: the estimator's state vector (the model's order), for logs.
    """

    t_s: float
    wind_ned: np.ndarray
    cov_ned: np.ndarray
    status: str
    method: str
    solve_time_s: float
    steps: int
    dropped: int
    airspeed_mps: float = math.nan
    alpha_rad: float = math.nan
    state: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def fallback(self) -> bool:
        return self.status == "fallback"


def dcm_rows(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, float, float], ...]:
    """The rows of :func:`euler_to_dcm` as plain floats."""
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    return ((ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
            (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
            (-st, sf * ct, cf * ct))


def euler_to_dcm(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body -> NED rotation matrix R(phi, theta, psi) (z-y-x Euler angles, rad)."""
    return np.array(dcm_rows(roll, pitch, yaw))


def true_airspeed(diff_pressure_pa: float, abs_pressure_pa: float, temperature_k: float) -> float:
    """Va = sqrt(2 q / rho), rho = p / (R T) (m/s); a negative q (noise at rest) gives 0.

    NaN when the inputs describe no air (non-finite, p <= 0 or T <= 0): callers treat a
    non-finite airspeed as a missing sample."""
    if not (math.isfinite(diff_pressure_pa) and math.isfinite(abs_pressure_pa)
            and math.isfinite(temperature_k)) or abs_pressure_pa <= 0 or temperature_k <= 0:
        return float("nan")
    rho = abs_pressure_pa / (GAS_CONSTANT_AIR * temperature_k)
    return math.sqrt(2.0 * max(diff_pressure_pa, 0.0) / rho)


def air_velocity_ned(airspeed: float, roll: float, pitch: float, yaw: float,
                     climb_down_mps: float, solve_alpha: bool = True) -> tuple[np.ndarray, float]:
    """Air-relative velocity NED (m/s) and the angle of attack (rad) of the wind triangle.

    b = Va (cos a, 0, sin a) (zero sideslip); a solves (R b)_D = v_D (zero vertical wind):
    Va A sin(a - d) = v_D with A = hypot(sin theta, cos theta cos phi), d = atan2(sin theta,
    cos theta cos phi); a is clipped to [-0.3, 0.5] rad. ``solve_alpha=False``: a = 0.
    """
    R = dcm_rows(roll, pitch, yaw)
    if not solve_alpha:
        return np.array([r[0] * airspeed for r in R]), 0.0
    s, c = math.sin(pitch), math.cos(pitch) * math.cos(roll)
    amp = math.hypot(s, c)
    ratio = climb_down_mps / (airspeed * amp) if airspeed * amp > 1e-6 else 0.0
    alpha = math.atan2(s, c) + math.asin(min(1.0, max(-1.0, ratio)))
    alpha = min(_ALPHA_LIMITS[1], max(_ALPHA_LIMITS[0], alpha))
    b_x, b_z = airspeed * math.cos(alpha), airspeed * math.sin(alpha)   # b_y = 0
    return np.array([r[0] * b_x + r[2] * b_z for r in R]), alpha


def polygon_bound(radius: float, sides: int = 16) -> Polyhedron:
    """{x in R^2 : n_i' x <= radius}, the regular polygon circumscribing the circle |x| = radius."""
    ang = 2.0 * math.pi * np.arange(sides) / sides
    return Polyhedron(np.column_stack([np.cos(ang), np.sin(ang)]), np.full(sides, radius))


def triangle_system(cfg: WindConfig) -> LinearSystem:
    """The random-walk wind model of the module docstring (eq. 3.1-3.2, 2 states, no input)."""
    eye = np.eye(2)
    return LinearSystem(A=eye, B=np.zeros((2, 0)), G=eye, C=eye,
                        Q=cfg.walk_sigma ** 2 * cfg.gnss_period_s * eye,
                        R=cfg.meas_sigma ** 2 * eye)


def triangle_constraints(cfg: WindConfig) -> Constraints:
    """|W| within the circumscribed 16-gon of radius max_wind_mps; |step| <= max_step_mps."""
    step = np.full(2, cfg.max_step_mps)
    return Constraints(x=polygon_bound(cfg.max_wind_mps), w=Polyhedron.box(-step, step))


@dataclass
class _Fix:
    t_meas: float
    vel_ned: np.ndarray


@dataclass(frozen=True)
class WindowMeans:
    """Means over a fix's window: attitude (rad), true airspeed (m/s), body rates (rad/s, NaN
    when none were given) and the model inputs (deviations) applied since the previous step."""

    attitude: np.ndarray
    airspeed: float
    rates: np.ndarray
    inputs: np.ndarray


class TriangleModel:
    """The wind-triangle model of the module docstring: 2 wind states, no input."""

    name = "triangle"
    assumes_no_sideslip = True

    def __init__(self, cfg: WindConfig) -> None:
        self.cfg = cfg
        self.system = triangle_system(cfg)
        self.constraints = triangle_constraints(cfg)
        self.n_inputs = 0

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(2), self.cfg.initial_sigma ** 2 * np.eye(2)

    def measurement(self, fix: _Fix, m: WindowMeans) -> tuple[np.ndarray, float]:
        """(y, alpha): the wind pseudo-measurement (v_g - R b)_NE and the solved alpha."""
        # the attitude as Python floats: scalar arithmetic on numpy floats costs several times
        air, alpha = air_velocity_ned(m.airspeed, *m.attitude.tolist(), float(fix.vel_ned[2]),
                                      self.cfg.solve_alpha)
        return fix.vel_ned[:2] - air[:2], alpha

    def wind(self, x: np.ndarray, P: np.ndarray, attitude) -> tuple[np.ndarray, np.ndarray]:
        """Wind NED (3,) and its covariance (3, 3); the vertical is 0 with ``vertical_sigma``."""
        cov = np.zeros((3, 3))
        cov[:2, :2] = P
        cov[2, 2] = self.cfg.vertical_sigma ** 2
        return np.array([x[0], x[1], 0.0]), cov


#: states of the linear model the thesis variant keeps (h and psi only integrate: unmeasured
#: here they would make the model undetectable, and they do not act on the others)
THESIS_STATES = ("u", "w", "q", "theta", "v", "p", "r", "phi")
#: measurement noise of the thesis variant's outputs (1-sigma, SI, at the window means):
#: body ground velocity u, w, v from GNSS and attitude; q, p, r; theta, phi; airspeed
THESIS_MEAS_SIGMA = (0.3, 0.3, 0.3, 0.01, 0.01, 0.01, 0.005, 0.005, 0.05)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)."""
    import scipy.linalg as sla
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = sla.expm(M * dt)
    return E[:n, :n], E[:n, n:]


class ThesisModel:
    """The linear aircraft model augmented with body-axis wind random walks (thesis ch. 12).

    States: ``THESIS_STATES`` of the linear model (deviations from trim, u, v, w ground-relative
    body velocities) then (wind_u, wind_v, wind_w) body axes (``companion.theory.augment``);
    inputs: the model's (delta_e, delta_a, delta_r, delta_t) deviations; discretised (ZOH) at the
    GNSS period. Outputs: u, w, v = R' v_g (GNSS velocity in body axes), q, p, r, theta, phi and
    the airspeed, the only air-relative one: dVa = (u0 (du - dwu) + v0 (dv - dwv) + w0 (dw - dww))
    / Va0 (the linearised |v - wind|). The walk of the body-axis wind must follow the wind's
    rotation in turns (|W| r), which the triangle model does not need.
    """

    name = "thesis"
    assumes_no_sideslip = False   # v is a state of the aircraft model

    def __init__(self, cfg: WindConfig, linear_model) -> None:
        from companion.theory.augment import augment
        lm = linear_model
        missing = [s for s in (*THESIS_STATES, "wind_u", "wind_v", "wind_w") if
                   s not in lm.states and s not in lm.disturbances]
        if missing or list(lm.disturbances) != ["wind_u", "wind_v", "wind_w"]:
            raise ValueError(f"linear model lacks {missing or 'disturbances wind_u, wind_v, wind_w'}")
        self.cfg, self.trim = cfg, dict(lm.trim)
        idx = [lm.states.index(s) for s in THESIS_STATES]
        A, B, G = lm.A[np.ix_(idx, idx)], lm.B[idx], lm.G[idx]
        Ad, BGd = zoh(A, np.hstack([B, G]), cfg.gnss_period_s)
        m = B.shape[1]
        n = len(idx)
        self.n_inputs = m
        self.inputs = list(lm.inputs)
        self.deflection_max = float(lm.meta.get("deflection_max_rad", math.radians(25.0)))
        C = np.eye(n)[[0, 1, 4, 2, 5, 6, 3, 7]]            # u, w, v, q, p, r, theta, phi
        aug = augment(Ad, BGd[:, :m], BGd[:, m:], C, (0, 1, 2), state_noise=True)
        va_row = np.zeros(aug.n)
        u0, v0, w0 = (self.trim.get(k, 0.0) for k in ("u", "v", "w"))
        va0 = math.sqrt(u0 * u0 + v0 * v0 + w0 * w0)
        for j, (k, c) in enumerate(zip((0, 4, 1), (u0, v0, w0))):
            va_row[k] += c / va0
            va_row[n + j] -= c / va0
        Ca = np.vstack([aug.C, va_row])
        step = cfg.walk_sigma_thesis ** 2 * cfg.gnss_period_s
        Q = aug.noise_covariance(walk=np.full(3, step),
                                 state=np.array([0.05, 0.05, 0.01, 0.001, 0.05, 0.01, 0.01,
                                                 0.001]) ** 2)
        R = np.diag(np.array(THESIS_MEAS_SIGMA) ** 2)
        self.system = LinearSystem(aug.A, aug.B, aug.G, Ca, Q, R)
        self.va0, self.n_x = va0, n
        wind_rows = np.zeros((2, aug.n))
        wind_rows[0, n], wind_rows[1, n + 1] = 1.0, 1.0
        poly = polygon_bound(cfg.max_wind_mps)
        vert = np.zeros((2, aug.n))
        vert[0, n + 2], vert[1, n + 2] = 1.0, -1.0
        self.constraints = Constraints(x=Polyhedron(
            np.vstack([poly.H @ wind_rows, vert]),
            np.concatenate([poly.h, np.full(2, cfg.max_vertical_body_mps)])))

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.system.n
        P = np.eye(n) * 0.5 ** 2
        P[self.n_x:, self.n_x:] = self.cfg.initial_sigma ** 2 * np.eye(3)
        return np.zeros(n), P

    def controls_to_inputs(self, controls) -> np.ndarray:
        """Contract controls [ail, elev, rud, thr] -> model input deviations (rad, rad, rad, 1)."""
        c = np.asarray(controls, dtype=float)
        full = {"delta_a": c[0] * self.deflection_max, "delta_e": c[1] * self.deflection_max,
                "delta_r": c[2] * self.deflection_max, "delta_t": c[3]}
        return np.array([full[k] - self.trim.get(k, 0.0) for k in self.inputs])

    def measurement(self, fix: _Fix, m: WindowMeans) -> tuple[np.ndarray, float]:
        roll, pitch, yaw = m.attitude
        vb = euler_to_dcm(roll, pitch, yaw).T @ fix.vel_ned
        t = self.trim
        y = np.array([vb[0] - t.get("u", 0.0), vb[2] - t.get("w", 0.0), vb[1] - t.get("v", 0.0),
                      m.rates[1], m.rates[0], m.rates[2],
                      pitch - t.get("theta", 0.0), roll - t.get("phi", 0.0),
                      m.airspeed - self.va0])
        return y, math.nan

    def wind(self, x: np.ndarray, P: np.ndarray, attitude) -> tuple[np.ndarray, np.ndarray]:
        R = euler_to_dcm(*attitude)
        wb = x[self.n_x:] + np.array([self.trim.get(k, 0.0) for k in ("wind_u", "wind_v", "wind_w")])
        Pw = P[self.n_x:, self.n_x:]
        return R @ wb, R @ Pw @ R.T


def _between(buf: deque, t0: float, t1: float) -> list:
    """The samples (t, ...) of a time-ordered buffer with t0 <= t <= t1, scanning from the end."""
    out = []
    for item in reversed(buf):
        if item[0] < t0:
            break
        if item[0] <= t1:
            out.append(item)
    return out[::-1]


def _older(buf: deque, t: float) -> bool:
    """True if ``t`` is before the newest sample of ``buf`` (an out-of-order sample)."""
    return bool(buf) and t < buf[-1][0]


def _nearest(buf: deque, t: float) -> list:
    """[the sample nearest to t] ([] for an empty buffer)."""
    return [min(buf, key=lambda a: abs(a[0] - t))] if buf else []


@dataclass
class _Diagnostics:
    steps: int = 0
    dropped: int = 0
    fallbacks: int = 0
    rejected: int = 0   # fixes or samples with non-finite values (or means), ignored
    gated: int = 0      # fixes skipped in roll manoeuvres (gate_roll_rate)


class WindEstimator:
    """Wind from HIL_SENSOR, HIL_GPS and ATTITUDE values (see the module docstring).

    Feed :meth:`on_airspeed` (or :meth:`on_pressures`) and :meth:`on_attitude` as their samples
    arrive and :meth:`on_gps` with each fix (time = the message's time_usec in s); the thesis
    model also needs :meth:`on_controls` (the actuator commands sent) and the body rates in
    :meth:`on_attitude`, and ``linear_model`` (a ``contract.linear_model.LinearModel``).
    The latest output is :attr:`estimate`; :meth:`wind_body` gives the body-axis wind the MPC's
    G wants. Non-finite inputs are counted in ``diagnostics.rejected`` and ignored, and so is
    a fix whose measurement comes out non-finite from finite samples (their window means
    overflow): it is predicted through like a dropout, so no NaN reaches the estimator.
    """

    def __init__(self, config: WindConfig | None = None, *, linear_model=None,
                 **overrides) -> None:
        cfg = config or WindConfig()
        self.config = c = replace(cfg, **overrides) if overrides else cfg
        if c.model == "thesis":
            if linear_model is None:
                raise ValueError("the thesis wind model needs linear_model (mpflight linearize)")
            self.model = ThesisModel(c, linear_model)
        else:
            self.model = TriangleModel(c)
        self.system = self.model.system
        self.constraints = self.model.constraints
        self._x, self._P = self.model.initial()
        self._zero_y = np.zeros(self.system.C.shape[0])   # for finite(y)
        self._filter: MovingHorizonEstimator | KalmanFilter | None = None
        self._restart = False
        keep = int(4 * (c.gnss_period_s + c.gnss_latency_s) * 200) + 50
        self._att: deque = deque(maxlen=keep)    # (t, roll, pitch, yaw, p, q, r)
        self._tas: deque = deque(maxlen=keep)    # (t, airspeed)
        self._ctl: deque = deque(maxlen=keep)    # (t, model input deviations...)
        self._pending: deque[_Fix] = deque()
        self._t_step: float | None = None        # measurement time of the last step
        self._u_prev = np.zeros(self.model.n_inputs)
        self._attitude = (0.0, 0.0, 0.0)   # the last ATTITUDE sample's (roll, pitch, yaw), rad
        self.diagnostics = _Diagnostics()
        wind, cov = self.model.wind(self._x, self._P, self._attitude)
        self.estimate = WindEstimate(math.nan, wind, cov, "waiting", "", 0.0, 0, 0)

    # -- inputs ----------------------------------------------------------------------------
    def on_pressures(self, t_s: float, diff_pressure_pa: float, abs_pressure_pa: float,
                     temperature_k: float) -> None:
        """A new differential-pressure sample of HIL_SENSOR (Pa, Pa, K). Inputs that describe no
        air give a NaN airspeed, which :meth:`on_airspeed` counts as rejected."""
        self.on_airspeed(t_s, true_airspeed(diff_pressure_pa, abs_pressure_pa, temperature_k))

    def on_airspeed(self, t_s: float, airspeed_mps: float) -> None:
        """A true-airspeed sample (m/s) at simulation time ``t_s``."""
        tas = self._tas
        if not (math.isfinite(t_s) and math.isfinite(airspeed_mps)) or (
                tas and t_s < tas[-1][0]):   # _older, inlined: a sample every frame
            self.diagnostics.rejected += 1
            return
        tas.append((t_s, airspeed_mps))

    def on_controls(self, t_s: float, controls) -> None:
        """The actuator command sent at ``t_s`` (contract controls [ail, elev, rud, thr]); only
        the thesis model uses it."""
        if self.model.n_inputs == 0:
            return
        c = np.asarray(controls, dtype=float).reshape(-1)
        if (c.size < 4 or not np.all(np.isfinite(c[:4])) or not math.isfinite(t_s)
                or _older(self._ctl, t_s)):
            self.diagnostics.rejected += 1
            return
        self._ctl.append((t_s, *self.model.controls_to_inputs(c[:4])))

    def on_attitude(self, t_s: float, roll: float, pitch: float, yaw: float,
                    rates=(math.nan, math.nan, math.nan)) -> None:
        """An ATTITUDE sample (rad; ``rates`` p, q, r rad/s, for the roll gate and the thesis
        model). Also processes fixes whose averaging window is complete and predicts through
        dropouts."""
        isfinite = math.isfinite
        att = self._att
        if not (isfinite(t_s) and isfinite(roll) and isfinite(pitch) and isfinite(yaw)) or (
                att and t_s < att[-1][0]):   # _older, inlined: 50 samples a second
            self.diagnostics.rejected += 1
            return
        p, q, r = rates
        att.append((t_s, roll, pitch, yaw, float(p), float(q), float(r)))
        self._attitude = (roll, pitch, yaw)
        self._process(t_s)

    def on_gps(self, t_s: float, vel_ned) -> WindEstimate:
        """A GNSS fix stamped ``t_s`` (its data are ``gnss_latency_s`` older) with ground
        velocity NED (m/s). Returns the latest estimate (the fix may wait for its window)."""
        v = np.asarray(vel_ned, dtype=float).reshape(-1)
        t_meas = t_s - self.config.gnss_latency_s
        last = self._pending[-1].t_meas if self._pending else self._t_step
        if (v.size != 3 or not finite(v, _ZERO3) or not math.isfinite(t_s)
                or (last is not None and t_meas <= last)):
            self.diagnostics.rejected += 1   # malformed, repeated or out of order
            return self.estimate
        self._pending.append(_Fix(t_meas, v))
        self._process(t_s)
        return self.estimate

    # -- outputs ---------------------------------------------------------------------------
    @property
    def wind_ned(self) -> np.ndarray:
        return self.estimate.wind_ned

    def wind_body(self, roll: float, pitch: float, yaw: float) -> np.ndarray:
        """The wind in body axes (wind_u, wind_v, wind_w), m/s: R(phi, theta, psi)' W."""
        return euler_to_dcm(roll, pitch, yaw).T @ self.estimate.wind_ned

    # -- the steps -------------------------------------------------------------------------
    def _process(self, now: float) -> None:
        c = self.config
        half = 0.5 * c.gnss_period_s
        if not self._pending and (self._t_step is None or now - c.gnss_latency_s - half
                                  - self._t_step <= 1.5 * c.gnss_period_s):
            return   # nothing waits and no period was missed (_catch_up's test): most samples
        while self._pending:
            fix = self._pending[0]
            ready = self._att and self._att[-1][0] >= fix.t_meas + half - 1e-9
            stale = now - fix.t_meas > half + self.config.gnss_period_s
            if not (ready or stale):
                break
            self._pending.popleft()
            self._catch_up(fix.t_meas)
            self._measure(fix)
        self._catch_up(now - self.config.gnss_latency_s - half)

    def _catch_up(self, t_meas: float) -> None:
        """Predict through every whole GNSS period missed before ``t_meas`` (a dropout)."""
        if self._t_step is None:
            return
        dt = self.config.gnss_period_s
        steps = 0
        while t_meas - self._t_step > 1.5 * dt:
            if steps == MAX_PREDICTED_STEPS:   # a long gap (or a bad time stamp): jump
                self._t_step = t_meas - dt
                break
            self._t_step += dt
            self._predict(self._mean_inputs(self._t_step - dt, self._t_step))
            steps += 1

    def _predict(self, u: np.ndarray, method: str = "predict") -> None:
        s = self.system
        self._x = s.A @ self._x + s.B @ u
        self._P = s.A @ self._P @ s.A.T + s.G @ s.Q @ s.G.T
        self._u_prev = u
        self._restart = True     # the filter restarts from (x, P) when fixes return
        if method == "gated":
            self.diagnostics.gated += 1
        elif method == "predict":
            self.diagnostics.dropped += 1
        self._publish(self._t_step, "predicted", method, 0.0)

    def _mean_inputs(self, t0: float, t1: float) -> np.ndarray:
        if self.model.n_inputs == 0:
            return np.zeros(0)
        rows = [c[1:] for c in _between(self._ctl, t0, t1 - 1e-9)]
        if not rows:
            return self._u_prev
        return np.mean(np.array(rows), axis=0)

    def _window_means(self, t_meas: float) -> WindowMeans | None:
        """Means over the fix's window [t - dt/2, t + dt/2] (module docstring), or None."""
        half = 0.5 * self.config.gnss_period_s + 1e-9
        att = _between(self._att, t_meas - half, t_meas + half) or _nearest(self._att, t_meas)
        tas = _between(self._tas, t_meas - half, t_meas + half) or _nearest(self._tas, t_meas)
        if not att or not tas:
            return None
        # plain float sums over the columns: ~10 samples a window, where numpy's per-call
        # cost dominates (the same sums, in the same order, as per-sample generators)
        n, pi, two_pi = len(att), math.pi, 2 * math.pi
        _, rolls, pitches, yaws, ps, qs, rs = zip(*att)
        ref = yaws[n // 2]
        yaw = ref + sum([(y - ref + pi) % two_pi - pi for y in yaws]) / n
        roll, pitch, p, q, r = (sum(c) / n for c in (rolls, pitches, ps, qs, rs))
        u = self._mean_inputs(t_meas - self.config.gnss_period_s, t_meas)
        return WindowMeans(np.array([roll, pitch, yaw]), sum(v for _, v in tas) / len(tas),
                           np.array([p, q, r]), u)

    def _measure(self, fix: _Fix) -> None:
        means = self._window_means(fix.t_meas)
        if means is None or means.airspeed < self.config.min_airspeed_mps or (
                self.model.n_inputs and not np.all(np.isfinite(means.rates))):
            if self._t_step is None:
                self._t_step = fix.t_meas
            return   # no air data yet (or on the ground): the fix says nothing about the wind
        gate = self.config.gate_roll_rate
        if (gate > 0 and self.model.assumes_no_sideslip and self.diagnostics.steps
                and abs(means.rates[0]) > gate):
            self._t_step = fix.t_meas
            self._predict(means.inputs, "gated")   # a roll manoeuvre: sideslip, not wind
            return
        y, alpha = self.model.measurement(fix, means)
        self._t_step = fix.t_meas
        if not finite(y, self._zero_y):   # finite samples, overflowing means: no measurement
            self.diagnostics.rejected += 1
            self._predict(means.inputs, "rejected")
            return
        t0 = time.perf_counter()
        status, method = self._update(y, means.inputs)
        self.diagnostics.steps += 1
        self.diagnostics.fallbacks += status == "fallback"
        self._publish(fix.t_meas, status, method, time.perf_counter() - t0, means.airspeed,
                      alpha, means.attitude)

    def _update(self, y: np.ndarray, u_prev: np.ndarray) -> tuple[str, str]:
        """One filter step with the fix's finite measurement y; (status, method). (A non-finite
        y never comes here: :meth:`_measure` predicts through that fix instead, and the next
        fix restarts the filter from there, or starts it from the prior before the first.)"""
        c = self.config
        if self._filter is None or self._restart:
            x0, P0 = self._x, self._P
            if self._filter is not None:   # a restart after a gap: the prior of this fix
                s = self.system
                x0, P0 = s.A @ x0 + s.B @ u_prev, s.A @ P0 @ s.A.T + s.G @ s.Q @ s.G.T
            if c.estimator == "kf":
                self._filter = KalmanFilter(self.system, x0, P0)
            elif self._filter is not None:
                self._filter.restart(x0, P0)   # keeps the MHE's condensed windows
            else:
                self._filter = MovingHorizonEstimator(
                    self.system, c.horizon, x0, P0, constraints=self.constraints)
            self._restart = False

        est = self._filter.step(y, u_prev)
        self._x, self._P = est.x, est.P
        return ("optimal", "kf") if c.estimator == "kf" else (est.status, est.method)

    def _publish(self, t_s: float, status: str, method: str, solve_s: float,
                 tas: float = math.nan, alpha: float = math.nan, attitude=None) -> None:
        att = self._attitude if attitude is None else attitude
        wind, cov = self.model.wind(self._x, self._P, att)
        self.estimate = WindEstimate(t_s, wind, cov, status, method, solve_s,
                                     self.diagnostics.steps, self.diagnostics.dropped, tas, alpha,
                                     self._x.copy())
