"""The companion's lost-GCS detector (issue 8): silence of the ground station in simulation time.

ArduPlane's GCS failsafe in this vehicle's terms: ``FS_GCS_TIMEOUT`` seconds of *simulation* time
without a GCS HEARTBEAT (a signed one when signing is on: ``companion.link.gcs``) make the GCS
lost; the first HEARTBEAT after that regains it. Nothing is lost before a GCS was first seen
(a vehicle flying a mission nobody watches is not in failsafe). What the vehicle does on the
transition (``FS_GCS_ACTION``: 0 continue, 1 RTL) is the core's business; this module only
decides when. Deterministic: it reads only the times it is given.
"""
from __future__ import annotations

from dataclasses import dataclass

#: ``FS_GCS_ACTION`` values
CONTINUE, RTL = 0, 1
LOST, REGAINED = "lost", "regained"


@dataclass
class GcsLossDetector:
    """``update(now_us, last_heartbeat_us, timeout_s)`` -> ``"lost"``, ``"regained"`` or None on
    the transitions; ``lost`` is the present state, ``losses`` counts the transitions to lost."""
    lost: bool = False
    losses: int = 0

    def update(self, now_us: int, last_heartbeat_us: int | None, timeout_s: float) -> str | None:
        if last_heartbeat_us is None:
            return None
        silent = now_us - last_heartbeat_us > timeout_s * 1e6
        if silent == self.lost:
            return None
        self.lost = silent
        self.losses += int(silent)
        return LOST if silent else REGAINED
