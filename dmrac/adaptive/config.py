"""Configuration of the adaptive controllers, validated at the edge.

Every value is checked when a config object is built (directly or through ``from_dict``);
a bad value raises :class:`dmrac.errors.ConfigError` naming the key and the value, e.g.
``config adaptive.law.gamma: expected a positive number, got -1.0``. Past that point the
math modules trust their inputs.

``AdaptiveConfig.paper()`` gives the paper's numbers (Joshi & Chowdhary, Sec. VI): DNN 200-100
tanh, ``Gamma = 0.5 I``, ``eta = 0.01``, ``p_max = 250``, ``zeta_tol = 0.2``, 100 epochs per
round, reference model ``omega_n = 4 rad/s``, ``zeta = 0.5``, ``dt = 0.05 s``. The default
label is ``model_error`` (concurrent learning's ``B^+ (x_dot_hat - A x - B u)``, which
measures Delta itself, :mod:`dmrac.adaptive.labels`); ``label="dmrgen"`` is the paper's
``W^T Phi``, which without persistent excitation need not converge to Delta.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from dmrac.configtools import Section, Sections, Spec, fail, integer, param
from dmrac.errors import ConfigError

LABELS = ("model_error", "dmrgen")
ACTIVATIONS = ("tanh", "relu", "sigmoid")
OPTIMIZERS = ("sgd", "adam")
#: which stored point a new one replaces when B is full (``buffer.replacement``)
REPLACEMENTS = ("svd_max", "fifo", "random")
#: what W becomes when a round publishes new features (``law.publish``)
PUBLISH_RULES = ("reset", "carry", "refit")
#: where a default comes from: Joshi & Chowdhary, Sec. VI
PAPER = "the paper (Sec. VI)"


@dataclass(frozen=True)
class ReferenceConfig(Section):
    """Per-channel second-order reference model: x = [positions; rates], r = position commands.

    ``omega_n`` [rad/s] and ``zeta`` [-] are one value for all channels or one per channel;
    ``q`` scales ``Q = q I`` in the Lyapunov equation ``A_rm^T P + P A_rm + Q = 0``.
    """

    section: ClassVar[str] = "adaptive.reference"
    omega_n: tuple[float, ...] = param(
        (4.0,), scalar=True, positive=True, unit="rad/s", source=PAPER
    )
    zeta: tuple[float, ...] = param((0.5,), scalar=True, positive=True, source=PAPER)
    q: float = param(1.0, positive=True)


@dataclass(frozen=True)
class LawConfig(Section):
    """D-MRGeN / MRAC update ``W_dot = Gamma proj(W, Phi e^T P B)`` and the output guard.

    ``gamma``: ``Gamma = gamma I`` [-]; ``w_max``: radius of each column of W;
    ``projection_eps``: width of the smooth projection's boundary layer (fraction);
    ``normalize``: divide the law by ``1 + Phi^T Phi``; ``nu_max``: saturation of each
    component of ``nu_ad`` [units of u]; ``publish`` (DMRAC): at a publish W is ``reset`` to
    the trained last layer theta_n, ``carry``-ed over unchanged, or ``refit`` by ridge least
    squares of the buffer's labels on its new features; ``composite_gain`` [-]: k_c of
    the composite term, which also drives W by the model-error labels' prediction error
    (0: the paper's law; controllers without model-error labels ignore it).
    """

    section: ClassVar[str] = "adaptive.law"
    gamma: float = param(0.5, positive=True, source=PAPER)
    w_max: float = param(10.0, positive=True)
    projection: bool = param(True)
    projection_eps: float = param(0.1, positive=True, doc="below 1")
    normalize: bool = param(True)
    nu_max: float = param(10.0, positive=True, unit="units of u")
    publish: str = param("reset", choices=PUBLISH_RULES)
    composite_gain: float = param(0.0, nonneg=True)

    def check(self) -> None:
        if self.projection_eps >= 1.0:
            raise fail(f"{self.section}.projection_eps", "a number in (0, 1)", self.projection_eps)


def _layer_sizes(key: str, value: Any, spec: Spec) -> tuple[int, ...]:
    """One hidden layer size or a non-empty list of them, each an integer >= 1."""
    sizes = value if isinstance(value, list | tuple) else [value]
    if not sizes:
        raise fail(key, "at least one hidden layer size", value)
    return tuple(integer(f"{key}[{i}]", h, lo=1) for i, h in enumerate(sizes))


@dataclass(frozen=True)
class NetworkConfig(Section):
    """The DNN: hidden layer sizes, activation, linear output; input normalisation.

    The network sees ``(x - input_offset) / input_scale`` (one value for all states or one
    per state; units of x). ``seed`` initialises the weights.
    """

    section: ClassVar[str] = "adaptive.network"
    hidden: tuple[int, ...] = param((200, 100), kind=_layer_sizes, source=PAPER)
    activation: str = param("tanh", choices=ACTIVATIONS, source=PAPER)
    input_offset: tuple[float, ...] = param((0.0,), scalar=True, unit="units of x")
    input_scale: tuple[float, ...] = param((1.0,), scalar=True, positive=True, unit="units of x")
    seed: int = param(0, integer=True, lo=0)


@dataclass(frozen=True)
class BufferConfig(Section):
    """Buffer B: capacity ``p_max``, kernel-test threshold ``zeta_tol`` (0: every point is
    novel); training starts once B holds ``min_points`` (the paper's M); ``replacement``
    when B is full: ``svd_max`` (the paper's), ``fifo`` (the oldest point) or ``random``."""

    section: ClassVar[str] = "adaptive.buffer"
    p_max: int = param(250, integer=True, lo=2, source=PAPER)
    zeta_tol: float = param(0.2, nonneg=True, source=PAPER)
    min_points: int = param(32, integer=True, lo=2)
    replacement: str = param("svd_max", choices=REPLACEMENTS)

    def check(self) -> None:
        if self.min_points > self.p_max:
            raise fail(
                f"{self.section}.min_points", f"at most p_max = {self.p_max}", self.min_points
            )


@dataclass(frozen=True)
class TrainerConfig(Section):
    """Training rounds of the whole DNN on B's pairs, off the control path.

    ``lr`` is the paper's ``eta``; ``round_period_s`` [s, simulated] is the time from a
    round's request to its publish; with ``lockstep`` the result is applied exactly then
    (the control step waits if it is late), so a seeded run reproduces. ``weight_decay``:
    L2 penalty of the optimiser (Adam's, or SGD's as ``p -= eta (g + wd p)``);
    ``early_stopping``: publish the weights of the epoch with the lowest validation loss
    (the round still runs all ``epochs``; needs ``val_fraction > 0``).
    """

    section: ClassVar[str] = "adaptive.trainer"
    epochs: int = param(100, integer=True, lo=1, source=PAPER)
    lr: float = param(0.01, positive=True, source=PAPER)
    batch_size: int = param(32, integer=True, lo=1)
    optimizer: str = param("sgd", choices=OPTIMIZERS)
    val_fraction: float = param(0.15, nonneg=True, doc="below 0.5")
    test_fraction: float = param(0.15, nonneg=True, doc="below 0.5")
    round_period_s: float = param(2.0, positive=True, unit="s, simulated")
    lockstep: bool = param(True)
    weight_decay: float = param(0.0, nonneg=True)
    early_stopping: bool = param(False)

    def check(self) -> None:
        s = self.section
        for key in ("val_fraction", "test_fraction"):
            if getattr(self, key) >= 0.5:
                raise fail(f"{s}.{key}", "a fraction in [0, 0.5)", getattr(self, key))
        if self.early_stopping and self.val_fraction == 0.0:
            raise fail(f"{s}.early_stopping", "false with val_fraction = 0", True)


@dataclass(frozen=True)
class RBFConfig(Section):
    """MRAC's fixed Gaussian RBF features: a grid of ``n_per_dim`` centres per state over
    ``[lower, upper]`` (units of x; scalar or per state), width ``sigma`` in the same units
    divided by the grid spacing (1.0: neighbours overlap at exp(-1/2)). The grid has
    ``n_per_dim ** n`` centres."""

    section: ClassVar[str] = "adaptive.rbf"
    lower: tuple[float, ...] = param((-2.0,), scalar=True, unit="units of x")
    upper: tuple[float, ...] = param((2.0,), scalar=True, unit="units of x")
    n_per_dim: int = param(5, integer=True, lo=2)
    sigma: float = param(1.0, positive=True, unit="grid spacings")


@dataclass(frozen=True)
class GPConfig(Section):
    """GP-MRAC: budgeted sparse online GP (Csato & Opper) with a squared-exponential kernel.

    ``length_scale`` [units of x; scalar or per state], ``noise`` = measurement noise std of
    the labels [units of u], ``budget`` basis vectors, ``tol``: kernel linear independence
    threshold for adding a basis vector.
    """

    section: ClassVar[str] = "adaptive.gp"
    budget: int = param(100, integer=True, lo=2)
    length_scale: tuple[float, ...] = param((0.5,), scalar=True, positive=True, unit="units of x")
    noise: float = param(0.05, positive=True, unit="units of u")
    tol: float = param(1e-3, positive=True)


@dataclass(frozen=True)
class SupervisorConfig(Section):
    """The supervisor of the learned element (:mod:`dmrac.adaptive.supervisor`): when the
    controller stops trusting nu_ad and flies the baseline law (nu_ad = 0).

    - ``enabled``: watch at all;
    - ``nu_bound_factor`` [-], ``nu_bound_time_s`` [s]: the raw nu_ad (before the law's
      saturation at ``law.nu_max``) may exceed ``nu_bound_factor x nu_max`` in a component
      for less than this long (0: not at all);
    - ``weights_bound_time_s`` [s]: a column of W may sit on the projection radius
      ``law.w_max`` for less than this long;
    - ``error_threshold`` [units of x], ``divergence_time_s`` [s]: the tracking error |e|
      may grow past the threshold while |nu_ad| grows for less than this long;
    - ``val_loss_ratio`` [-]: a training round whose final validation loss is above this
      multiple of the last published round's is not published;
    - ``resume_after_round``: a round published after a fallback brings the learned law
      back (else the fallback holds for the rest of the run).

    The defaults trip on no flight of the quick study (``dmrac experiment paper --quick``;
    the margins are in docs/architecture.md, "The supervisor").
    """

    section: ClassVar[str] = "adaptive.supervisor"
    enabled: bool = param(True)
    nu_bound_factor: float = param(3.0, lo=1.0)
    nu_bound_time_s: float = param(0.04, nonneg=True, unit="s")
    weights_bound_time_s: float = param(2.0, nonneg=True, unit="s")
    error_threshold: float = param(1.0, positive=True, unit="units of x")
    divergence_time_s: float = param(3.0, nonneg=True, unit="s")
    val_loss_ratio: float = param(100.0, lo=1.0)
    resume_after_round: bool = param(False)


@dataclass(frozen=True)
class AdaptiveConfig(Sections):
    """Everything the controllers of :func:`dmrac.adaptive.make_controller` read.

    ``dt`` [s]: nominal control step (the step's own ``dt`` argument is what integrates);
    ``label``: ``model_error`` or ``dmrgen``; ``frozen``: the paper's retention mode (no W
    update, no training); ``derivative_tau_s`` [s]: time constant of the first-order filter
    on the finite-difference state derivative used for ``model_error`` labels (0: none).
    """

    where: ClassVar[str] = "adaptive"
    top: ClassVar[bool] = False

    dt: float = param(0.05, positive=True, unit="s", source=PAPER)
    label: str = param("model_error", choices=LABELS)
    frozen: bool = param(False)
    derivative_tau_s: float = param(0.0, nonneg=True, unit="s")
    reference: ReferenceConfig = ReferenceConfig()
    law: LawConfig = LawConfig()
    network: NetworkConfig = NetworkConfig()
    buffer: BufferConfig = BufferConfig()
    trainer: TrainerConfig = TrainerConfig()
    rbf: RBFConfig = RBFConfig()
    gp: GPConfig = GPConfig()
    supervisor: SupervisorConfig = SupervisorConfig()

    @classmethod
    def paper(cls) -> AdaptiveConfig:
        """The paper's numbers (the dataclass defaults are these)."""
        return cls()


def broadcast(key: str, values: tuple[float, ...], size: int) -> tuple[float, ...]:
    """One value for all ``size`` entries, or exactly ``size`` values."""
    if len(values) == 1:
        return values * size
    if len(values) != size:
        raise ConfigError(f"config {key}: expected 1 or {size} values, got {list(values)}")
    return values
