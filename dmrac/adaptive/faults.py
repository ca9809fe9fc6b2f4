"""Injected faults of the learned element, for tests and demos (``dmrac fly --fault``).

A fault is ``NAME@SECONDS``: from SECONDS [s of control time] after the controller's
first step of the run (the take-off, in the companion) on, the fault acts:

  learned-nan     nu_ad is NaN (the learned element's output, before any guard)
  learned-bias    a constant ``LEARNED_BIAS_FACTOR x law.nu_max`` is added to each
                  component of nu_ad
  trainer-crash   DMRAC's training thread raises (and ends)

Each one acts on the raw output the supervisor (:mod:`dmrac.adaptive.supervisor`) and the
law's own guards see, exactly as a real fault of that kind would. Pure logic.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from dmrac.errors import UserError

#: the faults, with what each does (the ``--fault`` help)
FAULTS: dict[str, str] = {
    "learned-nan": "nu_ad becomes NaN",
    "learned-bias": "a large constant is added to nu_ad",
    "trainer-crash": "the training thread raises",
}
#: the bias of ``learned-bias`` in units of the law's saturation nu_max: far beyond it
LEARNED_BIAS_FACTOR = 10.0
#: faults that need a controller with a training thread (DMRAC)
NEEDS_TRAINER = frozenset({"trainer-crash"})
_SPEC = re.compile(r"^(?P<name>[a-z-]+)@(?P<at>[0-9]+(\.[0-9]*)?)$")


@dataclass(frozen=True)
class Fault:
    """``name`` one of :data:`FAULTS`; ``at_s`` [s] after the run's first control step."""

    name: str
    at_s: float

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``NAME@SECONDS`` -> Fault; anything else is a UserError naming the value."""
        match = _SPEC.match(text.strip()) if isinstance(text, str) else None
        if match is None or match["name"] not in FAULTS or not math.isfinite(float(match["at"])):
            raise UserError(
                f"--fault {text!r}: expected NAME@SECONDS with NAME one of {list(FAULTS)} and "
                "SECONDS >= 0 (after take-off), e.g. learned-bias@12"
            )
        return cls(match["name"], float(match["at"]))

    def __str__(self) -> str:
        return f"{self.name}@{self.at_s:g}"


class FaultSchedule:
    """The faults of one controller; :meth:`due` says which act at a control step."""

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        self.faults = faults
        self._t0_s: float | None = None
        self._started: set[Fault] = set()

    def restart(self) -> None:
        """A new run: times count from its first step again."""
        self._t0_s = None

    def due(self, t_s: float) -> tuple[list[Fault], list[Fault]]:
        """(the faults acting at control time ``t_s``, those of them that start now)."""
        if self._t0_s is None:
            self._t0_s = t_s
        elapsed = t_s - self._t0_s
        acting = [f for f in self.faults if elapsed >= f.at_s]
        new = [f for f in acting if f not in self._started]
        self._started.update(new)
        return acting, new
