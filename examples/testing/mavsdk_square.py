"""A user's MAVSDK mission: take off, fly a square in offboard, land and disarm.

It knows nothing of dmrac; it flies whatever PX4 is at the URL:

    python mavsdk_square.py udpin://0.0.0.0:14540      # PX4 SITL, or `dmrac sitl`

``test_mavsdk_square.py`` flies it against the dmrac plant with the ``dmrac_sitl`` fixture.
"""

from __future__ import annotations

import asyncio
import math
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

ALTITUDE_M = 3.0
SIDE_M = 4.0
REACHED_M = 0.3  # a corner counts as reached within this distance


def square_corners(side_m: float = SIDE_M, altitude_m: float = ALTITUDE_M, origin=(0, 0, 0)):
    """The square's corners (north, east, down) in metres in the local frame, from the
    take-off point ``origin`` (the local frame's z at rest is not 0 on PX4)."""
    n0, e0, d0 = origin
    d = d0 - altitude_m
    corners = [(side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
    return [(n0 + n, e0 + e, d) for n, e in corners]


async def _first(gen, condition, timeout_s: float):
    """The first value of telemetry stream ``gen`` that satisfies ``condition``."""

    async def scan():
        async for value in gen:
            if condition(value):
                return value

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()


async def fly_square(url: str, side_m: float = SIDE_M, altitude_m: float = ALTITUDE_M):
    """Fly the square; returns the take-off point (north, east, down) in the local frame."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=20.0)
        if system is None:
            raise RuntimeError(f"no autopilot at {url}")
        telemetry = TelemetryAsync(system)
        action, offboard = ActionAsync(system), OffboardAsync(system)

        await _first(telemetry.subscribe_health(), lambda h: h.is_armable, 30.0)
        rest = await _first(telemetry.subscribe_position_velocity_ned(), lambda pv: True, 5.0)
        origin = (rest.position.north_m, rest.position.east_m, rest.position.down_m)
        await action.set_takeoff_altitude(altitude_m)
        await action.arm()
        await action.takeoff()
        await _first(
            telemetry.subscribe_position_velocity_ned(),
            lambda pv: origin[2] - pv.position.down_m > altitude_m - REACHED_M,
            30.0,
        )

        yaw_deg = 0.0
        here = await _first(telemetry.subscribe_position_velocity_ned(), lambda pv: True, 5.0)
        hold = PositionNedYaw(here.position.north_m, here.position.east_m, here.position.down_m, 0)
        await offboard.set_position_ned(hold)
        await offboard.start()  # one fresh setpoint is all PX4 needs: set, then start
        for north, east, down in square_corners(side_m, altitude_m, origin):
            await offboard.set_position_ned(PositionNedYaw(north, east, down, yaw_deg))
            await _first(
                telemetry.subscribe_position_velocity_ned(),
                lambda pv, c=(north, east, down): (
                    math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m), c)
                    < REACHED_M
                ),
                30.0,
            )
        await offboard.stop()

        await action.land()
        await _first(telemetry.subscribe_armed(), lambda armed: not armed, 60.0)
        return origin


if __name__ == "__main__":
    asyncio.run(fly_square(sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540"))
