"""The experiment's configuration (``paper.toml``) and the runs it implies.

The study's structure is fixed here in code: which controllers, in which configuration, on
which trajectory (:data:`CONTROLLERS`). The numbers (scenario, durations, trajectories,
the ``paper`` and ``tuned`` controller settings) come from the TOML file: per variant a
``companion`` table for every run, and ``attitude`` / ``position`` tables merged over it for
the runs in that configuration. They are validated when the file is loaded: every run's
companion config is checked by building a :class:`~dmrac.companion.config.CompanionConfig`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dmrac.companion.config import CONFIGURATIONS, CompanionConfig
from dmrac.configtools import Sections, Spec, choice, fail, merge, param, read_toml, subtable, text
from dmrac.errors import ConfigError, UserError
from dmrac.experiment.flight import FlightSpec

DEFAULT_CONFIG = Path(__file__).with_name("paper.toml")


@dataclass(frozen=True)
class Role:
    """One controller of the study: the companion's controller name, its configuration,
    adaptive overrides, the adaptive element's input in the position configuration
    (``controller.position_input``; None: the configuration's default, the tracking
    error), and whether it flies the retention circle frozen."""

    controller: str
    configuration: str = "attitude"
    label: str | None = None
    position_input: tuple[str, ...] | None = None
    frozen: bool = False


#: the study (issue 5): results name -> role. ``dmrac_frozen_circle`` flies, frozen, the
#: network that the variant's ``frozen_from`` run (one of :data:`TRAINERS`) of the same seed
#: trained on the figure-8, in that run's configuration and labels
CONTROLLERS: dict[str, Role] = {
    "baseline": Role("baseline"),
    "pid": Role("pid"),
    "mrac": Role("mrac"),
    "gpmrac": Role("gpmrac"),
    "dmrac": Role("dmrac", label="model_error"),
    "dmrac_dmrgen": Role("dmrac", label="dmrgen"),
    # the DNN sees the velocity besides the error: the translational Delta of a vehicle
    # nobody tuned for is mostly drag, a function of v (PX4 SIH: 5x the NOMINAL's)
    "dmrac_position": Role(
        "dmrac",
        configuration="position",
        label="model_error",
        position_input=("velocity", "position_error", "velocity_error"),
    ),
    "dmrac_frozen_circle": Role("dmrac", frozen=True),
}
#: like-for-like comparisons outside the study, flown only when ``--controllers`` names
#: them (docs/results.md): MRAC and GP-MRAC in the configuration of the better DMRAC
SUPPLEMENTARY: dict[str, Role] = {
    "mrac_position": Role("mrac", configuration="position"),
    "gpmrac_position": Role("gpmrac", configuration="position"),
}
ROLES: dict[str, Role] = {**CONTROLLERS, **SUPPLEMENTARY}
TRAINERS = ("dmrac", "dmrac_dmrgen", "dmrac_position")
FROZEN = "dmrac_frozen_circle"
#: relative wall time of a run by controller, for longest-first scheduling: in lockstep a
#: training run waits for each round at its simulated due time, so the trainers take 5-10x
#: the others (docs/results.md, runs.json ``wall_s``); a frozen run waits for its trainer
RUN_COST: dict[str, float] = {name: 8.0 if name in TRAINERS else 1.0 for name in ROLES}


def _variants(key: str, value: Any, spec: Spec) -> dict[str, dict[str, Any]]:
    """The ``variants`` table: per variant its ``companion`` table, ``frozen_from`` (one of
    :data:`TRAINERS`) and the per-configuration tables, each filled in."""
    if not isinstance(value, Mapping) or not value:
        raise fail(key, "a table of variants", value)
    out = {}
    for name, variant in value.items():
        where = f"{key}.{name}"
        variant = subtable(where, variant, spec)
        extra = set(variant) - {"companion", "frozen_from", *CONFIGURATIONS}
        if extra:
            raise ConfigError(f"config {where}: unknown keys {sorted(extra)}")
        out[name] = {
            "companion": subtable(f"{where}.companion", variant.get("companion", {}), spec),
            "frozen_from": choice(
                f"{where}.frozen_from", variant.get("frozen_from", "dmrac"), TRAINERS
            ),
            **{c: subtable(f"{where}.{c}", variant.get(c, {}), spec) for c in CONFIGURATIONS},
        }
    return out


@dataclass(frozen=True, kw_only=True)
class ExperimentConfig(Sections):
    """``paper.toml``: the study's plant scenario, fly-phase durations [s] (``--quick``:
    the short one), seeds, metrics skip [s], the training and retention trajectories
    (companion ``trajectory`` tables), the companion table of every run and the variants;
    every key but ``companion`` is required."""

    scenario: str = param(kind=text, doc="plant scenario of every run")
    duration_s: float = param(positive=True, unit="s", doc="fly phase per run")
    quick_duration_s: float = param(positive=True, unit="s", doc="fly phase with --quick")
    seeds: int = param(integer=True, lo=1)
    skip_s: float = param(nonneg=True, unit="s", doc="metrics start this far into the fly phase")
    training: dict[str, Any] = param(kind=subtable, doc="trajectory of the training runs")
    retention: dict[str, Any] = param(kind=subtable, doc="trajectory of the frozen run")
    companion: dict[str, Any] = param({}, kind=subtable, doc="companion table of every run")
    variants: dict[str, dict[str, Any]] = param(kind=_variants)

    @property
    def frozen_from(self) -> dict[str, str]:
        """Per variant, the trainer whose network the frozen run flies."""
        return {k: v["frozen_from"] for k, v in self.variants.items()}

    def check(self) -> None:
        for variant in self.variants:  # validate every run's companion config once, here
            for name in ROLES:
                CompanionConfig.from_dict(self.companion_dict(variant, name, self.duration_s, 0))

    def companion_dict(
        self, variant: str, name: str, duration_s: float, seed: int
    ) -> dict[str, Any]:
        """The companion config (as a dict) of controller ``name`` in ``variant``."""
        role = ROLES[name]
        if role.frozen:
            role = replace(CONTROLLERS[self.frozen_from[variant]], frozen=True)
        trajectory = self.retention if role.frozen else self.training
        laps = duration_s / float(trajectory["period_s"])
        adaptive: dict[str, Any] = {"frozen": role.frozen, "network": {"seed": seed}}
        if role.label is not None:
            adaptive["label"] = role.label
        controller: dict[str, Any] = {"name": role.controller, "configuration": role.configuration}
        if role.position_input is not None:
            controller["position_input"] = list(role.position_input)
        run = {
            "trajectory": {**trajectory, "laps": laps},
            "controller": controller,
            "adaptive": adaptive,
        }
        variant_cfg = merge(
            self.variants[variant]["companion"], self.variants[variant][role.configuration]
        )
        return merge(merge(self.companion, variant_cfg), run)

    def controllers(self, selection: list[str] | None, variants: list[str]) -> list[str]:
        """The study's controllers, or those of ``selection`` (a probe) in the study's order;
        the frozen run needs each variant's ``frozen_from`` trainer beside it."""
        if selection is None:
            return list(CONTROLLERS)
        unknown = [n for n in selection if n not in ROLES]
        if unknown:
            raise UserError(
                f"unknown controllers {unknown}; the study has {list(CONTROLLERS)}, "
                f"and {list(SUPPLEMENTARY)} on request"
            )
        if FROZEN in selection:
            for variant in variants:
                if self.frozen_from[variant] not in selection:
                    raise UserError(
                        f"{FROZEN} flies the network of {self.frozen_from[variant]!r} "
                        f"(variant {variant}): add it to the controllers"
                    )
        return [n for n in ROLES if n in selection]

    def specs(
        self,
        out: Path,
        seeds: int,
        duration_s: float,
        variants: list[str],
        names: list[str] | None = None,
    ) -> list[FlightSpec]:
        """Every run (of ``names``, default all), longest first (:data:`RUN_COST`), so that
        the last runs to finish on a pool are short ones; a frozen run waits for its trainer."""
        specs: list[FlightSpec] = []
        for variant in variants:
            for seed in range(seeds):
                trainer = self.frozen_from[variant]
                for name in names or CONTROLLERS:
                    role = ROLES[name]
                    run_dir = out / "runs" / variant / f"seed{seed}" / name
                    specs.append(
                        FlightSpec(
                            controller=name,
                            variant=variant,
                            seed=seed,
                            trajectory=(self.retention if role.frozen else self.training)["name"],
                            scenario=self.scenario,
                            companion=self.companion_dict(variant, name, duration_s, seed),
                            run_dir=run_dir,
                            metrics_skip_s=min(self.skip_s, 0.5 * duration_s),
                            checkpoint_in=run_dir.parent / trainer / "dnn.pt"
                            if role.frozen
                            else None,
                            checkpoint_out=run_dir / "dnn.pt" if name == trainer else None,
                        )
                    )
        return sorted(specs, key=lambda s: -RUN_COST[s.controller])


#: the companion sections a study role sets when ``dmrac fly --controller ROLE`` names it
ROLE_SECTIONS = ("controller", "adaptive", "outer_loop")


def role_settings(name: str, variant: str = "tuned") -> dict[str, Any]:
    """The companion settings (controller, adaptive core, outer loop) with which the study's
    ``variant`` flies role ``name`` (e.g. ``dmrac_position``), for ``dmrac fly``."""
    cfg = load()
    if name not in ROLES or ROLES[name].frozen:
        flyable = [n for n, r in ROLES.items() if not r.frozen]
        raise UserError(f"unknown study controller {name!r}; known: {', '.join(flyable)}")
    run = cfg.companion_dict(variant, name, cfg.duration_s, seed=0)
    return {key: run[key] for key in ROLE_SECTIONS if key in run}


def load(path: Path | None = None) -> ExperimentConfig:
    return ExperimentConfig.from_dict(read_toml(DEFAULT_CONFIG if path is None else path))
