"""The explicit-MPC autopilot of the Aerosonde: two decoupled MPCs built from the linear model.

No MAVLink, no jsbsim, no truth: the companion gives the measured state, the guidance setpoint
and the estimated wind; the autopilot returns the normalised contract controls.

Structure (docs/autopilot.md). The linear model x+ = A x + B u + G w (eq. 3.1, deviations from
trim, ground-relative body velocities) is rewritten with the AIR-relative velocities
(u_a, v_a, w_a) = (u, v, w) - wind_body as states: x_a = x - S w gives

    x_a+ = A x_a + B u + (A S + G - S) w

and since G = -A S on the aerodynamic rows, the wind is left only on the kinematic rows (the
altitude rate; the heading, which the MPC does not use). Airspeed, angle of attack and sideslip
are then linear in the state, so their limits are state limits, and the wind's effect (the
thesis's G) enters each MPC as a measured-disturbance parameter. No stability augmentation: the
model is the bare airframe, the MPCs stabilise the spiral mode themselves (DARE terminal cost).

- Longitudinal MPC, state [u_a, w_a, q, theta, e_h, xi_u, xi_h] (e_h = h - h_ref; xi the
  integrals of the airspeed and altitude errors, for offset-free tracking), inputs
  [delta_e, delta_t], parameters d = [s, r_u]: s = (G_a,h w)/dt - climb-rate reference (the
  vertical-rate disturbance of the e_h row, m/s) and r_u the reference of u_a (deviation, m/s).
  Soft limits: angle of attack (linearised in u_a, w_a) and pitch; hard: elevator, throttle.
- Lateral MPC, state [v_a, p, r, phi, xi_phi], inputs [delta_a, delta_r], parameter phi_ref.
  Soft limits: bank (the bank-limit parameter) and sideslip; hard: aileron, rudder.

In a turn the longitudinal MPC is given deviations from the steady coordinated turn at the bank
reference (its w_a and q, its inputs, the climb rate its e_h row misses in s:
``companion.flight.steady_turn``), since its wings-level model reads the turn's pitch rate as the
nose rising and lacks the lift the bank takes (docs/autopilot.md, "Turns").

In turbulence the wind estimate (of the mean wind) cannot give the air-relative velocities: when
the pitot airspeed and the accelerometers are passed, they do (``companion.flight.air_data``).
The setpoint deviations e_h and s are clamped into the explicit box, and beyond an airspeed
band around its setpoint the altitude reference yields to the airspeed's energy
(:meth:`Autopilot._energy_exchange`; docs/autopilot.md, "Turbulence").

Each MPC is condensed to an mp-QP (``companion.theory.mpc``, eq. 2.1 / 3.14), solved offline
(``companion.theory.mpqp``) and evaluated by point location; when the parameter lies outside
the explicit solution's box the online twin (piqp) decides that step (counted). The steady
target (x_s, u_s) is the model's steady state with the tracked outputs at their setpoints
(u_a = r_u and e_h = 0; phi = phi_ref with v_a = 0, a coordinated turn). Whatever happens, the
command is finite and within the actuator limits (clipped; the last good input on a failure).

API (what the companion process calls)::

    ap = Autopilot.load(model_path=None, config=AutopilotConfig(), force=False)  # builds on a miss
    cmd = ap.step(state, Setpoint(airspeed=23, altitude=1000, climb_rate=0, bank=0.2), wind_body,
                  airspeed=None)
    cmd.controls        # (4,) normalised [aileron, elevator, rudder, throttle] (contract/mavlink.py)
    cmd.lon, cmd.lat    # AxisResult: region (-1 online), fallback, solve_time_s, slack, ...
    cmd.records()       # /mpc/output diagnostics records, one per axis
    ap.counters         # steps, fallbacks, infeasible (twin failed too), clipped

``state`` is the (10,) model state vector in absolute SI (``companion.flight.state``),
``wind_body`` the estimated wind in body axes (m/s, the air's velocity) or None (no estimate;
also when ``config.use_wind`` is False: the MPC then takes the ground velocities for air-relative,
or, when the measured ``airspeed`` (m/s, pitot) is passed, the along-body wind u - V cos(alpha_trim)).
``Setpoint.bank`` (rad) comes from guidance; without it, ``heading`` (rad) is turned into a bank
reference by a coordinated-turn law tan(phi_ref) = V_a k_psi (psi_ref - psi) / g (V_a airspeed).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zipfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from companion.flight.air_data import AirData
from companion.flight.steady_turn import SteadyTurn
from companion.flight.state import STATE_NAMES
from contract.linear_model import SHIPPED_MODEL

GRAVITY = 9.80665
#: bump when the controller layout, or what a build stores, changes in a way the mp-QP problem
#: hash would not show (2: the facet LPs solved as one give other, equally valid, region centres,
#: which place the walk's facet neighbours; a rebuild keeps every machine on the same build)
LAYOUT_VERSION = 2
DEFAULT_MODEL = SHIPPED_MODEL

LON_STATES = ("u", "w", "q", "theta", "h")
LON_INPUTS = ("delta_e", "delta_t")
LAT_STATES = ("v", "p", "r", "phi")
LAT_INPUTS = ("delta_a", "delta_r")
_WIND_SLOT = {"wind_u": "u", "wind_v": "v", "wind_w": "w"}
CONTRACT_ORDER = ("delta_a", "delta_e", "delta_r", "delta_t")   # controls[0..3]
#: configuration fields used at run time only: changing them never rebuilds the controllers
RUNTIME_FIELDS = ("heading_gain", "use_wind", "integrate_within", "air_data", "energy_band",
                  "turn_trim")
#: a clip to the input limits larger than this (rad, throttle) is reported (``clipped``, the
#: counters, ``/mpc/output``) when an input offset was added outside the law: the safety net
#: acted. Smaller ones are that offset (the turn trim's) added to a law input at its limit: in
#: a calm default flight, idle throttle pushed below 0 by up to 1e-4 (median 6e-6) on 3 % of
#: the steps, the law's own z there equal to the exact QP's to 1e-10. Without an offset any
#: clip beyond rounding (``CLIP_ROUNDING``) is reported. The clip applies to all alike.
CLIP_REPORT_TOL = 1e-3
CLIP_ROUNDING = 1e-9
_PSI = STATE_NAMES.index("psi")
#: the setpoint deviations are clamped to this fraction of their explicit box (inside it, off
#: its facets)
_SETPOINT_CLAMP = 0.98


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the controllers are built from besides the model (all part of the cache key).

    Angles rad, speeds m/s. Weights are diagonals in the MPC state/input order (module docstring);
    ``*_box`` are the half-widths (or (lo, hi)) of the explicit solutions' parameter boxes."""
    lon_N: int = 4
    lon_Nu: int = 1
    lat_N: int = 4
    lat_Nu: int = 1
    lon_Q: tuple = (0.5, 0.2, 1.0, 4.0, 0.05, 0.1, 0.003)
    lon_R: tuple = (40.0, 4.0)
    lat_Q: tuple = (0.2, 0.1, 1.0, 10.0, 20.0)
    lat_R: tuple = (8.0, 8.0)
    slack_weight: float = 1e3
    slack_quad: float = 10.0
    alpha_min: float = -0.1
    alpha_max: float = 0.3
    pitch_min: float = math.radians(-20)
    pitch_max: float = math.radians(20)
    bank_limit: float = math.radians(35)
    beta_max: float = math.radians(10)
    deflection_max: float = math.radians(25)
    lon_box: tuple = ((-5.0, 15.0), (-5.0, 3.0), 0.6, 0.35, 10.0, 4.0, 30.0)
    lon_s_box: float = 3.0
    lon_ru_box: tuple = (-2.0, 7.5)
    lat_box: tuple = (3.0, 2.5, 0.8, 0.8, 0.6)
    heading_gain: float = 0.4        #: k_psi, 1/s (heading setpoints only)
    #: conditional integration (anti-windup): each integrator runs only while its error
    #: (u_a m/s, altitude m, bank rad) is smaller than this
    integrate_within: tuple = (1.0, 4.0, math.radians(4))
    use_wind: bool = True
    #: the air-relative velocities from the pitot and accelerometers when they are passed
    #: (``companion.flight.air_data``; with ``use_wind`` only): the wind estimate cannot
    #: follow turbulence
    air_data: bool = True
    #: airspeed band (m/s) around the setpoint beyond which the altitude reference yields to
    #: the airspeed's excess or lack of energy (:meth:`Autopilot._energy_exchange`)
    energy_band: tuple = (3.0, 9.0)
    #: the longitudinal law given deviations from the steady coordinated turn at the bank
    #: reference, not from wings-level trim (``companion.flight.steady_turn``)
    turn_trim: bool = True
    coverage_samples: int = 300
    seed: int = 0

    def runtime(self) -> dict[str, Any]:
        """The run-time-only fields (``RUNTIME_FIELDS``, outside :meth:`digest`) by name, for
        the log's ``controllers`` metadata (tuples as lists)."""
        values = asdict(self)
        return {k: list(values[k]) if isinstance(values[k], tuple) else values[k]
                for k in RUNTIME_FIELDS}

    def digest(self) -> str:
        """Hash of the build inputs (the run-time-only fields ``RUNTIME_FIELDS`` left out)."""
        build = {k: v for k, v in asdict(self).items() if k not in RUNTIME_FIELDS}
        blob = json.dumps(build, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


@dataclass
class Setpoint:
    """Guidance setpoints: airspeed m/s (true), altitude m (AMSL), climb rate m/s (up), and the
    bank angle rad (right wing down positive) or, when bank is None, the heading rad."""
    airspeed: float
    altitude: float
    climb_rate: float = 0.0
    bank: float | None = None
    heading: float | None = None


@dataclass
class AxisResult:
    """One axis' step: inputs (rad / throttle, absolute), region (-1: online twin), fallback,
    infeasible (twin failed too: last good input held), slack (the soft limits' slack, >0 when a
    limit binds), clipped (the safety net changed the input), solve time s, parameter theta."""
    u: np.ndarray
    region: int
    fallback: bool
    infeasible: bool
    slack: float
    clipped: bool
    solve_time_s: float
    theta: np.ndarray

    @staticmethod
    def of(theta: list[float], solved: tuple) -> "AxisResult":
        """The result of :meth:`Axis.solve`'s tuple ``solved`` at parameter ``theta``."""
        u, region, infeasible, slack, clipped, seconds = solved
        return AxisResult(u=np.array(u), region=region, fallback=region < 0,
                          infeasible=infeasible, slack=slack, clipped=clipped,
                          solve_time_s=seconds, theta=np.array(theta))


@dataclass
class Command:
    """``controls``: (4,) normalised contract [aileron, elevator, rudder, throttle];
    ``inputs``: the model inputs by name (rad, throttle 0..1); ``bank_ref``: phi_ref used, rad."""
    controls: np.ndarray
    inputs: dict[str, float]
    lon: AxisResult
    lat: AxisResult
    bank_ref: float

    def records(self) -> list[dict]:
        """Diagnostics in the companion's /mpc/output form, one record per axis."""
        return [_record(name, ax.theta.tolist(), ax.u.tolist(), ax.region, ax.infeasible,
                        ax.slack, ax.clipped, ax.solve_time_s)
                for name, ax in (("mpc_lon", self.lon), ("mpc_lat", self.lat))]


#: the GCS parameters that scale the autopilot's weights: name -> (AutopilotConfig field, index
#: in the MPC state or input order of the module docstring)
WEIGHT_PARAMS = {
    "MPC_Q_AIRSPD": ("lon_Q", 0), "MPC_Q_ALT": ("lon_Q", 4),
    "MPC_R_ELEV": ("lon_R", 0), "MPC_R_THR": ("lon_R", 1),
    "MPC_Q_ROLL": ("lat_Q", 3), "MPC_R_AIL": ("lat_R", 0), "MPC_R_RUD": ("lat_R", 1),
}


def scaled_weights(cfg: "AutopilotConfig", multipliers: dict[str, float]) -> "AutopilotConfig":
    """``cfg`` with each weight of :data:`WEIGHT_PARAMS` times its multiplier (1: as built)."""
    fields: dict[str, list[float]] = {}
    for name, m in multipliers.items():
        key, i = WEIGHT_PARAMS[name]
        weights = fields.setdefault(key, list(getattr(cfg, key)))
        weights[i] *= float(m)
    return replace(cfg, **{k: tuple(v) for k, v in fields.items()})


#: what solves an axis after :meth:`Autopilot.retune`
BUILT = "explicit law again"
ONLINE = "online (new weights)"


# ----------------------------------------------------------------------------------------------
# Building the two MPCs from the linear model
# ----------------------------------------------------------------------------------------------

def _index(names, wanted) -> list[int]:
    return [list(names).index(w) for w in wanted]


def air_relative_disturbance(model) -> np.ndarray:
    """G_a = A S + G - S (discrete): the wind's effect once the states are air-relative (n, q)."""
    n = len(model.states)
    S = np.zeros((n, len(model.disturbances)))
    for j, name in enumerate(model.disturbances):
        S[model.states.index(_WIND_SLOT[name]), j] = 1.0
    return model.Ad @ S + model.Gd - S


def _input_limits(model, names, cfg: AutopilotConfig) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for name in names:
        trim = model.trim[name]
        if name == "delta_t":
            lo.append(0.0 - trim), hi.append(1.0 - trim)
        else:
            lo.append(-cfg.deflection_max - trim), hi.append(cfg.deflection_max - trim)
    return np.array(lo), np.array(hi)


def _box(half) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds of a box given per entry as a half-width or a (lo, hi) pair."""
    pairs = [(float(h[0]), float(h[1])) if isinstance(h, (tuple, list)) else (-float(h), float(h))
             for h in half]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def _with_integrators(model, states, inputs, integrated) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the discrete sub-model on ``states``/``inputs``, augmented by one integrator
    per index i in ``integrated``: xi+ = xi + dt x_i (a setpoint enters through G)."""
    ix, iu = _index(model.states, states), _index(model.inputs, inputs)
    n, k = len(ix), len(integrated)
    A = np.eye(n + k)
    A[:n, :n] = model.Ad[np.ix_(ix, ix)]
    for j, i in enumerate(integrated):
        A[n + j, i] = model.dt
    B = np.zeros((n + k, len(iu)))
    B[:n] = model.Bd[np.ix_(ix, iu)]
    return A, B


def longitudinal_mpc(model, cfg: AutopilotConfig):
    """The longitudinal MPC (module docstring): 7 states, 2 inputs, d = [s, r_u]."""
    from companion.theory.mpc import MPC
    dt = model.dt
    # xi_u+ = xi_u + dt (u_a - r_u), xi_h+ = xi_h + dt e_h
    A, B = _with_integrators(model, LON_STATES, LON_INPUTS, (0, 4))
    G = np.zeros((7, 2))
    G[4, 0] = dt
    G[5, 1] = -dt
    target_C = np.zeros((2, 7))
    target_C[0, 0] = target_C[1, 4] = 1.0
    target_D = np.array([[0.0, 1.0], [0.0, 0.0]])
    t = model.trim
    V2 = t["u"] ** 2 + t["w"] ** 2
    c_alpha = np.zeros(7)                 # d alpha = (u w_a - w u_a) / V^2
    c_alpha[0], c_alpha[1] = -t["w"] / V2, t["u"] / V2
    C = np.vstack([np.eye(7), c_alpha])
    Q = np.diag(list(cfg.lon_Q) + [0.0])
    inf = np.inf
    x_lo = np.array([-inf, -inf, -inf, cfg.pitch_min - t["theta"], -inf, -inf, -inf])
    x_hi = np.array([inf, inf, inf, cfg.pitch_max - t["theta"], inf, inf, inf])
    y_lo = np.r_[np.full(7, -inf), cfg.alpha_min - t["alpha"]]
    y_hi = np.r_[np.full(7, inf), cfg.alpha_max - t["alpha"]]
    u_lo, u_hi = _input_limits(model, LON_INPUTS, cfg)
    x0_lo, x0_hi = _box(cfg.lon_box)
    return MPC(A, B, N=cfg.lon_N, Nu=cfg.lon_Nu, Q=Q, R=np.diag(cfg.lon_R), C=C, G=G,
               u_min=u_lo, u_max=u_hi, x_min=x_lo, x_max=x_hi, y_min=y_lo, y_max=y_hi,
               slack_weight=cfg.slack_weight, slack_quad=cfg.slack_quad,
               x0_min=x0_lo, x0_max=x0_hi,
               d_min=[-cfg.lon_s_box, cfg.lon_ru_box[0]], d_max=[cfg.lon_s_box, cfg.lon_ru_box[1]],
               target_C=target_C, target_D=target_D)


def lateral_mpc(model, cfg: AutopilotConfig):
    """The lateral MPC (module docstring): 5 states, 2 inputs, d = [phi_ref]."""
    from companion.theory.mpc import MPC
    A, B = _with_integrators(model, LAT_STATES, LAT_INPUTS, (3,))   # xi_phi: phi - phi_ref
    G = np.zeros((5, 1))
    G[4, 0] = -model.dt
    target_C = np.zeros((2, 5))
    target_C[0, 0] = target_C[1, 3] = 1.0      # v_a = 0 (coordinated), phi = phi_ref
    target_D = np.array([[0.0], [1.0]])
    v_max = model.trim["airspeed"] * math.sin(cfg.beta_max)
    inf = np.inf
    x_lo = np.array([-v_max, -inf, -inf, -cfg.bank_limit, -inf])
    x_hi = np.array([v_max, inf, inf, cfg.bank_limit, inf])
    u_lo, u_hi = _input_limits(model, LAT_INPUTS, cfg)
    x0_lo, x0_hi = _box(cfg.lat_box)
    return MPC(A, B, N=cfg.lat_N, Nu=cfg.lat_Nu, Q=np.diag(cfg.lat_Q), R=np.diag(cfg.lat_R), G=G,
               u_min=u_lo, u_max=u_hi, x_min=x_lo, x_max=x_hi,
               slack_weight=cfg.slack_weight, slack_quad=cfg.slack_quad,
               x0_min=x0_lo, x0_max=x0_hi, d_min=[-cfg.bank_limit], d_max=[cfg.bank_limit],
               target_C=target_C, target_D=target_D)


# ----------------------------------------------------------------------------------------------
# One axis at run time: explicit law, online twin, safety net
# ----------------------------------------------------------------------------------------------

class Axis:
    """An explicit MPC with its online twin and the safety net (inputs as deviations from trim)."""

    def __init__(self, name: str, mpc, solution, u_trim: np.ndarray):
        from companion.theory.mpc import ExplicitMPC
        self.name = name
        self.mpc = mpc
        self.law = ExplicitMPC(mpc, solution)        # checks the solution's problem hash
        self.solution = solution
        self.u_trim = u_trim
        self.u_lo = np.asarray(mpc.u_min, dtype=float)
        self.u_hi = np.asarray(mpc.u_max, dtype=float)
        #: plain-float copies for the step's clip (inputs as deviations from trim)
        self._u_trim, self._u_lo, self._u_hi = (list(map(float, a)) for a in (u_trim, self.u_lo,
                                                                              self.u_hi))
        self._last = [0.0] * len(self._u_trim)     # the last good deviation, held on a failure
        self._hint = -1
        #: the explicit law as step calls it, (theta, hint) -> (z as a float list or None,
        #: region): the walk from the last region (``RegionWalk.lists``), the table scan when it
        #: finds none (faster here than the tree); what ``solution.hinted("table")`` answers
        self.evaluate = solution.walk.lists(
            lambda theta: solution.evaluate_region(theta, -1, "table"))
        #: (the online twin of the MPC, its weights) when retuned to weights the explicit law
        #: was not built for (the twin's ``mpc`` is that MPC)
        self.retuned: tuple | None = None

    def retune(self, weights: tuple | None, build: Callable[[], Any]) -> bool:
        """Solve every step online with the MPC ``build()`` makes for ``weights`` (other
        weights than the explicit law's, which holds only for its own); None: the explicit law
        again. True if that changed this axis's law or weights (``build`` is called then only)."""
        from companion.theory.mpc import OnlineMPC
        if weights == (None if self.retuned is None else self.retuned[1]):
            return False
        self.retuned = None if weights is None else (OnlineMPC(build()), weights)
        self._hint = -1
        return True

    def solve(self, theta: list[float], offset: list[float] | None = None
              ) -> tuple[list[float], int, bool, float, bool, float]:
        """:meth:`step` on a float list, without the result object, the control step's call:
        (absolute inputs, region (-1: online twin), infeasible, slack, clipped, solve time s).
        ``offset``: added to the law's input deviations before the clip (the steady turn's
        trim, for a law given the deviations from it); the last good input held on a failure
        is the clipped sum.

        Kept lean (the law itself takes ~2 us, docs/mpqp.md): no numpy call but the law's own
        (a cold numpy call costs microseconds: docs/autopilot.md); finiteness by a sum (finite
        unless an entry is NaN or infinite, or it overflows: then entry by entry), the clip on
        plain floats (what np.clip computes for finite values, without its overhead)."""
        t0 = time.perf_counter()
        finite = _all_finite(theta)
        array = np.array(theta)
        mpc = self.mpc
        if self.retuned is not None:               # other weights: online, every step
            twin = self.retuned[0]
            mpc = twin.mpc
            z, region = (twin.solve(array) if finite else None), -1
        else:
            z, region = self.evaluate(array, self._hint) if finite else (None, -1)
            if region >= 0:
                self._hint = region
            elif finite:
                z = self.law.twin.solve(array)
        zl = z if z is None or type(z) is list else z.tolist()      # the twin's: an array
        infeasible = zl is None or not _all_finite(zl)
        if infeasible:
            du, slack, offset = self._last, 0.0, None
        elif mpc.delta_u:
            du, slack = mpc.first_input(z, array).tolist(), zl[-1]
        else:                                      # the first move is z's head
            du, slack = zl[:len(self._u_trim)], zl[-1]
        tol = CLIP_ROUNDING
        if offset is not None:
            du, tol = [v + o for v, o in zip(du, offset)], CLIP_REPORT_TOL
        u, last, clipped = [], [], False
        for v, lo, hi, trim in zip(du, self._u_lo, self._u_hi, self._u_trim):
            c = lo if v < lo else hi if v > hi else v
            if abs(c - v) > tol:
                clipped = True
            last.append(c)
            u.append(trim + c)
        self._last = last
        return u, region, infeasible, slack, clipped, time.perf_counter() - t0

    def reset(self) -> None:
        self._last = [0.0] * len(self._u_trim)
        self._hint = -1


# ----------------------------------------------------------------------------------------------
# Cache
# ----------------------------------------------------------------------------------------------

def cache_dir() -> Path:
    """``$MPFLIGHT_CACHE`` or ``~/.cache/mpflight``."""
    env = os.environ.get("MPFLIGHT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "mpflight"


def cache_key(model, cfg: AutopilotConfig, problems) -> str:
    """sha256 of everything a build depends on: the model digest, the configuration, the two
    mp-QP problems (so any code change that alters them changes the key), the solution format."""
    from companion.theory.mpqp import SOLUTION_VERSION
    h = hashlib.sha256()
    for part in (model.digest(), cfg.digest(), *(p.digest() for p in problems),
                 f"layout {LAYOUT_VERSION} solution {SOLUTION_VERSION}"):
        h.update(part.encode())
    return h.hexdigest()


def axis_key(problem, cfg: AutopilotConfig) -> str:
    """sha256 of what one axis's explicit solution depends on: its mp-QP problem (which holds
    the model, weights, limits and box that reach it), the solver's coverage samples and seed,
    the solution format. Two configurations that differ in the other axis only share it."""
    from companion.theory.mpqp import SOLUTION_VERSION
    h = hashlib.sha256()
    for part in (problem.digest(), f"coverage {cfg.coverage_samples} seed {cfg.seed}",
                 f"layout {LAYOUT_VERSION} solution {SOLUTION_VERSION}"):
        h.update(part.encode())
    return h.hexdigest()


def _reuse_axis(folder: Path, name: str, key: str, problem):
    """(solution, its folder) of axis ``name`` from another cached build beside ``folder``
    whose meta.json names the same :func:`axis_key` (a per-axis cache: a changed lateral
    configuration does not solve the longitudinal law again), or None. ``folder`` itself (a
    damaged build being rebuilt) is not a source: what it holds is built again."""
    from companion.theory.mpqp import MpqpError, Solution
    for meta in sorted(folder.parent.glob("autopilot-*/meta.json")):
        if meta.parent == folder:
            continue
        try:
            if json.loads(meta.read_text()).get("axes", {}).get(name) != key:
                continue
            sol = Solution.load(meta.parent / f"{name}.npz")
        except (MpqpError, OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile,
                AttributeError):
            continue                     # damaged or foreign: not reused
        if sol.problem_hash == problem.digest():
            return sol, meta.parent
    return None


@dataclass
class BuildInfo:
    key: str
    folder: Path
    built: bool                     # False: loaded from the cache
    regions: dict[str, int] = field(default_factory=dict)
    #: each axis's mp-QP solve time, s (for a reused axis: the source build's solve)
    seconds: dict[str, float] = field(default_factory=dict)
    coverage: dict[str, float] = field(default_factory=dict)
    #: axes copied from another cached build, not solved for this one: axis -> its folder name
    reused: dict[str, str] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# The autopilot
# ----------------------------------------------------------------------------------------------

def _axes(model, cfg: AutopilotConfig, cache, force: bool, log):
    """(lon Axis, lat Axis, BuildInfo) for ``cfg`` from the cache folder keyed by its inputs,
    solving (and saving) them when the cache misses or ``force``."""
    from companion.theory.mpqp import MpqpError, Solution, solve
    mpcs = {"lon": longitudinal_mpc(model, cfg), "lat": lateral_mpc(model, cfg)}
    problems = {k: m.to_mpqp() for k, m in mpcs.items()}
    key = cache_key(model, cfg, problems.values())
    folder = Path(cache or cache_dir()) / f"autopilot-{key[:20]}"
    sols, built, reused = {}, False, {}
    if not force:
        try:
            sols = {k: Solution.load(folder / f"{k}.npz") for k in mpcs}
            if any(sols[k].problem_hash != problems[k].digest() for k in mpcs):
                sols = {}
        except (MpqpError, OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            sols = {}                    # missing or damaged: build again
        if sols:
            try:
                reused = dict(json.loads((folder / "meta.json").read_text()).get("reused", {}))
            except (OSError, ValueError, AttributeError, TypeError):
                reused = {}              # unreadable: its laws load all the same
    if not sols:
        print(f"mpflight: building the explicit MPC controllers into {folder} "
              f"(cache {'rebuild forced' if force else 'miss'})", file=log, flush=True)
        folder.mkdir(parents=True, exist_ok=True)
        axis_keys = {k: axis_key(problem, cfg) for k, problem in problems.items()}
        for k, problem in problems.items():
            found = None if force else _reuse_axis(folder, k, axis_keys[k], problem)
            if found is not None:
                sols[k], source = found
                reused[k] = source.name
                sols[k].save(folder / f"{k}.npz")
                print(f"mpflight:   {k}: {len(sols[k].regions)} regions, the same problem as "
                      f"in {source.name}: reused", file=log, flush=True)
                continue
            sols[k] = solve(problem, coverage_samples=cfg.coverage_samples, seed=cfg.seed)
            sols[k].save(folder / f"{k}.npz")
            print(f"mpflight:   {k}: {len(sols[k].regions)} regions in {sols[k].seconds:.1f} s",
                  file=log, flush=True)
        (folder / "meta.json").write_text(json.dumps(
            {"key": key, "model_digest": model.digest(), "config": asdict(cfg),
             "axes": axis_keys, "reused": reused}, indent=1) + "\n")
        built = True
    info = BuildInfo(key, folder, built, {k: len(s.regions) for k, s in sols.items()},
                     {k: s.seconds for k, s in sols.items()},
                     {k: s.coverage for k, s in sols.items()}, reused)
    trim = model.trim
    lon = Axis("lon", mpcs["lon"], sols["lon"], np.array([trim[n] for n in LON_INPUTS]))
    lat = Axis("lat", mpcs["lat"], sols["lat"], np.array([trim[n] for n in LAT_INPUTS]))
    return lon, lat, info


class Autopilot:
    """See the module docstring. Construct with :meth:`load` (or :meth:`build`)."""

    def __init__(self, model, cfg: AutopilotConfig, lon: Axis, lat: Axis, info: BuildInfo,
                 base: AutopilotConfig | None = None):
        self.model, self.config, self.lon, self.lat, self.info = model, cfg, lon, lat, info
        self.dt = model.dt
        if tuple(model.states) != STATE_NAMES:
            raise ValueError(f"autopilot: the linear model's states {list(model.states)} are not "
                             f"in the order of companion.flight.state: {list(STATE_NAMES)}")
        self._trim_x = [float(model.trim[n]) for n in STATE_NAMES]
        #: the trim values _mpc_states reads, as plain floats
        self._trim_lists = tuple(float(model.trim[n]) for n in
                                 ("u", "w", "q", "theta", "v", "p", "r", "phi", "airspeed"))
        self._cos_alpha_trim = math.cos(model.trim["alpha"])
        self._air = AirData(model, LON_INPUTS + LAT_INPUTS)
        self._turn = SteadyTurn(model, LON_INPUTS, cfg.bank_limit) if cfg.turn_trim else None
        self._xi = [0.0, 0.0, 0.0]        # xi_u, xi_h, xi_phi
        self._xi_hi = (cfg.lon_box[5], cfg.lon_box[6], cfg.lat_box[4])
        #: the setpoint deviations' clamps (e_h m, s m/s): inside the explicit box, so that a
        #: large altitude error asks for the box edge's bounded climb, not the online twin's
        #: unbounded one (an altitude capture), and a strong vertical wind's feed-forward
        #: saturates
        self._e_h_max = _SETPOINT_CLAMP * cfg.lon_box[4]
        self._s_max = _SETPOINT_CLAMP * cfg.lon_s_box
        #: and the airspeed setpoint's (r_u m/s): the box covers the airspeed envelope at
        #: 1000 m (tests/test_autopilot.py); a slower setpoint (the floor low down, at a high
        #: alpha) asks for the box edge's airspeed, about 21 m/s, not the online twin's
        self._r_u_lo, self._r_u_hi = (_SETPOINT_CLAMP * b for b in cfg.lon_ru_box)
        self.counters = {"steps": 0, "fallbacks": 0, "infeasible": 0, "clipped": 0, "slack": 0}
        #: the config the MPC_* multipliers scale (``cfg`` is it scaled, when built for stored
        #: weights: :meth:`load`)
        self.base = base or cfg

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def load(cls, model_path: str | Path | None = None, config: AutopilotConfig | None = None,
             cache: str | Path | None = None, force: bool = False, log=None,
             weights: dict[str, float] | None = None) -> "Autopilot":
        """Load the controllers from the cache, building them (and saying so on ``log``) when
        the cache misses or ``force``. ``model_path`` defaults to the shipped linear model.
        ``weights``: ``MPC_*`` multipliers on ``config``'s weights (:func:`scaled_weights`;
        a restarted vehicle's stored parameters), built into its explicit laws."""
        from contract.linear_model import LinearModel
        base = config or AutopilotConfig()
        cfg = scaled_weights(base, weights or {})
        model = LinearModel.load(model_path or DEFAULT_MODEL)
        lon, lat, info = _axes(model, cfg, cache, force, log or sys.stderr)
        return cls(model, cfg, lon, lat, info, base)

    def retune(self, multipliers: dict[str, float]) -> dict[str, str]:
        """Scale :attr:`base`'s weights by the GCS's ``MPC_*`` multipliers (:data:`WEIGHT_PARAMS`).
        An explicit law holds for the weights it was built for only, so an axis whose weights
        then differ from the build's is solved online (its twin, piqp) with them every step;
        back at the build's weights it takes its explicit law again. (A restarted vehicle
        builds its explicit laws for its stored multipliers: :meth:`load` ``weights``; ``mpflight
        build --set`` builds them ahead.) Returns {axis: :data:`BUILT` | :data:`ONLINE`} for the
        axes whose law or weights changed."""
        cfg = scaled_weights(self.base, multipliers)
        changed = {}
        for name, build, keys in (("lon", longitudinal_mpc, ("lon_Q", "lon_R")),
                                  ("lat", lateral_mpc, ("lat_Q", "lat_R"))):
            weights = tuple(getattr(cfg, k) for k in keys)
            if weights == tuple(getattr(self.config, k) for k in keys):
                weights = None                        # the build's own: its explicit law
            if getattr(self, name).retune(weights, lambda b=build: b(self.model, cfg)):
                changed[name] = BUILT if weights is None else ONLINE
        return changed

    def reset(self) -> None:
        """Forget the integrators and the last inputs (a new flight or a mode change)."""
        self._xi = [0.0, 0.0, 0.0]
        self.lon.reset()
        self.lat.reset()

    # -- one control step -----------------------------------------------------------------------
    def bank_reference(self, state, ref: Setpoint, airspeed: float) -> float:
        """phi_ref, rad: the setpoint's bank, or the coordinated turn towards ``ref.heading``
        with heading rate k_psi (psi_ref - psi) = g tan(phi) / V (V the airspeed, m/s)."""
        if ref.bank is not None:
            phi = float(ref.bank)
        elif ref.heading is not None:
            err = (ref.heading - state[_PSI] + math.pi) % (2 * math.pi) - math.pi
            phi = math.atan(airspeed * self.config.heading_gain * err / GRAVITY)
        else:
            phi = 0.0
        if not math.isfinite(phi):
            phi = 0.0
        limit = self.config.bank_limit
        return max(-limit, min(limit, phi))

    def step(self, state, ref: Setpoint, wind_body=None, airspeed: float | None = None,
             accel=None) -> Command:
        """One 20 Hz step (``model.dt``): see the module docstring for the arguments
        (:meth:`control`'s step, its results as a :class:`Command`)."""
        x = np.asarray(state, dtype=float).reshape(len(STATE_NAMES)).tolist()
        wind = None if wind_body is None else \
            np.asarray(wind_body, dtype=float).reshape(3).tolist()
        lon_theta, lat_theta, lon, lat = self._solve(x, ref, wind, airspeed, accel)
        axes = [AxisResult.of(theta, r) for theta, r in ((lon_theta, lon), (lat_theta, lat))]
        inputs = dict(zip(LON_INPUTS, lon[0])) | dict(zip(LAT_INPUTS, lat[0]))
        return Command(controls=self.to_contract(inputs), inputs=inputs, lon=axes[0], lat=axes[1],
                       bank_ref=lat_theta[-1])

    def control(self, state: list[float], ref: Setpoint, wind_body: list[float] | None = None,
                airspeed: float | None = None, accel=None) -> tuple[list[float], list[dict]]:
        """:meth:`step` on plain floats, the control loop's call: ``state`` the (10,) state
        and ``wind_body`` the body-axis wind as float lists (``companion.flight.state.
        state_and_wind_floats``). Returns (the 4 normalised contract controls, the
        ``/mpc/output`` records of :meth:`Command.records`), the same values as :meth:`step`'s.

        ``airspeed`` (pitot, m/s true) and ``accel`` (body specific force, m/s^2, FRD) are
        the air data: with both, ``use_wind`` and ``air_data``, the MPCs' air-relative
        velocities come from them (:meth:`_air_velocity`), the wind estimate then giving only
        its vertical rate.

        The glue around the two explicit laws runs on plain floats (the arrays here have 3 to
        10 entries, where a numpy call costs more than the arithmetic)."""
        lon_theta, lat_theta, lon, lat = self._solve(state, ref, wind_body, airspeed, accel)
        (d_e, d_t), (d_a, d_r) = lon[0], lat[0]
        return self._contract(d_a, d_e, d_r, d_t), [
            _record("mpc_lon", lon_theta, *lon), _record("mpc_lat", lat_theta, *lat)]

    def _solve(self, x: list[float], ref: Setpoint, wind_body: list[float] | None,
               airspeed: float | None, accel=None
               ) -> tuple[list[float], list[float], tuple, tuple]:
        """(lon theta, lat theta, lon :meth:`Axis.solve`, lat :meth:`Axis.solve`) of one step:
        non-finite states replaced by trim, both laws, integrators and counters advanced."""
        if not _all_finite(x):
            x = [v if math.isfinite(v) else t for v, t in zip(x, self._trim_x)]
        air = self._air_velocity(x, airspeed, accel)
        # with air data the pitot's speed is in ``air``; without a wind estimate the wind is
        # then calm (only its vertical rate is used), not the pitot-only along-body part
        wind = self._wind(x, wind_body, None if air is not None else airspeed)
        lon_theta, lat_theta, e_h_integrated, turn = self._mpc_states(x, ref, wind, air)
        lon = self.lon.solve(lon_theta, turn)
        lat = self.lat.solve(lat_theta)
        self._integrate(lon_theta, lat_theta, e_h_integrated)
        c = self.counters
        c["steps"] += 1
        c["fallbacks"] += (lon[1] < 0) + (lat[1] < 0)
        c["infeasible"] += lon[2] + lat[2]
        c["clipped"] += lon[4] + lat[4]
        c["slack"] += (lon[3] > 1e-6) + (lat[3] > 1e-6)
        return lon_theta, lat_theta, lon, lat

    def _wind(self, x: list[float], wind_body: list[float] | None, airspeed) -> list[float]:
        """The body-axis wind the MPCs use, m/s: the estimate when given and ``use_wind``;
        otherwise, with a measured ``airspeed``, only its along-body part u - V cos(alpha_trim)
        (what a pitot tells without a wind estimate); otherwise calm."""
        if wind_body is not None and self.config.use_wind:
            if _all_finite(wind_body):
                return wind_body
            return [v if math.isfinite(v) else 0.0 for v in wind_body]
        wind = [0.0, 0.0, 0.0]
        if airspeed is not None and math.isfinite(airspeed) and airspeed > 1.0:
            wind[0] = x[0] - airspeed * self._cos_alpha_trim
        return wind

    def _air_velocity(self, x: list[float], airspeed, accel) -> list[float] | None:
        """The air data's [du_a, dv_a, dw_a] (``AirData.velocity``, the inputs being flown
        as the accelerometer saw them), or None: not measured, switched off, or ``use_wind``
        off (the MPC then knows no wind at all)."""
        cfg = self.config
        if accel is None or airspeed is None or not (cfg.air_data and cfg.use_wind):
            return None
        return self._air.velocity(float(airspeed), accel, x, self.lon._last + self.lat._last)

    def _mpc_states(self, x: list[float], ref: Setpoint, wind: list[float],
                    air: list[float] | None = None
                    ) -> tuple[list[float], list[float], float, list[float] | None]:
        """The parameters theta = [x; d] of the longitudinal and lateral MPCs (module
        docstring), as float lists; ``x`` the model state (absolute, in ``STATE_NAMES``
        order), ``wind`` body axes; ``air`` the air data's velocity deviations (None: ground
        velocity minus ``wind``). Third: the altitude error xi_h integrates (:meth:`_integrate`;
        inf while the reference yields to the airspeed). Fourth: the input trim [d delta_e,
        d delta_t] of the steady turn at the bank reference (``companion.flight.steady_turn``),
        whose w_a and q the longitudinal states are deviations from and whose climb rate
        the wings-level e_h row misses is in s (None: wings-level trim, ``turn_trim`` off).
        No side effects."""
        u, w, q, theta, h, v, p, r, phi, _ = x
        t_u, t_w, t_q, t_theta, t_v, t_p, t_r, t_phi, t_airspeed = self._trim_lists
        if air is None:
            u_a, v_a, w_a = (u - t_u) - wind[0], (v - t_v) - wind[1], (w - t_w) - wind[2]
        else:
            u_a, v_a, w_a = air
        # the airspeed setpoint as a u_a setpoint at the present alpha (trim is in still air)
        ua, wa = t_u + u_a, t_w + w_a
        cos_alpha = ua / math.hypot(ua, wa) if ua > 1.0 else self._cos_alpha_trim
        v_ref = _finite(ref.airspeed, t_airspeed)
        r_u = min(max(v_ref * cos_alpha - t_u, self._r_u_lo), self._r_u_hi)
        airspeed = math.hypot(ua, t_v + v_a, wa)
        # the altitude error clamped before the energy term, so that beyond the band the
        # airspeed wins however far the air mass has carried the aircraft
        e_h = _clamp(h - _finite(ref.altitude, h), self._e_h_max)
        yielded = self._energy_exchange(airspeed, v_ref)
        # what xi_h integrates: the altitude error, none (inf) while the reference yields (the
        # altitude is given up on purpose then; integrating it would fight the exchange)
        e_h_integrated = e_h if yielded == 0.0 else math.inf
        e_h = _clamp(e_h + yielded, self._e_h_max)
        s = self._wind_climb_rate(x, wind) - _finite(ref.climb_rate, 0.0)
        phi_r = self.bank_reference(x, ref, airspeed)
        dq, turn = q - t_q, None
        if self._turn is not None:          # deviations from the steady turn at phi_ref
            o_w, o_q, o_s, d_e, d_t = self._turn.offsets(phi_r, airspeed)
            w_a, dq, s, turn = w_a - o_w, dq - o_q, s + o_s, [d_e, d_t]
        xi = self._xi
        lon = [u_a, w_a, dq, theta - t_theta, e_h, xi[0], xi[1], _clamp(s, self._s_max), r_u]
        lat = [v_a, p - t_p, r - t_r, phi - t_phi, xi[2], phi_r]
        return lon, lat, e_h_integrated, turn

    def _energy_exchange(self, airspeed: float, v_ref: float) -> float:
        """The altitude (m) the altitude reference yields to the airspeed's energy beyond the
        band ``v_ref`` +- ``energy_band`` (m/s): (V^2 - V_b^2) / 2g with V_b the band's edge,
        negative above it (the reference rises: the law pitches up and climbs rather than
        overspeed), positive below it (the reference sinks: no stall for altitude).

        Added to e_h = h - h_ref. Why: in a rising (sinking) air mass stronger than the idle
        (full-throttle) climb rate the aircraft cannot hold both altitude and airspeed, and the
        law's short horizon, whose DARE tail assumes an unsaturated throttle, kept the altitude
        and let the airspeed run to 35-40 m/s (``missions/windy.toml``). Inside the band it is 0:
        the setpoints as guidance gave them."""
        below, above = self.config.energy_band
        hi, lo = v_ref + above, v_ref - below
        if airspeed > hi:
            return -(airspeed * airspeed - hi * hi) / (2.0 * GRAVITY)
        if airspeed < lo:
            return (lo * lo - airspeed * airspeed) / (2.0 * GRAVITY)
        return 0.0

    def _wind_climb_rate(self, x, wind) -> float:
        """The wind's part of the ground climb rate, m/s: the G_a row of h (= sin(theta) wind_u
        - cos(theta) wind_w at trim) evaluated at the present attitude, -wind_down, so a
        horizontal wind adds nothing in a bank either."""
        phi, theta = x[8], x[3]          # STATE_NAMES order
        ct = math.cos(theta)
        return -(-math.sin(theta) * wind[0] + math.sin(phi) * ct * wind[1]
                 + math.cos(phi) * ct * wind[2])

    def _integrate(self, lon_theta: list[float], lat_theta: list[float],
                   e_h: float) -> None:
        """Integrators of the tracking errors (u_a - r_u, ``e_h`` as :meth:`_mpc_states` gave
        it, phi - phi_ref); conditional (only small errors integrate) and clamped to the
        explicit box (anti-windup)."""
        dt = self.dt
        out = []
        for xi, e, within, hi in zip(self._xi, (lon_theta[0] - lon_theta[8], e_h,
                                                lat_theta[3] - lat_theta[5]),
                                     self.config.integrate_within, self._xi_hi):
            out.append(min(max(xi + dt * (e if abs(e) < within else 0.0), -hi), hi))
        self._xi = out

    def to_contract(self, inputs: dict[str, float]) -> np.ndarray:
        """Model inputs (rad, throttle) -> normalised contract controls (4,), clipped."""
        return np.array(self._contract(*(inputs[n] for n in CONTRACT_ORDER)))

    def _contract(self, delta_a: float, delta_e: float, delta_r: float,
                  delta_t: float) -> list[float]:
        """:meth:`to_contract` of the four inputs (``CONTRACT_ORDER``), as a float list."""
        dmax = self.config.deflection_max
        a, e, r = delta_a / dmax, delta_e / dmax, delta_r / dmax
        if not math.isfinite(a + e + r + delta_t):    # NaN or infinite somewhere: 0 there
            a, e, r, delta_t = (c if math.isfinite(c) else 0.0 for c in (a, e, r, delta_t))
        return [min(max(a, -1.0), 1.0), min(max(e, -1.0), 1.0), min(max(r, -1.0), 1.0),
                min(max(delta_t, 0.0), 1.0)]


def _record(name: str, theta: list[float], u: list[float], region: int, infeasible: bool,
            slack: float, clipped: bool, solve_time_s: float) -> dict:
    """One axis's ``/mpc/output`` diagnostics record (``clipped``: the safety clip to the input
    limits changed the law's input)."""
    return {"controller": name, "x": theta, "u": u, "region": region,
            "source": "online" if region < 0 else "explicit", "infeasible": infeasible,
            "slack": slack, "clipped": clipped, "solve_time_s": solve_time_s}


def _all_finite(values: list[float]) -> bool:
    """True when every entry is finite: their sum is (a sum of finite floats is finite unless
    it overflows), or else each one is."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _clamp(value: float, limit: float) -> float:
    """``value`` clipped to [-limit, limit]."""
    return -limit if value < -limit else limit if value > limit else value


def _finite(value, default: float) -> float:
    v = float(value) if value is not None else default
    return v if math.isfinite(v) else default
