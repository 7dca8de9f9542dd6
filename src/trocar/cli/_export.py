"""``trocar export``: rebuild a run directory's MCAP logs from its stored traces alone (no re-run)."""

from __future__ import annotations

from pathlib import Path

import typer

from trocar.errors import ValidationError


def export(
    run_dir: Path = typer.Argument(..., help="A run directory written by 'trocar reproduce --traces/--mcap'."),
    mcap: bool = typer.Option(False, "--mcap", help="Write mcap/<trial_id>.mcap from traces/<trial_id>.parquet."),
    mcap_trials: str = typer.Option(
        None,
        "--mcap-trials",
        help="Which stored traces: all, first or a list like 0,3-5 (the study's trial order; default all).",
    ),
    mcap_compression: str = typer.Option("zstd", "--mcap-compression", help="Chunk compression: zstd, lz4 or none."),
    check: bool = typer.Option(
        False,
        "--check",
        help="Only list the run's MCAP files and whether each is complete or cut (exit 1 if any is cut or missing).",
    ),
    wait: bool = typer.Option(
        False, "--wait", help="If another process is writing the directory, wait for it instead of refusing."
    ),
) -> int:
    """Rebuild the MCAP logs of a run from its stored per-tick traces, deterministically."""
    from trocar.io.mcap import COMPRESSIONS, require_mcap_extra
    from trocar.runner import export_run_mcap, mcap_entries
    from trocar.runner._run import parse_trial_selection

    if not run_dir.is_dir():
        raise ValidationError(f"Expected RUN_DIR to be a run directory, got {str(run_dir)!r} (not a directory)")
    if check:
        require_mcap_extra("mcap", "trocar export --check")
        entries = mcap_entries(run_dir)
        bad = 0
        for tid, e in entries.items():
            note = (
                ""
                if e["state"] == "complete"
                else f" ({e['readable_messages']} messages readable in {e['chunks']} complete chunks; "
                f"{e['error'] or 'manifest says writing'})"
            )
            typer.echo(f"mcap/{tid}.mcap\t{e['state']}\t{e['bytes']} bytes{note}")
            bad += e["state"] != "complete"
        if not entries:
            typer.echo(f"{run_dir}: no MCAP files")
        return 1 if bad else 0
    if not mcap:
        raise ValidationError("Expected --mcap (the format to export) or --check, got neither")
    if mcap_compression not in COMPRESSIONS:
        raise ValidationError(f"Expected --mcap-compression in {COMPRESSIONS}, got {mcap_compression!r}")
    require_mcap_extra("foxglove", "trocar export --mcap")
    require_mcap_extra("mcap", "trocar export --mcap")

    def select(indices: list[int]):
        if mcap_trials is None:
            return indices
        n = max(indices) + 1 if indices else 0
        return [i for i in parse_trial_selection(mcap_trials, n, "--mcap-trials") if i in indices]

    done = export_run_mcap(run_dir, select=select, wait=wait, compression=mcap_compression, log=typer.echo)
    typer.echo(f"{run_dir}: {len(done)} MCAP file(s) written from stored traces")
    return 0
