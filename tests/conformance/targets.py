"""The autopilots the conformance suite holds to one set of client scenarios.

Each target sends its MAVLink to a fixed loopback port the client listens on, as PX4 and
ArduPilot SITL do on their own machine (the project's plant is given a ``udpout`` link to
that port; the real builds run in a private network namespace bridged to it). An ArduPilot
target is also a TCP server, as ArduPilot SITL's serial ports are (``tcp_url``; the plant's
``tcpin`` link, the real build's SERIAL2 forwarded from the namespace):

  plant-px4        the plant, PX4 personality, real time
  plant-ardupilot  the plant, ArduPilot personality, real time
  px4              real PX4 SITL, SIH quadrotor (dmrac.realsitl.launch.start_px4)
  ardupilot        real ArduCopter SITL (dmrac.realsitl.launch.start_ardupilot)

A real target without a build on this machine is not run, and says so (conftest.py's
summary line); it never passes silently.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from dmrac.net import free_tcp_port, free_udp_port
from dmrac.protocols.mavlink import mavlink2
from tests.support import Client, make_plant

TARGETS = ("plant-px4", "plant-ardupilot", "px4", "ardupilot")
#: parameters every target starts with, so that failsafes end in a short flight: PX4 returns
#: at 5 m (default 60 m) and descends from there; ArduPilot's RTL likewise
START_PARAMS = {
    "px4": {"RTL_RETURN_ALT": 5.0, "RTL_DESCEND_ALT": 5.0},
    "ardupilot": {"RTL_ALT": 500.0},  # cm
}
#: wall seconds a target may take to be ready to arm after it starts (real ArduCopter's
#: EKF needs 30-40 s before "EKF3 IMU0 is using GPS")
READY_TIMEOUT_S = {"px4": 40.0, "ardupilot": 120.0}
#: the streams a client asks for where the autopilot sends none by itself, and their rate
CLIENT_STREAMS = {
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
}


class NotBuilt(Exception):
    """No build of a real autopilot on this machine."""


@dataclass
class Target:
    name: str
    family: str  # px4 | ardupilot
    real: bool
    port: int  # the client listens here
    handle: object  # the Plant or the RunningAutopilot
    #: message types the target sent in its first seconds, before anybody asked for any
    unasked: set[str] = field(default_factory=set)
    tcp_url: str | None = None  # tcpout:// to its TCP server (ArduPilot's serial ports)

    @property
    def url(self) -> str:
        """The companion's (and MAVSDK's) URL for this target."""
        return f"udpin://127.0.0.1:{self.port}"

    def client(self) -> Client:
        return Client(self.port, listen=True)

    def stop(self) -> None:
        self.handle.stop()

    def log_tail(self) -> str:
        tail = getattr(self.handle, "log_tail", None)
        return tail() if tail is not None else ""


def start(name: str, run_dir: Path) -> Target:
    """Start target ``name`` (raises NotBuilt for a real one without a build)."""
    from dmrac.realsitl.builds import find_ardupilot, find_px4
    from dmrac.realsitl.launch import start_ardupilot, start_px4

    port = free_udp_port()
    family = name.removeprefix("plant-")
    params = START_PARAMS[family]
    if name.startswith("plant-"):
        links = [f"udpout://127.0.0.1:{port}"]
        tcp_url = None
        if family == "ardupilot":
            tcp_port = free_tcp_port()
            links.append(f"tcpin://127.0.0.1:{tcp_port}")
            tcp_url = f"tcpout://127.0.0.1:{tcp_port}"
        plant = make_plant("calm", clock="realtime", links=links, run_dir=run_dir, autopilot=family)
        plant.start()
        for key, value in params.items():
            plant.params.set(key, value)
        return Target(name, family, False, port, plant, tcp_url=tcp_url)
    if name == "px4":
        if find_px4() is None:
            raise NotBuilt("no PX4 SITL build (DMRAC_PX4_SITL or scripts/autopilots build px4)")
        handle = start_px4(run_dir, companion_port=port, params=params)
    else:
        if find_ardupilot() is None:
            raise NotBuilt(
                "no ArduCopter SITL build (DMRAC_ARDUPILOT_SITL or scripts/autopilots build "
                "ardupilot)"
            )
        handle = start_ardupilot(run_dir, companion_port=port, params=params)
        return Target(name, family, True, port, handle, tcp_url=handle.url("tcp"))
    return Target(name, family, True, port, handle)


def observe_start(target: Target, seconds: float = 3.0) -> None:
    """Record what the target streams before anybody asks (a fresh ArduPilot: nothing but
    HEARTBEAT, STATUSTEXT and TIMESYNC)."""
    client = target.client()
    try:
        client.wait_heartbeat(timeout=30.0)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = client.recv(0.2)
            if msg is not None and msg.get_srcComponent() == 1:
                target.unasked.add(msg.get_type())
    finally:
        client.close()


def ask_streams(client: Client) -> None:
    """SET_MESSAGE_INTERVAL for what the scenarios read (harmless where already sent)."""
    for msg_id, rate_hz in CLIENT_STREAMS.items():
        client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz, timeout=1.0)


def wait_ready(client: Client, family: str) -> None:
    """Until the autopilot's arming checks pass (SYS_STATUS's PREARM_CHECK health bit) and
    it has a home position."""
    deadline = time.monotonic() + READY_TIMEOUT_S[family]
    prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    ready = home = False
    last_ask = 0.0
    while time.monotonic() < deadline and not (ready and home):
        if time.monotonic() - last_ask > 5.0:
            ask_streams(client)
            last_ask = time.monotonic()
        msg = client.recv(0.5)
        if msg is None:
            continue
        if msg.get_type() == "SYS_STATUS":
            ready = bool(msg.onboard_control_sensors_health & prearm)
        elif msg.get_type() == "HOME_POSITION":
            home = True
    if not (ready and home):
        raise TimeoutError(f"not ready to arm (prearm {ready}, home {home})")
