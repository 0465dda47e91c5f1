"""Flat-earth local frame about home: latitude/longitude <-> north/east metres (NED).

The approximation (a local tangent plane on the WGS-84 ellipsoid, linearised at home):

    north = (lat - lat0) * (R_N + h0),   east = (lon - lon0) * (R_E + h0) * cos(lat0)

with R_N = a (1 - e^2) / (1 - e^2 sin^2 lat0)^1.5 the meridian radius of curvature and
R_E = a / sqrt(1 - e^2 sin^2 lat0) the prime-vertical one, both at home, and h0 home's altitude.
Angles in radians inside, degrees at this module's edges (``*_deg`` arguments).

Error: the dominant neglected terms are the convergence of meridians (an east error of about
north * east * tan(lat0) / R) and the earth's curvature (a horizontal error of order d^3 / R^2).
At 52 deg N and 3 km north and 3 km east the east error is about 1.8 m; within 1 km of home it is
under 0.2 m (``tests/test_geo.py`` measures this against pymap3d's exact geodetic transform).
The flight stack plans and guides in this frame; missions of a few km are the intended use.
Altitudes are not transformed: down = -(altitude AMSL - home's altitude AMSL).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

WGS84_A = 6378137.0  # m, semi-major axis
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class LocalFrame:
    """North/east metres about a home point (``lat0_deg``, ``lon0_deg``, ``alt0`` m AMSL)."""
    lat0_deg: float
    lon0_deg: float
    alt0: float = 0.0

    @cached_property
    def _radii(self) -> tuple[float, float]:
        """(R_N + h0, (R_E + h0) cos(lat0)), m: computed once per frame."""
        s = math.sin(math.radians(self.lat0_deg))
        w = 1.0 - WGS84_E2 * s * s
        r_n = WGS84_A * (1.0 - WGS84_E2) / w**1.5 + self.alt0
        r_e = (WGS84_A / math.sqrt(w) + self.alt0) * math.cos(math.radians(self.lat0_deg))
        return r_n, r_e

    def to_ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) in metres of a point given in degrees."""
        r_n, r_e = self._radii
        dlon = (lon_deg - self.lon0_deg + 180.0) % 360.0 - 180.0
        return math.radians(lat_deg - self.lat0_deg) * r_n, math.radians(dlon) * r_e

    def to_latlon(self, north: float, east: float) -> tuple[float, float]:
        """(lat, lon) in degrees of a point ``north``, ``east`` metres from home."""
        r_n, r_e = self._radii
        lon = self.lon0_deg + math.degrees(east / r_e)
        return self.lat0_deg + math.degrees(north / r_n), (lon + 180.0) % 360.0 - 180.0
