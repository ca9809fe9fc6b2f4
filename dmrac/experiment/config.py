"""The experiment's configuration (``paper.toml``) and the runs it implies.

The study's structure is fixed here in code: which controllers, in which configuration, on
which trajectory (:data:`CONTROLLERS`). The numbers (scenario, durations, trajectories,
the ``paper`` and ``tuned`` controller settings) come from the TOML file: per variant a
``companion`` table for every run, and ``attitude`` / ``position`` tables merged over it for
the runs in that configuration. They are validated when the file is loaded: every run's
companion config is checked by building a :class:`~dmrac.companion.config.CompanionConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dmrac.companion.config import CONFIGURATIONS, CompanionConfig
from dmrac.configtools import integer, merge, number, read_toml
from dmrac.errors import ConfigError, UserError
from dmrac.experiment.flight import FlightSpec

DEFAULT_CONFIG = Path(__file__).with_name("paper.toml")


@dataclass(frozen=True)
class Role:
    """One controller of the study: the companion's controller name, its configuration,
    adaptive overrides, and whether it flies the retention circle frozen."""

    controller: str
    configuration: str = "attitude"
    label: str | None = None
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
    "dmrac_position": Role("dmrac", configuration="position", label="model_error"),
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


@dataclass(frozen=True)
class ExperimentConfig:
    scenario: str
    duration_s: float
    quick_duration_s: float
    seeds: int
    skip_s: float
    training: dict[str, Any]
    retention: dict[str, Any]
    companion: dict[str, Any]
    variants: dict[str, dict[str, Any]]
    frozen_from: dict[str, str]
    by_configuration: dict[str, dict[str, dict[str, Any]]]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExperimentConfig:
        known = set(cls.__dataclass_fields__) - {"frozen_from", "by_configuration"}
        for key in data:
            if key not in known:
                raise ConfigError(f"config {key}: unknown key (known: {sorted(known)})")
        missing = known - set(data) - {"companion"}
        if missing:
            raise ConfigError(f"config: missing keys {sorted(missing)}")
        seeds = integer("seeds", data["seeds"], lo=1)
        variants = data["variants"]
        if not isinstance(variants, dict) or not variants:
            raise ConfigError(f"config variants: expected a table of variants, got {variants!r}")
        for name, variant in variants.items():
            extra = set(variant) - {"companion", "frozen_from", *CONFIGURATIONS}
            if extra:
                raise ConfigError(f"config variants.{name}: unknown keys {sorted(extra)}")
        skip_s = number("skip_s", data["skip_s"], nonneg=True)
        cfg = cls(
            scenario=str(data["scenario"]),
            duration_s=number("duration_s", data["duration_s"], positive=True),
            quick_duration_s=number("quick_duration_s", data["quick_duration_s"], positive=True),
            seeds=seeds,
            skip_s=skip_s,
            training=dict(data["training"]),
            retention=dict(data["retention"]),
            companion=dict(data.get("companion", {})),
            variants={k: dict(v.get("companion", {})) for k, v in variants.items()},
            frozen_from={k: v.get("frozen_from", "dmrac") for k, v in variants.items()},
            by_configuration={
                k: {c: dict(v.get(c, {})) for c in CONFIGURATIONS} for k, v in variants.items()
            },
        )
        for variant, trainer in cfg.frozen_from.items():
            if trainer not in TRAINERS:
                raise ConfigError(
                    f"config variants.{variant}.frozen_from: expected one of {list(TRAINERS)}, "
                    f"got {trainer!r}"
                )
        for variant in cfg.variants:  # validate every run's companion config once, here
            for name in ROLES:
                CompanionConfig.from_dict(cfg.companion_dict(variant, name, cfg.duration_s, 0))
        return cfg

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
        run = {
            "trajectory": {**trajectory, "laps": laps},
            "controller": {"name": role.controller, "configuration": role.configuration},
            "adaptive": adaptive,
        }
        variant_cfg = merge(
            self.variants[variant], self.by_configuration[variant][role.configuration]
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


def load(path: Path | None = None) -> ExperimentConfig:
    return ExperimentConfig.from_dict(read_toml(DEFAULT_CONFIG if path is None else path))
