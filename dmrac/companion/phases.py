"""The flight session's phases (its state machine's states), shared by the session and the
record so that each can name them without importing the other."""

from __future__ import annotations

import enum


class Phase(enum.IntEnum):
    HEALTH = 1
    STREAM = 2
    ARM = 3
    OFFBOARD = 4
    CLIMB = 5
    FLY = 6
    LAND = 7
    DISARM = 8
    DONE = 9
    TAKEN_OVER = 10  # the autopilot left OFFBOARD on its own: watch only
    FAULT = 11  # the control step failed: stream stopped, watch only
    STOPPED = 12  # signal: HOLD/LAND requested, stream stopped
    ABORTED = 13  # the flight did not happen as commanded (disarmed, on the ground): watch
    TAKEOFF = 14  # the autopilot's own take-off (ArduPilot), the companion waits


#: phases in which the companion commands the vehicle (its setpoints fly it)
COMMANDING = (Phase.TAKEOFF, Phase.CLIMB, Phase.FLY, Phase.LAND, Phase.DISARM)
#: phases in which a vehicle off the ground must stay armed (a disarm there is a failure)
AIRBORNE_PHASES = (Phase.TAKEOFF, Phase.CLIMB, Phase.FLY, Phase.LAND)
