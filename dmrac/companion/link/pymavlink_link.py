"""The default backend: pymavlink's mavutil transport (UDP, TCP, serial), MAVLink 2.

Telemetry is decoded here into :mod:`dmrac.companion.telemetry` events; setpoints are
built with :mod:`dmrac.protocols.setpoints` and stamped with the frame they answer. Every
datagram in and out goes to the tlog when one is given.

Serial ports (``serial:///dev/ttyACM0:921600``) are read in whatever chunks the port has;
what the link asks for there fits the line's byte budget (:mod:`dmrac.companion.link_budget`,
planned by the session).

MAVLink 2 signing (``link.signing_key``): everything sent is signed (link id
COMPANION_LINK_ID, :mod:`dmrac.protocols.signing`) and nothing is taken from the autopilot
that fails the signature check. The link refuses to go on, with the reason
(:class:`SigningError`), when the autopilot's heartbeats keep failing the check (it signs
with another key, or not at all), and :meth:`configure` waits for the autopilot to
acknowledge its stream requests: no COMMAND_ACK while telemetry arrives means the
autopilot does not take what this companion sends (it signs and we do not, or our key is
not its key), which is said before anything is armed.

Foreign traffic: messages of any system or component but the autopilot chosen (the first
vehicle HEARTBEAT, or the configured ids) are counted and ignored. Over UDP the link talks
to one address only (:class:`_UdpPeer`): pymavlink's udpin answers every address that ever
wrote to it, and its udpout reads datagrams from anyone. Datagrams from another address
are dropped unparsed; each datagram is parsed on its own (a truncated frame never eats
into the next); malformed ones are counted (:meth:`PymavlinkLink.counters`).
"""

from __future__ import annotations

import itertools
import socket
import struct
import time
from collections import Counter, deque
from collections.abc import Callable

import numpy as np

from dmrac.companion.config import LinkConfig
from dmrac.companion.link import Link, LinkError, SigningError
from dmrac.companion.profiles import AutopilotProfile, Mode, VehicleIdentity
from dmrac.companion.telemetry import (
    AttitudeSample,
    AutopilotVersion,
    CommandAck,
    Event,
    GpsFix,
    Heartbeat,
    HomePosition,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    StatusText,
    SysStatus,
    TimesyncReply,
)
from dmrac.net import enlarge_receive_buffer
from dmrac.protocols import lockstep, px4
from dmrac.protocols.mavlink import end_datagram, mavlink2
from dmrac.protocols.setpoints import (
    AttitudeSetpoint,
    PositionSetpoint,
    encode_attitude,
    encode_position,
)
from dmrac.protocols.signing import Signing, Verdict, is_signed, load_key
from dmrac.protocols.urls import LinkUrl

#: MAV_TYPEs that are not an autopilot (their heartbeats never pick the target)
_NOT_VEHICLES = {
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink2.MAV_TYPE_GIMBAL,
    mavlink2.MAV_TYPE_ADSB,
    mavlink2.MAV_TYPE_CAMERA,
}

#: Streams PX4 sends by default that :meth:`PymavlinkLink._decode` ignores. Once the profile
#: is known, the link asks an autopilot that streams by itself to stop them
#: (SET_MESSAGE_INTERVAL -1): each one costs an encode and a send there and a receive and a
#: decode here, every frame. PX4 applies the request to this link only; the project's
#: plant, to all of its peers.
UNUSED_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
)
#: wall seconds between repeats of a stream request while no frame (or no ack) arrives
STREAM_REQUEST_PERIOD_S = 0.5
#: wall seconds the autopilot has to acknowledge the stream requests (it does within
#: milliseconds; the repeats cover a lost message)
ACK_TIMEOUT_S = 3.0
#: bytes asked of the transport per read (a UDP datagram is read whole anyway)
READ_BYTES = 65536
#: the link id of what this companion signs (its one link)
COMPANION_LINK_ID = 0
#: vehicle heartbeats refused as unsigned or wrongly signed, none accepted, before the link
#: gives up on the autopilot's signing
REFUSED_HEARTBEATS = 2
_ACCEPTED_VERDICTS = {v.value for v in Verdict if v.accepted}
#: PARAM_VALUE types whose value PX4 sends bytewise (the integer's bits in the float field)
_INT_PARAM_TYPES = {
    mavlink2.MAV_PARAM_TYPE_UINT8,
    mavlink2.MAV_PARAM_TYPE_INT8,
    mavlink2.MAV_PARAM_TYPE_UINT16,
    mavlink2.MAV_PARAM_TYPE_INT16,
    mavlink2.MAV_PARAM_TYPE_UINT32,
    mavlink2.MAV_PARAM_TYPE_INT32,
}


_MAX_DATAGRAM = 65535


class _UdpPeer:
    """A UDP connection's socket, talking to one address: the autopilot's.

    ``peer`` is the configured address (udpout) or, listening (udpin), None until the chosen
    autopilot's HEARTBEAT names it (:meth:`PymavlinkLink._accept_target`): nothing is sent
    before. Installed as the codec's file, so every message the link sends goes to
    ``peer`` alone."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None):
        self.sock = sock
        self.peer = peer

    def write(self, buf: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:  # nobody listening, buffer full: UDP drops (as pymavlink's does)
            pass

    def read(self) -> tuple[bytes, tuple[str, int]] | None:
        """One datagram and its sender, or None when none is waiting."""
        try:
            return self.sock.recvfrom(_MAX_DATAGRAM)
        except OSError:  # nothing waiting; an ICMP error reported on this read
            return None


class PymavlinkLink(Link):
    def __init__(self, cfg: LinkConfig, tlog=None):
        self.cfg = cfg
        self.profile: AutopilotProfile | None = None
        self.url = LinkUrl.parse(cfg.url)
        self.tlog = tlog
        self.conn = None
        self.target = (cfg.target_system, cfg.target_component) if cfg.target_system else None
        self.streaming = True
        self.ignored = 0  # messages from other systems / components
        self.foreign_datagrams = 0  # UDP datagrams from another address than the autopilot's
        self.malformed = 0  # bad, truncated or undecodable frames
        self._udp: _UdpPeer | None = None
        self._parsed: deque = deque()  # (message, sender address or None), not yet handed out
        self._from: tuple[str, int] | None = None  # the sender of the message handed out last
        self._pings: set[int] = set()  # ts1 [ns] of TIMESYNC requests not yet answered
        self.signing = Signing(load_key(cfg.signing_key)) if cfg.signing_key else None
        self.signs = self.signing is not None
        self.verdicts: Counter[str] = Counter()  # the signature check's verdicts, by name
        self._refused_heartbeats: Counter[Verdict] = Counter()  # of vehicles, by verdict
        self.autopilot_signs = False  # the target's heartbeat came signed
        self.acknowledged = False  # the autopilot acknowledged a stream request

    # -- connection ---------------------------------------------------------------------

    def connect(self, timeout_s: float) -> VehicleIdentity:
        from pymavlink import mavutil

        device, kwargs = self.url.pymavlink()
        try:
            self.conn = mavutil.mavlink_connection(
                device,
                source_system=self.cfg.source_system,
                source_component=self.cfg.source_component,
                dialect="common",
                autoreconnect=False,
                **kwargs,
            )
        except Exception as exc:  # OSError, serial.SerialException, ...
            raise LinkError(f"cannot open {self.url}: {exc}") from None
        self.conn.mav.robust_parsing = True
        if self.url.scheme in ("udpin", "udpout"):
            peer = None if self.url.listens else (_resolve(self.url.host), self.url.port)
            self._udp = _UdpPeer(self.conn.port, peer)
            self.conn.mav.file = self._udp
            enlarge_receive_buffer(self.conn.port)
        deadline = time.monotonic() + timeout_s
        next_beat = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_beat:  # a udpin autopilot answers once it hears us
                self.heartbeat()
                next_beat = time.monotonic() + 0.5
            msg = self._recv(0.1)
            self._check_refused()
            if msg is not None and msg.get_type() == "HEARTBEAT" and self._accept_target(msg):
                self.autopilot_signs = is_signed(msg.get_msgbuf())
                return VehicleIdentity(int(msg.autopilot), int(msg.type))
        refused = ", ".join(f"{n} {v.value}" for v, n in self._refused_heartbeats.items())
        raise LinkError(
            f"no HEARTBEAT from an autopilot at {self.url} within {timeout_s:g} s "
            "(is the autopilot running, and is the URL's direction right: udpin listens, "
            "udpout sends?)"
            + (f"; heartbeats refused by the signature check: {refused}" if refused else "")
        )

    def _check_refused(self) -> None:
        """Raise SigningError once the vehicle's heartbeats keep failing the signature
        check (an old timestamp is not counted: it passes once the autopilot has heard our
        newer one)."""
        unsigned = self._refused_heartbeats[Verdict.UNSIGNED]
        bad = self._refused_heartbeats[Verdict.BAD_SIGNATURE]
        if unsigned + bad < REFUSED_HEARTBEATS:
            return
        key = self.cfg.signing_key
        if bad >= unsigned:
            raise SigningError(
                f"the autopilot at {self.url} signs its messages with another key: {bad} of its "
                f"heartbeats failed MAVLink 2 signature verification with {key}; give this "
                "companion the autopilot's key (link.signing_key, --signing-key)"
            )
        raise SigningError(
            f"the autopilot at {self.url} does not sign its messages ({unsigned} unsigned "
            f"heartbeats), and with {key} this companion takes only signed ones: set up MAVLink 2 "
            "signing on the autopilot with that key, or fly without link.signing_key"
        )

    def configure(
        self, profile: AutopilotProfile, rates_hz: dict[int, float], timeout_s: float
    ) -> None:
        self.profile = profile
        requests = dict(rates_hz)
        if profile.streams_itself and self.cfg.stop_unused_streams:
            requests.update(dict.fromkeys(UNUSED_STREAMS, -1.0))
        if not requests:  # nothing to ask for, so no ack to wait for
            self.acknowledged = True
        started = time.monotonic()
        deadline = started + timeout_s
        ack_deadline = started + min(timeout_s, ACK_TIMEOUT_S)
        while True:
            for msg_id, rate_hz in requests.items():
                interval_us = -1.0 if rate_hz < 0 else 1e6 / rate_hz
                self._command(
                    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us) + (0.0,) * 5
                )
            if not self.acknowledged:
                self.acknowledged = self._queued_within(STREAM_REQUEST_PERIOD_S, self._is_ack)
            if self.acknowledged and (
                profile.streams_itself or self._frame_within(STREAM_REQUEST_PERIOD_S)
            ):
                return
            if not self.acknowledged and time.monotonic() >= ack_deadline:
                raise self._unacknowledged(len(requests), time.monotonic() - started)
            if time.monotonic() >= deadline:
                raise LinkError(
                    f"no ATTITUDE_QUATERNION from the autopilot at {self.url} within "
                    f"{timeout_s:g} s of asking for it (SET_MESSAGE_INTERVAL)"
                )

    def _is_ack(self, msg) -> bool:
        return (
            msg.get_type() == "COMMAND_ACK"
            and msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
            and self._from_target(msg)
        )

    def _unacknowledged(self, requests: int, waited_s: float) -> LinkError:
        """Why the autopilot, whose telemetry arrives, acknowledged no stream request."""
        what = (
            f"the autopilot at {self.url} sends telemetry but acknowledged none of {requests} "
            f"SET_MESSAGE_INTERVAL requests (repeated) in {waited_s:.1f} s"
        )
        if self.signing is None and self.autopilot_signs:
            return SigningError(
                f"{what}: it signs its messages (MAVLink 2 signing) and ignores our unsigned "
                "ones, so it would not take a setpoint either; give its key "
                "(--signing-key FILE, link.signing_key)"
            )
        if self.signing is not None:
            return SigningError(
                f"{what}: it does not take our messages signed with {self.cfg.signing_key} "
                "(a router that drops signed messages, or an autopilot whose key differs and "
                "that signs nothing itself)"
            )
        return LinkError(
            f"{what}: it does not hear this link (serial TX/RX wiring, a router without "
            "this output) or ignores our ids (link.source_system / target_system)"
        )

    def _frame_within(self, timeout_s: float) -> bool:
        """True once a frame from the target has arrived (it stays queued for poll)."""
        return self._queued_within(
            timeout_s,
            lambda msg: msg.get_type() == "ATTITUDE_QUATERNION" and self._from_target(msg),
        )

    def _queued_within(self, timeout_s: float, wanted: Callable[[object], bool]) -> bool:
        """True once a message for which ``wanted`` holds has arrived (it stays queued)."""
        deadline = time.monotonic() + timeout_s
        checked = 0
        while True:
            for msg, _ in itertools.islice(self._parsed, checked, None):
                if wanted(msg):
                    return True
            checked = len(self._parsed)
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            if self.conn.select(remaining):
                self._fill()

    def _from_target(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.target

    def _accept_target(self, msg) -> bool:
        """Take the first vehicle heartbeat's ids as the target (unless configured)."""
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.target is not None:
            if ids != self.target:
                return False
        elif msg.type in _NOT_VEHICLES or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return False
        self.target = ids
        if self._udp is not None and self._udp.peer is None:
            self._udp.peer = self._from  # from now on, this address alone
        return True

    def _recv(self, timeout_s: float):
        """The next message, waiting up to ``timeout_s`` for data.

        Whole datagrams (or whatever a serial port has) are parsed at once, past mavutil's
        ``recv_msg``: its per-message bookkeeping (``messages``, ``post_message``) is unused
        here and cost about as much as the decode."""
        # select() first: in lockstep nothing is ever waiting when a frame is asked for,
        # and a failed non-blocking read costs a raised and caught socket error
        if not self._parsed and not (self.conn.select(timeout_s) and self._fill()):
            return None
        msg, self._from = self._parsed.popleft()
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        return msg

    def _fill(self) -> bool:
        address = None
        if self._udp is not None:
            got = self._datagram()
            if got is None:
                return False
            data, address = got
        else:
            data = self.conn.recv(READ_BYTES)  # a serial port: all it has, not one frame's worth
            if not data:
                return False
        if self.conn.first_byte:  # what recv_msg does: follow a MAVLink 1 autopilot
            self.conn.auto_mavlink_version(data)
        mav = self.conn.mav
        try:
            parsed = mav.parse_buffer(data) or ()
        except Exception:  # noqa: BLE001 - pymavlink raises many types on malformed payloads
            parsed = ()
            self.malformed += 1
        for msg in parsed:
            if msg.get_type() == "BAD_DATA":
                self.malformed += 1
            elif self._admit(msg):
                self._parsed.append((msg, address))
        if self._udp is not None and end_datagram(mav):
            self.malformed += 1
        return bool(self._parsed)

    def _admit(self, msg) -> bool:
        """The signature check, with a key: may ``msg`` be used? Verdicts are counted, and
        refused vehicle heartbeats kept for :meth:`_check_refused`."""
        if self.signing is None:
            return True
        verdict = self.signing.check(msg.get_msgbuf())
        self.verdicts[verdict.value] += 1
        if verdict.accepted:
            return True
        if msg.get_type() == "HEARTBEAT" and msg.type not in _NOT_VEHICLES:
            self._refused_heartbeats[verdict] += 1
        return False

    def _datagram(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next datagram from the autopilot's address (any, before it is known); the
        ones from elsewhere waiting before it are dropped and counted."""
        udp = self._udp
        while (got := udp.read()) is not None:
            if udp.peer is None or got[1] == udp.peer:
                return got
            self.foreign_datagrams += 1
        return None

    def counters(self) -> dict[str, int]:
        return {
            "ignored_messages": self.ignored,
            "foreign_datagrams": self.foreign_datagrams,
            "malformed": self.malformed,
        }

    # -- telemetry ----------------------------------------------------------------------

    def poll(self, timeout_s: float) -> list[Event]:
        events: list[Event] = []
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self._recv(max(0.0, deadline - time.monotonic()))
            if msg is not None:
                if not self._from_target(msg):
                    self.ignored += 1
                    continue
                event = self._decode(msg)
                if event is not None:
                    events.append(event)
                    if isinstance(event, AttitudeSample):
                        return events
            elif time.monotonic() >= deadline:
                return events

    def _decode(self, msg) -> Event | None:
        kind = msg.get_type()
        if kind == "ATTITUDE_QUATERNION":
            return AttitudeSample(
                msg.time_boot_ms * 1e-3,
                int(msg.time_boot_ms),
                np.array([msg.q1, msg.q2, msg.q3, msg.q4]),
                np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]),
            )
        if kind == "HIGHRES_IMU":
            return ImuSample(
                msg.time_usec * 1e-6,
                np.array([msg.xgyro, msg.ygyro, msg.zgyro]),
                np.array([msg.xacc, msg.yacc, msg.zacc]),
            )
        if kind == "LOCAL_POSITION_NED":
            return PositionSample(
                msg.time_boot_ms * 1e-3,
                np.array([msg.x, msg.y, msg.z]),
                np.array([msg.vx, msg.vy, msg.vz]),
            )
        if kind == "HEARTBEAT":
            return Heartbeat(int(msg.custom_mode), px4.is_armed(msg.base_mode))
        if kind == "COMMAND_ACK":
            return CommandAck(int(msg.command), int(msg.result))
        if kind == "EXTENDED_SYS_STATE":
            if msg.landed_state == mavlink2.MAV_LANDED_STATE_UNDEFINED:
                return None  # an autopilot without a land detector says nothing
            return LandedState(msg.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND)
        if kind == "STATUSTEXT":
            return StatusText(str(msg.text))
        if kind == "PARAM_VALUE":
            return ParamValue(str(msg.param_id), self._param_value(msg))
        if kind == "SYS_STATUS":
            prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            health = int(msg.onboard_control_sensors_health)
            present = int(msg.onboard_control_sensors_present)
            return SysStatus(bool(health & prearm), present, health)
        if kind == "HOME_POSITION":
            return HomePosition(np.array([msg.x, msg.y, msg.z]))
        # an answer echoes one of our stamps (its tc1 is 0 at the autopilot's boot instant)
        if kind == "TIMESYNC" and msg.ts1 in self._pings:
            self._pings.discard(msg.ts1)
            return TimesyncReply(int(msg.ts1), int(msg.tc1))
        if kind == "GPS_RAW_INT":
            return GpsFix(int(msg.fix_type), int(msg.satellites_visible))
        if kind == "AUTOPILOT_VERSION":
            return AutopilotVersion(int(msg.flight_sw_version), int(msg.capabilities), int(msg.uid))
        return None

    def _param_value(self, msg) -> float:
        """PARAM_VALUE's value; PX4 sends integer parameters bytewise (their bits)."""
        value = float(msg.param_value)
        if self.profile is not None and self.profile.params_bytewise:
            if msg.param_type in _INT_PARAM_TYPES:
                return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        return value

    # -- sending ------------------------------------------------------------------------

    def _send(self, msg) -> None:
        if self.signing is None:
            self.conn.mav.send(msg)
            data = msg.get_msgbuf()
        else:  # packed as MAVLink 2, then signed (pymavlink's own signing would also check
            # what it parses, in an order that lets a forged timestamp block a stream)
            mav = self.conn.mav
            data = self.signing.sign(msg.pack(mav), COMPANION_LINK_ID)
            mav.seq = (mav.seq + 1) % 256
            mav.file.write(data)  # the connection, or over UDP the autopilot's address alone
        if self.tlog is not None:
            self.tlog.write(data)

    def _send_setpoint(self, sp: AttitudeSetpoint | PositionSetpoint) -> None:
        if self.streaming:
            encode = encode_attitude if isinstance(sp, AttitudeSetpoint) else encode_position
            self._send(encode(self.conn.mav, sp, *self.target))

    def send_rates(self, time_boot_ms: int, rates_rad_s: np.ndarray, thrust: float) -> None:
        rates = tuple(float(v) for v in rates_rad_s)
        self._send_setpoint(AttitudeSetpoint(int(time_boot_ms), float(thrust), None, rates))

    def send_attitude(self, time_boot_ms: int, q_wxyz: np.ndarray, thrust: float) -> None:
        q = tuple(float(v) for v in q_wxyz)
        self._send_setpoint(AttitudeSetpoint(int(time_boot_ms), float(thrust), q))  # type: ignore[arg-type]

    def send_position(
        self,
        time_boot_ms: int,
        position_m: np.ndarray,
        velocity_m_s: np.ndarray,
        accel_m_s2: np.ndarray,
        yaw_rad: float,
    ) -> None:
        p, v, a = (tuple(float(x) for x in vec) for vec in (position_m, velocity_m_s, accel_m_s2))
        self._send_setpoint(
            PositionSetpoint(
                int(time_boot_ms), position_m=p, velocity_m_s=v, accel_m_s2=a, yaw_rad=yaw_rad
            )
        )

    def tick(self, time_boot_ms: int) -> None:
        if self.cfg.lockstep_ack:
            self._send(lockstep.tick(self.conn.mav, time_boot_ms))

    def stop_stream(self) -> None:
        self.streaming = False

    def _command(self, command: int, params: tuple[float, ...]) -> None:
        self._send(self.conn.mav.command_long_encode(*self.target, command, 0, *params))

    def arm(self, arm: bool) -> None:
        self._command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,) + (0.0,) * 6)

    def request_mode(self, mode: Mode) -> None:
        self._command(*self.profile.set_mode_command(mode))

    def takeoff(self, height_m: float) -> None:
        # param7: altitude [m]; ArduCopter takes it relative to home, PX4 as AMSL
        self._command(mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0,) * 6 + (float(height_m),))

    def request_message(self, msg_id: int) -> None:
        """Ask for one message (MAV_CMD_REQUEST_MESSAGE), e.g. AUTOPILOT_VERSION; it arrives
        as its event. Read-only: nothing on the autopilot changes."""
        self._command(mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),) + (0.0,) * 6)

    def timesync(self, ts1_ns: int) -> None:
        """A TIMESYNC request stamped ``ts1_ns``; the autopilot's answer arrives as a
        :class:`TimesyncReply` echoing it. A stamp that is a whole number of milliseconds
        could pass for a lockstep tick (:mod:`dmrac.protocols.lockstep`): refused."""
        if ts1_ns % lockstep.NS_PER_MS == 0:
            raise ValueError(f"TIMESYNC stamp {ts1_ns} ns: a whole millisecond reads as a tick")
        self._pings.add(int(ts1_ns))
        self._send(self.conn.mav.timesync_encode(0, int(ts1_ns)))

    def request_param(self, name: str) -> None:
        self._send(self.conn.mav.param_request_read_encode(*self.target, name.encode(), -1))

    def set_param(self, name: str, value: float) -> None:
        kind = mavlink2.MAV_PARAM_TYPE_REAL32
        self._send(self.conn.mav.param_set_encode(*self.target, name.encode(), value, kind))

    def heartbeat(self) -> None:
        kind = (
            mavlink2.MAV_TYPE_GCS
            if self.cfg.gcs_heartbeat
            else mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        )
        self._send(
            self.conn.mav.heartbeat_encode(
                kind,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )

    def signing_status(self) -> str:
        if self.signing is None:
            if self.autopilot_signs:
                return (
                    "off: the autopilot signs its messages and acknowledged our unsigned "
                    "requests on this link"
                )
            return "off"
        refused = sum(n for v, n in self.verdicts.items() if v not in _ACCEPTED_VERDICTS)
        return (
            f"on (key {self.cfg.signing_key}, link id {COMPANION_LINK_ID}): "
            f"{self.verdicts['accepted']} messages verified, {refused} refused"
        )

    def signing_report(self) -> dict:
        return {"signing": self.signing_status(), "verdicts": dict(self.verdicts)}

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def _resolve(host: str) -> str:
    """``host`` as the address datagrams from it come from."""
    try:
        return socket.gethostbyname(host)
    except OSError:
        return host
