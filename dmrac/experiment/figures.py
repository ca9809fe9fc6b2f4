"""Figures in the manner of the paper's Fig. 1-4, from the run directories of one seed.

fig1_trajectories.png   horizontal plane: reference and TRUE path of DMRAC, MRAC, GP-MRAC
                        on the figure-8, and of the frozen DMRAC on the circle
fig2_roll_pitch.png     roll and pitch (TRUE) against the reference model's
fig3_position_errors.png  |p_true - p_ref| over time, every controller
fig4_dnn_losses.png     DNN training / validation / test loss against epochs, per round

and the fair study's (:func:`write_study_figures`, from its summary.json):

sweep_SWEEP.png         RMS position error against the swept plant parameter (wind speed,
                        ...), one line per controller, a cross where it failed
forest_paired.png       paired difference of RMS position error (controller minus DMRAC of
                        its configuration) with its bootstrap 95 % CI, per controller
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dmrac import rotations as rot
from dmrac.companion.record import read_npz
from dmrac.metrics import inner_reference_prefix

FIG1 = ("baseline", "mrac", "gpmrac", "dmrac", "dmrac_position")
FROZEN = "dmrac_frozen_circle"
LAPS_SHOWN = 1.0
DPI = 80


def _load(run_dir: Path):
    return read_npz(run_dir / "steps.npz"), read_npz(run_dir / "truth.npz")


def _series(run_dir: Path, window: tuple[float, float], configuration: str):
    """Frame times, reference, TRUE position/euler at the frames, reference-model attitude."""
    (names, data), (tn, td) = _load(run_dir)
    t = data[:, names.index("t_s")]
    sel = (t >= window[0]) & (t < window[1])  # the frame at the end is already LAND
    tt = td[:, tn.index("t_s")]
    idx = np.clip(np.searchsorted(tt, t[sel]), 0, len(tt) - 1)
    pos = td[idx][:, [tn.index(c) for c in ("x_m", "y_m", "z_m")]]
    quat = td[idx][:, [tn.index(c) for c in ("qw", "qx", "qy", "qz")]]
    euler = np.array([rot.quaternion_to_euler(q) for q in quat])
    ref = data[sel][:, [names.index(f"ref_p{i}") for i in range(3)]]
    rm = inner_reference_prefix(configuration)
    att_rm = data[sel][:, [names.index(f"{rm}{i}") for i in range(2)]]
    return t[sel] - window[0], ref, pos, euler, att_rm


Run = tuple[Path, tuple[float, float], str]  # run directory, fly window [s], configuration


def write_figures(
    out: Path, runs: dict[str, Run], trainer: str, periods_s: dict[str, float]
) -> list[Path]:
    """Fig. 1-4 for one seed from each controller's run; ``trainer`` names the run whose
    losses Fig. 4 shows, ``periods_s`` the lap time of each run's trajectory (Fig. 1 shows
    the last lap). Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    series = {name: _series(*run) for name, run in runs.items()}
    written = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    for ax, names in ((axes[0], FIG1), (axes[1], (FROZEN,))):
        for i, name in enumerate(names):
            if name not in series:
                continue
            t, ref, pos, _, _ = series[name]
            last = t >= t[-1] - LAPS_SHOWN * periods_s[name]
            ax.plot(pos[last, 1], pos[last, 0], lw=1, color=f"C{i}", label=name)
            ax.plot(ref[last, 1], ref[last, 0], "k--", lw=0.8)
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.axis("equal")
        ax.legend(fontsize=7)
    axes[0].set_title("figure-8, last lap (dashed: reference)")
    axes[1].set_title("circle, network frozen (last lap)")
    written.append(out / "fig1_trajectories.png")
    fig.savefig(written[-1], dpi=DPI)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name in (*FIG1, FROZEN):
        if name not in series:
            continue
        t, _, _, euler, att_rm = series[name]
        last = t >= t[-1] - 2 * LAPS_SHOWN * periods_s[name]
        for i, label in enumerate(("roll", "pitch")):
            (line,) = axes[i].plot(t[last], euler[last, i], lw=0.8, label=name)
            axes[i].plot(t[last], att_rm[last, i], ":", lw=0.8, color=line.get_color())
            axes[i].set_ylabel(f"{label} [rad]")
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("roll and pitch (dotted: reference model)")
    axes[1].set_xlabel("t in the fly phase [s]")
    written.append(out / "fig2_roll_pitch.png")
    fig.savefig(written[-1], dpi=DPI)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    for name, (t, ref, pos, _, _) in series.items():
        ax.plot(t, np.linalg.norm(pos - ref, axis=1), lw=0.8, label=name)
    ax.set_xlabel("t in the fly phase [s]")
    ax.set_ylabel("|position error| [m]")
    ax.legend(fontsize=7, ncol=2)
    written.append(out / "fig3_position_errors.png")
    fig.savefig(written[-1], dpi=DPI)
    plt.close(fig)

    rounds_file = runs[trainer][0] / "rounds.json" if trainer in runs else None
    rounds = []
    if rounds_file is not None and rounds_file.exists():
        rounds = [r for r in json.loads(rounds_file.read_text()) if r.get("losses")]
    if rounds:
        fig, ax = plt.subplots(figsize=(7, 4))
        offset = 0
        for r in rounds:
            for i, (split, style) in enumerate((("train", "-"), ("val", "--"), ("test", ":"))):
                losses = r["losses"].get(split, [])
                epochs = offset + np.arange(1, len(losses) + 1)
                label = split if r is rounds[0] else None
                ax.semilogy(epochs, losses, style, lw=0.8, color=f"C{i}", label=label)
            offset += len(r["losses"].get("train", []))
        ax.set_xlabel("epoch (training rounds one after another)")
        ax.set_ylabel("MSE loss")
        ax.legend(fontsize=8)
        ax.set_title(
            f"{trainer} DNN, {len(rounds)} rounds of {len(rounds[0]['losses']['train'])} epochs"
        )
        written.append(out / "fig4_dnn_losses.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    return written


def write_study_figures(out: Path, summary: dict) -> list[Path]:
    """The sweeps' and the paired comparisons' figures of a study summary; returns the
    files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for sweep, data in summary.get("sweeps", {}).items():
        fig, ax = plt.subplots(figsize=(8, 4.5))
        x = np.array(data["values"])
        for i, (name, row) in enumerate(data["controllers"].items()):
            y = np.array(row["rms_position_error_m"])
            style = "-" if name.endswith("_position") else "--"
            (line,) = ax.semilogy(
                x, y, style, marker="o", ms=3, lw=1, color=plt.cm.tab20(i % 20), label=name
            )
            bad = np.array(row["failed"])
            ax.semilogy(x[bad], y[bad], "x", ms=7, color=line.get_color())
        ax.set_xlabel(data["key"])
        ax.set_ylabel("RMS position error [m] (x: failed)")
        ax.set_title(f"sweep: {sweep}")
        ax.legend(fontsize=6, ncol=2)
        written.append(out / f"sweep_{sweep}.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    rows = []
    for block, label in ((summary, ""), (summary.get("attitude", {}), " (attitude scen.)")):
        for name, metrics in block.get("paired", {}).items():
            cell = metrics["rms_position_error_m"]
            if cell["mean_diff"] is not None and cell["ci95"] is not None:
                rows.append((f"{name} - {metrics['reference']}{label}", cell))
    for name, data in summary.get("ablations", {}).items():
        if "paired" in data:
            cell = data["paired"]["rms_position_error_m"]
            if cell["mean_diff"] is not None and cell["ci95"] is not None:
                rows.append((f"ablation {name} - dmrac_position", cell))
    if rows:
        rows.reverse()  # the first row at the top
        fig, ax = plt.subplots(figsize=(8, 0.3 * len(rows) + 1.2))
        for i, (_, cell) in enumerate(rows):
            low, high = cell["ci95"]
            ax.plot([low, high], [i, i], "-", color="C0", lw=1.5)
            ax.plot(cell["mean_diff"], i, "o", color="C0", ms=4)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_yticks(range(len(rows)))
        ax.set_yticklabels([r[0] for r in rows], fontsize=7)
        ax.set_xlabel("paired difference of RMS position error [m] (> 0: DMRAC better)")
        fig.tight_layout()
        written.append(out / "forest_paired.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    return written
