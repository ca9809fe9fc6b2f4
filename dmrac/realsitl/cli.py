"""``dmrac autopilot``: build, find and start real PX4 / ArduCopter SITL builds.

    dmrac autopilot build px4 ~/src/PX4-Autopilot          # make px4_sitl_dmrac -> cache
    dmrac autopilot build ardupilot ~/src/ardupilot         # waf copter -> cache
    dmrac autopilot list                                    # what is found, and where
    dmrac autopilot run px4 --port 14540                    # PX4 SIH, its offboard link to :14540
    dmrac autopilot run ardupilot --port 14550 --param GUID_OPTIONS=8

``run`` starts the autopilot in a private network namespace (it binds every address and
sends to fixed ports) and bridges its link to the given port on the host's 127.0.0.1, where
the companion listens (``dmrac fly --connect udpin://127.0.0.1:PORT``); Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from dmrac.errors import UserError

FAMILIES = ("px4", "ardupilot")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    build = sub.add_parser("build", help="build a source checkout into the cache folder")
    build.add_argument("family", choices=FAMILIES)
    build.add_argument("source", type=Path, help="a PX4-Autopilot or ardupilot checkout")
    build.add_argument("--jobs", type=int, default=None, help="parallel compile jobs")
    sub.add_parser("list", help="the builds found (env vars, then the cache folder)")
    run = sub.add_parser("run", help="start a build, bridged to a host loopback port")
    run.add_argument("family", choices=FAMILIES)
    run.add_argument("--port", type=int, default=14540, help="host port its link sends to")
    run.add_argument("--gcs-port", type=int, default=0, help="host port for a second link")
    run.add_argument("--out", type=Path, default=Path("runs/autopilot"), help="working folder")
    run.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="set at boot"
    )
    run.add_argument(
        "--model",
        default=None,
        help="ArduCopter SITL's vehicle model (default quad; e.g. hexa with FRAME_CLASS=2)",
    )


def parse_params(items: list[str]) -> dict[str, float]:
    """``NAME=NUMBER`` items (``--param``) as a dict; a malformed one is a UserError."""
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            params[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise UserError(f"--param {item!r}: expected NAME=NUMBER")
    return params


def run(args: argparse.Namespace) -> int:
    from dmrac.realsitl import builds

    if args.action == "build":
        make = builds.build_px4 if args.family == "px4" else builds.build_ardupilot
        built = make(args.source, jobs=args.jobs)
        print(f"built {args.family}: {built}", file=sys.stderr)
        return 0
    if args.action == "list":
        found = {"px4": builds.find_px4(), "ardupilot": builds.find_ardupilot()}
        paths = {k: str(v.binary) if v is not None else None for k, v in found.items()}
        print(json.dumps({"cache": str(builds.cache_dir()), **paths}, indent=1))
        return 0
    from dmrac.realsitl.launch import start_ardupilot, start_px4

    params = parse_params(args.param)
    if args.family == "px4":
        if args.model is not None:
            raise UserError(f"--model {args.model!r}: PX4 SIH's vehicle is set by SIH_* --param")
        ap = start_px4(args.out, companion_port=args.port, gcs_port=args.gcs_port, params=params)
    else:
        ap = start_ardupilot(
            args.out,
            companion_port=args.port,
            gcs_port=args.gcs_port,
            params=params,
            model=args.model or "quad",
        )
    tcp = f"; its SERIAL2 is a TCP server at {ap.url('tcp')}" if "tcp" in ap.forwards else ""
    print(
        f"dmrac autopilot: {args.family} running; its link sends to 127.0.0.1:{args.port}{tcp} "
        f"(log {ap.log_path}); Ctrl-C stops it",
        file=sys.stderr,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        while not stop.wait(0.5) and ap.alive:
            pass
    finally:
        ap.stop()
    if not stop.is_set():
        print(
            f"dmrac autopilot: {args.family} exited; its log ends:\n{ap.log_tail()}",
            file=sys.stderr,
        )
        return 1
    return 0
