"""Autopilot configurations the tests share (not a test module)."""
from __future__ import annotations

from dataclasses import replace

from companion.flight.autopilot import AutopilotConfig


def scaled_box(box: tuple, factor: float) -> tuple:
    """A parameter box (half-widths or (lo, hi) pairs) times ``factor``."""
    return tuple(tuple(factor * v for v in b) if isinstance(b, tuple) else factor * b
                 for b in box)


def small_config(**changes) -> AutopilotConfig:
    """A configuration that builds in well under a second: one step, boxes a tenth wide, 10
    coverage samples; ``changes`` replace fields of it."""
    base = AutopilotConfig()
    return replace(base, lon_N=1, lat_N=1, coverage_samples=10,
                   lon_box=scaled_box(base.lon_box, 0.1), lat_box=scaled_box(base.lat_box, 0.1),
                   **changes)
