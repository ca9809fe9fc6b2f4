"""Link backends: one interface, the session and the controller above it.

A :class:`Link` delivers telemetry as :mod:`dmrac.companion.telemetry` events from the one
autopilot it has discovered (sysid/compid from its first HEARTBEAT, or from config),
ignoring every other system, and sends setpoints and commands to it. ``connect`` says what
the autopilot is; once the session has picked its profile, ``configure`` asks for the
streams it needs. ``poll`` returns at each frame (ATTITUDE_QUATERNION), so the session
steps once per frame.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from dmrac.companion.config import LinkConfig
from dmrac.companion.profiles import AutopilotProfile, Mode, VehicleIdentity
from dmrac.companion.telemetry import Event
from dmrac.errors import UserError


class LinkError(UserError):
    """The link could not be opened or the autopilot did not answer."""


class SigningError(LinkError):
    """MAVLink 2 signing does not match between the autopilot and this companion: one side
    signs and the other refuses what it gets, so commands would go unheard."""


class Link(ABC):
    """What the session needs from a MAVLink connection."""

    #: the autopilot family's profile, once configured
    profile: AutopilotProfile | None = None
    #: (sysid, compid) of the autopilot once discovered
    target: tuple[int, int] | None = None
    #: what this link sends is MAVLink 2 signed
    signs: bool = False

    def signing_status(self) -> str:
        """MAVLink 2 signing on this link, in a line for the record."""
        return "off"

    def signing_report(self) -> dict:
        """Signing's counts for the run's summary."""
        return {"signing": self.signing_status()}

    @abstractmethod
    def connect(self, timeout_s: float) -> VehicleIdentity:
        """Open the connection and wait (wall clock) for the autopilot's first HEARTBEAT;
        returns what it says it is."""

    @abstractmethod
    def configure(
        self, profile: AutopilotProfile, rates_hz: dict[int, float], timeout_s: float
    ) -> None:
        """Talk to the autopilot as ``profile`` says; ask for the streams ``rates_hz``
        (message id -> Hz, -1 off) and, where the autopilot streams nothing by itself, wait
        (wall clock) until frames arrive."""

    @abstractmethod
    def poll(self, timeout_s: float) -> list[Event]:
        """Events received, up to and including the next frame, or whatever came in
        ``timeout_s`` (wall clock)."""

    @abstractmethod
    def send_rates(self, time_boot_ms: int, rates_rad_s: np.ndarray, thrust: float) -> None:
        """Body-rate + thrust setpoint stamped with the frame it answers."""

    @abstractmethod
    def send_attitude(self, time_boot_ms: int, q_wxyz: np.ndarray, thrust: float) -> None:
        """Attitude + thrust setpoint stamped with the frame it answers."""

    @abstractmethod
    def send_position(
        self,
        time_boot_ms: int,
        position_m: np.ndarray,
        velocity_m_s: np.ndarray,
        accel_m_s2: np.ndarray,
        yaw_rad: float,
    ) -> None:
        """Local NED position + velocity + acceleration (feed-forward) + yaw setpoint for
        the autopilot's own position controller, stamped with the frame it answers."""

    @abstractmethod
    def tick(self, time_boot_ms: int) -> None:
        """Ack a frame without commanding (lockstep); a no-op where there is no lockstep."""

    @abstractmethod
    def stop_stream(self) -> None:
        """Make sure no setpoint reaches the autopilot from now on (the watchdog's action)."""

    @abstractmethod
    def arm(self, arm: bool) -> None: ...

    @abstractmethod
    def request_mode(self, mode: Mode) -> None: ...

    @abstractmethod
    def takeoff(self, height_m: float) -> None:
        """The autopilot's own take-off to ``height_m`` above home (MAV_CMD_NAV_TAKEOFF)."""

    @abstractmethod
    def request_param(self, name: str) -> None:
        """Ask for a parameter; the answer arrives as a ParamValue event."""

    @abstractmethod
    def set_param(self, name: str, value: float) -> None:
        """Set a parameter; the autopilot's echo arrives as a ParamValue event."""

    @abstractmethod
    def heartbeat(self) -> None:
        """The companion's own HEARTBEAT (1 Hz)."""

    def timesync(self, ts1_ns: int) -> None:
        """A TIMESYNC request stamped ``ts1_ns``, answered as a TimesyncReply event. A
        backend that cannot send one (MAVSDK) does nothing: no answer comes, and what is
        measured with it (the loop's delay) stays unmeasured."""
        return None

    def counters(self) -> dict[str, int]:
        """What the link dropped and why (foreign senders, malformed datagrams, other
        systems), for the run's summary; empty where the backend does not say."""
        return {}

    @abstractmethod
    def close(self) -> None: ...


def open_link(cfg: LinkConfig, tlog=None, watchdog_periods: int = 3) -> Link:
    """The configured backend (not yet connected); the tlog is pymavlink's only (MAVSDK
    owns its socket)."""
    if cfg.backend == "mavsdk":
        from dmrac.companion.link.mavsdk_link import MavsdkLink

        return MavsdkLink(cfg, watchdog_periods)
    from dmrac.companion.link.pymavlink_link import PymavlinkLink

    return PymavlinkLink(cfg, tlog)
