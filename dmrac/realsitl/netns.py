"""A private network namespace, and UDP and TCP bridges from it to the host's loopback.

PX4 and ArduPilot SITL bind every address of the machine and send to fixed loopback ports
(PX4: 14540 for the offboard API, 14550 for a ground station). Run inside a private network
namespace they can neither be reached from the network nor collide with each other; the
bridge gives each of their fixed ports a free port on the host's 127.0.0.1, so that the
companion and the tests see an autopilot on loopback exactly as if it ran beside them:

    inside the namespace                       host loopback
    autopilot :14580 --> bridge 127.0.0.1:14540 | bridge 127.0.0.1:FREE --> client :TARGET
    autopilot :14580 <-- (to the last sender)   | <-- (replies to FREE)     client

A :class:`Namespace` is a holder process made by ``unshare --net`` (``--user
--map-root-user`` too where this process is not root); programs join it through
``nsenter``. The bridge's inner sockets are made by a thread that enters the namespace with
setns(2) for as long as it creates them (a socket stays in the namespace it was made in).
A :class:`TcpForward` does the same for a TCP server inside (ArduPilot SITL's serial ports
listen on 5760 + n): each client that connects to its host port is connected through to it.
Linux only.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import select
import shutil
import socket
import struct
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from dmrac.errors import UserError
from dmrac.net import LOOPBACK, enlarge_receive_buffer, relay

_CLONE_NEWNET = 0x40000000
_CLONE_NEWUSER = 0x10000000
_SIOCGIFFLAGS = 0x8913
_SIOCSIFFLAGS = 0x8914
_IFF_UP = 0x1
_DATAGRAM_MAX = 65535
_SETNS_LOCK = threading.Lock()


class NamespaceError(UserError):
    """A private network namespace could not be made or entered."""


def _libc():
    return ctypes.CDLL("libc.so.6", use_errno=True)


def _setns(fd: int, nstype: int) -> None:
    if _libc().setns(fd, nstype) != 0:
        err = ctypes.get_errno()
        raise NamespaceError(f"setns({nstype:#x}) failed: {os.strerror(err)}")


class Namespace:
    """A private network namespace held by a sleeping process; :meth:`close` ends it."""

    def __init__(self) -> None:
        for tool in ("unshare", "nsenter"):
            if shutil.which(tool) is None:
                raise NamespaceError(f"{tool} (util-linux) not found: no private network namespace")
        self.user_ns = os.geteuid() != 0
        cmd = ["unshare", "--net"]
        if self.user_ns:
            cmd += ["--user", "--map-root-user"]
        self.holder = subprocess.Popen(
            [*cmd, "sh", "-c", "echo ready; exec sleep 2147483647"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = self.holder.stdout.readline().strip() if self.holder.stdout else ""
        if line != "ready":
            err = self.holder.stderr.read() if self.holder.stderr else ""
            self.holder.wait()
            raise NamespaceError(f"`{' '.join(cmd)}` failed: {err.strip() or 'no output'}")
        self.pid = self.holder.pid
        with self.entered():
            _loopback_up()

    @contextlib.contextmanager
    def entered(self) -> Iterator[None]:
        """This thread inside the namespace for the block (sockets made here stay inside)."""
        with _SETNS_LOCK:
            own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
            target = os.open(f"/proc/{self.pid}/ns/net", os.O_RDONLY)
            try:
                _setns(target, _CLONE_NEWNET)
                try:
                    yield
                finally:
                    _setns(own, _CLONE_NEWNET)
            finally:
                os.close(own)
                os.close(target)

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed so that it runs inside the namespace."""
        prefix = ["nsenter", f"--target={self.pid}", "--net"]
        if self.user_ns:
            prefix += ["--user", "--preserve-credentials"]
        return [*prefix, "--", *argv]

    def close(self) -> None:
        if self.holder.poll() is None:
            self.holder.kill()
        self.holder.wait()
        for stream in (self.holder.stdout, self.holder.stderr):
            if stream is not None:
                stream.close()


def _loopback_up() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifreq = struct.pack("16sh", b"lo", 0)
        flags = struct.unpack("16sh", fcntl.ioctl(s, _SIOCGIFFLAGS, ifreq))[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sh", b"lo", flags | _IFF_UP))


@dataclass(frozen=True)
class Route:
    """One bridged port: datagrams the program inside sends to 127.0.0.1:``inner_port`` go
    to host 127.0.0.1:``host_target_port`` from ``host_port`` (0: a free one)."""

    inner_port: int
    host_target_port: int
    host_port: int = 0


class Bridge:
    """Forwards UDP datagrams between a namespace's fixed ports and host loopback ports."""

    def __init__(self, ns: Namespace, routes: Sequence[Route]):
        self.stats: Counter[str] = Counter()
        self._pairs: list[tuple[socket.socket, socket.socket, Route]] = []
        self._inner_peer: dict[int, tuple[str, int]] = {}  # route index -> last inner sender
        with ns.entered():
            inner = [_bound(LOOPBACK, r.inner_port) for r in routes]
        for sock, route in zip(inner, routes, strict=True):
            self._pairs.append((sock, _bound(LOOPBACK, route.host_port), route))
        self.host_ports = [outer.getsockname()[1] for _, outer, _ in self._pairs]
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name="netns-bridge", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        inner_of = {p[0].fileno(): i for i, p in enumerate(self._pairs)}
        outer_of = {p[1].fileno(): i for i, p in enumerate(self._pairs)}
        fds = [*inner_of, *outer_of, self._wake_r]
        while not self._stop.is_set():
            ready, _, _ = select.select(fds, [], [], 1.0)
            for fd in ready:
                if fd in inner_of:
                    i = inner_of[fd]
                    inner, outer, route = self._pairs[i]
                    data, addr = _recv(inner)
                    if data is None:
                        continue
                    self._inner_peer[i] = addr
                    _send(outer, data, (LOOPBACK, route.host_target_port), self.stats, "out")
                elif fd in outer_of:
                    i = outer_of[fd]
                    inner, outer, _ = self._pairs[i]
                    data, _addr = _recv(outer)
                    peer = self._inner_peer.get(i)
                    if data is None:
                        continue
                    if peer is None:  # the program has not spoken yet: nowhere to deliver
                        self.stats["in_dropped"] += 1
                        continue
                    _send(inner, data, peer, self.stats, "in")

    def close(self) -> None:
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join(5.0)
        for inner, outer, _ in self._pairs:
            inner.close()
            outer.close()
        os.close(self._wake_r)
        os.close(self._wake_w)


class TcpForward:
    """Connects each TCP client of host 127.0.0.1:``host_port`` (a free one) through to
    127.0.0.1:``inner_port`` inside the namespace, and carries bytes both ways until either
    end closes; the inside is connected to only when a client comes (as a client of the
    server there would be)."""

    def __init__(self, ns: Namespace, inner_port: int):
        self._ns = ns
        self.inner_port = inner_port
        self.stats: Counter[str] = Counter()
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind((LOOPBACK, 0))
        self._listener.listen(4)
        self.host_port = self._listener.getsockname()[1]
        self._stop = threading.Event()
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept, name="netns-tcp", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                outer, _ = self._listener.accept()
            except OSError:  # closed
                return
            try:
                with self._ns.entered():
                    inner = socket.create_connection((LOOPBACK, self.inner_port), timeout=5.0)
                inner.settimeout(None)  # the timeout was for the connect; select paces reads
            except OSError:
                self.stats["refused"] += 1
                outer.close()
                continue
            self.stats["connections"] += 1
            with self._lock:
                self._open.update((outer, inner))
            threading.Thread(
                target=self._carry, args=(outer, inner), name="netns-tcp-pair", daemon=True
            ).start()

    def _carry(self, outer: socket.socket, inner: socket.socket) -> None:
        try:
            relay(outer, inner, self._stop)
        finally:
            with self._lock:
                self._open.difference_update((outer, inner))

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._listener.shutdown(socket.SHUT_RDWR)  # wakes the accept (close alone does not)
        self._listener.close()
        with self._lock:
            for sock in self._open:
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
        self._thread.join(5.0)


def _bound(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enlarge_receive_buffer(s)
    try:
        s.bind((host, port))
    except OSError as exc:
        s.close()
        raise NamespaceError(f"cannot bind {host}:{port}: {exc}") from None
    s.setblocking(False)
    return s


def _recv(sock: socket.socket) -> tuple[bytes | None, tuple[str, int]]:
    try:
        data, addr = sock.recvfrom(_DATAGRAM_MAX)
    except (BlockingIOError, ConnectionRefusedError):
        return None, ("", 0)
    return data, addr


def _send(sock: socket.socket, data: bytes, addr, stats: Counter, direction: str) -> None:
    try:
        sock.sendto(data, addr)
        stats[direction] += 1
    except OSError:  # nobody listening there (yet): UDP drops it, so do we
        stats[f"{direction}_refused"] += 1


def wait_for(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` (wall clock) passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())
