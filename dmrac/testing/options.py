"""What a SITL harness starts: scenario, autopilot personality, clock, seed, record.

The same options come from the ``dmrac_sitl`` marker, from a parametrised fixture
(``indirect=True``), from ``dmrac_sitl_factory(**options)`` or from ``start_sitl``; every
bad value raises :class:`dmrac.errors.ConfigError` naming the option and the value.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from dmrac.configtools import choice, fail, flag, integer, table

Clock = Literal["realtime", "speed", "lockstep"]
CLOCKS: tuple[str, ...] = ("realtime", "speed", "lockstep")
#: personalities the harness knows; the plant may offer fewer (see harness.plant_kwargs)
AUTOPILOTS: tuple[str, ...] = ("px4", "ardupilot")
DEFAULT_AUTOPILOT = "px4"
_KEY = "dmrac_sitl"


@dataclass(frozen=True)
class SitlOptions:
    """Options of one SITL plant started for a test.

    - ``scenario``: a committed scenario (``default``, ``calm``, ``paper``) or a TOML file
      (a path, or a string ending in ``.toml``) merged over ``default``.
    - ``overrides``: config tables merged over the scenario, e.g. ``{"px4":
      {"com_of_loss_t": 2.0}}`` (the keys of ``dmrac sitl --config``).
    - ``autopilot``: the autopilot personality, ``px4`` (and ``ardupilot`` once the plant
      offers it).
    - ``clock``: ``realtime``; ``speed`` (``speed`` simulated seconds per wall second, ``inf``
      as fast as possible); ``lockstep`` (the plant waits for each frame's ack: pymavlink
      clients with :class:`dmrac.testing.FrameAcker`, deterministic for a given ``seed``).
    - ``seed``: turbulence, gusts and sensor noise.
    - ``keep_run_dir``: keep the run directory even when the test passes.
    """

    scenario: str | os.PathLike = "default"
    autopilot: str = DEFAULT_AUTOPILOT
    clock: Clock = "realtime"
    speed: float = 1.0
    seed: int = 0
    overrides: Mapping[str, Any] | None = None
    keep_run_dir: bool = False

    def __post_init__(self) -> None:
        scenario = self.scenario
        if not isinstance(scenario, str | os.PathLike) or str(scenario) == "":
            raise fail(f"{_KEY}.scenario", "a scenario name or a .toml file", scenario)
        choice(f"{_KEY}.autopilot", self.autopilot, AUTOPILOTS)
        choice(f"{_KEY}.clock", self.clock, CLOCKS)
        speed = self.speed
        if self.clock == "speed":
            if not (isinstance(speed, int | float) and not isinstance(speed, bool)) or not (
                speed > 0.0
            ):
                raise fail(f"{_KEY}.speed", "a positive factor (inf: as fast as possible)", speed)
            speed = float(speed)
        else:
            if speed != 1.0:
                expected = f"1 with clock={self.clock!r} (use clock='speed')"
                raise fail(f"{_KEY}.speed", expected, speed)
            speed = 1.0
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "seed", integer(f"{_KEY}.seed", self.seed, lo=0, hi=2**63 - 1))
        if self.overrides is not None and not isinstance(self.overrides, Mapping):
            raise fail(f"{_KEY}.overrides", "a table of config sections", self.overrides)
        flag(f"{_KEY}.keep_run_dir", self.keep_run_dir)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> SitlOptions:
        """Options from keywords (a marker's, a parameter's); unknown keys are errors."""
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**table(_KEY, data, names, what="option"))

    def merged(self, data: Mapping[str, Any]) -> SitlOptions:
        """These options with ``data``'s keys replacing theirs."""
        current = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if data.get("clock", self.clock) != "speed" and "speed" not in data:
            current["speed"] = 1.0
        return SitlOptions.from_mapping({**current, **data})

    @property
    def scenario_file(self) -> Path | None:
        """The scenario as a file path, or None for a committed scenario's name."""
        scenario = self.scenario
        if isinstance(scenario, os.PathLike) or str(scenario).endswith(".toml"):
            return Path(scenario)
        return None

    @property
    def plant_clock(self) -> tuple[str, float]:
        """``(clock, speed)`` as :class:`dmrac.plant_sitl.Plant` takes them."""
        if self.clock == "lockstep":
            return "lockstep", 1.0
        return "realtime", self.speed

    def describe(self) -> str:
        clock = f"speed x{self.speed:g}" if self.clock == "speed" else self.clock
        if self.clock == "speed" and math.isinf(self.speed):
            clock = "as fast as possible"
        return f"scenario {str(self.scenario)!r}, {self.autopilot}, {clock}, seed {self.seed}"
