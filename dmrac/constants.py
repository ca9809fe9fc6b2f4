"""Physical constants shared by the plant, the companion and the tests (SI units).

GRAVITY_M_S2   standard gravity g_n [m/s^2], the value fixed by the 3rd CGPM (1901); PX4's
               CONSTANTS_ONE_G (src/lib/geo/geo.h) and ArduPilot's GRAVITY_MSS use it too.
               In NED it points along +z (down).
"""

from __future__ import annotations

GRAVITY_M_S2 = 9.80665
