"""The supervisor of the learned element: each rule on its own (synthetic outputs), the
round gate in a real trainer, injected faults in real controllers, and a diverging
(flipped-sign) law on wing rock caught and flown back on nu_ad = 0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.adaptive.buffer import FeatureBuffer
from dmrac.adaptive.config import (
    AdaptiveConfig,
    NetworkConfig,
    SupervisorConfig,
    TrainerConfig,
)
from dmrac.adaptive.controllers import make_controller
from dmrac.adaptive.faults import LEARNED_BIAS_FACTOR, Fault
from dmrac.adaptive.network import DeepNet
from dmrac.adaptive.supervisor import (
    DIVERGENCE_WINDOW_S,
    VAL_LOSS_FLOOR,
    W_BOUND_TOL,
    RoundGate,
    Supervisor,
)
from dmrac.adaptive.trainer import RoundRequest, Trainer
from dmrac.errors import ConfigError, UserError
from tests.adaptive.wing_rock import PLANT, config, final_rms, run

DT = 0.02
NU_MAX = 10.0
W_MAX = 10.0
E = np.array([0.1, 0.0])  # a small tracking error
NU = np.ones(2)
NAN_NU = np.array([math.nan, 0.0])


def supervisor(**changes) -> Supervisor:
    return Supervisor(SupervisorConfig(**changes), NU_MAX, W_MAX)


def feed(sup: Supervisor, seconds: float, t0: float = 0.0, **outputs) -> float:
    """Step ``sup`` every DT for ``seconds`` with fixed outputs; returns the last time."""
    values = {"nu_peak": 1.0, "finite": True, "e": np.array([0.1]), "nu": np.ones(1), "W": None}
    values.update(outputs)
    t = t0
    for i in range(int(round(seconds / DT)) + 1):
        t = t0 + i * DT
        sup.step(t, **values)
    return t


def test_non_finite_nu_falls_back_at_once_and_stays() -> None:
    sup = supervisor()
    feed(sup, 1.0)
    assert not sup.fallback
    assert sup.step(1.02, math.nan, False, E, NAN_NU)
    assert sup.fallback and sup.fallbacks == 1
    assert [(e.kind, e.reason) for e in sup.events] == [("fallback", "nu_ad non-finite")]
    feed(sup, 1.0, t0=1.04)  # good outputs again: the fallback holds
    assert sup.fallback and sup.fallbacks == 1


def test_nu_beyond_its_bound_for_the_set_time_falls_back() -> None:
    limit = 2.0 * NU_MAX
    sup = supervisor(nu_bound_factor=2.0, nu_bound_time_s=0.1)
    feed(sup, 5.0, nu_peak=limit)  # on the bound is not beyond it
    feed(sup, 0.08, t0=5.02, nu_peak=limit * 1.5)  # beyond, but not for 0.1 s
    feed(sup, 0.0, t0=5.2, nu_peak=limit)  # the timer starts anew
    assert not sup.fallback
    t = feed(sup, 0.1, t0=5.22, nu_peak=limit * 1.5)
    assert sup.fallback and sup.events[-1].t_s == pytest.approx(t)
    assert sup.events[-1].reason.startswith("nu_ad beyond 20 for 0.10 s")


def test_nu_bound_time_0_falls_back_on_the_first_step_beyond() -> None:
    sup = supervisor(nu_bound_factor=2.0, nu_bound_time_s=0.0)
    assert not sup.step(0.0, 2.0 * NU_MAX, True, E, NU)
    assert sup.step(0.02, 2.0 * NU_MAX + 1e-6, True, E, NU)


def test_weights_on_the_projection_bound_persistently_fall_back() -> None:
    sup = supervisor(weights_bound_time_s=2.0)
    on_bound = np.zeros((5, 2))
    on_bound[0, 1] = W_MAX  # one column on the sphere, the other inside
    inside = on_bound * (1.0 - 2 * W_BOUND_TOL)
    feed(sup, 10.0, W=inside)
    feed(sup, 1.9, t0=10.02, W=on_bound)
    feed(sup, 0.0, t0=12.0, W=inside)
    assert not sup.fallback
    feed(sup, 2.0, t0=12.02, W=on_bound)
    assert sup.fallback and "projection bound for 2.00 s" in sup.events[-1].reason
    unprojected = Supervisor(SupervisorConfig(weights_bound_time_s=0.0), NU_MAX, None)
    feed(unprojected, 1.0, W=on_bound * 100)  # no projection, no weights rule
    assert not unprojected.fallback


def _ramp(sup: Supervisor, seconds: float, e0: float, de: float, dnu: float) -> None:
    """|e| and |nu_ad| change by ``de`` / ``dnu`` per second from e0 / 1."""
    for i in range(int(round(seconds / DT)) + 1):
        t = i * DT
        sup.step(t, 1.0, True, np.array([e0 + de * t]), np.array([1.0 + dnu * t]))


def test_tracking_error_growing_with_the_learned_term_falls_back() -> None:
    sup = supervisor(error_threshold=1.0, divergence_time_s=3.0)
    _ramp(sup, 3.0 - DIVERGENCE_WINDOW_S, e0=1.5, de=0.5, dnu=0.5)
    assert not sup.fallback  # not yet for 3 s
    _ramp(sup := supervisor(error_threshold=1.0, divergence_time_s=3.0), 3.5, 1.5, 0.5, 0.5)
    assert sup.fallback and sup.events[-1].reason.startswith("tracking error")
    for kind, (e0, de, dnu) in {
        "below the threshold": (0.2, 0.07, 0.5),  # |e| ends at 0.9 < 1
        "the learned term shrinks": (1.5, 0.5, -0.1),
        "the error shrinks": (3.0, -0.3, 0.5),
    }.items():
        quiet = supervisor(error_threshold=1.0, divergence_time_s=3.0)
        _ramp(quiet, 10.0, e0, de, dnu)
        assert not quiet.fallback, kind


def test_a_disabled_supervisor_never_falls_back() -> None:
    sup = supervisor(enabled=False)
    sup.step(0.0, math.nan, False, E * 1e10, NAN_NU)
    sup.trainer_failed(0.1, "RuntimeError: gone")
    assert not sup.fallback and sup.events == []


def test_a_dead_trainer_falls_back_once_and_never_resumes() -> None:
    sup = supervisor(resume_after_round=True)
    sup.trainer_failed(3.0, "RuntimeError: boom")
    sup.trainer_failed(3.02, "RuntimeError: boom")
    assert sup.fallback and sup.fallbacks == 1
    assert sup.events[-1].reason == "trainer thread died: RuntimeError: boom"
    sup.on_round(4.0, 7, published=True, why_not=None)  # a round applied before the death
    assert sup.fallback


def test_resume_only_after_a_fresh_good_round_when_configured() -> None:
    for resume in (False, True):
        sup = supervisor(resume_after_round=resume)
        sup.on_round(1.0, 1, published=False, why_not="validation loss 5 above 100 x 0.01")
        assert sup.events[-1].kind == "round" and not sup.fallback
        sup.step(2.0, math.nan, False, E, NAN_NU)
        sup.on_round(3.0, 2, published=False, why_not="FloatingPointError: non-finite loss")
        assert sup.fallback  # a round that published nothing brings nothing back
        sup.on_round(4.0, 3, published=True, why_not=None)
        assert sup.fallback is not resume
    assert sup.events[-1].kind == "resume"
    # back on the learned law, every rule starts anew and can fire again
    assert sup.step(4.02, math.nan, False, E, NAN_NU) and sup.fallbacks == 2


def test_round_gate_refuses_a_validation_loss_far_above_the_last_published() -> None:
    gate = RoundGate(SupervisorConfig(val_loss_ratio=100.0))
    assert gate.refuse({"val": (0.5, 0.02)}) is None  # the first round sets the reference
    assert gate.refuse({"val": (1.9,)}) is None and gate.last_val_loss == 1.9
    reason = gate.refuse({"val": (1.0, 191.0)})
    assert reason == "validation loss 191 above 100 x the last published round's 1.9"
    assert gate.last_val_loss == 1.9  # a refused round is not the reference
    assert gate.refuse({"val": (float("nan"),)}) == "validation loss nan"
    tiny = RoundGate(SupervisorConfig(val_loss_ratio=100.0))
    tiny.refuse({"val": (0.0,)})
    assert tiny.refuse({"val": (90 * VAL_LOSS_FLOOR,)}) is None  # growth from ~0 is no fault
    assert RoundGate(SupervisorConfig(enabled=False)).refuse({"val": (math.inf,)}) is None
    assert gate.refuse({"train": (1.0,)}) is None  # no validation split: nothing to judge


def test_a_trainer_keeps_its_last_good_weights_when_the_gate_refuses() -> None:
    net = DeepNet(2, 1, NetworkConfig(hidden=(8,)))
    buffer = FeatureBuffer(2, 1, net.k, 50, 0.0)
    gate = RoundGate(SupervisorConfig(val_loss_ratio=1.0))
    gate.last_val_loss = 0.0  # any loss above VAL_LOSS_FLOOR is refused
    trainer = Trainer(net, buffer, TrainerConfig(epochs=3), min_points=4, gate=gate)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (20, 2))
    result = trainer.run_round(RoundRequest(1, X, np.sin(X[:, :1]) + 1.0, 20, seed=1))
    assert result.snapshot is None and result.error is None
    assert result.rejected is not None and result.rejected.startswith("validation loss")
    assert result.losses["val"]  # it did train
    for key, value in net.state_dict().items():
        assert np.array_equal(value.numpy(), before[key].numpy()), key


def test_supervisor_settings_are_validated_with_their_key() -> None:
    for key, bad in [
        ("nu_bound_factor", 0.5),
        ("nu_bound_time_s", -1.0),
        ("weights_bound_time_s", math.inf),
        ("error_threshold", 0.0),
        ("divergence_time_s", "3"),
        ("val_loss_ratio", 0.9),
        ("enabled", 1),
        ("resume_after_round", "yes"),
    ]:
        with pytest.raises(ConfigError, match=rf"config adaptive\.supervisor\.{key}: expected"):
            AdaptiveConfig.from_dict({"supervisor": {key: bad}})
    with pytest.raises(ConfigError, match=r"adaptive\.supervisor\.nu_bound: unknown key"):
        AdaptiveConfig.from_dict({"supervisor": {"nu_bound": 1.0}})


# -- injected faults in real controllers -------------------------------------------------


def test_fault_names_and_times_are_parsed_or_refused_with_the_value() -> None:
    assert Fault.parse("learned-bias@12") == Fault("learned-bias", 12.0)
    assert Fault.parse("trainer-crash@0.5") == Fault("trainer-crash", 0.5)
    for bad in ("learned-nan", "learned-nan@", "nan@3", "learned-nan@-1", "learned-nan@1e3x"):
        with pytest.raises(UserError, match=rf"--fault {bad!r}: expected NAME@SECONDS"):
            Fault.parse(bad)


def test_faults_need_a_learned_element_and_a_trainer() -> None:
    A, B = PLANT.A, PLANT.B
    baseline = make_controller("baseline", A, B, config())
    with pytest.raises(UserError, match="baseline controller has no learned element"):
        baseline.inject_faults([Fault("learned-nan", 1.0)])
    mrac = make_controller("mrac", A, B, config())
    with pytest.raises(UserError, match="mrac controller has no training thread"):
        mrac.inject_faults([Fault("trainer-crash", 1.0)])


class _WingRockLoop:
    """A controller flying wing rock, step by step; control time runs on across calls."""

    def __init__(self, controller) -> None:
        self.controller = controller
        self.x = np.zeros(2)
        self.i = 0

    def fly(self, seconds: float) -> None:
        for _ in range(int(round(seconds / 0.05))):
            t = self.i * 0.05
            r = 0.8 if self.i % 80 < 40 else -0.8  # steps of +-0.8 rad held 2 s
            u = self.controller.step(self.x, np.array([r]), 0.05, t_s=t)
            self.x = PLANT.step(self.x, u, 0.05)
            self.i += 1


@pytest.mark.parametrize(
    ("fault", "reason"), [("learned-nan", "nu_ad non-finite"), ("learned-bias", "nu_ad beyond")]
)
def test_an_injected_output_fault_ends_on_the_baseline_law(fault: str, reason: str) -> None:
    controller = make_controller("mrac", PLANT.A, PLANT.B, config())
    controller.inject_faults([Fault(fault, 2.0)])
    loop = _WingRockLoop(controller)
    loop.fly(2.0)
    assert not controller.supervisor.fallback and np.any(controller.nu_ad != 0.0)
    loop.fly(2.0)
    sup = controller.supervisor
    assert sup.fallback and sup.fallbacks == 1
    # the bound's time in whole 0.05 s steps
    bound_steps = math.ceil(controller.config.supervisor.nu_bound_time_s / 0.05 - 1e-9)
    delay_s = bound_steps * 0.05 if fault == "learned-bias" else 0.0
    assert sup.events[0].reason.startswith(reason)
    assert sup.events[0].t_s == pytest.approx(2.0 + delay_s)
    assert controller.fault_events == [(pytest.approx(2.0), f"fault injected: {fault}@2")]
    assert np.array_equal(controller.nu_ad, np.zeros(1))  # the baseline law flies
    W = controller.W.copy()
    loop.fly(1.0)
    assert np.array_equal(controller.W, W)  # nothing adapts on the fallback
    if fault == "learned-bias":
        bias = LEARNED_BIAS_FACTOR * controller.config.law.nu_max
        assert controller.nu_raw_peak == pytest.approx(bias, rel=0.2)  # still injected


@pytest.mark.timeout(120)
def test_an_injected_trainer_crash_ends_on_the_baseline_law_without_a_lockstep_wait() -> None:
    cfg = config(optimizer="sgd", lr=0.01).replace(
        trainer=TrainerConfig(epochs=5, round_period_s=0.5, lockstep=True)
    )
    controller = make_controller("dmrac", PLANT.A, PLANT.B, cfg)
    try:
        controller.inject_faults([Fault("trainer-crash", 5.0)])
        loop = _WingRockLoop(controller)
        loop.fly(5.0)
        assert controller.rounds.published >= 1 and not controller.supervisor.fallback
        loop.fly(5.0)
        assert controller.trainer.failure == "InjectedCrash: injected fault: trainer-crash"
        assert not controller.trainer.alive
        (event,) = [e for e in controller.supervisor.events if e.kind == "fallback"]
        assert event.reason == ("trainer thread died: InjectedCrash: injected fault: trainer-crash")
        assert 5.0 <= event.t_s < 6.0
        assert np.array_equal(controller.nu_ad, np.zeros(1))
        # a round in flight at the crash is dropped, not waited for (LOCKSTEP_WAIT_S)
        assert not controller.rounds.in_flight
        assert "later than" not in (controller.rounds.last_error or "")
    finally:
        controller.close()


def test_a_diverging_law_on_wing_rock_is_caught_and_flown_back_on_nu_ad_0() -> None:
    # the sign test of test_wing_rock.py with the supervisor on: under the flipped law the
    # tracking error grows with nu_ad within seconds, and the rest of the run is the
    # baseline's
    with np.errstate(all="ignore"):
        controller, flipped = run("mrac", config(projection=False), flip=True)
        baseline = run("baseline", config())[1]
    assert controller.supervisor.fallbacks == 1
    event = controller.supervisor.events[0]
    assert event.reason.startswith("tracking error") and event.t_s < 10.0
    assert final_rms(flipped) == pytest.approx(final_rms(baseline), rel=0.05)
