"""dmrac: Deep Model Reference Adaptive Control over MAVLink, with its own SITL plant."""

import sys

__version__ = "0.1.0"

if sys.version_info < (3, 11):  # pragma: no cover - Python 3.10 (JetPack 6)
    # tomllib is 3.11's; tomli is the same parser under its own name (a dependency on 3.10).
    # Every module of the package imports it as tomllib.
    import tomli

    sys.modules.setdefault("tomllib", tomli)
