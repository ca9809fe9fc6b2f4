"""The plant's links: UDP as PX4 SITL has them, TCP as ArduPilot SITL's serial ports, and
serial ports as on a vehicle.

- ``udpin://HOST:PORT`` binds the port and answers every peer that has sent it a valid
  MAVLink message (a GCS or companion that connects with ``udpout``).
- ``udpout://HOST:PORT`` sends to that address from an ephemeral port and answers
  whatever comes back (PX4 SITL sends to 127.0.0.1:14540 and :14550 this way).
- ``serial:///dev/DEVICE:BAUD`` (:class:`SerialLink`) opens a tty in raw mode at that
  baud rate; its one peer is whatever is at the other end. The line's byte budget is
  emulated (:mod:`dmrac.plant_sitl.uart`): what the baud rate cannot carry is dropped,
  counted in ``serial_tx_dropped``, and in real time each message arrives when its last
  byte would have left the line (a pseudo-terminal has no baud rate of its own).
- ``tcpin://HOST:PORT`` (:class:`TcpServerLink`) listens for one TCP client at a time, as
  ArduPilot SITL's ``--serial0 tcp:0`` does on port 5760; a client that leaves is replaced
  by the next one to connect. A byte stream, parsed as a serial line's.

Sockets are non-blocking. Each peer has its own parser, reset at each datagram's end
(a datagram is a whole number of MAVLink frames), so a truncated frame is one counted bad
packet and never corrupts the next datagram. Bad input is counted in ``stats``, never
raised: the plant must outlive any sender. ``Endpoints.set_cut`` simulates a lost link
(nothing in, nothing out) for tests of a client's failsafe handling; ``Endpoints.impair``
puts the link impairment stage (:mod:`dmrac.plant_sitl.impairment`) between the plant and
its links: what a link sends goes through it (``send_to``), what the plant receives goes
through it in the Engine, one datagram (or serial read) at a time.

With a signing key (:class:`dmrac.protocols.signing.Signing`) every message sent is
signed for its link (link id = the link's index) and every message received must pass
the signature check; what fails is dropped and counted (``signing_rejected.<reason>``,
and ``signing_rejected_setpoints`` / ``signing_rejected_commands`` for the ones that
would have flown or commanded the vehicle). A peer is still remembered from any valid
frame, so an unsigned client keeps hearing the plant's signed telemetry.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import time
import tty
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from dmrac.errors import UserError
from dmrac.net import enlarge_receive_buffer
from dmrac.plant_sitl.impairment import LinkImpairment
from dmrac.plant_sitl.uart import UartTx
from dmrac.protocols.mavlink import (
    AUTOPILOT_COMPID,
    AUTOPILOT_SYSID,
    codec,
    end_datagram,
    mavlink2,
)
from dmrac.protocols.signing import Signing
from dmrac.protocols.urls import LinkUrl

_MAX_DATAGRAM = 65535
#: peers remembered per udpin link (a sender with ever-new ports must not grow memory)
MAX_PEERS = 16


@dataclass
class Peer:
    """One remote address on one link, with its own parser."""

    link: Link
    address: tuple[str, int]
    parser: mavlink2.MAVLink = field(repr=False)

    def send(self, data: bytes) -> None:
        self.link.send_to(self.address, data)


class UdpLink:
    hung_up = False  # a socket has no other end that could hang up (SerialLink's has)

    def __init__(self, url: LinkUrl, stats: Counter, index: int = 0):
        if url.scheme not in ("udpin", "udpout"):
            raise UserError(
                f"link {url}: the plant supports udpin://, udpout://, tcpin:// and serial:// links"
            )
        self.url = url
        self.index = index  # the link's number (ArduPilot's MAVn_* of link i is MAV{i+1}_*)
        self._stats = stats
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        enlarge_receive_buffer(self.sock)
        try:
            self.sock.bind((url.host, url.port) if url.listens else ("0.0.0.0", 0))
        except OSError as exc:
            self.sock.close()
            raise UserError(f"link {url}: cannot bind: {exc.strerror}") from None
        self.peers: dict[tuple[str, int], Peer] = {}
        # resolved, so that it compares equal to the address the remote answers from
        self._remote = None if url.listens else (_resolve(url.host), url.port)
        self.cut = False  # a cut link (Endpoints.set_cut) drops what it would send or receive
        self.stage: LinkImpairment | None = None  # Endpoints.impair: what is sent goes through
        #: (address, time_boot_ms) of the lockstep frames put on the wire (Endpoints.take_frames)
        self.frames_sent: list[tuple[tuple[str, int], int]] = []

    def describe(self) -> str:
        return f"listening on {self.url}" if self.url.listens else f"sending to {self.url}"

    def fileno(self) -> int:
        return self.sock.fileno()

    def parse(self, parser: mavlink2.MAVLink, data: bytes, stats: Counter) -> list:
        return parse_datagram(parser, data, stats)

    def send_to(self, address: tuple[str, int], data: bytes, frame_ms: int | None = None) -> None:
        """Send ``data`` (carrying lockstep frame ``frame_ms``, if any) to ``address``: now,
        or through the impairment stage when there is one."""
        if self.stage is not None:
            self.stage.send((self.index, address), (self, address, data, frame_ms))
        else:
            self.transmit(address, data, frame_ms)

    def transmit(self, address: tuple[str, int], data: bytes, frame_ms: int | None = None) -> None:
        """Put ``data`` on the wire now (unless the link is cut)."""
        if self.cut:
            self._stats["link_cut_tx_dropped"] += 1
            return
        try:
            self.sock.sendto(data, address)
        except OSError:  # nobody listening, buffer full: UDP drops, so does the plant
            self._stats["send_errors"] += 1
        if frame_ms is not None:
            self.frames_sent.append((address, frame_ms))

    def broadcast(self, data: bytes, frame_ms: int | None = None) -> None:
        if self._remote is not None:
            self.send_to(self._remote, data, frame_ms)
        for address in self.peers:
            if address != self._remote:
                self.send_to(address, data, frame_ms)

    def peer(self, address: tuple[str, int]) -> Peer:
        found = self.peers.get(address)
        if found is None:
            found = Peer(self, address, codec(AUTOPILOT_SYSID, AUTOPILOT_COMPID))
        return found

    def remember(self, peer: Peer) -> None:
        """Answer ``peer`` from now on (it sent a valid message)."""
        if peer.address not in self.peers and len(self.peers) < MAX_PEERS:
            self.peers[peer.address] = peer

    def recv(self) -> tuple[bytes, tuple[str, int]] | None:
        if self.cut:
            self._discard()
            return None
        try:
            return self.sock.recvfrom(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ICMP port unreachable reported on a later call
            self._stats["recv_errors"] += 1
            return None

    def _discard(self) -> None:
        """Read and drop every datagram waiting (what arrives while the link is cut)."""
        while True:
            try:
                self.sock.recvfrom(_MAX_DATAGRAM)
            except OSError:  # BlockingIOError: nothing left
                return
            self._stats["link_cut_rx_dropped"] += 1

    def close(self) -> None:
        self.sock.close()


#: the one peer of a serial link (a line has one other end)
SERIAL_ADDRESS = ("serial", 0)
SERIAL_READ_BYTES = 4096  # per read; a 921600 baud line carries 92 bytes a millisecond
#: wall seconds between attempts to reopen a serial device that failed (unplugged, hung up)
SERIAL_REOPEN_S = 1.0


class _StreamLink:
    """What a byte-stream link (a serial line, a TCP connection) does alike: its one peer
    is whatever is at the other end, and what it reads is parsed as a stream (a frame may
    span reads)."""

    def remember(self, peer: Peer) -> None:
        """The stream's peer is its other end from the first byte."""

    def parse(self, parser: mavlink2.MAVLink, data: bytes, stats: Counter) -> list:
        return parse_stream(parser, data, stats)

    def send_to(self, address, data: bytes, frame_ms: int | None = None) -> None:
        self.broadcast(data, frame_ms)


class SerialLink(_StreamLink):
    """A serial port of the plant (``serial:///dev/DEVICE:BAUD``), raw 8N1 at the URL's baud.

    What the plant sends passes through the UART model (:class:`UartTx`) in simulated time
    (``clock``): a message that finds the transmit buffer full is dropped. With
    ``deliver_late`` (real time) a message is written when its last byte would have left
    the line, to within one physics step; in lockstep it is written at once (the plant's
    time stands still while it waits for an ack), so only the drops are emulated there.
    What the peer sends is read as a byte stream; its bytes are counted, not limited (the
    sender's own UART holds back what its line cannot carry)."""

    def __init__(
        self,
        url: LinkUrl,
        stats: Counter,
        index: int,
        clock: Callable[[], float],
        deliver_late: bool,
    ):
        self.url = url
        self.index = index
        self._stats = stats
        self._clock = clock
        self._deliver_late = deliver_late
        self._late: deque[tuple[float, bytes]] = deque()  # (due [s, simulated], frame)
        self.tx = UartTx(url.baud)
        self.cut = False
        self.stage: LinkImpairment | None = None  # Endpoints.impair: what is sent goes through
        #: (address, time_boot_ms) of the lockstep frames put on the line (Endpoints.take_frames)
        self.frames_sent: list[tuple[tuple[str, int], int]] = []
        self.hung_up = False
        self._retry_at = 0.0
        self.fd = self._open()
        self.peers = {
            SERIAL_ADDRESS: Peer(self, SERIAL_ADDRESS, codec(AUTOPILOT_SYSID, AUTOPILOT_COMPID))
        }

    def _open(self) -> int:
        speed = getattr(termios, f"B{self.url.baud}", None)
        if speed is None:
            raise UserError(f"link {self.url}: {self.url.baud} is not a baud rate this system has")
        try:
            fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise UserError(
                f"link {self.url}: cannot open {self.url.device}: {exc.strerror}"
            ) from None
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise UserError(
                f"link {self.url}: {self.url.device} is not a serial device ({exc})"
            ) from None
        return fd

    def describe(self) -> str:
        return f"on {self.url.device} at {self.url.baud} baud"

    def fileno(self) -> int:
        return self.fd

    def peer(self, address) -> Peer:
        return self.peers[SERIAL_ADDRESS]

    def broadcast(self, data: bytes, frame_ms: int | None = None) -> None:
        """``data`` (whole frames; lockstep frame ``frame_ms``, if any) onto the line: now,
        or through the impairment stage when there is one."""
        if self.stage is not None:
            self.stage.send((self.index, SERIAL_ADDRESS), (self, SERIAL_ADDRESS, data, frame_ms))
        else:
            self.transmit(SERIAL_ADDRESS, data, frame_ms)

    def transmit(self, address, data: bytes, frame_ms: int | None = None) -> None:
        """``data`` onto the line now, each frame through the UART model."""
        if self.cut:
            self._stats["link_cut_tx_dropped"] += 1
            return
        if frame_ms is not None:
            self.frames_sent.append((SERIAL_ADDRESS, frame_ms))
        now = self._clock()
        for frame in _frames(data):
            due = self.tx.offer(len(frame), now)
            if due is None:
                self._stats["serial_tx_dropped"] += 1
                self._stats["serial_tx_dropped_bytes"] += len(frame)
                continue
            self._stats["serial_tx_bytes"] += len(frame)
            delay_ms = (due - now) * 1e3
            if delay_ms > self._stats["serial_tx_delay_max_ms"]:
                self._stats["serial_tx_delay_max_ms"] = delay_ms
            if self._deliver_late:
                self._late.append((due, frame))
            else:
                self._write(frame)
        self._pump(now)

    def write_unmetered(self, data: bytes, frame_ms: int | None = None) -> None:
        """``data`` onto the line at once, outside the UART model."""
        if not self.cut:
            self._write(data)
            if frame_ms is not None:
                self.frames_sent.append((SERIAL_ADDRESS, frame_ms))

    def _pump(self, now: float) -> None:
        """Write the frames whose last byte has left the line by ``now``."""
        while self._late and self._late[0][0] <= now:
            self._write(self._late.popleft()[1])

    def _write(self, frame: bytes) -> None:
        if self.hung_up:
            self._stats["serial_tx_lost_bytes"] += len(frame)
            return
        try:
            written = os.write(self.fd, frame)
        except BlockingIOError:
            written = 0
        except OSError:
            self._hang_up()
            written = 0
        if written < len(frame):  # the tty's own buffer is full: the rest is lost, as on a line
            self._stats["serial_tx_lost_bytes"] += len(frame) - written

    def recv(self) -> tuple[bytes, tuple[str, int]] | None:
        if self._late:
            self._pump(self._clock())
        if self.hung_up and not self._reopen():
            return None
        if self.cut:
            self._discard()
            return None
        try:
            data = os.read(self.fd, SERIAL_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:  # EIO: the other end hung up (a pty whose master closed)
            if exc.errno != errno.EAGAIN:
                self._hang_up()
            return None
        if not data:
            self._hang_up()
            return None
        self._stats["serial_rx_bytes"] += len(data)
        return data, SERIAL_ADDRESS

    def _hang_up(self) -> None:
        self._stats["serial_errors"] += 1
        self.hung_up = True
        self._retry_at = time.monotonic() + SERIAL_REOPEN_S

    def _reopen(self) -> bool:
        if time.monotonic() < self._retry_at:
            return False
        try:
            fd = self._open()
        except UserError:
            self._retry_at = time.monotonic() + SERIAL_REOPEN_S
            return False
        os.close(self.fd)
        self.fd, self.hung_up = fd, False
        end_datagram(self.peers[SERIAL_ADDRESS].parser)  # a frame the hang-up cut short
        return True

    def _discard(self) -> None:
        """Drop what is waiting on the line (what arrived during a cut)."""
        while True:
            try:
                data = os.read(self.fd, SERIAL_READ_BYTES)
            except OSError:  # BlockingIOError: nothing left
                return
            if not data:
                return
            self._stats["link_cut_rx_dropped"] += 1

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


#: bytes a TCP client may leave unread before what the plant sends it is dropped (whole
#: messages; a client that stops reading must not grow the plant's memory)
TCP_PENDING_MAX = 1 << 20
TCP_READ_BYTES = 4096


class TcpServerLink(_StreamLink):
    """A TCP server link of the plant (``tcpin://HOST:PORT``): one client at a time.

    ArduPilot SITL's serial ports over TCP work this way (``--serial0 tcp:0`` listens on
    5760): the first client to connect is the link's one peer until it closes, then the next
    one is accepted. What the plant sends a client that does not read is held up to
    :data:`TCP_PENDING_MAX` bytes, then dropped one whole message at a time (counted in
    ``tcp_tx_dropped``), so the stream never carries half a frame."""

    hung_up = False  # the listening socket is always there to select on

    def __init__(self, url: LinkUrl, stats: Counter, index: int = 0):
        self.url = url
        self.index = index
        self._stats = stats
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.setblocking(False)
        try:
            self.listener.bind((url.host, url.port))
            self.listener.listen(1)
        except OSError as exc:
            self.listener.close()
            raise UserError(f"link {url}: cannot listen: {exc.strerror}") from None
        self.client: socket.socket | None = None
        self.peers: dict[tuple[str, int], Peer] = {}
        self._pending = bytearray()  # sent, not yet taken by the client's socket
        self.cut = False
        self.stage: LinkImpairment | None = None
        self.frames_sent: list[tuple[tuple[str, int], int]] = []

    def describe(self) -> str:
        return f"listening on {self.url} for one TCP client at a time"

    def fileno(self) -> int:
        return (self.client or self.listener).fileno()

    def peer(self, address: tuple[str, int]) -> Peer:
        return self.peers[address]

    def broadcast(self, data: bytes, frame_ms: int | None = None) -> None:
        for address in list(self.peers):
            if self.stage is not None:
                self.stage.send((self.index, address), (self, address, data, frame_ms))
            else:
                self.transmit(address, data, frame_ms)

    def transmit(self, address, data: bytes, frame_ms: int | None = None) -> None:
        """``data`` (whole frames) to the client now, if it is still the one connected."""
        if self.cut:
            self._stats["link_cut_tx_dropped"] += 1
            return
        if address not in self.peers:
            return  # it left meanwhile (through the impairment stage)
        if len(self._pending) + len(data) > TCP_PENDING_MAX:
            self._stats["tcp_tx_dropped"] += 1
            return
        self._pending += data
        if frame_ms is not None:
            self.frames_sent.append((address, frame_ms))
        self._drain()

    def _drain(self) -> None:
        while self._pending and self.client is not None:
            try:
                sent = self.client.send(self._pending)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop_client()
                return
            del self._pending[:sent]

    def recv(self) -> tuple[bytes, tuple[str, int]] | None:
        if self.client is None:
            self._accept()
            return None
        self._drain()
        try:
            data = self.client.recv(TCP_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            data = b""
        if not data:
            self._drop_client()
            return None
        address = next(iter(self.peers))
        if self.cut:
            self._stats["link_cut_rx_dropped"] += 1
            return None
        return data, address

    def _accept(self) -> None:
        try:
            client, address = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._stats["recv_errors"] += 1
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = client
        self.peers = {address: Peer(self, address, codec(AUTOPILOT_SYSID, AUTOPILOT_COMPID))}
        self._stats["tcp_connections"] += 1

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client = None
        self.peers = {}
        self._pending.clear()
        self._stats["tcp_disconnections"] += 1

    def _discard(self) -> None:
        """Drop what the client sent during a cut."""
        while self.client is not None:
            try:
                data = self.client.recv(TCP_READ_BYTES)
            except OSError:  # BlockingIOError: nothing left
                return
            if not data:
                self._drop_client()
                return
            self._stats["link_cut_rx_dropped"] += 1

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        self.listener.close()


Link = UdpLink | SerialLink | TcpServerLink


def _frames(data: bytes):
    """The MAVLink frames of ``data``, a run of whole frames the plant packed."""
    i = 0
    while i < len(data):
        if data[i] == mavlink2.PROTOCOL_MARKER_V2:
            n = 12 + data[i + 1] + (13 if data[i + 2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        else:  # MAVLink 1
            n = 8 + data[i + 1]
        yield data[i : i + n]
        i += n


def open_link(
    url: LinkUrl, stats: Counter, index: int, clock: Callable[[], float], realtime: bool
) -> Link:
    """The link for ``url``: UDP, a TCP server, or a serial port with its line emulated on
    ``clock``."""
    if url.scheme == "serial":
        return SerialLink(url, stats, index, clock, deliver_late=realtime)
    if url.scheme == "tcpin":
        return TcpServerLink(url, stats, index)
    return UdpLink(url, stats, index)


def _resolve(host: str) -> str:
    try:
        return socket.gethostbyname(host)
    except OSError:
        return host  # sendto reports it (counted)


def parse_datagram(parser: mavlink2.MAVLink, data: bytes, stats: Counter) -> list:
    """Valid messages in one datagram; everything else is counted in ``stats``."""
    parsed = _decode(parser, data, stats)
    if end_datagram(parser):  # a frame cut short by the datagram's end
        stats["bad_packets"] += 1
        stats["bad_packets.truncated"] += 1
    return _valid(parsed or [], stats)


def parse_stream(parser: mavlink2.MAVLink, data: bytes, stats: Counter) -> list:
    """Valid messages completed by the next bytes of a byte stream (a serial line): a frame
    may span reads, so the parser keeps what it has between calls."""
    parsed = _decode(parser, data, stats)
    if parsed is None:
        end_datagram(parser)  # resynchronise on the next frame
    return _valid(parsed or [], stats)


def _decode(parser: mavlink2.MAVLink, data: bytes, stats: Counter) -> list | None:
    """What pymavlink parses of ``data``; None (counted) when it raised."""
    try:
        return parser.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - pymavlink raises many types on malformed payloads
        stats["bad_packets"] += 1
        stats["bad_packets.undecodable"] += 1
        return None


def _valid(parsed: list, stats: Counter) -> list:
    """The decoded messages of ``parsed``; bad data and unknown messages are counted."""
    good = []
    for msg in parsed:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            stats["bad_packets"] += 1
            reason = str(getattr(msg, "reason", ""))
            stats["bad_packets." + ("crc" if "CRC" in reason else "framing")] += 1
        elif isinstance(msg, mavlink2.MAVLink_unknown):
            stats["unknown_messages"] += 1
        else:
            good.append(msg)
    return good


#: what a signing plant counts apart when it refuses it: what would fly or command it
SETPOINT_MESSAGES = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"})
COMMAND_MESSAGES = frozenset(
    {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "MANUAL_CONTROL", "SETUP_SIGNING"}
)


class Endpoints:
    """All links of the plant: one packer for what it sends, a parser per peer.

    ``on_packet(bytes)``, when set, sees every packet sent and every valid one received.
    """

    def __init__(
        self,
        urls: Iterable[str],
        stats: Counter,
        on_packet: Callable[[bytes], None] | None = None,
        *,
        signing: Signing | None = None,
        clock: Callable[[], float] = time.monotonic,
        realtime: bool = True,
    ):
        """``clock`` is the plant's time [s] for the serial lines' budgets; ``realtime``:
        the clock follows the wall clock (serial messages then arrive late as on a line)."""
        self._stats = stats
        self.on_packet = on_packet
        self.signing = signing
        self._mav = codec(AUTOPILOT_SYSID, AUTOPILOT_COMPID)
        self.links: list[Link] = []
        try:
            for index, url in enumerate(urls):
                self.links.append(open_link(LinkUrl.parse(url), stats, index, clock, realtime))
        except UserError:
            self.close()
            raise
        self._socks = list(self.links)  # select() takes them by fileno()
        self._held: dict[Link, list[bytes]] | None = None  # per link
        self._held_frame: dict[Link, int] = {}  # a held datagram's lockstep frame
        self.impairment: LinkImpairment | None = None

    def impair(self, cfg, seed: int, now_s: Callable[[], float]) -> LinkImpairment:
        """Put every link behind the impairment ``cfg`` (an ``ImpairmentConfig``) from now
        on, in simulated time ``now_s()``; the Engine passes what it receives through the
        returned stage."""
        self.impairment = LinkImpairment(
            cfg, seed, self._stats, now_s, lambda item: item[0].transmit(*item[1:])
        )
        for link in self.links:
            link.stage = self.impairment
        return self.impairment

    def take_frames(self) -> list[tuple[tuple[int, tuple[str, int]], int]]:
        """((link index, address), time_boot_ms) of each lockstep frame put on the wire
        since the last call."""
        out = []
        for link in self.links:
            out.extend(((link.index, address), ms) for address, ms in link.frames_sent)
            link.frames_sent.clear()
        return out

    @property
    def mav(self) -> mavlink2.MAVLink:
        """The plant's encoder (system 1, component 1) for building messages."""
        return self._mav

    def pack(self, msg) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._stats["tx_messages"] += 1
        if self.on_packet is not None:
            self.on_packet(data)
        return data

    def send(self, msg, peer: Peer | None = None) -> None:
        """Send ``msg`` to ``peer``, or to every link's peers when None."""
        data = self.pack(msg)
        if peer is not None:
            peer.send(self._seal(data, peer.link))
        else:
            for link in self.links:
                self.queue(data, link)

    def send_where(self, msg, wants: Callable[[Peer], bool]) -> None:
        """Send ``msg`` to every remembered peer for which ``wants(peer)`` is true (e.g. only
        to peers that announced themselves as a ground station)."""
        data = None
        for link in self.links:
            for peer in list(link.peers.values()):
                if wants(peer):
                    data = data if data is not None else self.pack(msg)
                    peer.send(self._seal(data, link))

    def queue(self, data: bytes, link: Link, frame_ms: int | None = None) -> None:
        """Packed ``data`` (lockstep frame ``frame_ms``, if it is one) to every peer of
        ``link``: now, or at :meth:`flush` when held."""
        data = self._seal(data, link)
        if self._held is not None:
            self._held[link].append(data)
            if frame_ms is not None:
                self._held_frame[link] = frame_ms
        else:
            link.broadcast(data, frame_ms)

    def _seal(self, data: bytes, link) -> bytes:
        """``data`` as it goes out on ``link``: signed for it when signing (link id = the
        link's index, as ArduPilot numbers its channels)."""
        return data if self.signing is None else self.signing.sign(data, link.index)

    def _admitted(self, messages: list) -> list:
        """The messages that pass the signature check; the rest are counted by reason."""
        kept = []
        for msg in messages:
            verdict = self.signing.check(msg.get_msgbuf())
            if verdict.accepted:
                self._stats[f"signing_{verdict.value}"] += 1
                kept.append(msg)
                continue
            self._stats["signing_rejected"] += 1
            self._stats[f"signing_rejected.{verdict.value}"] += 1
            kind = msg.get_type()
            if kind in SETPOINT_MESSAGES:
                self._stats["signing_rejected_setpoints"] += 1
            elif kind in COMMAND_MESSAGES:
                self._stats["signing_rejected_commands"] += 1
        return kept

    def hold(self) -> None:
        """Collect broadcasts until :meth:`flush`, which sends them as one datagram per peer.

        PX4's MAVLink module does the same (one UDP buffer per loop iteration); here it
        turns the 3-5 messages of a telemetry step into one send and one wake-up of the
        receiver instead of one per message."""
        self._held = {link: [] for link in self.links}

    def flush(self, metered: bool = True) -> None:
        """Send what :meth:`hold` collected. ``metered`` False: past the serial lines'
        byte budgets (the lockstep handshake's repeats of frame 0 while the plant's time
        stands at 0, which no line carries in a flight)."""
        held, self._held = self._held, None
        for link, chunks in (held or {}).items():
            if not chunks:
                continue
            frame_ms = self._held_frame.pop(link, None)
            if metered or not isinstance(link, SerialLink):
                link.broadcast(b"".join(chunks), frame_ms)
            else:
                link.write_unmetered(b"".join(chunks), frame_ms)

    def wait(self, timeout_s: float) -> bool:
        """Block until a datagram arrives or ``timeout_s`` passes; True if one arrived."""
        if timeout_s <= 0.0:
            return True
        try:
            socks = [link for link in self._socks if not link.hung_up]
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except InterruptedError:
            return False
        return bool(ready)

    def receive(self, max_datagrams: int) -> list[tuple[Peer, list]]:
        """Up to ``max_datagrams`` datagrams read now, as (peer, valid messages) pairs."""
        out = []
        for link in self.links:
            for _ in range(max_datagrams):
                got = link.recv()
                if got is None:
                    break
                data, address = got
                self._stats["rx_datagrams"] += 1
                peer = link.peer(address)
                messages = link.parse(peer.parser, data, self._stats)
                if messages:
                    link.remember(peer)
                if self.signing is not None:
                    messages = self._admitted(messages)
                if self.on_packet is not None:
                    for msg in messages:
                        self.on_packet(bytes(msg.get_msgbuf()))
                out.append((peer, messages))
        return out

    def set_cut(self, cut: bool) -> None:
        """Cut (or restore) every link: while cut, nothing is sent and what arrives is dropped.

        Restoring first drops what arrived during the cut, also where no read ran meanwhile
        (the lockstep clock does not read while it steps through a cut)."""
        for link in self.links:
            if link.cut and not cut:
                link._discard()
            link.cut = cut

    def close(self) -> None:
        for link in self.links:
            link.close()
