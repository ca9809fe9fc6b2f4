"""Connection URLs in MAVSDK's spelling, translated for pymavlink and MAVSDK.

    udpin://0.0.0.0:14540       listen on a UDP port (answer whoever writes)
    udpout://127.0.0.1:14540    send to a UDP address
    tcpin://0.0.0.0:5760        listen for a TCP client
    tcpout://127.0.0.1:5760     connect to a TCP server
    serial:///dev/ttyACM0:921600  serial device and baud rate

MAVSDK's older ``udp://[host]:port`` means ``udpin`` and its older ``tcp://host:port`` means
``tcpout``; both are accepted as such.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from dmrac.errors import UserError

Scheme = Literal["udpin", "udpout", "tcpin", "tcpout", "serial"]
#: every form, for a command line's help
URL_FORMS = (
    "udpin://0.0.0.0:14540 (listen; the default), udpout://127.0.0.1:14540 (send), "
    "tcpin://0.0.0.0:5760 (accept a client), tcpout://127.0.0.1:5760 (connect), "
    "serial:///dev/ttyACM0:921600 (device and baud rate: the streams are fitted to its byte "
    "budget)"
)
_NET = re.compile(r"^(?P<host>[^:/]*):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(?P<device>/[^:]+)(?::(?P<baud>\d+))?$")
DEFAULT_BAUD = 57600
#: MAVSDK's spellings before v2, and what they mean now
_OLD_SCHEMES = {"udp": "udpin", "tcp": "tcpout"}


@dataclass(frozen=True)
class LinkUrl:
    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @classmethod
    def parse(cls, url: str) -> LinkUrl:
        """Parse a MAVSDK-style URL; a bad one raises UserError naming it."""
        scheme, sep, rest = url.partition("://")
        if not sep:
            raise UserError(
                f"connection URL {url!r}: expected SCHEME://..., e.g. udpin://0.0.0.0:14540"
            )
        scheme = _OLD_SCHEMES.get(scheme, scheme)
        if scheme == "serial":
            m = _SERIAL.match(rest)
            if not m:
                raise UserError(f"connection URL {url!r}: expected serial:///dev/DEVICE[:BAUD]")
            return cls("serial", device=m["device"], baud=int(m["baud"] or DEFAULT_BAUD))
        if scheme not in ("udpin", "udpout", "tcpin", "tcpout"):
            raise UserError(
                f"connection URL {url!r}: unknown scheme {scheme!r}; "
                "use udpin, udpout, tcpin, tcpout or serial"
            )
        m = _NET.match(rest)
        if not m:
            raise UserError(f"connection URL {url!r}: expected {scheme}://HOST:PORT")
        port = int(m["port"])
        if not 0 < port < 65536:
            raise UserError(f"connection URL {url!r}: port {port} out of range 1..65535")
        host = m["host"] or ("0.0.0.0" if scheme.endswith("in") else "127.0.0.1")
        return cls(scheme, host=host, port=port)  # type: ignore[arg-type]

    @property
    def listens(self) -> bool:
        return self.scheme in ("udpin", "tcpin")

    def pymavlink(self) -> tuple[str, dict[str, int]]:
        """Device string and keyword arguments for ``mavutil.mavlink_connection``."""
        if self.scheme == "serial":
            return self.device, {"baud": self.baud}
        # pymavlink spells a TCP client "tcp:" (it has no "tcpout:")
        scheme = "tcp" if self.scheme == "tcpout" else self.scheme
        return f"{scheme}:{self.host}:{self.port}", {}

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"
