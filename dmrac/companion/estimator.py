"""Navigation EKF on filterpy's ExtendedKalmanFilter: position, velocity, attitude, body
rates and (optionally) gyro and accelerometer biases from HIGHRES_IMU,
ATTITUDE_QUATERNION and LOCAL_POSITION_NED at their own rates.

Symbols (world NED, body FRD, SI):
  x = [p (3), v (3), eta (3), omega (3), b_g (3), b_a (3), b_v (3)]
             (b_g, b_a only with ``biases``; b_v only with ``velocity_bias_m_s`` > 0)
  p, v       position [m], velocity [m/s]
  eta        ZYX Euler angles (phi, theta, psi) [rad];  R(eta) body-to-world
  omega      body rates [rad/s] (a random walk driven by angular acceleration)
  b_g, b_a   gyro [rad/s] and accelerometer [m/s^2] biases (random walks)
  b_v        offset of the autopilot's published velocity from the velocity its published
             position moves with [m/s] (a random walk): an autopilot's estimator can be
             off in its velocity for seconds while its position is right (PX4 SIH,
             docs/results.md), so the position says what v is at low frequency and the
             published velocity adds the fast part
  f_m        measured specific force (the prediction's input, held between IMU samples)
  g e3       gravity along NED down
Process:     p' = v,  v' = R(eta) (f_m - b_a) + g e3,  eta' = T(eta) omega,  omega' = 0,
             b' = 0, each with white process noise; Euler-discretised, sub-steps <= 20 ms.
             The position's own noise stands for an autopilot whose LOCAL_POSITION_NED is
             its estimator's output (PX4's EKF2): that corrects position apart from
             velocity, so its p is not exactly the integral of its v.
Measurements:
  attitude   z = eta (from the quaternion), residual wrapped to [-pi, pi)
  gyro       z = omega + b_g
  position   z = [p, v (+ b_v)]
Gate:        innovation y, S = H P H^T + R; reject if y^T S^-1 y > chi2_k^-1(P_gate)
             (counted per sensor); non-finite measurements are rejected before that.
             An accelerometer sample that differs from the last one held by more than
             ``accel_spike_m_s2`` is not held (counted as ``accel`` gated), up to
             ACCEL_SPIKE_MAX_SAMPLES in a row: the input is held until the next sample,
             so one sample of a touchdown's impact would put its whole interval's worth
             of velocity into the estimate, and the position would be gated until the
             filter reset.

Measurements are queued and fused in timestamp order when :meth:`Ekf.estimate` is called
(on each frame); one older than the filter's time is dropped and counted as late. Euler
angles are fine for a multirotor (|theta| stays far from 90 deg). Pure math: no I/O.

Gaps (a lossy or cut link): the prediction's horizon is bounded. The time between two
attitude (or two position) measurements is a gap; one longer than ``gap_s`` is counted
(per stream), the longest kept (``longest_gap_s``); one longer than ``max_gap_s`` ends the
estimate: the
filter starts again from the next attitude and position (``gap_resets``), and until then
:meth:`Ekf.estimate` returns None, which nothing may fly on. Below it the covariance grows
with the process noise over the gap, as always.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from dmrac import rotations as rot
from dmrac.companion.config import EstimatorConfig
from dmrac.companion.telemetry import AttitudeSample, ImuSample, PositionSample
from dmrac.constants import GRAVITY_M_S2

P, V, E, W, BG, BA = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(12, 15),
    slice(15, 18),
)
#: b_v's place: the last three states (15:18 without the IMU biases, 18:21 with them)
_N_BASE, _N_IMU_BIASES, _N_VELOCITY_BIAS = 12, 6, 3
MAX_STEP_S = 0.02
_EYE3 = np.eye(3)
SENSORS = ("attitude", "gyro", "position", "accel")
#: an accelerometer spike is not held for longer than this many samples in a row: a change
#: that lasts is the vehicle's, and the prediction takes it
ACCEL_SPIKE_MAX_SAMPLES = 3
#: the measurements without which the estimate is no estimate (their gaps are bounded)
_NEEDED = ("attitude", "position")


@dataclass(frozen=True)
class NavState:
    """The estimate at ``t_s``: what every controller consumes."""

    t_s: float
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    euler_rad: np.ndarray
    q_wxyz: np.ndarray
    rates_rad_s: np.ndarray
    gyro_bias_rad_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    std: np.ndarray  # sqrt(diag P)
    #: the measured specific force less its bias, body frame [m/s^2] (the prediction's input)
    specific_force_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class EkfCounters:
    fused: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSORS, 0))
    gated: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSORS, 0))
    non_finite: int = 0
    late: int = 0
    resets: int = 0
    gaps: int = 0  # attitude or position gaps longer than gap_s (per stream)
    gap_resets: int = 0  # ... longer than max_gap_s: the filter started again
    longest_gap_s: float = 0.0


class _NavFilter(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear state propagation of this module."""

    def __init__(self, dim_x: int, accel_bias: bool):
        super().__init__(dim_x=dim_x, dim_z=3)
        self.x = np.zeros(dim_x)
        self.accel_input = np.zeros(3)
        self.accel_bias = accel_bias

    def predict_x(self, u=0) -> None:
        x, dt = self.x, self.dt
        R = rot.euler_to_rotation(*x[E])
        f = self.accel_input - (x[BA] if self.accel_bias else 0.0)
        x_new = x.copy()
        x_new[P] = x[P] + dt * x[V]
        x_new[V] = x[V] + dt * (R @ f + GRAVITY_M_S2 * np.array([0.0, 0.0, 1.0]))
        x_new[E] = x[E] + dt * rot.euler_rate_matrix(x[6], x[7]) @ x[W]
        x_new[8] = rot.wrap_pi(x_new[8])
        self.x = x_new


class Ekf:
    """Queue measurements with :meth:`push`; get the fused estimate with :meth:`estimate`."""

    def __init__(self, cfg: EstimatorConfig):
        self.cfg = cfg
        n = _N_BASE + (_N_IMU_BIASES if cfg.biases else 0)
        self._bv = slice(n, n + _N_VELOCITY_BIAS) if cfg.velocity_bias_m_s > 0.0 else None
        self.n = n + (_N_VELOCITY_BIAS if self._bv is not None else 0)
        self.kf = _NavFilter(self.n, cfg.biases)
        self._eye = np.eye(self.n)
        self.counters = EkfCounters()
        self.t_s: float | None = None
        self._queue: list[tuple[float, int, object]] = []
        self._order = itertools.count()
        self._last: dict[str, object] = {}
        self._seen_t: dict[str, float] = {}  # per _NEEDED sensor, its latest sample's time
        self._imu_period_s = 0.004
        self._last_imu_t: float | None = None
        self._rejections = dict.fromkeys(SENSORS, 0)
        self._threshold = {k: chi2.ppf(cfg.gate_probability, k) for k in (3, 6)}
        self._p0 = self._initial_covariance()
        self._R = {
            "attitude": np.eye(3) * cfg.attitude_rad**2,
            "gyro": np.eye(3) * cfg.gyro_rad_s**2,
            "position": np.diag([cfg.position_m**2] * 3 + [cfg.velocity_m_s**2] * 3),
        }
        self._H = {
            "attitude": self._selector(E),
            "gyro": self._selector(W) + (self._selector(BG) if cfg.biases else 0.0),
            "position": np.vstack(
                [self._selector(P), self._selector(V) + self._selector_or_zero(self._bv)]
            ),
        }

    def _selector(self, block: slice) -> np.ndarray:
        H = np.zeros((3, self.n))
        H[:, block] = np.eye(3)
        return H

    def _selector_or_zero(self, block: slice | None) -> np.ndarray:
        return np.zeros((3, self.n)) if block is None else self._selector(block)

    def _initial_covariance(self) -> np.ndarray:
        c = self.cfg
        var = [c.position_m**2] * 3 + [c.velocity_m_s**2] * 3
        var += [max(c.attitude_rad, 0.01) ** 2] * 3 + [max(c.gyro_rad_s, 0.05) ** 2] * 3
        if c.biases:
            var += [(20 * c.gyro_bias_rad_s) ** 2] * 3 + [(20 * c.accel_bias_m_s2) ** 2] * 3
        if self._bv is not None:  # at rest the offset is small: a second's random walk
            var += [c.velocity_bias_m_s**2] * 3
        return np.diag(var)

    # -- intake -----------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        """True once attitude and position have both been seen (the state is initialised)."""
        return self.t_s is not None

    def push(self, sample: ImuSample | AttitudeSample | PositionSample) -> None:
        """Queue one measurement; non-finite ones are rejected here (counted)."""
        arrays = [v for v in vars(sample).values() if isinstance(v, np.ndarray)]
        if not math.isfinite(sample.t_s) or not all(np.isfinite(a).all() for a in arrays):
            self.counters.non_finite += 1
            return
        if isinstance(sample, AttitudeSample) and np.linalg.norm(sample.q_wxyz) < 1e-6:
            self.counters.non_finite += 1
            return
        heapq.heappush(self._queue, (sample.t_s, next(self._order), sample))

    def estimate(self, t_s: float | None = None) -> NavState | None:
        """Fuse everything queued in timestamp order, predict to ``t_s`` if given."""
        while self._queue:
            _, _, sample = heapq.heappop(self._queue)
            if self.t_s is not None and sample.t_s < self.t_s:
                self.counters.late += 1
                continue
            if self.t_s is not None:
                self._check_gap(sample.t_s)
            if self.t_s is None:
                self._initialise(sample)
            else:
                self._predict_to(sample.t_s)
                self._fuse(sample)
            self._saw(sample)
        if self.t_s is not None and t_s is not None and t_s > self.t_s:
            self._check_gap(t_s)
        if self.t_s is None:
            return None
        if t_s is not None and t_s > self.t_s:
            self._predict_to(t_s)
        return self.state()

    def _saw(self, sample) -> None:
        """A sample of a needed sensor arrived: its gap (since the one before) ends."""
        kind = _KIND.get(type(sample))
        if kind is None:
            return
        previous = self._seen_t.get(kind)
        if previous is not None and sample.t_s > previous:
            gap = sample.t_s - previous
            self.counters.longest_gap_s = max(self.counters.longest_gap_s, gap)
            if gap > self.cfg.gap_s:
                self.counters.gaps += 1
        self._seen_t[kind] = sample.t_s

    def _check_gap(self, t_s: float) -> None:
        """Start again if a needed sensor has been silent for more than max_gap_s at t_s."""
        gap = max(t_s - self._seen_t.get(k, t_s) for k in _NEEDED)
        if gap > self.cfg.max_gap_s:
            self.counters.gaps += 1
            self.counters.gap_resets += 1
            self.counters.longest_gap_s = max(self.counters.longest_gap_s, gap)
            self.t_s = None
            self._last = {}
            self._seen_t = {}

    # -- filter -----------------------------------------------------------------------

    def _initialise(self, sample) -> None:
        """Collect the first attitude and position; start the filter at the later one."""
        if isinstance(sample, ImuSample):
            self._last["imu"] = sample
            return
        self._last["attitude" if isinstance(sample, AttitudeSample) else "position"] = sample
        if "attitude" not in self._last or "position" not in self._last:
            return
        att: AttitudeSample = self._last["attitude"]  # type: ignore[assignment]
        pos: PositionSample = self._last["position"]  # type: ignore[assignment]
        x = np.zeros(self.n)
        x[P], x[V] = pos.position_m, pos.velocity_m_s
        x[E] = rot.quaternion_to_euler(att.q_wxyz / np.linalg.norm(att.q_wxyz))
        x[W] = att.rates_rad_s
        imu = self._last.get("imu")
        if isinstance(imu, ImuSample):
            x[W] = imu.gyro_rad_s
            self.kf.accel_input = imu.accel_m_s2.copy()
        self.kf.x = x
        self.kf.P = self._p0.copy()
        self.t_s = max(att.t_s, pos.t_s)

    def _predict_to(self, t_s: float) -> None:
        remaining = t_s - self.t_s
        while remaining > 1e-9:
            dt = min(remaining, MAX_STEP_S)
            self.kf.dt = dt
            self.kf.F = self._jacobian(dt)
            self.kf.Q = self._process_noise(dt)
            self.kf.predict()
            remaining -= dt
        self.t_s = t_s

    def _jacobian(self, dt: float) -> np.ndarray:
        x = self.kf.x
        phi, theta, psi = x[E]
        R = rot.euler_to_rotation(phi, theta, psi)
        f = self.kf.accel_input - (x[BA] if self.cfg.biases else 0.0)
        A = np.zeros((self.n, self.n))
        A[P, V] = _EYE3
        for j, dR in enumerate(rot.rotation_derivatives(phi, theta, psi)):
            A[V, E.start + j] = dR @ f
        A[E, E] = rot.euler_rate_jacobian(phi, theta, x[W])
        A[E, W] = rot.euler_rate_matrix(phi, theta)
        if self.cfg.biases:
            A[V, BA] = -R
        return self._eye + dt * A

    def _process_noise(self, dt: float) -> np.ndarray:
        c = self.cfg
        q = np.empty(self.n)
        q[P] = c.position_model_m**2
        # white accel noise as a density, plus what a held sample misses
        q[V] = c.accel_m_s2**2 * self._imu_period_s + c.accel_model_m_s2**2
        q[E] = 1e-6
        q[W] = c.angular_accel_rad_s2**2
        if c.biases:
            q[BG] = c.gyro_bias_rad_s**2
            q[BA] = c.accel_bias_m_s2**2
        if self._bv is not None:
            q[self._bv] = c.velocity_bias_m_s**2
        return np.diag(q * dt)

    def _fuse(self, sample) -> None:
        if isinstance(sample, ImuSample):
            if self._last_imu_t is not None and sample.t_s > self._last_imu_t:
                # the accel sample interval turns its per-sample noise into a density
                self._imu_period_s = 0.9 * self._imu_period_s + 0.1 * (
                    sample.t_s - self._last_imu_t
                )
            self._last_imu_t = sample.t_s
            self._hold_accel(sample.accel_m_s2)
            self._update("gyro", sample.gyro_rad_s)
        elif isinstance(sample, AttitudeSample):
            z = np.array(rot.quaternion_to_euler(sample.q_wxyz / np.linalg.norm(sample.q_wxyz)))
            self._update("attitude", z)
            if self.cfg.fuse_attitude_rates:
                self._update("gyro", sample.rates_rad_s)
        else:
            self._update("position", np.concatenate([sample.position_m, sample.velocity_m_s]))

    def _hold_accel(self, f: np.ndarray) -> None:
        """The prediction's input from this sample on, unless it is a spike."""
        jump = float(np.linalg.norm(f - self.kf.accel_input))
        if jump > self.cfg.accel_spike_m_s2 and self._rejections["accel"] < ACCEL_SPIKE_MAX_SAMPLES:
            self.counters.gated["accel"] += 1
            self._rejections["accel"] += 1
            return
        self._rejections["accel"] = 0
        self.kf.accel_input = f.copy()
        self.counters.fused["accel"] += 1

    def _update(self, sensor: str, z: np.ndarray) -> None:
        kf = self.kf
        H, R = self._H[sensor], self._R[sensor]
        hx = H @ kf.x
        y = z - hx
        if sensor == "attitude":
            y = rot.wrap_pi(y)
        S = H @ kf.P @ H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self._threshold[len(z)]:
            self.counters.gated[sensor] += 1
            self._rejections[sensor] += 1
            if self._rejections[sensor] < self.cfg.max_rejections:
                return
            # The filter, not the sensor, is most likely wrong: re-open what it measures.
            self.counters.resets += 1
            idx = np.flatnonzero(np.any(H != 0.0, axis=0))
            kf.P[idx, :] = 0.0
            kf.P[:, idx] = 0.0
            kf.P[idx, idx] = self._p0[idx, idx] + np.diag(H.T @ R @ H)[idx] * 100.0
        self._rejections[sensor] = 0
        residual = _angle_residual if sensor == "attitude" else np.subtract
        kf.update(z, lambda _x: H, lambda _x: hx, R=R, residual=residual)
        kf.x[8] = rot.wrap_pi(kf.x[8])
        self.counters.fused[sensor] += 1

    def state(self) -> NavState:
        x = self.kf.x
        zeros = np.zeros(3)
        return NavState(
            t_s=float(self.t_s),
            position_m=x[P].copy(),
            velocity_m_s=x[V].copy(),
            euler_rad=x[E].copy(),
            q_wxyz=rot.euler_to_quaternion(*x[E]),
            rates_rad_s=x[W].copy(),
            gyro_bias_rad_s=x[BG].copy() if self.cfg.biases else zeros,
            accel_bias_m_s2=x[BA].copy() if self.cfg.biases else zeros,
            std=np.sqrt(np.maximum(np.diag(self.kf.P), 0.0)),
            specific_force_m_s2=self.kf.accel_input - (x[BA] if self.cfg.biases else 0.0),
        )


_KIND = {AttitudeSample: "attitude", PositionSample: "position"}


def _angle_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return rot.wrap_pi(a - b)
