"""What the scenarios do with a target, per autopilot family: its mode numbers, how to arm,
take off, stream setpoints and land, all over a plain pymavlink :class:`Client`.

The numbers come from the companion's profiles (dmrac.companion.profiles), so the suite
also holds the companion's view of each autopilot to the real one.
"""

from __future__ import annotations

import math
import threading
import time

from dmrac.companion.profiles import ARDUPILOT, PX4, Mode
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.setpoints import ACC_IGNORE, VEL_IGNORE
from tests.support import Client

PROFILES = {"px4": PX4, "ardupilot": ARDUPILOT}
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
FORCE_DISARM = 21196  # COMPONENT_ARM_DISARM param2: disarm even in the air (tests only)
#: the hover parameter of each family, and one it tolerates a change of
HOVER_PARAM = {"px4": "MPC_THR_HOVER", "ardupilot": "MOT_THST_HOVER"}
TIMEOUT_PARAM = {"px4": "COM_OF_LOSS_T", "ardupilot": "GUID_TIMEOUT"}
AUTOPILOT_ID = {
    "px4": mavlink2.MAV_AUTOPILOT_PX4,
    "ardupilot": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
}


def role(family: str, custom_mode: int) -> Mode:
    return PROFILES[family].mode_of_heartbeat(custom_mode)


def mode_command(family: str, mode: Mode) -> tuple[int, tuple[float, ...]]:
    return PROFILES[family].set_mode_command(mode)


def request_mode(client: Client, family: str, mode: Mode, timeout: float = 3.0):
    """DO_SET_MODE for ``mode``; every COMMAND_ACK for it within ``timeout`` (PX4 sends two)."""
    command, params = mode_command(family, mode)
    client.send(client.mav.command_long_encode(1, 1, command, 0, *params))
    return acks_for(client, command, timeout)


def acks_for(client: Client, command: int, timeout: float) -> list:
    acks = []
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        msg = client.wait_for("COMMAND_ACK", lambda m: m.command == command, remaining)
        if msg is None:
            break
        acks.append(msg)
    return acks


def wait_heartbeat_where(client: Client, condition, timeout: float = 5.0):
    return client.wait_for(
        "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and condition(m), timeout
    )


def in_mode(family: str, mode: Mode):
    return lambda hb: role(family, hb.custom_mode) == mode


def armed(hb) -> bool:
    return bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


def arm(client: Client, on: bool = True, force: bool = False, timeout: float = 3.0):
    """COMPONENT_ARM_DISARM and its ack (None on timeout)."""
    return client.command(ARM, 1.0 if on else 0.0, FORCE_DISARM if force else 0.0, timeout=timeout)


def read_param(client: Client, name: str, timeout: float = 3.0):
    client.send(client.mav.param_request_read_encode(1, 1, name.encode(), -1))
    return client.wait_for("PARAM_VALUE", lambda m: m.param_id == name, timeout)


def set_param(client: Client, name: str, value: float, timeout: float = 3.0):
    kind = mavlink2.MAV_PARAM_TYPE_REAL32
    client.send(client.mav.param_set_encode(1, 1, name.encode(), float(value), kind))
    return client.wait_for("PARAM_VALUE", lambda m: m.param_id == name, timeout)


def rate_hz(client: Client, kind: str, seconds: float) -> float:
    """Messages of ``kind`` from the autopilot per second of its own time."""
    stamps = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = client.recv(0.2)
        if msg is not None and msg.get_type() == kind and msg.get_srcComponent() == 1:
            stamps.append(msg.time_boot_ms * 1e-3)
    if len(stamps) < 2:
        return 0.0
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


def position(client: Client, timeout: float = 2.0):
    """The latest LOCAL_POSITION_NED (waits for a fresh one)."""
    return client.wait_for("LOCAL_POSITION_NED", timeout=timeout)


def height_above(client: Client, ground_down_m: float) -> float:
    msg = position(client)
    return math.nan if msg is None else ground_down_m - msg.z


def position_setpoint(client: Client, n: float, e: float, d: float, type_mask: int | None = None):
    """SET_POSITION_TARGET_LOCAL_NED: a position (velocity, acceleration ignored)."""
    mask = sum(VEL_IGNORE) + sum(ACC_IGNORE) + mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    if type_mask is not None:
        mask = type_mask
    boot_ms = 0 if client.frame is None else client.frame.time_boot_ms
    return client.mav.set_position_target_local_ned_encode(
        boot_ms, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0
    )


class Streamer:
    """Sends a setpoint made by ``make()`` at ``rate_hz`` from a thread until stopped
    (the client's own receive loop keeps running in the test's thread)."""

    def __init__(self, client: Client, make, rate_hz: float = 20.0):
        self.client, self.make, self.period = client, make, 1.0 / rate_hz
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Streamer:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.send(self.make())
            self.sent += 1
            self._stop.wait(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def __exit__(self, *exc) -> None:
        self.stop()


def land_and_disarm(client: Client, family: str, timeout: float = 60.0) -> bool:
    """LAND, then wait for the autopilot to disarm (it does after touchdown)."""
    request_mode(client, family, Mode.LAND, timeout=1.0)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        hb = wait_heartbeat_where(client, lambda m: True, 2.0)
        if hb is not None and not armed(hb):
            return True
        if hb is not None and role(family, hb.custom_mode) == Mode.LAND:
            arm(client, False, timeout=0.5)  # accepted once the land detector agrees
    return False


def ensure_disarmed(client: Client, family: str) -> None:
    """A scenario's starting point: disarmed (landing first if in the air)."""
    hb = wait_heartbeat_where(client, lambda m: True, 3.0)
    if hb is not None and armed(hb):
        assert land_and_disarm(client, family), "could not land and disarm the vehicle"
