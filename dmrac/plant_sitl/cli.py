"""``dmrac sitl``: start the plant and run it until Ctrl-C (or ``--duration``).

Like PX4 SITL it sends to 127.0.0.1:14540 (offboard API) and :14550 (ground station) and
answers whoever writes to it; ``--link`` (repeatable) replaces those links, among them
a TCP server (``tcpin://127.0.0.1:5760``: one client at a time, as ArduPilot SITL's
SERIAL0) and serial ports (``serial:///dev/ttyUSB0:57600``: the line's byte budget is
emulated, so a pseudo-terminal behaves like a UART at that baud rate); ``--signing-key FILE`` signs
every link (MAVLink 2 signing). ``--autopilot``
picks the personality: ``px4`` (the config's ``autopilot.type``, default) or ``ardupilot``
(ArduCopter's modes and MAVLink side). ``--link-*`` impair every link, both directions, in
simulated time (the config's ``[impairment]``; docs/plant.md, "Link impairment").
"""

from __future__ import annotations

import argparse
import signal
import time
from datetime import datetime
from pathlib import Path

from dmrac.errors import UserError
from dmrac.plant_sitl.config import AUTOPILOTS, load_scenario, scenario_names
from dmrac.plant_sitl.plant import DEFAULT_LINKS, Plant


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--link",
        metavar="URL",
        action="append",
        help="udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT (one TCP client at a "
        "time) or serial:///dev/DEVICE:BAUD (the line's byte budget emulated), repeatable "
        f"(default: {' and '.join(DEFAULT_LINKS)})",
    )
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (32 raw bytes, mode 600): sign what the plant sends and "
        "ignore what is not signed with it (the config's link.signing_key)",
    )
    parser.add_argument("--config", metavar="FILE", type=Path, help="TOML merged over the scenario")
    parser.add_argument(
        "--scenario",
        metavar="NAME",
        default="default",
        help=f"committed scenario: {', '.join(scenario_names())} (default: default)",
    )
    parser.add_argument(
        "--autopilot",
        choices=AUTOPILOTS,
        help="the autopilot the plant plays (default: the config's autopilot.type, px4)",
    )
    parser.add_argument(
        "--speed", metavar="N", type=float, help="N times real time (inf: as fast as possible)"
    )
    parser.add_argument(
        "--lockstep", action="store_true", help="advance only on the client's acks (deterministic)"
    )
    parser.add_argument("--seed", metavar="N", type=int, default=0, help="noise and wind seed")
    parser.add_argument(
        "--out", metavar="DIR", type=Path, help="run directory (default: a new one under runs/)"
    )
    parser.add_argument(
        "--duration", metavar="S", type=float, help="stop after S seconds of simulated time"
    )
    link = parser.add_argument_group("link impairment (both directions, simulated time)")
    for flag, key, metavar, what in _IMPAIRMENT_FLAGS:
        link.add_argument(flag, dest=f"impairment_{key}", type=float, metavar=metavar, help=what)
    link.add_argument(
        "--link-outage",
        metavar="START:SECONDS",
        help="cut every link for SECONDS from simulated time START (nothing in or out)",
    )


#: (flag, [impairment] key, metavar, help) of the impairment options
_IMPAIRMENT_FLAGS = (
    ("--link-loss", "loss", "P", "probability that a datagram is lost"),
    ("--link-delay-ms", "delay_ms", "D", "delay of every datagram [ms]"),
    ("--link-jitter-ms", "jitter_ms", "J", "delay varies uniformly in +-J [ms] (order kept)"),
    ("--link-duplicate", "duplicate", "P", "probability that a datagram arrives twice"),
    ("--link-reorder", "reorder", "P", "probability that the next datagram overtakes one"),
)


def impairment_overrides(args: argparse.Namespace) -> dict:
    """The ``[impairment]`` keys the ``--link-*`` options set (checked by the config)."""
    out = {}
    for _, key, _, _ in _IMPAIRMENT_FLAGS:
        value = getattr(args, f"impairment_{key}")
        if value is not None:
            out[key] = value
    if args.link_outage is not None:
        start, sep, seconds = args.link_outage.partition(":")
        try:
            out["outage_start_s"], out["outage_s"] = float(start), float(seconds)
        except ValueError:
            sep = ""
        if not sep:
            raise UserError(
                f"--link-outage: expected START:SECONDS (simulated s), got {args.link_outage!r}"
            )
    return {"impairment": out} if out else {}


def _new_run_dir(root: Path) -> Path:
    base = root / datetime.now().strftime("sitl-%Y%m%d-%H%M%S")
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


#: the signals that stop the plant (its record flushed)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_on_signal(signum, frame) -> None:
    raise KeyboardInterrupt


def _handle_stop_signals() -> None:
    """SIGINT and SIGTERM stop the plant whatever its parent left them as: a background job
    of a non-interactive shell (``dmrac sitl &`` in a script, CI) starts with SIGINT
    ignored, and Python then installs no handler of its own."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _stop_on_signal)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def run(args: argparse.Namespace) -> int:
    if args.lockstep and args.speed is not None:
        raise UserError("--speed and --lockstep exclude each other: lockstep runs at the ack rate")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    overrides = impairment_overrides(args)
    if args.signing_key:
        overrides["link"] = {"signing_key": args.signing_key}
    config = load_scenario(args.scenario, config_file=args.config, overrides=overrides or None)
    run_dir = args.out if args.out is not None else _new_run_dir(Path(config.record.dir))
    plant = Plant(
        config,
        links=args.link or DEFAULT_LINKS,
        clock="lockstep" if args.lockstep else "realtime",
        speed=1.0 if args.speed is None else args.speed,
        seed=args.seed,
        run_dir=run_dir,
        autopilot=args.autopilot,
    )
    plant.start()
    clock = "lockstep" if args.lockstep else f"{plant.speed:g}x real time"
    signed = ", signed" if config.link.signing_key else ""
    print(
        f"dmrac sitl: {', '.join(plant.describe())} ({plant.autopilot}, {args.scenario}, "
        f"{clock}{signed}); run dir {run_dir}",
        flush=True,
    )
    _handle_stop_signals()
    try:
        while plant.running and (args.duration is None or plant.sim.time_s < args.duration):
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        plant.stop()
    if plant.error is not None:
        print(f"dmrac sitl: stopped by an internal error: {plant.error!r}", flush=True)
        return 1
    return 0
