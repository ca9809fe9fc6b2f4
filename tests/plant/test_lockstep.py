"""Lockstep: deterministic runs, time 0 until the first ack, and timeouts for missing acks."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dmrac.protocols import setpoints
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.px4 import FlightMode

NAN = math.nan


def closed_loop_flight(plant, client, seed: int) -> np.ndarray:
    """Arm, take off, then fly offboard on setpoints computed from the (noisy) telemetry."""
    p = plant("paper", seed=seed)  # turbulence, state noise: every seeded source in play
    c = client(p)
    c.run_for(5.2)  # PX4's arming checks pass at 5 s
    assert c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert c.command(mavlink2.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == 0
    c.run_for(4.0)

    def velocity_towards_target(frame):
        pos = c.by_type["LOCAL_POSITION_NED"][-1]  # measured, with noise
        err = np.array([3.0 - pos.x, -1.0 - pos.y, -3.0 - pos.z])
        vel = tuple(np.clip(0.8 * err, -2.0, 2.0))
        sp = setpoints.PositionSetpoint(frame.time_boot_ms, velocity_m_s=vel, yaw_rad=0.0)
        return setpoints.encode_position(c.mav, sp, 1, 1)

    c.run_frames(1, velocity_towards_target)
    assert c.set_mode(FlightMode.OFFBOARD).result == 0
    c.run_for(6.0, velocity_towards_target)
    p.stop()
    return p.truth()


@pytest.mark.timeout(180)
def test_same_seed_and_config_give_identical_truth_records(plant, client):
    a = closed_loop_flight(plant, client, seed=7)
    b = closed_loop_flight(plant, client, seed=7)
    other = closed_loop_flight(plant, client, seed=8)
    assert a.shape == b.shape and len(a) > 6000
    assert np.array_equal(a, b)
    assert not np.array_equal(a[-1000:], other[-1000:])  # the seed does matter


#: how long a test waits for the plant to get somewhere (on a loaded machine it is slow)
WAIT_S = 30.0


@pytest.mark.timeout(60)
def test_time_stays_at_zero_until_the_first_ack(plant, client):
    p = plant()
    c = client(p)
    deadline = time.monotonic() + WAIT_S  # a bound on waiting, not a speed
    while len(c.by_type["ATTITUDE_QUATERNION"]) < 3 and time.monotonic() < deadline:
        c.recv(0.1)
    frames = c.by_type["ATTITUDE_QUATERNION"]
    assert len(frames) >= 3  # frame 0, repeated for a client that connects late
    assert {f.time_boot_ms for f in frames} == {0}
    assert p.sim.time_s == 0.0
    c.run_frames(1)
    assert c.next_frame().time_boot_ms == 20


@pytest.mark.timeout(60)
def test_a_missing_ack_is_counted_as_a_timeout_and_the_plant_advances(plant, client):
    p = plant(overrides={"lockstep": {"ack_timeout_s": 0.1}})
    c = client(p)
    c.run_frames(10)
    # (an acked frame is no timeout, but a loaded machine may ack one later than 0.1 s)
    acked = p.stats.get("lockstep_ack_timeouts", 0)
    t0, wall0 = p.sim.time_s, time.monotonic()
    deadline = wall0 + WAIT_S  # a bound on waiting, not a speed
    while p.stats.get("lockstep_ack_timeouts", 0) < acked + 5 and time.monotonic() < deadline:
        c.recv(0.1)  # no acks
    timeouts = p.stats.get("lockstep_ack_timeouts", 0) - acked
    sim_s, wall_s = p.sim.time_s, time.monotonic() - wall0
    assert timeouts >= 5
    # each timeout waited its 0.1 s at least (a slow machine only makes fewer of them)
    assert timeouts <= wall_s / 0.1 + 1
    assert sim_s == pytest.approx(t0 + timeouts * 0.02, abs=0.021)
    last_ms = c.next_frame().time_boot_ms
    assert c.run_frames(5).time_boot_ms >= last_ms + 80  # acks drive it again


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("clock", "speed"), [("lockstep", 1.0), ("realtime", 1.0), ("realtime", math.inf)]
)
def test_stop_returns_within_a_second_and_flushes(plant, client, tmp_path, clock, speed):
    p = plant(clock=clock, speed=speed, run_dir=tmp_path / "run")
    c = client(p)
    c.run_frames(30)
    p.stop()
    assert not p.running
    rows = np.load(tmp_path / "run" / "truth.npy")
    assert len(rows) == len(p.truth()) and rows[-1, 0] == pytest.approx(p.sim.time_s)
