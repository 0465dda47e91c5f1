"""MAVLink wire conventions shared by the bridge and the companion.

All traffic is MAVLink 2 (``MAVLINK20=1``) over UDP on loopback by default.

Identities (system id 1 is the one vehicle):

=====================  =======  ===================================================
who                    compid   sends
=====================  =======  ===================================================
companion (autopilot)  1        HEARTBEAT, HIL_ACTUATOR_CONTROLS, GCS telemetry
bridge sensors         200      HEARTBEAT, HIL_SENSOR, HIL_GPS, ATTITUDE,
                                GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS
bridge truth           201      HIL_STATE_QUATERNION, WIND_COV (true total wind,
                                NED), DEBUG_VECT "WIND_MEAN" (true mean wind:
                                no turbulence; docs/bridge.md).
                                Truth is for evaluation and logs only; the
                                companion must never use it for control or estimation.
=====================  =======  ===================================================

Actuators: HIL_ACTUATOR_CONTROLS.controls, normalised deflections in the aircraft model's
own sign convention (the thesis's table 9.2 and JSBSim's):

- ``controls[0]`` aileron  delta_a / delta_a_max in [-1, 1]; + rolls right
- ``controls[1]`` elevator delta_e / delta_e_max in [-1, 1]; + is trailing edge down (nose down)
- ``controls[2]`` rudder   delta_r / delta_r_max in [-1, 1]; + is trailing edge left (nose left)
- ``controls[3]`` throttle in [0, 1]
- the other 12 channels are ignored.

Lockstep: the bridge stamps every HIL_SENSOR with the simulation time ``time_usec``; the
companion answers each frame with exactly one HIL_ACTUATOR_CONTROLS whose ``time_usec`` echoes
it and whose ``flags`` has ``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` set. The bridge advances the
next physics frame only when that answer has arrived (or the lockstep timeout expires).
``mode`` carries ``MAV_MODE_FLAG_SAFETY_ARMED`` when the companion is armed.
All messages of one frame travel in one UDP datagram with the frame's HIL_SENSOR last; after a
timeout the bridge re-sends that HIL_SENSOR alone (same bytes), and the companion answers it
again. Details: ``docs/bridge.md``.
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("MAVLINK20", "1")

# A frame whose CRC fails is malformed in every process that imports this module (the bridge,
# the companion, ``mpflight fly``, the harness, ``mpflight.gcs_client``), on every decoding path:
# pymavlink's MAV_IGNORE_CRC switch (read when a dialect is imported, meant for reading damaged
# captures) would let corrupted commands fly (docs/bridge.md, "Bad CRCs"). Removed from the
# environment before pymavlink is imported here (and so from the children's), and switched off
# in any dialect a caller imported before this module.
os.environ.pop("MAV_IGNORE_CRC", None)
for _dialect in [m for n, m in list(sys.modules.items()) if n.startswith("pymavlink.dialects.")]:
    if hasattr(_dialect, "MAVLINK_IGNORE_CRC"):
        _dialect.MAVLINK_IGNORE_CRC = 0

SYSTEM_ID = 1
COMP_AUTOPILOT = 1
COMP_SENSORS = 200
COMP_TRUTH = 201
#: DEBUG_VECT ``name`` of the truth's mean wind (component 201; docs/bridge.md)
WIND_MEAN_NAME = "WIND_MEAN"

CH_AILERON = 0
CH_ELEVATOR = 1
CH_RUDDER = 2
CH_THROTTLE = 3

LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP

#: default loopback ports: bridge <-> companion, companion -> GCS (as PX4 / ArduPilot SITL)
DEFAULT_BRIDGE_PORT = 14560
DEFAULT_COMPANION_PORT = 14561
DEFAULT_GCS_PORT = 14550
LOOPBACK = "127.0.0.1"


def parse_address(text: str) -> tuple[str, int]:
    """``"host:port"`` or ``"port"`` -> (host, port); host defaults to loopback (both sides'
    command lines). Raises ValueError naming the text."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"bad address {text!r}: expected HOST:PORT") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"bad address {text!r}: port out of range")
    return (host or LOOPBACK, number)
