"""The inner-loop controllers behind one interface: baseline, MRAC, GP-MRAC, DMRAC.

Symbols (paper Sec. III-V, DESIGN.md signs):
  x, r, u     state (n), command, control (m); plant ``x_dot = A x + B (u + Delta(z))``
  z           the state the uncertainty depends on (n_z), the adaptive element's input;
              ``z = x`` unless the caller passes it (the companion's position configuration
              can feed it flight-state signals, e.g. altitude and velocity, while x is
              the tracking error: ``controller.position_input``)
  x_rm        reference-model state, ``x_rm_dot = A_rm x_rm + B_rm r`` (discretised exactly)
  e           ``x - x_rm``
  u           ``-K x + K_r r - nu_ad``
  nu_ad       adaptive element: 0 (baseline), ``W^T Phi(z)`` (MRAC: RBF features; DMRAC: DNN
              features), or the GP posterior mean at z (GP-MRAC)
  W, Gamma    weights and learning rate of ``W_dot = Gamma proj(W, Phi e^T P B)``

Safety ("guard every learned output"): nu_ad is saturated to ``law.nu_max`` per component; a
non-finite Phi or nu_ad is a fault: nu_ad = 0 for that step (the baseline acts alone), the
weights are not updated, and ``fallbacks`` counts it.

One DMRAC step (Algorithm 1, fast time scale): apply a published training round if due;
Phi(z) from the current snapshot; nu_ad; W update; candidate (z, y) through the kernel test
into the queue for the trainer; request the next round when the trainer is idle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch

from dmrac.adaptive.buffer import FeatureBuffer, kernel_gamma
from dmrac.adaptive.config import AdaptiveConfig, broadcast
from dmrac.adaptive.features import RBFFeatures
from dmrac.adaptive.gp import SparseOnlineGP
from dmrac.adaptive.labels import ModelErrorLabeler
from dmrac.adaptive.law import AdaptiveLaw
from dmrac.adaptive.network import DeepNet
from dmrac.adaptive.projection import clip_columns
from dmrac.adaptive.reference_model import design_second_order
from dmrac.adaptive.trainer import RoundRequest, RoundResult, Trainer
from dmrac.errors import ConfigError

#: wall-clock seconds a lockstep step waits for a late round before it stops waiting
LOCKSTEP_WAIT_S = 30.0


def _finite(a: np.ndarray) -> bool:
    """All entries finite (one reduction: an inf/nan entry, or an overflow to inf, fails)."""
    return math.isfinite(a.sum())


@runtime_checkable
class AdaptiveController(Protocol):
    n: int
    m: int
    nu_ad: np.ndarray
    x_rm: np.ndarray

    def reset(self, x0: np.ndarray) -> None: ...

    def step(
        self,
        x: np.ndarray,
        r: np.ndarray,
        dt: float,
        *,
        t_s: float | None = None,
        x_dot: np.ndarray | None = None,
        z: np.ndarray | None = None,
    ) -> np.ndarray: ...

    def internals(self) -> dict[str, float]: ...

    def close(self) -> None: ...


class BaselineController:
    """``nu_ad = 0``: the matching-condition baseline alone (also the others' base class)."""

    name: ClassVar[str] = "baseline"
    uses_model_error_labels: ClassVar[bool] = False

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None = None
    ) -> None:
        self.config = config
        ref = config.reference
        self.rm = design_second_order(A, B, ref.omega_n, ref.zeta, ref.q)
        self.n, self.m = self.rm.n, self.rm.m
        self.n_z = self.n if n_z is None else n_z
        self.frozen = config.frozen
        self.labeler = ModelErrorLabeler(self.rm.A, self.rm.B, config.derivative_tau_s)
        self._disc: tuple[float, np.ndarray, np.ndarray] | None = None
        self.fallbacks = 0
        self.saturations = 0
        self.reset(np.zeros(self.n))

    def reset(self, x0: np.ndarray) -> None:
        """``x_rm := x0``; clears per-run state (learned weights and data are kept)."""
        self.x_rm = np.array(x0, dtype=float)
        self.e = np.zeros(self.n)
        self.nu_ad = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.t_s: float | None = None
        self.fault = False
        self.labeler.reset()
        self._label: tuple[np.ndarray, np.ndarray] | None = None

    def step(
        self,
        x: np.ndarray,
        r: np.ndarray,
        dt: float,
        *,
        t_s: float | None = None,
        x_dot: np.ndarray | None = None,
        z: np.ndarray | None = None,
    ) -> np.ndarray:
        """One control step at state ``x``, command ``r`` and adaptive input ``z`` (default
        x; n_z values); returns u (m)."""
        # own contiguous, writable float64 copies: the compiled kernels were built for
        # exactly these array types, and another layout would compile anew mid-flight
        x = np.array(x, dtype=float)
        r = np.asarray(r, dtype=float)
        z_in = None if z is None else np.array(z, dtype=float)
        self.t_s = t_s if t_s is not None else (0.0 if self.t_s is None else self.t_s + dt)
        self.e = x - self.x_rm
        if self.uses_model_error_labels:
            self._label = self.labeler.label(x, dt, x_dot, z_in)
        nu = self._adapt(x if z_in is None else z_in, dt)
        self.fault = nu is None or not _finite(nu)
        if self.fault:
            self.fallbacks += 1
            nu = np.zeros(self.m)
        else:
            nu_max = self.config.law.nu_max
            if max(map(abs, nu.tolist())) > nu_max:
                self.saturations += 1
                nu = np.clip(nu, -nu_max, nu_max)
        self.nu_ad = nu
        self.u = -self.rm.K @ x + self.rm.K_r @ r - nu
        if self.uses_model_error_labels:
            self.labeler.record(x, self.u, z_in)
        Ad, Bd = self._discrete(dt)
        self.x_rm = Ad @ self.x_rm + Bd @ r
        return self.u

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        """Raw nu_ad at z (None on a fault); subclasses also update their estimate here."""
        return np.zeros(self.m)

    def _discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if self._disc is None or self._disc[0] != dt:
            self._disc = (dt, *self.rm.discretize(dt))
        return self._disc[1], self._disc[2]

    def internals(self) -> dict[str, float]:
        return {
            "e_norm": float(np.linalg.norm(self.e)),
            "nu_norm": float(np.linalg.norm(self.nu_ad)),
            "fallbacks": float(self.fallbacks),
            "fallback": float(self.fault),
            "saturations": float(self.saturations),
        }

    def close(self) -> None:
        """Nothing to stop; subclasses with threads override."""


class _LawController(BaselineController):
    """``nu_ad = W^T Phi(x)`` with the adaptive law; subclasses provide Phi."""

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None, k: int
    ) -> None:
        super().__init__(A, B, config, n_z)
        law = config.law
        self.W = np.zeros((k, self.m))
        self.law = AdaptiveLaw(
            np.full(k, law.gamma),
            self.rm.PB,
            w_max=law.w_max if law.projection else None,
            eps=law.projection_eps,
            normalize=law.normalize,
        )
        self._phi = np.zeros(k)
        self.W = self.law.step(self.W, self._phi, np.zeros(self.n), 0.0)  # compiles the law now

    def _features(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        phi = self._features(z)
        if not _finite(phi):
            return None
        self._phi = phi
        nu = self.W.T @ phi
        if not self.frozen:
            self.W = self.law.step(self.W, phi, self.e, dt)
        return nu

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out["w_norm"] = float(np.linalg.norm(self.W))
        out["phi_norm"] = float(np.linalg.norm(self._phi))
        return out


class MRACController(_LawController):
    """MRAC with fixed Gaussian RBF features over the configured domain, same law."""

    name: ClassVar[str] = "mrac"

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None = None
    ) -> None:
        self.rbf = RBFFeatures(n_z or np.atleast_2d(A).shape[0], config.rbf)
        super().__init__(A, B, config, n_z, self.rbf.k)

    def _features(self, z: np.ndarray) -> np.ndarray:
        return self.rbf.phi(z)


class GPMRACController(BaselineController):
    """GP-MRAC: ``nu_ad`` is the posterior mean of a budgeted sparse online GP trained on
    model-error labels (Chowdhary et al., IEEE TNNLS 2015)."""

    name: ClassVar[str] = "gpmrac"
    uses_model_error_labels: ClassVar[bool] = True

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None = None
    ) -> None:
        super().__init__(A, B, config, n_z)
        gp = config.gp
        scale = broadcast("adaptive.gp.length_scale", gp.length_scale, self.n_z)
        self.gp = SparseOnlineGP(self.n_z, self.m, np.array(scale), gp.noise, gp.budget, gp.tol)

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        if self._label is not None and not self.frozen and _finite(self._label[1]):
            self.gp.update(*self._label)
        return self.gp.mean(z)

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out["gp_basis_vectors"] = float(self.gp.size)
        return out


@dataclass
class _InFlight:
    index: int
    due_s: float | None  # None after a reset: due one period after the next step
    blocking: bool = True


class _Unconfirmed:
    """Candidates accepted by the control step but not yet in a published BufferView."""

    def __init__(self, capacity: int, n: int, m: int, k: int) -> None:
        self.X = np.zeros((capacity, n))
        self.Y = np.zeros((capacity, m))
        self.phi = np.zeros((capacity, k))
        self.norm2 = np.zeros(capacity)
        self.seq = np.zeros(capacity, dtype=np.int64)
        self.count = 0

    @property
    def full(self) -> bool:
        return self.count == len(self.seq)

    def add(self, x: np.ndarray, y: np.ndarray, phi: np.ndarray, seq: int) -> None:
        i = self.count
        self.X[i], self.Y[i], self.phi[i], self.norm2[i], self.seq[i] = x, y, phi, phi @ phi, seq
        self.count += 1

    def gamma(self, phi: np.ndarray) -> float:
        return kernel_gamma(phi, self.phi[: self.count], self.norm2[: self.count])

    def after(self, seq: int) -> tuple[np.ndarray, np.ndarray]:
        rows = self.seq[: self.count] > seq
        return self.X[: self.count][rows].copy(), self.Y[: self.count][rows].copy()

    def confirm(self, seq: int) -> None:
        """Drop the rows the trainer has processed (seq <= ``seq``)."""
        keep = np.flatnonzero(self.seq[: self.count] > seq)
        for arr in (self.X, self.Y, self.phi, self.norm2, self.seq):
            arr[: len(keep)] = arr[keep]
        self.count = len(keep)


class DMRACController(_LawController):
    """Deep MRAC (Algorithm 1): D-MRGeN on the DNN's features, DNN retrained in a thread.

    At a publish, W takes the trained last layer ``theta_n`` (clipped to the projection
    ball): the new features come with the weights that were fitted to them, so nu_ad stays
    close to the DNN's estimate instead of pairing new features with weights adapted to the
    old ones; the resulting jump of nu_ad at the current state is recorded. In ``frozen``
    mode (the paper's retention test) nothing adapts or trains: nu_ad = ``theta_n^T Phi(x)``,
    the DNN itself as a feed-forward term.
    """

    name: ClassVar[str] = "dmrac"

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None = None
    ) -> None:
        n = n_z or np.atleast_2d(A).shape[0]  # the network's input is z
        m = np.atleast_2d(B).shape[1]
        self.net = DeepNet(n, m, config.network)
        k = self.net.k
        buf = config.buffer
        self.trainer = Trainer(
            self.net,
            FeatureBuffer(n, m, k, buf.p_max, buf.zeta_tol),
            config.trainer,
            buf.min_points,
        )
        self.uses_model_error_labels = config.label == "model_error"  # type: ignore[misc]
        super().__init__(A, B, config, n_z, k)
        self.snapshot = self.trainer.snapshot
        self.view = self.trainer.buffer.view(seq=0)
        self._unconfirmed = _Unconfirmed(buf.p_max, n, m, k)
        # Compile the feature and kernel-test kernels now: numba holds the GIL while it
        # compiles (or loads its cache), which must not happen mid-flight in either thread.
        self._phi = self.snapshot.phi(np.zeros(n))
        self.snapshot.phi_batch(np.zeros((1, n)))
        self.view.gamma(self._phi)
        self._unconfirmed.gamma(self._phi)
        self._seq = 0
        self._submitted_seq = 0
        self._round = 0
        self._inflight: _InFlight | None = None
        self._next_request_s = -np.inf
        self.rounds_published = 0
        self.last_jump = 0.0
        self.max_jump = 0.0
        self.candidates_overflow = 0
        self.last_error: str | None = None
        self.round_log: list[dict[str, Any]] = []
        if self.frozen:
            self.W = self.snapshot.theta_n.copy()
        else:
            self.trainer.start()

    # -- per step ----------------------------------------------------------------------
    def _features(self, z: np.ndarray) -> np.ndarray:
        return self.snapshot.phi(z)

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        if self.frozen:
            return super()._adapt(z, dt)
        assert self.t_s is not None
        self._collect_round(z, self.t_s)
        nu = super()._adapt(z, dt)
        if nu is not None and _finite(nu):
            self._record_candidate(z, nu)
        self._request_round(self.t_s)
        return nu

    def _record_candidate(self, z: np.ndarray, nu: np.ndarray) -> None:
        if self.config.label == "dmrgen":
            z_c, y_c = z, nu  # the D-MRGeN estimate W^T Phi(z), before this step's update
        elif self._label is not None and _finite(self._label[1]):
            z_c, y_c = self._label
        else:
            return
        # Novelty is pre-screened with Phi(z) (already computed) against what the control
        # step knows of B; the trainer re-tests with Phi(z_c) before inserting.
        phi = self._phi
        gamma = min(self.view.gamma(phi), self._unconfirmed.gamma(phi))
        if gamma < self.config.buffer.zeta_tol:
            return
        if self._unconfirmed.full:
            self.candidates_overflow += 1
            return
        self._seq += 1
        self._unconfirmed.add(z_c, y_c, phi, self._seq)

    def _request_round(self, t: float) -> None:
        if self._inflight is not None or not self.trainer.idle or t < self._next_request_s:
            return
        if self.view.count + self._unconfirmed.count < self.config.buffer.min_points:
            return
        X, Y = self._unconfirmed.after(self._submitted_seq)
        self._round += 1
        seed = self.config.network.seed * 1_000_003 + self._round
        self.trainer.submit(RoundRequest(self._round, X, Y, self._seq, seed))
        period = self.config.trainer.round_period_s
        self._inflight = _InFlight(self._round, t + period)
        self._submitted_seq = self._seq
        self._next_request_s = t + period

    def _collect_round(self, z: np.ndarray, t: float) -> None:
        flight = self._inflight
        if flight is None:
            return
        period = self.config.trainer.round_period_s
        if flight.due_s is None:
            flight.due_s = t + period
            self._next_request_s = t + period
        lockstep = self.config.trainer.lockstep and flight.blocking
        if lockstep:
            if t < flight.due_s - 1e-9:
                return
            result = self.trainer.wait(flight.index, LOCKSTEP_WAIT_S)
            if result is None:
                flight.blocking = False
                self.last_error = f"round {flight.index} later than {LOCKSTEP_WAIT_S} s"
                return
        else:
            result = self.trainer.latest
            if result is None or result.index < flight.index:
                return
        self._inflight = None
        self._apply(result, z, t)

    def _apply(self, result: RoundResult, z: np.ndarray, t: float) -> None:
        self.view = result.view
        self._unconfirmed.confirm(result.view.seq)
        if result.error is not None:
            self.last_error = result.error
        jump = None
        if result.snapshot is not None:
            nu_old = self.W.T @ self.snapshot.phi(z)
            self.snapshot = result.snapshot
            W = self.snapshot.theta_n.copy()
            self.W = clip_columns(W, self.config.law.w_max) if self.config.law.projection else W
            nu_new = self.W.T @ self.snapshot.phi(z)
            jump = self.last_jump = float(np.max(np.abs(nu_new - nu_old)))
            self.max_jump = max(self.max_jump, self.last_jump)
            self.rounds_published += 1
        self.round_log.append(
            {
                "round": result.index,
                "t_s": t,
                "wall_s": result.wall_s,
                "published": result.snapshot is not None,
                "nu_jump": jump,
                "error": result.error,
                "buffer_count": result.buffer_count,
                "buffer_sigma_min": result.buffer_sigma_min,
                "losses": result.losses,
            }
        )

    def reset(self, x0: np.ndarray) -> None:
        super().reset(x0)
        if getattr(self, "_inflight", None) is not None:
            self._inflight.due_s = None  # type: ignore[union-attr]
        self._next_request_s = -np.inf

    # -- state -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Weights, W and normalisation (the network's buffers), as tensors/arrays."""
        if self._inflight is not None:
            # the trainer may be mid-round on self.net; the snapshot is what control uses
            net_state = _snapshot_state(self.net, self.snapshot)
        else:
            net_state = {k: v.clone() for k, v in self.net.state_dict().items()}
        return {
            "net": net_state,
            "W": torch.from_numpy(self.W.copy()),
            "round": self.snapshot.round_index,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self._inflight is not None:
            raise RuntimeError("load a checkpoint before the first training round")
        self.net.load_state_dict(state["net"])
        self.snapshot = self.net.snapshot(round_index=int(state["round"]))
        self.trainer.snapshot = self.snapshot
        self.W = self.snapshot.theta_n.copy() if self.frozen else state["W"].numpy().copy()

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out.update(
            buffer_size=float(self.view.count),
            buffer_pending=float(self._unconfirmed.count),
            training_rounds=float(self.rounds_published),
            last_publish_jump=float(self.last_jump),
            max_publish_jump=float(self.max_jump),
            trainer_errors=float(self.trainer.errors),
            trainer_alive=float(self.trainer.alive),
            candidates_overflow=float(self.candidates_overflow),
        )
        return out

    def close(self) -> None:
        self.trainer.stop(timeout_s=1.0)


def _snapshot_state(net: DeepNet, snapshot: Any) -> dict[str, torch.Tensor]:
    """A state_dict rebuilt from a published snapshot (same keys as ``net.state_dict()``)."""
    arrays: list[np.ndarray] = []
    for weight, bias in snapshot.layers:
        arrays += [weight, bias]
    arrays += [snapshot.theta_n[:-1].T, snapshot.theta_n[-1]]
    params = iter(arrays)
    state: dict[str, torch.Tensor] = {}
    for key, value in net.state_dict().items():
        if key in ("offset", "scale"):
            state[key] = value.clone()
        else:
            state[key] = torch.tensor(np.asarray(next(params)), dtype=value.dtype)
    return state


CONTROLLERS: dict[str, type[BaselineController]] = {
    cls.name: cls for cls in (BaselineController, MRACController, GPMRACController, DMRACController)
}


def make_controller(
    name: str,
    A: np.ndarray,
    B: np.ndarray,
    config: AdaptiveConfig | dict[str, Any] | None = None,
    *,
    n_z: int | None = None,
) -> BaselineController:
    """Controller by name: ``baseline``, ``mrac``, ``gpmrac`` or ``dmrac``; ``n_z`` is the
    size of the adaptive element's input z (default: the state's, z = x)."""
    if name not in CONTROLLERS:
        raise ConfigError(
            f"config controller: unknown controller {name!r}; choose from {list(CONTROLLERS)}"
        )
    if config is None:
        config = AdaptiveConfig.paper()
    elif isinstance(config, dict):
        config = AdaptiveConfig.from_dict(config)
    return CONTROLLERS[name](A, B, config, n_z)
