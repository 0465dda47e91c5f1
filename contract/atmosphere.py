"""The International Standard Atmosphere (ICAO 1993), troposphere and lower stratosphere (valid
0 .. 20 km), shared by the bridge (its barometer and pitot) and the companion (its airspeed
envelope at altitude). SI units; altitudes geopotential, treated as geometric here."""
from __future__ import annotations

import math

__all__ = ["GAS_CONSTANT_AIR", "isa_temperature", "isa_pressure", "isa_density"]

#: specific gas constant of dry air, J/(kg K)
GAS_CONSTANT_AIR = 287.05287
_P0, _T0, _L, _G0 = 101325.0, 288.15, 0.0065, 9.80665
_H11 = 11000.0
_T11 = _T0 - _L * _H11
_P11 = _P0 * (_T11 / _T0) ** (_G0 / (GAS_CONSTANT_AIR * _L))


def isa_temperature(alt_m: float) -> float:
    """ISA temperature (K) at altitude ``alt_m``."""
    return _T0 - _L * alt_m if alt_m < _H11 else _T11


def isa_pressure(alt_m: float) -> float:
    """ISA static pressure (Pa) at altitude ``alt_m``: p0 (T/T0)^(g0/(R L)) below 11 km."""
    if alt_m < _H11:
        return _P0 * (isa_temperature(alt_m) / _T0) ** (_G0 / (GAS_CONSTANT_AIR * _L))
    return _P11 * math.exp(-_G0 * (alt_m - _H11) / (GAS_CONSTANT_AIR * _T11))


def isa_density(alt_m: float) -> float:
    """ISA density (kg/m^3) at altitude ``alt_m``: rho = p / (R T)."""
    return isa_pressure(alt_m) / (GAS_CONSTANT_AIR * isa_temperature(alt_m))
