"""Inner loops: the adapters between the flight state and the core's adaptive controllers.

Both configurations hand the core (:func:`dmrac.adaptive.controllers.make_controller`) a
linear NOMINAL plant ``x_dot = A x + B (u + Delta)`` and take back ``u = -K x + K_r r -
nu_ad``; the baseline is the core's ``baseline`` controller (``nu_ad = 0``); ``pid`` is the
same inner loop with the outer loop's integral action, which no other controller has.

``attitude`` (the paper's), symbols:
  x = [phi, theta, psi, p, q, r]   ZYX Euler angles [rad] and FRD body rates [rad/s]
  r = [phi_r, theta_r, psi_r]      attitude reference from the outer loop
  u = [p_c, q_c, r_c]              body-rate command to the autopilot [rad/s]
  tau                              NOMINAL time constant of the autopilot's rate loop
  A = [[0, I], [0, -I/tau]], B = [[0], [I/tau]]
  (small-angle kinematics eta' ~ omega; the rest is uncertainty the adaptation may take)
  Yaw is unwrapped across +-pi so x and the reference model never see a 2 pi jump.

``position``, symbols:
  x = [p - p_r, v - v_r]           position [m] and velocity [m/s] error, NED
  r = 0;  u = acceleration correction [m/s^2]
  A = [[0, I], [0, 0]], B = [[0], [I]]  (double integrator of the error)
  z                                the adaptive element's input, ``controller.position_input``:
                                   x (the default) or flight-state signals (altitude, v, a_r)
                                   that the wind drag and the mass error's share of the
                                   commanded acceleration depend on
  a_cmd = a_r + D v + u (+ k_i int(p_r - p) for ``pid``, bounded, held while the thrust
  mapping saturates), mapped to attitude + thrust by the outer loop's thrust mapping.
  The reference model is the outer loop's (omega_n, zeta) so both configurations share the
  translational error dynamics.
  tau_att                          ``vehicle.attitude_time_constant_s``: the autopilot's
                                   attitude loop as a first-order lag; the model-error
                                   labels read the state against u_real = lag(a_map) - a_ff
                                   (a_map: a_cmd as mapped, saturated; a_ff = a_r + D v + int),
                                   not u, so the loop's lag is not learned as Delta;
                                   and without the reference's velocity jumps beyond
                                   its acceleration (a circle that starts at speed)

``autopilot`` (controller ``autopilot``, position configuration): no inner loop of the
companion's at all; the trajectory's position, velocity and acceleration (and yaw) go to
the autopilot as a position setpoint and its own position controller tracks them, what a
practitioner without an adaptive controller flies.

Safety: the command is saturated (rates per axis; acceleration by the thrust mapping),
and a non-finite command from the adaptive controller is replaced by the baseline law
``-K x + K_r r`` with the same gains (counted in ``fallbacks``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dmrac.companion.config import POSITION_INPUTS, CompanionConfig, ControllerConfig
from dmrac.companion.estimator import NavState
from dmrac.companion.outer_loop import AttitudeTarget, OuterLoop, ThrustMapping
from dmrac.companion.trajectories import Reference
from dmrac.rotations import wrap_pi

if TYPE_CHECKING:  # the core (torch, numba) is imported when a controller is built
    from dmrac.adaptive.controllers import BaselineController, DMRACController


@dataclass(frozen=True)
class RateCommand:
    """Body rates [rad/s] + normalized collective: SET_ATTITUDE_TARGET with rates."""

    rates_rad_s: np.ndarray
    thrust: float


@dataclass(frozen=True)
class AttitudeCommand:
    """Attitude quaternion [w, x, y, z] + normalized collective."""

    q_wxyz: np.ndarray
    thrust: float


@dataclass(frozen=True)
class PositionCommand:
    """Local NED position [m], velocity [m/s], acceleration [m/s^2] and yaw [rad] for the
    autopilot's position controller: SET_POSITION_TARGET_LOCAL_NED. ``thrust`` is NaN (the
    autopilot picks it)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    accel_m_s2: np.ndarray
    yaw_rad: float
    thrust: float = math.nan


Command = RateCommand | AttitudeCommand | PositionCommand


def check_finite(cmd: Command) -> None:
    """A command with a non-finite number in it is a FloatingPointError naming them."""
    if isinstance(cmd, PositionCommand):
        values = np.concatenate([cmd.position_m, cmd.velocity_m_s, cmd.accel_m_s2, [cmd.yaw_rad]])
    else:
        values = np.concatenate(
            [cmd.rates_rad_s if isinstance(cmd, RateCommand) else cmd.q_wxyz, [cmd.thrust]]
        )
    if not np.all(np.isfinite(values)):
        raise FloatingPointError(f"non-finite command {values.tolist()}")


def _make_core(
    controller: ControllerConfig, A: np.ndarray, B: np.ndarray, adaptive_cfg, n_z: int | None = None
) -> BaselineController:
    """The core's controller; a frozen checkpoint is flown by the torch-free runtime."""
    if controller.frozen_checkpoint:
        from dmrac.adaptive.frozen import load_frozen

        return load_frozen(
            controller.frozen_checkpoint, A, B, adaptive_cfg, n_z, controller.adaptive_inputs
        )
    from dmrac.adaptive.controllers import make_controller

    name = controller.name
    return make_controller("baseline" if name == "pid" else name, A, B, adaptive_cfg, n_z=n_z)


#: the position configuration's input signals (:data:`POSITION_INPUTS`) from the estimate
#: and the reference
_POSITION_SIGNALS: dict[str, Callable[[NavState, Reference], np.ndarray]] = {
    "altitude": lambda nav, ref: -nav.position_m[2:],
    "velocity": lambda nav, ref: nav.velocity_m_s,
    "reference_acceleration": lambda nav, ref: ref.accel_m_s2,
    "position_error": lambda nav, ref: nav.position_m - ref.position_m,
    "velocity_error": lambda nav, ref: nav.velocity_m_s - ref.velocity_m_s,
}
#: signals the loop itself provides (not from the estimate): the acceleration it commanded
#: at the previous step
_OWN_SIGNALS = ("commanded_acceleration",)
assert {*_POSITION_SIGNALS, *_OWN_SIGNALS} == POSITION_INPUTS.keys()
#: the position configuration's state x, as signals
_STATE = ("position_error", "velocity_error")


class _CoreAdapter:
    """Guarded call into a core controller: u finite or the baseline law, then saturated."""

    def __init__(self, core: BaselineController, u_max: np.ndarray | None):
        self.core = core
        self.u_max = u_max
        self.fallbacks = 0
        self.x = np.zeros(core.n)
        self.r = np.zeros(core.m)
        self.u = np.zeros(core.m)

    def __call__(
        self, x: np.ndarray, r: np.ndarray, dt_s: float, t_s: float, z: np.ndarray | None = None
    ) -> np.ndarray:
        u = np.asarray(self.core.step(x, r, dt_s, t_s=t_s, z=z), float)
        if not np.all(np.isfinite(u)):
            self.fallbacks += 1
            u = -self.core.rm.K @ x + self.core.rm.K_r @ r
        if self.u_max is not None:
            u = np.clip(u, -self.u_max, self.u_max)
        self.x, self.r, self.u = x, r, u
        return u

    def reset(self, x0: np.ndarray) -> None:
        self.core.reset(x0)

    @property
    def learns_from_labels(self) -> bool:
        """The core reads model-error labels (it wants the realized command)."""
        return self.core.labeler is not None

    def command_realized(self, u: np.ndarray) -> None:
        self.core.command_realized(u)

    def close(self) -> None:
        self.core.close()

    def internals(self) -> dict[str, float]:
        out = {f"ctl_{k}": v for k, v in self.core.internals().items()}
        out["ctl_inner_fallbacks"] = float(self.fallbacks)
        for name, vec in (("x", self.x), ("x_rm", self.core.x_rm), ("r", self.r), ("u", self.u)):
            for i, v in enumerate(vec):
                out[f"ctl_{name}{i}"] = float(v)
        for i, v in enumerate(self.core.nu_ad):
            out[f"ctl_nu_ad{i}"] = float(v)
        return out


class AttitudeInnerLoop:
    """Attitude configuration: outer loop -> attitude reference -> core -> body rates."""

    configuration = "attitude"

    def __init__(self, cfg: CompanionConfig, hover_thrust: float):
        inv_tau = np.diag(1.0 / np.asarray(cfg.vehicle.rate_loop_time_constant_s))
        A = np.zeros((6, 6))
        A[:3, 3:] = np.eye(3)
        A[3:, 3:] = -inv_tau
        B = np.zeros((6, 3))
        B[3:, :] = inv_tau
        self.outer = OuterLoop(
            cfg.outer_loop, cfg.vehicle, hover_thrust, integrate=cfg.controller.name == "pid"
        )
        self.core = _CoreAdapter(
            _make_core(cfg.controller, A, B, cfg.adaptive),
            np.array(cfg.controller.max_rate_rad_s),
        )
        self._yaw_unwrapped: float | None = None
        self.target: AttitudeTarget | None = None

    def _state(self, nav: NavState) -> np.ndarray:
        yaw = float(nav.euler_rad[2])
        if self._yaw_unwrapped is None:
            self._yaw_unwrapped = yaw
        else:
            self._yaw_unwrapped += float(wrap_pi(yaw - self._yaw_unwrapped))
        return np.concatenate([nav.euler_rad[:2], [self._yaw_unwrapped], nav.rates_rad_s])

    def reset(self, nav: NavState) -> None:
        self._yaw_unwrapped = None
        self.outer.reset()
        self.core.reset(self._state(nav))

    def step(self, nav: NavState, ref: Reference, dt_s: float) -> RateCommand:
        x = self._state(nav)
        self.target = self.outer.step(nav.position_m, nav.velocity_m_s, ref, dt_s)
        yaw_r = x[2] + float(wrap_pi(self.target.euler_rad[2] - x[2]))
        r = np.array([self.target.euler_rad[0], self.target.euler_rad[1], yaw_r])
        rates = self.core(x, r, dt_s, nav.t_s)
        return RateCommand(rates, self.target.thrust)

    def internals(self) -> dict[str, float]:
        out = self.core.internals()
        if self.target is not None:
            for i, v in enumerate(self.target.euler_rad):
                out[f"att_ref{i}"] = float(v)
            for i, v in enumerate(self.outer.integral):
                out[f"outer_integral{i}"] = float(v)
        return out

    def close(self) -> None:
        self.core.close()


class PositionInnerLoop:
    """Position configuration: trajectory error -> core -> acceleration -> attitude + thrust."""

    configuration = "position"

    def __init__(self, cfg: CompanionConfig, hover_thrust: float):
        A = np.zeros((6, 6))
        A[:3, 3:] = np.eye(3)
        B = np.zeros((6, 3))
        B[3:, :] = np.eye(3)
        ol = cfg.outer_loop
        adaptive = cfg.adaptive.replace(
            reference=dataclasses.replace(cfg.adaptive.reference, omega_n=ol.omega_n, zeta=ol.zeta)
        )
        # z = x (the default input) is not passed on: the core then needs no second copy
        inputs = cfg.controller.position_input
        self.signals = None if inputs == _STATE else [self._signal(n) for n in inputs]
        n_z = cfg.controller.adaptive_input_size
        self.core = _CoreAdapter(_make_core(cfg.controller, A, B, adaptive, n_z), None)
        self.z: np.ndarray | None = None
        self.mapping = ThrustMapping(ol, hover_thrust)
        self.drag = np.array(cfg.vehicle.drag_per_mass_1_s)
        self.target: AttitudeTarget | None = None
        self.k_i = ol.k_i if cfg.controller.name == "pid" else 0.0
        self.i_limit = ol.integral_limit_m_s2
        self.integral = np.zeros(3)  # k_i int(p_r - p) [m/s^2]
        self._last_accel = np.zeros(3)  # the acceleration the last step commanded
        self.tau_att_s = cfg.vehicle.attitude_time_constant_s
        self._accel_realized: np.ndarray | None = None  # a_cmd through the attitude loop
        # the last step's realized correction and reference, for the next step's label
        self._realized_pending: tuple[np.ndarray, Reference] | None = None

    def _signal(self, name: str) -> Callable[[NavState, Reference], np.ndarray]:
        if name == "commanded_acceleration":
            return lambda nav, ref: self._last_accel
        return _POSITION_SIGNALS[name]

    @staticmethod
    def _state(nav: NavState, ref: Reference) -> np.ndarray:
        return np.concatenate([_POSITION_SIGNALS[n](nav, ref) for n in _STATE])

    def reset(self, nav: NavState, ref: Reference) -> None:
        self.core.reset(self._state(nav, ref))
        self._last_accel = np.zeros(3)
        self._accel_realized = None
        self._realized_pending = None

    def step(self, nav: NavState, ref: Reference, dt_s: float) -> AttitudeCommand:
        if self._realized_pending is not None:
            self._label_interval(ref, dt_s)
        if self.signals is not None:
            self.z = np.concatenate([signal(nav, ref) for signal in self.signals])
        u = self.core(self._state(nav, ref), np.zeros(3), dt_s, nav.t_s, self.z)
        feedforward = ref.accel_m_s2 + self.drag * nav.velocity_m_s + self.integral
        accel = feedforward + u
        self.target = self.mapping(accel, ref.yaw_rad)
        if self.core.learns_from_labels:
            realized = self._realized(self.target.accel_m_s2, dt_s)
            self.core.command_realized(realized - feedforward)
            self._realized_pending = (realized - feedforward, ref)
        if self.k_i > 0.0 and not self.target.saturated:  # anti-windup as the outer loop's
            self.integral += self.k_i * (ref.position_m - nav.position_m) * dt_s
            np.clip(self.integral, -self.i_limit, self.i_limit, out=self.integral)
        self._last_accel = accel
        return AttitudeCommand(self.target.q_wxyz, self.target.thrust)

    def _label_interval(self, ref: Reference, dt_s: float) -> None:
        """The label of the step that ends now reads the change of the velocity error
        against the realized command; the error also changes by the reference's own
        velocity jump beyond its acceleration (a circle that starts at speed: 1.26 m/s in
        one step), which is no dynamics of the vehicle. Taken out of the command here, the
        label is the vehicle's acceleration less the realized and the reference's, whatever
        the trajectory (0 for a smooth reference)."""
        u_realized, ref_prev = self._realized_pending
        self._realized_pending = None
        jump = (ref.velocity_m_s - ref_prev.velocity_m_s) / dt_s - 0.5 * (
            ref.accel_m_s2 + ref_prev.accel_m_s2
        )
        self.core.command_realized(u_realized - jump)

    def _realized(self, accel: np.ndarray, dt_s: float) -> np.ndarray:
        """The acceleration the attitude loop makes of the commanded (saturated) one, as a
        first-order lag of ``vehicle.attitude_time_constant_s``."""
        if self._accel_realized is None or self.tau_att_s <= 0.0:
            self._accel_realized = np.array(accel, dtype=float)
        else:
            alpha = dt_s / (self.tau_att_s + dt_s)
            self._accel_realized = self._accel_realized + alpha * (accel - self._accel_realized)
        return self._accel_realized

    def internals(self) -> dict[str, float]:
        out = self.core.internals()
        for i, v in enumerate(() if self.z is None else self.z):
            out[f"ctl_z{i}"] = float(v)
        if self.k_i > 0.0:
            for i, v in enumerate(self.integral):
                out[f"outer_integral{i}"] = float(v)
        if self.target is not None:
            for i, v in enumerate(self.target.euler_rad):
                out[f"att_ref{i}"] = float(v)
        return out

    def close(self) -> None:
        self.core.close()


class AutopilotTracking:
    """The autopilot's own position controller tracks the trajectory (controller
    ``autopilot``): the command is the reference itself."""

    configuration = "position"

    def __init__(self, cfg: CompanionConfig, hover_thrust: float):
        self.mapping = ThrustMapping(cfg.outer_loop, hover_thrust)  # the touchdown's level
        self.target: AttitudeTarget | None = None
        self.core = None

    def reset(self, nav: NavState, ref: Reference) -> None:
        pass

    def step(self, nav: NavState, ref: Reference, dt_s: float) -> PositionCommand:
        return PositionCommand(
            ref.position_m.copy(), ref.velocity_m_s.copy(), ref.accel_m_s2.copy(), ref.yaw_rad
        )

    def internals(self) -> dict[str, float]:
        return {}

    def close(self) -> None:
        pass


class FlightController:
    """The control law the session calls once per frame: estimate + reference -> command."""

    def __init__(self, cfg: CompanionConfig, hover_thrust: float):
        self.cfg = cfg
        self.loop: AttitudeInnerLoop | PositionInnerLoop | AutopilotTracking
        if cfg.controller.name == "autopilot":
            self.loop = AutopilotTracking(cfg, hover_thrust)
        elif cfg.controller.configuration == "attitude":
            self.loop = AttitudeInnerLoop(cfg, hover_thrust)
        else:
            self.loop = PositionInnerLoop(cfg, hover_thrust)

    @property
    def name(self) -> str:
        return self.cfg.controller.name

    @property
    def configuration(self) -> str:
        """``attitude`` or ``position``: where the adaptive loop closes."""
        return self.loop.configuration

    @property
    def target(self) -> AttitudeTarget | None:
        """The attitude and thrust of the last step's command (None before the first)."""
        return self.loop.target

    @property
    def core(self) -> BaselineController | None:
        """The adaptive core's controller inside the inner loop (any of
        :data:`dmrac.adaptive.CONTROLLERS`; ``pid`` flies the baseline); None for the
        ``autopilot`` controller, which has none."""
        return None if self.loop.core is None else self.loop.core.core

    @property
    def dmrac(self) -> DMRACController | None:
        """The core's controller when it is DMRAC (it trains a network, keeps a round log
        and has a checkpoint), else None."""
        from dmrac.adaptive.controllers import DMRACController

        core = self.core
        return core if isinstance(core, DMRACController) else None

    def reset(self, nav: NavState, ref: Reference) -> None:
        if isinstance(self.loop, AttitudeInnerLoop):
            self.loop.reset(nav)
        else:
            self.loop.reset(nav, ref)

    @property
    def integral(self) -> np.ndarray | None:
        """``pid``'s integral action [m/s^2] (the state a frozen integrator keeps), else
        None."""
        if self.name != "pid":
            return None
        loop = self.loop
        return loop.outer.integral if isinstance(loop, AttitudeInnerLoop) else loop.integral

    def step(self, nav: NavState, ref: Reference, dt_s: float) -> Command:
        return self.loop.step(nav, ref, dt_s)

    def internals(self) -> dict[str, float]:
        return self.loop.internals()

    @property
    def hover_thrust(self) -> float:
        """The normalized collective the thrust mapping takes to hover the vehicle."""
        return self._mapping.hover_thrust

    def set_hover_thrust(self, hover_thrust: float) -> None:
        """Use ``hover_thrust`` (e.g. the autopilot's MPC_THR_HOVER) from the next step on."""
        if not 0.0 < hover_thrust < 1.0:
            raise ValueError(f"hover thrust {hover_thrust!r}: expected a value in (0, 1)")
        self._mapping.hover_thrust = float(hover_thrust)

    def scale_limits(self, scale: float) -> ThrustMapping:
        """Scale the thrust mapping's horizontal acceleration and tilt limits from the
        config's (:meth:`ThrustMapping.scale_limits`); the mapping, for its new limits."""
        self._mapping.scale_limits(scale)
        return self._mapping

    @property
    def _mapping(self) -> ThrustMapping:
        loop = self.loop
        return loop.outer.mapping if isinstance(loop, AttitudeInnerLoop) else loop.mapping

    def idle_command(self) -> Command:
        """Ground setpoint before the controller engages: level, zero rates, zero thrust."""
        return self.level_command(0.0, 0.0)

    def level_command(self, thrust: float, yaw_rad: float) -> Command:
        """Level at ``thrust``: zero body rates in the attitude configuration, else the level
        attitude at ``yaw_rad`` (the idle and touchdown setpoints)."""
        if self.configuration == "attitude":
            return RateCommand(np.zeros(3), thrust)
        half_yaw = 0.5 * yaw_rad
        return AttitudeCommand(np.array([math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)]), thrust)

    def close(self) -> None:
        self.loop.close()
