"""The inner-loop controllers behind one interface: baseline, MRAC, GP-MRAC, DMRAC.

Symbols (paper Sec. III-V):
  x, r, u     state (n), command, control (m); plant ``x_dot = A x + B (u + Delta(z))``
  z           the state the uncertainty depends on (n_z), the adaptive element's input;
              ``z = x`` unless the caller passes it (the companion's position configuration
              can feed it flight-state signals, e.g. altitude and velocity, while x is
              the tracking error: ``controller.position_input``)
  x_rm        reference-model state, ``x_rm_dot = A_rm x_rm + B_rm r`` (discretised exactly)
  e           ``x - x_rm`` (the paper writes ``x_rm - x``, but its error dynamics and the
              law's sign need this one; see :mod:`dmrac.adaptive.law`)
  u           ``-K x + K_r r - nu_ad``
  nu_ad       adaptive element: 0 (baseline), ``W^T Phi(z)`` (MRAC: RBF features; DMRAC: DNN
              features), or the GP posterior mean at z (GP-MRAC)
  W, Gamma    weights and learning rate of ``W_dot = Gamma proj(W, Phi e^T P B)``, plus,
              with ``law.composite_gain`` k_c > 0 and model-error labels (y at z_y), the
              composite term ``-k_c Gamma Phi(z_y) (W^T Phi(z_y) - y)^T`` (normalised;
              :mod:`dmrac.adaptive.law`)

Safety ("guard every learned output"): nu_ad is saturated to ``law.nu_max`` per component; a
non-finite Phi or nu_ad is a fault: nu_ad = 0 for that step (the baseline acts alone), the
weights are not updated, and ``fallbacks`` counts it. A controller with a learned element
also has a :class:`~dmrac.adaptive.supervisor.Supervisor` (``supervisor``): once one of its
rules holds, nu_ad = 0 and nothing adapts until the end of the run (or a fresh good round,
if configured). Faults for tests and demos are injected with :meth:`inject_faults`
(:mod:`dmrac.adaptive.faults`), into the raw output that the guards see.

One DMRAC step (Algorithm 1, fast time scale): apply a published training round if due;
Phi(z) from the current snapshot; nu_ad; W update; candidate (z, y) through the kernel test
into the queue for the trainer; request the next round when the trainer is idle. The
rounds themselves are :mod:`dmrac.adaptive.rounds`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

from dmrac.adaptive.baseline import AdaptiveController, BaselineController, _finite
from dmrac.adaptive.buffer import FeatureBuffer
from dmrac.adaptive.config import AdaptiveConfig, broadcast
from dmrac.adaptive.faults import Fault
from dmrac.adaptive.features import RBFFeatures
from dmrac.adaptive.gp import SparseOnlineGP
from dmrac.adaptive.law import AdaptiveLaw
from dmrac.adaptive.network import DeepNet, FeatureSnapshot
from dmrac.adaptive.projection import clip_columns
from dmrac.adaptive.rounds import TrainingRounds
from dmrac.adaptive.supervisor import RoundGate
from dmrac.adaptive.trainer import RoundResult, Trainer
from dmrac.errors import ConfigError


class _LawController(BaselineController):
    """``nu_ad = W^T Phi(x)`` with the adaptive law; subclasses provide Phi."""

    learned: ClassVar[bool] = True

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        config: AdaptiveConfig,
        n_z: int | None,
        k: int,
        *,
        model_error_labels: bool = False,
    ) -> None:
        super().__init__(A, B, config, n_z, model_error_labels=model_error_labels)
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
        if not self.frozen and not self.supervised_out:
            self.W = self.law.step(self.W, phi, self.e, dt)
            self._composite(dt)
        return nu

    def _composite(self, dt: float) -> None:
        """The law's composite term on this step's model-error label, if it has one."""
        k_c = self.config.law.composite_gain
        if k_c <= 0.0 or self._label is None or not _finite(self._label[1]):
            return
        z_y, y = self._label
        phi_y = self._features(z_y)
        if _finite(phi_y):
            self.W = self.law.composite_step(self.W, phi_y, y, k_c, dt)

    def _weights(self) -> np.ndarray | None:
        return self.W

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
    learned: ClassVar[bool] = True

    def __init__(
        self, A: np.ndarray, B: np.ndarray, config: AdaptiveConfig, n_z: int | None = None
    ) -> None:
        super().__init__(A, B, config, n_z, model_error_labels=True)
        gp = config.gp
        scale = broadcast("adaptive.gp.length_scale", gp.length_scale, self.n_z)
        self.gp = SparseOnlineGP(self.n_z, self.m, np.array(scale), gp.noise, gp.budget, gp.tol)

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        if (
            self._label is not None
            and not self.frozen
            and not self.supervised_out
            and _finite(self._label[1])
        ):
            self.gp.update(*self._label)
        return self.gp.mean(z)

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out["gp_basis_vectors"] = float(self.gp.size)
        return out


class DMRACController(_LawController):
    """Deep MRAC (Algorithm 1): D-MRGeN on the DNN's features, DNN retrained in a thread.

    The rounds with the trainer (requests, results, the buffer's view, the published
    snapshot) are :attr:`rounds`' business (:class:`~dmrac.adaptive.rounds.TrainingRounds`);
    this class is the law around them. At a publish, W takes the trained last layer
    ``theta_n`` (clipped to the projection ball): the new features come with the weights
    that were fitted to them, so nu_ad stays close to the DNN's estimate instead of pairing
    new features with weights adapted to the old ones; the resulting jump of nu_ad at the
    current input is recorded. In ``frozen`` mode (the paper's retention test) nothing
    adapts or trains: nu_ad = ``theta_n^T Phi(z)``, the DNN itself as a feed-forward term.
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
            FeatureBuffer(
                n,
                m,
                k,
                buf.p_max,
                buf.zeta_tol,
                replacement=buf.replacement,
                seed=config.network.seed,
            ),
            config.trainer,
            buf.min_points,
            RoundGate(config.supervisor),
            refit=config.law.publish == "refit",
        )
        self.rounds = TrainingRounds(self.trainer, config, n, m)
        super().__init__(A, B, config, n_z, k, model_error_labels=config.label == "model_error")
        self._phi = self.snapshot.phi(np.zeros(n))
        if self.frozen:
            self.W = self.snapshot.theta_n.copy()
        else:
            self.trainer.start()

    @property
    def snapshot(self) -> FeatureSnapshot:
        """The published network the control step evaluates."""
        return self.rounds.snapshot

    # -- per step ----------------------------------------------------------------------
    def _features(self, z: np.ndarray) -> np.ndarray:
        return self.rounds.snapshot.phi(z)

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        if self.frozen:
            return super()._adapt(z, dt)
        assert self.t_s is not None
        if self.trainer.failure is not None and self.supervisor is not None:
            self.supervisor.trainer_failed(self.t_s, self.trainer.failure)
        result = self.rounds.collect(self.t_s)
        if result is not None:
            self.apply_round(result, z, self.t_s)
        nu = super()._adapt(z, dt)
        if nu is not None and _finite(nu):
            self._offer_candidate(z, nu)
        self.rounds.request(self.t_s)
        return nu

    def _offer_candidate(self, z: np.ndarray, nu: np.ndarray) -> None:
        if self.config.label == "dmrgen":
            z_c, y_c = z, nu  # the D-MRGeN estimate W^T Phi(z), before this step's update
        elif self._label is not None and _finite(self._label[1]):
            z_c, y_c = self._label
        else:
            return
        # novelty is pre-screened with Phi(z), already computed this step
        self.rounds.offer(z_c, y_c, self._phi)

    def apply_round(self, result: RoundResult, z: np.ndarray, t_s: float) -> None:
        """Take up a trainer round at input ``z`` and control time ``t_s`` [s]: with new
        weights, W takes the ``law.publish`` rule's value (theta_n by default; projected)
        and the jump of nu_ad at z is recorded."""
        jump = None
        if result.snapshot is not None:
            nu_old = self.W.T @ self.snapshot.phi(z)
            rule = self.config.law.publish
            if rule == "carry":
                W = self.W.copy()
            elif rule == "refit" and result.W_refit is not None:
                W = result.W_refit.copy()
            else:
                W = result.snapshot.theta_n.copy()
            self.W = clip_columns(W, self.config.law.w_max) if self.config.law.projection else W
            nu_new = self.W.T @ result.snapshot.phi(z)
            jump = float(np.max(np.abs(nu_new - nu_old)))
        self.rounds.apply(result, t_s, jump)
        if self.supervisor is not None:
            why_not = result.rejected or result.error
            self.supervisor.on_round(t_s, result.index, result.snapshot is not None, why_not)

    def _has_trainer(self) -> bool:
        return not self.frozen

    def _start_fault(self, fault: Fault) -> None:
        if fault.name == "trainer-crash":
            self.trainer.inject_crash()

    def reset(self, x0: np.ndarray) -> None:
        super().reset(x0)
        self.rounds.restart()

    # -- state -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Network weights with their input normalisation, W and the round they are from."""
        net_state, round_index = self.rounds.network_state()
        return {"net": net_state, "W": torch.from_numpy(self.W.copy()), "round": round_index}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Load a :meth:`state_dict` before the first round; frozen, W is the network's
        own last layer."""
        self.rounds.load_network_state(state["net"], int(state["round"]))
        self.W = self.snapshot.theta_n.copy() if self.frozen else state["W"].numpy().copy()

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out.update(self.rounds.internals())
        return out

    def close(self) -> None:
        self.trainer.stop(timeout_s=1.0)


__all__ = [
    "CONTROLLERS",
    "AdaptiveController",
    "BaselineController",
    "DMRACController",
    "GPMRACController",
    "MRACController",
    "make_controller",
]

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
