"""Meteorological wind <-> NED wind vectors.

Wind on the command line and in scenario files is meteorological: a speed in m/s and the
direction it blows FROM in degrees true (``"6@270"`` is a 6 m/s westerly). Inside the code a wind
is the NED velocity the air moves WITH (blowing towards): ``wind_from(10, 270)`` is (0, +10, 0).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


def wind_from(speed: float, from_deg: float) -> np.ndarray:
    """NED wind vector (m/s, blowing towards) for ``speed`` m/s blowing FROM ``from_deg`` true."""
    import numpy as np  # here, not at the top: CLI argument parsing must stay light

    if not (math.isfinite(speed) and math.isfinite(from_deg)):
        raise ValueError(f"wind speed and direction must be finite, got {speed}@{from_deg}")
    if speed < 0:
        raise ValueError(f"wind speed must be >= 0 m/s, got {speed}")
    towards = math.radians(from_deg) + math.pi
    north, east = speed * math.cos(towards), speed * math.sin(towards)
    # exact zeros for the cardinal directions, so 10@270 is (0, +10, 0) and not (1e-15, 10, 0)
    return np.array([round(north, 12) + 0.0, round(east, 12) + 0.0, 0.0])


def parse_speed_from(text: str) -> tuple[float, float]:
    """``"SPEED@FROM_DEG"`` -> (speed m/s, degrees true the wind comes from, in [0, 360)).

    Raises ValueError naming the text if it is not of that form or not a valid wind."""
    parts = str(text).strip().split("@")
    if len(parts) != 2:
        raise ValueError(f"wind {text!r}: expected SPEED@FROM_DEG, e.g. 6@270")
    try:
        speed, from_deg = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"wind {text!r}: SPEED and FROM_DEG must be numbers, e.g. 6@270") from None
    try:
        wind_from(speed, from_deg)          # the one check of a valid wind
    except ValueError as exc:
        raise ValueError(f"wind {text!r}: {exc}") from None
    return speed, from_deg % 360.0


def parse_wind(text: str) -> np.ndarray:
    """``"SPEED@FROM_DEG"`` (m/s, degrees true the wind comes from) -> NED wind vector, m/s.

    Raises ValueError naming the text if it is not of that form."""
    return wind_from(*parse_speed_from(text))
