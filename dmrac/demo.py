"""``dmrac demo``: the plant and the companion together, closed loop, on the embedded defaults.

The plant runs in lockstep on the ``default`` scenario (TRUE = NOMINAL vehicle, light 3 m/s
wind, default noise); the companion flies a figure-8 with the DMRAC inner loop (the core's
``dmrac`` controller), lands, and leaves a run directory with the companion's record, the
plant's own record under ``plant/``, a ``summary.json`` whose errors come from the plant's
TRUE states, and PNG plots. A live display shows the flight phase and the error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dmrac.net import free_udp_port

SCENARIO = "default"
TRAJECTORY = "figure8"
CONTROLLER = "dmrac"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="DIR", default="runs", help="parent of the run directory")
    parser.add_argument(
        "--controller", default=CONTROLLER, help="baseline|mrac|gpmrac|dmrac (default dmrac)"
    )


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    from dmrac.companion.config import LOCKSTEP_PLANT, CompanionConfig
    from dmrac.companion.record import new_run_dir
    from dmrac.companion.runner import fly
    from dmrac.plant_sitl import Plant, load_scenario
    from dmrac.plant_sitl.model import TRUTH_COLUMNS

    base = CompanionConfig.from_dict(LOCKSTEP_PLANT)
    cfg = base.with_values(
        trajectory__name=TRAJECTORY, controller__name=args.controller, record__out_dir=args.out
    )
    run_dir = new_run_dir(Path(args.out), f"demo-{cfg.controller.name}-{TRAJECTORY}")
    port = free_udp_port()
    plant = Plant(
        load_scenario(SCENARIO),
        links=[f"udpin://127.0.0.1:{port}"],
        clock="lockstep",
        seed=0,
        run_dir=run_dir / "plant",
    )
    cfg = cfg.with_values(link__url=f"udpout://127.0.0.1:{port}")
    console = Console(stderr=True)
    status = Text()

    def on_step(phase, t_s, err_m):
        if int(t_s * 50) % 10 == 0:  # 5 Hz of simulated time is plenty for a display
            err = "  -  " if err_m != err_m else f"{err_m:5.2f}"
            status.plain = f"t = {t_s:6.1f} s   phase {phase.name:<10}   position error {err} m"

    plant.start()
    try:
        with Live(status, console=console, refresh_per_second=8, transient=False):
            record = fly(
                cfg,
                run_dir,
                scenario=SCENARIO,
                truth=lambda: (list(TRUTH_COLUMNS), plant.truth(local_frame=True)),
                on_step=on_step,
                metrics_skip_s=cfg.trajectory.period_s,
            )
    finally:
        plant.stop()
    s = record.summary
    console.print(
        f"{s['outcome']}: {s['controller']} on {s['trajectory']} ({SCENARIO} scenario), "
        f"RMS position error {s['rms_position_error_m']:.3f} m, "
        f"max {s['max_position_error_m']:.3f} m, "
        f"RMS attitude angle to target {s['rms_attitude_angle_to_target_rad']:.4f} rad "
        "(from the plant's truth)\n"
        f"record: {record.run_dir}"
    )
    return 0 if s["outcome"] == "completed" else 1
