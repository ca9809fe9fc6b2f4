"""How long a condition has held: the one idiom for "true for at least N seconds" in the
companion's session and the learned element's supervisor (pure, no clock of its own: the
caller passes its time, telemetry or control time)."""

from __future__ import annotations


class HeldTimer:
    """How long [s] a condition has held without a break."""

    def __init__(self) -> None:
        self.since: float | None = None  # when it last began to hold [s]; None: it does not

    def held_s(self, holds: bool, t_s: float) -> float:
        """Update with the condition at ``t_s``; how long it has held up to now (0 if not)."""
        if not holds:
            self.since = None
            return 0.0
        if self.since is None:
            self.since = t_s
        return t_s - self.since

    def reset(self) -> None:
        self.since = None
