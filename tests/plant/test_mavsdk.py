"""MAVSDK conformance: the real MAVSDK client (``mavsdk.asyncio``, 4.x) flies the plant.

One flight over UDP loopback in real time (MAVSDK stamps setpoints with its own clock, so no
lockstep) covers the whole sequence: connect, health, telemetry, arm, takeoff, offboard with
each setpoint type (entered MAVSDK's canonical way: ``set_position_ned`` then ``start()`` at
once, which PX4 accepts), offboard stop to HOLD, land, disarm. The flight runs once per module
(the ``flight`` fixture), recording each step's outcome; ``test_step[<name>]`` then reports
every step on its own, so a failure names the step and says why. A step that fails aborts the
steps that need it ("not reached"). Positions are checked on the plant's truth
(``plant.sim.state``), attitudes on the truth where it has them, else on telemetry.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from tests.support import free_udp_port, make_plant

STEPS = [
    "connect",
    "health",
    "telemetry_attitude",
    "telemetry_position_velocity_ned",
    "telemetry_armed",
    "telemetry_flight_mode",
    "telemetry_landed_state",
    "telemetry_home",
    "telemetry_battery",
    "takeoff_altitude_param",
    "arm",
    "takeoff",
    "offboard_start_position_ned",
    "offboard_velocity_ned",
    "offboard_attitude",
    "offboard_attitude_rate",
    "offboard_stop_hold",
    "land",
    "disarm",
]
# Steps whose failure leaves nothing sensible to do after them.
CRITICAL = {"connect", "arm", "takeoff", "offboard_start_position_ned", "land"}

TAKEOFF_ALT_M = 3.0  # set through MIS_TAKEOFF_ALT (default 2.5) to see the param path work
POSITION_TOL_M = 0.3
FLIGHT_BUDGET_S = 150.0  # the whole flight, every step's waits included
HOME = (47.397742, 8.545594, 488.0)  # the plant's default home (PX4 SITL's), calm scenario
#: one real-time flight of about a minute
#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(__name__)]


class StepFailed(AssertionError):
    pass


def check(cond: bool, msg: str) -> None:
    if not cond:
        raise StepFailed(msg)


@dataclass
class Telemetry:
    """Latest values of the background subscriptions (written on the event loop)."""

    euler: Any = None
    rates: Any = None
    pv: Any = None
    mode: Any = None
    landed: Any = None
    armed: Any = None
    counts: dict[str, int] = field(default_factory=dict)


class Flight:
    def __init__(self, plant, port: int):
        self.plant = plant
        self.port = port
        self.results: dict[str, str | None] = {}
        self.log: list[str] = []
        self.tel = Telemetry()
        self.t0 = time.monotonic()

    # -- truth -------------------------------------------------------------------------
    def state(self):
        return self.plant.sim.state

    def pos(self) -> np.ndarray:
        return np.array(self.state().position_ned_m, dtype=float)

    def to_local(self, true_ned) -> np.ndarray:
        """The true NED point in the autopilot's local frame (its origin offset at rest)."""
        return np.asarray(true_ned, dtype=float) + [0.0, 0.0, self.plant.local_z_offset_m]

    def truth_euler_deg(self) -> np.ndarray | None:
        e = getattr(self.state(), "euler_rad", None)
        return None if e is None else np.degrees(np.array(e, dtype=float))

    def truth_rates_deg_s(self) -> np.ndarray | None:
        w = getattr(self.state(), "omega_body_rad_s", None)
        return None if w is None else np.degrees(np.array(w, dtype=float))

    def euler_deg(self) -> np.ndarray:
        e = self.truth_euler_deg()
        if e is not None:
            return e
        t = self.tel.euler
        return np.array([t.roll_deg, t.pitch_deg, t.yaw_deg])

    def rates_deg_s(self) -> np.ndarray:
        w = self.truth_rates_deg_s()
        if w is not None:
            return w
        r = self.tel.rates
        return np.degrees([r.roll_rad_s, r.pitch_rad_s, r.yaw_rad_s])

    def note(self, text: str) -> None:
        self.log.append(f"{time.monotonic() - self.t0:6.1f}s {text}")


async def first(gen, pred: Callable[[Any], bool] = lambda v: True, timeout: float = 5.0):
    """First value of async generator ``gen`` that satisfies ``pred``; closes ``gen``."""
    last = None
    async with contextlib.aclosing(gen):

        async def scan():
            nonlocal last
            async for v in gen:
                last = v
                if pred(v):
                    return v

        try:
            return await asyncio.wait_for(scan(), timeout)
        except TimeoutError:
            raise StepFailed(f"no matching value within {timeout:.0f} s; last: {last}") from None


async def until(cond: Callable[[], bool], timeout: float, what: str, hold_s: float = 0.0):
    """Poll ``cond`` at 20 Hz until it has held for ``hold_s``; StepFailed after ``timeout``."""
    end = time.monotonic() + timeout
    since = None
    while time.monotonic() < end:
        if cond():
            since = since or time.monotonic()
            if time.monotonic() - since >= hold_s:
                return
        else:
            since = None
        await asyncio.sleep(0.05)
    raise StepFailed(f"{what}: not within {timeout:.0f} s")


async def fly(fl: Flight) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import (
        Attitude,
        AttitudeRate,
        OffboardAsync,
        PositionNedYaw,
        VelocityNedYaw,
    )
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    aborted: str | None = None
    tasks: list[asyncio.Task] = []
    ctx: dict[str, Any] = {}

    async def step(name: str, body, timeout: float = 30.0):
        nonlocal aborted
        assert name in STEPS, name
        if aborted is not None:
            fl.results[name] = f"not reached: {aborted}"
            return
        fl.note(f"step {name}")
        try:
            await asyncio.wait_for(body(), timeout)
            fl.results[name] = None
        except TimeoutError:
            fl.results[name] = f"step timed out after {timeout:.0f} s"
        except StepFailed as exc:
            fl.results[name] = str(exc)
        except Exception as exc:  # a MAVSDK error (ActionError, OffboardError, ...)
            fl.results[name] = f"{type(exc).__name__}: {exc}"
        if fl.results[name] is not None:
            fl.note(f"FAILED {name}: {fl.results[name]}")
            if name in CRITICAL:
                aborted = f"step {name!r} failed ({fl.results[name]})"

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{fl.port}")
        fl.plant.start()

        async def connect():
            system = await sdk.first_autopilot(timeout_s=15.0)
            check(system is not None, "first_autopilot(15 s) found no autopilot")
            check(await system.has_autopilot(), "system has no autopilot component")
            ctx["system"] = system
            ctx["tel"] = TelemetryAsync(system)
            ctx["act"] = ActionAsync(system)
            ctx["off"] = OffboardAsync(system)
            ctx["param"] = ParamAsync(system)

        await step("connect", connect, 20)
        if aborted:
            for name in STEPS:
                fl.results.setdefault(name, f"not reached: {aborted}")
            return
        tel, act, off, prm = ctx["tel"], ctx["act"], ctx["off"], ctx["param"]

        # background cache for the control waits
        def keep(attr: str, gen):
            async def run():
                async for v in gen:
                    setattr(fl.tel, attr, v)
                    fl.tel.counts[attr] = fl.tel.counts.get(attr, 0) + 1

            tasks.append(asyncio.ensure_future(run()))

        keep("euler", tel.subscribe_attitude_euler())
        keep("rates", tel.subscribe_attitude_angular_velocity_body())
        keep("pv", tel.subscribe_position_velocity_ned())
        keep("mode", tel.subscribe_flight_mode())
        keep("landed", tel.subscribe_landed_state())
        keep("armed", tel.subscribe_armed())

        async def health():
            def all_ok(h):
                return (
                    h.is_gyrometer_calibration_ok
                    and h.is_accelerometer_calibration_ok
                    and h.is_magnetometer_calibration_ok
                    and h.is_local_position_ok
                    and h.is_global_position_ok
                    and h.is_home_position_ok
                    and h.is_armable
                )

            await first(tel.subscribe_health(), all_ok, timeout=15)

        await step("health", health, 20)

        async def t_attitude():
            q = await first(tel.subscribe_attitude_quaternion())
            norm = math.sqrt(q.w**2 + q.x**2 + q.y**2 + q.z**2)
            check(abs(norm - 1.0) < 0.01, f"attitude quaternion norm {norm:.4f} != 1 ({q})")
            e = await first(tel.subscribe_attitude_euler())
            check(
                abs(e.roll_deg) < 5 and abs(e.pitch_deg) < 5,
                f"on the ground, roll/pitch should be ~0: {e}",
            )

        async def t_pv():
            pv = await first(tel.subscribe_position_velocity_ned())
            p = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            v = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
            truth = fl.to_local(fl.pos())
            check(
                np.linalg.norm(p - truth) < 0.5,
                f"position_velocity_ned {p.round(3)} far from truth {truth.round(3)} (local)",
            )
            check(np.linalg.norm(v) < 0.5, f"at rest, velocity should be ~0: {v.round(3)}")

        async def t_armed():
            armed = await first(tel.subscribe_armed())
            check(armed is False, f"armed on the ground before arming: {armed}")

        async def t_mode():
            mode = await first(tel.subscribe_flight_mode())
            check(mode != FlightMode.UNKNOWN, f"flight mode not decoded: {mode!r}")

        async def t_landed():
            ls = await first(tel.subscribe_landed_state())
            check(ls == LandedState.ON_GROUND, f"landed_state before takeoff: {ls!r}")

        async def t_home():
            h = await first(tel.subscribe_home(), timeout=6)
            check(
                abs(h.latitude_deg - HOME[0]) < 1e-4 and abs(h.longitude_deg - HOME[1]) < 1e-4,
                f"home lat/lon {h.latitude_deg}, {h.longitude_deg} != {HOME[:2]}",
            )
            check(abs(h.absolute_altitude_m - HOME[2]) < 2.0, f"home altitude {h}")

        async def t_battery():
            b = await first(tel.subscribe_battery(), timeout=6)
            check(b.voltage_v > 5.0, f"battery voltage implausible: {b}")
            check(0.0 < b.remaining_percent <= 100.0, f"battery remaining_percent: {b}")

        await step("telemetry_attitude", t_attitude, 10)
        await step("telemetry_position_velocity_ned", t_pv, 10)
        await step("telemetry_armed", t_armed, 10)
        await step("telemetry_flight_mode", t_mode, 10)
        await step("telemetry_landed_state", t_landed, 10)
        await step("telemetry_home", t_home, 10)
        await step("telemetry_battery", t_battery, 10)

        async def takeoff_param():
            await act.set_takeoff_altitude(TAKEOFF_ALT_M)
            got = await act.get_takeoff_altitude()
            check(abs(got - TAKEOFF_ALT_M) < 1e-3, f"MIS_TAKEOFF_ALT reads {got} after set")

        await step("takeoff_altitude_param", takeoff_param, 15)

        # the hover thrust the attitude steps start from (PX4's MPC_THR_HOVER if there)
        try:
            ctx["hover"] = await asyncio.wait_for(prm.get_param_float("MPC_THR_HOVER"), 4)
        except Exception:
            ctx["hover"] = 0.5
        fl.note(f"hover thrust guess {ctx['hover']:.3f}")

        async def arm():
            await act.arm()
            await until(lambda: fl.tel.armed is True, 5, "telemetry armed after arm()")

        await step("arm", arm, 15)

        async def takeoff():
            try:
                alt = await act.get_takeoff_altitude()
            except Exception:
                alt = TAKEOFF_ALT_M
            await act.takeoff()
            await until(
                lambda: fl.tel.mode == FlightMode.TAKEOFF or -fl.pos()[2] > 0.3,
                5,
                "TAKEOFF mode or climb after takeoff()",
            )
            await until(
                lambda: abs(-fl.pos()[2] - alt) < 0.3 and fl.tel.mode == FlightMode.HOLD,
                25,
                f"truth altitude within 0.3 m of MIS_TAKEOFF_ALT={alt} m and HOLD "
                f"(altitude {-fl.pos()[2]:.2f} m, mode {fl.tel.mode!r})",
                hold_s=0.5,
            )
            check(fl.tel.landed == LandedState.IN_AIR, f"landed_state in air: {fl.tel.landed!r}")

        await step("takeoff", takeoff, 35)

        def yaw_deg() -> float:
            return float(fl.euler_deg()[2])

        async def set_then_start(set_first):
            # MAVSDK's canonical entry: one setpoint, then start() at once. PX4 takes it:
            # a setpoint younger than COM_OF_LOSS_T is all OFFBOARD needs.
            await set_first()
            await off.start()
            await until(lambda: fl.tel.mode == FlightMode.OFFBOARD, 3, "heartbeat shows OFFBOARD")
            check(await off.is_active(), "offboard.is_active() false after start")

        async def offb_position():
            p0 = fl.to_local(fl.pos())
            target = np.array([p0[0] + 2.0, p0[1] - 1.0, -4.0])  # local frame
            expected = target - [0.0, 0.0, fl.plant.local_z_offset_m]  # true frame
            yaw = yaw_deg()
            ctx["yaw"] = yaw
            sp = PositionNedYaw(*map(float, target), yaw)
            await set_then_start(lambda: off.set_position_ned(sp))
            await until(
                lambda: np.linalg.norm(fl.pos() - expected) < POSITION_TOL_M,
                20,
                f"truth within {POSITION_TOL_M} m of {expected.round(2)} for 1 s "
                f"(now {fl.pos().round(2)})",
                hold_s=1.0,
            )

        await step("offboard_start_position_ned", offb_position, 35)

        async def offb_velocity():
            p0 = fl.pos()
            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, ctx["yaw"]))
            await asyncio.sleep(3.0)
            d = fl.pos() - p0
            check(d[0] > 1.5, f"north displacement after 3 s at 1 m/s: {d.round(2)}")
            check(abs(d[1]) < 0.5 and abs(d[2]) < 0.5, f"drift off the north axis: {d.round(2)}")
            v = getattr(fl.state(), "velocity_ned_m_s", None)
            if v is None:
                pv = fl.tel.pv
                v = [pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s]
            v = np.array(v, dtype=float)
            check(abs(v[0] - 1.0) < 0.3, f"north velocity {v.round(2)} not ~1 m/s")
            check(fl.tel.mode == FlightMode.OFFBOARD, f"left OFFBOARD: {fl.tel.mode!r}")

        await step("offboard_velocity_ned", offb_velocity, 15)

        async def hold_altitude_loop(make_sp, duration_s: float, z_ref: float):
            """Send ``make_sp(thrust)`` at 20 Hz with a small PI thrust loop on altitude."""
            hover, integ = ctx["hover"], 0.0
            end = time.monotonic() + duration_s
            while time.monotonic() < end:
                z = fl.pos()[2]
                v = getattr(fl.state(), "velocity_ned_m_s", None)
                vz = float(v[2]) if v is not None else float(fl.tel.pv.velocity.down_m_s)
                integ += 0.05 * (z - z_ref) * 0.05
                thrust = min(0.9, max(0.1, hover + 0.08 * vz + 0.05 * (z - z_ref) + integ))
                await make_sp(thrust)
                await asyncio.sleep(0.05)

        async def offb_attitude():
            roll, pitch, yaw = 10.0, -6.0, ctx["yaw"]
            z_ref = fl.pos()[2]
            seen = []

            async def sp(thrust):
                await off.set_attitude(Attitude(roll, pitch, yaw, thrust))
                seen.append(fl.euler_deg())

            await hold_altitude_loop(sp, 2.0, z_ref)
            e = np.array(seen[-10:]).mean(axis=0)  # the last 0.5 s
            check(
                abs(e[0] - roll) < 3.0 and abs(e[1] - pitch) < 3.0,
                f"attitude roll/pitch {e[:2].round(1)} deg, asked ({roll}, {pitch})",
            )
            dyaw = (e[2] - yaw + 180.0) % 360.0 - 180.0
            check(abs(dyaw) < 5.0, f"yaw {e[2]:.1f} deg, asked {yaw:.1f}")
            check(fl.tel.mode == FlightMode.OFFBOARD, f"left OFFBOARD: {fl.tel.mode!r}")

        await step("offboard_attitude", offb_attitude, 10)

        async def offb_attitude_rate():
            z_ref = fl.pos()[2]
            rates, yaws = [], []

            async def sp(thrust):
                await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, thrust))
                rates.append(fl.rates_deg_s())
                yaws.append(fl.euler_deg()[2])

            # level off first (rates 0 alone keep the tilt the attitude step left)
            await hold_altitude_loop(
                lambda t: off.set_attitude(Attitude(0.0, 0.0, yaw_deg(), t)), 1.0, z_ref
            )
            await hold_altitude_loop(sp, 2.5, z_ref)
            r = np.array(rates[-20:]).mean(axis=0)  # the last 1 s
            check(abs(r[2] - 30.0) < 8.0, f"yaw rate {r[2]:.1f} deg/s, asked 30")
            check(
                abs(r[0]) < 8.0 and abs(r[1]) < 8.0,
                f"roll/pitch rates {r[:2].round(1)} deg/s, asked 0",
            )
            turned = (yaws[-1] - yaws[len(yaws) // 5] + 180.0) % 360.0 - 180.0
            check(30.0 < turned < 90.0, f"yaw turned {turned:.1f} deg in 2 s at 30 deg/s")
            e = fl.euler_deg()
            check(abs(e[0]) < 15 and abs(e[1]) < 15, f"tilted while rotating: {e.round(1)}")

        await step("offboard_attitude_rate", offb_attitude_rate, 12)

        async def offb_stop():
            # back to a position setpoint here, then leave offboard
            p = fl.to_local(fl.pos())
            sp = PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), yaw_deg())
            await off.set_position_ned(sp)
            await asyncio.sleep(2.0)
            await off.stop()
            await until(lambda: fl.tel.mode == FlightMode.HOLD, 3, "HOLD after offboard.stop()")
            check(not await off.is_active(), "offboard.is_active() true after stop")
            p1 = fl.pos()
            await asyncio.sleep(1.0)
            drift = np.linalg.norm(fl.pos() - p1)
            check(drift < 0.5, f"HOLD drifted {drift:.2f} m in 1 s")

        await step("offboard_stop_hold", offb_stop, 15)

        async def land():
            await act.land()
            await until(lambda: fl.tel.mode == FlightMode.LAND, 3, "LAND mode after land()")
            await until(
                lambda: fl.tel.landed == LandedState.ON_GROUND,
                40,
                f"landed_state ON_GROUND (altitude {-fl.pos()[2]:.2f} m, {fl.tel.landed!r})",
            )
            check(-fl.pos()[2] < 0.2, f"truth altitude after touchdown {-fl.pos()[2]:.2f} m")

        await step("land", land, 45)

        async def disarm():
            await act.disarm()
            await until(lambda: fl.tel.armed is False, 4, "telemetry disarmed after disarm()")

        await step("disarm", disarm, 10)

        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        fl.note(f"telemetry counts {fl.tel.counts}")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("mavsdk_flight")
    port = free_udp_port()
    plant = make_plant(
        "calm", links=[f"udpout://127.0.0.1:{port}"], clock="realtime", run_dir=run_dir
    )
    fl = Flight(plant, port)
    error: list[BaseException] = []

    def runner():
        try:
            asyncio.run(asyncio.wait_for(fly(fl), FLIGHT_BUDGET_S))
        except BaseException as exc:  # noqa: BLE001 - reported through the steps
            error.append(exc)

    # own thread: the flight gets a fresh event loop whatever pytest's plugins do
    th = threading.Thread(target=runner, name="mavsdk-flight", daemon=True)
    try:
        th.start()
        th.join(FLIGHT_BUDGET_S + 15)
    finally:
        plant.stop()
    why = f"flight ended early: {error[0]!r}" if error else "flight did not reach this step"
    for name in STEPS:
        fl.results.setdefault(name, why)
    yield fl


@pytest.mark.timeout(200)
@pytest.mark.parametrize("name", STEPS)
def test_step(flight, name):
    result = flight.results[name]
    assert result is None, f"{name}: {result}\nflight log:\n" + "\n".join(flight.log)
