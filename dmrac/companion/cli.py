"""``dmrac fly``: fly a trajectory against whatever autopilot answers at a connection URL.

    dmrac fly --connect udpin://0.0.0.0:14540 --trajectory figure8 --controller baseline
    dmrac fly --connect serial:///dev/ttyACM0:921600 --config flight.toml --out runs/
    dmrac fly --connect serial:///dev/ttyAMA0:57600 --signing-key /etc/dmrac/mavlink.key

On a serial link the streams asked for are fitted to the line's byte budget (a lower
control rate where 50 Hz does not fit; the record's events say which and why).
``--signing-key`` signs with MAVLink 2 signing and refuses the autopilot's unsigned
or wrongly signed messages.

Command-line values override the config file's. ``--controller`` takes the companion's
controllers (baseline, pid, mrac, gpmrac, dmrac) and the study's roles (dmrac_position,
mrac_position, gpmrac_position, dmrac_dmrgen, ...: that role's controller, adaptive and
outer-loop settings from the study's ``tuned`` variant, no config file needed).

``--fault NAME@SECONDS`` (repeatable; tests and demos) injects a fault into the learned
element that many seconds after take-off: ``learned-nan``, ``learned-bias`` or
``trainer-crash`` (:mod:`dmrac.adaptive.faults`); the supervisor's fallback is then in
the record's events and in summary.json's ``supervisor``.

Exit codes (the run's ``outcome`` in summary.json): 0 ``completed`` (or ``signal``), 2 a user
error or ``refused`` (bad config, unknown name, unreachable autopilot, an autopilot without a
profile, a session step that timed out), 3 ``taken_over`` (the autopilot or a pilot took
control away), 4 ``fault`` (the controller failed mid-flight), 5 ``disarmed`` (in the air),
6 ``not_airborne`` / ``landed`` (the vehicle did not leave, or came back to, the ground),
7 ``diverged`` (flew away from the reference: ``session.max_position_error_m``; or lifted and
came back down during the climb), 1 the rest
(``link_lost``, ``estimate_lost``, ``interrupted``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from dmrac.companion.config import AUTOPILOTS, BACKENDS, CONTROLLERS, load
from dmrac.companion.trajectories import check_name
from dmrac.configtools import merge
from dmrac.errors import UserError
from dmrac.protocols.signing import load_key
from dmrac.protocols.urls import URL_FORMS, LinkUrl

EXIT_CODES = {
    "completed": 0,
    "signal": 0,
    "refused": 2,
    "error": 2,
    "taken_over": 3,
    "fault": 4,
    "disarmed": 5,
    "not_airborne": 6,
    "landed": 6,
    "diverged": 7,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", metavar="URL", help=f"the autopilot: {URL_FORMS}")
    parser.add_argument("--trajectory", metavar="NAME", help="hover|step|circle|figure8|waypoints")
    parser.add_argument(
        "--controller",
        metavar="NAME",
        help="|".join(CONTROLLERS) + ", or a study role such as dmrac_position",
    )
    parser.add_argument(
        "--frozen",
        metavar="CHECKPOINT",
        help="fly a trained DMRAC network frozen (numpy only, no torch); implies dmrac",
    )
    parser.add_argument("--autopilot", metavar="NAME", help="|".join(AUTOPILOTS) + " (auto)")
    parser.add_argument("--config", metavar="FILE", type=Path, help="TOML config file")
    parser.add_argument("--backend", metavar="NAME", help="|".join(BACKENDS))
    add_signing_argument(parser)
    parser.add_argument("--out", metavar="DIR", help="parent directory of the run directory")
    parser.add_argument(
        "--fault",
        metavar="NAME@SECONDS",
        action="append",
        default=[],
        # the names of dmrac.adaptive.faults.FAULTS (not imported here: it loads torch)
        help="inject a fault SECONDS after take-off (tests, demos): learned-nan, "
        "learned-bias or trainer-crash; repeatable",
    )


def add_signing_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (32 raw bytes, mode 600): sign what the companion sends, "
        "take only what is signed with it (link.signing_key; pymavlink backend only)",
    )


def resolve(args: argparse.Namespace):
    """The config file (or defaults) with the command line's values on top."""
    cfg = load(args.config)
    overrides = {}
    if args.connect:
        LinkUrl.parse(args.connect)  # a bad URL is a UserError naming it
        overrides["link__url"] = args.connect
    if args.trajectory:
        overrides["trajectory__name"] = check_name(args.trajectory)
    if args.controller and args.controller not in CONTROLLERS:
        from dmrac.experiment.config import role_settings  # a study role's settings

        cfg = type(cfg).from_dict(merge(cfg.to_dict(), role_settings(args.controller)))
    elif args.controller:
        overrides["controller__name"] = args.controller
        if args.controller == "autopilot":  # the autopilot tracks positions: no other way
            overrides["controller__configuration"] = "position"
    if getattr(args, "frozen", None):
        if args.controller not in (None, "dmrac"):
            raise UserError(f"--frozen flies the dmrac controller, not {args.controller!r}")
        overrides["controller__name"] = "dmrac"
        overrides["controller__frozen_checkpoint"] = str(args.frozen)
    if getattr(args, "autopilot", None):
        overrides["autopilot__name"] = args.autopilot
    if args.backend:
        overrides["link__backend"] = args.backend
    if getattr(args, "signing_key", None):
        load_key(args.signing_key)  # a key file that cannot be used is refused now, by name
        overrides["link__signing_key"] = str(args.signing_key)
    if args.out:
        overrides["record__out_dir"] = args.out
    return cfg.with_values(**overrides) if overrides else cfg


def run(args: argparse.Namespace) -> int:
    from dmrac.adaptive.faults import Fault
    from dmrac.companion.runner import fly

    cfg = resolve(args)
    LinkUrl.parse(cfg.link.url)
    faults = [Fault.parse(text) for text in getattr(args, "fault", [])]
    record = fly(cfg, faults=faults)
    s = record.summary
    rms = s.get("rms_position_error_m", math.nan)
    scored = (
        f"RMS position error {rms:.3f} m ({s['error_source']})"
        if math.isfinite(rms)
        else "no fly phase to score"
    )
    print(
        f"dmrac fly: {s['outcome']}: {s['controller']} on {s['trajectory']}, {scored}, "
        f"record in {record.run_dir}",
        file=sys.stderr,
    )
    return EXIT_CODES.get(s["outcome"], 1)
