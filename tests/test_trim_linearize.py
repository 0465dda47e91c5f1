"""Trim, hold, linearisation, modes, the shipped linear model and the step-response validation."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from contract.linear_model import SHIPPED_MODEL, LinearModel
from sim_bridge.fdm import AerosondeFDM, aircraft_hash
from sim_bridge.linearize import DISTURBANCES, INPUTS, STATES, discretise, linear_model, modes
from sim_bridge.trim import start_trimmed, trim
from sim_bridge.validation import thesis_steps
from contract.wind import parse_wind



@pytest.fixture(scope="module")
def tp():
    return trim(23.0, 1000.0)


@pytest.fixture(scope="module")
def model(tp):
    return linear_model(tp, dt=0.05)


def test_trim_converges_at_23ms_1000m(tp):
    assert tp.converged
    assert tp.residual < 1e-6
    assert tp.evaluations < 100
    assert tp.theta == tp.alpha and tp.phi == 0.0
    # a plausible cruise: angle of attack inside the AeroSim validity range, throttle not saturated
    assert -0.1 < tp.alpha < 0.3
    assert 0.05 < tp.controls[3] < 0.95
    assert np.all(np.abs(tp.controls[:3]) < 0.9)


def _hold(tp, seconds: float):
    fdm = AerosondeFDM()
    start_trimmed(fdm, tp, 0.0, 8.0)  # at the trim's latitude (trim() default)
    s0 = fdm.state()
    dalt, dspeed = 0.0, 0.0
    for _ in range(int(round(seconds / fdm.dt))):
        fdm.step()
        s = fdm.state()
        dalt = max(dalt, abs(s.alt_m - s0.alt_m))
        dspeed = max(dspeed, abs(s.airspeed - s0.airspeed))
    return s, dalt, dspeed


def test_trim_holds_altitude_and_airspeed_for_30s(tp):
    s, dalt, dspeed = _hold(tp, 30.0)
    print(f"held 30 s at trim inputs: max |dh| {dalt:.3f} m, max |dV| {dspeed:.4f} m/s")
    assert s.time_s == pytest.approx(30.0, abs=1e-6)
    assert dalt < 5.0
    assert dspeed < 0.5


def test_trim_in_steady_wind_holds(tp):
    wind = parse_wind("6@270")
    tpw = trim(23.0, 1000.0, wind_ned=wind, heading_rad=math.radians(45.0))
    assert tpw.converged
    # the air-relative trim hardly depends on a steady wind (Earth-rotation terms only)
    assert tpw.alpha == pytest.approx(tp.alpha, abs=2e-3)
    s, dalt, dspeed = _hold(tpw, 30.0)
    assert dalt < 5.0 and dspeed < 0.5
    np.testing.assert_allclose(s.wind_ned, wind, atol=1e-9)


def test_modes_classification(model):
    m = {mode.name: mode for mode in modes(model.A)}
    for name in ("short period", "phugoid", "roll", "Dutch roll"):
        assert m[name].stable, name
    # spiral: unstable or near-neutral (time to double or to halve longer than 10 s)
    assert m["spiral"].eigenvalue.real > -0.1
    assert abs(m["spiral"].eigenvalue.real) < 0.1
    assert m["short period"].eigenvalue.imag > 0 and m["phugoid"].eigenvalue.imag > 0
    assert m["short period"].natural_frequency > 5 * m["phugoid"].natural_frequency
    assert m["Dutch roll"].eigenvalue.imag > 0
    assert m["roll"].eigenvalue.imag == 0 and m["spiral"].eigenvalue.imag == 0
    assert abs(m["roll"].eigenvalue) > 5 * abs(m["Dutch roll"].eigenvalue.real)
    # the decoupled blocks describe the full matrix: each mode is an eigenvalue of A to 2%
    full = np.linalg.eigvals(model.A)
    for mode in m.values():
        assert np.min(np.abs(full - mode.eigenvalue)) < 0.02 * abs(mode.eigenvalue) + 2e-3


def test_model_structure_and_wind_disturbance(model, tp):
    assert model.states == list(STATES) and model.inputs == list(INPUTS)
    assert model.disturbances == list(DISTURBANCES)
    i = {n: k for k, n in enumerate(STATES)}
    # aerodynamic rows depend on air-relative velocity only: G = -A[:, (u, v, w)] there
    for row in ("u", "w", "q", "v", "p", "r"):
        np.testing.assert_allclose(model.G[i[row]], -model.A[i[row], [i["u"], i["v"], i["w"]]],
                                   atol=2e-3 * (1 + np.abs(model.A[i[row]]).max()))
    # kinematic rows: theta_dot = q, h_dot = -w + ... , no direct wind effect
    assert model.A[i["theta"], i["q"]] == pytest.approx(1.0, abs=1e-6)
    assert model.A[i["h"], i["theta"]] == pytest.approx(tp.airspeed, rel=1e-3)
    assert np.all(model.G[[i["theta"], i["h"], i["phi"], i["psi"]]] == 0)
    for name in (*STATES, *INPUTS, *DISTURBANCES):
        assert name in model.trim


def test_discretisation_matches_scipy(model):
    from scipy.signal import cont2discrete

    BG = np.hstack([model.B, model.G])
    Ad, BGd, *_ = cont2discrete((model.A, BG, model.C, np.zeros((len(STATES), BG.shape[1]))),
                                model.dt, method="zoh")
    np.testing.assert_allclose(model.Ad, Ad, atol=1e-10)
    np.testing.assert_allclose(np.hstack([model.Bd, model.Gd]), BGd, atol=1e-10)
    Ad2, _, _ = discretise(model.A, model.B, model.G, 2 * model.dt)
    np.testing.assert_allclose(Ad2, model.Ad @ model.Ad, atol=1e-10)


def test_shipped_model_is_current(model):
    """The shipped default model was made from the current aircraft files, and regenerating it
    gives the same matrices (so it cannot go stale silently)."""
    shipped = LinearModel.load(SHIPPED_MODEL)
    assert shipped.aircraft_hash == aircraft_hash()
    assert shipped.dt == 0.05
    for key in ("A", "B", "G", "Ad", "Bd", "Gd"):
        np.testing.assert_allclose(getattr(shipped, key), getattr(model, key), rtol=1e-6, atol=1e-8)


def test_step_responses_linear_vs_jsbsim(model, tp):
    """Thesis figures 10.5/10.6. Bounds (max error over 10 s relative to the JSBSim peak, on the
    longitudinal states the steps excite):
    - +1 deg elevator: a small perturbation, errors are second order: < 15% (measured 3-11%);
    - +7 m/s body-x wind: 30% of the airspeed, where qbar ~ V^2 departs 15% from its tangent
      and alpha nears the edge of the linear range: < 50% (measured 18-37%).
    The lateral states are only weakly excited (propeller torque) and are reported."""
    wind, elev = thesis_steps(model, tp, duration=10.0)
    for c in (wind, elev):
        print(c.table(STATES))
        assert c.time_s[-1] == pytest.approx(10.0, abs=1e-6)
    for name, rel in elev.relative_error().items():
        assert rel < 0.15, (name, rel)
    for name, rel in wind.relative_error().items():
        assert rel < 0.50, (name, rel)
    # the responses are real responses, not noise: the elevator dives the aircraft
    assert elev.jsbsim[-1, STATES.index("h")] < -1.0
    assert wind.peak()["u"] > 5.0


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mpflight", *args], capture_output=True,
                          text=True, timeout=120)


def test_cli_trim_and_linearize(tmp_path):
    r = _cli("trim", "--wind", "6@270")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "trim converged" in r.stdout and "(0.000, 6.000, 0.000)" in r.stdout
    out = tmp_path / "m.json"
    r = _cli("linearize", "--dt", "0.1", "-o", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("short period", "phugoid", "roll", "Dutch roll", "spiral"):
        assert name in r.stdout
    m = LinearModel.load(out)
    assert m.dt == 0.1 and m.aircraft_hash == aircraft_hash()
    r = _cli("trim", "--wind", "6@west")
    assert r.returncode == 2 and "6@west" in r.stdout


def test_unreachable_trim_reports_not_converged():
    """35 m/s needs more thrust than the motor gives at full throttle: the bounded solve ends at
    the throttle limit and says so, with every control inside its range."""
    tp35 = trim(35.0, 1000.0)
    assert not tp35.converged
    assert tp35.residual > 1e-3
    assert tp35.controls[3] == pytest.approx(1.0, abs=1e-4)  # trf stays strictly inside
    assert np.all(np.abs(tp35.controls[:3]) <= 1.0)
