"""The tests' helpers, one home for all of them: free ports, plants, a pymavlink client.

    port = free_udp_port()                  # dmrac.net's: the package and the tests share it
    plant = make_plant(links=[f"udpin://127.0.0.1:{port}"]).start()
    client = Client(plant_port(plant))      # udpout to the plant's udpin port
    client.wait_heartbeat()
    ack = client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.run_frames(50, lambda frame: setpoint_for(frame))   # None from the callback: a tick

Every message received by any call passes through ``_seen``: the client keeps the latest
lockstep frame, the latest plant heartbeat and, per type, everything it received. It
announces itself as a ground station (HEARTBEAT type GCS) once a second of simulated time
while it acks frames, as PX4 only sends STATUSTEXT to links that hear one (``gcs=False``:
an onboard computer's heartbeat instead, and none while acking). The fixtures over these
(``plant``, ``client``, ``free_port``, ``plant_link``) are in tests/conftest.py and
tests/companion/conftest.py.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
import tty
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from dmrac.net import LOOPBACK, enlarge_receive_buffer, free_udp_port, relay
from dmrac.protocols import lockstep
from dmrac.protocols.mavlink import AUTOPILOT_COMPID, AUTOPILOT_SYSID, GCS_SYSID, mavlink2
from dmrac.protocols.px4 import FlightMode, decode_custom_mode
from dmrac.protocols.urls import LinkUrl

#: the plant's wait for an ack [wall s] in flights that assert none timed out: an ack
#: later than the default 1 s on a loaded machine is noise, not what those tests are about
PATIENT_LOCKSTEP = {"lockstep": {"ack_timeout_s": 10.0}}


def make_plant(
    scenario: str = "calm",
    overrides: dict | None = None,
    clock: str = "lockstep",
    speed: float = 1.0,
    seed: int = 0,
    run_dir: Path | None = None,
    links: list[str] | None = None,
    autopilot: str | None = None,
):
    """A Plant (not started) on ``scenario`` with the ``autopilot`` personality (px4 |
    ardupilot; None: the config's); it listens on ``udpin://127.0.0.1:<free port>`` unless
    ``links`` is given."""
    from dmrac.plant_sitl import Plant, load_scenario

    cfg = load_scenario(scenario, overrides=overrides)
    links = links or [f"udpin://{LOOPBACK}:{free_udp_port()}"]
    return Plant(
        cfg, links=links, clock=clock, speed=speed, seed=seed, run_dir=run_dir, autopilot=autopilot
    )


def plant_port(plant) -> int:
    """The port of the plant's first udpin:// link."""
    for url in plant.links:
        parsed = LinkUrl.parse(url)
        if parsed.scheme == "udpin":
            return parsed.port
    raise ValueError(f"plant has no udpin link: {plant.links}")


def truth_of(plant):
    """The ``truth`` callable of :func:`dmrac.companion.runner.fly` for ``plant``."""
    from dmrac.plant_sitl.model import TRUTH_COLUMNS

    return lambda: (list(TRUTH_COLUMNS), plant.truth(local_frame=True))


class Client:
    """A pymavlink client of the autopilot at ``port``: it sends there (``udpout``, the plant
    listening) or, with ``listen``, binds it and answers whoever sends (``udpin``: an
    autopilot that sends to a fixed port, as PX4 and ArduPilot SITL do). With ``serial``
    (device, baud) it opens that tty instead (one end of a :class:`PtyLine`)."""

    def __init__(
        self,
        port: int = 0,
        sysid: int = GCS_SYSID,
        compid: int = 190,
        gcs: bool = True,
        listen: bool = False,
        serial: tuple[str, int] | None = None,
    ):
        direction = "udpin" if listen else "udpout"
        if serial is None:
            device, extra = f"{direction}:127.0.0.1:{port}", {}
        else:
            device, extra = serial[0], {"baud": serial[1]}
        self.conn = mavutil.mavlink_connection(
            device,
            source_system=sysid,
            source_component=compid,
            dialect="common",  # MAVLink 2: dmrac.protocols.mavlink has set MAVLINK20
            **extra,
        )
        if serial is None:  # a reader busy elsewhere for a second must not lose answers
            enlarge_receive_buffer(self.conn.port)
        if serial is None and not listen:
            # only the plant's datagrams: another test's plant that streams to a port the
            # kernel gave this socket must not feed it frames and telemetry
            self.conn.port.connect((LOOPBACK, port))
        self.mav = self.conn.mav
        self.by_type: dict[str, list] = defaultdict(list)
        self.frame = None  # latest ATTITUDE_QUATERNION
        self.acked_ms = -1
        self.heartbeat = None  # latest plant HEARTBEAT
        self.gcs = gcs
        self._hb_ms = 0
        self.announce()

    def announce(self) -> None:
        """One HEARTBEAT (MAV_AUTOPILOT_INVALID): of a ground station, or with ``gcs=False``
        of an onboard computer."""
        kind = mavlink2.MAV_TYPE_GCS if self.gcs else mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        self.send(self.mav.heartbeat_encode(kind, 8, 0, 0, 0))

    def close(self) -> None:
        self.conn.close()

    # -- receiving -------------------------------------------------------------------------

    def _seen(self, msg) -> None:
        kind = msg.get_type()
        self.by_type[kind].append(msg)
        from_plant = (msg.get_srcSystem(), msg.get_srcComponent()) == (
            AUTOPILOT_SYSID,
            AUTOPILOT_COMPID,
        )
        if kind == lockstep.FRAME_MESSAGE and from_plant:
            self.frame = msg
        elif kind == "HEARTBEAT" and from_plant:
            self.heartbeat = msg

    def recv(self, timeout: float = 0.5):
        """The next message (any type), or None after ``timeout`` wall seconds."""
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self._seen(msg)
            return msg
        return None

    def drain(self, max_messages: int = 100_000) -> int:
        """Take in what has arrived so far, without waiting; how many messages that was.
        (Waiting for a quiet gap instead never ends against a plant that streams.)"""
        taken = 0
        while taken < max_messages:
            msg = self.conn.recv_msg()
            if msg is None:
                return taken
            if msg.get_type() != "BAD_DATA":
                self._seen(msg)
            taken += 1
        return taken

    def wait_for(
        self, kind: str, condition: Callable | None = None, timeout: float = 5.0
    ) -> object | None:
        """The next message of ``kind`` (satisfying ``condition``), or None on timeout."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.recv(min(remaining, 0.2))
            if msg is not None and msg.get_type() == kind and (condition is None or condition(msg)):
                return msg
        return None

    def wait_heartbeat(self, timeout: float = 10.0):
        """Wait for the plant's heartbeat, re-announcing ourselves until it comes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.wait_for("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout=0.5)
            if msg is not None:
                return msg
            self.announce()
        raise TimeoutError("no heartbeat from the plant")

    @property
    def mode(self) -> FlightMode | None:
        return None if self.heartbeat is None else decode_custom_mode(self.heartbeat.custom_mode)

    # -- sending ---------------------------------------------------------------------------

    def send(self, msg) -> None:
        self.mav.send(msg)

    def command(self, command: int, *params: float, target_component: int = 1, timeout=3.0):
        """COMMAND_LONG and its COMMAND_ACK (or None on timeout)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, target_component, command, 0, *p))
        return self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout)

    def set_mode(self, mode: FlightMode, timeout: float = 3.0):
        """DO_SET_MODE for a PX4 mode; the commander's COMMAND_ACK (PX4 acks it twice:
        ACCEPTED from the MAVLink receiver first, then the commander's result)."""
        flag = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        first = self.command(
            mavlink2.MAV_CMD_DO_SET_MODE, flag, mode.main, mode.sub, timeout=timeout
        )
        if first is None:
            return None
        return self.wait_for(
            "COMMAND_ACK", lambda m: m.command == mavlink2.MAV_CMD_DO_SET_MODE, timeout
        )

    def acks(self, command: int) -> list:
        """Every COMMAND_ACK of ``command`` received so far."""
        return [m for m in self.by_type["COMMAND_ACK"] if m.command == command]

    def texts(self) -> list[str]:
        """STATUSTEXTs so far, chunks of one text (same nonzero id) joined, in order."""
        out: list[str] = []
        last_id = None
        for m in self.by_type["STATUSTEXT"]:
            if m.id and m.id == last_id and m.chunk_seq > 0:
                out[-1] += m.text
            else:
                out.append(m.text)
            last_id = m.id
        return out

    # -- lockstep --------------------------------------------------------------------------

    def next_frame(self, timeout: float = 5.0):
        """The newest frame not yet acked (waiting for it if needed)."""
        deadline = time.monotonic() + timeout
        while self.frame is None or self.frame.time_boot_ms <= self.acked_ms:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no lockstep frame after {self.acked_ms} ms")
            self.recv(0.2)
        return self.frame

    def ack(self, frame, reply=None) -> None:
        """Ack ``frame`` with ``reply`` (a setpoint stamped with its time) or a bare tick."""
        if self.gcs and frame.time_boot_ms - self._hb_ms >= 1000:
            self._hb_ms = frame.time_boot_ms
            self.announce()
        self.send(reply if reply is not None else lockstep.tick(self.mav, frame.time_boot_ms))
        self.acked_ms = frame.time_boot_ms

    def run_frames(self, n: int, on_frame: Callable | None = None, timeout: float = 5.0):
        """Ack ``n`` frames; ``on_frame(frame)`` may return the setpoint that acks it."""
        frame = None
        for _ in range(n):
            frame = self.next_frame(timeout)
            self.ack(frame, on_frame(frame) if on_frame is not None else None)
        return frame

    def run_for(self, seconds: float, on_frame: Callable | None = None):
        """Ack frames until ``seconds`` of simulated time have passed from the current frame."""
        start = self.next_frame().time_boot_ms
        frame = None
        while True:
            frame = self.next_frame()
            if frame.time_boot_ms - start >= seconds * 1000.0:
                return frame
            self.ack(frame, on_frame(frame) if on_frame is not None else None)


def wait_until_climbing(plant, proc, height_m: float, timeout_s: float = 60.0) -> None:
    """Wait until the companion process ``proc`` has the plant in OFFBOARD above
    ``height_m`` (a flight well under way); fails if ``proc`` exits first."""
    from dmrac.protocols.px4 import FlightMode

    deadline = time.monotonic() + timeout_s
    while not (plant.mode == FlightMode.OFFBOARD and -plant.sim.state.position_ned_m[2] > height_m):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the flight never got under way"
        time.sleep(0.01)


#: wall-clock bounds of the link tests (real time: MAVSDK has no lockstep)
CONNECT_TIMEOUT_S = 10.0
EVENT_TIMEOUT_S = 5.0
#: PX4 (and the plant's PX4 personality) passes its arming checks ~5 s after boot
READY_TIMEOUT_S = 15.0
#: a setpoint stream before OFFBOARD is asked for (PX4 needs one fresh setpoint)
PRESTREAM_S = 1.5
#: what may still be on its way (sockets, MAVSDK's queue) when a stream is stopped
SETTLE_S = 0.3


class LinkDriver:
    """Drives a companion :class:`dmrac.companion.link.Link` by hand, in place of the session:
    polls it, answers each frame with ``setpoint(link, time_boot_ms)`` (by default an idle
    body-rate setpoint) while ``streaming``, sends the companion's heartbeat at 1 Hz, and
    keeps every event the link delivered."""

    IDLE_THRUST = 0.1  # below hover: an armed vehicle stays on the ground

    def __init__(self, link):
        self.link = link
        self.events: list = []
        self.streaming = False
        self.sent = 0  # setpoints handed to the link
        self._next_beat = 0.0
        self.setpoint = lambda link, ms: link.send_rates(ms, np.zeros(3), self.IDLE_THRUST)

    def start_px4(self) -> None:
        """Connect to a PX4, ask for the companion's streams and stream idle setpoints until
        its arming checks pass, as the session does before it arms."""
        from dmrac.companion.profiles import PX4
        from dmrac.companion.telemetry import SysStatus

        self.link.connect(CONNECT_TIMEOUT_S)
        self.link.configure(PX4, PX4.stream_rates(0.0), CONNECT_TIMEOUT_S)
        self.streaming = True
        ready = self.wait_event(SysStatus, READY_TIMEOUT_S, lambda e: e.prearm_ok)
        assert ready is not None, "the arming checks never passed"

    def pump(self, seconds: float) -> None:
        """Run for ``seconds`` of wall time."""
        self.wait_for(lambda: False, seconds)

    def wait_for(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Run until ``condition()`` holds (True) or ``timeout_s`` wall seconds pass (False)."""
        from dmrac.companion.telemetry import AttitudeSample

        deadline = time.monotonic() + timeout_s
        while not condition():
            now = time.monotonic()
            if now >= deadline:
                return False
            if now >= self._next_beat:
                self.link.heartbeat()
                self._next_beat = now + 1.0
            for event in self.link.poll(min(0.1, deadline - now)):
                self.events.append(event)
                if isinstance(event, AttitudeSample) and self.streaming:
                    self.setpoint(self.link, event.time_boot_ms)
                    self.sent += 1
        return True

    def round_trip(self, param: str, timeout_s: float) -> bool:
        """Read ``param`` through the link and wait for its PARAM_VALUE: then whatever the
        link sent before the request has reached the plant and been handled (one link, in
        order). A settle on events instead of on a wall-clock pause."""
        from dmrac.companion.telemetry import ParamValue

        self.link.request_param(param)
        return self.wait_event(ParamValue, timeout_s, lambda e: e.name == param) is not None

    def of_type(self, kind: type) -> list:
        return [e for e in self.events if isinstance(e, kind)]

    def wait_event(self, kind: type, timeout_s: float, where: Callable = lambda e: True):
        """The first event of ``kind`` (delivered from now on) for which ``where`` holds."""
        start = len(self.events)

        def found():
            return next((e for e in self.events[start:] if isinstance(e, kind) and where(e)), None)

        self.wait_for(lambda: found() is not None, timeout_s)
        return found()


class TcpWire:
    """A TCP client of two servers that joins them: it connects to ``server_port`` (an
    autopilot's TCP server) and to ``listener_port`` (a companion listening, ``tcpin``,
    retrying until it listens) and copies bytes both ways, as ArduPilot SITL's
    ``--serial0 tcpclient:HOST:PORT`` reaches a listening companion. Closes with either end;
    use as a context manager."""

    RETRY_S = 0.1
    CONNECT_TIMEOUT_S = 10.0

    def __init__(self, server_port: int, listener_port: int):
        self._ports = (server_port, listener_port)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tcp-wire", daemon=True)
        self._thread.start()

    def _connect(self, port: int):
        import socket

        deadline = time.monotonic() + self.CONNECT_TIMEOUT_S
        while not self._stop.is_set() and time.monotonic() < deadline:
            try:
                return socket.create_connection((LOOPBACK, port), timeout=1.0)
            except OSError:
                time.sleep(self.RETRY_S)
        return None

    def _run(self) -> None:
        ends = [self._connect(port) for port in self._ports]
        if None in ends:
            for end in ends:
                if end is not None:
                    end.close()
            return
        relay(*ends, self._stop)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def __enter__(self) -> TcpWire:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PtyLine:
    """A serial line between two real pseudo-terminals, as ``socat pty,raw pty,raw`` makes
    one: ``a`` and ``b`` are tty paths (``/dev/pts/N``) in raw mode, and a thread copies
    what is written to one into the other. Pseudo-terminals take any baud rate and ignore
    it (bytes pass at memory speed); the plant's serial link emulates the line's budget.

    The line holds every tty open, so either end may open and close its path at any time;
    bytes that the other end cannot take now (its tty's buffer full) are lost and counted
    in ``lost``, as on a real line. Use as a context manager."""

    READ_BYTES = 4096

    def __init__(self) -> None:
        self._fds: list[int] = []
        masters = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line editing: bytes are bytes
            os.set_blocking(master, False)
            self._fds += [master, slave]
            masters.append((master, os.ttyname(slave)))
        (self._ma, self.a), (self._mb, self.b) = masters
        self.lost = 0
        self.carried = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pty-line", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        other = {self._ma: self._mb, self._mb: self._ma}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(other), [], [], 0.1)
            for fd in ready:
                try:
                    data = os.read(fd, self.READ_BYTES)
                except OSError:  # EIO while nothing holds the tty open: nothing to carry
                    continue
                try:
                    written = os.write(other[fd], data)
                except BlockingIOError:
                    written = 0
                self.carried += written
                self.lost += len(data) - written

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for fd in self._fds:
            os.close(fd)

    def __enter__(self) -> PtyLine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


class MavProxy:
    """A MAVProxy subprocess (the venv's ``mavproxy.py``) whose stdout goes (unbuffered) to
    a file we can poll: its state and logs under ``tmp_path``, only the ``mode`` and
    ``cmdlong`` modules, ``--streamrate`` -1 (no ArduPilot stream requests) unless given; its
    master link sends to ``master_port`` and it forwards to ``out_port`` and ``more_outs``
    (udpout, 127.0.0.1)."""

    def __init__(
        self,
        tmp_path: Path,
        master_port: int,
        out_port: int | None,
        interactive: bool,
        streamrate: int = -1,
        more_outs: tuple[int, ...] = (),
    ):
        self.dir = tmp_path / "mavproxy"
        self.dir.mkdir()
        self.out_path = self.dir / "stdout.txt"
        args = [
            sys.executable,
            str(MAVPROXY),
            f"--master=udpout:127.0.0.1:{master_port}",
            f"--state-basedir={self.dir}",
            "--default-modules=mode,cmdlong",
            f"--streamrate={streamrate}",
            "--cmd=set flushlogs 1",  # so the tlog is complete when we read it
        ]
        for port in ((out_port,) if out_port is not None else ()) + more_outs:
            args.append(f"--out=udpout:127.0.0.1:{port}")
        if not interactive:
            args.append("--non-interactive")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        self._out = open(self.out_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.PIPE if interactive else subprocess.DEVNULL,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            cwd=self.dir,
            env=env,
            text=True,
        )

    def output(self) -> str:
        return self.out_path.read_text(errors="replace")

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def wait_for(self, text: str, timeout: float, after: int = 0) -> int:
        """Wait until ``text`` appears in stdout past offset ``after``; its end offset."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            out = self.output()
            i = out.find(text, after)
            if i >= 0:
                return i + len(text)
            assert self.proc.poll() is None, f"MAVProxy exited ({self.proc.returncode}):\n{out}"
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {text!r} in {timeout} s:\n{self.output()}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._out.close()

    def tlog_modes(self) -> list[str]:
        """Mode names of the vehicle's heartbeats in MAVProxy's telemetry log, in order."""
        from pymavlink import mavutil

        tlog = self.dir / "mav.tlog"
        assert tlog.exists(), f"no telemetry log in {self.dir}: {list(self.dir.iterdir())}"
        log = mavutil.mavlink_connection(str(tlog))
        modes = []
        while (hb := log.recv_match(type="HEARTBEAT")) is not None:
            if hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1:
                modes.append(mavutil.mode_string_v10(hb))
        log.close()
        return modes


def run_events(run_dir: Path) -> list[str]:
    """The texts of a run directory's events (events.json), in order."""
    return [e["event"] for e in json.loads((run_dir / "events.json").read_text())]


def companion_messages(tlog_path: Path, kind: str) -> list:
    """The companion's own messages of ``kind`` in a tlog, in order."""
    log = mavutil.mavlink_connection(str(tlog_path), dialect="common")
    out = []
    while (msg := log.recv_match(type=kind)) is not None:
        if msg.get_srcComponent() == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER:
            out.append(msg)
    return out


#: a report's user_properties key for a line of the run's summary: the value is (section,
#: line name, text, loud); tests/conftest.py prints them (also from xdist's workers)
SUMMARY_KEY = "dmrac-summary"


def summary_line(report, section: str, name: str, text: str, loud: bool = False) -> None:
    """Put ``text`` into the run's summary under ``section`` (one line per ``name``)."""
    report.user_properties.append((SUMMARY_KEY, (section, name, text, loud)))
