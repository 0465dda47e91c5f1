"""Attitude: the body-to-NED rotation matrix of a unit quaternion, shared by both sides' edges.

The bridge's magnetometer rotates the Earth field into body axes with it
(``sim_bridge.sensors.Magnetometer``) and the companion's log readers rotate the logged truth
with it (``companion.metrics``); neither side imports the other.
Quaternion ``q = (w, x, y, z)``, scalar first, as MAVLink's ``HIL_STATE_QUATERNION`` carries it.
"""
from __future__ import annotations

import numpy as np

__all__ = ["quat_to_dcm"]


def quat_to_dcm(q) -> np.ndarray:
    """Rotation matrix body -> NED of the unit quaternion ``q = (w, x, y, z)`` (a vector in body
    axes times it is the vector in NED). With four arrays of n (``q`` of shape (4, n)) the n
    matrices as one (3, 3, n) array."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
