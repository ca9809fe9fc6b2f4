"""The plant: vehicle model + autopilot emulation + MAVLink links, run by a clock in a thread.

:class:`Engine` is one step and one read of the wire (what the clocks drive);
:class:`Plant` is the public handle: start / stop, the record, counters and state.

    cfg = load_scenario("calm")
    with Plant(cfg, links=["udpin://127.0.0.1:14580"], clock="lockstep", seed=0) as plant:
        ...                       # fly it over MAVLink
        plant.sim.state           # true state; plant.mode, plant.armed; plant.stats

``autopilot="px4"`` (default: the config's ``autopilot.type``) or ``"ardupilot"`` picks the
personality the plant plays (:mod:`dmrac.plant_sitl.personalities`).
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from dmrac.errors import UserError
from dmrac.plant_sitl import personalities
from dmrac.plant_sitl.autopilot import Personality
from dmrac.plant_sitl.battery import Battery, hover_rotor_speed
from dmrac.plant_sitl.clock import run_lockstep, run_realtime
from dmrac.plant_sitl.commands import Commands, for_us
from dmrac.plant_sitl.config import MAX_OUTAGE_S, PlantConfig
from dmrac.plant_sitl.endpoint import Endpoints, Peer
from dmrac.plant_sitl.parameters import ParamTable
from dmrac.plant_sitl.recorder import Recorder
from dmrac.plant_sitl.telemetry import Telemetry
from dmrac.protocols import lockstep
from dmrac.protocols.geo import Home
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.signing import Signing, load_key

#: PX4 SITL's links: the offboard API port and the ground-station port
DEFAULT_LINKS = ("udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550")
Clock = Literal["realtime", "lockstep"]
READ_BUDGET = 256  # datagrams per link per read: bounds the time a flood can take
PeerKey = tuple[int, tuple[str, int]]  # (link index, address): one peer of one link
_SENSOR_STREAM = 1  # SeedSequence key separating sensor noise from the physics' generators
_ORIGIN_STREAM = 2  # ... and the estimator's local-frame offset
STATUSTEXT_CHUNK = 50  # characters per STATUSTEXT; longer texts go out in chunks


_TIME_TOL_S = 1e-9  # instants of simulated time within this are the same instant
#: the longest link cut: the lockstep clock steps through a cut without waiting for acks
MAX_LINK_CUT_S = MAX_OUTAGE_S


class RunControl:
    """What a test harness (``dmrac.testing``) may do to a running plant from its own thread.

    ``lock`` is held by the plant thread while it steps or handles a message: hold it to read
    or change the plant between two of its actions. ``step_hooks`` are called in the plant
    thread after every physics step, with the lock held. ``cut_link`` schedules a link loss
    in simulated time (the engine cuts and restores every link at the step it starts / ends).
    """

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.step_hooks: list[Callable[[], None]] = []
        self.cuts: list[tuple[float, float]] = []  # [from_s, until_s) windows, pending or on

    def cut_link(self, from_s: float, until_s: float) -> None:
        with self.lock:
            self.cuts.append((from_s, until_s))

    def link_cut(self, time_s: float) -> bool:
        """Is the link cut at ``time_s``? (Forgets the windows that are over.)"""
        if not self.cuts:
            return False
        t = time_s + _TIME_TOL_S  # simulated time is a float sum of steps: 0.99999... is 1
        self.cuts = [(a, b) for a, b in self.cuts if t < b]
        return any(a <= t for a, _ in self.cuts)


class Engine:
    """One physics step with its autopilot cycle, record and telemetry; one read of the wire."""

    def __init__(
        self,
        config: PlantConfig,
        sim,
        sensors,
        out: Endpoints,
        recorder,
        stats,
        lockstep: bool,
        control: RunControl | None = None,
        autopilot: str = "px4",
        local_offset_ned: np.ndarray | None = None,
    ):
        from dmrac.constants import GRAVITY_M_S2

        cmd = mavlink2
        self.control = control if control is not None else RunControl()
        self.sim = sim
        self.dt_s = sim.physics_dt_s
        self._out = out
        self._recorder = recorder
        self._stats = stats
        self._arrived: deque[tuple[Peer, list]] = deque()  # datagrams read, not yet passed on
        self._impair = out.impairment  # the link impairment stage, or None
        self._acker: PeerKey | None = None  # the lockstep client: whose ack came last
        self._acked_ms = -1  # the newest frame acked
        self._newest_frame: dict[PeerKey, int] = {}  # per peer, the newest frame delivered
        self._errors_reported: set[str] = set()
        self._link_cut = False
        self._statustext_id = 0
        home = config.home
        self.origin = Home(home.lat_deg, home.lon_deg, home.alt_m)
        vehicle = config.model.vehicle
        battery = Battery(
            hover_rotor_speed(vehicle.mass_kg, vehicle.motor_constant_n_per_rad2_s2, GRAVITY_M_S2)
        )
        offset = np.zeros(3) if local_offset_ned is None else local_offset_ned
        self.autopilot: Personality
        self.autopilot, profile = personalities.make(
            autopilot, sim, config, self.origin, battery, stats, self.notify, offset, out.links
        )
        self.params: ParamTable = self.autopilot.params
        self.telemetry = Telemetry(
            sim,
            sensors,
            self.autopilot,
            out,
            self.origin,
            lockstep_frames=lockstep,
            profile=profile,
        )
        self.autopilot.services = self.telemetry
        tm = self.telemetry
        handlers = {
            cmd.MAV_CMD_REQUEST_MESSAGE: tm.cmd_request_message,
            cmd.MAV_CMD_SET_MESSAGE_INTERVAL: tm.cmd_set_message_interval,
            cmd.MAV_CMD_GET_MESSAGE_INTERVAL: tm.cmd_get_message_interval,
            cmd.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: tm.cmd_autopilot_capabilities,
            **self.autopilot.commands(),
        }
        self._commands = Commands(handlers, out, stats, self.autopilot.check_command_int)
        self._dispatch = {
            "COMMAND_LONG": self._commands.handle,
            "COMMAND_INT": self._commands.handle,
            "PARAM_REQUEST_LIST": self._param,
            "PARAM_REQUEST_READ": self._param,
            "PARAM_SET": self._param,
            "TIMESYNC": self.telemetry.on_timesync,
            "MISSION_REQUEST_LIST": self._mission_request_list,
            "SET_MODE": self._set_mode_message,
            "PING": self._ping,
            "HEARTBEAT": lambda msg, peer: None,  # peers are remembered by the endpoint
        }
        for kind in self.autopilot.handles():
            self._dispatch[kind] = self.autopilot.on_message
        for kind in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
            self._dispatch[kind] = self._setpoint

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def notify(self, text: str, severity: int) -> None:
        """A STATUSTEXT (PX4's mavlink_log, ArduPilot's send_text), e.g. why a command was
        denied: to the peers the personality sends it to, in 50-character chunks."""
        data = text.encode()
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i : i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        for seq, chunk in enumerate(chunks or [b""]):
            msg = self._out.mav.statustext_encode(severity, chunk, self._statustext_id, seq)
            if self.autopilot.statustext_needs_gcs:
                self._out.send_where(msg, self.autopilot.wants_statustext)
            else:
                self._out.send(msg)

    def count(self, name: str) -> None:
        self._stats[name] += 1

    def step(self) -> int | None:
        control = self.control
        with control.lock:
            self.autopilot.update()
            crashes = self.sim.crashes
            self.sim.step()
            if self.sim.crashes != crashes:
                self._stats["vehicle_crashes"] += 1
                self.notify(
                    f"vehicle crashed at t={self.sim.time_s:.2f} s: state left the envelope",
                    mavlink2.MAV_SEVERITY_CRITICAL,
                )
            self._recorder.append_truth(self.sim.truth_row())
            for hook in control.step_hooks:
                hook()
            if control.cuts or self._link_cut:
                self.update_link_cut()
            self.telemetry.emit_due(round(self.sim.time_s * 1e6))
            if self._impair is not None:
                self._deliver_due()
        return self._fresh_frame()

    def _fresh_frame(self) -> int | None:
        """The frame to wait for an ack of: the newest one put on the wire to the lockstep
        client during this step, unless that client has had it or a newer one (a duplicate,
        or one overtaken: the client drops it) or it is acked already (frame 0, repeated
        before the first ack). Before the first ack, any peer's. A frame lost in a cut or by
        the impairment is no frame: the lockstep clock steps on."""
        wait = None
        for peer, frame_ms in self._out.take_frames():
            if frame_ms <= max(self._newest_frame.get(peer, -1), self._acked_ms):
                continue
            self._newest_frame[peer] = frame_ms
            if self._acker is None or peer == self._acker:
                wait = frame_ms if wait is None else max(wait, frame_ms)
        return wait

    def update_link_cut(self) -> bool:
        """Cut or restore the links as the run control has it for now; True while cut."""
        cut = self.control.link_cut(self.sim.time_s)
        if cut != self._link_cut:
            self._link_cut = cut
            self._out.set_cut(cut)
        return cut

    def start(self) -> None:
        """Record the initial state and send what is due at time 0 (frame 0 among it)."""
        self._recorder.append_truth(self.sim.truth_row())
        self.telemetry.emit_due(0)

    def resend_frame(self) -> None:
        self.telemetry.resend_frame()
        if self._impair is not None:  # simulated time stands at 0: no delay can pass
            for peer, messages in self._impair.release_all():
                self._deliver(peer, messages)

    def receive(self, timeout_s: float, ack_ms: int | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            if ack_ms is not None and self._link_cut:
                return True  # no ack comes through a cut link: step on
            if self._drain(ack_ms):
                return True
            remaining = deadline - time.monotonic()
            if remaining > 0.0:
                self._out.wait(remaining)
            if not self._read():
                if time.monotonic() >= deadline:
                    return False
            elif ack_ms is None:
                self._drain(None)
                return False

    def _read(self) -> bool:
        got = False
        for peer, messages in self._out.receive(READ_BUDGET):
            if messages:
                self._arrived.append((peer, messages))
                got = True
        return got

    def _drain(self, ack_ms: int | None) -> bool:
        """Pass on what arrived, one datagram at a time; with ``ack_ms``, stop right after
        the datagram acking it. The ack counts on arrival, whatever the impairment stage
        then does with the datagram (lockstep's clock is not the link's traffic)."""
        while self._arrived:
            peer, messages = self._arrived.popleft()
            acked = ack_ms is not None and any(lockstep.ack_time_ms(m) == ack_ms for m in messages)
            if self._impair is None:
                self._deliver(peer, messages)
            else:
                self._impair.receive((peer.link.index, peer.address), (peer, messages))
                self._deliver_due()
            if acked:
                self._acker = (peer.link.index, peer.address)
                self._acked_ms = max(self._acked_ms, ack_ms)
                return True
        return False

    def _deliver_due(self) -> None:
        """Handle the datagrams the impairment stage delivers now (and put its due ones on
        the wire); one delayed into a link cut is lost in it."""
        for peer, messages in self._impair.delivered():
            if self._link_cut:
                self._stats["link_cut_rx_dropped"] += 1
            else:
                self._deliver(peer, messages)

    def _deliver(self, peer: Peer, messages: list) -> None:
        for msg in messages:
            with self.control.lock:
                self._handle(msg, peer)

    def _handle(self, msg, peer: Peer) -> None:
        kind = msg.get_type()
        self._stats["rx_messages"] += 1
        handler = self._dispatch.get(kind)
        if handler is None:
            self._stats["unhandled_messages"] += 1
            return
        try:
            handler(msg, peer)
        except Exception:  # noqa: BLE001 - no message may stop the plant; report it once
            self._stats["handler_errors"] += 1
            if kind not in self._errors_reported:
                self._errors_reported.add(kind)
                print(f"dmrac sitl: error handling {kind}:", file=sys.stderr)
                traceback.print_exc()

    def _setpoint(self, msg, peer: Peer) -> None:
        if for_us(msg):
            self.autopilot.on_message(msg, peer)
        else:
            self._stats["setpoints_not_for_us"] += 1

    def _set_mode_message(self, msg, peer: Peer) -> None:
        for result in self.autopilot.on_set_mode(msg):
            ack = self._out.mav.command_ack_encode(
                mavlink2.MAV_CMD_DO_SET_MODE,
                result,
                0,
                0,
                msg.get_srcSystem(),
                msg.get_srcComponent(),
            )
            self._out.send(ack, peer)

    def _param(self, msg, peer: Peer) -> None:
        if for_us(msg):
            self.params.handle(msg, peer, self._out)

    def _ping(self, msg, peer: Peer) -> None:
        """Answer a PING request (target 0/0) as PX4 does; replies to others are ignored."""
        if msg.target_system == 0 and msg.target_component == 0:
            pong = self._out.mav.ping_encode(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._out.send(pong, peer)

    def _mission_request_list(self, msg, peer: Peer) -> None:
        """No mission, fence or rally points are stored: answer with a count of 0."""
        if for_us(msg):
            count = self._out.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )
            self._out.send(count, peer)


class Plant:
    """The SITL plant running in a background thread; see the module docstring."""

    def __init__(
        self,
        config: PlantConfig,
        links: Sequence[str] = DEFAULT_LINKS,
        clock: Clock = "realtime",
        speed: float = 1.0,
        seed: int = 0,
        run_dir: Path | None = None,
        autopilot: str | None = None,
    ):
        from dmrac.plant_sitl.model import Sensors, Simulator

        autopilot = config.autopilot.type if autopilot is None else autopilot
        if autopilot not in personalities.NAMES:
            raise UserError(
                f"autopilot {autopilot!r}: expected one of {', '.join(personalities.NAMES)}"
            )
        if clock not in ("realtime", "lockstep"):
            raise UserError(f"clock {clock!r}: expected 'realtime' or 'lockstep'")
        if not (speed > 0.0):
            raise UserError(f"speed {speed!r}: expected a positive factor (inf: flat out)")
        if clock == "lockstep" and autopilot == "px4" and config.telemetry.attitude_quaternion <= 0:
            raise UserError("telemetry.attitude_quaternion: lockstep needs the frame stream on")
        if not links:
            raise UserError("no links: give at least one udpin://, udpout:// or serial:// URL")
        self.config = config
        self.autopilot = autopilot
        self.links = list(links)
        self.clock = clock
        self.speed = float(speed)
        self.seed = int(seed)
        self.run_dir = None if run_dir is None else Path(run_dir)
        self._stats: Counter = Counter()
        self.sim = Simulator(config.model, self.seed)
        sensor_seed = int(np.random.SeedSequence((self.seed, _SENSOR_STREAM)).generate_state(1)[0])
        self._sensors = Sensors(config.model.noise, sensor_seed, config.home.alt_m)
        offset_rng = np.random.default_rng(np.random.SeedSequence((self.seed, _ORIGIN_STREAM)))
        z_max = config.autopilot.local_z_offset_max_m
        if not personalities.CLASSES[autopilot].local_origin_offset:
            z_max = 0.0  # ArduPilot sets its EKF origin where the vehicle stands
        #: the estimator's local frame at rest: LOCAL_POSITION_NED.z = true z + this
        self.local_z_offset_m = float(offset_rng.uniform(-z_max, z_max)) if z_max > 0 else 0.0
        self._engine: Engine | None = None
        self._out: Endpoints | None = None
        self._recorder: Recorder | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.control = RunControl()
        self._wall_started = 0.0
        self._wall_stopped: float | None = None
        self.error: BaseException | None = None

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> Plant:
        """Bind the links and start the clock thread; returns once the sockets are bound."""
        from dmrac.plant_sitl.model import TRUTH_COLUMNS

        if self._thread is not None:
            raise RuntimeError("plant already started")
        self._out = Endpoints(  # binds and opens: a UserError stops us here
            self.links,
            self._stats,
            signing=self._signing(),
            clock=lambda: self.sim.time_s,
            realtime=self.clock == "realtime",
        )
        impairment = self.config.impairment
        if impairment.active:
            self._out.impair(impairment, self.seed, lambda: self.sim.time_s)
        if impairment.outage_s > 0.0:
            self.cut_link(impairment.outage_s, at_s=impairment.outage_start_s)
        record = self.config.record
        self._recorder = Recorder(
            self.run_dir,
            TRUTH_COLUMNS,
            self.config.to_dict(),
            {
                "seed": self.seed,
                "clock": self.clock,
                "speed": self.speed,
                "links": self.links,
                "autopilot": self.autopilot,
                "local_z_offset_m": self.local_z_offset_m,
                "signing": bool(self.config.link.signing_key),
            },
            truth=record.truth,
            tlog=record.tlog,
        )
        self._out.on_packet = self._recorder.tlog
        self._engine = Engine(
            self.config,
            self.sim,
            self._sensors,
            self._out,
            self._recorder,
            self._stats,
            lockstep=self.clock == "lockstep",
            control=self.control,
            autopilot=self.autopilot,
            local_offset_ned=np.array([0.0, 0.0, self.local_z_offset_m]),
        )
        self._wall_started = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="dmrac-plant", daemon=True)
        self._thread.start()
        return self

    def _signing(self) -> Signing | None:
        """The signing state for ``link.signing_key`` (its file checked here), or None."""
        path = self.config.link.signing_key
        return Signing(load_key(path)) if path else None

    def _run(self) -> None:
        try:
            self._engine.start()
            if self.clock == "lockstep":
                run_lockstep(self._engine, self.config.lockstep.ack_timeout_s, self._stop)
            else:
                run_realtime(self._engine, self.speed, self._stop)
        except BaseException as exc:  # noqa: BLE001 - kept for the owner, who re-raises it
            self.error = exc
            traceback.print_exc()

    def stop(self) -> None:
        """Stop the clock (within a second), close the links and flush the record."""
        if self._thread is None or self._out is None:
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._wall_stopped = time.monotonic()
        self._out.close()
        self._recorder.close(self.stats)
        self._out = None

    def __enter__(self) -> Plant:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- what tests and the demo read ------------------------------------------------------

    @property
    def stats(self) -> dict[str, float]:
        """Counters (rejected setpoints by reason, bad packets, ack timeouts, ...) and timing."""
        out: dict[str, float] = dict(self._stats)
        end = self._wall_stopped if self._wall_stopped is not None else time.monotonic()
        wall = end - self._wall_started if self._thread is not None else 0.0
        out["sim_time_s"] = self.sim.time_s
        out["wall_time_s"] = wall
        out["real_time_factor"] = self.sim.time_s / wall if wall > 0 else math.nan
        return out

    def truth(self, local_frame: bool = False) -> np.ndarray:
        """Truth rows so far (columns TRUTH_COLUMNS), one per physics step. With
        ``local_frame`` the positions are in the autopilot's local frame (what
        LOCAL_POSITION_NED reports, without its noise: true position + the frame's offset),
        the frame a client's setpoints and references are in."""
        if self._recorder is None:
            return np.empty((0, 0))
        rows = self._recorder.truth()
        if local_frame and rows.size:
            from dmrac.plant_sitl.model import TRUTH_COLUMNS

            rows = rows.copy()
            for i, axis in enumerate(("x_m", "y_m", "z_m")):
                rows[:, TRUTH_COLUMNS.index(axis)] += self.local_offset_ned_m[i]
        return rows

    @property
    def local_offset_ned_m(self) -> np.ndarray:
        """The autopilot's local frame minus the true frame [m] (PX4: z at rest is not 0)."""
        return np.array([0.0, 0.0, self.local_z_offset_m])

    @property
    def mode(self):
        """The personality's mode now (px4.FlightMode or ardupilot.CopterMode); None before
        start."""
        return self._engine.autopilot.mode if self._engine else None

    @property
    def mode_name(self) -> str:
        return self._engine.autopilot.mode_name if self._engine else ""

    @property
    def armed(self) -> bool:
        return self.sim.armed

    @property
    def params(self) -> ParamTable | None:
        return self._engine.params if self._engine else None

    def describe(self) -> list[str]:
        """One phrase per link: 'sending to udpout://...' / 'listening on udpin://...'."""
        if self._out is None:
            return [f"link {url}" for url in self.links]
        return [link.describe() for link in self._out.links]

    # -- run-time control (dmrac.testing's harness; callable from any thread) --------------

    def cut_link(self, seconds: float, at_s: float | None = None) -> tuple[float, float]:
        """Cut every link for ``seconds`` of simulated time from ``at_s`` (default: now).

        Nothing is sent and whatever arrives is dropped (counted as ``link_cut_tx_dropped``
        / ``link_cut_rx_dropped``); in lockstep the plant steps through the cut without
        waiting for acks (a frame sent just before the cut needs none). Returns the cut's
        (start, end) in simulated seconds.
        """
        if not (isinstance(seconds, int | float) and 0.0 < seconds <= MAX_LINK_CUT_S):
            raise UserError(
                f"link cut of {seconds!r} s: expected a duration in (0, {MAX_LINK_CUT_S:g}] s"
            )
        with self.control.lock:
            start = self.sim.time_s if at_s is None else float(at_s)
            if not math.isfinite(start):
                raise UserError(f"link cut at {at_s!r} s: expected a finite simulated time")
            self.control.cut_link(start, start + float(seconds))
            if self._engine is not None:
                self._engine.update_link_cut()  # a cut from now starts now, between two steps
        return start, start + float(seconds)
