"""MAVProxy against the plant: as a router in front of a MAVSDK client, and as a ground station.

MAVProxy runs as a subprocess (the venv's ``mavproxy.py``), with its state and logs under
tmp_path, only the ``mode`` and ``cmdlong`` modules (nothing that needs a display, no
parameter/mission download) and ``--streamrate=-1`` (no ArduPilot stream requests). The plant
listens (``udpin``) and MAVProxy's master link sends to it (``udpout``); MAVProxy forwards to
a MAVSDK client listening on its ``--out`` port.

MAVProxy 1.8.75's ``mode LOITER`` is broken for PX4 (it passes pymavlink's px4_map tuple as
one number and fails with "required argument is not a float"), so the ground station switches
modes with ``long DO_SET_MODE 1 <main> <sub>`` (cmdlong), exactly the COMMAND_LONG PX4's own
ground stations send.
"""

from __future__ import annotations

import asyncio
import re
import time
from pathlib import Path

import pytest

from tests.support import MavProxy, free_udp_port, make_plant

#: real-time flights through a MAVProxy subprocess (about 25 s here)
pytestmark = pytest.mark.slow


def realtime_plant(run_dir: Path, link: str, autopilot: str = "px4", overrides=None):
    return make_plant(
        "calm",
        overrides=overrides,
        links=[link],
        clock="realtime",
        run_dir=run_dir,
        autopilot=autopilot,
    )


@pytest.mark.timeout(120)
def test_mavproxy_routes_between_plant_and_mavsdk(tmp_path):
    """MAVSDK connects through MAVProxy: heartbeat, health, telemetry, arm, disarm."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    plant_port, client_port = free_udp_port(), free_udp_port()
    plant = realtime_plant(tmp_path, f"udpin://127.0.0.1:{plant_port}")
    mp = None

    async def first(gen, pred=lambda v: True, timeout=10.0, what="value"):
        async def scan():
            async for v in gen:
                if pred(v):
                    return v

        try:
            return await asyncio.wait_for(scan(), timeout)
        except TimeoutError:
            raise AssertionError(f"through MAVProxy: no {what} within {timeout} s") from None
        finally:
            await gen.aclose()

    async def client():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
            system = await sdk.first_autopilot(timeout_s=20.0)
            assert system is not None, "MAVSDK saw no autopilot through MAVProxy in 20 s"
            tel, act = TelemetryAsync(system), ActionAsync(system)
            health = await first(
                tel.subscribe_health(),
                lambda h: all(
                    (
                        h.is_gyrometer_calibration_ok,
                        h.is_accelerometer_calibration_ok,
                        h.is_magnetometer_calibration_ok,
                        h.is_local_position_ok,
                        h.is_global_position_ok,
                        h.is_home_position_ok,
                        h.is_armable,
                    )
                ),
                timeout=20,
                what="all-true health",
            )
            assert health.is_armable
            q = await first(tel.subscribe_attitude_quaternion(), what="attitude")
            assert abs(q.w**2 + q.x**2 + q.y**2 + q.z**2 - 1.0) < 0.02, q
            pv = await first(tel.subscribe_position_velocity_ned(), what="position")
            # at rest: the local frame's offset (EKF2's origin vs the vehicle), nothing more
            assert abs(pv.position.down_m - plant.local_z_offset_m) < 0.1, pv
            bat = await first(tel.subscribe_battery(), what="battery")
            assert bat.voltage_v > 5.0, bat
            assert await first(tel.subscribe_armed(), what="armed state") is False
            await act.arm()
            await first(tel.subscribe_armed(), lambda a: a, timeout=5, what="armed=True")
            await act.disarm()
            await first(tel.subscribe_armed(), lambda a: not a, timeout=5, what="disarmed")

    try:
        plant.start()
        mp = MavProxy(tmp_path, plant_port, client_port, interactive=False)
        mp.wait_for("online system 1", 20)
        asyncio.run(asyncio.wait_for(client(), 90))
        out = mp.output()
        # MAVProxy saw the vehicle answer the client's commands it forwarded
        assert "COMPONENT_ARM_DISARM: ACCEPTED" in out, out
        assert re.search(r"(^|> )ARMED$", out, re.M), out
    finally:
        try:
            if mp is not None:
                mp.stop()
        finally:
            plant.stop()


@pytest.mark.timeout(90)
def test_mavproxy_ground_station_sees_vehicle_and_mode(tmp_path):
    """MAVProxy alone as the GCS: it detects the vehicle, switches HOLD / POSCTL, sees both."""
    plant_port = free_udp_port()
    plant = realtime_plant(tmp_path, f"udpin://127.0.0.1:{plant_port}")
    mp = None
    try:
        plant.start()
        mp = MavProxy(tmp_path, plant_port, None, interactive=True)
        at = mp.wait_for("Detected vehicle 1:1", 20)
        at = mp.wait_for("online system 1", 5, at)
        at = mp.wait_for("Mode ", 10, at)
        initial = mp.output()[at:].split()[0]
        # HOLD is PX4 AUTO/LOITER, which MAVProxy names LOITER; switch away from the
        # initial mode first so that each switch is a real change MAVProxy announces
        switches = [("LOITER", "4 3"), ("POSCTL", "3 0")]
        if initial == "LOITER":
            switches.reverse()
        for name, numbers in switches:
            mp.send(f"long DO_SET_MODE 1 {numbers}")
            at = mp.wait_for("DO_SET_MODE: ACCEPTED", 10, at)
            at = mp.wait_for(f"Mode {name}", 10, at)
        mp.send("status HEARTBEAT")
        mp.wait_for("HEARTBEAT {", 5, at)
        out = mp.output()
        assert "autopilot : 12" in out, f"vehicle heartbeat not PX4:\n{out}"
    finally:
        try:
            if mp is not None:
                mp.stop()
        finally:
            plant.stop()
    modes = mp.tlog_modes()
    first, second = (name for name, _ in switches)
    assert first in modes and second in modes[modes.index(first) :], modes


@pytest.mark.timeout(120)
def test_mavproxy_flies_the_ardupilot_personality_as_arducopter(tmp_path):
    """MAVProxy, ArduPilot's own ground station: it asks for its streams (REQUEST_DATA_STREAM,
    --streamrate 4), names the modes as ArduCopter's, switches them with its `mode` command,
    and arms in GUIDED once the EKF is ready."""
    plant_port = free_udp_port()
    quick = {"ardupilot": {"origin_s": 1.0, "ready_s": 2.0}}
    plant = realtime_plant(tmp_path, f"udpin://127.0.0.1:{plant_port}", "ardupilot", quick)
    mp = None
    try:
        plant.start()
        mp = MavProxy(tmp_path, plant_port, None, interactive=True, streamrate=4)
        at = mp.wait_for("Detected vehicle 1:1", 20)
        at = mp.wait_for("online system 1", 5, at)
        for mode in ("GUIDED", "LOITER", "GUIDED"):
            mp.send(f"mode {mode}")
            at = mp.wait_for(f"Mode {mode}", 10, at)
        # streamed once MAVProxy asks for it (REQUEST_DATA_STREAM ALL, every 15 s)
        for _ in range(12):
            mp.send("status GLOBAL_POSITION_INT")
            time.sleep(2.0)
            if "GLOBAL_POSITION_INT {" in mp.output()[at:]:
                break
        at = mp.wait_for("GLOBAL_POSITION_INT {", 1, at)
        mp.wait_for("EKF3 IMU0 is using GPS", 10)
        mp.send("long COMPONENT_ARM_DISARM 1")
        at = mp.wait_for("Arming motors", 10, at)
        mp.send("status HEARTBEAT")
        mp.wait_for("HEARTBEAT {", 5, at)
        out = mp.output()
        assert "autopilot : 3" in out, f"vehicle heartbeat not ArduPilot:\n{out}"
        assert plant.armed and plant.mode_name == "GUIDED"
    finally:
        try:
            if mp is not None:
                mp.stop()
        finally:
            plant.stop()
