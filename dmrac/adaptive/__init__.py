"""The adaptive-control core (DMRAC, MRAC, GP-MRAC, baseline), free of MAVLink and I/O.

Plant form ``x_dot = A x + B (u + Delta(x))``; every controller implements
:class:`AdaptiveController` and is built by :func:`make_controller`.

The names below are imported on first use (PEP 562): importing a torch-free module of
the package (the config, the baseline, the frozen runtime) must not load torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CONTROLLERS": "dmrac.adaptive.controllers",
    "AdaptiveController": "dmrac.adaptive.baseline",
    "make_controller": "dmrac.adaptive.controllers",
    "AdaptiveConfig": "dmrac.adaptive.config",
    "CheckpointError": "dmrac.adaptive.checkpoint",
    "load_checkpoint": "dmrac.adaptive.checkpoint",
    "save_checkpoint": "dmrac.adaptive.checkpoint",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'dmrac.adaptive' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
