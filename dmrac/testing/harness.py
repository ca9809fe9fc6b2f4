"""The SITL harness: the plant on free loopback ports, and what a test asks of it.

    with start_sitl(SitlOptions(scenario="calm", clock="lockstep")) as sitl:
        conn = mavutil.mavlink_connection(sitl.mavlink_url)
        sitl.ack_frames(conn)                      # lockstep: ack frames as conn reads them
        fly(conn)                                  # the code under test
        assert_landed_disarmed(sitl.truth())

The plant sends to ``client_url``'s port, where the client listens (as PX4 SITL sends to
14540), and listens on ``plant_port`` for clients that send first. The harness itself
talks to the plant over ``plant_port`` with a pymavlink connection of its own: at start it
waits for the plant's HEARTBEAT (so a started harness is an answering plant), and in
lockstep :meth:`Sitl.push` / :meth:`Sitl.wait_until` ack frames through it. Everything
else (truth, parameters, wind, link cuts) goes through the plant's run control
(:class:`dmrac.plant_sitl.plant.RunControl`), between two of its steps.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dmrac.configtools import number
from dmrac.errors import ConfigError, UserError
from dmrac.net import LOOPBACK, PortLease, free_udp_port, lease_udp_port
from dmrac.testing.frames import FrameAcker
from dmrac.testing.options import DEFAULT_AUTOPILOT, SitlOptions
from dmrac.testing.records import ModeChange, Truth, TruthLog

READY_TIMEOUT_S = 10.0  # wall: the plant answers within this after start, or start fails
READY_RETRY_S = 0.2  # wall: the heartbeat request is repeated this often until answered
STALL_S = 5.0  # wall: simulated time standing still this long means the plant is stuck
POLL_S = 0.005  # wall: how often a wait outside lockstep looks at the truth
BIND_ATTEMPTS = 16  # plant ports tried (a port picked free can be taken before the bind)
HARNESS_SYSID = 255  # the harness's own link: a ground-station system id ...
HARNESS_COMPID = 25  # ... with MAV_COMP_ID_USER1, so that it stands apart in a tlog


class SitlTimeout(AssertionError):
    """A wait whose condition did not hold within its simulated-time budget."""


class SitlStalled(RuntimeError):
    """Simulated time stopped: the plant thread failed, or lockstep frames stopped coming."""


def load_plant_config(options: SitlOptions):
    """The plant config ``options`` name: a committed scenario, or a file over ``default``."""
    from dmrac.plant_sitl import load_scenario

    path = options.scenario_file
    if path is None:
        return load_scenario(str(options.scenario), overrides=options.overrides)
    return load_scenario("default", overrides=options.overrides, config_file=path)


def plant_kwargs(options: SitlOptions) -> dict[str, Any]:
    """Keywords for :class:`Plant` beyond config and links: the clock, seed, personality.

    The personality is passed only when it is not the default, and only to a plant whose
    constructor takes ``autopilot`` (one that emulates only PX4 does not).
    """
    from dmrac.plant_sitl import Plant

    clock, speed = options.plant_clock
    kwargs: dict[str, Any] = {"clock": clock, "speed": speed, "seed": options.seed}
    if options.autopilot != DEFAULT_AUTOPILOT:
        if "autopilot" not in inspect.signature(Plant).parameters:
            raise ConfigError(
                f"config dmrac_sitl.autopilot: {options.autopilot!r} is not offered by this "
                f"version of the plant (it emulates {DEFAULT_AUTOPILOT!r} only)"
            )
        kwargs["autopilot"] = options.autopilot
    return kwargs


class Sitl:
    """A running plant and what a test does with it (see the module docstring).

    Use :func:`start_sitl` (or the ``dmrac_sitl`` pytest fixture) to get one.
    """

    def __init__(self, options: SitlOptions, run_dir: Path):
        self.options = options
        self.run_dir = run_dir
        self.plant = None
        self.plant_port = 0
        self._client_lease: PortLease | None = None
        self._conn = None  # the harness's own pymavlink link to plant_port
        self._acker: FrameAcker | None = None
        self._modes: list[ModeChange] = []
        self._closed = False
        self.start_wall_s = math.nan  # wall seconds from start to the plant's first answer

    # -- lifecycle -------------------------------------------------------------------------

    def _start(self) -> None:
        from dmrac.plant_sitl import Plant

        t0 = time.perf_counter()
        config = load_plant_config(self.options)
        kwargs = plant_kwargs(self.options)
        self._client_lease = lease_udp_port()
        client = f"udpout://{LOOPBACK}:{self._client_lease.port}"
        for attempt in range(BIND_ATTEMPTS):
            port = free_udp_port()
            links = [f"udpin://{LOOPBACK}:{port}", client]
            plant = Plant(config, links=links, run_dir=self.run_dir, **kwargs)
            self._modes = []  # the first step's hook records the state at start
            plant.control.step_hooks.append(lambda plant=plant: self._watch_mode(plant))
            try:
                plant.start()
            except UserError:  # the port was taken between the pick and the bind
                if attempt == BIND_ATTEMPTS - 1:
                    raise
                continue
            self.plant, self.plant_port = plant, port
            break
        self._connect()
        self.start_wall_s = time.perf_counter() - t0

    def _connect(self) -> None:
        """Open the harness's link and wait for the plant's HEARTBEAT on it."""
        from pymavlink import mavutil

        from dmrac.protocols.mavlink import mavlink2  # (imported with frames: MAVLINK20 is set)

        conn = mavutil.mavlink_connection(
            f"udpout:{LOOPBACK}:{self.plant_port}",
            source_system=HARNESS_SYSID,
            source_component=HARNESS_COMPID,
            dialect="common",
        )
        self._conn = conn
        self._acker = FrameAcker(conn, auto=False)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            self._check_alive()
            conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            conn.mav.command_long_send(
                1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink2.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
            if conn.recv_match(type="HEARTBEAT", blocking=True, timeout=READY_RETRY_S):
                return
        raise SitlStalled(f"the plant sent no HEARTBEAT within {READY_TIMEOUT_S:g} s of start")

    def close(self, keep: bool = False) -> Path | None:
        """Stop the plant; remove the run directory unless ``keep``, ``keep_run_dir`` or a
        plant error says otherwise. Returns the kept directory (or None)."""
        if self._closed:
            return self.run_dir if self.run_dir.exists() else None
        self._closed = True
        if self.plant is not None:
            self.plant.stop()
        if self._conn is not None:
            self._conn.close()
        if self._client_lease is not None:
            self._client_lease.release()
        if keep or self.options.keep_run_dir or self.error is not None:
            return self.run_dir
        shutil.rmtree(self.run_dir, ignore_errors=True)
        return None

    def __enter__(self) -> Sitl:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        kept = self.close(keep=exc_type is not None)
        if exc_type is not None and kept is not None and exc is not None:
            exc.add_note(f"dmrac_sitl run directory: {kept}")

    @property
    def error(self) -> BaseException | None:
        """What stopped the plant thread, if anything did."""
        return None if self.plant is None else self.plant.error

    def _check_alive(self) -> None:
        if self.plant is not None and self.error is not None:
            raise SitlStalled(f"the plant thread failed: {self.error!r}") from self.error
        if self.plant is not None and not self.plant.running and not self._closed:
            raise SitlStalled("the plant thread is not running")

    # -- where clients connect ---------------------------------------------------------------

    @property
    def client_port(self) -> int:
        """The port the plant sends to: the client listens on it."""
        return self._client_lease.port

    @property
    def client_url(self) -> str:
        """Where a MAVSDK client connects (MAVSDK's spelling): ``udpin://127.0.0.1:PORT``."""
        return f"udpin://{LOOPBACK}:{self.client_port}"

    @property
    def mavlink_url(self) -> str:
        """The same for ``pymavlink.mavutil.mavlink_connection``: ``udpin:127.0.0.1:PORT``."""
        return f"udpin:{LOOPBACK}:{self.client_port}"

    def ack_frames(self, conn) -> FrameAcker:
        """Ack lockstep frames as pymavlink connection ``conn`` reads them (lockstep only:
        in the other clocks the returned acker records frames and sends nothing)."""
        return FrameAcker(conn, auto=self.options.clock == "lockstep")

    # -- truth and records -------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated seconds since start."""
        return self.plant.sim.time_s

    def _watch_mode(self, plant) -> None:
        """Step hook (plant thread, lock held): log every change of mode or arming."""
        mode, armed = _mode_of(plant)
        if not self._modes:
            self._modes.append(ModeChange(0.0, mode, armed))
            return
        last = self._modes[-1]
        if last.mode != mode or last.armed != armed:
            self._modes.append(ModeChange(plant.sim.time_s, mode, armed))

    def truth(self) -> Truth:
        """The true state now (taken between two plant steps)."""
        with self.plant.control.lock:
            state = self.plant.sim.state
            mode, armed = _mode_of(self.plant)
        return Truth(
            time_s=state.time_s,
            position_ned_m=np.asarray(state.position_ned_m) + self.plant.local_offset_ned_m,
            ground_down_m=float(self.plant.local_offset_ned_m[2]),
            velocity_ned_m_s=state.velocity_ned_m_s,
            q_wxyz=state.q_wxyz,
            euler_rad=state.euler_rad,
            omega_body_rad_s=state.omega_body_rad_s,
            wind_ned_m_s=state.wind_ned_m_s,
            armed=armed,
            landed=state.landed,
            mode=mode,
        )

    def truth_log(self) -> TruthLog:
        """The true state at every physics step so far."""
        from dmrac.plant_sitl.model import TRUTH_COLUMNS

        rows = self.plant.truth(local_frame=True)
        if rows.size == 0:
            rows = rows.reshape(0, len(TRUTH_COLUMNS))
        return TruthLog(rows, TRUTH_COLUMNS)

    def mode_log(self) -> list[ModeChange]:
        """Every change of mode or arming so far, the state at start first."""
        with self.plant.control.lock:
            return list(self._modes)

    @property
    def stats(self) -> dict[str, float]:
        """The plant's counters (rejected setpoints, ack timeouts, link-cut drops ...)."""
        return self.plant.stats

    # -- acting on the plant -----------------------------------------------------------------

    def param(self, name: str) -> float:
        """Parameter ``name`` (a PX4 name such as ``COM_OF_LOSS_T``, or a ``SIM_*`` knob)."""
        with self.plant.control.lock:
            try:
                return self.plant.params.get(name)
            except KeyError:
                raise self._unknown_param(name) from None

    def param_names(self) -> list[str]:
        return list(self.plant.params.names)

    def set_param(self, name: str, value: float) -> float:
        """Set parameter ``name`` as PARAM_SET would; returns the value now in force."""
        value = number(f"parameter {name}", value)
        with self.plant.control.lock:
            try:
                return self.plant.params.set(name, value)
            except KeyError:
                raise self._unknown_param(name) from None

    def _unknown_param(self, name: str) -> ConfigError:
        return ConfigError(
            f"parameter {name!r}: unknown ({len(self.plant.params.names)} known: "
            "see Sitl.param_names())"
        )

    def set_wind(
        self,
        speed_m_s: float,
        direction_from_deg: float | None = None,
        *,
        turbulence: float | None = None,
        gust_amplitude_m_s: float | None = None,
    ) -> dict[str, float]:
        """Change the wind from the next step on: mean speed at the reference height, the
        direction it blows from (meteorological, degrees from north), optionally the Dryden
        turbulence level and the gust amplitude. Returns the SIM_* values now in force."""
        wanted = {"SIM_WIND_SPD": speed_m_s}
        if direction_from_deg is not None:
            wanted["SIM_WIND_DIR"] = direction_from_deg
        if turbulence is not None:
            wanted["SIM_WIND_TURB"] = turbulence
        if gust_amplitude_m_s is not None:
            wanted["SIM_GUST_AMP"] = gust_amplitude_m_s
        checked = {name: number(f"set_wind {name}", v) for name, v in wanted.items()}
        with self.plant.control.lock:  # all of it between the same two steps
            return {name: self.plant.params.set(name, v) for name, v in checked.items()}

    def fail_link(self, seconds: float, at_s: float | None = None) -> tuple[float, float]:
        """Cut the link for ``seconds`` of simulated time from now (or from ``at_s``):
        nothing reaches the client and nothing it sends arrives. Returns (start, end) s."""
        return self.plant.cut_link(seconds, at_s=at_s)

    # -- simulated time ----------------------------------------------------------------------

    def push(self, seconds: float) -> Truth:
        """Let ``seconds`` of simulated time pass (in lockstep: ack the frames meanwhile)."""
        seconds = number("push seconds", seconds, nonneg=True)
        target_s = self.time_s + seconds
        half_step_s = 0.5 * self.plant.sim.physics_dt_s
        truth, _ = self._run(lambda t: t.time_s >= target_s - half_step_s, math.inf, None)
        return truth

    def wait_until(
        self,
        predicate: Callable[[Truth], bool],
        timeout_s: float,
        *,
        what: str | None = None,
        ack_frames: bool | None = None,
    ) -> Truth:
        """The first truth for which ``predicate(truth)`` holds, within ``timeout_s`` of
        simulated time; else :class:`SitlTimeout` (an AssertionError) with the last truth.

        In lockstep the harness acks the frames meanwhile, unless ``ack_frames=False``: then
        a client of the test's (e.g. in another thread) must. The predicate is evaluated
        at every frame in lockstep, every few milliseconds (wall) otherwise.
        """
        timeout_s = number("wait_until timeout_s", timeout_s, positive=True)
        end_s = self.time_s + timeout_s
        truth, held = self._run(predicate, end_s, ack_frames)
        if not held:
            name = what or getattr(predicate, "__name__", repr(predicate))
            raise SitlTimeout(
                f"wait_until({name}): not within {timeout_s:g} s of simulated time; "
                f"last truth: {truth.describe()}"
            )
        return truth

    async def push_async(self, seconds: float) -> Truth:
        """:meth:`push` for an async test: the event loop runs on meanwhile."""
        return await asyncio.to_thread(self.push, seconds)

    async def wait_until_async(
        self,
        predicate: Callable[[Truth], bool],
        timeout_s: float,
        *,
        what: str | None = None,
        ack_frames: bool | None = None,
    ) -> Truth:
        """:meth:`wait_until` for an async test: the event loop runs on meanwhile."""
        return await asyncio.to_thread(
            self.wait_until, predicate, timeout_s, what=what, ack_frames=ack_frames
        )

    def _run(
        self, predicate: Callable[[Truth], bool], end_s: float, ack_frames: bool | None
    ) -> tuple[Truth, bool]:
        """Until ``predicate`` holds (True) or simulated time reaches ``end_s`` (False).

        Driving lockstep, the truth is read at each new frame, while the plant waits for
        its ack: a frame where the predicate holds stays unacked (the test goes on from
        that instant), and the frame the predicate first holds at is the same every run.
        """
        lockstep = self.options.clock == "lockstep"
        drive = lockstep and ack_frames is not False
        last_s, progress_wall = -math.inf, time.monotonic()
        while True:
            self._check_alive()
            truth = self.truth()
            if predicate(truth):
                return truth, True
            if truth.time_s >= end_s:
                return truth, False
            if drive:
                self._acker.ack_latest()
                self._await_frame()
                continue
            now = time.monotonic()
            if truth.time_s > last_s:
                last_s, progress_wall = truth.time_s, now
            elif now - progress_wall > STALL_S:
                hint = " (lockstep: is a client acking the frames?)" if lockstep else ""
                raise SitlStalled(
                    f"simulated time stood still at {truth.time_s:.3f} s for {STALL_S:g} s{hint}"
                )
            time.sleep(POLL_S)

    def _await_frame(self) -> None:
        """Read what the plant sent the harness until a frame not acked yet is among it."""
        conn, acker = self._conn, self._acker
        deadline = time.monotonic() + STALL_S
        while True:
            while conn.recv_msg() is not None:
                pass
            if acker.frame_ms is not None and acker.frame_ms > acker.acked_ms:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise SitlStalled(f"lockstep: no new frame from the plant for {STALL_S:g} s")
            self._check_alive()
            conn.select(min(remaining, READY_RETRY_S))


def _mode_of(plant) -> tuple[str, bool]:
    """The autopilot's mode name and arming state."""
    return plant.mode_name, bool(plant.armed)


def start_sitl(options: SitlOptions | None = None, run_dir: Path | None = None) -> Sitl:
    """Start a plant with ``options``, recording into ``run_dir`` (a directory for this run
    alone; default: a new temporary one), which :meth:`Sitl.close` removes unless kept.
    Use it as a context manager, or call ``close()``."""
    options = options or SitlOptions()
    if run_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix="dmrac-sitl-"))
    sitl = Sitl(options, Path(run_dir))
    try:
        sitl._start()
    except BaseException as exc:
        started = sitl.plant is not None  # a plant ran: its record may say why it failed
        kept = sitl.close(keep=started)
        if kept is not None:
            exc.add_note(f"dmrac_sitl run directory: {kept}")
        raise
    return sitl
