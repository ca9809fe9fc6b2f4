"""The fair study (issue 13): roles, their settings, and every run the study and the tuner fly.

Roles (results names): ``NAME`` flies the attitude configuration, ``NAME_position`` the
position one, for NAME in baseline, pid, mrac, gpmrac, dmrac; ``autopilot_position`` streams
the trajectory's position, velocity and acceleration and lets the autopilot track them. An
ablation ``dmrac_position:ABLATION`` is dmrac_position with ``study.toml``'s
``ablations.ABLATION`` merged over it.

A run's companion config, in merge order: ``study.toml``'s ``companion`` (every run), its
``configurations.CONF`` (every run of that configuration), the role's tuned settings
(``settings.toml``, written by ``dmrac experiment tune``; the ablation's own if it was
tuned, else its base role's), the ablation's change, then the run's own (trajectory,
controller, seed). So every controller of a configuration shares everything but its own
parameters, and those had the same tuning budget.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dmrac.configtools import merge, number, read_toml
from dmrac.errors import ConfigError, UserError
from dmrac.experiment.flight import FlightSpec

DEFAULT_STUDY = Path(__file__).with_name("study.toml")
#: the study's parts, in the order they run and report
PARTS = ("evaluation", "attitude", "sweeps", "retention", "ablations")
ABLATION_SEP = ":"


@dataclass(frozen=True)
class Role:
    controller: str
    configuration: str

    @property
    def reference(self) -> str:
        """The DMRAC role this one is compared with: DMRAC in the same configuration."""
        return "dmrac" if self.configuration == "attitude" else "dmrac_position"


_CORE = ("baseline", "pid", "mrac", "gpmrac", "dmrac")
ROLES: dict[str, Role] = {
    **{n: Role(n, "attitude") for n in _CORE},
    **{f"{n}_position": Role(n, "position") for n in _CORE},
    "autopilot_position": Role("autopilot", "position"),
}
ATTITUDE_ROLES = [n for n, r in ROLES.items() if r.configuration == "attitude"]
#: roles whose learned state a frozen run can fly (retention)
LEARNERS = ("dmrac", "gpmrac", "mrac", "pid")
ABLATION_BASE = "dmrac_position"


def role_of(name: str) -> Role:
    base = name.split(ABLATION_SEP, 1)[0]
    if base not in ROLES:
        raise UserError(f"unknown controller {name!r}; known: {', '.join(ROLES)}")
    return ROLES[base]


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def settings_from_params(space: dict[str, dict], params: dict[str, float]) -> dict[str, Any]:
    """A search space's parameter values as companion-config overrides (see study.toml)."""
    out: dict[str, Any] = {}
    halves: dict[str, dict[str, float]] = {}
    for name, spec in space.items():
        value = params[name]
        if spec.get("int"):
            value = int(round(value))
        part = spec.get("part")
        if part is None:
            value = [value] if spec["key"].endswith(("input_scale", "length_scale")) else value
            _set_dotted(out, spec["key"], value)
            continue
        halves.setdefault(spec["key"], {})[part] = value
        if "mirror" in spec:
            halves.setdefault(spec["mirror"], {})[part] = -value
    for key, parts in halves.items():
        if set(parts) != {"first", "second"}:
            raise ConfigError(f"study search: {key} needs a 'first' and a 'second' part")
        _set_dotted(out, key, [parts["first"]] * 3 + [parts["second"]] * 3)
    return out


@dataclass(frozen=True)
class StudyConfig:
    data: dict[str, Any]
    settings: dict[str, Any]
    settings_path: Path | None

    @property
    def scenario(self) -> str:
        return str(self.data["scenario"])

    @property
    def attitude_scenario(self) -> str:
        return str(self.data["attitude_scenario"])

    @property
    def skip_s(self) -> float:
        return float(self.data["skip_s"])

    @property
    def cap_m(self) -> float:
        return float(self.data["error_cap_m"])

    @property
    def failure_rms_m(self) -> float:
        return float(self.data["failure_rms_m"])

    @property
    def tuning_seeds(self) -> list[int]:
        return [int(s) for s in self.data["seeds"]["tuning"]]

    def evaluation_seeds(self, count: int | None = None) -> list[int]:
        seeds = self.data["seeds"]
        n = int(seeds["evaluation_count"]) if count is None else count
        first = int(seeds["evaluation_first"])
        return list(range(first, first + n))

    @property
    def search(self) -> dict[str, dict[str, dict]]:
        return self.data.get("search", {})

    @property
    def ablations(self) -> dict[str, dict[str, Any]]:
        return self.data.get("ablations", {})

    def tuned(self, name: str) -> tuple[dict[str, Any], str]:
        """(the settings ``name`` flies with, where they came from)."""
        if name in self.settings:
            return self.settings[name], "tuned"
        base = name.split(ABLATION_SEP, 1)[0]
        if base != name and base in self.settings:
            return self.settings[base], f"tuned for {base}"
        if name in self.search or base in self.search:
            return {}, "untuned (no settings)"
        return {}, "no parameters"

    def companion_dict(
        self,
        name: str,
        duration_s: float,
        seed: int,
        trajectory: dict[str, Any] | None = None,
        params: dict[str, Any] | None = None,
        frozen: bool = False,
    ) -> dict[str, Any]:
        """The companion config of role ``name`` (see the module docstring); ``params``:
        a tuning trial's settings instead of the tuned ones; ``frozen``: fly what a
        learner learned without adapting (``pid``: its integral held)."""
        role = role_of(name)
        out = merge(self.data.get("companion", {}), self.data["configurations"][role.configuration])
        out = merge(out, self.tuned(name)[0] if params is None else params)
        if ABLATION_SEP in name:
            ablation = name.split(ABLATION_SEP, 1)[1]
            if ablation not in self.ablations:
                raise UserError(f"unknown ablation {ablation!r}; known: {list(self.ablations)}")
            out = merge(out, self.ablations[ablation])
        trajectory = trajectory or self.data["training"]
        run: dict[str, Any] = {
            "trajectory": {**trajectory, "laps": duration_s / float(trajectory["period_s"])},
            "controller": {"name": role.controller, "configuration": role.configuration},
            "adaptive": {"network": {"seed": seed}},
        }
        if frozen:
            if role.controller == "pid":
                run["outer_loop"] = {"k_i": 0.0}
            else:
                run["adaptive"]["frozen"] = True
        return merge(out, run)

    def spec(
        self,
        out: Path,
        name: str,
        seed: int,
        duration_s: float,
        *,
        scenario: str | None = None,
        part: str,
        folder: str | None = None,
        trajectory: dict[str, Any] | None = None,
        plant: dict[str, Any] | None = None,
        params: dict[str, Any] | None = None,
        checkpoint_in: Path | None = None,
        checkpoint_out: bool = False,
        tags: dict[str, Any] | None = None,
        keep_record: bool = True,
    ) -> FlightSpec:
        run_dir = out / "runs" / part / (folder or "") / f"seed{seed}" / name.replace(":", "+")
        role = role_of(name)
        companion = self.companion_dict(
            name, duration_s, seed, trajectory, params, frozen=checkpoint_in is not None
        )
        ckpt = "dnn.pt" if role.controller == "dmrac" else "learned.pkl"
        return FlightSpec(
            controller=name,
            variant=part,
            seed=seed,
            trajectory=companion["trajectory"]["name"],
            scenario=scenario or self.scenario,
            companion=companion,
            run_dir=run_dir,
            metrics_skip_s=min(self.skip_s, 0.5 * duration_s),
            checkpoint_in=checkpoint_in,
            checkpoint_out=run_dir / ckpt if checkpoint_out else None,
            plant_overrides=plant or {},
            tags={"part": part, **(tags or {})},
            keep_record=keep_record,
        )

    def validate(self) -> None:
        """Every role's companion config builds (the tuned settings included)."""
        from dmrac.companion.config import CompanionConfig

        names = [*ROLES, *(f"{ABLATION_BASE}{ABLATION_SEP}{a}" for a in self.ablations)]
        for name in names:
            try:
                CompanionConfig.from_dict(self.companion_dict(name, 30.0, 0))
            except ConfigError as exc:
                raise ConfigError(f"study role {name}: {exc}") from None
        for name in self.search:
            if name not in ROLES:
                raise ConfigError(f"study search.{name}: not a controller ({list(ROLES)})")


def load(path: Path | None = None, settings: Path | None = None) -> StudyConfig:
    """``study.toml`` (or ``path``) with its settings file (or ``settings``; a missing
    default settings file means nothing is tuned yet)."""
    path = DEFAULT_STUDY if path is None else path
    data = read_toml(path)
    for key in ("scenario", "attitude_scenario", "duration_s", "skip_s", "seeds", "training"):
        if key not in data:
            raise ConfigError(f"study config {path}: missing key {key!r}")
    number("duration_s", data["duration_s"], positive=True)
    if settings is None:
        settings = (path.parent / str(data.get("settings", "settings.toml"))).resolve()
        tuned = read_toml(settings) if settings.exists() else {}
    else:
        tuned = read_toml(settings)
    tuned.pop("meta", None)
    cfg = StudyConfig(data, tuned, settings)
    cfg.validate()
    return cfg


# -- the runs of each part ---------------------------------------------------------------


def evaluation_specs(
    cfg: StudyConfig,
    out: Path,
    names: list[str],
    seeds: list[int],
    duration_s: float,
    scenario: str,
    part: str,
    keep_learned: bool = False,
) -> list[FlightSpec]:
    """Every role of ``names`` on every seed; ``keep_learned``: the learners leave what they
    learned for the retention runs."""
    return [
        cfg.spec(
            out,
            name,
            seed,
            duration_s,
            scenario=scenario,
            part=part,
            checkpoint_out=keep_learned and role_of(name).controller in LEARNERS,
        )
        for name in names
        for seed in seeds
    ]


def sweep_specs(
    cfg: StudyConfig,
    out: Path,
    names: list[str],
    sweeps: list[str],
    duration_s: float,
    points: int | None = None,
) -> list:
    """Every role at every point of each sweep (the first ``points`` of each), each run
    ``duration_s`` of fly phase."""
    run = cfg.data["sweep_run"]
    seeds = cfg.evaluation_seeds(int(run["seeds"]))
    specs = []
    for sweep in sweeps:
        sw = cfg.data["sweeps"][sweep]
        section, key = sw["key"].split(".", 1)
        for value in sw["values"][:points]:
            for name in names:
                for seed in seeds:
                    specs.append(
                        cfg.spec(
                            out,
                            name,
                            seed,
                            duration_s,
                            part="sweeps",
                            folder=f"{sweep}/{value:g}",
                            plant={section: {key: value}},
                            tags={"sweep": sweep, "value": float(value)},
                        )
                    )
    return specs


def retention_specs(
    cfg: StudyConfig,
    out: Path,
    trainers: dict[tuple[str, int], FlightSpec],
    names: list[str],
    duration_s: float,
) -> list:
    """Frozen runs of every trained learner in ``trainers`` ((role, seed) -> its evaluation
    run) and the baselines of its configuration, on each retention trajectory, each
    ``duration_s`` of fly phase."""
    ret = cfg.data["retention"]
    specs = []
    for traj_name, traj in ret["trajectories"].items():
        for (name, seed), trained in trainers.items():
            specs.append(
                cfg.spec(
                    out,
                    name,
                    seed,
                    duration_s,
                    part="retention",
                    folder=traj_name,
                    trajectory=traj["trajectory"],
                    plant=traj.get("plant"),
                    checkpoint_in=trained.checkpoint_out,
                    tags={"retention": traj_name, "frozen": True},
                )
            )
        seeds = sorted({seed for _, seed in trainers})
        for name in names:
            for seed in seeds:
                specs.append(
                    cfg.spec(
                        out,
                        name,
                        seed,
                        duration_s,
                        part="retention",
                        folder=traj_name,
                        trajectory=traj["trajectory"],
                        plant=traj.get("plant"),
                        tags={"retention": traj_name, "frozen": False},
                    )
                )
    return specs
