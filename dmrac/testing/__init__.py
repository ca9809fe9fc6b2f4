"""Test your own offboard code against the dmrac plant: harness, pytest plugin, assertions.

    # pytest (the plugin is active wherever dmrac is installed)
    def test_hover(dmrac_sitl):
        conn = mavutil.mavlink_connection(dmrac_sitl.mavlink_url)
        ...
        dmrac_sitl.wait_until(lambda t: t.altitude_m > 2.0, timeout_s=10)

    # without pytest
    with start_sitl(SitlOptions(clock="lockstep")) as sitl: ...

See docs/testing.md. The names load on first use: the pytest plugin, imported by every
pytest session where dmrac is installed, pulls in nothing heavy with this package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "FrameAcker": "frames",
    "ModeChange": "records",
    "PortLease": "dmrac.net",
    "Sitl": "harness",
    "SitlOptions": "options",
    "SitlStalled": "harness",
    "SitlTimeout": "harness",
    "TrackingError": "assertions",
    "Truth": "records",
    "TruthLog": "records",
    "assert_landed_disarmed": "assertions",
    "assert_never_entered": "assertions",
    "assert_tracked": "assertions",
    "free_udp_port": "dmrac.net",
    "lease_udp_port": "dmrac.net",
    "start_sitl": "harness",
}
__all__ = [
    "FrameAcker",
    "ModeChange",
    "PortLease",
    "Sitl",
    "SitlOptions",
    "SitlStalled",
    "SitlTimeout",
    "TrackingError",
    "Truth",
    "TruthLog",
    "assert_landed_disarmed",
    "assert_never_entered",
    "assert_tracked",
    "free_udp_port",
    "lease_udp_port",
    "start_sitl",
]

if TYPE_CHECKING:
    from dmrac.net import PortLease, free_udp_port, lease_udp_port
    from dmrac.testing.assertions import (
        TrackingError,
        assert_landed_disarmed,
        assert_never_entered,
        assert_tracked,
    )
    from dmrac.testing.frames import FrameAcker
    from dmrac.testing.harness import Sitl, SitlStalled, SitlTimeout, start_sitl
    from dmrac.testing.options import SitlOptions
    from dmrac.testing.records import ModeChange, Truth, TruthLog


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'dmrac.testing' has no attribute {name!r}")
    where = _WHERE[name]
    module = where if "." in where else f"dmrac.testing.{where}"
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
