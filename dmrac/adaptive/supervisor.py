"""The supervisor of the learned element: when to stop trusting nu_ad and fly the baseline law.

Symbols:
  nu_ad    the learned element's output (m), raw: before the law saturates it at nu_max
  W        the law's weights (k x m); projection keeps each column in |w_j| <= w_max
  e        the tracking error ``x - x_rm`` (n); |.| is the Euclidean norm
  t_s      control time [s]

The fallback is the baseline law, ``nu_ad = 0`` (the controller also stops adapting W).
Rules, each with its setting in ``adaptive.supervisor``
(:class:`~dmrac.adaptive.config.SupervisorConfig`); the first that holds starts a fallback:

  non-finite    nu_ad has a NaN or inf entry: at once
  nu bound      a component of nu_ad beyond ``nu_bound_factor x nu_max`` for
                ``nu_bound_time_s`` (0: at once). The law's saturation at nu_max is its
                normal guard, and normal flights sit on it for a second or more; an output
                far beyond it is a fault, and every step of it flies nu_max (a rate command
                at its limit in the attitude configuration), so the time is short
  weights       a column of W on the projection radius (within ``W_BOUND_TOL``) for
                ``weights_bound_time_s``
  divergence    over consecutive windows of ``DIVERGENCE_WINDOW_S`` lasting
                ``divergence_time_s``, |e| ended each window above ``error_threshold`` and
                both |e| and |nu_ad| grew within it
  trainer       the training thread has died

Training rounds (:class:`RoundGate`, called in the trainer's thread before a publish): a
round whose final validation loss exceeds ``val_loss_ratio`` times the last published
round's is not published (a non-finite loss already fails the round in the trainer). The
control side logs every round that published nothing (:meth:`Supervisor.on_round`).

Return: with ``resume_after_round`` the first round published after a fallback began
brings the learned law back, with every rule's timer started anew; otherwise the fallback
holds for the rest of the run (a controller without rounds, MRAC or GP-MRAC, never
returns). Pure logic: no I/O, no threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dmrac.adaptive.config import SupervisorConfig
from dmrac.timers import HeldTimer

#: a column of W is "on the projection radius" within this fraction of w_max
W_BOUND_TOL = 1e-3
#: the divergence rule compares |e| and |nu_ad| at the ends of windows this long [s]
DIVERGENCE_WINDOW_S = 0.5
#: validation losses below this [units of nu_ad squared] count as this, so that the ratio
#: test does not refuse a round for growing from a loss of practically zero
VAL_LOSS_FLOOR = 1e-6
#: tolerance [s] on elapsed control times (sums of float steps)
_TIME_TOL_S = 1e-9


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


@dataclass(frozen=True)
class SupervisorEvent:
    """``kind``: ``fallback`` (the baseline law took over), ``resume`` (the learned law is
    back) or ``round`` (a training round published nothing); ``t_s`` control time [s]."""

    t_s: float
    kind: str
    reason: str


class Supervisor:
    """Watches one controller's learned element; :attr:`fallback` says the baseline flies.

    ``nu_max``: the law's saturation of nu_ad; ``w_max``: the projection radius of W's
    columns (None: no projection, so no weights rule). Single-threaded: the control
    thread calls it once per step (:meth:`step`) and once per applied round
    (:meth:`on_round`).
    """

    def __init__(self, config: SupervisorConfig, nu_max: float, w_max: float | None) -> None:
        self.config = config
        self._nu_limit = config.nu_bound_factor * nu_max
        self._w_limit = None if w_max is None else (1.0 - W_BOUND_TOL) * w_max
        self._column_norm = None
        if w_max is not None:  # numba-compiled: loaded only where weights move
            from dmrac.adaptive.projection import max_column_norm

            max_column_norm(np.zeros((1, 1)))  # compiled (or its cache loaded) now, not mid-flight
            self._column_norm = max_column_norm
        self.fallback = False
        self.fallbacks = 0
        self.events: list[SupervisorEvent] = []
        self._trainer_failure: str | None = None
        self._restart_rules()

    def _restart_rules(self) -> None:
        self._nu_timer = HeldTimer()
        self._w_timer = HeldTimer()
        self._window: tuple[float, float, float] | None = None  # (t_s, |e|, |nu_ad|)
        self._growing_s = 0.0

    # -- per step -------------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        nu_peak: float,
        finite: bool,
        e: np.ndarray,
        nu: np.ndarray,
        W: np.ndarray | None = None,
    ) -> bool:
        """One control step's outputs: ``nu_peak`` the largest |component| of the raw
        nu_ad ``nu``, ``finite`` whether all of it is finite, ``e`` the tracking error,
        ``W`` the weights (None: the element has none). Returns :attr:`fallback` after
        this step (True: fly nu_ad = 0)."""
        if self.fallback or not self.config.enabled:
            return self.fallback
        cfg = self.config
        if not finite:
            self._fall_back(t_s, "nu_ad non-finite")
            return True
        over_s = self._nu_timer.held_s(nu_peak > self._nu_limit, t_s)
        if nu_peak > self._nu_limit and over_s >= cfg.nu_bound_time_s - _TIME_TOL_S:
            self._fall_back(
                t_s,
                f"nu_ad beyond {self._nu_limit:g} for {over_s:.2f} s (peak {nu_peak:.3g})",
            )
            return True
        if W is not None and self._w_limit is not None:
            at_bound = self._column_norm(W) >= self._w_limit
            at_s = self._w_timer.held_s(at_bound, t_s)
            if at_bound and at_s >= cfg.weights_bound_time_s - _TIME_TOL_S:
                self._fall_back(t_s, f"weights on the projection bound for {at_s:.2f} s")
                return True
        if self._diverging(t_s, e, nu):
            self._fall_back(
                t_s,
                f"tracking error {self._window[1]:.3g} above {cfg.error_threshold:g} and "
                f"growing with nu_ad for {self._growing_s:.2f} s",
            )
            return True
        return False

    def _diverging(self, t_s: float, e: np.ndarray, nu: np.ndarray) -> bool:
        """The divergence rule, evaluated at the end of each window (the norms only
        there)."""
        if self._window is None:
            self._window = (t_s, _norm(e), _norm(nu))
            return False
        t0, e0, nu0 = self._window
        if t_s - t0 < DIVERGENCE_WINDOW_S - _TIME_TOL_S:
            return False
        e_norm, nu_norm = _norm(e), _norm(nu)
        growing = e_norm > self.config.error_threshold and e_norm > e0 and nu_norm > nu0
        self._growing_s = self._growing_s + (t_s - t0) if growing else 0.0
        self._window = (t_s, e_norm, nu_norm)
        return self._growing_s >= self.config.divergence_time_s - _TIME_TOL_S

    # -- trainer and rounds ---------------------------------------------------------------
    def trainer_failed(self, t_s: float, failure: str) -> None:
        """The training thread has died with ``failure``: fall back (once)."""
        if self._trainer_failure is not None:
            return
        self._trainer_failure = failure
        if self.config.enabled and not self.fallback:
            self._fall_back(t_s, f"trainer thread died: {failure}")

    def on_round(self, t_s: float, index: int, published: bool, why_not: str | None) -> None:
        """An applied round: ``published`` new weights, or not (``why_not``: the error or
        the gate's reason)."""
        if not self.config.enabled:
            return
        if not published:
            if why_not is not None:
                self.events.append(
                    SupervisorEvent(t_s, "round", f"round {index} not published: {why_not}")
                )
            return
        if self.fallback and self.config.resume_after_round and self._trainer_failure is None:
            self.fallback = False
            self._restart_rules()
            self.events.append(
                SupervisorEvent(t_s, "resume", f"learned law resumed: round {index} published")
            )

    # -- bookkeeping ----------------------------------------------------------------------
    def _fall_back(self, t_s: float, reason: str) -> None:
        self.fallback = True
        self.fallbacks += 1
        self.events.append(SupervisorEvent(t_s, "fallback", reason))


class RoundGate:
    """Decides in the trainer's thread whether a trained round may publish.

    Keeps the last published round's final validation loss; single-threaded (the trainer
    thread only)."""

    def __init__(self, config: SupervisorConfig) -> None:
        self.config = config
        self.last_val_loss: float | None = None

    def refuse(self, losses: dict[str, tuple[float, ...]]) -> str | None:
        """Why a round with per-epoch ``losses`` must not publish (None: it may). A
        published round's validation loss becomes the reference for the next."""
        val = losses.get("val", ())
        if not self.config.enabled or not val:
            return None
        loss = float(val[-1])
        if not math.isfinite(loss):
            return f"validation loss {loss}"
        last = self.last_val_loss
        if last is not None and loss > self.config.val_loss_ratio * max(last, VAL_LOSS_FLOOR):
            return (
                f"validation loss {loss:.3g} above {self.config.val_loss_ratio:g} x the last "
                f"published round's {last:.3g}"
            )
        self.last_val_loss = loss
        return None
