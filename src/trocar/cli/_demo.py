"""``trocar demo``: the rigid-shaft closed-loop demo (Straight-Calculate, eq. (1)-(4))."""

from __future__ import annotations

import shlex
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import typer

from trocar.cli._common import OUT_OPTION_HELP, SEED_OPTION_HELP, print_table


def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help=OUT_OPTION_HELP),
    seed: int = typer.Option(0, "--seed", min=0, help=SEED_OPTION_HELP),
    dwell: float = typer.Option(2.0, "--dwell", min=0.5, max=60.0, help="Seconds the tip is held at each target."),
    gain: float = typer.Option(
        0.3, "--gain", min=0.01, max=1.0, help="Fraction of the tip error corrected per 100 Hz update."
    ),
    wait: bool = typer.Option(
        False, "--wait", help="If another process is writing --out, wait for it instead of refusing."
    ),
) -> None:
    """Drive a rigid instrument's tip to four targets through a port and report the tip errors."""
    import matplotlib

    matplotlib.use("Agg")

    from trocar.runner import RunDirectory
    from trocar.sim.demo import DemoConfig

    config = DemoConfig(dwell_s=dwell, gain=gain)
    run = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=asdict(config), seed=seed, wait=wait)
    try:
        _demo(run, out, seed, config)
    except BaseException as exc:  # the run directory says how the run ended, then the error propagates
        run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        raise


def _demo(run, out: Path, seed: int, config) -> None:
    import matplotlib.pyplot as plt

    from trocar.sim.demo import run_demo

    result = run_demo(np.random.default_rng(seed), config=config)

    rows = []
    for k, (target, err, settle) in enumerate(
        zip(result.targets_world, result.final_tip_error_m, result.settle_time_s)
    ):
        rows.append(
            {
                "target": k,
                "x_mm": target[0] * 1e3,
                "y_mm": target[1] * 1e3,
                "z_mm": target[2] * 1e3,
                "final_tip_error_mm": err * 1e3,
                "settle_time_s": settle,
            }
        )
    run.write_table("targets", rows)
    run.write_table("trajectory", result.trajectory)

    traj = result.trajectory
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.semilogy(traj["t_s"], np.maximum(traj["tip_error_m"] * 1e3, 1e-4))
    ax1.axhline(config.settle_tolerance_m * 1e3, color="k", ls="--", lw=0.8, label="0.1 mm")
    ax1.set(xlabel="time (s)", ylabel="tip error (mm)", title="Straight-Calculate, rigid shaft")
    ax1.legend()
    ax2.plot(traj["p_tip_y_m"] * 1e3, traj["p_tip_z_m"] * 1e3, lw=1, label="tip")
    ax2.plot(result.targets_world[:, 1] * 1e3, result.targets_world[:, 2] * 1e3, "rx", label="targets")
    ax2.set(xlabel="y (mm)", ylabel="z (mm)", title="tip path (world y-z)", aspect="equal")
    ax2.legend()
    run.write_figure("tip_error", fig)

    summary = {
        "max_tip_error_m": result.max_tip_error_m,
        "mean_tip_error_m": float(np.mean(result.final_tip_error_m)),
        "max_settle_time_s": float(np.nanmax(result.settle_time_s))
        if np.any(np.isfinite(result.settle_time_s))
        else None,
        "targets": len(rows),
        "converged_within_0_1_mm": bool(result.max_tip_error_m < 1e-4),
    }
    run.write_summary(summary)
    run.finish()
    print_table(
        "trocar demo: rigid shaft, Straight-Calculate controller (Beasley & Howe eq. (1)-(4))",
        ["target", "x (mm)", "y (mm)", "z (mm)", "final tip error (mm)", "settle to 0.1 mm (s)"],
        [
            [
                r["target"],
                f"{r['x_mm']:.1f}",
                f"{r['y_mm']:.1f}",
                f"{r['z_mm']:.1f}",
                f"{r['final_tip_error_mm']:.4f}",
                f"{r['settle_time_s']:.2f}",
            ]
            for r in rows
        ],
    )
    typer.echo(f"max tip error {result.max_tip_error_m * 1e3:.4f} mm; run directory: {out}")
