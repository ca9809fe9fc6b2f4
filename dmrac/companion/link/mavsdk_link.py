"""MAVSDK backend (``mavsdk.asyncio``): the same session flown through MAVSDK's telemetry,
action and offboard plugins (``set_attitude_rate`` / ``set_attitude``).

MAVSDK runs its own asyncio loop on a thread here; telemetry subscriptions become
:mod:`dmrac.companion.telemetry` events on a queue that :meth:`MavsdkLink.poll` drains, so the
session above is the pymavlink one. MAVSDK discovers the autopilot (``first_autopilot``) and
talks to that system only.

Differences that matter:
- MAVSDK stamps setpoints with its own clock and re-sends the last one at 20 Hz. That resend
  would hide a dead controller, so this link has its own watchdog: when nothing (no
  setpoint, no tick) has come from the session for ``watchdog_periods`` frame periods (at
  least 0.5 s) it destroys the offboard plugin, which ends MAVSDK's resend without
  requesting a mode; the autopilot's offboard-loss failsafe then acts. A frame the session
  deliberately answers without a setpoint (a tick: ArduPilot's own take-off) pauses the
  resend the same way; the next setpoint resumes it. No lockstep: fly the plant in real
  time.
- MAVSDK has no MAVLink 2 signing: the backend sends unsigned (the session records so at
  connect) and refuses to start with ``link.signing_key`` set.
- LOCAL_POSITION_NED arrives without a timestamp in MAVSDK's PositionVelocityNed, and
  MAVSDK's subscriptions call back in no fixed order; it is stamped with the newest
  autopilot time seen on any stream (at most one frame late), so it is never "late"; one that
  comes before any stamped frame is dropped.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading
import time

import numpy as np

from dmrac.companion.config import MAVSDK_CANNOT_SIGN, LinkConfig
from dmrac.companion.link import Link, LinkError
from dmrac.companion.profiles import AutopilotProfile, Mode, VehicleIdentity
from dmrac.companion.telemetry import (
    AttitudeSample,
    CommandAck,
    Event,
    Heartbeat,
    HomePosition,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    StatusText,
    SysStatus,
)
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.urls import LinkUrl
from dmrac.rotations import quaternion_to_euler

TELEMETRY_RATE_HZ = 50.0  # the state streams' rate unless the profile asks for another
#: MAVSDK's autopilot and vehicle kinds as the HEARTBEAT numbers the profiles check
_AUTOPILOTS = {
    "PX4": mavlink2.MAV_AUTOPILOT_PX4,
    "ARDUPILOT": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "GENERIC": mavlink2.MAV_AUTOPILOT_GENERIC,
}
#: MAVSDK's rate setter of each status stream the profiles may ask for
_STATUS_SETTERS = {
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: "set_rate_health",
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: "set_rate_home",
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "set_rate_landed_state",
}
_VEHICLES = {
    "MULTICOPTER": mavlink2.MAV_TYPE_QUADROTOR,
    "FIXED_WING": mavlink2.MAV_TYPE_FIXED_WING,
    "ROVER": mavlink2.MAV_TYPE_GROUND_ROVER,
    "SUBMARINE": mavlink2.MAV_TYPE_SUBMARINE,
}
#: wall seconds. A busy CPU can stall a healthy process for 0.2 s; 0.5 s still stops a dead
#: controller's stream in half of PX4's default COM_OF_LOSS_T (1 s).
MIN_WATCHDOG_S = 0.5


class MavsdkLink(Link):
    def __init__(self, cfg: LinkConfig, watchdog_periods: int = 3):
        if cfg.signing_key:  # the config refuses it too; this backend says so itself
            raise LinkError(f"link.signing_key {cfg.signing_key}: {MAVSDK_CANNOT_SIGN}")
        self.cfg = cfg
        self.profile: AutopilotProfile | None = None
        self.url = LinkUrl.parse(cfg.url)
        self.events: queue.Queue[Event] = queue.Queue()
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="mavsdk", daemon=True)
        self.watchdog_periods = watchdog_periods
        self.streaming = True
        self.watchdog_fired = False
        self._last_call_wall: float | None = None  # the session's last setpoint or tick
        self._resending = False  # a setpoint was given since the last tick
        self._frame_period_s = 1.0 / TELEMETRY_RATE_HZ
        self._t_us = 0  # latest attitude (frame) time
        self._newest_us = 0  # newest autopilot time on any stream
        self._rates = np.zeros(3)
        self._sdk = self._system = self._tel = self._act = self._off = self._param = None
        self._tasks: list = []

    # -- plumbing -----------------------------------------------------------------------

    def _run(self, coro, timeout_s: float | None = None):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    def _spawn(self, coro) -> None:
        asyncio.run_coroutine_threadsafe(coro, self.loop)

    def connect(self, timeout_s: float) -> VehicleIdentity:
        self.thread.start()
        try:
            return self._run(self._connect(timeout_s), timeout_s + 10.0)
        except LinkError:
            raise
        except Exception as exc:
            raise LinkError(f"MAVSDK cannot open {self.url}: {exc}") from None

    def configure(
        self, profile: AutopilotProfile, rates_hz: dict[int, float], timeout_s: float
    ) -> None:
        self.profile = profile
        rate = rates_hz.get(mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, TELEMETRY_RATE_HZ)
        status = {k: v for k, v in rates_hz.items() if k in _STATUS_SETTERS}
        try:
            self._run(self._configure(rate, status, timeout_s), timeout_s + 10.0)
        except LinkError:
            raise
        except Exception as exc:
            raise LinkError(f"MAVSDK cannot set up the telemetry of {self.url}: {exc}") from None

    async def _connect(self, timeout_s: float) -> VehicleIdentity:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        kind = ComponentType.GROUND_STATION if self.cfg.gcs_heartbeat else None
        self._sdk = Mavsdk(
            Configuration.create_with_component_type(kind or ComponentType.COMPANION_COMPUTER)
        )
        await self._sdk.add_any_connection(str(self.url))
        self._system = await self._sdk.first_autopilot(timeout_s=timeout_s)
        if self._system is None:
            raise LinkError(f"no autopilot found by MAVSDK at {self.url} within {timeout_s:g} s")
        self.target = (await self._system.get_system_id(), mavlink2.MAV_COMP_ID_AUTOPILOT1)
        self._tel = TelemetryAsync(self._system)
        self._act = ActionAsync(self._system)
        self._off = OffboardAsync(self._system)
        self._param = ParamAsync(self._system)
        autopilot = (await self._system.autopilot_type()).name
        vehicle = (await self._system.vehicle_type()).name
        return VehicleIdentity(
            _AUTOPILOTS.get(autopilot, mavlink2.MAV_AUTOPILOT_INVALID),
            _VEHICLES.get(vehicle, mavlink2.MAV_TYPE_GENERIC),
        )

    async def _configure(self, rate_hz: float, status: dict[int, float], timeout_s: float) -> None:
        setters = [
            (self._tel.set_rate_attitude_quaternion, rate_hz),
            (self._tel.set_rate_imu, rate_hz),
            (self._tel.set_rate_position_velocity_ned, rate_hz),
        ]
        # where the autopilot streams nothing by itself (ArduPilot), the status streams the
        # session reads too: SYS_STATUS (health), HOME_POSITION, EXTENDED_SYS_STATE
        setters += [(getattr(self._tel, _STATUS_SETTERS[m]), hz) for m, hz in status.items()]
        for setter, hz in setters:
            try:
                await setter(hz)
            except Exception as exc:  # a rate the autopilot refuses is not fatal
                self.events.put(StatusText(f"MAVSDK: set rate failed: {exc}"))
        subs = (
            (self._tel.subscribe_attitude_quaternion(), self._on_attitude),
            (self._tel.subscribe_attitude_angular_velocity_body(), self._on_rates),
            (self._tel.subscribe_imu(), self._on_imu),
            (self._tel.subscribe_position_velocity_ned(), self._on_position),
            (self._tel.subscribe_flight_mode(), self._on_mode),
            (self._tel.subscribe_armed(), self._on_armed),
            (self._tel.subscribe_landed_state(), self._on_landed),
            (self._tel.subscribe_status_text(), self._on_text),
            (self._tel.subscribe_health(), self._on_health),
            (self._tel.subscribe_home(), self._on_home),
        )
        self._mode_name, self._armed = "UNKNOWN", False
        for gen, handler in subs:
            self._tasks.append(asyncio.ensure_future(self._pump(gen, handler)))
        self._tasks.append(asyncio.ensure_future(self._watchdog()))

    async def _pump(self, gen, handler) -> None:
        async for value in gen:
            handler(value)

    # -- telemetry ----------------------------------------------------------------------

    def _on_attitude(self, q) -> None:
        if q.timestamp_us <= self._t_us and self._t_us:
            return
        if self._t_us:
            self._frame_period_s = (
                0.9 * self._frame_period_s + 0.1 * (q.timestamp_us - self._t_us) * 1e-6
            )
        self._t_us = int(q.timestamp_us)
        self._newest_us = max(self._newest_us, self._t_us)
        self.events.put(
            AttitudeSample(
                self._t_us * 1e-6,
                self._t_us // 1000,
                np.array([q.w, q.x, q.y, q.z]),
                self._rates.copy(),
            )
        )

    def _on_rates(self, w) -> None:
        self._rates = np.array([w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s])

    def _on_imu(self, imu) -> None:
        a, g = imu.acceleration_frd, imu.angular_velocity_frd
        self._newest_us = max(self._newest_us, int(imu.timestamp_us))
        self.events.put(
            ImuSample(
                imu.timestamp_us * 1e-6,
                np.array([g.forward_rad_s, g.right_rad_s, g.down_rad_s]),
                np.array([a.forward_m_s2, a.right_m_s2, a.down_m_s2]),
            )
        )

    def _on_position(self, pv) -> None:
        if not self._newest_us:
            return  # no autopilot time seen yet to place it at; the next one comes in a period
        p, v = pv.position, pv.velocity
        self.events.put(
            PositionSample(
                self._newest_us * 1e-6,
                np.array([p.north_m, p.east_m, p.down_m]),
                np.array([v.north_m_s, v.east_m_s, v.down_m_s]),
            )
        )

    def _heartbeat_event(self) -> None:
        self.events.put(Heartbeat(None, self._armed, self._mode_name))

    def _on_mode(self, mode) -> None:
        self._mode_name = mode.name
        self._heartbeat_event()

    def _on_armed(self, armed) -> None:
        self._armed = bool(armed)
        self._heartbeat_event()

    def _on_landed(self, state) -> None:
        if state.name != "UNKNOWN":  # an autopilot without a land detector says nothing
            self.events.put(LandedState(state.name == "ON_GROUND"))

    def _on_text(self, text) -> None:
        self.events.put(StatusText(str(text.text)))

    def _on_health(self, health) -> None:
        self.events.put(SysStatus(bool(health.is_armable)))

    def _on_home(self, home) -> None:
        """MAVSDK reports home geodetic; the local frame's origin is not known here, so the
        event says only that there is one (position NaN)."""
        self.events.put(HomePosition(np.full(3, np.nan)))

    def poll(self, timeout_s: float) -> list[Event]:
        out: list[Event] = []
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                ev = self.events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return out
            out.append(ev)
            if isinstance(ev, AttitudeSample):
                return out

    # -- commands -----------------------------------------------------------------------

    async def _call(self, command: int, coro) -> None:
        try:
            await coro
            self.events.put(CommandAck(command, mavlink2.MAV_RESULT_ACCEPTED))
        except Exception as exc:  # ActionError / OffboardError: reported, the session decides
            self.events.put(StatusText(f"MAVSDK: {exc}"))
            self.events.put(CommandAck(command, mavlink2.MAV_RESULT_FAILED))

    def arm(self, arm: bool) -> None:
        call = self._act.arm() if arm else self._act.disarm()
        self._spawn(self._call(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, call))

    def request_mode(self, mode: Mode) -> None:
        if mode == Mode.OFFBOARD:  # MAVSDK enters PX4's OFFBOARD / ArduPilot's GUIDED

            async def start():
                if self._off is None:
                    from mavsdk.asyncio.plugins.offboard import OffboardAsync

                    self._off = OffboardAsync(self._system)
                await self._off.start()

            self._spawn(self._call(mavlink2.MAV_CMD_DO_SET_MODE, start()))
            return
        calls = {Mode.LAND: self._act.land, Mode.RETURN: self._act.return_to_launch}
        call = calls.get(mode, self._act.hold)()
        self._spawn(self._call(mavlink2.MAV_CMD_DO_SET_MODE, call))

    def takeoff(self, height_m: float) -> None:
        async def go():
            await self._act.set_takeoff_altitude(float(height_m))
            await self._act.takeoff()

        self._spawn(self._call(mavlink2.MAV_CMD_NAV_TAKEOFF, go()))

    def request_param(self, name: str) -> None:
        async def get():
            try:
                try:
                    value = float(await self._param.get_param_float(name))
                except Exception:  # an integer parameter: MAVSDK checks the type
                    value = float(await self._param.get_param_int(name))
                self.events.put(ParamValue(name, value))
            except Exception as exc:
                self.events.put(StatusText(f"MAVSDK: param {name}: {exc}"))

        self._spawn(get())

    def set_param(self, name: str, value: float) -> None:
        async def put():
            try:
                if float(value).is_integer():
                    try:
                        await self._param.set_param_int(name, int(value))
                    except Exception:  # a float parameter: MAVSDK checks the type
                        await self._param.set_param_float(name, float(value))
                else:
                    await self._param.set_param_float(name, float(value))
                self.events.put(ParamValue(name, float(value)))
            except Exception as exc:
                self.events.put(StatusText(f"MAVSDK: set param {name}: {exc}"))

        self._spawn(put())

    # -- setpoints and the watchdog -----------------------------------------------------

    def send_rates(self, time_boot_ms: int, rates_rad_s: np.ndarray, thrust: float) -> None:
        from mavsdk.asyncio.plugins.offboard import AttitudeRate

        p, q, r = (math.degrees(float(v)) for v in rates_rad_s)
        self._setpoint(lambda off: off.set_attitude_rate(AttitudeRate(p, q, r, float(thrust))))

    def send_attitude(self, time_boot_ms: int, q_wxyz: np.ndarray, thrust: float) -> None:
        from mavsdk.asyncio.plugins.offboard import Attitude

        roll, pitch, yaw = (math.degrees(v) for v in quaternion_to_euler(np.asarray(q_wxyz)))
        self._setpoint(lambda off: off.set_attitude(Attitude(roll, pitch, yaw, float(thrust))))

    def send_position(
        self,
        time_boot_ms: int,
        position_m: np.ndarray,
        velocity_m_s: np.ndarray,
        accel_m_s2: np.ndarray,
        yaw_rad: float,
    ) -> None:
        from mavsdk.asyncio.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

        yaw_deg = math.degrees(float(yaw_rad))
        p, v, a = ([float(x) for x in vec] for vec in (position_m, velocity_m_s, accel_m_s2))
        target = (PositionNedYaw(*p, yaw_deg), VelocityNedYaw(*v, yaw_deg), AccelerationNed(*a))
        self._setpoint(lambda off: off.set_position_velocity_acceleration_ned(*target))

    def _setpoint(self, make) -> None:
        if not self.streaming:
            return
        self._last_call_wall = time.monotonic()
        self._resending = True

        async def send():
            if not self.streaming:
                return
            if self._off is None:  # paused by a tick: a new plugin resumes the stream
                from mavsdk.asyncio.plugins.offboard import OffboardAsync

                self._off = OffboardAsync(self._system)
            try:
                await make(self._off)
            except Exception as exc:
                self.events.put(StatusText(f"MAVSDK: setpoint: {exc}"))

        self._spawn(send())

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(0.02)
            last = self._last_call_wall
            limit = max(MIN_WATCHDOG_S, self.watchdog_periods * self._frame_period_s)
            if self.streaming and last is not None and time.monotonic() - last > limit:
                self.watchdog_fired = True
                self.events.put(
                    StatusText(f"watchdog: no setpoint for {limit:.2f} s, stream stopped")
                )
                self._stop_offboard()

    def _pause_resend(self) -> None:
        """End MAVSDK's resend of the last setpoint without ending the stream: the next
        setpoint makes a new offboard plugin (destroying one is what stops its resend)."""
        self._resending = False
        if self._off is not None:
            self._off.destroy()
            self._off = None

    def _stop_offboard(self) -> None:
        """End MAVSDK's 20 Hz resend of the last setpoint for good."""
        self.streaming = False
        self._pause_resend()

    def tick(self, time_boot_ms: int) -> None:
        """A frame the session answers with no setpoint: no lockstep through MAVSDK (it
        stamps setpoints with its own clock), but MAVSDK must not go on re-sending the last
        setpoint either (ArduPilot's GUIDED would leave its own take-off for it)."""
        self._last_call_wall = time.monotonic()
        if self._resending:
            self._resending = False
            self.loop.call_soon_threadsafe(self._pause_resend)

    def heartbeat(self) -> None:
        """MAVSDK sends the companion's HEARTBEAT itself."""

    def signing_status(self) -> str:
        return "unavailable: MAVSDK has no MAVLink 2 signing, what this backend sends is unsigned"

    def stop_stream(self) -> None:
        self.loop.call_soon_threadsafe(self._stop_offboard)

    def close(self) -> None:
        if not self.thread.is_alive():
            return

        async def shutdown():
            for task in self._tasks:
                task.cancel()
            self._stop_offboard()
            if self._sdk is not None:
                self._sdk.destroy()

        try:
            self._run(shutdown(), 10.0)
        except Exception as exc:  # closing must never mask the flight's own outcome
            print(f"MAVSDK shutdown: {exc}")
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5.0)
