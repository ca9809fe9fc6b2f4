"""An async MAVSDK test through the installed plugin, in real time, as a user writes one.

No async plugin is needed: the dmrac plugin runs ``async def`` tests that use its fixture
in an event loop of their own, while the plant runs in its thread.
"""

import pytest

from dmrac.testing import assert_landed_disarmed, assert_never_entered

TAKEOFF_ALT_M = 1.5


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.dmrac_sitl(scenario="calm")  # clock: real time, the default
async def test_mavsdk_takeoff_and_land_in_real_time(dmrac_sitl):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    assert dmrac_sitl.options.clock == "realtime"
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(dmrac_sitl.client_url)
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        async for health in telemetry.subscribe_health():  # PX4 arms a few seconds after boot
            if health.is_armable:
                break
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        assert dmrac_sitl.param("MIS_TAKEOFF_ALT") == TAKEOFF_ALT_M
        await action.arm()
        await action.takeoff()
        up = await dmrac_sitl.wait_until_async(
            lambda t: t.altitude_m > TAKEOFF_ALT_M - 0.2 and t.mode == "HOLD", 20.0
        )
        assert up.armed and not up.landed
        await action.land()
        await dmrac_sitl.wait_until_async(lambda t: not t.armed, 30.0, what="disarmed")
    assert_landed_disarmed(dmrac_sitl.truth(), near_ned_m=(0.0, 0.0), within_m=0.3)
    assert_never_entered(dmrac_sitl.mode_log(), "OFFBOARD")
