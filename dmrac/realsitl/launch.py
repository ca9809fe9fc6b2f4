"""Start a real autopilot SITL inside a private network namespace, bridged to free ports on
the host's loopback.

    with start_px4(run_dir, companion_port=P) as ap:   # PX4 SIH quadrotor (airframe 10040)
        fly(f"udpin://127.0.0.1:{P}")                   # PX4's offboard-API link sends to P
    with start_ardupilot(run_dir, companion_port=P) as ap:  # ArduCopter, its quad model
        ...

Each autopilot sees what it would on its own machine: PX4 sends its offboard-API link to
127.0.0.1:14540+i, its ground-station link to :14550 and SIH's ground truth
(HIL_STATE_QUATERNION) to :19410+i; ArduCopter's SERIAL0 and SERIAL1 are UDP clients of
:14550 and :14560. The bridge (:mod:`.netns`) carries each of those to a host port the
caller chose (0: none), so a client listens there as it would listen for the real thing.
ArduCopter's SERIAL2 keeps SITL's default, a TCP server (on 5763), forwarded to a free host
port: ``ap.url("tcp")`` is the ``tcpout://`` URL a client connects with, as to SITL's
SERIAL0 on its own machine.
Parameters are given at boot (PX4: ``PX4_PARAM_*``; ArduPilot: an extra defaults file), on
top of fresh defaults: the working folder is new each time.
"""

from __future__ import annotations

import fcntl
import math
import os
import signal
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from dmrac.realsitl.builds import ArduPilotBuild, BuildError, Px4Build, find_ardupilot, find_px4
from dmrac.realsitl.netns import Bridge, Namespace, Route, TcpForward

#: PX4 SITL's fixed ports inside its machine (ROMFS init.d-posix/px4-rc.mavlink)
PX4_OFFBOARD_REMOTE = 14540  # + instance, for instances 0..9
PX4_OFFBOARD_REMOTE_MANY = 14549  # instances above 9 share it
PX4_GCS_REMOTE = 14550
PX4_SIH_TRUTH_REMOTE = 19410  # + instance
PX4_SIH_AIRFRAME = 10040  # sihsim_quadx
PX4_MAX_INSTANCES = 32
PX4_LOCK_PREFIX = "/tmp/px4_lock-"  # + instance: PX4's own, fixed path
INSTANCE_CLAIM_PREFIX = "/tmp/dmrac-px4-instance-"  # + instance + ".lock": this project's
#: ArduPilot SITL: where its two UDP-client serial ports send
ARDUPILOT_SERIAL0_PORT = 14550
ARDUPILOT_SERIAL1_PORT = 14560
#: ...and the TCP server its SERIAL2 is by default (SITL's "tcp:3": base port 5760 + 3)
ARDUPILOT_SERIAL2_TCP_PORT = 5763
#: PX4 SITL's default home (also ArduPilot's CMAC-less autotest default here): Zurich
DEFAULT_HOME = (47.397742, 8.545594, 488.0, 0.0)
STOP_TIMEOUT_S = 10.0


@dataclass
class RunningAutopilot:
    """A started SITL: its process, namespace, bridge and the host ports it reaches."""

    family: str  # "px4" | "ardupilot"
    process: subprocess.Popen
    namespace: Namespace
    bridge: Bridge
    run_dir: Path
    log_path: Path
    ports: dict[str, int] = field(default_factory=dict)  # route name -> host target port
    _log: object = None
    _claim_fd: int | None = None  # PX4: this launcher's claim on the instance number
    forwards: dict[str, TcpForward] = field(default_factory=dict)  # route name -> TCP server

    def url(self, route: str = "companion") -> str:
        """The URL a client uses to reach ``route``: it listens where the bridge sends, or
        connects to a TCP forward."""
        if route in self.forwards:
            return f"tcpout://127.0.0.1:{self.forwards[route].host_port}"
        return f"udpin://127.0.0.1:{self.ports[route]}"

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.bridge.close()
        for forward in self.forwards.values():
            forward.close()
        self.namespace.close()
        if self._log is not None:
            self._log.close()
        if self._claim_fd is not None:
            os.close(self._claim_fd)
            self._claim_fd = None

    def __enter__(self) -> RunningAutopilot:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _routes(pairs: list[tuple[str, int, int]]) -> tuple[list[Route], dict[str, int]]:
    routes, ports = [], {}
    for name, inner, host in pairs:
        if host:
            routes.append(Route(inner, host))
            ports[name] = host
    return routes, ports


def _px4_server_running(instance: int) -> bool:
    """PX4's own test of a running server: a POSIX (fcntl) write lock on /tmp/px4_lock-N,
    which its server takes and keeps (platforms/posix main.cpp). A BSD flock does not see
    it: the two kinds of lock are independent on Linux."""
    try:
        fd = os.open(f"{PX4_LOCK_PREFIX}{instance}", os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _px4_instance() -> tuple[int, int]:
    """A PX4 instance number that no PX4 server runs and no other launcher of this project
    holds, and the descriptor of this launcher's claim on it (a flock on a file of its own,
    held for the instance's life: PX4's lock cannot be held for it, since PX4 must take
    that one itself)."""
    for instance in range(PX4_MAX_INSTANCES):
        fd = os.open(f"{INSTANCE_CLAIM_PREFIX}{instance}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        if _px4_server_running(instance):
            os.close(fd)
            continue
        return instance, fd
    raise BuildError(f"all {PX4_MAX_INSTANCES} PX4 SITL instances are in use")


def start_px4(
    run_dir: Path,
    *,
    companion_port: int = 0,
    gcs_port: int = 0,
    truth_port: int = 0,
    params: dict[str, float] | None = None,
    speed_factor: float = 1.0,
    build: Px4Build | None = None,
) -> RunningAutopilot:
    """PX4 SITL with the SIH quadrotor, headless, fresh parameters (plus ``params``)."""
    build = build or find_px4()
    if build is None:
        raise BuildError("no PX4 SITL build found (scripts/autopilots build px4 SOURCE)")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    instance, claim_fd = _px4_instance()
    offboard = PX4_OFFBOARD_REMOTE + instance if instance <= 9 else PX4_OFFBOARD_REMOTE_MANY
    routes, ports = _routes(
        [
            ("companion", offboard, companion_port),
            ("gcs", PX4_GCS_REMOTE, gcs_port),
            ("truth", PX4_SIH_TRUTH_REMOTE + instance, truth_port),
        ]
    )
    env = dict(os.environ)
    env.update(
        PX4_SYS_AUTOSTART=str(PX4_SIH_AIRFRAME),
        PX4_SIM_MODEL="sihsim_quadx",
        PX4_SIMULATOR="sihsim",
        HEADLESS="1",
        PX4_PARAM_MAV_SYS_ID="1",  # every instance is "vehicle 1", as on its own machine
    )
    if speed_factor != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
    for name, value in (params or {}).items():
        env[f"PX4_PARAM_{name}"] = _param_text(value)
    argv = [
        str(build.binary),
        "-d",
        "-i",
        str(instance),
        "-w",
        str(run_dir / "px4"),
        str(build.etc),
    ]
    log_path = run_dir / "px4.log"
    try:
        ns = Namespace()
        bridge = Bridge(ns, routes)
        log = log_path.open("w")
        process = subprocess.Popen(
            ns.command(argv),
            cwd=run_dir,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    except BaseException:
        os.close(claim_fd)
        raise
    return RunningAutopilot(
        "px4", process, ns, bridge, run_dir, log_path, ports, log, _claim_fd=claim_fd
    )


def start_ardupilot(
    run_dir: Path,
    *,
    companion_port: int = 0,
    gcs_port: int = 0,
    params: dict[str, float] | None = None,
    speedup: float = 1.0,
    home: tuple[float, float, float, float] = DEFAULT_HOME,
    build: ArduPilotBuild | None = None,
    model: str = "quad",
) -> RunningAutopilot:
    """ArduCopter SITL (its built-in ``model``: quad, hexa, octa, ...) with its autotest
    defaults (plus ``params``; another frame than a quad wants its FRAME_CLASS among them);
    SERIAL0 reaches ``companion_port``, SERIAL1 ``gcs_port``; SERIAL2's TCP server is
    ``url("tcp")``."""
    build = build or find_ardupilot()
    if build is None:
        raise BuildError(
            "no ArduCopter SITL build found (scripts/autopilots build ardupilot SOURCE)"
        )
    run_dir = Path(run_dir)
    work = run_dir / "ardupilot"
    work.mkdir(parents=True, exist_ok=True)
    routes, ports = _routes(
        [
            ("companion", ARDUPILOT_SERIAL0_PORT, companion_port),
            ("gcs", ARDUPILOT_SERIAL1_PORT, gcs_port),
        ]
    )
    defaults = [str(build.defaults)] if build.defaults is not None else []
    if params:
        extra = work / "dmrac.parm"
        extra.write_text("".join(f"{k} {_param_text(v)}\n" for k, v in params.items()))
        defaults.append(str(extra))
    argv = [
        str(build.binary),
        "--model", model,
        "--speedup", f"{speedup:g}",
        "-I0",
        "--wipe",
        "--home", ",".join(f"{v:g}" if i == 3 else repr(v) for i, v in enumerate(home)),
        "--serial0", f"udpclient:127.0.0.1:{ARDUPILOT_SERIAL0_PORT}",
        "--serial1", f"udpclient:127.0.0.1:{ARDUPILOT_SERIAL1_PORT}",
    ]  # fmt: skip
    if defaults:
        argv += ["--defaults", ",".join(defaults)]
    ns = Namespace()
    bridge = Bridge(ns, routes)
    forwards = {"tcp": TcpForward(ns, ARDUPILOT_SERIAL2_TCP_PORT)}
    log_path = run_dir / "ardupilot.log"
    log = log_path.open("w")
    process = subprocess.Popen(
        ns.command(argv), cwd=work, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
    )
    return RunningAutopilot(
        "ardupilot", process, ns, bridge, run_dir, log_path, ports, log, forwards=forwards
    )


def _param_text(value: float) -> str:
    if isinstance(value, bool) or not math.isfinite(float(value)):
        raise BuildError(f"autopilot parameter value {value!r}: expected a finite number")
    return f"{int(value)}" if float(value).is_integer() else repr(float(value))
