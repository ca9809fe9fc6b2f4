"""Offboard setpoints: type masks, builders and validating parsers.

SET_ATTITUDE_TARGET (attitude quaternion and/or body rates + normalized thrust 0..1) and
SET_POSITION_TARGET_LOCAL_NED (position / velocity / acceleration / yaw / yaw rate, each
used or ignored by ``type_mask``). Ignored components are NaN in the parsed setpoints, so
a consumer can tell "not commanded" from a value. Parsing rejects what an autopilot must
not act on (non-finite used fields, a zero-norm quaternion where attitude is used, thrust
outside 0..1, a frame the caller does not support, FORCE with an acceleration in use, as
PX4 and ArduPilot both refuse it) with a :class:`SetpointError` naming the field and the
value. How the used fields combine (per axis or per vector, body frames) is the
autopilot's business, not the parser's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dmrac.protocols.mavlink import mavlink2

# SET_ATTITUDE_TARGET.type_mask bits (ATTITUDE_TARGET_TYPEMASK)
ATT_IGNORE_ROLL_RATE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
ATT_IGNORE_PITCH_RATE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
ATT_IGNORE_YAW_RATE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
ATT_IGNORE_RATES = ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE | ATT_IGNORE_YAW_RATE
ATT_IGNORE_THRUST = mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ATT_IGNORE_ATTITUDE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

# SET_POSITION_TARGET_LOCAL_NED.type_mask bits (POSITION_TARGET_TYPEMASK)
POS_IGNORE = (1, 2, 4)
VEL_IGNORE = (8, 16, 32)
ACC_IGNORE = (64, 128, 256)
POS_FORCE_SET = mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
POS_IGNORE_YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
POS_IGNORE_YAW_RATE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
POS_IGNORE_ALL = sum(POS_IGNORE) + sum(VEL_IGNORE) + sum(ACC_IGNORE)

FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
FRAME_LOCAL_OFFSET_NED = mavlink2.MAV_FRAME_LOCAL_OFFSET_NED
FRAME_BODY_NED = mavlink2.MAV_FRAME_BODY_NED
FRAME_BODY_OFFSET_NED = mavlink2.MAV_FRAME_BODY_OFFSET_NED
#: the frames PX4's receiver takes (ArduCopter also takes the two OFFSET frames)
SUPPORTED_FRAMES = (FRAME_LOCAL_NED, FRAME_BODY_NED)

_NAN3 = (math.nan, math.nan, math.nan)


class SetpointError(ValueError):
    """A setpoint that must be rejected; the message names the field and its value."""


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Body-to-NED attitude and/or FRD body rates with normalized collective thrust
    (NaN: THROTTLE_IGNORE set).

    ``q_wxyz`` is None when the attitude is ignored (else normalized; ``q_norm`` is the
    norm it arrived with); a NaN body-rate component is ignored.
    """

    time_boot_ms: int
    thrust: float
    q_wxyz: tuple[float, float, float, float] | None = None
    body_rates_rad_s: tuple[float, float, float] = _NAN3
    q_norm: float = 1.0


@dataclass(frozen=True)
class PositionSetpoint:
    """Local NED position/velocity/acceleration target; NaN components are not commanded.

    ``frame`` is the MAV_FRAME it arrived in; ``type_mask`` the raw mask (autopilots
    differ in how they combine the bits of one vector).
    """

    time_boot_ms: int
    frame: int = FRAME_LOCAL_NED
    position_m: tuple[float, float, float] = _NAN3
    velocity_m_s: tuple[float, float, float] = _NAN3
    accel_m_s2: tuple[float, float, float] = _NAN3
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    type_mask: int = 0


def _vec(values) -> tuple[float, float, float]:
    return tuple(float(v) for v in values)  # type: ignore[return-value]


def _masked(msg, name: str, mask: int, bits, fields) -> tuple[float, ...]:
    """``msg``'s ``fields``, NaN where ``mask`` has the field's ignore bit; a used field that
    is not finite is a SetpointError naming ``name.field``."""
    out = []
    for bit, field in zip(bits, fields, strict=True):
        value = float(getattr(msg, field))
        if mask & bit:
            out.append(math.nan)
        elif not math.isfinite(value):
            raise SetpointError(f"{name}.{field}: not finite ({value})")
        else:
            out.append(value)
    return tuple(out)


def _used(value: float) -> bool:
    return not math.isnan(value)


def encode_attitude(
    mav: mavlink2.MAVLink, sp: AttitudeSetpoint, target_system: int, target_component: int
) -> mavlink2.MAVLink_set_attitude_target_message:
    mask = 0
    for bit, rate in zip(
        (ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE),
        sp.body_rates_rad_s,
        strict=True,
    ):
        if not _used(rate):
            mask |= bit
    q = sp.q_wxyz
    if q is None:
        mask |= ATT_IGNORE_ATTITUDE
        q = (0.0, 0.0, 0.0, 0.0)
    rates = [r if _used(r) else 0.0 for r in sp.body_rates_rad_s]
    return mav.set_attitude_target_encode(
        sp.time_boot_ms, target_system, target_component, mask, list(q), *rates, sp.thrust
    )


def parse_attitude(msg) -> AttitudeSetpoint:
    """SET_ATTITUDE_TARGET -> AttitudeSetpoint, or SetpointError."""
    mask = int(msg.type_mask)
    name = "SET_ATTITUDE_TARGET"
    q = None
    norm = 1.0
    if not mask & ATT_IGNORE_ATTITUDE:
        q = tuple(float(v) for v in msg.q)
        if not all(math.isfinite(v) for v in q):
            raise SetpointError(f"{name}.q: not finite {list(q)}")
        norm = math.sqrt(sum(v * v for v in q))
        if norm < 1e-6:
            raise SetpointError(f"{name}.q: zero-norm quaternion {list(q)} with attitude in use")
        q = tuple(v / norm for v in q)
    rates = _masked(
        msg,
        name,
        mask,
        (ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE),
        ("body_roll_rate", "body_pitch_rate", "body_yaw_rate"),
    )
    if q is None and all(math.isnan(r) for r in rates):
        raise SetpointError(f"{name}.type_mask: {mask} ignores both attitude and body rates")
    thrust = float(msg.thrust)
    if mask & ATT_IGNORE_THRUST:
        thrust = math.nan  # not commanded: what that means is the autopilot's business
    elif not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
        raise SetpointError(f"{name}.thrust: expected 0..1, got {thrust}")
    return AttitudeSetpoint(int(msg.time_boot_ms), thrust, q, _vec(rates), norm)  # type: ignore[arg-type]


def encode_position(
    mav: mavlink2.MAVLink, sp: PositionSetpoint, target_system: int, target_component: int
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    mask = 0
    fields: list[float] = []
    for bits, vec in (
        (POS_IGNORE, sp.position_m),
        (VEL_IGNORE, sp.velocity_m_s),
        (ACC_IGNORE, sp.accel_m_s2),
    ):
        for bit, v in zip(bits, vec, strict=True):
            if not _used(v):
                mask |= bit
            fields.append(v if _used(v) else 0.0)
    if not _used(sp.yaw_rad):
        mask |= POS_IGNORE_YAW
    if not _used(sp.yaw_rate_rad_s):
        mask |= POS_IGNORE_YAW_RATE
    return mav.set_position_target_local_ned_encode(
        sp.time_boot_ms,
        target_system,
        target_component,
        sp.frame,
        mask,
        *fields,
        sp.yaw_rad if _used(sp.yaw_rad) else 0.0,
        sp.yaw_rate_rad_s if _used(sp.yaw_rate_rad_s) else 0.0,
    )


def parse_position(msg, frames: tuple[int, ...] = SUPPORTED_FRAMES) -> PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED -> PositionSetpoint, or SetpointError.

    ``frames``: the coordinate frames the caller supports. The FORCE bit only matters
    with an acceleration in use (PX4 and ArduPilot both ignore it otherwise, so a mask
    of 4088, position only with FORCE set, is a plain position setpoint)."""
    name = "SET_POSITION_TARGET_LOCAL_NED"
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in frames:
        raise SetpointError(
            f"{name}.coordinate_frame: unsupported frame {frame} "
            f"(supported: {', '.join(str(f) for f in frames)})"
        )

    def group(bits, fields):
        return _masked(msg, name, mask, bits, fields)

    pos = group(POS_IGNORE, ("x", "y", "z"))
    vel = group(VEL_IGNORE, ("vx", "vy", "vz"))
    acc = group(ACC_IGNORE, ("afx", "afy", "afz"))
    (yaw,) = group((POS_IGNORE_YAW,), ("yaw",))
    (yaw_rate,) = group((POS_IGNORE_YAW_RATE,), ("yaw_rate",))
    if mask & POS_FORCE_SET and not all(math.isnan(v) for v in acc):
        raise SetpointError(f"{name}.type_mask: {mask} sets FORCE with an acceleration in use")
    if all(math.isnan(v) for v in pos + vel + acc):
        raise SetpointError(f"{name}.type_mask: {mask} ignores position, velocity and acceleration")
    return PositionSetpoint(int(msg.time_boot_ms), frame, pos, vel, acc, yaw, yaw_rate, mask)


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    """R_z(yaw): rotates a yaw-aligned body-frame (BODY_NED) vector into local NED."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
