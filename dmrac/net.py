"""Loopback UDP ports for the processes this project starts (demo, experiment, bench, the
test harness), and leases on them across processes; ``relay()`` joins two TCP connections.

``free_udp_port()`` (``free_tcp_port()`` for a TCP server) picks a port that is free now
and hands it to a caller that binds it, or sends to it, some time later. Two things could
take it in between and silently mix two streams, and neither can:
- a socket that sends before it binds (every ``udpout`` client) is bound by the kernel to a
  port of its ephemeral range; ports are handed out below that range;
- another process of this project picking the same port: a port handed out is not handed
  out again on this machine for :data:`HANDOUT_QUARANTINE_S` (a marker file, shared by all
  processes of the user), nor while a lease holds it.
Anything else on the machine can still take it; callers that cannot tolerate that retry (see
:func:`dmrac.experiment.flight._start_plant`). ``lease_udp_port()`` holds a port for as
long as a harness needs it (an exclusive lock on a file named after it, until
``release()``), so that two harnesses on one machine (pytest-xdist workers, parallel CI
jobs) never share one.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import secrets
import select
import socket
import tempfile
import threading
import time
from pathlib import Path

LOOPBACK = "127.0.0.1"
LEASE_ATTEMPTS = 64  # ports tried before giving up (each is taken only by a racing lease)
#: the lowest port handed out; the highest is just below the kernel's ephemeral range
HANDOUT_PORT_MIN = 20000
#: the ephemeral range's start where the kernel does not say (IANA's, as on macOS / Windows)
IANA_EPHEMERAL_MIN = 49152
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: how long [s] a port handed out is not handed out again (longer than any caller takes to
#: bind it: a MAVSDK server or MAVProxy starting on a loaded machine)
HANDOUT_QUARANTINE_S = 300.0
#: the receive buffer [bytes] of every MAVLink UDP socket the project opens (the kernel may
#: cap it at net.core.rmem_max). Its default, ~200 KiB, holds ~160 datagrams on loopback: a
#: reader busy for a second, or a 10 k/s flood, pushes the autopilot's answers out of it.
UDP_RECEIVE_BUFFER_B = 1 << 20


def enlarge_receive_buffer(sock: socket.socket) -> None:
    """Give ``sock`` the project's UDP receive buffer (:data:`UDP_RECEIVE_BUFFER_B`)."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_B)


#: bytes a relay moves per read
RELAY_CHUNK_B = 65536
#: wall seconds a relay waits for data before it looks at its stop event again
RELAY_POLL_S = 0.2


def relay(a: socket.socket, b: socket.socket, stop: threading.Event) -> None:
    """Copy bytes both ways between two connected TCP sockets until either end closes, a
    socket fails, or ``stop`` is set; then close both."""
    other = {a: b, b: a}
    try:
        while not stop.is_set():
            ready, _, _ = select.select([a, b], [], [], RELAY_POLL_S)
            for sock in ready:
                data = sock.recv(RELAY_CHUNK_B)
                if not data:
                    return
                other[sock].sendall(data)
    except OSError:
        return
    finally:
        a.close()
        b.close()


def ephemeral_port_min() -> int:
    """The first port of the range the kernel binds unbound sockets to."""
    try:
        return int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return IANA_EPHEMERAL_MIN


def free_udp_port(host: str = LOOPBACK) -> int:
    """A UDP port on ``host`` that is free now, outside the kernel's ephemeral range and not
    handed out or leased recently by this project (see the module docstring); where that
    range leaves no room below it, one the OS picks."""
    return _free_port(host, socket.SOCK_DGRAM)


def free_tcp_port(host: str = LOOPBACK) -> int:
    """A TCP port on ``host`` for a server to listen on, picked as :func:`free_udp_port`
    picks one (the same quarantine: a port is handed out once, for either protocol)."""
    return _free_port(host, socket.SOCK_STREAM)


def _free_port(host: str, kind: socket.SocketKind) -> int:
    top = ephemeral_port_min()
    for _ in range(LEASE_ATTEMPTS if top > HANDOUT_PORT_MIN else 0):
        port = HANDOUT_PORT_MIN + secrets.randbelow(top - HANDOUT_PORT_MIN)
        if _recently_handed_out(port) or not _bindable(host, port, kind):
            continue
        _handed_out_marker(port).touch()
        return port
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def _bindable(host: str, port: int, kind: socket.SocketKind) -> bool:
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind((host, port))
        except OSError:
            return False
        return True


def _handed_out_marker(port: int) -> Path:
    return _lease_dir() / f"{port}.handed"


def _recently_handed_out(port: int) -> bool:
    if (_lease_dir() / f"{port}.lock").exists():
        return True
    try:
        age_s = time.time() - _handed_out_marker(port).stat().st_mtime
    except FileNotFoundError:
        return False
    return age_s < HANDOUT_QUARANTINE_S


def _lease_dir() -> Path:
    folder = Path(tempfile.gettempdir()) / f"dmrac-udp-leases-{os.getuid()}"
    folder.mkdir(mode=0o700, exist_ok=True)
    return folder


class PortLease:
    """A UDP port this process holds against other leases until :meth:`release`."""

    def __init__(self, port: int, fd: int, path: Path):
        self.port = port
        self._fd: int | None = fd
        self._path = path

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self._path.unlink()
        os.close(self._fd)  # closing drops the lock
        self._fd = None

    def __enter__(self) -> PortLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lease_udp_port(host: str = LOOPBACK) -> PortLease:
    """A free UDP port that no other lease on this machine holds (see the module docstring)."""
    folder = _lease_dir()
    for _ in range(LEASE_ATTEMPTS):
        port = free_udp_port(host)
        path = folder / f"{port}.lock"
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        try:
            same_file = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:  # its holder released (and removed) it meanwhile
            same_file = False
        if same_file:
            return PortLease(port, fd, path)
        os.close(fd)
    raise RuntimeError(f"no UDP port could be leased on {host} in {LEASE_ATTEMPTS} attempts")
