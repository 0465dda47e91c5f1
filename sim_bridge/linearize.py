"""Linearise the JSBSim Aerosonde about a trim, with wind as a disturbance input.

The thesis's model form (eq. 3.1, here continuous and discrete):

    dx/dt = A x + B u + G w          x[k+1] = Ad x[k] + Bd u[k] + Gd w[k]

with deviations from the trim of

    x = (u, w, q, theta, h, v, p, r, phi, psi)   body velocities relative to the ground (m/s),
                                                 body rates (rad/s), Euler angles (rad), altitude (m)
    u = (delta_e, delta_a, delta_r, delta_t)     surface deflections (rad, JSBSim/contract sense),
                                                 throttle (0..1)
    w = (wind_u, wind_v, wind_w)                 wind in body axes, the velocity the air moves
                                                 with (m/s)

The aircraft sees the air-relative velocity (u - wind_u, v - wind_v, w - wind_w). A, B, G are
central finite differences of f(x, u, w): the body accelerations come from JSBSim at a frozen
state with the propeller settled (so the thrust is quasi-steady and the alpha-dot terms are
solved consistently), the Euler-angle and altitude rates from the rigid-body kinematics.
Ad, Bd, Gd are the zero-order-hold discretisation (inputs and wind held over a step dt).
The file's ``meta.climb_performance`` records the steady climb rates at idle and full throttle
over airspeed (``sim_bridge.trim.climb_performance``): guidance's climb and sink limits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.fdm import DEFLECTION_MAX_RAD, AerosondeFDM, AirState, aircraft_hash, body_to_ned
from sim_bridge.trim import TrimPoint, air_velocity_body, climb_performance, evaluate, trim

STATES = ("u", "w", "q", "theta", "h", "v", "p", "r", "phi", "psi")
INPUTS = ("delta_e", "delta_a", "delta_r", "delta_t")
DISTURBANCES = ("wind_u", "wind_v", "wind_w")
LONGITUDINAL = ("u", "w", "q", "theta")
LATERAL = ("v", "p", "r", "phi")
STATE_UNITS = ("m/s", "m/s", "rad/s", "rad", "m", "m/s", "rad/s", "rad/s", "rad", "rad")
INPUT_UNITS = ("rad", "rad", "rad", "1")
#: central-difference half steps per state, input and disturbance (SI units, rad)
STATE_STEPS = np.array([0.01, 0.01, 1e-3, 1e-3, 1.0, 0.01, 1e-3, 1e-3, 1e-3, 1e-3])
INPUT_STEPS = np.array([1e-3, 1e-3, 1e-3, 1e-3])
WIND_STEPS = np.array([0.01, 0.01, 0.01])

_I = {name: i for i, name in enumerate(STATES)}


def controls_from_inputs(inputs: np.ndarray) -> np.ndarray:
    """(delta_e, delta_a, delta_r, delta_t) in rad, rad, rad, 0..1 -> contract controls
    [aileron, elevator, rudder, throttle] normalised."""
    de, da, dr, dt = inputs
    return np.array([da / DEFLECTION_MAX_RAD, de / DEFLECTION_MAX_RAD, dr / DEFLECTION_MAX_RAD, dt])


def inputs_from_controls(controls: np.ndarray) -> np.ndarray:
    """Inverse of ``controls_from_inputs``."""
    ail, elev, rud, thr = controls
    return np.array([elev * DEFLECTION_MAX_RAD, ail * DEFLECTION_MAX_RAD, rud * DEFLECTION_MAX_RAD, thr])


def operating_point(tp: TrimPoint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0, u0, w0) of a trim in the linear model's variables."""
    r_bn = body_to_ned(tp.phi, tp.theta, tp.heading)
    wind_body = r_bn.T @ tp.wind_ned
    vel = air_velocity_body(tp.airspeed, tp.alpha, tp.beta) + wind_body
    x0 = np.array([vel[0], vel[2], 0.0, tp.theta, tp.altitude, vel[1], 0.0, 0.0, tp.phi,
                   tp.heading])
    return x0, inputs_from_controls(tp.controls), wind_body


def kinematics(x: np.ndarray) -> tuple[float, float, float, float]:
    """(phi_dot, theta_dot, psi_dot, h_dot) of the 3-2-1 Euler angles and the altitude."""
    u, w, q, theta, _, v, p, r, phi, _ = x
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    phi_dot = p + (q * sf + r * cf) * st / ct
    theta_dot = q * cf - r * sf
    psi_dot = (q * sf + r * cf) / ct
    h_dot = u * st - v * sf * ct - w * cf * ct
    return phi_dot, theta_dot, psi_dot, h_dot


def dynamics(fdm: AerosondeFDM, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """dx/dt = f(x, u, w) in the linear model's variables (absolute values, not deviations)."""
    phi, theta, psi = x[_I["phi"]], x[_I["theta"]], x[_I["psi"]]
    vel_ground = np.array([x[_I["u"]], x[_I["v"]], x[_I["w"]]])
    wind_body = np.asarray(w, dtype=float)
    state = AirState(lat_rad=0.0, lon_rad=0.0, alt_m=x[_I["h"]],
                     euler=np.array([phi, theta, psi]), vel_air_body=vel_ground - wind_body,
                     omega_body=np.array([x[_I["p"]], x[_I["q"]], x[_I["r"]]]))
    wind_ned = body_to_ned(phi, theta, psi) @ wind_body
    acc = evaluate(fdm, state, controls_from_inputs(u), wind_ned)
    phi_dot, theta_dot, psi_dot, h_dot = kinematics(x)
    return np.array([acc[0], acc[2], acc[4], theta_dot, h_dot, acc[1], acc[3], acc[5],
                     phi_dot, psi_dot])


def _central(fun, z0: np.ndarray, steps: np.ndarray) -> np.ndarray:
    cols = []
    for i, h in enumerate(steps):
        dz = np.zeros_like(z0)
        dz[i] = h
        cols.append((fun(z0 + dz) - fun(z0 - dz)) / (2 * h))
    return np.column_stack(cols)


def jacobians(fdm: AerosondeFDM, tp: TrimPoint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, G) by central differences of ``dynamics`` about the trim ``tp``."""
    x0, u0, w0 = operating_point(tp)
    A = _central(lambda x: dynamics(fdm, x, u0, w0), x0, STATE_STEPS)
    B = _central(lambda u: dynamics(fdm, x0, u, w0), u0, INPUT_STEPS)
    G = _central(lambda w: dynamics(fdm, x0, u0, w), w0, WIND_STEPS)
    return A, B, G


def discretise(A: np.ndarray, B: np.ndarray, G: np.ndarray, dt: float):
    """Zero-order-hold (Ad, Bd, Gd) at step dt (s): expm of the augmented [[A, B G], [0, 0]] dt."""
    from scipy.linalg import expm

    n, m, q = A.shape[0], B.shape[1], G.shape[1]
    M = np.zeros((n + m + q, n + m + q))
    M[:n, :n], M[:n, n:n + m], M[:n, n + m:] = A, B, G
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:n + m], E[:n, n + m:]


def linear_model(tp: TrimPoint, dt: float = 0.05, fdm: AerosondeFDM | None = None,
                 fdm_dt: float = 1 / 120):
    """The ``contract.linear_model.LinearModel`` about ``tp``, discretised at ``dt`` (s).
    Outputs are the full state (C = I, D = 0)."""
    from contract.linear_model import LinearModel

    fdm = fdm or AerosondeFDM(dt=fdm_dt)
    A, B, G = jacobians(fdm, tp)
    Ad, Bd, Gd = discretise(A, B, G, dt)
    x0, u0, w0 = operating_point(tp)
    trim_values = {**dict(zip(STATES, x0.tolist())), **dict(zip(INPUTS, u0.tolist())),
                   **dict(zip(DISTURBANCES, w0.tolist())),
                   "airspeed": tp.airspeed, "altitude": tp.altitude, "alpha": tp.alpha,
                   "beta": tp.beta, "rpm": tp.rpm, "heading": tp.heading,
                   "wind_north": float(tp.wind_ned[0]), "wind_east": float(tp.wind_ned[1]),
                   "wind_down": float(tp.wind_ned[2]), "trim_residual": tp.residual}
    meta = {
        "aircraft": "Aerosonde (AeroSim coefficients), JSBSim",
        "state_units": dict(zip(STATES, STATE_UNITS)),
        "input_units": dict(zip(INPUTS, INPUT_UNITS)),
        "disturbance_units": {name: "m/s" for name in DISTURBANCES},
        "input_to_contract": {"delta_e": f"controls[1] = delta_e / {DEFLECTION_MAX_RAD!r}",
                              "delta_a": f"controls[0] = delta_a / {DEFLECTION_MAX_RAD!r}",
                              "delta_r": f"controls[2] = delta_r / {DEFLECTION_MAX_RAD!r}",
                              "delta_t": "controls[3] = delta_t"},
        "deflection_max_rad": DEFLECTION_MAX_RAD,
        "notes": "u, v, w relative to the ground in body axes; airspeed components are "
                 "u - wind_u, v - wind_v, w - wind_w; wind is the velocity the air moves with.",
        "fdm_dt": fdm.dt,
        "modes": [m.to_dict() for m in modes(A)],
        "climb_performance": climb_performance(tp.altitude, fdm),
    }
    return LinearModel(states=list(STATES), inputs=list(INPUTS), disturbances=list(DISTURBANCES),
                       outputs=list(STATES), A=A, B=B, G=G, C=np.eye(len(STATES)),
                       D=np.zeros((len(STATES), len(INPUTS))), dt=float(dt), Ad=Ad, Bd=Bd, Gd=Gd,
                       trim=trim_values, aircraft_hash=aircraft_hash(), meta=meta)


@dataclass
class Mode:
    """One dynamic mode: eigenvalue (1/s), damping ratio, natural frequency (rad/s)."""
    name: str
    eigenvalue: complex

    @property
    def natural_frequency(self) -> float:
        return abs(self.eigenvalue)

    @property
    def damping(self) -> float:
        wn = abs(self.eigenvalue)
        return -self.eigenvalue.real / wn if wn > 0 else 1.0

    @property
    def stable(self) -> bool:
        return self.eigenvalue.real < 0

    def to_dict(self) -> dict:
        return {"name": self.name, "real": self.eigenvalue.real, "imag": self.eigenvalue.imag,
                "damping": self.damping, "natural_frequency": self.natural_frequency}


def _block(A: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    idx = [_I[n] for n in names]
    return A[np.ix_(idx, idx)]


def _upper(eigs: np.ndarray) -> list[complex]:
    """One eigenvalue of each conjugate pair (imag >= 0) and every real one."""
    return [complex(e) for e in eigs if e.imag >= -1e-12]


def modes(A: np.ndarray) -> list[Mode]:
    """The classical modes from the decoupled longitudinal (u, w, q, theta) and lateral
    (v, p, r, phi) blocks of A: the faster longitudinal pair is the short period, the slower
    the phugoid; the lateral oscillatory pair is the Dutch roll, the fast real root the roll
    subsidence and the slow real root the spiral. Raises ValueError if the roots do not
    have that shape."""
    lon = sorted(_upper(np.linalg.eigvals(_block(A, LONGITUDINAL))), key=abs)
    lat = _upper(np.linalg.eigvals(_block(A, LATERAL)))
    oscillatory = [e for e in lat if abs(e.imag) > 1e-9]
    real = sorted((e for e in lat if abs(e.imag) <= 1e-9), key=abs)
    if len(lon) != 2 or len(oscillatory) != 1 or len(real) != 2:
        raise ValueError(f"unexpected root structure: longitudinal {lon}, lateral {lat}")
    return [Mode("short period", lon[1]), Mode("phugoid", lon[0]),
            Mode("roll", real[1]), Mode("Dutch roll", oscillatory[0]), Mode("spiral", real[0])]


def format_modes(mode_list: list[Mode]) -> str:
    """A table of the modes: eigenvalue, damping, natural frequency, time constant or period."""
    rows = [f"{'mode':<13} {'eigenvalue (1/s)':>22} {'damping':>8} {'wn (rad/s)':>11} "
            f"{'tau or T (s)':>13} stable"]
    for m in mode_list:
        e = m.eigenvalue
        eig = f"{e.real:+.4f} {'+' if e.imag >= 0 else '-'} {abs(e.imag):.4f}j"
        extra = 2 * math.pi / e.imag if abs(e.imag) > 1e-9 else (-1 / e.real if e.real else math.inf)
        rows.append(f"{m.name:<13} {eig:>22} {m.damping:>8.3f} {m.natural_frequency:>11.4f} "
                    f"{extra:>13.2f} {'yes' if m.stable else 'NO'}")
    return "\n".join(rows)


def linearize(airspeed: float = 23.0, altitude: float = 1000.0, wind_ned=(0.0, 0.0, 0.0),
              heading_rad: float = 0.0, dt: float = 0.05, fdm_dt: float = 1 / 120):
    """Trim at (airspeed m/s, altitude m, wind, heading) and linearise: (TrimPoint, LinearModel)."""
    fdm = AerosondeFDM(dt=fdm_dt)
    tp = trim(airspeed, altitude, wind_ned, heading_rad, fdm=fdm)
    if not tp.converged:
        raise RuntimeError(f"trim did not converge (residual {tp.residual:.3g})")
    return tp, linear_model(tp, dt=dt, fdm=fdm)
