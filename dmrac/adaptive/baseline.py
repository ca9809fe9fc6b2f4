"""The baseline controller (``nu_ad = 0``) and the interface every controller implements.

Symbols (paper Sec. III-V):
  x, r, u     state (n), command, control (m); plant ``x_dot = A x + B (u + Delta(z))``
  z           the adaptive element's input (n_z); ``z = x`` unless the caller passes it
  x_rm        reference-model state, ``x_rm_dot = A_rm x_rm + B_rm r`` (discretised exactly)
  e           ``x - x_rm`` (see :mod:`dmrac.adaptive.law` for the sign)
  u           ``-K x + K_r r - nu_ad``
  nu_ad       the adaptive element's output, saturated to ``law.nu_max`` per component

A controller with a learned element (``learned``) also has a
:class:`~dmrac.adaptive.supervisor.Supervisor` (``supervisor``): once one of its rules
holds, nu_ad = 0 and nothing adapts until the end of the run (or a fresh good round, if
configured). Faults for tests and demos are injected with :meth:`inject_faults`
(:mod:`dmrac.adaptive.faults`), into the raw output that the guards see.

Numpy and scipy only (no torch, no numba unless model-error labels are asked for): the
frozen runtime (:mod:`dmrac.adaptive.frozen`) builds on this class.
"""

from __future__ import annotations

import math
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from dmrac.adaptive.config import AdaptiveConfig
from dmrac.adaptive.faults import LEARNED_BIAS_FACTOR, NEEDS_TRAINER, Fault, FaultSchedule
from dmrac.adaptive.reference_model import design_second_order
from dmrac.adaptive.supervisor import Supervisor
from dmrac.errors import UserError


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

    def command_realized(self, u: np.ndarray) -> None: ...

    def internals(self) -> dict[str, float]: ...

    def close(self) -> None: ...


class BaselineController:
    """``nu_ad = 0``: the matching-condition baseline alone (also the others' base class).

    ``__init__`` calls no method that a subclass overrides (``reset``, ``_adapt``,
    ``_features``, ``internals``), so a subclass is free to set its fields before or after
    calling it; :meth:`reset` is for a new run of a built controller.
    """

    name: ClassVar[str] = "baseline"
    #: nu_ad comes from something learned (a supervisor watches it); the baseline's is 0
    learned: ClassVar[bool] = False

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        config: AdaptiveConfig,
        n_z: int | None = None,
        *,
        model_error_labels: bool = False,
    ) -> None:
        """``model_error_labels``: compute a model-error label each step (``_label``)."""
        self.config = config
        self.uses_model_error_labels = model_error_labels
        ref = config.reference
        self.rm = design_second_order(A, B, ref.omega_n, ref.zeta, ref.q)
        self.n, self.m = self.rm.n, self.rm.m
        self.n_z = self.n if n_z is None else n_z
        self.frozen = config.frozen
        self.labeler = None
        if model_error_labels:  # compiled with numba: only where the labels are wanted
            from dmrac.adaptive.labels import ModelErrorLabeler

            self.labeler = ModelErrorLabeler(self.rm.A, self.rm.B, config.derivative_tau_s)
        self._disc: tuple[float, np.ndarray, np.ndarray] | None = None
        self.fallbacks = 0
        self.saturations = 0
        law = config.law
        self.supervisor = (
            Supervisor(
                config.supervisor,
                law.nu_max,
                law.w_max if law.projection and not config.frozen else None,  # frozen W stays
            )
            if self.learned
            else None
        )
        self._faults: FaultSchedule | None = None
        #: (control time [s], text) of each injected fault as it started
        self.fault_events: list[tuple[float, str]] = []
        self.nu_raw_peak = 0.0  # largest |component| of this step's nu_ad before any guard
        self._start_run(np.zeros(self.n))

    def reset(self, x0: np.ndarray) -> None:
        """``x_rm := x0``; clears per-run state (learned weights and data are kept)."""
        self._start_run(x0)

    def _start_run(self, x0: np.ndarray) -> None:
        """The per-run state of this class (``__init__`` and :meth:`reset`)."""
        self.x_rm = np.array(x0, dtype=float)
        self.e = np.zeros(self.n)
        self.nu_ad = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.t_s: float | None = None
        self.fault = False
        if self.labeler is not None:
            self.labeler.reset()
        self._label: tuple[np.ndarray, np.ndarray] | None = None
        if self._faults is not None:
            self._faults.restart()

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
        if self._faults is not None:
            nu = self._inject(nu)
        self.fault = nu is None or not _finite(nu)
        if self.fault:
            self.fallbacks += 1
            self.nu_raw_peak = math.nan
            nu = raw = np.zeros(self.m)
        else:
            raw = nu
            nu_max = self.config.law.nu_max
            self.nu_raw_peak = max(map(abs, nu.tolist()))
            if self.nu_raw_peak > nu_max:
                self.saturations += 1
                nu = np.clip(nu, -nu_max, nu_max)
        if self.supervisor is not None and self.supervisor.step(
            self.t_s, self.nu_raw_peak, not self.fault, self.e, raw, self._weights()
        ):
            nu = np.zeros(self.m)
        self.nu_ad = nu
        self.u = -self.rm.K @ x + self.rm.K_r @ r - nu
        if self.uses_model_error_labels:
            self.labeler.record(x, self.u, z_in)
        Ad, Bd = self._discrete(dt)
        self.x_rm = Ad @ self.x_rm + Bd @ r
        return self.u

    @property
    def last_label(self) -> tuple[np.ndarray, np.ndarray] | None:
        """This step's model-error label ``(z_y, y)`` (None without labels or before the
        second step)."""
        return self._label

    def command_realized(self, u: np.ndarray) -> None:
        """What this step's u becomes on the way to the plant (a caller's saturation or
        actuator model), for the model-error labels; without labels nothing."""
        if self.labeler is not None:
            self.labeler.realized(u)

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        """Raw nu_ad at z (None on a fault); subclasses also update their estimate here."""
        return np.zeros(self.m)

    def _discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if self._disc is None or self._disc[0] != dt:
            self._disc = (dt, *self.rm.discretize(dt))
        return self._disc[1], self._disc[2]

    def _weights(self) -> np.ndarray | None:
        """The weights the supervisor watches (None: no weights)."""
        return None

    @property
    def supervised_out(self) -> bool:
        """The supervisor has the baseline law flying: nothing adapts."""
        return self.supervisor is not None and self.supervisor.fallback

    # -- fault injection ---------------------------------------------------------------
    def inject_faults(self, faults: tuple[Fault, ...] | list[Fault]) -> None:
        """Act out ``faults`` in this controller's coming runs (tests and demos only)."""
        for fault in faults:
            if not self.learned:
                raise UserError(
                    f"--fault {fault}: the {self.name} controller has no learned element"
                )
            if fault.name in NEEDS_TRAINER and not self._has_trainer():
                raise UserError(
                    f"--fault {fault}: the {self.name} controller has no training thread"
                )
        self._faults = FaultSchedule(tuple(faults)) if faults else None

    def _has_trainer(self) -> bool:
        return False

    def _inject(self, nu: np.ndarray | None) -> np.ndarray | None:
        assert self._faults is not None and self.t_s is not None
        acting, new = self._faults.due(self.t_s)
        for fault in new:
            self.fault_events.append((self.t_s, f"fault injected: {fault}"))
            self._start_fault(fault)
        for fault in acting:
            if nu is None:
                break
            if fault.name == "learned-nan":
                nu = nu + math.nan
            elif fault.name == "learned-bias":
                nu = nu + LEARNED_BIAS_FACTOR * self.config.law.nu_max
        return nu

    def _start_fault(self, fault: Fault) -> None:
        """A fault that acts once, when it starts (subclasses: the trainer's)."""

    def internals(self) -> dict[str, float]:
        out = {
            "e_norm": float(np.linalg.norm(self.e)),
            "nu_norm": float(np.linalg.norm(self.nu_ad)),
            "fallbacks": float(self.fallbacks),
            "fallback": float(self.fault),
            "saturations": float(self.saturations),
        }
        if self.supervisor is not None:
            out["nu_raw_peak"] = float(self.nu_raw_peak)
            out["supervisor_fallback"] = float(self.supervisor.fallback)
            out["supervisor_fallbacks"] = float(self.supervisor.fallbacks)
        return out

    def close(self) -> None:
        """Nothing to stop; subclasses with threads override."""
